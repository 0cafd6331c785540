"""Hand-backs recorded and listed; physical bounds on the accommodated output."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.scheme import Scheme, SchemeSettings
from sfdia.scheme.trace import hand_back_lines, hand_back_summary
from sfdia.signals import (
    BoundCondition,
    EstimateBound,
    SensorConfig,
    config_from_dict,
    config_to_toml,
)


def _frame(n: int) -> np.ndarray:
    S = np.empty((n, 4))
    S[:, 0] = 50.0
    S[:, 1] = 40.0
    S[:, 2] = 500.0
    S[:, 3] = 500.0
    return S


def _with_bounds(model, **bounds):
    """The model with M1's estimate bounds set (keyword: estimate_min / estimate_max)."""
    cfg = model.config
    sensors = tuple(dataclasses.replace(s, **bounds) if s.name == "M1" else s for s in cfg.sensors)
    model.config = SensorConfig(cfg.name, sensors)
    return model


def test_hand_backs_are_flagged_counted_and_listed(const_model):
    """M1 latched at +100; X1 outside its training range for samples 300..399: exactly those 100
    samples are one hand-back stretch of M1 (latched, reading − estimate = +100), in batch and
    streaming alike."""
    const_model.span[0] = 50.0
    S = _frame(600)
    S[100:, 2] += 100.0
    S[300:400, 0] = 60.0
    st = SchemeSettings(warmup_s=0.0, t_persist_s=2.0, domain_margin=0.1, eta_online=0.0,
                        online_learning=False)
    tr = Scheme(const_model, st).run(S)
    assert tr.handed_back is not None
    np.testing.assert_array_equal(np.flatnonzero(tr.handed_back[:, 0]), np.arange(300, 400))
    assert not tr.handed_back[:, 1].any()
    (hb,) = tr.hand_backs()
    assert (hb.sensor, hb.samples, hb.latched) == ("M1", 100, True)
    assert hb.t_start == pytest.approx(30.0) and hb.t_end == pytest.approx(39.9)
    assert hb.max_deviation == pytest.approx(100.0)
    summ = hand_back_summary(tr.hand_backs())
    assert summ["count"] == 1 and summ["samples"] == 100 and summ["per_sensor"]["M1"] == {
        "stretches": 1, "samples": 100}
    lines = hand_back_lines(tr.hand_backs(), {"M1": "kPa"})
    assert "1 stretch(es), 100 sample(s)" in lines[0] and "M1: 30.0–39.9 s" in lines[1]
    assert "+100 kPa" in lines[1]
    # the result file of `sfdia evaluate` carries the same, beside the contract's fields
    from sfdia.evaluation.results import build_result, dumps

    res = build_result(tr, [], None)
    assert res["hand_backs"] == summ and '"hand_backs"' in dumps(res)
    # streaming gives the same flags
    sc = Scheme(const_model, st)
    flags = np.array([sc.step(S[r], r / 10.0)[1].handed_back for r in range(600)])
    np.testing.assert_array_equal(flags, tr.handed_back)
    # no hand-back without the domain check
    off = Scheme(const_model, st.with_(domain_margin=0.0)).run(S)
    assert not off.handed_back.any() and off.hand_backs() == []


def test_constant_bounds_clamp_only_the_accommodated_output(const_model):
    """The estimate of M1 is 500 (constant model); bounds [520, 560] clamp V to 520 while M1 is
    replaced, never the healthy reading (490 < 520 before the fault), never A itself."""
    model = _with_bounds(copy.deepcopy(const_model),
                         estimate_min=EstimateBound(520.0), estimate_max=EstimateBound(560.0))
    S = _frame(300)
    S[:, 2] = 490.0
    S[100:, 2] = 900.0  # fails
    st = SchemeSettings(warmup_s=0.0, t_persist_s=2.0, domain_margin=0.0, online_learning=False)
    tr = Scheme(model, st).run(S)
    assert tr.AE[150:, 0].all() and not tr.AE[:100, 0].any()
    np.testing.assert_array_equal(tr.V[:100, 2], 490.0)  # healthy: the reading, below the floor
    np.testing.assert_array_equal(tr.V[150:, 2], 520.0)  # accommodated: 500 clamped up to 520
    np.testing.assert_allclose(tr.A[150:, 0], 500.0)  # the estimate itself is not changed
    top = _with_bounds(copy.deepcopy(const_model),
                       estimate_max=EstimateBound(450.0))
    np.testing.assert_array_equal(Scheme(top, st).run(S).V[150:, 2], 450.0)
    # the same in streaming
    sc = Scheme(model, st)
    V = np.array([sc.step(S[r], r / 10.0)[0] for r in range(300)])
    np.testing.assert_array_equal(V, tr.V)


