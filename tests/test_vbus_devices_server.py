"""The emulator process's set-up that needs no network: the slaves' power-on SM watchdog."""

from __future__ import annotations

import pytest

from backends.vbus.axia80 import Axia80
from backends.vbus.esc import Esc
from backends.vbus.server import set_sm_watchdog


@pytest.mark.parametrize("ms, ns", [(100.0, 100_000_000), (50.0, 50_000_000), (0.0, 0)])
def test_sm_watchdog_preset(ms, ns):
    esc = Esc(Axia80(), name="Axia80-M20", dc=False)
    set_sm_watchdog(esc, ms)
    assert esc.watchdog_ns() == ns


def test_sm_watchdog_range():
    with pytest.raises(ValueError, match="outside"):
        set_sm_watchdog(Esc(Axia80(), name="Axia80-M20"), 10_000.0)
