"""Bring-up errors (issue 8 item 4): missing interface, missing privileges, no slave, wrong
count or identity. The happy path runs against the virtual bus in test_ethercat_vbus.py; the
fake master here only plays buses that are wrong, which the virtual bus does not offer."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pysoem
import pytest

from backends.ethercat import EtherCATBackend, bringup
from backends.ethercat.config import load_ethercat_config
from controller.errors import BackendError

CFG = load_ethercat_config()
ROOT = os.geteuid() == 0


class FakeSlave:
    def __init__(self, man, pid, rev, name):
        self.man, self.id, self.rev, self.name = man, pid, rev, name
        self.state, self.al_status = 2, 0


class FakeMaster:
    """Answers config_init with a given result and slave list; records close()."""

    def __init__(self, found, slaves=()):
        self.found, self.slaves, self.closed = found, list(slaves), False

    def open(self, ifname):
        self.ifname = ifname

    def config_init(self):
        return self.found

    def read_state(self):
        return 2

    def close(self):
        self.closed = True


def good_slaves():
    return [FakeSlave(c.vendor_id, c.product_code, c.revision or 0, "x") for c in CFG.slaves]


def backend_with(master):
    iface = "lo"  # exists everywhere; the fake master never touches it
    b = EtherCATBackend(CFG, iface, np.ones(6), master_factory=lambda: master)
    return b


@pytest.fixture
def raw_ok(monkeypatch):
    monkeypatch.setattr(bringup, "check_raw_socket", lambda ifname: None)


def test_missing_interface_lists_the_ones_there():
    with pytest.raises(
        BackendError, match=r"network interface 'nope0' not found; interfaces here:.*lo"
    ):
        bringup.check_interface("nope0")
    with pytest.raises(BackendError, match="no network interface given: pass --ifname"):
        bringup.check_interface("")


@pytest.mark.skipif(ROOT and shutil.which("setpriv") is None, reason="root without setpriv")
def test_missing_privileges_say_how_to_grant_them():
    """A real raw socket without CAP_NET_RAW (as root: dropped with setpriv), not a fake."""
    code = "from backends.ethercat import bringup; bringup.open_master('lo')"
    cmd = [sys.executable, "-c", code]
    if ROOT:
        cmd = ["setpriv", "--bounding-set=-net_raw", "--inh-caps=-net_raw", *cmd]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=os.getcwd(), timeout=60)
    assert r.returncode != 0
    assert "needs root or the CAP_NET_RAW capability" in r.stderr
    assert "sudo setcap cap_net_raw,cap_net_admin+ep $(readlink -f .venv/bin/python)" in r.stderr


@pytest.mark.parametrize(
    ("found", "text"),
    [
        (-1, "no frame came back \\(config_init returned -1\\)"),
        (0, "the discovery frame came back unprocessed"),
    ],
)
def test_no_slave_answering(raw_ok, found, text):
    m = FakeMaster(found)
    with pytest.raises(BackendError, match="no EtherCAT slave answered on 'lo': " + text):
        backend_with(m).configure()
    assert m.closed


def test_wrong_identity_names_position_found_and_expected(raw_ok):
    slaves = good_slaves()
    slaves[2] = FakeSlave(0x6A, 0x00524D48, 0x00010000, "RGM Joint Module")
    m = FakeMaster(7, slaves)
    with pytest.raises(BackendError) as info:
        backend_with(m).configure()
    msg = str(info.value)
    assert (
        "position 3: found vendor 0x0000006A product 0x00524D48 revision 0x00010000 "
        "('RGM Joint Module'), expected vendor 0x0000006A product 0x00524D47 revision "
        "0x00010000 (a3)" in msg
    )
    assert "position 1" not in msg and m.closed


def test_wrong_count_names_the_missing_position(raw_ok):
    m = FakeMaster(6, good_slaves()[:6])
    with pytest.raises(BackendError) as info:
        backend_with(m).configure()
    msg = str(info.value)
    assert "found 6 slaves, expected 9" in msg
    assert "position 7: nothing found, expected vendor 0x00000732 product 0x26483053" in msg
    assert "position 8: nothing found, expected vendor 0x00000002 product 0x07D83052" in msg


def test_swapped_io_terminals_are_named(raw_ok):
    """The gripper's EL2008 and EL1008 plugged in the wrong order: both positions named."""
    slaves = good_slaves()
    slaves[7], slaves[8] = slaves[8], slaves[7]
    with pytest.raises(BackendError) as info:
        backend_with(FakeMaster(9, slaves)).configure()
    msg = str(info.value)
    assert "position 8: found vendor 0x00000002 product 0x03F03052" in msg
    assert "expected vendor 0x00000002 product 0x07D83052 any revision (do)" in msg
    assert "position 9: found vendor 0x00000002 product 0x07D83052" in msg


def test_extra_slave_is_named(raw_ok):
    slaves = [*good_slaves(), FakeSlave(2, 0x044C2C52, 0x00110000, "EK1100")]
    with pytest.raises(
        BackendError, match=r"position 10: found vendor 0x00000002 .* not configured"
    ):
        backend_with(FakeMaster(10, slaves)).configure()


def test_read_and_write_refused_before_configure():
    b = backend_with(FakeMaster(7))
    with pytest.raises(BackendError, match="read\\(\\) needs state active, not unconfigured"):
        b.read()
    with pytest.raises(BackendError, match="activate\\(\\) needs state inactive or fault"):
        b.activate()


def test_scan_command_reports_errors_with_exit_code_2(capsys):
    from pipebolt.cli import main

    assert main(["ethercat", "scan", "--ifname", "nope0"]) == 2
    assert "pipebolt ethercat scan: network interface 'nope0' not found" in capsys.readouterr().err


def test_coe_emergency_becomes_a_readable_warning():
    seen = []
    on = bringup._emergency_logger(3, "a3", seen.append)
    on(pysoem.Emergency(3, 0x2310, 0x03, 0, 0, 0))
    assert seen == [
        "position 3 (a3): CoE emergency 0x2310 continuous over-current, error register 0x03"
    ]