def test_a_bound_relative_to_another_sensor_follows_it(const_model):
    """estimate_min = "X1 + 480": the floor is X1's value + 480 at each sample (X1 = 50 → 530,
    X1 = 30 → 510); the default (no bounds) leaves V = A = 500."""
    model = _with_bounds(copy.deepcopy(const_model),
                         estimate_min=EstimateBound(480.0, "X1"))
    S = _frame(300)
    S[100:, 2] = 900.0
    S[200:, 0] = 30.0
    st = SchemeSettings(warmup_s=0.0, t_persist_s=2.0, domain_margin=0.0, online_learning=False)
    tr = Scheme(model, st).run(S)
    np.testing.assert_array_equal(tr.V[150:200, 2], 530.0)
    np.testing.assert_array_equal(tr.V[200:, 2], 510.0)
    free = Scheme(copy.deepcopy(const_model), st).run(S)
    np.testing.assert_allclose(free.V[150:, 2], 500.0)


def test_a_conditional_bound_holds_only_while_its_condition_does(const_model):
    """estimate_min = "520 when X2 > 45": no floor while X2 = 40 (V = A = 500), 520 once X2 = 50;
    with "else X1 + 455" the floor is X1 + 455 = 505 while the condition fails; the same in
    streaming."""
    S = _frame(300)
    S[100:, 2] = 900.0  # M1 fails
    S[200:, 1] = 50.0  # X2 crosses the level
    st = SchemeSettings(warmup_s=0.0, t_persist_s=2.0, domain_margin=0.0, online_learning=False)
    cond = BoundCondition("X2", ">", 45.0)
    only = _with_bounds(copy.deepcopy(const_model), estimate_min=EstimateBound(520.0, when=cond))
    tr = Scheme(only, st).run(S)
    assert tr.AE[150:, 0].all()
    np.testing.assert_allclose(tr.V[150:200, 2], 500.0)
    np.testing.assert_array_equal(tr.V[200:, 2], 520.0)
    both = _with_bounds(copy.deepcopy(const_model), estimate_min=EstimateBound(
        480.0, "X1", when=cond, otherwise=EstimateBound(455.0, "X1")))
    tr2 = Scheme(both, st).run(S)
    np.testing.assert_array_equal(tr2.V[150:200, 2], 505.0)
    np.testing.assert_array_equal(tr2.V[200:, 2], 530.0)
    # an upper bound "below" a level: V ≤ 480 while X2 < 45, no ceiling after
    low = BoundCondition("X2", "<", 45.0)
    top = _with_bounds(copy.deepcopy(const_model), estimate_max=EstimateBound(480.0, when=low))
    tr3 = Scheme(top, st).run(S)
    np.testing.assert_array_equal(tr3.V[150:200, 2], 480.0)
    np.testing.assert_allclose(tr3.V[200:, 2], 500.0)
    sc = Scheme(both, st)
    V = np.array([sc.step(S[r], r / 10.0)[0] for r in range(300)])
    np.testing.assert_array_equal(V, tr2.V)


def test_conditional_bounds_parse_round_trip_and_refuse_mistakes():
    doc = _doc(estimate_min="AP + 10 when N > 600 else AP - 5", estimate_max="450 when N < 800")
    doc["sensors"]["N"] = {"unit": "rpm", "range": [0, 3000]}
    cfg = config_from_dict(doc)
    assert cfg["BP"].estimate_min == EstimateBound(
        10.0, "AP", when=BoundCondition("N", ">", 600.0), otherwise=EstimateBound(-5.0, "AP"))
    assert cfg["BP"].estimate_max == EstimateBound(450.0, when=BoundCondition("N", "<", 800.0))
    import tomllib
    assert config_from_dict(tomllib.loads(config_to_toml(cfg)))["BP"] == cfg["BP"]
    assert config_from_dict(cfg.to_dict())["BP"] == cfg["BP"]
    # a subset without the condition's sensor drops the bound
    assert config_from_dict(doc).subset(["AP", "BP"])["BP"].estimate_min is None

    def refused(value, match):
        d = _doc(estimate_min=value)
        d["sensors"]["N"] = {"unit": "rpm", "range": [0, 3000]}
        with pytest.raises(ConfigError, match=match):
            config_from_dict(d)

    refused("AP when N >> 5", "expected a condition")
    refused("AP when N > ", "expected a condition")
    refused("AP when XX > 5", "'XX' is not another sensor")
    refused("AP when BP > 5", "'BP' is not another sensor")  # a bound on itself
    refused("AP when N > 5 else XX", "'XX' is not another sensor")
    refused("AP when N > 5 else AP * 2", "expected a number or")
    refused("AP else 5", "expected a number or")
    refused("inf", "must be finite")
    refused("AP when N > nan", "expected a condition")
    # a number written as a string is that constant
    assert config_from_dict(_doc(estimate_min="80"))["BP"].estimate_min == EstimateBound(80.0)


