"""The ESC's AL state machine (INIT, PRE-OP, SAFE-OP, OP, the error flag and AL status
codes; the SM checks on each transition) and its SM watchdog (ETG.1000.6 section 6.4).

`AlStateMachine` is a mixin of `Esc` (esc.py): it works on the Esc's registers and device.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from .esc_registers import (
    _U16,
    AL_BOOT_NOT_SUPPORTED,
    AL_ERROR,
    AL_INVALID_INPUT_CONFIG,
    AL_INVALID_MAILBOX_CONFIG,
    AL_INVALID_OUTPUT_CONFIG,
    AL_INVALID_STATE_CHANGE,
    AL_NO_ERROR,
    AL_SM_WATCHDOG,
    AL_UNKNOWN_STATE,
    BOOT,
    INIT,
    OP,
    PRE_OP,
    REG_AL_CODE,
    REG_AL_STATUS,
    REG_WD_COUNTER,
    REG_WD_DIVIDER,
    REG_WD_SM,
    REG_WD_STATUS,
    SAFE_OP,
)
from .od import ObjectDictionary
from .sii import SiiDescription


class AlStateMachine:
    mem: bytearray
    state: int
    error: bool
    device: Any
    od: ObjectDictionary
    sii_description: SiiDescription
    _sii_sms: list[tuple[int, int]]
    out_sm: int
    in_sm: int
    outputs_in_safeop: bool
    inputs_on: bool
    outputs_on: bool
    sm2_start: int
    sm2_length: int
    sm3_start: int
    sm3_length: int
    wd_armed: bool
    wd_deadline: int
    _wd_ns: int
    _clock: Callable[[], int]

    if TYPE_CHECKING:  # from esc_sync.SyncManagers, the other mixin of Esc

        def sm(self, k: int) -> tuple[int, int, int, int, int, int]: ...

        def _reset_mailbox(self) -> None: ...

    def _set_al_status(self, code: int | None = None) -> None:
        self.mem[REG_AL_STATUS] = self.state | (AL_ERROR if self.error else 0)
        self.mem[REG_AL_STATUS + 1] = 0
        if code is not None:
            _U16.pack_into(self.mem, REG_AL_CODE, code)

    def _al_control(self, value: int) -> None:
        req, ack = value & 0x0F, value & AL_ERROR or value == INIT
        if self.error and not ack:
            return  # an error must be acknowledged first (an INIT request counts, as in SOES)
        if ack and self.error:
            self.error = False
            self._set_al_status(AL_NO_ERROR)
        cur = self.state
        if req == cur:
            return
        if req == INIT:
            self._enter(INIT)
            return
        code = self._transition_error(cur, req)
        if code == AL_NO_ERROR:
            check = getattr(self.device, "check_al_state", None)
            code = (check(req) or AL_NO_ERROR) if check is not None else AL_NO_ERROR
        if code != AL_NO_ERROR:
            fallback = INIT if req == PRE_OP and cur == INIT else cur
            self._fail(fallback, code)
            return
        self._enter(req)

    def _transition_error(self, cur: int, req: int) -> int:
        if req == BOOT:
            return AL_BOOT_NOT_SUPPORTED
        if req not in (PRE_OP, SAFE_OP, OP):
            return AL_UNKNOWN_STATE
        if req == PRE_OP:
            return self._check_mailbox_sms() if cur == INIT else AL_NO_ERROR
        if req == SAFE_OP:
            if cur == PRE_OP:
                return self._check_process_sms()
            return AL_NO_ERROR if cur == OP else AL_INVALID_STATE_CHANGE
        return AL_NO_ERROR if cur == SAFE_OP else AL_INVALID_STATE_CHANGE

    def _check_mailbox_sms(self) -> int:
        mbx = self.sii_description.mailbox
        if mbx is None:
            return AL_NO_ERROR
        for k, (start, size) in enumerate(
            ((mbx.rx_offset, mbx.rx_size), (mbx.tx_offset, mbx.tx_size))
        ):
            s_start, s_len, _c, _s, act, _p = self.sm(k)
            if (s_start, s_len) != (start, size) or not act & 1:
                return AL_INVALID_MAILBOX_CONFIG
        return AL_NO_ERROR

    def _check_process_sms(self) -> int:
        for k, want, code in (
            (self.out_sm, self.od.rx_pdo_bytes(), AL_INVALID_OUTPUT_CONFIG),
            (self.in_sm, self.od.tx_pdo_bytes(), AL_INVALID_INPUT_CONFIG),
        ):
            start, length, _c, _s, act, _p = self.sm(k)
            enabled = bool(act & 1) and length > 0
            sii_start = self._sii_sms[k][0] if k < len(self._sii_sms) else start
            if want == 0 and enabled:
                return code
            if want and (not enabled or length != want or start != sii_start):
                return code
        return AL_NO_ERROR

    def _enter(self, new: int) -> None:
        old = self.state
        self.state = new
        if new == INIT:
            self._reset_mailbox()
        if new == SAFE_OP and old == PRE_OP:
            self.sm2_start, self.sm2_length = self.sm(self.out_sm)[:2]
            self.sm3_start, self.sm3_length = self.sm(self.in_sm)[:2]
            if self.sm3_length:
                self.device.pack_inputs(self.mem, self.sm3_start)
        self.inputs_on = new in (SAFE_OP, OP)
        self.outputs_on = new == OP or (new == SAFE_OP and self.outputs_in_safeop)
        if new == OP:
            self._arm_watchdog()
        else:
            self.wd_armed = False
        self._set_al_status()
        self.od.al_state = new
        self.device.set_al_state(new)

    def _fail(self, state: int, code: int) -> None:
        """Go to `state` with the error flag and `code` (outputs stopped)."""
        if state != self.state:
            self._enter(state)
        self.error = True
        self.outputs_on = False
        self.wd_armed = False
        self._set_al_status(code)

    def force_al_error(self, code: int = AL_SM_WATCHDOG, state: int = SAFE_OP) -> None:
        """Fault injection: drop to `state` (or stay lower) + ERROR with `code`."""
        self._fail(min(self.state, state), code)

    @property
    def al_status(self) -> int:
        return self.mem[REG_AL_STATUS]

    @property
    def al_code(self) -> int:
        return _U16.unpack_from(self.mem, REG_AL_CODE)[0]

    # ---- SM watchdog -----------------------------------------------------------------------
    def watchdog_ns(self) -> int:
        """0x0420 x (0x0400 + 2) x 40 ns; 0 = off."""
        div = _U16.unpack_from(self.mem, REG_WD_DIVIDER)[0]
        return _U16.unpack_from(self.mem, REG_WD_SM)[0] * (div + 2) * 40

    def _arm_watchdog(self) -> None:
        self._wd_ns = self.watchdog_ns()
        self.wd_armed = (
            bool(self._wd_ns) and bool(self.sm(self.out_sm)[2] & 0x40) and self.sm2_length > 0
        )
        self.wd_deadline = self._clock() + self._wd_ns
        _U16.pack_into(self.mem, REG_WD_STATUS, 1)

    def poll(self, now: int) -> None:
        """Timers, checked lazily when a frame arrives: the SM watchdog."""
        if self.wd_armed and now > self.wd_deadline:
            self.mem[REG_WD_STATUS] &= ~0x01
            self.mem[REG_WD_COUNTER] = (self.mem[REG_WD_COUNTER] + 1) & 0xFF
            self._fail(SAFE_OP, AL_SM_WATCHDOG)
