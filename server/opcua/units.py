"""Engineering units of the OPC UA variables: UNECE Recommendation 20 codes as OPC UA
EUInformation (OPC 10000-8, 5.6.3: UnitId = the code's ASCII characters packed into an Int32)."""

from __future__ import annotations

from asyncua import ua

UNECE_URI = "http://www.opcfoundation.org/UA/units/un/cefact"


def unit_id(code: str) -> int:
    """UnitId of a UNECE common code of up to 3 characters ('NEW' -> 0x4E4557)."""
    if not 1 <= len(code) <= 3 or not code.isascii():
        raise ValueError(f"UNECE code {code!r}: must be 1 to 3 ASCII characters")
    value = 0
    for c in code:
        value = (value << 8) | ord(c)
    return value


def eu(code: str, display: str, description: str) -> ua.EUInformation:
    return ua.EUInformation(
        NamespaceUri=UNECE_URI,
        UnitId=unit_id(code),
        DisplayName=ua.LocalizedText(display),
        Description=ua.LocalizedText(description),
    )


NEWTON = eu("NEW", "N", "newton")
NEWTON_METRE = eu("NU", "N·m", "newton metre")
RADIAN = eu("C81", "rad", "radian")
METRE = eu("MTR", "m", "metre")
SECOND = eu("SEC", "s", "second")
HERTZ = eu("HTZ", "Hz", "hertz")