def _doc(**m1):
    return {"config": {"name": "b"}, "sensors": {
        "AP": {"unit": "kPa", "range": [50, 110]},
        "BP": {"unit": "kPa", "range": [50, 500], "role": "monitored", **m1}}}


def test_bound_keys_parse_round_trip_and_refuse_mistakes():
    cfg = config_from_dict(_doc(estimate_min="AP - 5", estimate_max=400))
    assert cfg["BP"].estimate_min == EstimateBound(-5.0, "AP")
    assert cfg["BP"].estimate_max == EstimateBound(400.0)
    assert config_from_dict(_doc(estimate_min="AP")).sensors[1].estimate_min == EstimateBound(0.0, "AP")
    assert config_from_dict(_doc(estimate_min="AP + 2.5e1"))["BP"].estimate_min.offset == 25.0
    import tomllib
    back = config_from_dict(tomllib.loads(config_to_toml(cfg)))
    assert back["BP"] == cfg["BP"]
    assert config_from_dict(cfg.to_dict())["BP"] == cfg["BP"]
    with pytest.raises(ConfigError, match="'XX' is not another sensor"):
        config_from_dict(_doc(estimate_min="XX - 5"))
    with pytest.raises(ConfigError, match="expected a number or"):
        config_from_dict(_doc(estimate_min="AP * 2"))
    with pytest.raises(ConfigError, match="must be below"):
        config_from_dict(_doc(estimate_min=300, estimate_max=200))
    bad = _doc()
    bad["sensors"]["AP"]["estimate_min"] = 0
    with pytest.raises(ConfigError, match="only a monitored sensor"):
        config_from_dict(bad)
    # a subset without the reference drops that bound (and keeps the constant one)
    three = _doc(estimate_min="AP - 5", estimate_max=400)
    three["sensors"]["N"] = {"unit": "rpm", "range": [0, 3000]}
    sub = config_from_dict(three).subset(["N", "BP"])
    assert sub["BP"].estimate_min is None and sub["BP"].estimate_max == EstimateBound(400.0)


def test_the_shipped_configurations_bound_boost_and_coolant():
    """hdde10 (with AP) floors BP's replacement at AP − 5 kPa, hdde9 (no AP) not; both floor
    CT's at the inlet air + 10 °C once the oil is above 60 °C, − 10 °C before; nothing else is
    bounded."""
    from sfdia.signals import load_config

    ten, nine = load_config("hdde10"), load_config("hdde9")
    assert ten["BP"].estimate_min == EstimateBound(-5.0, "AP") and nine["BP"].estimate_min is None
    for cfg in (ten, nine):
        assert cfg["CT"].estimate_min == EstimateBound(
            10.0, "AT", when=BoundCondition("OT", ">", 60.0), otherwise=EstimateBound(-10.0, "AT"))
        assert all(s.estimate_max is None for s in cfg.sensors)
        assert all(s.estimate_min is None for s in cfg.sensors if s.name not in ("BP", "CT"))


@pytest.mark.parametrize("ambient_c", [-10.0, 40.0])
def test_the_shipped_coolant_bound_never_cuts_the_true_temperature(ambient_c):
    """The built-in engine from a cold start at the ends of the ambient range: the true coolant
    temperature is always at or above the bound in force (AT + 10 °C with the oil above 60 °C,
    AT − 10 °C before), so the floor can only cut an estimate that is physically wrong."""
    from sfdia.plant.simulator import EngineSimulator
    from sfdia.signals import load_config

    b = load_config("hdde9")["CT"].estimate_min
    X = EngineSimulator("whtc", 2.0, "aged", ambient_c, 101.3, 3, sensor_noise=False,
                        cold_start=True, duration_s=1200.0).run().array(["CT", "AT", "OT"])
    warm = X[:, 2] > b.when.level
    assert warm.any() and not warm.all()  # the run crosses the condition
    floor = np.where(warm, X[:, 1] + b.offset, X[:, 1] + b.otherwise.offset)
    assert (X[:, 0] >= floor).all()
