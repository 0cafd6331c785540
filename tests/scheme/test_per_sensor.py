"""Per-sensor decision settings and the transient allowance of the compiled step (docs/scheme.md).

A hand-built model: monitored M1's residual estimator is exactly the trusted X1 (G_1 = X1), M2's
is the constant 50, so every onset below can be computed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.cli.train import parse_settings
from sfdia.errors import ConfigError
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Model, Scheme, SchemeSettings, Thresholds
from sfdia.signals import SensorConfig, SensorSpec
from sfdia.training import load_model, save_model

T_SLOW = 10.0


def pair_model() -> Model:
    cfg = SensorConfig("pair", (
        SensorSpec("X1", "u", 0.0, 1000.0, "trusted"),
        SensorSpec("M1", "u", 0.0, 1000.0, "monitored"),
        SensorSpec("M2", "u", 0.0, 1000.0, "monitored"),
    ))
    ec = EmranConfig(n_max=4)

    def est(p: list[float]) -> HybridEstimator:
        e = HybridEstimator(1, ec)
        e.p[:] = p
        return e

    # p = [bias, weight]; scaled x = X1 / 100: M1 <- x (G_1 = X1), M2 <- 0.5 (G_2 = 50)
    bank = [est([0.0, 1.0]), est([0.5, 0.0])]
    return Model(cfg, 1.0, [], np.zeros(3), np.full(3, 100.0), bank, [["X1"], ["X1"]],
                 [est([0.0, 1.0]), est([0.5, 0.0])], [["X1"], ["X1"]],
                 thresholds=Thresholds(np.array([1e3, 1e3]), np.array([T_SLOW, T_SLOW])),
                 validation_range={"M1": (0.0, 1000.0), "M2": (0.0, 1000.0)})


# ω_slow = 50 rad/s at 1 Hz: a = e^-50, the slow residual is the raw residual to 1e-21
BASE = SchemeSettings(warmup_s=0.0, online_learning=False, release_on="slow", omega_slow=50.0,
                      domain_margin=0.0,
                      t_persist_s=1e9)


def steps(n: int = 60, at: int = 20, h: float = 30.0) -> np.ndarray:
    S = np.full((n, 3), 50.0)
    S[at:, 1:] += h  # the same step on M1 and M2
    return S


def onset(tr, i: int) -> int:
    return int(np.flatnonzero(tr.AE[:, i])[0])


def test_persistence_per_sensor():
    st = BASE.with_(persist_s=5.0, sensors={"M2": {"persist_s": 1.0}})
    tr = Scheme(pair_model(), st).run(steps(), np.arange(60.0))
    # |slow| > T_slow from t = 20; the episode starts once it has held persist_s
    assert onset(tr, 0) == 25 and onset(tr, 1) == 21
    same = Scheme(pair_model(), BASE.with_(persist_s=5.0)).run(steps(), np.arange(60.0))
    assert onset(same, 0) == 25 and onset(same, 1) == 25


def test_filter_bandwidth_per_sensor():
    # M2 with ω_slow = ln 2 rad/s: slow_k = 30·(1 − 2^-(k+1)) after the onset at t = 20, above 10
    # at k = 0 already (15); with ln 1.25 (a = 0.8): 30·(1 − 0.8^(k+1)) > 10 first at k = 1 (10.8)
    st = BASE.with_(sensors={"M2": {"omega_slow": math.log(1.25)}})
    tr = Scheme(pair_model(), st).run(steps(), np.arange(60.0))
    assert onset(tr, 0) == 20 and onset(tr, 1) == 21
    assert tr.R_slow[20, 1] == pytest.approx(30.0 * 0.2)
    assert tr.R_slow[21, 1] == pytest.approx(30.0 * (1 - 0.8**2))


def ramp_data() -> np.ndarray:
    """X1 ramps by 10 per sample over t = 11..20 (G_1 follows); M1 = X1 + 15 from t = 12."""
    t = np.arange(60.0)
    S = np.full((60, 3), 50.0)
    S[:, 0] = 50.0 + 10.0 * np.clip(t - 10.0, 0.0, 10.0)
    S[:, 1] = S[:, 0]
    S[12:, 1] += 15.0
    return S


def test_transient_allowance_raises_the_threshold_while_the_estimate_moves():
    tau = 2.0
    a = math.exp(-1.0 / tau)
    st = BASE.with_(sensors={"M1": {"activity_gain": 1.0, "activity_tau_s": tau}})
    tr = Scheme(pair_model(), st).run(ramp_data(), np.arange(60.0))
    # by hand: act = 0 until t = 10; act_11 = (1 − a)·10; during the ramp act_k = a·act + (1−a)·10;
    # after it act decays as a^(t − 20). The threshold is 10 + 1 s · act (at 1 Hz).
    act = np.zeros(60)
    for k in range(1, 60):
        act[k] = a * act[k - 1] + (1 - a) * (10.0 if 11 <= k <= 20 else 0.0)
    assert act[11] == pytest.approx(10.0 * (1 - a))
    first = int(np.flatnonzero((np.arange(60) >= 12) & (15.0 > T_SLOW + act))[0])
    # act_20 = 10·(1 − a^10); it falls below 5 when a^(t − 20)·act_20 < 5: t − 20 > 2·ln(2·(1 − a^10))
    expect = 20 + math.floor(tau * math.log(2.0 * (1 - a**10))) + 1
    assert first == expect == 22
    assert onset(tr, 0) == expect
    np.testing.assert_allclose(tr.T_slow_eff[:, 0], T_SLOW + act)
    # without the allowance the offset is caught where it starts
    plain = Scheme(pair_model(), BASE).run(ramp_data(), np.arange(60.0))
    assert onset(plain, 0) == 12 and plain.T_slow_eff is None
    # M2 (no allowance, constant estimate) is untouched
    assert not tr.AE[:, 1].any()


def test_streaming_equals_batch_with_per_sensor_settings():
    st = BASE.with_(persist_s=3.0, omega_slow=0.7, sensors={
        "M1": {"activity_gain": 2.0, "activity_tau_s": 3.0, "persist_s": 1.0},
        "M2": {"omega_fast": 2.0, "omega_slow": 0.2}})
    S = ramp_data()
    S[30:, 2] += 40.0
    S[45:48, 1] = np.nan  # invalid samples of M1
    t = np.arange(60.0)
    tr = Scheme(pair_model(), st).run(S, t)
    b = Scheme(pair_model(), st)
    rows = [b.step(S[r], t[r]) for r in range(len(S))]
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), tr.V)
    np.testing.assert_array_equal(np.array([r[1].R_slow for r in rows]), tr.R_slow)
    np.testing.assert_array_equal(np.array([r[1].R_fast for r in rows]), tr.R_fast)
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)
    assert tr.AE[:, 0].any() and tr.AE[:, 1].any()


def test_defaults_compute_what_they_computed_before():
    # no overrides and β = 0: the per-sensor rows equal the global settings
    S = ramp_data()
    t = np.arange(60.0)
    a = Scheme(pair_model(), BASE.with_(persist_s=2.0)).run(S, t)
    b = Scheme(pair_model(), BASE.with_(persist_s=2.0, sensors={"M1": {"persist_s": 2.0}},
                                         activity_tau_s=9.0)).run(S, t)
    for f in ("V", "R_slow", "R_fast", "AE"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert "sensors" not in SchemeSettings().to_dict()


def test_settings_validation_and_manifest_round_trip(tmp_path):
    with pytest.raises(ConfigError, match=r"sensors\.M1: logic cannot be set per sensor"):
        SchemeSettings(sensors={"M1": {"logic": "unified"}})
    with pytest.raises(ConfigError, match=r"sensors\.M1\.persist_s: expected ≥ 0"):
        SchemeSettings(sensors={"M1": {"persist_s": -1.0}})
    with pytest.raises(ConfigError, match=r"sensors\.M1\.activity_gain: expected a number"):
        SchemeSettings(sensors={"M1": {"activity_gain": "big"}})
    with pytest.raises(ConfigError, match=r"sensors\.M1: expected a table"):
        SchemeSettings(sensors={"M1": 3.0})
    with pytest.raises(ConfigError, match="activity_tau_s: expected a positive"):
        SchemeSettings(activity_tau_s=0.0)
    with pytest.raises(ConfigError, match=r"sensors\.X1: not a monitored sensor; monitored: M1, M2"):
        Scheme(pair_model(), SchemeSettings(sensors={"X1": {"persist_s": 1.0}}))
    st = SchemeSettings(persist_s=8.0, sensors={"M1": {"persist_s": 2, "activity_gain": 1.0}})
    assert st.for_sensor("M1").persist_s == 2.0 and st.for_sensor("M2").persist_s == 8.0
    assert st.for_sensor("M1").sensors == {}
    assert SchemeSettings.from_dict(st.to_dict()) == st
    m = pair_model()
    m.settings = st
    save_model(m, tmp_path / "m")
    assert load_model(tmp_path / "m").settings == st


def test_command_line_per_sensor_settings():
    d = parse_settings(("persist_s=8", "persist_s@M1=2", "activity_gain@M2=1.5"))
    assert d == {"persist_s": 8, "sensors": {"M1": {"persist_s": 2}, "M2": {"activity_gain": 1.5}}}
    st = SchemeSettings.from_dict({**SchemeSettings().to_dict(), **d})
    assert st.for_sensor("M2").activity_gain == 1.5
    with pytest.raises(ConfigError, match="expected KEY@SENSOR=VALUE"):
        parse_settings(("persist_s@=2",))


def test_threshold_schedule_follows_the_activity_bin():
    # M1: T_slow 10 while act < 3, 30 above. During the ramp act rises to 10·(1 − a^k) (> 3 from
    # t = 12 with a = e^-0.5), so the offset of 15 from t = 12 waits until act falls below 3:
    # act_20 = 10·(1 − a^10) ≈ 9.93, then act_t = a^(t−20)·act_20 < 3 first at t = 23.
    tau = 2.0
    a = math.exp(-1.0 / tau)
    th = Thresholds(np.array([1e3, 1e3]), np.array([T_SLOW, T_SLOW]),
                    schedule={"M1": ([3.0], [10.0, 30.0])})
    st = BASE.with_(activity_tau_s=tau)
    tr = Scheme(pair_model(), st, th).run(ramp_data(), np.arange(60.0))
    act = np.zeros(60)
    for k in range(1, 60):
        act[k] = a * act[k - 1] + (1 - a) * (10.0 if 11 <= k <= 20 else 0.0)
    expect = int(np.flatnonzero((np.arange(60) >= 12) & (act < 3.0))[0])
    assert expect == 23 and onset(tr, 0) == expect
    # the trace records the threshold in force: 10 or 30 by act; M2 its constant 10
    np.testing.assert_allclose(tr.T_slow_eff[:, 0], np.where(act < 3.0, 10.0, 30.0))
    np.testing.assert_array_equal(tr.T_slow_eff[:, 1], T_SLOW)
    # a run in two halves (the second continuing the state) records the same thresholds
    two = Scheme(pair_model(), st, th)
    h1, h2 = two.run(ramp_data()[:15], np.arange(15.0)), two.run(ramp_data()[15:],
                                                                 np.arange(15.0, 60.0), reset=False)
    np.testing.assert_allclose(np.vstack([h1.T_slow_eff, h2.T_slow_eff]), tr.T_slow_eff)
    # act_12 = 10·(1 − a²) ≈ 6.32: with the edge at 7 instead, t = 12 is in the calm bin and the
    # offset is caught where it starts
    assert act[12] == pytest.approx(10.0 * (1 - a**2))
    th7 = Thresholds(th.T_fast, th.T_slow, schedule={"M1": ([7.0], [10.0, 30.0])})
    assert onset(Scheme(pair_model(), st, th7).run(ramp_data(), np.arange(60.0)), 0) == 12
    # M2 has no schedule: its constant T_slow, and a constant estimate (act 0)
    assert not tr.AE[:, 1].any()
    # streaming equals batch with a schedule
    b = Scheme(pair_model(), st, th)
    rows = [b.step(ramp_data()[r], float(r)) for r in range(60)]
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)


def test_threshold_schedule_validation_and_model_round_trip(tmp_path):
    from sfdia.errors import ModelError

    for edges, values in (([3.0, 2.0], [1.0, 2.0, 3.0]), ([1.0], [2.0]), ([1.0], [5.0, 4.0]),
                          ([1.0], [0.0, 4.0]), ([np.nan], [1.0, 2.0])):
        with pytest.raises(ModelError, match="threshold schedule of M1"):
            Thresholds(np.ones(2), np.ones(2), schedule={"M1": (edges, values)})
    th = Thresholds(np.array([5.0, 5.0]), np.array([T_SLOW, T_SLOW]),
                    schedule={"M2": ([0.5, 2.0], [10.0, 12.0, 20.0])})
    e, v = th.schedule_arrays(["M1", "M2"])
    np.testing.assert_array_equal(e, [[np.inf, np.inf], [0.5, 2.0]])
    np.testing.assert_array_equal(v, [[T_SLOW] * 3, [10.0, 12.0, 20.0]])
    with pytest.raises(ModelError, match="not a monitored sensor"):
        Thresholds(np.ones(2), np.ones(2), schedule={"X1": ([1.0], [1.0, 2.0])}).schedule_arrays(
            ["M1", "M2"])
    m = pair_model()
    m.thresholds = th
    save_model(m, tmp_path / "m")
    back = load_model(tmp_path / "m").thresholds
    assert back.schedule == {"M2": ([0.5, 2.0], [10.0, 12.0, 20.0])}
    # without a schedule the manifest has no schedule entry (older model files read the same)
    assert "T_slow_schedule" not in Thresholds(np.ones(2), np.ones(2)).to_dict(["M1", "M2"])


def test_threshold_schedule_edges_are_per_second_at_any_rate():
    # a 40 s ramp of X1 at 10 units/s, sampled at 1 Hz (10 per sample) and at 2 Hz (5 per
    # sample): act per second is 10 in both by the end; with the edge at 7 per second both runs
    # are in the upper bin there, and in the lower bin before the ramp
    th = Thresholds(np.array([1e3, 1e3]), np.array([T_SLOW, T_SLOW]),
                    schedule={"M1": ([7.0], [10.0, 30.0])})
    for rate in (1.0, 2.0):
        t = np.arange(0.0, 80.0, 1.0 / rate)
        S = np.full((len(t), 3), 50.0)
        S[:, 0] = 50.0 + 10.0 * np.clip(t - 20.0, 0.0, 40.0)
        S[:, 1] = S[:, 0]
        tr = Scheme(pair_model(), BASE.with_(activity_tau_s=2.0), th, rate_hz=rate).run(S, t)
        eff = tr.T_slow_eff[:, 0]
        assert eff[t < 20.0].max() == 10.0
        assert eff[(t > 30.0) & (t <= 60.0)].min() == 30.0


def regime_data(n: int = 80) -> np.ndarray:
    # X1 at 50 (below the edge of 100) until t = 30, at 150 until t = 40, at 50 again after;
    # M1 = X1 (residual 0), M2 = 70 throughout: a residual of 20 against G_2 = 50
    S = np.full((n, 3), 50.0)
    S[30:40, 0] = 150.0
    S[:, 1] = S[:, 0]
    S[:, 2] = 70.0
    return S


def test_regime_schedule_steps_on_a_trusted_feature():
    # M2: T_slow 30 while X1 < 100 (a warm-up, say), 10 at or above: the residual of 20 opens
    # an episode only at t = 30; released on the slow residual, the regime's release level
    # follows its threshold (0.7·30 = 21 below the edge, 0.7·10 = 7 above), so the episode ends
    # at t = 40, where X1 is back below the edge, although the residual is still 20
    th = Thresholds(np.array([1e3, 1e3]), np.array([T_SLOW, T_SLOW]),
                    schedule={"M2": ([100.0], [30.0, 10.0])}, schedule_on={"M2": "X1"})
    t = np.arange(80.0)
    tr = Scheme(pair_model(), BASE, th).run(regime_data(), t)
    np.testing.assert_array_equal(np.flatnonzero(tr.AE[:, 1]), np.arange(30, 40))
    np.testing.assert_array_equal(tr.T_slow_eff[:, 1], np.where((t >= 30) & (t < 40), 10.0, 30.0))
    assert not tr.AE[:, 0].any()
    # with the constant threshold of the warm regime everywhere the residual is accommodated
    # from the first sample and never released (7 < 20)
    const = Scheme(pair_model(), BASE, Thresholds(th.T_fast, np.array([T_SLOW, 10.0]))).run(
        regime_data(), t)
    assert const.AE[:, 1].all()
    # streaming equals batch, and a run in two halves equals one
    b = Scheme(pair_model(), BASE, th)
    rows = [b.step(regime_data()[r], float(r)) for r in range(80)]
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)
    two = Scheme(pair_model(), BASE, th)
    h1 = two.run(regime_data()[:35], t[:35])
    h2 = two.run(regime_data()[35:], t[35:], reset=False)
    np.testing.assert_array_equal(np.vstack([h1.AE, h2.AE]), tr.AE)


def test_regime_dwell_delays_the_top_regime_and_restarts_with_the_run():
    # X1 at or above the edge from t = 30 to 60 (a dip below it at t = 45): with a dwell of 8 s
    # the warm regime's T_slow (10) holds from t = 38 to 45 and from 54 (8 s after the dip) to
    # 60; the residual of 20 is accommodated exactly there
    S = regime_data(80)
    S[30:60, 0] = 150.0
    S[45, 0] = 90.0
    S[:, 1] = S[:, 0]
    t = np.arange(80.0)
    th = Thresholds(np.array([1e3, 1e3]), np.array([T_SLOW, T_SLOW]),
                    schedule={"M2": ([100.0], [30.0, 10.0])}, schedule_on={"M2": "X1"},
                    dwell={"M2": 8.0})
    tr = Scheme(pair_model(), BASE, th).run(S, t)
    top = ((t >= 38) & (t < 45)) | ((t >= 54) & (t < 60))
    np.testing.assert_array_equal(tr.T_slow_eff[:, 1], np.where(top, 10.0, 30.0))
    np.testing.assert_array_equal(tr.AE[:, 1], top)
    # what the calibration counts as the top regime is what the step decides
    from sfdia.training.tune import regime_top

    np.testing.assert_array_equal(regime_top(S[:, 0], t, [(0, 80)], 100.0, 8.0), top)
    np.testing.assert_array_equal(regime_top(S[:, 0], t, [(0, 80)], 100.0), S[:, 0] >= 100.0)
    # a restart (a new trip) while X1 is above the edge starts the dwell again, and streaming
    # in two trips equals two fresh runs
    sch = Scheme(pair_model(), BASE, th)
    a = sch.run(S[:50], t[:50])
    sch.restart()
    b = sch.run(S[50:], t[50:], reset=False)
    fresh = Scheme(pair_model(), BASE, th).run(S[50:], t[50:])
    np.testing.assert_array_equal(a.T_slow_eff, tr.T_slow_eff[:50])
    np.testing.assert_array_equal(b.T_slow_eff, fresh.T_slow_eff)
    # (10 s above the edge after the restart: the warm regime's T_slow for its last two)
    np.testing.assert_array_equal(np.flatnonzero(b.T_slow_eff[:, 1] == 10.0), [8, 9])
    np.testing.assert_array_equal(
        regime_top(S[:, 0], t, [(0, 50), (50, 80)], 100.0, 8.0)[50:], b.AE[:, 1])
    # a dwell of 0 is the plain regime schedule
    th0 = Thresholds(th.T_fast, th.T_slow, schedule=th.schedule, schedule_on=th.schedule_on,
                     dwell={"M2": 0.0})
    plain = Thresholds(th.T_fast, th.T_slow, schedule=th.schedule, schedule_on=th.schedule_on)
    np.testing.assert_array_equal(Scheme(pair_model(), BASE, th0).run(S, t).AE,
                                  Scheme(pair_model(), BASE, plain).run(S, t).AE)


def test_regime_schedule_variable_is_checked_and_round_trips(tmp_path):
    from sfdia.errors import ModelError

    sched = {"M2": ([100.0], [30.0, 10.0])}
    with pytest.raises(ModelError, match="reads M1, a monitored sensor"):
        Scheme(pair_model(), BASE, Thresholds(np.ones(2), np.ones(2), schedule=sched,
                                              schedule_on={"M2": "M1"}))
    with pytest.raises(ModelError, match="'OT' is not a feature of this model"):
        Scheme(pair_model(), BASE, Thresholds(np.ones(2), np.ones(2), schedule=sched,
                                              schedule_on={"M2": "OT"}))
    with pytest.raises(ModelError, match=r"a regime variable .* but no schedule"):
        Thresholds(np.ones(2), np.ones(2), schedule_on={"M1": "X1"})
    # a regime's values may fall with the variable; an act schedule's may not
    with pytest.raises(ModelError, match="non-decreasing"):
        Thresholds(np.ones(2), np.ones(2), schedule=sched)
    m = pair_model()
    m.thresholds = Thresholds(np.ones(2), np.array([1.0, 10.0]), schedule=sched,
                              schedule_on={"M2": "X1"})
    save_model(m, tmp_path / "m")
    back = load_model(tmp_path / "m").thresholds
    assert back.schedule == sched and back.schedule_on == {"M2": "X1"} and back.dwell == {}
    m.thresholds = Thresholds(np.ones(2), np.array([1.0, 10.0]), schedule=sched,
                              schedule_on={"M2": "X1"}, dwell={"M2": 300.0})
    save_model(m, tmp_path / "d")
    assert load_model(tmp_path / "d").thresholds.dwell == {"M2": 300.0}
    with pytest.raises(ModelError, match="M1: a dwell but no regime schedule"):
        Thresholds(np.ones(2), np.ones(2), schedule=sched, schedule_on={"M2": "X1"},
                   dwell={"M1": 10.0})
    with pytest.raises(ModelError, match="expected a dwell >= 0 s"):
        Thresholds(np.ones(2), np.ones(2), schedule=sched, schedule_on={"M2": "X1"},
                   dwell={"M2": float("nan")})


def test_a_recording_at_another_rate_is_one_clear_error_and_gaps_are_not():
    """run_recording carries the state over gaps (whole missing samples); data at twice or half
    the scheme's rate would run each sample as a stretch of its own, its filters at the wrong
    speed. The calibration replays recordings this way: a validation table at another rate
    must be refused, not calibrated on."""
    from sfdia.errors import DataError
    from sfdia.io.table import Table
    from sfdia.training import tune

    S = regime_data(80)
    sch = Scheme(pair_model(), BASE)
    for t in (np.arange(80.0) * 0.5, np.arange(80.0) * 2.0, np.arange(80.0)[::-1].copy()):
        with pytest.raises(DataError, match="not sampled at the scheme's 1 Hz"):
            sch.run_recording(S, t)
    # a gap of missing samples, or several, is a recording with gaps: runs, and equals the
    # stretches run with the state carried
    t = np.arange(80.0)
    t[40:] += 5.0
    tr = sch.run_recording(S, t)
    one = Scheme(pair_model(), BASE)
    a = one.run(S[:40], t[:40])
    b = one.run(S[40:], t[40:], reset=False)
    np.testing.assert_array_equal(tr.R_slow, np.vstack([a.R_slow, b.R_slow]))
    table = Table.from_arrays(np.arange(200.0) * 0.5, {"X1": np.full(200, 50.0),
                                                       "M1": np.full(200, 50.0),
                                                       "M2": np.full(200, 50.0)})
    with pytest.raises(DataError, match="not sampled at the scheme's 1 Hz"):
        tune(pair_model(), table, method="ours")
