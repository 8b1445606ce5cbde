"""config/ethercat.toml loads; bad values are refused with the file, field, value and what is
allowed; unknown keys are refused."""

import tomllib

import pytest

from backends.ethercat.config import DEFAULT_PATH, load_ethercat_config, parse_ethercat_config
from controller.errors import ConfigError


def base() -> dict:
    return tomllib.loads(DEFAULT_PATH.read_text())


def test_default_file_describes_the_cell():
    cfg = load_ethercat_config()
    names = [s.name for s in cfg.slaves]
    assert names == ["a1", "a2", "a3", "a4", "a5", "a6", "ft", "do", "di"]
    assert all(j.vendor_id == 0x6A and j.product_code == 0x00524D47 for j in cfg.joints)
    assert (cfg.sensor.vendor_id, cfg.sensor.product_code) == (0x732, 0x26483053)
    assert cfg.cycle_s == 0.001 and cfg.dc is False
    do, di = cfg.slaves[7:]
    assert (do.role, do.vendor_id, do.product_code) == ("digital_out", 2, 0x07D83052)  # EL2008
    assert (di.role, di.vendor_id, di.product_code) == ("digital_in", 2, 0x03F03052)  # EL1008
    g = cfg.gripper
    assert (g.valve, g.valve_channel, g.closed_sensor, g.closed_sensor_channel) == (
        "do",
        1,
        "di",
        1,
    )
    # spring-closing: the valve off holds the bolt (power-on, SAFE-OP, SM watchdog)
    assert g.valve_energized == "open" and g.valve_bit(True) is False and g.valve_bit(False)
    assert g.holding_force_N is None


def test_gripper_is_optional_and_checked():
    d = base()
    del d["gripper"]
    d["slaves"] = d["slaves"][:7]
    assert parse_ethercat_config(d).gripper is None  # a bus without a gripper
    d = base()
    d["gripper"]["valve"] = "di"
    bad(d, "gripper.valve = 'di' must name a slave with role 'digital_out'; those are: ['do']")
    d = base()
    d["gripper"]["closed_sensor"] = "nope"
    bad(d, "gripper.closed_sensor = 'nope' must name a slave with role 'digital_in'")
    d = base()
    d["gripper"]["valve_channel"] = 9
    bad(d, "gripper.valve_channel = 9: slave 'do' has 8")
    d = base()
    d["gripper"]["valve_energized"] = "maybe"
    bad(d, "gripper.valve_energized = 'maybe'")
    d = base()
    d["gripper"]["valve_energized"] = "close"
    g = parse_ethercat_config(d).gripper
    assert g.valve_bit(True) is True and g.valve_bit(False) is False


def bad(data, *patterns):
    with pytest.raises(ConfigError) as info:
        parse_ethercat_config(data, "cell.toml")
    msg = str(info.value)
    assert msg.startswith("cell.toml: invalid EtherCAT configuration")
    for p in patterns:
        assert p in msg, msg


def test_unknown_keys_refused():
    d = base()
    d["cycle_ms"] = 1
    d["slaves"][0]["gear"] = 100
    bad(d, "cycle_ms: unknown key (value 1)", "slaves.0.gear: unknown key (value 100)")


def test_field_errors_name_field_value_and_allowed():
    d = base()
    d["slaves"][1]["sign"] = 0
    d["slaves"][2]["gear_ratio"] = -101
    d["cycle_s"] = 0.5
    d["slaves"][6]["vendor_id"] = -1
    bad(
        d,
        "slaves.1.sign = 0: Input should be 1 or -1",
        "slaves.2.gear_ratio = -101: Input should be greater than 0",
        "cycle_s = 0.5: Input should be less than or equal to 0.01",
        "slaves.6.vendor_id = -1: Input should be greater than or equal to 0",
    )


def test_roles():
    d = base()
    d["slaves"][0]["role"] = "servo"
    bad(
        d,
        "slaves.0.role = 'servo': allowed roles are 'joint', 'ft_sensor', 'digital_out', "
        "'digital_in'",
    )
    d = base()
    del d["slaves"][0]["role"]
    bad(d, "slaves.0: the key 'role' is missing")


def test_whole_file_checks():
    d = base()
    d["slaves"][1]["name"] = "a1"
    bad(d, "slave names must be unique; repeated: a1")
    d = base()
    d["slaves"].append(dict(d["slaves"][6], name="ft2"))
    bad(d, "at most one ft_sensor slave")
    d = base()
    d["dc_shift_s"] = 0.002
    bad(d, "dc_shift_s = 0.002 must be below cycle_s = 0.001")


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_ethercat_config(tmp_path / "nope.toml")
    p = tmp_path / "x.toml"
    p.write_text("cycle_s = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_ethercat_config(p)


def test_vbus_file_is_the_cell_with_a_shared_machine_tolerance():
    """config/ethercat-vbus.toml = config/ethercat.toml but for wkc_error_cycles (30, not 3)
    and loop_stall_s (0.25, not 0.02)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "config"
    cell = load_ethercat_config(root / "ethercat.toml")
    vbus = load_ethercat_config(root / "ethercat-vbus.toml")
    assert cell.wkc_error_cycles == 3 and vbus.wkc_error_cycles == 30
    assert cell.loop_stall_s == 0.02 and vbus.loop_stall_s == 0.25
    assert vbus.model_copy(update={"wkc_error_cycles": 3, "loop_stall_s": 0.02}) == cell

    def settings(name: str) -> list[str]:
        lines = (root / name).read_text().splitlines()
        body = [re.sub(r"\s*#.*$", "", ln) for ln in lines if not ln.startswith("#")]
        tolerances = ("wkc_error_cycles", "loop_stall_s")
        return [ln for ln in body if ln and not ln.startswith(tolerances)]

    assert settings("ethercat-vbus.toml") == settings("ethercat.toml")
