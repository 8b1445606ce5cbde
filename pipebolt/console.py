"""`pipebolt demo` with the operator console: `pipebolt serve`, then one run started at once."""

from __future__ import annotations

import argparse
import os
import secrets
from pathlib import Path

from .link import request_sync
from .serve_cmd import serve, write_app_config


def run_console_demo(app, args) -> int:
    """Start the controller and the server, send `start` once the controller answers, print
    where to look. app: the validated configuration with the demo's overrides."""
    data_dir = Path(getattr(args, "data_dir", None) or args.out)
    data_dir.mkdir(parents=True, exist_ok=True)
    token = (
        getattr(args, "token", None)
        or os.environ.get("PIPEBOLT_TOKEN")
        or secrets.token_urlsafe(18)
    )
    opts = argparse.Namespace(
        backend=getattr(args, "backend", "sim"),
        ifname=getattr(args, "ifname", None),
        ethercat_config=getattr(args, "ethercat_config", None),
        host=getattr(args, "host", "127.0.0.1"),
        api_port=getattr(args, "api_port", 8000),
        viser_port=getattr(args, "viser_port", 8080),
        tls_cert=getattr(args, "tls_cert", None),
        tls_key=getattr(args, "tls_key", None),
        data_dir=data_dir,
        token=token,
    )
    config = write_app_config(app, data_dir)
    start_args = {} if args.seed is None else {"seed": args.seed}

    def on_ready(ctl) -> None:
        r = request_sync(ctl.url, "start", start_args, timeout=10.0)
        if r.get("ok"):
            print(
                f"pipebolt demo: run {r['data'].get('run_id')} started "
                "(calibration, then the assembly)",
                flush=True,
            )
        else:
            print(f"pipebolt demo: start refused: {r.get('error')}", flush=True)
        base = f"{'https' if opts.tls_cert else 'http'}://{opts.host}:{opts.api_port}"
        print(
            f"\n  dashboard  {base}/#token={token}\n"
            f"  3D view    {base}/view/\n"
            f"  API docs   {base}/docs\n"
            f"  token      {token}\n  (Ctrl-C stops the arm and both processes)\n",
            flush=True,
        )

    try:
        return serve(opts, config, on_ready)
    finally:
        config.unlink(missing_ok=True)
