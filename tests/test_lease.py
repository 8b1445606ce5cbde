"""The operator-link lease on a fake clock, and the server's rate-limited forwarding."""

from __future__ import annotations

import asyncio
import math

import pytest

from pipebolt.lease import Lease
from server.lease import LeaseForwarder, audit_link_event


def test_an_unarmed_lease_never_expires():
    lease = Lease(1.0, "hold")
    assert not lease.expired(1e6)
    assert lease.view(0.0)["age_s"] is None and not lease.view(0.0)["armed"]


def test_arming_gives_a_full_timeout_of_grace():
    lease = Lease(1.0, "hold")
    lease.arm(100.0)  # never renewed before: the run's start counts as one
    assert not lease.expired(101.0)
    assert lease.expired(101.001)


def test_renewals_keep_it_alive_and_it_expires_after_timeout_from_the_last():
    lease = Lease(1.0, "hold")
    lease.arm(0.0)
    for k in range(1, 40):
        lease.renew(0.25 * k, "op")
        assert not lease.expired(0.25 * k + 0.999)
    last = 0.25 * 39
    assert not lease.expired(last + 1.0)
    assert lease.expired(last + 1.0 + 1e-6)
    assert lease.view(last + 0.5)["age_s"] == pytest.approx(0.5)
    assert lease.view(last)["last_by"] == "op" and lease.renewals == 39


def test_a_trip_is_reported_once_until_the_next_renewal():
    lease = Lease(0.5, "continue")
    lease.arm(0.0)
    assert lease.expired(0.6)
    lease.trip(0.6, {"kind": "link_lost"})
    assert not lease.expired(0.7) and not lease.expired(10.0)
    assert not lease.restored()
    lease.renew(10.5)
    assert lease.restored() and not lease.restored()
    assert not lease.expired(10.9) and lease.expired(11.1)
    assert lease.view(11.1)["last_loss"] == {"kind": "link_lost"}


def test_disarm_and_rearm():
    lease = Lease(1.0, "hold")
    lease.arm(0.0)
    lease.disarm()
    assert not lease.expired(5.0)
    lease.arm(5.0)  # a resume: grace again
    assert not lease.expired(5.9) and lease.expired(6.01)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_a_timeout_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match="link_timeout_s"):
        Lease(bad, "hold")


class FakeLink:
    connected = True

    def __init__(self):
        self.sent: list[tuple[str, dict]] = []

    async def notify(self, cmd, args=None):
        self.sent.append((cmd, args))
        return True


def test_the_server_forwards_at_most_one_renewal_per_interval():
    now = [0.0]

    async def settle():
        for _ in range(5):  # the forwarder's callbacks and sends run on the loop
            await asyncio.sleep(0)

    async def main():
        link = FakeLink()
        fwd = LeaseForwarder(min_interval_s=0.05, clock=lambda: now[0])
        fwd("before binding")  # dropped: no link yet
        fwd.bind(asyncio.get_running_loop(), link)
        for k in range(100):  # a burst within 50 ms: one goes out
            now[0] = 1.0 + k * 0.0004
            fwd(type("Identity", (), {"name": "alice"})())
        await settle()
        assert link.sent == [("renew", {"who": "alice"})]
        now[0] = 1.05
        await asyncio.to_thread(fwd, "bob")  # from another thread, like a sync dependency
        await settle()
        assert link.sent[-1] == ("renew", {"who": "bob"}) and len(link.sent) == 2
        link.connected = False
        now[0] = 2.0
        fwd("carol")  # the link is down: nothing to send on
        await settle()
        assert len(link.sent) == 2

    asyncio.run(main())


class FakeAudit:
    def __init__(self):
        self.rows: list[dict] = []

    def record(self, **row):
        self.rows.append(row)


def test_link_events_go_to_the_audit_log_and_nothing_else_does():
    state = type("State", (), {})()
    audit_link_event(state, {"type": "event", "kind": "link_lost"})  # no audit log: nothing
    state.audit = FakeAudit()
    audit_link_event(state, {"type": "event", "kind": "run_started", "run_id": 1})
    audit_link_event(
        state,
        {"type": "event", "kind": "link_lost", "run_id": 3, "action": "hold", "age_s": 1.001},
    )
    (row,) = state.audit.rows
    assert row["who"] == "controller" and row["route"] == "event:link_lost"
    assert "run 3" in row["detail"] and "action=hold" in row["detail"]
