"""Bound glibc's malloc arenas in the web server, so that its memory does not ramp with threads.

glibc gives each new thread that contends for the heap an arena of its own, up to 8 per core,
and keeps what an arena has touched resident. The server's thread pools (anyio's for the run
store's SQLite reads, asyncio's, viser's) grow in bursts under load, and every burst left RSS
higher: bench/bench_load.py measured +10 MB and +14 MB in its first two loaded 60 s windows,
then flat, with the thread count peaking at 18. Two arenas (the main one and one shared by the
worker threads) end that ramp; the server's allocations are small and its threads few.

This is glibc's own M_ARENA_MAX, set with mallopt() through ctypes, the same knob as the
MALLOC_ARENA_MAX environment variable (which glibc reads only at process start, too late to set
from inside). No library exposes it. A MALLOC_ARENA_MAX set by the operator wins; on a libc
without mallopt (musl, macOS) nothing happens.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_ARENA_MAX = -8  # glibc's malloc.h
ARENAS = 2


def limit_arenas(arenas: int = ARENAS, environ: dict[str, str] | None = None) -> str:
    """Set M_ARENA_MAX to `arenas` unless MALLOC_ARENA_MAX is in the environment; returns what
    was done, for the log. Call before the server starts its threads."""
    env = os.environ if environ is None else environ
    if "MALLOC_ARENA_MAX" in env:
        return f"MALLOC_ARENA_MAX={env['MALLOC_ARENA_MAX']} from the environment"
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return "no mallopt in this libc: arenas not limited"
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    if mallopt(M_ARENA_MAX, arenas) != 1:
        return f"mallopt(M_ARENA_MAX, {arenas}) refused"
    return f"malloc arenas limited to {arenas}"
