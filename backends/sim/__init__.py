"""The simulator backend: servo joints, an F/T sensor model, a plate with a threaded hole."""

from .backend import SimBackend

__all__ = ["SimBackend"]
