"""The jump test (``Thresholds.jump``; sfdia.scheme.kernel, step 5): an episode also starts when
the filtered residual J has moved by more than T_jump from B, its own low-pass, held while the
episode lasts; calibrated by ``tune(..., jump=...)`` (docs/scheme.md, "The jump test").

M2's residual estimator is the constant 500, so its residual is the reading − 500 and every
number below follows by hand from the filter equations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from sfdia.errors import ConfigError, ModelError
from sfdia.io.table import Table
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Model, Scheme, SchemeSettings, Thresholds
from sfdia.signals import SensorConfig, SensorSpec
from sfdia.training import tune
from sfdia.training.tune import jump_statistic

SET = SchemeSettings(warmup_s=5.0, online_learning=False, release_on="slow", omega_slow=1.0,
                     omega_fast=1.0, domain_margin=0.0, t_persist_s=30.0)
TAU_J = 10.0
T_J = 5.0


def const_model(jump: dict | None = None) -> Model:
    cfg = SensorConfig("const", (
        SensorSpec("X1", "u", 0.0, 200.0, "trusted"),
        SensorSpec("M1", "u", 0.0, 1000.0, "monitored"),
        SensorSpec("M2", "u", 0.0, 1000.0, "monitored"),
    ))

    def est(p: list[float]) -> HybridEstimator:
        e = HybridEstimator(1, EmranConfig(n_max=4))
        e.p[:] = p
        return e

    nets = [est([0.4, 0.0]), est([0.5, 0.0])]  # M1 <- 400, M2 <- 500
    th = Thresholds(np.array([20.0, 20.0]), np.array([10.0, 10.0]), jump=jump or {})
    return Model(cfg, 1.0, [], np.zeros(3), np.array([100.0, 1000.0, 1000.0]), nets,
                 [["X1"], ["X1"]], [est([0.4, 0.0]), est([0.5, 0.0])], [["X1"], ["X1"]],
                 thresholds=th, settings=SET,
                 validation_range={"M1": (0.0, 1000.0), "M2": (0.0, 1000.0)})


def readings(m2: np.ndarray) -> np.ndarray:
    S = np.empty((m2.size, 3))
    S[:, 0] = 50.0
    S[:, 1] = 400.0
    S[:, 2] = m2
    return S


def by_hand(r: np.ndarray, onset_from: float) -> tuple[np.ndarray, np.ndarray, int]:
    """R_fast, B and the first sample t ≥ onset_from (the warm-up) with |R_fast − B| > T_J,
    B held from that sample on."""
    a_f = math.exp(-1.0)
    a_j = math.exp(-1.0 / TAU_J)
    rf = lfilter([1 - a_f], [1, -a_f], r)
    b = np.empty_like(rf)
    on = -1
    for n in range(rf.size):
        if n == 0:
            b[n] = rf[0]
        elif on < 0:
            b[n] = a_j * b[n - 1] + (1 - a_j) * rf[n]
        else:
            b[n] = b[n - 1]
        if on < 0 and n >= onset_from and abs(rf[n] - b[n]) > T_J:
            on = n
    return rf, b, on


def test_a_step_below_t_slow_from_an_offset_is_caught_as_a_jump_and_released():
    """The engine's own offset −6 and a step of +9 for 20 s: |R_slow| never reaches T_slow 10
    (from −6 to +3), so without a jump test nothing happens; with one (fast, τ 10 s, T_jump 5)
    the episode opens at the first sample |R_fast − B| > 5, by hand, B stays where it was, and
    the episode ends once the reading is back (|R_slow| < 7 and |R_fast − B| < 3.5)."""
    t = np.arange(120.0)
    m2 = np.full(120, 494.0)
    m2[40:60] += 9.0
    S = readings(m2)
    off = Scheme(const_model(), SET).run(S, t)
    assert not off.AE.any() and np.abs(off.R_slow[:, 1]).max() < 10.0
    tr = Scheme(const_model({"M2": ("fast", TAU_J, T_J)}), SET).run(S, t)
    rf, b, on = by_hand(m2 - 500.0, 5.0)
    np.testing.assert_allclose(tr.R_fast[:, 1], rf)
    assert 40 <= on <= 42
    ae = np.flatnonzero(tr.AE[:, 1])
    assert ae[0] == on
    # B held: the release by hand, the first sample after the step whose |R_fast − B[on]| < 3.5
    rel = next(n for n in range(60, 120) if abs(rf[n] - b[on]) < 0.7 * T_J)
    assert ae[-1] == rel - 1 and not tr.AE[rel:, 1].any() and not tr.latched[:, 1].any()
    # while accommodated the EMS got the replacement (A = 500); M1 untouched
    np.testing.assert_allclose(tr.V[ae, 2], 500.0)
    assert not tr.AE[:, 0].any()


def test_a_drift_is_not_a_jump():
    # a ramp of 0.3 units/s from the offset −6: |R_fast − B| settles near 0.3·τ_J = 3 < T_J
    t = np.arange(200.0)
    m2 = 494.0 + 0.3 * np.clip(t - 40.0, 0.0, 40.0)
    tr = Scheme(const_model({"M2": ("fast", TAU_J, T_J)}), SET).run(readings(m2), t)
    assert not tr.AE.any()
    rf, b, on = by_hand(m2 - 500.0, 5.0)
    assert on < 0 and np.abs(rf - b).max() < T_J


def test_the_slow_filter_jump_and_streaming_equals_batch():
    t = np.arange(120.0)
    m2 = np.full(120, 494.0)
    m2[40:60] += 9.0
    S = readings(m2)
    model = const_model({"M2": ("slow", TAU_J, T_J)})
    tr = Scheme(model, SET).run(S, t)
    # the slow filter at 1 rad/s equals the fast one here: the same onset, by hand
    _, _, on = by_hand(m2 - 500.0, 5.0)
    assert np.flatnonzero(tr.AE[:, 1])[0] == on
    sch = Scheme(model, SET)
    rows = [sch.step(S[r], t[r]) for r in range(len(S))]
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), tr.V)


def test_jump_entries_round_trip_and_bad_ones_are_refused():
    th = Thresholds(np.array([20.0, 20.0]), np.array([10.0, 10.0]),
                    jump={"M2": ("slow", 30.0, 3.5)})
    back = Thresholds.from_dict(th.to_dict(["M1", "M2"]), ["M1", "M2"])
    assert back.jump == {"M2": ("slow", 30.0, 3.5)}
    for bad in [("medium", 30.0, 3.5), ("fast", 0.0, 3.5), ("fast", 30.0, -1.0),
                ("fast", 30.0, math.inf)]:
        with pytest.raises(ModelError, match="jump test of M2"):
            Thresholds(np.ones(2), np.ones(2), jump={"M2": bad})
    d = th.to_dict(["M1", "M2"])
    d["jump"] = {"M3": d["jump"]["M2"]}
    with pytest.raises(ModelError, match="jump test for M3: not a monitored sensor"):
        Thresholds.from_dict(d, ["M1", "M2"])


@pytest.fixture(scope="module")
def nominal() -> Table:
    # 2 h at 1 Hz: M2's residual a slow wander (amplitude 4, 30-min period) plus white noise σ 0.5
    rng = np.random.default_rng(11)
    n = 7200
    t = np.arange(float(n))
    m2 = 500.0 + 4.0 * np.sin(2 * np.pi * t / 1800.0) + rng.normal(0.0, 0.5, n)
    m1 = 400.0 + rng.normal(0.0, 0.5, n)
    return Table.from_arrays(t, {"X1": np.full(n, 50.0), "M1": m1, "M2": m2})


def test_tune_calibrates_t_jump_by_the_ours_rule_on_the_nominal_residual(nominal):
    model = const_model()
    plain = tune(model, nominal, method="ours")
    res = tune(model, nominal, method="ours", jump={"M2": 60.0, "M1": ("slow", 30.0)})
    th = res.thresholds
    # T_fast / T_slow are those of the calibration without the test
    np.testing.assert_array_equal(th.T_slow, plain.thresholds.T_slow)
    np.testing.assert_array_equal(th.T_fast, plain.thresholds.T_fast)
    # by hand: the fast residual from zero, B from its first value, the peak after the warm-up
    warm = int(res.thresholds.details["warmup_s"])
    for name, filt, tau in (("M2", "fast", 60.0), ("M1", "slow", 30.0)):
        i = model.monitored.index(name)
        om = SET.omega_fast if filt == "fast" else SET.omega_slow
        a = math.exp(-om)
        r = nominal.array([name])[:, 0] - (500.0 if name == "M2" else 400.0)
        rf = lfilter([1 - a], [1, -a], r)
        a_j = math.exp(-1.0 / tau)
        b = lfilter([1 - a_j], [1, -a_j], rf, zi=[a_j * rf[0]])[0]
        peak = np.abs(rf - b)[warm:].max()
        np.testing.assert_allclose(jump_statistic(rf, a_j), rf - b, atol=1e-9)
        assert th.jump[name][:2] == (filt, tau)
        assert th.jump[name][2] == pytest.approx(1.25 * peak, rel=1e-6)
        assert res.rows[i]["jump"]["max"] == pytest.approx(peak, rel=1e-6)
    # the wander that sets M2's T_slow hardly moves J: the jump test is the tighter one
    assert th.jump["M2"][2] < 0.5 * th.T_slow[1]
    # and the calibrated test raises no episode on its own data; a step of 2 × T_jump does
    model.thresholds = th
    S = nominal.array(model.config.names)
    assert not Scheme(model, SET).run_recording(S, nominal.t).AE.any()
    S[3000:3100, 2] += 2.0 * th.jump["M2"][2]
    ae = Scheme(model, SET).run_recording(S, nominal.t).AE[:, 1]
    assert ae[3003:3030].all() and not ae[:3000].any()


def test_bad_jump_specifications(nominal):
    model = const_model()
    for bad, msg in (({"M3": 30.0}, "jump test for M3: not a monitored sensor"),
                     ({"M2": -1.0}, "jump test of M2"), ({"M2": ("medium", 30.0)}, "jump test of M2"),
                     ({"M2": True}, "jump test of M2")):
        with pytest.raises(ConfigError, match=msg):
            tune(model, nominal, method="ours", jump=bad)
    for method in ("seed", "robust"):
        with pytest.raises(ConfigError, match="needs the ours tuning method"):
            tune(model, nominal, method=method, jump={"M2": 30.0})


def test_jump_factor_scales_the_peak_alone(nominal):
    model = const_model()
    base = tune(model, nominal, method="ours", jump={"M2": 60.0})
    wide = tune(model, nominal, method="ours", jump={"M2": 60.0}, jump_factor=1.6)
    peak = base.rows[1]["jump"]["max"]
    assert wide.thresholds.jump["M2"][2] == pytest.approx(1.6 * peak)
    np.testing.assert_array_equal(wide.thresholds.T_slow, base.thresholds.T_slow)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError, match="jump_factor"):
            tune(model, nominal, method="ours", jump={"M2": 60.0}, jump_factor=bad)


def test_an_episode_t_slow_opens_ends_as_without_the_test():
    """A step of +15 for 20 s from no offset: T_slow (10) and the jump test (T_jump 12) both
    pass at the same sample, so the episode is T_slow's and ends by its own rule; the run's
    decisions are those of the model without a jump test, sample for sample."""
    t = np.arange(120.0)
    m2 = np.full(120, 500.0)
    m2[40:60] += 15.0
    S = readings(m2)
    off = Scheme(const_model(), SET).run(S, t)
    on = Scheme(const_model({"M2": ("fast", TAU_J, 12.0)}), SET).run(S, t)
    assert off.AE[:, 1].any()
    np.testing.assert_array_equal(on.AE, off.AE)
    np.testing.assert_array_equal(on.V, off.V)
