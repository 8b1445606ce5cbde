"""--tls-cert/--tls-key: the pair is checked before start with a clear error, and `pipebolt serve`
then serves the API, the dashboard, the 3D view page and its websocket over TLS (https/wss),
verified against the self-signed certificate made here with the openssl CLI.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import ssl
import subprocess
import sys

import httpx
import pytest
import viser
import websockets
from helpers import REPO, Served

from server.tls import TlsError, check_tls

TOKEN = "tls-test-token-0123456789"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


def make_cert(folder, name="server"):
    cert, key = folder / f"{name}.crt", folder / f"{name}.key"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
         "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
         "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


def test_check_tls_says_what_is_wrong(tmp_path):
    cert, key = make_cert(tmp_path)
    _, other_key = make_cert(tmp_path, "other")
    assert check_tls(None, None) is None
    assert check_tls(cert, key).cert == cert
    with pytest.raises(TlsError, match="--tls-cert needs --tls-key"):
        check_tls(cert, None)
    with pytest.raises(TlsError, match=r"--tls-key .*missing.key: no such file"):
        check_tls(cert, tmp_path / "missing.key")
    with pytest.raises(TlsError, match="is not the private key of --tls-cert"):
        check_tls(cert, other_key)
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("not a certificate\n")
    with pytest.raises(TlsError, match="not a PEM certificate and key"):
        check_tls(garbage, key)
    if os.geteuid() != 0:  # root reads anything
        key.chmod(0)
        with pytest.raises(TlsError, match="not readable"):
            check_tls(cert, key)


def test_serve_refuses_a_bad_pair_before_starting(tmp_path):
    cert, _ = make_cert(tmp_path)
    _, other_key = make_cert(tmp_path, "other")
    r = subprocess.run(
        [sys.executable, "-m", "pipebolt.cli", "serve", "--tls-cert", str(cert),
         "--tls-key", str(other_key), "--api-port", "0", "--data-dir", str(tmp_path / "d")],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "is not the private key of --tls-cert" in r.stderr + r.stdout


class TlsServed(Served):
    """`pipebolt serve` with TLS: ready once https://.../api/v1/config answers."""

    def _wait_ready(self, paths, timeout):
        import time

        self.url = self.url.replace("http://", "https://")
        end = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited with {self.proc.returncode}:\n{self.output()}")
            try:
                auth = {"Authorization": f"Bearer {TOKEN}"}  # reads need a token
                url = self.url + "/api/v1/config"
                if httpx.get(url, headers=auth, verify=self.ca, timeout=2).is_success:
                    return
            except httpx.HTTPError:
                pass
            if time.monotonic() > end:
                raise TimeoutError(f"serve did not answer in {timeout} s:\n{self.output()}")
            time.sleep(0.3)


def test_serve_over_tls(tmp_path):
    cert, key = make_cert(tmp_path)
    TlsServed.ca = ssl.create_default_context(cafile=str(cert))
    template = (
        "{python} -m pipebolt.cli serve --api-port {api_port} --viser-port 0"
        f" --data-dir {{data_dir}} --token {{token}} --tls-cert {cert} --tls-key {key}"
    )
    (tmp_path / "data").mkdir()
    served = TlsServed(tmp_path / "data", TOKEN, template=template, timeout=180)
    try:
        base = served.url
        assert base.startswith("https://")
        out = served.output()
        assert f"pipebolt API on {base}/api/v1" in out and f"3D view on {base}/view/" in out
        auth = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(verify=TlsServed.ca) as c:
            assert c.get(f"{base}/api/v1/status", headers=auth).status_code == 200
            assert "view.js" in c.get(f"{base}/").text  # the dashboard
            assert c.get(f"{base}/view/").status_code == 401
            assert '<div id="root">' in c.get(f"{base}/view/", headers=auth).text
        with pytest.raises(httpx.ConnectError):  # a client that does not trust it refuses
            httpx.get(f"{base}/api/v1/config")

        context = ssl.create_default_context(cafile=str(cert))
        wss = base.replace("https://", "wss://")

        async def sockets():
            async with websockets.connect(
                f"{wss}/api/v1/telemetry?token={TOKEN}", ssl=context
            ) as ws:
                assert '"type":"stream"' in (await ws.recv()).replace(" ", "")
            async with websockets.connect(
                f"{wss}/view?token={TOKEN}",
                ssl=context,
                subprotocols=[f"viser-v{viser.__version__}"],
                max_size=None,
            ) as ws:
                assert isinstance(await asyncio.wait_for(ws.recv(), 30), bytes)

        asyncio.run(sockets())
    finally:
        served.close()
