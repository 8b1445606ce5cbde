"""The /view/ proxy's signed tickets (server/view_clients.py): what a ticket carries across
to the view's process, and every way a ticket is refused (the smallest role, never LOCAL's)."""

from __future__ import annotations

import pytest

from pipebolt.tokens_file import Role
from server.view_clients import REFUSED, TICKET_PREFIX, TICKET_TTL_S, Ticket, Tickets


class Clock:
    def __init__(self) -> None:
        self.now = 1_000_000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def tickets():
    return Tickets(b"s" * 32, clock=Clock())


def path(ticket: str) -> str:
    return TICKET_PREFIX + ticket


def test_a_ticket_carries_its_fields_to_another_holder_of_the_secret(tickets):
    text = tickets.issue("embedded", "key0123456", Role.OPERATOR, "olga", "10.0.0.7")
    other = Tickets(b"s" * 32, clock=tickets.clock)  # the view's process
    got = other.lookup(path(text) + "?x=1")
    assert got == Ticket("embedded", "key0123456", Role.OPERATOR, "olga", "10.0.0.7", text)


def test_forged_malformed_or_foreign_tickets_are_refused(tickets):
    text = tickets.issue("standalone", "", Role.ENGINEER, "erin")
    payload, _, signature = text.partition(".")
    assert tickets.lookup(path(payload + "." + signature[::-1])) is REFUSED
    assert Tickets(b"t" * 32, clock=tickets.clock).lookup(path(text)) is REFUSED
    for bad in ("", ".", "abc", "!!!.???", payload, "e30." + signature):
        assert tickets.lookup(path(bad)) is REFUSED, bad
    assert REFUSED.role == Role.VIEWER  # never the engineer role of a local client


def test_expiry_and_revocation(tickets):
    text = tickets.issue("standalone", "", Role.OPERATOR, "olga")
    tickets.clock.now += TICKET_TTL_S - 0.01
    assert tickets.lookup(path(text)).who == "olga"
    tickets.clock.now += 0.02
    assert tickets.lookup(path(text)) is REFUSED  # too late to open a socket with it
    assert tickets.verify(text, fresh=False).who == "olga"  # a click on its open panel
    tickets.revoke(text)  # the socket closed
    assert tickets.verify(text, fresh=False) is REFUSED


def test_paths_without_the_prefix_are_not_tickets(tickets):
    assert tickets.lookup(None) is None and tickets.lookup("/") is None
    with pytest.raises(ValueError, match="must be one of embedded, standalone"):
        tickets.issue("popup", "", Role.VIEWER, "vic")
