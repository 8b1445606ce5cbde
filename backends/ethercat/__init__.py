"""The EtherCAT backend on pysoem: 6 CiA 402 joint drives + 1 ATI Axia80 (docs/ethercat.md)."""

from .backend import EtherCATBackend, build_backend

__all__ = ["EtherCATBackend", "build_backend"]
