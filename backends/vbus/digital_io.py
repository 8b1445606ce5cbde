"""Emulated Beckhoff digital I/O terminals: the EL2008 (8 outputs, 24 V) and the EL1008
(8 inputs, 24 V), as simple slaves without a mailbox.

Such a terminal has no CoE: SOEM sizes its process data from the SII alone (`ecx_map_sii`: the
RXPDO/TXPDO categories, bits summed per sync manager) and programs the one sync manager the
SyncM category lists. As the real terminals do (SOEM `slaveinfo` dumps of EL2002/EL1012 and the
IgH `ethercat cstruct` of the EL2004/EL1008, found in public code), the process data sit in
SM0: the EL2008's outputs at 0x0F00 (control 0x44: buffered, master writes, watchdog on;
enable 0x09), the EL1008's inputs at 0x1000 (control 0x00, enable 0x01). One fixed RxPDO
0x1600 + k per output channel k (entry 0x7000 + 0x10 k : 01, 1 bit, BOOL) and one TxPDO
0x1A00 + k per input (0x6000 + 0x10 k : 01): 8 bits, one byte, channel 1 = bit 0.

Identities: vendor 0x00000002 (Beckhoff), product codes 0x07D83052 (EL2008) and 0x03F03052
(EL1008), both seen in public driver code (glowbuzzer/gbem, IgH exports). The revisions
(EL2008 0x00100000, EL1008 0x00120000) are the ones seen in public bus dumps; a terminal's
revision changes with its hardware version, so they are **unverified** for any given cell (the
config may omit `revision`: any revision is then accepted).

Behaviour: outputs follow the master only in OP (SAFE-OP keeps them off, as the SM enable's
"OP only" bit says); leaving OP, including by an SM watchdog, switches every output off. The
inputs are reported in SAFE-OP and OP.
"""

from __future__ import annotations

from .esc_registers import OP
from .sii import PdoEntrySpec, PdoSpec, SiiDescription, SyncManagerSpec

BECKHOFF_VENDOR = 0x00000002
EL2008_PRODUCT = 0x07D83052
EL1008_PRODUCT = 0x03F03052
EL2008_REVISION = 0x00100000  # unverified for a given cell (see the module docstring)
EL1008_REVISION = 0x00120000  # unverified for a given cell
CHANNELS = 8
DT_BOOL = 0x0001  # CoE data type BOOLEAN

OUT_SM = SyncManagerSpec(0x0F00, 1, 0x44, 0x09, 3)  # EL2xxx: outputs in SM0
IN_SM = SyncManagerSpec(0x1000, 1, 0x00, 0x01, 4)  # EL1xxx: inputs in SM0


class FixedPdos:
    """The part of an object dictionary an ESC asks a device without CoE for: its fixed
    process-data sizes (SM checks on PRE-OP -> SAFE-OP) and the current AL state."""

    def __init__(self, rx_bytes: int, tx_bytes: int):
        self._rx, self._tx = rx_bytes, tx_bytes
        self.al_state = 1

    def rx_pdo_bytes(self) -> int:
        return self._rx

    def tx_pdo_bytes(self) -> int:
        return self._tx


def _channel(ch: int) -> int:
    if not 1 <= ch <= CHANNELS:
        raise ValueError(f"channel {ch} does not exist: the terminal has channels 1..{CHANNELS}")
    return ch - 1


def _pdos(first_pdo: int, first_object: int) -> tuple[PdoSpec, ...]:
    return tuple(
        PdoSpec(first_pdo + k, 0, (PdoEntrySpec(first_object + 0x10 * k, 1, 1, DT_BOOL),))
        for k in range(CHANNELS)
    )


def _terminal_sii(
    name: str, vendor: int, product: int, revision: int, serial: int, sm, **pdos
) -> SiiDescription:
    """The SII of a terminal without a mailbox: one process-data SM, fixed PDOs."""
    return SiiDescription(
        vendor,
        product,
        revision,
        name=name,
        serial=serial,
        mailbox=None,
        coe_details=0,
        sync_managers=(sm,),
        **pdos,
    )


class DigitalOutputs:
    """An EL2008: `value` is the output byte the terminal drives (bit k = channel k + 1)."""

    device_name = "EL2008"

    def __init__(
        self,
        *,
        vendor: int = BECKHOFF_VENDOR,
        product: int = EL2008_PRODUCT,
        revision: int = EL2008_REVISION,
        serial: int = 0,
    ):
        self.od = FixedPdos(1, 0)
        self.value = 0
        self.sii = _terminal_sii(
            self.device_name,
            vendor,
            product,
            revision,
            serial,
            OUT_SM,
            rx_pdos=_pdos(0x1600, 0x7000),
        )

    def set_al_state(self, state: int) -> None:
        self.od.al_state = state
        if state != OP:
            self.value = 0  # outputs off outside OP (and after an SM watchdog)

    def apply_outputs(self, buf, offset: int = 0) -> None:
        if self.od.al_state == OP:
            self.value = buf[offset]

    def pack_inputs(self, buf, offset: int = 0) -> None:
        pass  # no inputs

    def output(self, ch: int) -> bool:
        """Channel ch (1..8) is on."""
        return bool(self.value >> _channel(ch) & 1)


class DigitalInputs:
    """An EL1008: `value` is the input byte the terminal reports (bit k = channel k + 1)."""

    device_name = "EL1008"

    def __init__(
        self,
        *,
        vendor: int = BECKHOFF_VENDOR,
        product: int = EL1008_PRODUCT,
        revision: int = EL1008_REVISION,
        serial: int = 0,
    ):
        self.od = FixedPdos(0, 1)
        self.value = 0
        self.sii = _terminal_sii(
            self.device_name,
            vendor,
            product,
            revision,
            serial,
            IN_SM,
            tx_pdos=_pdos(0x1A00, 0x6000),
        )

    def set_al_state(self, state: int) -> None:
        self.od.al_state = state

    def apply_outputs(self, buf, offset: int = 0) -> None:
        pass  # no outputs

    def pack_inputs(self, buf, offset: int = 0) -> None:
        buf[offset] = self.value

    def set_input(self, ch: int, on: bool) -> None:
        """The 24 V signal on channel ch (1..8)."""
        bit = 1 << _channel(ch)
        self.value = self.value | bit if on else self.value & ~bit
