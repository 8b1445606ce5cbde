"""The cycles `activate()` runs itself: after a fault the recovery (slaves back to OP, a window
of clean cycles), then the CiA 402 enable of every drive with the targets held at the actual
positions. Both keep process data flowing every cycle and raise a BackendError naming what is
still wrong."""

from __future__ import annotations

import logging
from collections.abc import Callable

from controller.errors import BackendError

from . import bringup
from .axia80 import describe_status, status_is_error
from .cia402 import CW_DISABLE_VOLTAGE, CW_QUICK_STOP, EnableError, Enabler, decode_state, is_fault
from .config import EtherCATConfig
from .error_codes import describe_error_code
from .image import ProcessImage

log = logging.getLogger(__name__)

RECOVERY_S = 1.0  # the cause of a fault must be gone within this long [s]
HOLD_AFTER_ENABLE_S = 0.02  # enabled drives hold the actual position this long [s]
MAX_ACKS = 3  # slaves dropping out of OP again during activate() are acknowledged this often


def recover(img: ProcessImage, cfg: EtherCATConfig, pace: Callable[[], None]) -> None:
    """Slaves back to OP (SAFE-OP+ERROR acknowledged), then `window` clean cycles in a row
    (working counter, sensor status, a moving sample counter)."""
    img.receive()  # the frame in flight
    bringup.recover_op(img.m, cfg, img.timeout_us)
    window = max(cfg.sensor_stale_cycles, cfg.wkc_error_cycles) + 5
    limit = max(round(RECOVERY_S / cfg.cycle_s), 2 * window)
    clean, acks, counters, problem = 0, 0, set(), ""
    for _ in range(limit):
        any_fault = any(is_fault(sw) for sw in img.sw)
        wkc = img.exchange_holding(CW_DISABLE_VOLTAGE if any_fault else CW_QUICK_STOP)
        pace()
        problem = _problem(img, wkc)
        if problem:
            clean = 0
            counters.clear()
            if 0 <= wkc < img.expected_wkc and acks < MAX_ACKS:
                acks += 1
                img.receive()
                bringup.recover_op(img.m, cfg, img.timeout_us)
            continue
        clean += 1
        counters.add(img.counter)
        if clean >= window:
            if img.sensor_pos is None or len(counters) >= 2:
                return
            problem = f"force sensor sample counter frozen at {img.counter} for {clean} cycles"
    raise BackendError(f"still faulty after {limit * cfg.cycle_s:g} s: {problem}")


def _problem(img: ProcessImage, wkc: int) -> str:
    if wkc < 0:
        return "no process-data frame comes back"
    if wkc < img.expected_wkc:
        return f"working counter {wkc} < {img.expected_wkc}" + "".join(
            f"; {r}" for r in bringup.state_report(img.m)
        )
    if img.sensor_pos is not None and status_is_error(img.status):
        return f"force sensor status {describe_status(img.status)}"
    return ""


def enable(img: ProcessImage, cfg: EtherCATConfig, pace: Callable[[], None]) -> None:
    """Every drive to operation enabled (cia402.Enabler per drive), targets = actual, then
    held there for HOLD_AFTER_ENABLE_S."""
    step_cycles = max(1, round(cfg.enable_step_timeout_s / cfg.cycle_s))

    def enablers() -> list[Enabler]:
        return [Enabler(step_cycles, cfg.fault_reset_tries) for _ in cfg.joints]

    drives = enablers()
    hold = max(1, round(HOLD_AFTER_ENABLE_S / cfg.cycle_s))
    budget = step_cycles * (6 + 2 * cfg.fault_reset_tries)
    bad = acks = 0
    for _ in range(budget):
        wkc = img.receive()
        if wkc < img.expected_wkc:
            bad += 1
            report = bringup.state_report(img.m) if wkc >= 0 else []
            if report and acks < MAX_ACKS:  # e.g. an SM watchdog while the host stalled
                acks += 1
                log.warning("enable: slave left OP, acknowledging: %s", "; ".join(report))
                bringup.recover_op(img.m, cfg, img.timeout_us)
                drives = enablers()
            elif bad >= cfg.wkc_error_cycles:
                raise BackendError(
                    f"enable failed: working counter {wkc} < {img.expected_wkc}"
                    + "".join(f"; {r}" for r in report)
                )
            img.send()
            pace()
            continue
        bad = 0
        img.decode()
        img.hold_actual()
        for k, e in enumerate(drives):
            try:
                img.pack_drive(k, e.step(img.sw[k], img.mode[k]))
            except EnableError as exc:
                img.send()
                raise BackendError(
                    f"drive {cfg.joints[k].name} did not enable: {exc}; 0x603F = "
                    f"{describe_error_code(img.err[k])}"
                ) from None
        img.pack_sensor(0)
        img.send()
        if all(e.done for e in drives):
            hold -= 1
            if hold <= 0:
                return
        pace()
    raise BackendError(
        f"enable failed: not every drive reached operation enabled within "
        f"{budget * cfg.cycle_s:.1f} s: "
        + ", ".join(
            f"{j.name} {decode_state(sw).value} (0x{sw:04X})"
            for j, sw in zip(cfg.joints, img.sw, strict=True)
        )
    )
