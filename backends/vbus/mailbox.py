"""The mailbox link layer of one slave: headers, the outgoing queue, repeats and duplicates.

Header (ESC-I Table 24): length u16 (bytes after the 6-byte header), address u16,
channel/priority u8, type/counter u8 (bits 0-3 type: 0 error, 3 CoE; bits 4-6 counter 1..7).
The ESC (esc.py) owns the sync managers: it hands every complete SM0 message to `receive`
and takes the next message for SM1 from `next_message`; `repeat` re-presents the last one
(SOEM's repeat request after a lost SM1 read, vbus-emulator.md section 6).
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable

HEADER = struct.Struct("<HHBB")
HEADER_SIZE = 6
TYPE_ERROR = 0x00
TYPE_COE = 0x03

# mailbox error details (ETG.1000.4 Table 30)
ERR_SYNTAX = 0x01
ERR_UNSUPPORTED_PROTOCOL = 0x02
ERR_INVALID_CHANNEL = 0x03
ERR_SERVICE_NOT_SUPPORTED = 0x04
ERR_INVALID_HEADER = 0x05
ERR_SIZE_TOO_SHORT = 0x06
ERR_NO_MORE_MEMORY = 0x07
ERR_INVALID_SIZE = 0x08

# a protocol handler: (request without the mailbox header) -> replies, each without header
Handler = Callable[[bytes], list[bytes]]


def counter_of(type_byte: int) -> int:
    return type_byte >> 4 & 0x07


class Mailbox:
    """Per-slave mailbox state. `size_out` bounds a reply (SM1 length)."""

    def __init__(self, handlers: dict[int, Handler], size_out: int = 128):
        self.handlers = handlers
        self.size_out = size_out
        self.queue: deque[bytes] = deque()
        self.last: bytes | None = None  # the last message the master read out of SM1
        self._last_counter = 0
        self._counter = 0

    def reset(self) -> None:
        """INIT or a mailbox SM switched off: forget everything queued."""
        self.queue.clear()
        self.last = None
        self._last_counter = 0

    def _header(self, payload_len: int, mtype: int) -> bytes:
        self._counter = self._counter % 7 + 1
        return HEADER.pack(payload_len, 0, 0, mtype | self._counter << 4)

    def post(self, mtype: int, payload: bytes, *, front: bool = False) -> None:
        """Queue a slave -> master message (payload without the mailbox header)."""
        if HEADER_SIZE + len(payload) > self.size_out:
            raise ValueError(
                f"mailbox message of {HEADER_SIZE + len(payload)} bytes exceeds SM1 "
                f"({self.size_out} bytes)"
            )
        msg = self._header(len(payload), mtype) + payload
        if front:
            self.queue.appendleft(msg)
        else:
            self.queue.append(msg)

    def error(self, detail: int) -> None:
        self.post(TYPE_ERROR, struct.pack("<HH", 0x0001, detail))

    def receive(self, msg: bytes) -> None:
        """A complete master -> slave message (the whole SM0 buffer)."""
        if len(msg) < HEADER_SIZE:
            self.error(ERR_SIZE_TOO_SHORT)
            return
        length, _address, _prio, type_byte = HEADER.unpack_from(msg)
        cnt = counter_of(type_byte)
        if cnt != 0 and cnt == self._last_counter:
            return  # a repeated write (SOEM resent the frame): already served
        self._last_counter = cnt
        if HEADER_SIZE + length > len(msg):
            self.error(ERR_INVALID_SIZE)
            return
        handler = self.handlers.get(type_byte & 0x0F)
        if handler is None:
            self.error(ERR_UNSUPPORTED_PROTOCOL)
            return
        for reply in handler(bytes(msg[HEADER_SIZE : HEADER_SIZE + length])):
            self.post(type_byte & 0x0F, reply)

    def next_message(self) -> bytes | None:
        """The next message for SM1, or None."""
        return self.queue.popleft() if self.queue else None

    def consumed(self, msg: bytes) -> None:
        """The master has read `msg` out of SM1 (remembered for a repeat request)."""
        self.last = msg

    def repeat(self, pending: bytes | None) -> bytes | None:
        """The message to present again after a repeat request: the last one the master read
        (its reply was lost). `pending`, an unread message already in SM1, goes back to the
        front of the queue."""
        if pending is not None:
            self.queue.appendleft(pending)
        return self.last
