"""Readable text for the common CiA 402 / CiA 301 error codes a drive reports in 0x603F.

Codes from the CiA 301 emergency code classes and the CiA 402 drive profile (as listed in
Beckhoff's SSC cia402appl.h and the AX8000 documentation). Drive-specific codes outside this
table are reported by their class (the high byte).
"""

from __future__ import annotations

ERROR_CODES = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2110: "short circuit/earth leakage (input)",
    0x2220: "continuous over-current (device input side)",
    0x2310: "continuous over-current",
    0x2320: "short circuit (motor side)",
    0x2330: "earth leakage (motor side)",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3130: "phase failure",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x4410: "excess temperature supply",
    0x5112: "supply voltage low",
    0x5441: "safe torque off active",
    0x6010: "software reset (watchdog)",
    0x6320: "parameter error",
    0x7110: "brake chopper failure",
    0x7121: "motor blocked",
    0x7122: "motor error or commutation malfunction",
    0x7303: "resolver 1 fault",
    0x7305: "incremental sensor 1 fault",
    0x7500: "communication error",
    0x8130: "life guard error or heartbeat error",
    0x8400: "velocity speed controller error",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller error",
    0xFF00: "manufacturer specific",
}

_CLASSES = {
    0x10: "generic",
    0x20: "current",
    0x30: "voltage",
    0x40: "temperature",
    0x50: "device hardware",
    0x60: "device software",
    0x70: "additional modules",
    0x80: "monitoring",
    0x90: "external error",
    0xF0: "additional functions",
    0xFF: "device specific",
}


def describe_error_code(code: int) -> str:
    """'0x2310 continuous over-current'; unknown codes get their class."""
    text = ERROR_CODES.get(code)
    if text is None:
        cls = _CLASSES.get(code >> 8) or _CLASSES.get((code >> 8) & 0xF0, "unknown class")
        text = f"{cls} error (drive-specific code)"
    return f"0x{code:04X} {text}"
