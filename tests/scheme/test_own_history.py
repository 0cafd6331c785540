"""Own-history inputs and the training-domain check of the compiled step (docs/real-data.md).

A hand-built model: monitored M1's residual estimator is exactly its own low-pass history,
G_1 = lp_τ(M1), so every number below can be computed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Feature, Model, Scheme, SchemeSettings, Thresholds
from sfdia.signals import SensorConfig, SensorSpec
from sfdia.training.fit import default_inputs

TAU = 5.0
RATE = 1.0


def history_model() -> Model:
    cfg = SensorConfig("hist", (
        SensorSpec("X1", "u", 0.0, 200.0, "trusted"),  # valid to 200, trained on 0..100
        SensorSpec("M1", "u", 0.0, 1000.0, "monitored"),
        SensorSpec("M2", "u", 0.0, 1000.0, "monitored"),
    ))
    feats = [Feature("M1", TAU)]
    lo = np.array([0.0, 0.0, 0.0, 0.0])
    span = np.array([100.0, 1000.0, 1000.0, 1000.0])
    ec = EmranConfig(n_max=4)

    def est(n_in: int, p: list[float]) -> HybridEstimator:
        e = HybridEstimator(n_in, ec)
        e.p[:] = p
        return e

    # residual: M1 <- its own history (weight 1); M2 <- constant 500
    res = [est(2, [0.0, 0.0, 1.0]), est(1, [0.5, 0.0])]
    # approximation: M1 <- its own (held) history; M2 <- constant 500
    app = [est(2, [0.0, 0.0, 1.0]), est(1, [0.5, 0.0])]
    return Model(cfg, RATE, feats, lo, span, res, [["X1", "M1@lp5s"], ["X1"]], app,
                 [["X1", "M1@lp5s"], ["X1"]],
                 thresholds=Thresholds(np.array([20.0, 20.0]), np.array([10.0, 10.0])),
                 validation_range={"M1": (0.0, 1000.0), "M2": (0.0, 1000.0)})


def data(n: int = 120, step_at: int = 40, h: float = 100.0) -> np.ndarray:
    S = np.zeros((n, 3))
    S[:, 0] = 50.0
    S[:, 1] = 400.0
    S[step_at:, 1] += h
    S[:, 2] = 500.0
    return S


SET = SchemeSettings(warmup_s=5.0, online_learning=False, release_on="slow", omega_slow=1.0,
                     domain_margin=0.0,
                     omega_fast=1.0)


def test_default_inputs_own_history_modes():
    cfg = history_model().config
    feats = [Feature("M1", TAU), Feature("X1", 2.0)]
    res, app = default_inputs(cfg, feats, "residual")
    assert res[0] == ["X1", "X1@lp2s", "M1@lp5s"] and "M1@lp5s" not in app[0]
    res, app = default_inputs(cfg, feats, "both")
    assert app[0][-1] == "M1@lp5s" and "M1@lp5s" not in res[1]
    assert default_inputs(cfg, feats) == default_inputs(cfg, feats, "none")
    assert "M1@lp5s" not in default_inputs(cfg, feats)[0][0]


def test_history_follows_the_corrected_replacement_while_accommodated():
    tr = Scheme(history_model(), SET).run(data(), np.arange(120.0))
    a = math.exp(-1.0 / TAU)
    # before the step: G = lp(400) = 400 exactly, residual 0
    assert tr.G[39, 0] == pytest.approx(400.0) and abs(tr.R[39, 0]) < 1e-9
    # the first faulty sample: G = a·400 + (1 − a)·500, residual (500 − 400)·a
    assert tr.G[40, 0] == pytest.approx(a * 400.0 + (1 - a) * 500.0)
    on = int(np.flatnonzero(tr.AE[:, 0])[0])
    assert 40 <= on <= 42
    # once accommodated, the approximation bank's own history holds (from this sample on: A is
    # computed after this sample's decision), and the residual bank's is fed that replacement
    # plus d̄, the 60-s low-pass of S − A over the samples before the episode (from the next
    # sample on): G relaxes from G[on] to A[on] + d̄ by the factor a per sample, by hand
    np.testing.assert_allclose(tr.A[on:, 0], tr.A[on, 0])
    S = data()
    a_d = math.exp(-1.0 / 60.0)
    dbar = S[0, 1] - tr.A[0, 0]
    for r in range(1, on):
        dbar = a_d * dbar + (1 - a_d) * (S[r, 1] - tr.A[r, 0])
    assert 0.0 <= dbar < 5.0  # faulty samples before the episode (if any), diluted
    target = tr.A[on, 0] + dbar
    n = np.arange(1, 120 - on)
    np.testing.assert_allclose(tr.G[on + 1:, 0], target + a ** n * (tr.G[on, 0] - target))
    assert tr.A[on, 0] < tr.G[on, 0] < 500.0
    # so the residual grows back to (nearly) the whole fault instead of fading
    np.testing.assert_allclose(tr.R[-1, 0], 500.0 - target, rtol=1e-4)
    assert tr.AE[on:, 0].all() and tr.latched[-1, 0]
    assert not tr.AE[:, 1].any()


def test_a_false_episode_on_a_slowly_moving_signal_ends():
    """M1's true value is 10·X1 and rises by 1 unit/s; its residual estimator is its own low-pass
    history, its approximation estimator 10·X1 (from the trusted X1). A 10-s glitch of −100 on
    the reading opens an episode; once the reading is right again the residual bank's history,
    which followed the replacement meanwhile, is where the process is, the residual falls below
    the release level and the episode ends before it can latch (t_persist 30 s). A history held
    at its value from the onset (pulled down by the glitch) would fall further behind the rising
    process every second and keep the episode open until it latched."""
    m = history_model()
    m.approximation[0].p[:] = [0.0, 1.0, 0.0]  # A_1 = X1/100 in scaled units: 10·X1
    t = np.arange(200.0)
    S = np.empty((200, 3))
    S[:, 0] = 30.0 + 0.1 * t  # trusted, inside its 0..100 training range
    S[:, 1] = 10.0 * S[:, 0]  # the true value, rising 1 unit/s
    S[:, 2] = 500.0
    S[60:70, 1] -= 100.0  # the glitch
    st = SET.with_(t_persist_s=30.0, n_latch=3)
    tr = Scheme(m, st).run(S, t)
    on = np.flatnonzero(tr.AE[:, 0])
    assert on.size and 60 <= on[0] <= 62
    assert not tr.AE[85:, 0].any() and not tr.latched[-1, 0]
    # while accommodated the EMS got the replacement, 10·X1 exactly
    np.testing.assert_allclose(tr.V[on, 1], 10.0 * S[on, 0], atol=1e-9)
    # and the release came within a few time constants of the glitch's end
    assert on[-1] < 70 + 3 * TAU


def test_without_the_hold_the_history_would_absorb_the_step():
    # reference: the same model never accommodating (thresholds infinite) forgets the step
    th = Thresholds(np.array([np.inf, np.inf]), np.array([np.inf, np.inf]))
    tr = Scheme(history_model(), SET, th).run(data(), np.arange(120.0))
    assert abs(tr.R[-1, 0]) < 1e-3 * 100.0


def test_streaming_equals_batch_with_own_history_and_domain_check():
    st = SET.with_(domain_margin=0.05, persist_s=2.0)
    S = data()
    S[80:90, 0] = 120.0  # trusted X1 outside its 0..100 training range: valid, out of domain
    t = np.arange(len(S), dtype=float)
    tr = Scheme(history_model(), st).run(S, t)
    b = Scheme(history_model(), st)
    rows = [b.step(S[r], t[r]) for r in range(len(S))]
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), tr.V)
    np.testing.assert_array_equal(np.array([r[1].G for r in rows]), tr.G)
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)


def test_domain_check_blocks_new_episodes_and_clips_estimates():
    m = history_model()
    S = data(h=0.0)
    S[40:, 2] += 100.0  # a step on M2, whose residual estimator is a constant 500
    S[30:70, 0] = 120.0  # X1 20 % above its training range (span 100) through the fault onset
    t = np.arange(len(S), dtype=float)
    st = SET.with_(domain_margin=0.05)
    tr = Scheme(m, st).run(S, t)
    assert not tr.AE[30:70, 1].any()
    assert tr.AE[70, 1]  # back in the domain: the step is caught at once
    off = Scheme(m, SET).run(S, t)
    assert off.AE[40:43, 1].any()  # without the check the episode starts at once
    # clipping: a sensor valid up to 1000 never gets an estimate above 1000
    m.residual[1].p[:] = [1.5, 0.0]
    assert Scheme(m, st).run(S, t).G[:, 1].max() == 1000.0
    assert Scheme(m, SET).run(S, t).G[:, 1].max() == pytest.approx(1500.0)


def ramp_case(alpha: float, slope: float = 1.5, n: int = 160, t0: int = 40):
    """M1 (true value 400, estimated by its own 5-s history; A_1 = 10·X1 = 400 from the
    trusted X1) drifts up by ``slope`` units/s from ``t0``: a drift its own history follows."""
    m = history_model()
    m.approximation[0].p[:] = [0.0, 1.0, 0.0]  # A_1 = X1/100 in scaled units: 10·X1
    t = np.arange(float(n))
    S = np.empty((n, 3))
    S[:, 0] = 40.0
    S[:, 1] = 400.0 + slope * np.clip(t - t0, 0.0, None)
    S[:, 2] = 500.0
    st = SET.with_(sensors={"M1": {"history_suspect": alpha}} if alpha else {})
    return Scheme(m, st).run(S, t), S, t


def test_a_drift_its_own_history_follows_is_caught_once_the_history_stops_reading_it():
    """The residual of a ramp r through G = lp_τ(M1) settles at r·a/(1 − a) (a = e^(−1/τ)),
    6.78 for r = 1.5: below T_slow 10, so without ``history_suspect`` the drift is never caught.
    With 0.5 the history stops reading M1 once |slow| > 5 and follows A_1 + d̄ (d̄ frozen at its
    value before that sample): G relaxes toward 400 + d̄ by hand, the residual grows with the drift
    and the episode opens when |slow| passes T_slow."""
    a = math.exp(-1.0 / TAU)
    off, S, _ = ramp_case(0.0)
    assert not off.AE.any()
    assert off.R[-1, 0] == pytest.approx(1.5 * a / (1 - a), rel=1e-3)
    on, _, _ = ramp_case(0.5)
    # the same run up to the first sample whose slow residual passes 0.5 × T_slow
    ts = int(np.flatnonzero(np.abs(off.R_slow[:, 0]) > 5.0)[0])
    np.testing.assert_array_equal(on.G[: ts + 1], off.G[: ts + 1])
    # d̄: the 60-s low-pass of S − A before ts (A = 400 throughout; the suspect sample is no
    # longer trusted for it)
    a_d = math.exp(-1.0 / 60.0)
    dbar = S[0, 1] - 400.0
    for r in range(1, ts):
        dbar = a_d * dbar + (1 - a_d) * (S[r, 1] - 400.0)
    target = 400.0 + dbar
    ae = int(np.flatnonzero(on.AE[:, 0])[0])
    n = np.arange(1, ae - ts + 1)
    np.testing.assert_allclose(on.G[ts + 1: ae + 1, 0], target + a ** n * (on.G[ts, 0] - target))
    assert np.abs(on.R_slow[ae, 0]) > 10.0 >= np.abs(on.R_slow[ae - 1, 0])
    assert ae - 40 < 30 and not on.AE[:, 1].any()


def test_history_suspect_changes_nothing_below_its_level_and_streams_as_batch():
    # a drift too slow to reach 0.9 × T_slow: the run is the run without the setting, bit for bit
    off, S, t = ramp_case(0.0, slope=0.5)
    on, _, _ = ramp_case(0.9, slope=0.5)
    assert np.abs(off.R_slow[:, 0]).max() < 9.0
    np.testing.assert_array_equal(on.G, off.G)
    np.testing.assert_array_equal(on.V, off.V)
    # streaming = batch with the hold in play
    m = history_model()
    m.approximation[0].p[:] = [0.0, 1.0, 0.0]
    st = SET.with_(sensors={"M1": {"history_suspect": 0.5}})
    b = Scheme(m, st)
    S2 = S.copy()
    S2[:, 1] = 400.0 + 1.5 * np.clip(t - 40, 0.0, None)
    tr = Scheme(m, st).run(S2, t)
    rows = [b.step(S2[r], t[r]) for r in range(len(S2))]
    np.testing.assert_array_equal(np.array([r[1].G for r in rows]), tr.G)
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)
    assert tr.AE[:, 0].any()


@pytest.mark.parametrize("bad", [-0.1, 1.5, "half", True, math.nan])
def test_history_suspect_must_be_a_fraction(bad):
    from sfdia.errors import ConfigError

    with pytest.raises(ConfigError, match="history_suspect"):
        SchemeSettings(history_suspect=bad)
    with pytest.raises(ConfigError, match="history_suspect"):
        SchemeSettings(sensors={"M1": {"history_suspect": bad}})
