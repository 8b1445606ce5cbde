"""The ESC's sync managers as the mailbox sees them: which SMs are the write/read mailbox,
the full/empty handshake (SM status), the repeat request/ack toggle and CoE emergencies.

`SyncManagers` is a mixin of `Esc` (esc.py): it works on the Esc's memory and mailbox state
(`mem`, `mv`, `mailbox`, `coe`, `_mbx_w`, `_mbx_r`, `_r_full`, `_r_msg`).
"""

from __future__ import annotations

from .coe import CoeServer, emergency
from .esc_registers import _SM, REG_SM
from .mailbox import TYPE_COE, Mailbox


class SyncManagers:
    mem: bytearray
    mv: memoryview
    mailbox: Mailbox
    coe: CoeServer | None
    _mbx_w: tuple[int, int, int] | None
    _mbx_r: tuple[int, int, int] | None
    _r_full: bool
    _r_msg: bytes | None

    def sm(self, k: int) -> tuple[int, int, int, int, int, int]:
        """SM k's registers: start, length, control, status, activate, PDI control."""
        return _SM.unpack_from(self.mem, REG_SM + 8 * k)

    def _mailbox_sms(self) -> tuple[tuple[int, int, int] | None, tuple[int, int, int] | None]:
        w = r = None
        for k in range(8):
            start, length, ctrl, _st, act, _pdi = self.sm(k)
            if act & 1 and length and ctrl & 0x03 == 0x02:
                if ctrl >> 2 & 0x03 == 1 and w is None:
                    w = (k, start, start + length)
                elif ctrl >> 2 & 0x03 == 0 and r is None:
                    r = (k, start, start + length)
        return w, r

    def _sm_written(self, old: bytes) -> None:
        w, r = self._mailbox_sms()
        if (w, r) != (self._mbx_w, self._mbx_r):
            self._mbx_w, self._mbx_r = w, r
            self._reset_mailbox()
            self._load_read_mailbox()
        elif r is not None:
            act = REG_SM + 8 * r[0] + 6
            if (old[act - REG_SM] ^ self.mem[act]) & 0x02:  # repeat request toggled
                self._repeat(act)

    def _repeat(self, act: int) -> None:
        msg = self.mailbox.repeat(self._r_msg if self._r_full else None)
        self._r_full = False
        if msg is not None:
            self._present(msg)
        self.mem[act + 1] = self.mem[act + 1] & ~0x02 | self.mem[act] & 0x02  # repeat ack

    def _reset_mailbox(self) -> None:
        self.mailbox.reset()
        if self.coe is not None:
            self.coe.reset()
        self._r_full = False
        self._r_msg = None
        for k in range(8):
            self.mem[REG_SM + 8 * k + 7] &= ~0x02
        self._set_sm_status()

    def _load_read_mailbox(self) -> None:
        if self._r_full or self._mbx_r is None:
            return
        msg = self.mailbox.next_message()
        if msg is not None:
            self._present(msg)

    def _present(self, msg: bytes) -> None:
        _, start, end = self._mbx_r  # type: ignore[misc]
        self.mv[start:end] = msg.ljust(end - start, b"\0")
        self._r_full = True
        self._r_msg = msg
        self._set_sm_status()

    def _set_sm_status(self) -> None:
        for k in range(8):
            self.mem[REG_SM + 8 * k + 5] = 0
        if self._mbx_r is not None and self._r_full:
            self.mem[REG_SM + 8 * self._mbx_r[0] + 5] = 0x08

    def send_emergency(self, code: int, register: int, data: bytes = b"") -> None:
        """Queue a CoE emergency {code, error register, 5 B} (delivered ahead of later replies)."""
        self.mailbox.post(TYPE_COE, emergency(code, register, data))
        self._load_read_mailbox()
