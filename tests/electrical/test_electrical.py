"""Sensor transfer functions: hand-computed points, round trips, monotonicity, configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.electrical import (
    FMI_VOLTAGE_HIGH,
    FMI_VOLTAGE_LOW,
    SEED_ELECTRICAL,
    LinearTransducer,
    NtcDivider,
    electrical_from_dict,
    range_codes,
    transfer_for,
    value_limits,
)
from sfdia.errors import ConfigError
from sfdia.signals import config_from_dict, config_to_toml, load_config

BP, CT, FP = SEED_ELECTRICAL["BP"], SEED_ELECTRICAL["CT"], SEED_ELECTRICAL["FP"]


def test_linear_hand_computed_points():
    # 0.01 V/kPa through the origin: 250 kPa is 2.5 V; 0.5 V + 0.004 V/kPa: 500 kPa is 2.5 V
    assert BP.to_volts(250.0) == pytest.approx(2.5)
    assert BP.to_value(4.55) == pytest.approx(455.0)
    assert FP.to_volts([0.0, 1000.0]) == pytest.approx([0.5, 4.5])
    assert FP.to_value(0.3) == pytest.approx(-50.0)
    # ratiometric: at 4.5 V supply the output is 10 % lower
    assert FP.to_volts(500.0, supply=4.5) == pytest.approx(2.25)
    # the ADC reads 0 … 5 V only
    assert BP.to_value([-1.0, 7.0]) == pytest.approx([0.0, 500.0])


def test_ntc_hand_computed_points():
    # at 25 °C the thermistor is r25 = 2.5 kΩ: 5 V · 2500 / (2500 + 1000)
    assert CT.to_volts(25.0) == pytest.approx(5.0 * 2500 / 3500)
    assert CT.to_value(5.0 * 2500 / 3500) == pytest.approx(25.0)
    # at 90 °C: R = 2500·exp(3500·(1/363.15 − 1/298.15)) = 305.78 Ω → 5·305.78/1305.78 V
    r90 = 2500 * math.exp(3500 * (1 / 363.15 - 1 / 298.15))
    assert r90 == pytest.approx(305.78, abs=0.01)
    assert CT.to_volts(90.0) == pytest.approx(1.1709, abs=1e-4)
    assert CT.to_volts(90.0) == pytest.approx(5 * r90 / (r90 + 1000))
    # the seed's limits: 4.92 V is about −39 °C, 0.17 V about 195 °C
    lo, hi = value_limits(CT)
    assert lo == pytest.approx(-38.9, abs=0.05) and hi == pytest.approx(195.0, abs=0.05)
    # non-linear: equal temperature steps are not equal voltage steps
    v = CT.to_volts([0.0, 50.0, 100.0])
    assert abs((v[0] - v[1]) - (v[1] - v[2])) > 0.3


def test_ntc_rails_are_finite():
    t = CT.to_value([0.0, 5.0, -2.0, 9.0])
    assert np.all(np.isfinite(t))
    assert t[0] > 500 and t[1] < -80  # shorted → very hot, open → very cold
    assert t[2] == t[0] and t[3] == t[1]


@settings(max_examples=200, deadline=None)
@given(st.floats(-40.0, 190.0))
def test_ntc_round_trip(temp):
    assert float(CT.to_value(CT.to_volts(temp))) == pytest.approx(temp, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1000.0), st.floats(0.0, 1.0), st.floats(0.001, 0.1))
def test_linear_round_trip(value, offset, slope):
    # inside the ADC window (0 … supply) every voltage converts back to its value
    tf = LinearTransducer(offset_v=offset, slope_v=slope, supply_v=200.0)
    assert float(tf.to_value(tf.to_volts(value))) == pytest.approx(value, abs=1e-7)


@settings(max_examples=50, deadline=None)
@given(st.floats(100.0, 1e5), st.floats(1000.0, 5000.0), st.floats(100.0, 1e5))
def test_ntc_monotone_decreasing(r25, beta, pullup):
    tf = NtcDivider(r25_ohm=r25, beta_k=beta, pullup_ohm=pullup)
    v = tf.to_volts(np.linspace(-40.0, 150.0, 200))
    assert np.all(np.diff(v) < 0)
    assert np.all((v > 0) & (v < 5.0))


def test_linear_monotone_both_signs():
    assert np.all(np.diff(BP.to_volts(np.linspace(0, 500, 50))) > 0)
    neg = LinearTransducer(offset_v=4.5, slope_v=-0.004)
    assert np.all(np.diff(neg.to_volts(np.linspace(0, 1000, 50))) < 0)
    assert value_limits(LinearTransducer(4.5, -0.004, limits_v=(0.5, 4.5))) == pytest.approx(
        (0.0, 1000.0))


def test_range_codes():
    # BP: 5 kPa is 0.05 V (< 0.1 V), 460 kPa is 4.6 V (> 4.55 V)
    assert list(range_codes(BP, [5.0, 200.0, 460.0, np.nan])) == [FMI_VOLTAGE_LOW, 0,
                                                                  FMI_VOLTAGE_HIGH, 0]
    # CT is inverted: very cold is a high voltage
    assert list(range_codes(CT, [-45.0, 90.0, 200.0])) == [FMI_VOLTAGE_HIGH, 0, FMI_VOLTAGE_LOW]
    assert not range_codes(LinearTransducer(0.0, 0.01), [1e6]).any()


@pytest.mark.parametrize(("d", "match"), [
    ({}, r"kind: required"),
    ({"kind": "pwm"}, r"kind: required"),
    ({"kind": "linear", "offset_v": 0.5}, r"slope_v: required"),
    ({"kind": "linear", "offset_v": 0.5, "slope_v": 0.0}, r"slope_v: must be finite and not 0"),
    ({"kind": "linear", "offset_v": 0.5, "slope_v": 0.01, "beta_k": 3}, r"beta_k: unknown key"),
    ({"kind": "linear", "offset_v": 0.5, "slope_v": 0.01, "limits_v": [4.0, 1.0]}, r"limits_v"),
    ({"kind": "linear", "offset_v": 0.5, "slope_v": 0.01, "limits_v": [0.1]}, r"limits_v"),
    ({"kind": "ntc", "r25_ohm": 2500, "beta_k": -1, "pullup_ohm": 1000}, r"beta_k: must be > 0"),
    ({"kind": "ntc", "r25_ohm": "x", "beta_k": 3500, "pullup_ohm": 1000}, r"r25_ohm: expected a"),
])
def test_bad_tables_name_the_key(d, match):
    with pytest.raises(ConfigError, match=match) as exc:
        electrical_from_dict(d, "f.toml: sensors.X.electrical")
    assert str(exc.value).startswith("f.toml: sensors.X.electrical")


def test_config_table_and_toml_round_trip(hdde9):
    assert hdde9.electrical == {}  # the built-in configuration: no electrical layer
    doc = hdde9.to_dict()
    doc["sensors"]["CT"]["electrical"] = {"kind": "ntc", "r25_ohm": 2000.0, "beta_k": 3900.0,
                                          "pullup_ohm": 1500.0, "limits_v": [0.2, 4.9]}
    doc["sensors"]["BP"]["electrical"] = {"kind": "linear", "offset_v": 0.5, "slope_v": 0.008}
    cfg = config_from_dict(doc, "x.toml")
    assert isinstance(cfg["CT"].electrical, NtcDivider) and cfg["CT"].electrical.open_v == 5.0
    assert cfg["BP"].electrical.to_volts(0.0) == pytest.approx(0.5)
    assert sorted(cfg.electrical) == ["BP", "CT"]
    assert transfer_for("CT", cfg.electrical) is cfg["CT"].electrical
    assert transfer_for("FP", cfg.electrical) is FP  # falls back to the built-in figures
    with pytest.raises(ConfigError, match=r"'AT' has no electrical transfer function"):
        transfer_for("AT", cfg.electrical)
    import tomllib
    back = config_from_dict(tomllib.loads(config_to_toml(cfg)), "y.toml")
    assert back == cfg


def test_bad_table_in_config_names_file_and_sensor(hdde9):
    doc = hdde9.to_dict()
    doc["sensors"]["CT"]["electrical"] = {"kind": "ntc", "r25_ohm": 2000.0}
    with pytest.raises(ConfigError, match=r"^x\.toml: sensors\.CT\.electrical\.beta_k: required"):
        config_from_dict(doc, "x.toml")


def test_builtin_config_unchanged():
    assert config_to_toml(load_config("hdde9")).count("electrical") == 0
