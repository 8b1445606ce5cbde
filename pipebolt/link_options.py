"""--link-timeout and --on-link-loss: the operator-link watchdog's configuration
(controller.operator_link) from the command line of `pipebolt serve`, which passes them on to
its controller process."""

from __future__ import annotations

import argparse

LINK_ACTIONS = ("hold", "retract", "continue")


def add_link_options(p: argparse.ArgumentParser) -> None:
    """--link-timeout and --on-link-loss: controller.operator_link of the configuration, from
    the command line (`pipebolt serve` passes them on)."""
    p.add_argument(
        "--link-timeout",
        type=float,
        default=None,
        metavar="S",
        help="operator-link watchdog: no renewal for S seconds while a run moves the arm is a "
        "lost link (default: controller.operator_link.link_timeout_s, 1 s; allowed 0.1-60)",
    )
    p.add_argument(
        "--on-link-loss",
        choices=LINK_ACTIONS,
        default=None,
        help="what a lost operator link does (default: controller.operator_link.on_link_loss, "
        "hold)",
    )


def link_argv(args: argparse.Namespace) -> list[str]:
    """The link options of args as a command line (for the controller process)."""
    out = []
    if getattr(args, "link_timeout", None) is not None:
        out += ["--link-timeout", repr(args.link_timeout)]
    if getattr(args, "on_link_loss", None) is not None:
        out += ["--on-link-loss", args.on_link_loss]
    return out


def with_link_options(app, args: argparse.Namespace):
    """app with the command line's link options applied, validated as the configuration file
    is; ConfigError names the option and what is allowed."""
    from pydantic import ValidationError

    from controller.config import OperatorLinkConfig
    from controller.errors import ConfigError

    update = {}
    if getattr(args, "link_timeout", None) is not None:
        update["link_timeout_s"] = args.link_timeout
    if getattr(args, "on_link_loss", None) is not None:
        update["on_link_loss"] = args.on_link_loss
    if not update:
        return app
    try:
        link = OperatorLinkConfig(**{**app.controller.operator_link.model_dump(), **update})
    except ValidationError as exc:
        e = exc.errors()[0]
        option = "--link-timeout" if e["loc"][0] == "link_timeout_s" else "--on-link-loss"
        raise ConfigError(f"{option} = {e['input']!r}: {e['msg'].lower()}") from None
    controller = app.controller.model_copy(update={"operator_link": link})
    return app.model_copy(update={"controller": controller})
