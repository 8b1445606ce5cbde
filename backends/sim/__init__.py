"""The simulator backend: servo joints, an F/T sensor model, a plate with a threaded hole.

Its per-step code is numba kernels with an on-disk cache (DEVELOPERS.md). numba keys each
cached kernel on its own source file only (numba/numba#1833, documented under "Cache" in
numba's user guide): a kernel that calls kernels or reads layout constants defined in other
files (plant_step -> contact_step, sense) would keep stale machine code after those files
change. So the kernels here are cached in a directory named after a hash of every source file
of this package and numba's version: any change here starts a fresh cache.
"""

import hashlib
import os
from pathlib import Path

import numba

_HERE = Path(__file__).resolve().parent


def kernel_cache_dir() -> Path:
    h = hashlib.sha256(numba.__version__.encode())
    for f in sorted(_HERE.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return _cache_base() / f"kernels-{h.hexdigest()[:16]}"


def _cache_base() -> Path:
    """NUMBA_CACHE_DIR if set; else this package's __pycache__ if writable; else the user's
    cache directory (a read-only install: numba's own fallback there is keyed per file)."""
    if numba.config.CACHE_DIR:
        return Path(numba.config.CACHE_DIR)
    in_tree = _HERE / "__pycache__"
    try:
        in_tree.mkdir(exist_ok=True)
        if os.access(in_tree, os.W_OK):
            return in_tree
    except OSError:
        pass
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "pipebolt" / "numba"


# the kernels' cache locations are fixed when their modules are imported (@njit(cache=True))
_user_cache_dir = numba.config.CACHE_DIR
numba.config.CACHE_DIR = str(kernel_cache_dir())
try:
    from . import hole, joints, plant, sensor  # noqa: F401
finally:
    numba.config.CACHE_DIR = _user_cache_dir

from .backend import SimBackend  # noqa: E402

__all__ = ["SimBackend", "kernel_cache_dir"]
