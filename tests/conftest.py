"""Shared fixtures: the real configuration files and a way to run the simulator quickly.
Shared plain helpers (not fixtures) are in helpers.py."""

from __future__ import annotations

import pytest

from pipebolt.rig import build_rig, load_kinematics
from pipebolt.settings import load_config, with_updates


@pytest.fixture(scope="session")
def app():
    return load_config()


@pytest.fixture(scope="session")
def kin(app):
    return load_kinematics(app)


@pytest.fixture
def make_rig(app, kin):
    """make_rig(sim={...}, controller={...}) -> a Rig on the simulator with those overrides."""

    def make(sim: dict | None = None, controller: dict | None = None, record: bool = True):
        a = app
        if sim:
            a = a.model_copy(update={"sim": with_updates(a.sim, sim)})
        if controller:
            a = a.model_copy(update={"controller": with_updates(a.controller, controller)})
        return build_rig(a, record=record, kin=kin)

    return make
