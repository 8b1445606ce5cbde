"""server/memtrace.py: tracemalloc in the web server, off unless PIPEBOLT_MEMTRACE asks."""

from __future__ import annotations

import io
import os
import signal
import time
import tracemalloc

import pytest

from server import memtrace


@pytest.mark.parametrize(
    ("value", "frames"),
    [(None, 0), ("", 0), ("0", 0), ("false", 0), ("1", 1), ("true", 1), ("25", 25)],
)
def test_the_environment_variable_names_the_frames_or_off(value, frames):
    assert memtrace.frames_from_env(value) == frames


@pytest.mark.parametrize("value", ["maybe", "-1", "101", "1.5"])
def test_a_value_that_means_nothing_is_refused_with_what_is_allowed(value):
    with pytest.raises(ValueError, match="0 \\(off\\), 1 \\(on\\) or a number of frames"):
        memtrace.frames_from_env(value)


def test_off_by_default_installs_nothing(monkeypatch):
    monkeypatch.delenv(memtrace.ENV, raising=False)
    assert memtrace.install_from_env() is None


def test_a_step_names_the_line_that_allocated(monkeypatch):
    was_tracing = tracemalloc.is_tracing()
    trace = memtrace.MemTrace(1)
    try:
        kept = [bytearray(1024) for _ in range(2000)]  # ~2 MB on this line
        lines = trace.step()
        assert lines[0].startswith("memtrace total +")
        here = f"{__file__}:{test_a_step_names_the_line_that_allocated.__code__.co_firstlineno + 4}"
        assert any(line.endswith(here) for line in lines[1:4]), lines
        assert len(kept) == 2000
    finally:
        if not was_tracing:
            tracemalloc.stop()


def test_sigusr1_writes_the_differences_when_on(monkeypatch):
    monkeypatch.setenv(memtrace.ENV, "1")
    out = io.StringIO()
    old = signal.getsignal(signal.SIGUSR1)
    was_tracing = tracemalloc.is_tracing()
    try:
        trace = memtrace.install_from_env(out)
        assert trace is not None and tracemalloc.is_tracing()
        os.kill(os.getpid(), signal.SIGUSR1)
        end = time.monotonic() + 20
        while "memtrace total" not in out.getvalue() and time.monotonic() < end:
            time.sleep(0.05)
        assert "memtrace total" in out.getvalue()
    finally:
        signal.signal(signal.SIGUSR1, old)
        if not was_tracing:
            tracemalloc.stop()
