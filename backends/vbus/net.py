"""The raw socket: one AF_PACKET socket bound to (interface, EtherType 0x88A4) on one end of a
veth pair; receive a frame, let the bus answer it in place, send it back, then run the cycle.

A protocol-bound packet socket does not see its own transmissions (only ETH_P_ALL taps do),
so no reply is processed twice. Run exactly one responder per interface: a second one also
answers and SOEM silently takes the faster reply (vbus-emulator.md section 9).
"""

from __future__ import annotations

import socket
import threading
import time
from array import array

from .bus import Bus
from .frame import ETHERTYPE, FrameError

MAX_FRAME = 1518
STATS_WINDOW = 1 << 16


class Responder:
    """Serves `bus` on `ifname`. Needs root or CAP_NET_RAW."""

    def __init__(self, ifname: str, bus: Bus):
        try:
            self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE))
        except PermissionError as e:
            raise PermissionError(
                f"cannot open a raw socket on {ifname}: needs root or CAP_NET_RAW "
                f"(e.g. sudo setcap cap_net_raw+ep $(readlink -f $(which python3)))"
            ) from e
        try:
            self.sock.bind((ifname, ETHERTYPE))
        except OSError as e:
            self.sock.close()
            raise OSError(f"cannot bind a raw socket to interface {ifname!r}: {e}") from e
        self.ifname = ifname
        self.bus = bus
        self._buf = bytearray(MAX_FRAME)
        self._mv = memoryview(self._buf)
        self._drop = 0
        self._drop_after = 0
        self.frames = 0
        self.dropped = 0
        self.malformed = 0
        self._times = array("q", bytes(8 * STATS_WINDOW))  # processing times [ns], a ring
        self._n_times = 0
        self.lock = threading.RLock()  # fault hooks from other threads vs. the frame loop

    def close(self) -> None:
        self.sock.close()

    def drop_replies(self, n: int, after: int = 0) -> None:
        """Fault injection: do not send `n` replies, starting after `after` more frames (the
        frames are still processed, as when a reply is lost on the way back)."""
        with self.lock:
            self._drop = max(0, int(n))
            self._drop_after = max(0, int(after))

    def serve_once(self, timeout: float | None = None) -> bool:
        """Answer one frame; False if none came within `timeout` [s]."""
        self.sock.settimeout(timeout)
        try:
            n = self.sock.recv_into(self._buf)
        except TimeoutError:
            return False
        self._handle(n)
        return True

    def serve(self, stop: threading.Event, poll_s: float = 0.1) -> None:
        """Answer frames until `stop` is set (checked every `poll_s` [s] when idle)."""
        self.sock.settimeout(poll_s)
        recv_into = self.sock.recv_into
        buf = self._buf
        while not stop.is_set():
            try:
                n = recv_into(buf)
            except TimeoutError:
                continue
            except OSError:
                if stop.is_set():
                    return
                raise
            self._handle(n)

    def _handle(self, n: int) -> None:
        t0 = time.perf_counter_ns()
        with self.lock:
            try:
                self.bus.process(self._buf, n)
            except FrameError:
                self.malformed += 1
                return
            if self._drop_after:
                self._drop_after -= 1
                self.sock.send(self._mv[:n])
            elif self._drop:
                self._drop -= 1
                self.dropped += 1
            else:
                self.sock.send(self._mv[:n])
            self._times[self._n_times % STATS_WINDOW] = time.perf_counter_ns() - t0
            self._n_times += 1
            self.frames += 1
            self.bus.after_reply()

    def processing_times_us(self) -> list[float]:
        """The last (up to STATS_WINDOW) receive-to-sent times [us], oldest first."""
        n = min(self._n_times, STATS_WINDOW)
        start = self._n_times - n
        return [self._times[(start + k) % STATS_WINDOW] / 1000.0 for k in range(n)]

    def stats(self) -> dict[str, float | int]:
        """Counters and the processing time (frame in -> reply sent) median/p99 [us]."""
        t = sorted(self.processing_times_us())
        out: dict[str, float | int] = {
            "frames": self.frames,
            "cycles": self.bus.cycles,
            "dropped": self.dropped,
            "malformed": self.malformed,
        }
        if t:
            out["processing_median_us"] = t[len(t) // 2]
            out["processing_p99_us"] = t[min(len(t) - 1, int(0.99 * len(t)))]
        return out
