"""The OPC UA server's application instance certificate: self-signed, made on first use and
kept in <data dir>/opcua/ (server-key.pem readable by its owner only, server-cert.der), made
again when it expires or no longer names this host's application URI."""

from __future__ import annotations

import ipaddress
import os
import socket
from pathlib import Path

from asyncua.crypto import cert_gen
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding, load_pem_private_key
from cryptography.x509.oid import ExtendedKeyUsageOID

DAYS = 3650  # a machine's certificate: clients pin it; the operator renews by deleting it


def application_uri(hostname: str | None = None) -> str:
    return f"urn:{hostname or socket.gethostname()}:pipebolt:opcua"


def ensure_certificate(folder: Path, host: str) -> tuple[Path, Path]:
    """(certificate DER, private key PEM) in `folder`, generated when missing or unusable."""
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / "server-cert.der", folder / "server-key.pem"
    uri, hostname = application_uri(), socket.gethostname()
    if key_path.is_file():
        key = load_pem_private_key(key_path.read_bytes(), password=None)
    else:
        key = cert_gen.generate_private_key()
        _write_private(key_path, cert_gen.dump_private_key_as_pem(key))
    if cert_path.is_file():
        cert = x509.load_der_x509_certificate(cert_path.read_bytes())
        same_key = cert.public_key().public_numbers() == key.public_key().public_numbers()
        if same_key and not cert_gen.check_certificate(cert, uri, hostname):
            return cert_path, key_path
    names: list[x509.GeneralName] = [
        x509.UniformResourceIdentifier(uri),
        x509.DNSName(hostname),
        x509.DNSName("localhost"),
    ]
    for ip in {"127.0.0.1", host}:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(ip)))
        except ValueError:  # a host name, not an address
            names.append(x509.DNSName(ip))
    cert = cert_gen.generate_self_signed_app_certificate(
        key,
        uri,
        {"organizationName": "pipebolt"},
        list(dict.fromkeys(names)),
        extended=[ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
        days=DAYS,
    )
    tmp = cert_path.with_suffix(".tmp")
    tmp.write_bytes(cert.public_bytes(Encoding.DER))
    tmp.replace(cert_path)
    return cert_path, key_path


def _write_private(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    tmp.replace(path)
