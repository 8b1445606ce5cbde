"""`--tls-cert` / `--tls-key`: checked before the server starts, then passed to uvicorn.

``check_tls(cert, key)`` loads the pair the way uvicorn will (``ssl.SSLContext.load_cert_chain``)
and turns each failure into a sentence that names the file and what is wrong: missing,
unreadable, not PEM, or a key that does not belong to the certificate.
"""

from __future__ import annotations

import dataclasses
import os
import ssl
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class TlsFiles:
    cert: Path
    key: Path


class TlsError(ValueError):
    pass


def check_tls(cert: str | Path | None, key: str | Path | None) -> TlsFiles | None:
    """None when neither is given; TlsFiles when the pair loads; TlsError otherwise."""
    if cert is None and key is None:
        return None
    if cert is None or key is None:
        given, missing = ("--tls-cert", "--tls-key") if key is None else ("--tls-key", "--tls-cert")
        raise TlsError(f"{given} needs {missing} too (a certificate and its private key)")
    cert, key = Path(cert), Path(key)
    for option, path in (("--tls-cert", cert), ("--tls-key", key)):
        if not path.is_file():
            raise TlsError(f"{option} {path}: no such file")
        if not os.access(path, os.R_OK):
            raise TlsError(f"{option} {path}: not readable by this user")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        reason = exc.reason or str(exc)
        if "KEY_VALUES_MISMATCH" in reason.upper():
            raise TlsError(f"--tls-key {key} is not the private key of --tls-cert {cert}") from None
        raise TlsError(
            f"--tls-cert {cert} / --tls-key {key}: not a PEM certificate and key ({reason})"
        ) from None
    except OSError as exc:
        raise TlsError(f"--tls-cert {cert} / --tls-key {key}: {exc.strerror or exc}") from None
    return TlsFiles(cert, key)
