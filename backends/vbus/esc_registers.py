"""The ESC's register map and constants: AL states and status codes, register addresses,
feature/DL status words, register struct layouts and the read-only ranges (vbus-emulator.md
sections 3-9, ETG.1000.4/.6)."""

from __future__ import annotations

import struct

INIT, PRE_OP, BOOT, SAFE_OP, OP = 1, 2, 3, 4, 8
AL_ERROR = 0x10
STATE_NAMES = {INIT: "INIT", PRE_OP: "PRE-OP", BOOT: "BOOT", SAFE_OP: "SAFE-OP", OP: "OP"}

# AL status codes (ETG.1000.6 Table 11)
AL_NO_ERROR = 0x0000
AL_INVALID_STATE_CHANGE = 0x0011
AL_UNKNOWN_STATE = 0x0012
AL_BOOT_NOT_SUPPORTED = 0x0013
AL_INVALID_MAILBOX_CONFIG = 0x0016
AL_SM_WATCHDOG = 0x001B
AL_INVALID_OUTPUT_CONFIG = 0x001D
AL_INVALID_INPUT_CONFIG = 0x001E

MEMORY_SIZE = 0x2000
PROCESS_RAM = 0x1000

REG_STATION = 0x0010
REG_FEATURES = 0x0008
REG_DL_STATUS = 0x0110
REG_AL_CONTROL = 0x0120
REG_AL_STATUS = 0x0130
REG_AL_CODE = 0x0134
REG_PDI_CONTROL = 0x0140
REG_WD_DIVIDER = 0x0400
REG_WD_PDI = 0x0410
REG_WD_SM = 0x0420
REG_WD_STATUS = 0x0440
REG_WD_COUNTER = 0x0442
REG_EEP_CONTROL = 0x0502
REG_EEP_ADDRESS = 0x0504
REG_EEP_DATA = 0x0508
REG_FMMU = 0x0600
REG_SM = 0x0800
REG_DC_PORT0 = 0x0900
REG_DC_SYSTEM_TIME = 0x0910
REG_DC_RECEIVE_TIME = 0x0918
REG_DC_OFFSET = 0x0920
REG_DC_DELAY = 0x0928

FEATURES_DC = 0x01CC  # vbus-emulator.md section 9: bit 2 = DC available
FEATURES_NO_DC = 0x01C8
DL_STATUS_MIDDLE = 0x5A31  # ports 0/1 link + communication, 2/3 closed, PDI operational
DL_STATUS_LAST = 0x5611  # port 0 only: the end of the ring
EEP_8BYTE = 0x0040
HOP_DELAY_NS = 250  # port-to-port delay per slave for the DC latch times

_SM = struct.Struct("<HHBBBB")  # start, length, control, status, activate, PDI control
_FMMU = struct.Struct("<IHBBHBBB")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_RO_RANGES = (
    (0x0000, 0x0010),  # type, revision, build, FMMU/SM counts, RAM size, ports, features
    (0x0110, 0x0112),  # DL status
    (0x0130, 0x0136),  # AL status, code
    (0x0440, 0x0444),  # watchdog status, counters
    (0x0900, 0x0920),  # DC receive times, system time (writes feed the drift loop: ignored)
    *((REG_SM + 8 * k + 5, REG_SM + 8 * k + 6) for k in range(8)),  # SM status
    *((REG_SM + 8 * k + 7, REG_SM + 8 * k + 8) for k in range(8)),  # SM PDI control
)
