"""Sensor configuration: the built-in hdde9, validation of every mistake, TOML round trip."""

from __future__ import annotations

import pytest

from sfdia.errors import ConfigError
from sfdia.signals import builtin_configs, config_from_dict, config_to_toml, load_config


def test_hdde9_is_the_seeds_nine_sensors(hdde9):
    assert hdde9.names == ["AT", "BP", "OP", "OT", "CT", "FP", "BT", "RPM", "VTS"]
    assert hdde9.monitored == ["BP", "CT", "FP"]
    assert hdde9["BP"].unit == "kPa" and hdde9["BP"].spn == 102
    assert hdde9["CT"].spn == 110 and hdde9["RPM"].spn == 190
    assert "hdde9" in builtin_configs()


def _doc(**sensor):
    base = {"unit": "kPa", "range": [0.0, 10.0], "role": "monitored"}
    base.update(sensor)
    return {"config": {"name": "x"}, "sensors": {"A": base, "B": {"unit": "u", "range": [0, 1]}}}


@pytest.mark.parametrize(
    ("sensor", "match"),
    [
        ({"unit": ""}, r"sensors\.A\.unit"),
        ({"range": [5.0]}, r"sensors\.A\.range.*\[low, high\]"),
        ({"range": [5.0, 1.0]}, r"low must be below high"),
        ({"range": ["a", 1.0]}, r"range\[0\].*number"),
        ({"role": "watched"}, r"role.*allowed: monitored, trusted"),
        ({"spn": -3}, r"spn"),
        ({"colour": "red"}, r"sensors\.A\.colour.*unknown key"),
    ],
)
def test_every_mistake_names_file_key_and_allowed_values(sensor, match):
    with pytest.raises(ConfigError, match=match) as exc:
        config_from_dict(_doc(**sensor), "my.toml")
    assert str(exc.value).startswith("my.toml: ")


def test_structure_errors():
    with pytest.raises(ConfigError, match="unknown section"):
        config_from_dict({"sensor": {}}, "f.toml")
    with pytest.raises(ConfigError, match="no sensor has role = \"monitored\""):
        config_from_dict({"sensors": {"A": {"unit": "u", "range": [0, 1]}}}, "f.toml")
    with pytest.raises(ConfigError, match="trusted"):
        config_from_dict({"sensors": {"A": {"unit": "u", "range": [0, 1], "role": "monitored"}}}, "f")


def test_load_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r"built-in: .*hdde9"):
        load_config("nonexistent")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors.A\nunit=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_unknown_sensor_lookup_lists_known(hdde9):
    with pytest.raises(ConfigError, match=r"unknown sensor 'XX'.*AT, BP"):
        hdde9.index("XX")


def test_toml_round_trip(hdde9, tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(config_to_toml(hdde9))
    back = load_config(p)
    assert back.sensors == hdde9.sensors and back.name == hdde9.name
