import logging

import pytest

from pipebolt.cli import build_parser
from pipebolt.logs import configure, current_level

SUBCOMMANDS = ["demo", "calibrate --from-csv x.csv", "campaign", "serve", "bench"]


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_takes_log_level_before_or_after_its_name(command) -> None:
    parser = build_parser()
    argv = command.split()
    assert parser.parse_args(argv).log_level == "info"
    assert parser.parse_args(["--log-level", "debug", *argv]).log_level == "debug"
    assert parser.parse_args([*argv, "--log-level", "WARNING"]).log_level == "warning"
    both = ["--log-level", "debug", *argv, "--log-level", "error"]
    assert parser.parse_args(both).log_level == "error"  # the later, the subcommand's, wins


def test_unknown_level_is_refused(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "--log-level", "loud"])
    assert "invalid choice: 'loud'" in capsys.readouterr().err


def test_configure_filters_by_level_and_writes_to_the_current_stderr(capsys) -> None:
    log = logging.getLogger("pipebolt.test")
    try:
        configure("warning")
        assert current_level() == "warning"
        log.info("not shown")
        log.warning("shown")
        configure("debug")  # again: replaces the handler, does not add a second one
        log.debug("details")
        assert capsys.readouterr().err == (
            "WARNING pipebolt.test: shown\nDEBUG pipebolt.test: details\n"
        )
    finally:
        configure()
