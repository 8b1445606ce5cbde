"""server.malloc_arenas: with the limit, threads that allocate share two glibc arenas; without
it every new thread gets one of its own (what made the server's RSS ramp under load)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap

import pytest
from helpers import REPO

from server.malloc_arenas import limit_arenas

pytestmark = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's arenas"
)

THREADS = textwrap.dedent(
    """
    import ctypes, ctypes.util, sys, threading
    from server.malloc_arenas import limit_arenas
    if sys.argv[1] == "limit":
        print(limit_arenas(environ={}), file=sys.stderr, flush=True)
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    hold, go = [], threading.Barrier(8)
    def work():
        go.wait()  # all at once: each thread's first malloc picks its arena
        hold.append([libc.malloc(4096) for _ in range(64)])
    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads: t.start()
    for t in threads: t.join()
    libc.malloc_stats()  # one "Arena N:" block per arena, on stderr
    """
)


def arenas(mode: str) -> tuple[int, str]:
    out = subprocess.run(
        [sys.executable, "-c", THREADS, mode],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env={k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"},
        check=True,
    ).stderr
    return sum(line.startswith("Arena ") for line in out.splitlines()), out


def test_the_limit_holds_eight_allocating_threads_to_two_arenas():
    n, out = arenas("limit")
    assert "malloc arenas limited to 2" in out
    assert 1 <= n <= 2, out


def test_without_the_limit_the_threads_get_arenas_of_their_own():
    n, out = arenas("none")
    assert n > 2, out  # the ramp the limit is for


def test_an_operators_malloc_arena_max_wins():
    assert limit_arenas(environ={"MALLOC_ARENA_MAX": "4"}) == (
        "MALLOC_ARENA_MAX=4 from the environment"
    )
