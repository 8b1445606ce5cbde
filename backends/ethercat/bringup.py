"""Bringing the bus up with pysoem (ethercat.md §1.2), and the errors an integrator needs when
it does not come up: a missing interface, missing privileges, no slave answering, the wrong
number of slaves or the wrong identity at a position, a slave refusing a state.

I/O only; the byte layouts and the CiA 402 logic live in pdo.py, cia402.py and axia80.py.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pysoem

from controller.errors import BackendError

from . import image
from .axia80 import CPF_INDEX, CPF_SUB, CPT_INDEX, CPT_SUB, Calibration
from .config import DigitalInSlave, DigitalOutSlave, EtherCATConfig, JointSlave, SensorSlave, Slave
from .error_codes import describe_error_code
from .pdo import (
    AXIA_RX_ENTRIES,
    AXIA_RXPDO,
    AXIA_TX_ENTRIES,
    AXIA_TXPDO,
    CSP,
    DRIVE_RX_ENTRIES,
    DRIVE_RXPDO,
    DRIVE_TX_ENTRIES,
    DRIVE_TXPDO,
    JointScale,
    mapping_writes,
)

log = logging.getLogger(__name__)

ETH_P_ECAT = 0x88A4
SAFEOP_ERROR = pysoem.SAFEOP_STATE | pysoem.STATE_ERROR  # 0x14
STATE_NAMES = {
    pysoem.NONE_STATE: "NONE",
    pysoem.INIT_STATE: "INIT",
    pysoem.PREOP_STATE: "PRE-OP",
    pysoem.BOOT_STATE: "BOOT",
    pysoem.SAFEOP_STATE: "SAFE-OP",
    pysoem.OP_STATE: "OP",
}
GRANT_HINT = (
    "run as root, or grant the capability to the venv's python once: "
    "sudo setcap cap_net_raw,cap_net_admin+ep $(readlink -f .venv/bin/python)"
)


def state_name(state: int) -> str:
    base = STATE_NAMES.get(state & 0x0F, f"0x{state & 0x0F:X}")
    return base + "+ERROR" if state & pysoem.STATE_ERROR else base


def al_text(code: int) -> str:
    return f"AL status 0x{code:04X} ({pysoem.al_status_code_to_string(code)})"


# ---- opening the interface -----------------------------------------------------------------
def interfaces() -> list[str]:
    try:
        return sorted(os.listdir("/sys/class/net"))
    except OSError:
        return sorted(a.name for a in pysoem.find_adapters())


def check_interface(ifname: str) -> None:
    if not ifname:
        raise BackendError(
            "no network interface given: pass --ifname IF or set `interface` in "
            f"config/ethercat.toml; interfaces here: {', '.join(interfaces())}"
        )
    if not Path("/sys/class/net", ifname).exists():
        raise BackendError(
            f"network interface {ifname!r} not found; interfaces here: {', '.join(interfaces())}"
        )


def check_raw_socket(ifname: str) -> None:
    """SOEM opens a raw AF_PACKET socket; without CAP_NET_RAW it only says 'could not open'."""
    try:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ECAT))
    except PermissionError:
        raise BackendError(
            f"no permission to open a raw socket on {ifname!r}: EtherCAT needs root or the "
            f"CAP_NET_RAW capability (and CAP_NET_ADMIN for promiscuous mode); {GRANT_HINT}"
        ) from None
    s.close()


def open_master(ifname: str, master_factory: Callable[[], pysoem.Master] = pysoem.Master):
    check_interface(ifname)
    check_raw_socket(ifname)
    m = master_factory()
    try:
        m.open(ifname)
    except ConnectionError as exc:
        raise BackendError(f"SOEM could not open {ifname!r}: {exc}; {GRANT_HINT}") from None
    return m


def discover(m, ifname: str) -> int:
    """config_init: the number of slaves; a clear error when none answers."""
    n = m.config_init()
    if n == -1:
        raise BackendError(
            f"no EtherCAT slave answered on {ifname!r}: no frame came back (config_init returned "
            "-1); check that the cable is in the bus's IN port, the slaves are powered and the "
            "link is up (ip link show)"
        )
    if n <= 0:
        raise BackendError(
            f"no EtherCAT slave answered on {ifname!r}: the discovery frame came back "
            f"unprocessed (config_init returned {n}); is {ifname!r} a loopback or a switch port?"
        )
    return n


# ---- scanning and identities ---------------------------------------------------------------
@dataclass(frozen=True)
class SlaveInfo:
    position: int  # SOEM position, 1 = first in the ring
    name: str
    vendor_id: int
    product_code: int
    revision: int
    state: str
    al_status: int

    def identity(self) -> str:
        return (
            f"vendor 0x{self.vendor_id:08X} product 0x{self.product_code:08X} "
            f"revision 0x{self.revision:08X}"
        )

    def as_dict(self) -> dict:
        return {
            "position": self.position,
            "name": self.name,
            "vendor_id": f"0x{self.vendor_id:08X}",
            "product_code": f"0x{self.product_code:08X}",
            "revision": f"0x{self.revision:08X}",
            "state": self.state,
            "al_status": f"0x{self.al_status:04X}",
        }


def slave_infos(m) -> list[SlaveInfo]:
    m.read_state()
    return [
        SlaveInfo(i + 1, s.name, s.man, s.id, s.rev, state_name(s.state), s.al_status)
        for i, s in enumerate(m.slaves)
    ]


def _expected(c: Slave) -> str:
    rev = "any revision" if c.revision is None else f"revision 0x{c.revision:08X}"
    return f"vendor 0x{c.vendor_id:08X} product 0x{c.product_code:08X} {rev} ({c.name})"


def check_identities(found: list[SlaveInfo], cfg: EtherCATConfig) -> None:
    """Raise naming every position whose slave is not the configured one, and a count mismatch."""
    problems = []
    if len(found) != len(cfg.slaves):
        problems.append(f"found {len(found)} slaves, expected {len(cfg.slaves)}")
    for i in range(max(len(found), len(cfg.slaves))):
        f = found[i] if i < len(found) else None
        c = cfg.slaves[i] if i < len(cfg.slaves) else None
        if f is None:
            problems.append(f"position {i + 1}: nothing found, expected {_expected(c)}")
        elif c is None:
            problems.append(f"position {i + 1}: found {f.identity()} ({f.name!r}), not configured")
        elif (f.vendor_id, f.product_code) != (c.vendor_id, c.product_code) or (
            c.revision is not None and f.revision != c.revision
        ):
            problems.append(
                f"position {i + 1}: found {f.identity()} ({f.name!r}), expected {_expected(c)}"
            )
    if problems:
        raise BackendError(
            "the bus does not match config/ethercat.toml:\n  " + "\n  ".join(problems)
        )


# ---- PRE-OP -> SAFE-OP: PDO mapping and drive parameters -----------------------------------
def sdo_writes(c: Slave, cfg: EtherCATConfig) -> list[tuple[int, int, bytes]]:
    """Everything the PO2SO hook downloads to one slave, in order (nothing to an I/O
    terminal: it has no mailbox, its fixed PDOs come from its SII)."""
    if isinstance(c, DigitalOutSlave | DigitalInSlave):
        return []
    if isinstance(c, SensorSlave):
        return mapping_writes(AXIA_RXPDO, AXIA_RX_ENTRIES, 0x1C12) + mapping_writes(
            AXIA_TXPDO, AXIA_TX_ENTRIES, 0x1C13
        )
    decel = round(c.quick_stop_deceleration_rad_s2 * JointScale.of(c).counts_per_rad)
    return [
        *mapping_writes(DRIVE_RXPDO, DRIVE_RX_ENTRIES, 0x1C12),
        *mapping_writes(DRIVE_TXPDO, DRIVE_TX_ENTRIES, 0x1C13),
        (0x6060, 0, struct.pack("<b", CSP)),
        (0x605A, 0, struct.pack("<h", cfg.quick_stop_option_code)),
        (0x6085, 0, struct.pack("<I", min(decel, 0xFFFFFFFF))),
    ]


def _hook(c: Slave, cfg: EtherCATConfig, position: int):
    writes = sdo_writes(c, cfg)

    def po2so(slave) -> None:
        for index, sub, data in writes:
            try:
                slave.sdo_write(index, sub, data)
            except pysoem.SdoError as exc:
                raise BackendError(
                    f"position {position} ({c.name}): SDO write 0x{index:04X}:{sub:02X} = "
                    f"0x{data[::-1].hex().upper()} refused: abort 0x{exc.abort_code:08X} "
                    f"({exc.desc})"
                ) from None

    return po2so


def _emergency_logger(position: int, name: str, sink: Callable[[str], None] | None):
    def on_emergency(e) -> None:
        text = (
            f"position {position} ({name}): CoE emergency {describe_error_code(e.error_code)}, "
            f"error register 0x{e.error_reg:02X}"
        )
        log.warning(text)
        if sink is not None:
            sink(text)

    return on_emergency


def map_process_data(
    m, cfg: EtherCATConfig, on_emergency: Callable[[str], None] | None = None
) -> int:
    """PO2SO hooks, optional DC, config_map (-> SAFE-OP). Returns the IO map size.
    CoE emergencies (which pysoem would raise from the next SDO call) go to `on_emergency`
    as readable text instead."""
    for i, (slave, c) in enumerate(zip(m.slaves, cfg.slaves, strict=True)):
        slave.is_lost = False
        if sdo_writes(c, cfg):  # a slave with a mailbox (CoE)
            slave.setup_func = _hook(c, cfg, i + 1)
            slave.add_emergency_callback(_emergency_logger(i + 1, c.name, on_emergency))
    if cfg.dc and not m.config_dc():
        log.warning("dc = true but no slave on the bus is DC capable; running without SYNC0")
    try:
        size = m.config_map()
    except pysoem.ConfigMapError as exc:
        raise BackendError(f"config_map failed: {exc.error_list}") from None
    _check_sizes(m, cfg)
    if m.state_check(pysoem.SAFEOP_STATE, 50_000) != pysoem.SAFEOP_STATE:
        raise BackendError("not every slave reached SAFE-OP:\n  " + "\n  ".join(state_report(m)))
    if cfg.dc:
        shift = round(cfg.dc_shift_s * 1e9)
        for slave, c in zip(m.slaves, cfg.slaves, strict=True):
            if isinstance(c, JointSlave):
                slave.dc_sync(True, round(cfg.cycle_s * 1e9), shift)
    return size


def _check_sizes(m, cfg: EtherCATConfig) -> None:
    for i, (slave, c) in enumerate(zip(m.slaves, cfg.slaves, strict=True)):
        out_size, in_size = image.out_size(c), image.in_size(c)
        if (len(slave.output), len(slave.input)) != (out_size, in_size):
            raise BackendError(
                f"position {i + 1} ({c.name}): process data is {len(slave.output)} B out / "
                f"{len(slave.input)} B in after mapping, expected {out_size} / {in_size} "
                + (
                    "(the slave did not take the PDO mapping; dump 0x1C12/0x1C13, docs/ethercat.md)"
                    if sdo_writes(c, cfg)
                    else f"(its SII PDOs do not give {c.channels} channels: check `channels`)"
                )
            )


def state_report(m) -> list[str]:
    m.read_state()
    return [
        f"position {i + 1} ({s.name!r}): {state_name(s.state)}, {al_text(s.al_status)}"
        for i, s in enumerate(m.slaves)
        if s.state != pysoem.OP_STATE
    ]


# ---- SAFE-OP: parameters read back by SDO --------------------------------------------------
def _sdo_int(slave, index: int, sub: int, signed: bool, where: str) -> int:
    try:
        data = slave.sdo_read(index, sub)
    except (pysoem.SdoError, pysoem.MailboxError, pysoem.PacketError, pysoem.WkcError) as exc:
        raise BackendError(f"{where}: SDO read 0x{index:04X}:{sub:02X} failed: {exc!r}") from None
    return int.from_bytes(data, "little", signed=signed)


def read_sensor_calibration(m, cfg: EtherCATConfig) -> Calibration | None:
    for i, (slave, c) in enumerate(zip(m.slaves, cfg.slaves, strict=True)):
        if isinstance(c, SensorSlave):
            where = f"position {i + 1} ({c.name})"
            cpf = _sdo_int(slave, CPF_INDEX, CPF_SUB, True, where)
            cpt = _sdo_int(slave, CPT_INDEX, CPT_SUB, True, where)
            try:
                return Calibration(cpf, cpt)
            except ValueError as exc:
                raise BackendError(f"{where}: {exc}") from None
    return None


def check_drive_scaling(m, cfg: EtherCATConfig) -> list[str]:
    """0x608F (encoder increments / motor revolutions) and 0x6091 (gear) against the config;
    a mismatch is a warning (the drive may not implement them): returns the warnings."""
    warnings = []
    for i, (slave, c) in enumerate(zip(m.slaves, cfg.slaves, strict=True)):
        if not isinstance(c, JointSlave):
            continue
        where = f"position {i + 1} ({c.name})"
        try:
            inc, mrev = (_sdo_int(slave, 0x608F, s, False, where) for s in (1, 2))
            gm, gs = (_sdo_int(slave, 0x6091, s, False, where) for s in (1, 2))
        except BackendError as exc:
            warnings.append(f"{exc}; scaling not cross-checked")
            continue
        if mrev and inc / mrev != c.counts_per_rev:
            warnings.append(
                f"{where}: 0x608F says {inc}/{mrev} counts per motor revolution, the config "
                f"says counts_per_rev = {c.counts_per_rev}"
            )
        if gs and abs(gm / gs - c.gear_ratio) > 1e-9 * c.gear_ratio:
            warnings.append(
                f"{where}: 0x6091 says gear ratio {gm}/{gs} = {gm / gs:g}, the config says "
                f"gear_ratio = {c.gear_ratio:g}"
            )
    for w in warnings:
        log.warning(w)
    return warnings


# ---- SAFE-OP -> OP, and back after an error ------------------------------------------------
def exchange(m, timeout_us: int) -> int:
    m.send_processdata()
    return m.receive_processdata(timeout_us)


def request_op(m, timeout_us: int, tries: int = 40) -> None:
    """One valid process-data exchange, then OP, exchanging process data while waiting."""
    exchange(m, timeout_us)
    m.state = pysoem.OP_STATE
    m.write_state()
    for _ in range(tries):
        exchange(m, timeout_us)
        if m.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE:
            return
    raise BackendError("not every slave reached OP:\n  " + "\n  ".join(state_report(m)))


STATE_READ_RETRIES = 5


def recover_op(m, cfg: EtherCATConfig, timeout_us: int) -> None:
    """Slaves that dropped out of OP: SAFE-OP+ERROR is acknowledged (0x14) and sent to OP again;
    anything lower needs configure() again. Raises naming what is still wrong."""
    lowest = m.read_state()
    # NONE (0) with AL status 0: the state read got no answer (seen on this 2-core VM under load,
    # a frame lost or late), not a slave that fell to NONE: read again before calling it lost
    for _ in range(STATE_READ_RETRIES):
        if lowest != pysoem.NONE_STATE:
            break
        time.sleep(0.01)
        lowest = m.read_state()
    if lowest == pysoem.OP_STATE:
        return
    for i, (slave, c) in enumerate(zip(m.slaves, cfg.slaves, strict=True)):
        if slave.state == pysoem.OP_STATE:
            continue
        if slave.state == SAFEOP_ERROR:
            slave.state = pysoem.SAFEOP_STATE | pysoem.STATE_ACK
            slave.write_state()
        elif slave.state != pysoem.SAFEOP_STATE:
            raise BackendError(
                f"position {i + 1} ({c.name}) is in {state_name(slave.state)} "
                f"({al_text(slave.al_status)}); only SAFE-OP can return to OP: close and "
                "configure the backend again"
            )
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        exchange(m, timeout_us)
        m.read_state()
        if all(s.state in (pysoem.SAFEOP_STATE, pysoem.OP_STATE) for s in m.slaves):
            break
    try:
        request_op(m, timeout_us, tries=20)
    except BackendError as exc:
        raise BackendError(f"recovery to OP failed: {exc}") from None
