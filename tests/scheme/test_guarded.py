"""Guarded tracking (``track_guard``): an engine that reads off its model everywhere is learned
instead of accommodated, the thresholds tighten as the correction settles, a failure after that
is caught, and the widening is the RLS standard error by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.scheme import Scheme
from sfdia.scheme import kernel as KN
from sfdia.synthetic import synthetic_table
from sfdia.training import tune
from sfdia.training.tune import affine_corrected

RATE = 5.0
SENSOR = "PRES"


@pytest.fixture(scope="module")
def data():
    return synthetic_table(2400.0, RATE, seed=41)


def _guarded(model, guard: float, prior_s: float = 300.0):
    return model.settings.with_(track_prior_s=prior_s,
                                sensors={SENSOR: {"track_guard": guard}})


def _offset_engine(model, data, k_slow: float):
    """The data as read on an engine whose PRES sensor chain reads k_slow × T_slow high
    everywhere (an engine difference, present from the start: not a failure)."""
    names = model.config.names
    S = data.array(names).copy()
    i = model.monitored.index(SENSOR)
    off = k_slow * float(model.thresholds.T_slow[i])
    S[:, names.index(SENSOR)] += off
    return S, off


def test_widening_is_the_rls_standard_error_by_hand():
    lp = np.zeros(KN.N_LPARAMS)
    ls = np.zeros(KN.N_LSTATE)
    lp[KN.L_P0] = 1.0 / 1000.0
    lp[KN.L_FORGET] = 1.0
    lp[KN.L_BOUND] = 10.0
    ls[KN.L_P00] = ls[KN.L_P11] = lp[KN.L_P0]
    # before anything is learned: the full guard, whatever the output
    for y in (0.0, 0.3, 0.9):
        assert KN._widening(ls, lp, y, 4.0) == pytest.approx(4.0)
    # after n samples at y = 0.5, P = (P0⁻¹·I + n·φφᵀ)⁻¹ exactly (no forgetting)
    y, n = 0.5, 3000
    for _ in range(n):
        KN._rls_learn(ls, lp, y, y, 0.0)
    phi = np.array([1.0, y])
    P = np.linalg.inv(np.eye(2) * 1000.0 + n * np.outer(phi, phi))
    u = math.sqrt(phi @ P @ phi / (lp[KN.L_P0] * (phi @ phi)))
    assert KN._widening(ls, lp, y, 4.0) == pytest.approx(1.0 + 3.0 * u, rel=1e-6)
    # along φ the information is the prior's plus n·|φ|²: u = (1 + n·|φ|²·P0)^(−1/2)
    assert u == pytest.approx(1.0 / math.sqrt(1.0 + n * (phi @ phi) / 1000.0))


def test_guard_one_is_the_protected_scheme_bit_for_bit(synth_model, data):
    names = synth_model.config.names
    S, _ = _offset_engine(synth_model, data, 0.5)
    a = Scheme(synth_model).run(S, data.t)
    b = Scheme(synth_model, _guarded(synth_model, 1.0, synth_model.settings.track_prior_s)
               ).run(S, data.t)
    for name in ("V", "G", "R_slow", "AE", "LE"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert names  # the model has sensors


def test_an_offset_engine_is_learned_not_accommodated_and_a_later_failure_is_caught(
        synth_model, data):
    model = synth_model
    names = model.config.names
    i = model.monitored.index(SENSOR)
    S, off = _offset_engine(model, data, 2.0)
    # without the guard the offset engine is a false accommodation from the first decision on
    plain = Scheme(model).run(S, data.t)
    assert plain.AE[:, i].any()
    sch = Scheme(model, _guarded(model, 4.0))
    tr = sch.run(S, data.t)
    assert not tr.AE[:, i].any(), "the engine's own offset was accommodated"
    cor = sch.corrections()["residual"][SENSOR]
    assert cor["offset"] == pytest.approx(off, rel=0.25)  # the correction learned the engine
    w = sch.widening()[SENSOR]
    assert 1.0 < w < 2.0  # the thresholds tightened towards T_slow as it settled
    # a step of 2 × T_slow once the correction has settled: caught, and never learned
    t0 = 2000.0
    ts = float(model.thresholds.T_slow[i])
    f = Fault(SENSOR, "step", t0, amplitude=2.0 * ts)
    S2 = inject(data.t, S, names, [f], seed=0)
    sch2 = Scheme(model, _guarded(model, 4.0))
    tr2 = sch2.run(S2, data.t)
    m = run_metrics(tr2, [f], S)["faults"][0]
    assert m["accommodated_s"] is not None and m["accommodated_s"] < 20.0
    assert sch2.corrections()["residual"][SENSOR]["last_learned_s"] < t0
    assert not tr2.AE[data.t < t0, i].any()


def test_streaming_equals_batch_with_the_guard(synth_model, data):
    S, _ = _offset_engine(synth_model, data, 2.0)
    st = _guarded(synth_model, 4.0)
    n = 3000
    batch = Scheme(synth_model, st).run(S[:n], data.t[:n])
    sch = Scheme(synth_model, st)
    k = len(synth_model.monitored)
    m = len(synth_model.config.names)
    V = np.empty((n, m))
    AE = np.zeros((n, k), dtype=bool)
    for r in range(n):
        V[r], status = sch.step(S[r], data.t[r])
        AE[r] = status.AE
    np.testing.assert_array_equal(V, batch.V)
    np.testing.assert_array_equal(AE, batch.AE)


def test_the_trace_records_the_widened_threshold_the_step_used(synth_model, data):
    """The threshold in force of the trace (T_slow_eff) is the one the compiled step compared
    |R_slow| with, the guard's widening included: on the offset engine the slow residual stands
    above T_slow for minutes without an episode (the guard holds it off), so the recorded
    threshold must stand above |R_slow| there; and a loop of ``step_into`` records the same
    thresholds as the batch replay."""
    model = synth_model
    i = model.monitored.index(SENSOR)
    S, _ = _offset_engine(model, data, 2.0)
    st = _guarded(model, 4.0)
    sch = Scheme(model, st)
    assert sch.threshold_varies and not Scheme(model).threshold_varies
    tr = sch.run(S, data.t)
    assert not tr.AE[:, i].any()
    ts = float(model.thresholds.T_slow[i])
    rs = np.abs(tr.R_slow[:, i])
    eff = tr.T_slow_eff[:, i]
    over = rs > ts
    assert over.sum() > 100, "the case does not exercise the widening"
    # without the widening the trace would show minutes over the threshold with no episode
    assert np.all(rs[over] <= eff[over] * (1.0 + 1e-12))
    assert eff.min() >= ts * (1.0 - 1e-12) and eff.max() > 2.0 * ts
    # the widening is the guard's, sample by sample: w = 4 before anything is learned
    assert eff[0] == pytest.approx(4.0 * ts, rel=1e-12)
    # streaming records the same
    n = 2000
    sch2 = Scheme(model, st)
    k, m = len(model.monitored), len(model.config.names)
    V, A, G, R, RF, RS = (np.empty((n, c)) for c in (m, k, k, k, k, k))
    LE, AE, LAT, HB = (np.zeros((n, k), dtype=bool) for _ in range(4))
    TSE = np.empty((n, k))
    LEARN = np.zeros(n, dtype=bool)
    for r in range(n):
        LEARN[r] = sch2.step_into(S[r], data.t[r], (V[r], A[r], G[r], R[r], RF[r], RS[r], LE[r],
                                                    AE[r], LAT[r], HB[r]), TSE[r])
    tr2 = sch2.trace_of(data.t[:n], S[:n], V, A, G, R, RF, RS, LE, AE, LAT, LEARN, HB, TSE)
    np.testing.assert_array_equal(tr2.T_slow_eff, tr.T_slow_eff[:n])
    # a varying threshold cannot be traced without what the step recorded: one clear error
    with pytest.raises(ValueError, match="threshold the step recorded"):
        sch2.trace_of(data.t[:n], S[:n], V, A, G, R, RF, RS, LE, AE, LAT, LEARN, HB)


def test_the_transient_allowance_in_force_by_hand(synth_model, data):
    """With a transient allowance β the threshold in force is T_slow + β·act, act the low-pass
    of |ΔG| from the first sample (by hand, from the trace's G), also for a scheme carried on
    from an earlier run (its act continues)."""
    from scipy.signal import lfilter

    model = synth_model
    st = model.settings.with_(activity_gain=2.0, activity_tau_s=3.0)
    S = data.array(model.config.names)
    whole = Scheme(model, st).run(S, data.t)
    a = math.exp(-1.0 / (3.0 * RATE))
    for i in range(len(model.monitored)):
        d = np.abs(np.diff(whole.G[:, i], prepend=whole.G[0, i]))
        act = lfilter([1.0 - a], [1.0, -a], d)
        beta = 2.0 * RATE  # the gain per sample (act per sample, β per second)
        np.testing.assert_allclose(whole.T_slow_eff[:, i],
                                   model.thresholds.T_slow[i] + beta * act, rtol=1e-9, atol=1e-12)
    sch = Scheme(model, st)
    h = len(data.t) // 2
    sch.run(S[:h], data.t[:h])
    second = sch.run(S[h:], data.t[h:], reset=False)
    np.testing.assert_array_equal(second.T_slow_eff, whole.T_slow_eff[h:])


def test_adapted_calibration_ignores_each_recordings_own_offset(synth_model):
    """Two validation recordings, one of them read 3 × T_slow high: the adapted thresholds are
    those of the residuals with each recording's affine fit removed (so the offset does not
    raise them), and the guard is what the uncorrected offset would need."""
    from sfdia.io.load import join_recordings

    model = synth_model
    names = model.config.names
    i = model.monitored.index(SENSOR)
    a = synthetic_table(900.0, RATE, seed=51)
    b = synthetic_table(900.0, RATE, seed=52)
    off = 3.0 * float(model.thresholds.T_slow[i])
    Sb = b.array(names)
    Sb[:, names.index(SENSOR)] += off
    b2 = type(b).from_arrays(b.t, {n: Sb[:, j] for j, n in enumerate(names)}, b.units)
    joined = join_recordings([a, b2], ["a", "b"], RATE)
    plain = tune(model, joined, method="ours")
    adapted = tune(model, joined, method="ours", adapted=True)
    assert plain.thresholds.T_slow[i] > off  # the offset sets the fleet-blind threshold
    assert adapted.thresholds.T_slow[i] < 0.5 * off
    assert adapted.guards[SENSOR] == pytest.approx(
        plain.thresholds.T_slow[i] / adapted.thresholds.T_slow[i], rel=0.05)
    st = adapted.guarded_settings(model.settings)
    assert st.for_sensor(SENSOR).track_guard == pytest.approx(adapted.guards[SENSOR])
    with pytest.raises(Exception, match="ours"):
        tune(model, joined, method="seed", adapted=True)


def test_affine_correction_by_hand():
    G = np.linspace(0.0, 10.0, 101)
    S = 2.0 + 1.5 * G
    r, a, b = affine_corrected(S, G, np.ones(101, dtype=bool), lo_span=10.0)
    assert (a, b) == pytest.approx((2.0, 1.5))
    np.testing.assert_allclose(r, 0.0, atol=1e-9)
    # an estimate that hardly moved: an offset only (b = 1), as the scheme's commissioning
    G2 = 5.0 + 1e-3 * np.sin(np.arange(101))
    r2, a2, b2 = affine_corrected(G2 + 4.0, G2, np.ones(101, dtype=bool), lo_span=10.0)
    assert b2 == 1.0 and a2 == pytest.approx(4.0)
    np.testing.assert_allclose(r2, 0.0, atol=1e-9)


def test_restart_keeps_what_the_engine_taught_and_starts_the_trip_afresh(synth_model, data):
    S, _off = _offset_engine(synth_model, data, 2.0)
    n = 6000
    sch = Scheme(synth_model, _guarded(synth_model, 4.0))
    sch.run(S[:n], data.t[:n])
    before = sch.corrections()
    w_before = sch.widening()[SENSOR]
    sch.restart()
    assert sch.corrections() == before  # the corrections and what they learned stay
    fresh = Scheme(synth_model, _guarded(synth_model, 4.0))
    t2 = data.t[:600] - data.t[0]
    a = sch.run(S[:600], t2, reset=False)
    b = fresh.run(S[:600], t2)
    # a new trip: filters and warm-up start again (nothing decided in the warm-up) ...
    warm = t2 < synth_model.settings.warmup_s
    assert not a.AE[warm].any()
    # ... with the thresholds as tight as the correction has earned, not the full guard
    assert sch.widening()[SENSOR] <= w_before + 1e-9 < fresh.widening()[SENSOR]
    assert np.abs(a.R_slow[-100:, 0]).max() < np.abs(b.R_slow[-100:, 0]).max()


@pytest.mark.parametrize("bad", [0.5, 0.0, -1.0, 101.0, float("nan"), "2", True])
def test_a_bad_guard_is_one_clear_error(bad):
    from sfdia.errors import ConfigError
    from sfdia.scheme import SchemeSettings

    with pytest.raises(ConfigError, match="track_guard"):
        SchemeSettings(track_guard=bad)
    with pytest.raises(ConfigError, match="track_guard"):
        SchemeSettings(sensors={"PRES": {"track_guard": bad}})
