"""`pipebolt linkem`: the wireless-link emulator in front of `pipebolt serve` (pipebolt/linkem.py
has the model, docs/linkem.md how to use it).

    pipebolt linkem --listen 127.0.0.1:9000 --target 127.0.0.1:8000 \\
        --latency-ms 200 --jitter-ms 100 --loss 0.05 [--rto-ms 200] \\
        [--outage-every-s 30 --outage-for-s 2] [--seed 1] [--control 127.0.0.1:9001]

Prints one JSON line `{"event": "ready", "port", "control_port"}` once it listens. SIGUSR1
starts an outage of --outage-for-s (1 s if not set); the control socket takes `outage
SECONDS`, `clear` and `stats`. SIGINT / SIGTERM: print the counters as a last JSON line, exit.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys

from .linkem import Linkem, LinkModel, host_port


def _addr(text: str) -> tuple[str, int]:
    try:
        return host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub) -> None:
    p = sub.add_parser(
        "linkem",
        help="TCP proxy emulating a wireless link (latency, jitter, loss, outages)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", type=_addr, required=True, help="HOST:PORT the clients connect to")
    p.add_argument("--target", type=_addr, required=True, help="HOST:PORT of the server")
    p.add_argument("--latency-ms", type=float, default=0.0, help="one-way delay [ms]")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="+- uniform on the delay [ms]")
    p.add_argument("--loss", type=float, default=0.0, help="probability a transmission is lost")
    p.add_argument(
        "--rto-ms",
        type=float,
        default=200.0,
        help="retransmission timeout of a lost chunk, doubled per loss [ms] (200: Linux's "
        "minimum; a kernel on a 400 ms RTT link uses ~SRTT + 4 RTTVAR)",
    )
    p.add_argument("--outage-every-s", type=float, default=0.0, help="periodic outages [s]")
    p.add_argument("--outage-for-s", type=float, default=0.0, help="length of each outage [s]")
    p.add_argument("--seed", type=int, default=None, help="reproducible loss and jitter")
    p.add_argument("--control", type=_addr, default=None, help="HOST:PORT of the control socket")


def run(args) -> int:
    try:
        model = LinkModel(
            latency_s=args.latency_ms / 1e3,
            jitter_s=args.jitter_ms / 1e3,
            loss=args.loss,
            rto_s=args.rto_ms / 1e3,
            outage_every_s=args.outage_every_s,
            outage_for_s=args.outage_for_s,
        )
    except ValueError as exc:
        print(f"pipebolt linkem: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(_serve(Linkem(args.listen, args.target, model, args.seed, args.control)))


async def _serve(proxy: Linkem) -> int:
    try:
        port, control_port = await proxy.start()
    except OSError as exc:
        print(f"pipebolt linkem: cannot listen: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"event": "ready", "port": port, "control_port": control_port}), flush=True)
    done = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, done.set)
    on_demand = proxy.model.outage_for_s or 1.0
    loop.add_signal_handler(signal.SIGUSR1, proxy.outages.start, on_demand)
    await done.wait()
    await proxy.close()
    print(json.dumps({"event": "exit", **proxy.summary()}), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m pipebolt.linkem_cmd ...`: the same without the rest of the CLI's imports."""
    p = argparse.ArgumentParser(prog="python -m pipebolt.linkem_cmd", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
