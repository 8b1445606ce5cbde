"""The `pipebolt` command. Each subcommand lives in its own module with `register(subparsers)`."""

from __future__ import annotations

import argparse
import importlib
import sys

from .logs import add_log_level_option, configure

# module name -> it defines register(subparsers) that adds its parser and sets `func(args) -> int`
SUBCOMMANDS = [
    "pipebolt.demo_cmd",
    "pipebolt.calibrate_cmd",
    "pipebolt.campaign_cmd",
    "pipebolt.serve_cmd",
    "pipebolt.token_cmd",
    "pipebolt.bench_cmd",
    "pipebolt.ethercat_cmd",
    "pipebolt.vbus_cmd",
    "pipebolt.linkem_cmd",
    "pipebolt.replay_cmd",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pipebolt",
        description="Force-controlled pipeline bolt fastening: simulator, controller, console.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    # --log-level before or after the subcommand's name; the subcommand's one (default left
    # unset, so it does not overwrite the top-level one) wins when both are given
    add_log_level_option(parser)
    for subparser in sub.choices.values():
        add_log_level_option(subparser, default=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure(args.log_level)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
