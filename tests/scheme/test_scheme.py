"""The scheme's blocks against hand-computed values; streaming = batch; save/load; end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.errors import DataError, ModelError
from sfdia.scheme import Scheme, SchemeSettings, Thresholds
from sfdia.training import load_model, save_model

RATE = 10.0


def _frame(n: int, m1: np.ndarray | float = 500.0, m2: np.ndarray | float = 500.0) -> np.ndarray:
    S = np.empty((n, 4))
    S[:, 0] = 50.0
    S[:, 1] = 40.0
    S[:, 2] = m1
    S[:, 3] = m2
    return S


def test_filters_follow_the_exact_discretisation(const_model):
    """Step H on M1 at sample 0: fast_k = H·(1 − a^(k+1)), a = exp(−ω·Ts) (exact for a held input)."""
    H = 5.0  # below every threshold: no decision interferes
    st = SchemeSettings(online_learning=False, warmup_s=0.0)
    tr = Scheme(const_model, st).run(_frame(200, 500.0 + H))
    k = np.arange(200)
    for col, omega in ((tr.R_fast, 1.0), (tr.R_slow, 0.3)):
        a = math.exp(-omega / RATE)
        np.testing.assert_allclose(col[:, 0], H * (1 - a ** (k + 1)), rtol=1e-12)
        # the analytic continuous step response at t = (k+1)·Ts
        np.testing.assert_allclose(col[:, 0], H * (1 - np.exp(-omega * (k + 1) / RATE)), rtol=1e-12)
    np.testing.assert_allclose(tr.R[:, 0], H)
    assert not tr.AE.any() and tr.LE.all()
    # the sign of a failure does not matter: the tests are on |filtered residual|
    neg = Scheme(const_model, st).run(_frame(200, 500.0 - 30.0))
    pos = Scheme(const_model, st).run(_frame(200, 500.0 + 30.0))
    np.testing.assert_array_equal(neg.AE, pos.AE)
    np.testing.assert_array_equal(neg.LE, pos.LE)


def test_learning_stops_when_fast_crosses_and_accommodation_when_slow_crosses(const_model):
    H = 100.0
    S = _frame(300)
    S[100:, 2] += H
    tr = Scheme(const_model, SchemeSettings.preset("seed-latch")).run(S)
    a_f, a_s = math.exp(-1.0 / RATE), math.exp(-0.3 / RATE)
    # first sample index j ≥ 0 after onset with H(1 − a^(j+1)) > T
    j_le = math.ceil(math.log(1 - 10.0 / H) / math.log(a_f) - 1)
    j_ae = math.ceil(math.log(1 - 20.0 / H) / math.log(a_s) - 1)
    assert np.argmax(~tr.LE[:, 0]) == 100 + j_le
    assert np.argmax(tr.AE[:, 0]) == 100 + j_ae
    assert not tr.AE[:, 1].any()  # isolation: M2 untouched
    # accommodated samples carry the estimate, others the sensor
    acc = tr.AE[:, 0]
    np.testing.assert_array_equal(tr.V[acc, 2], tr.A[acc, 0])
    np.testing.assert_array_equal(tr.V[~acc, 2], S[~acc, 2])
    np.testing.assert_array_equal(tr.V[:, [0, 1, 3]], S[:, [0, 1, 3]])


def _pulses(n, starts, width, H):
    m1 = np.full(n, 500.0)
    for s in starts:
        m1[s : s + width] += H
    return m1


def test_seed_latch_preset_latches_on_first_episode(const_model):
    S = _frame(600, _pulses(600, [100], 100, 100.0))
    tr = Scheme(const_model, SchemeSettings.preset("seed-latch")).run(S)
    on = np.argmax(tr.AE[:, 0])
    assert tr.latched[on, 0] and tr.AE[on:, 0].all() and tr.latched[-1, 0]
    # learning off for good from the first latch
    assert not tr.learning[on:].any()


def test_seed_intermittent_preset_latches_at_third_pulse(const_model):
    S = _frame(1400, _pulses(1400, [100, 500, 900], 200, 100.0))
    tr = Scheme(const_model, SchemeSettings.preset("seed-intermittent")).run(S)
    ae = tr.AE[:, 0].astype(int)
    starts = np.flatnonzero(np.diff(ae) == 1) + 1
    ends = np.flatnonzero(np.diff(ae) == -1) + 1
    assert len(starts) == 3 and len(ends) == 2  # released twice, latched at the third
    assert not tr.latched[: starts[2], 0].any() and tr.latched[starts[2] :, 0].all()
    # released when |slow| falls back below T_slow (release_ratio 1, on the slow residual)
    for e in ends:
        assert abs(tr.R_slow[e, 0]) < 20.0 <= abs(tr.R_slow[e - 1, 0])


def test_unified_logic_every_transition(const_model):
    """idle → episode → released (hysteresis on fast) → … → latched after n_latch episodes."""
    st = SchemeSettings(n_latch=2, t_persist_s=1e9, release_on="fast", release_ratio=0.5, warmup_s=0.0)
    S = _frame(1000, _pulses(1000, [100, 500], 150, 100.0))
    tr = Scheme(const_model, st).run(S)
    ae = tr.AE[:, 0].astype(int)
    starts = np.flatnonzero(np.diff(ae) == 1) + 1
    ends = np.flatnonzero(np.diff(ae) == -1) + 1
    assert len(starts) == 2 and len(ends) == 1
    e = ends[0]
    assert abs(tr.R_fast[e, 0]) < 5.0 <= abs(tr.R_fast[e - 1, 0])  # release at 0.5·T_fast
    assert tr.latched[starts[1]:, 0].all() and not tr.latched[: starts[1], 0].any()
    # an episode longer than t_persist latches on its own
    st2 = SchemeSettings(n_latch=10, t_persist_s=3.0, warmup_s=0.0)
    tr2 = Scheme(const_model, st2).run(_frame(600, _pulses(600, [100], 400, 100.0)))
    on = np.argmax(tr2.AE[:, 0])
    lat = np.argmax(tr2.latched[:, 0])
    assert lat - on == pytest.approx(3.0 * RATE, abs=1)
    assert tr2.AE[lat:, 0].all()


def test_warm_up_blocks_decisions_and_learning_but_not_invalid_values(const_model):
    S = _frame(600)
    S[50:, 2] += 100.0  # a fault during warm-up (first 30 s = 300 samples)
    S[100:110, 3] = np.nan  # an invalid value is accommodated even during warm-up
    tr = Scheme(const_model, SchemeSettings(warmup_s=30.0, n_latch=5)).run(S)
    assert not tr.AE[:300, 0].any() and tr.AE[300, 0]
    assert tr.AE[100:110, 1].all()
    assert not tr.learning[:300].any()


def test_persistence_rejects_short_excursions(const_model):
    S = _frame(800, _pulses(800, [100], 10, 100.0))  # a 1 s glitch
    S[400:, 2] += 100.0  # a real step
    tr = Scheme(const_model, SchemeSettings(warmup_s=0.0, persist_s=2.0)).run(S)
    assert not tr.AE[:400, 0].any()
    over = np.flatnonzero(np.abs(tr.R_slow[400:, 0]) > 20.0)[0] + 400
    assert np.argmax(tr.AE[:, 0]) == over + 20  # 2 s at 10 Hz after the first crossing
    tr0 = Scheme(const_model, SchemeSettings(warmup_s=0.0)).run(S)
    assert tr0.AE[100:140, 0].any()  # without persistence the glitch is accommodated


def test_accommodation_switch_off_detects_but_never_replaces(const_model):
    S = _frame(300)
    S[100:, 2] += 100.0
    tr = Scheme(const_model, SchemeSettings(accommodation=False, warmup_s=0.0)).run(S)
    assert tr.AE[:, 0].any()
    np.testing.assert_array_equal(tr.V, S)


def test_learning_only_while_every_le_is_one(const_model):
    S = _frame(400)
    S[:, 0] = np.linspace(10, 90, 400)
    S[200:, 3] += 60.0  # M2 fails: learning must stop for every network
    sch = Scheme(const_model, SchemeSettings(eta_online=1e-2, warmup_s=0.0))
    tr = sch.run(S)
    assert tr.learning[:200].all()
    stop = np.argmax(~tr.LE[:, 1])
    assert not tr.learning[stop:].any()


def test_invalid_values_are_accommodated_and_held(const_model):
    S = _frame(200)
    S[50:60, 2] = np.nan  # dropout of a monitored sensor
    S[120:130, 0] = np.nan  # dropout of a trusted input
    S[150, 3] = 5000.0  # out of the valid range
    tr = Scheme(const_model, SchemeSettings(eta_online=1e-2, warmup_s=0.0)).run(S)
    assert tr.AE[50:60, 0].all() and np.isfinite(tr.V[50:60, 2]).all()
    assert not tr.learning[50:60].any() and not tr.learning[120:130].any()
    assert tr.AE[150, 1]
    assert np.isfinite(tr.G).all() and np.isfinite(tr.A).all()


def test_streaming_equals_batch_with_learning(synth_model):
    from sfdia.synthetic import synthetic_table

    te = synthetic_table(300, 5.0, seed=13)
    S = te.array(synth_model.config.names)
    S[600:, synth_model.config.index("PRES")] += 60.0
    st = SchemeSettings(eta_online=1e-3)
    a = Scheme(synth_model, st)
    tr = a.run(S, te.t)
    b = Scheme(synth_model, st)
    rows = [b.step(S[r], te.t[r]) for r in range(len(S))]
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), tr.V)
    np.testing.assert_array_equal(np.array([r[1].R_slow for r in rows]), tr.R_slow)
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)
    assert tr.learning[:500].any()
    for key, val in a.network_state().items():
        np.testing.assert_array_equal(val, b.network_state()[key], err_msg=key)
    # the recording fast path gives the same rows
    c = Scheme(synth_model, st)
    n, m, k = S.shape[0], S.shape[1], len(synth_model.monitored)
    V = np.empty((n, m))
    RS = np.empty((n, k))
    other = [np.empty(k) for _ in range(4)]
    flags = [np.zeros(k, dtype=np.bool_) for _ in range(3)]
    for r in range(n):
        c.step_into(S[r], te.t[r], (V[r], *other, RS[r], *flags))
    np.testing.assert_array_equal(V, tr.V)
    np.testing.assert_array_equal(RS, tr.R_slow)
    # the model itself is never modified by online learning
    c = Scheme(synth_model, st).run(S, te.t)
    np.testing.assert_array_equal(c.V, tr.V)


def test_step_accepts_a_mapping_and_rejects_unknown_sensors(const_model):
    sch = Scheme(const_model)
    V, status = sch.step({"X1": 50.0, "X2": 40.0, "M1": 500.0, "M2": 500.0})
    assert V.shape == (4,) and not status.AE.any()
    with pytest.raises(DataError, match="unknown sensor"):
        sch.step({"X9": 1.0})
    with pytest.raises(DataError, match="shape"):
        sch.step(np.zeros(3))


def test_run_rejects_data_at_another_rate(const_model):
    with pytest.raises(DataError, match="resample"):
        Scheme(const_model).run(_frame(50), t=np.arange(50) * 0.2)


def test_model_without_thresholds_is_refused(const_model):
    const_model.thresholds = None
    with pytest.raises(ModelError, match="sfdia tune"):
        Scheme(const_model)


def test_save_load_round_trip_is_bit_for_bit(synth_model, tmp_path):
    from sfdia.synthetic import synthetic_table

    te = synthetic_table(200, 5.0, seed=14)
    save_model(synth_model, tmp_path / "m")
    back = load_model(tmp_path / "m")
    a = Scheme(synth_model).run(te)
    b = Scheme(back).run(te)
    for f in ("V", "A", "G", "R_fast", "R_slow"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    # overwriting an existing model directory is atomic and keeps it loadable
    save_model(back, tmp_path / "m")
    assert load_model(tmp_path / "m").thresholds is not None


def test_load_errors_are_clear(tmp_path):
    with pytest.raises(ModelError, match="not a model directory"):
        load_model(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_model(tmp_path)


@pytest.mark.parametrize("sensor", ["PRES", "TEMP", "FUELP"])
def test_step_failure_accommodated_within_seconds(synth_model, sensor):
    from sfdia.synthetic import synthetic_table

    te = synthetic_table(600, 5.0, seed=15)
    names = synth_model.config.names
    S = te.array(names)
    truth = S.copy()
    j = names.index(sensor)
    lo, hi = synth_model.validation_range[sensor]
    onset = 1500
    S[onset:, j] += 0.5 * (hi - lo)
    tr = Scheme(synth_model).run(S, te.t)
    i = tr.monitored_index(sensor)
    assert not tr.AE[:onset, :].any()
    delay = np.argmax(tr.AE[onset:, i]) / 5.0
    assert tr.AE[onset:, i].any() and delay <= 3.0
    acc = tr.AE[:, i]
    err = np.sqrt(np.mean((tr.V[acc, j] - truth[acc, j]) ** 2)) / np.ptp(truth[:, j])
    assert err < 0.05  # the estimate replaces the failed sensor to within 5 % of range


def test_nominal_run_raises_no_alarm(synth_model):
    from sfdia.synthetic import synthetic_table

    te = synthetic_table(1200, 5.0, seed=16)
    tr = Scheme(synth_model).run(te)
    assert not tr.AE.any()


def test_thresholds_must_cover_every_monitored_sensor(const_model):
    bad = Thresholds(np.array([1.0]), np.array([2.0]))
    with pytest.raises(ModelError, match="one per monitored sensor"):
        Scheme(const_model, thresholds=bad)


def test_a_sudden_fault_is_never_learned(synth_model):
    """The residual-bank estimate must not follow a step on its own sensor (online learning on)."""
    from sfdia.synthetic import synthetic_table

    te = synthetic_table(400, 5.0, seed=17)
    names = synth_model.config.names
    S = te.array(names)
    clean = Scheme(synth_model, SchemeSettings(eta_online=1e-3)).run(S.copy(), te.t)
    j = names.index("PRES")
    S[1000:, j] += 90.0
    tr = Scheme(synth_model, SchemeSettings(eta_online=1e-3)).run(S, te.t)
    i = tr.monitored_index("PRES")
    np.testing.assert_allclose(tr.G[1000:1100, i], clean.G[1000:1100, i], atol=1.0)
    assert not tr.learning[1000:].any()


def test_domain_hand_back_passes_the_sensor_on_outside_the_training_domain(const_model):
    """While a trusted input is outside its training range (+10 % of its span), an accommodated
    (even latched) sensor is handed back and nothing is learned; back inside, the replacement
    resumes. With the hand-back off the replacement goes on."""
    const_model.span[0] = 50.0  # X1 trained over 0..50: X1 = 60 is 20 % of the span outside
    S = _frame(600)
    S[100:, 2] += 100.0  # M1 fails for good
    S[300:400, 0] = 60.0
    st = SchemeSettings(warmup_s=0.0, t_persist_s=2.0, domain_margin=0.1, eta_online=1e-3)
    tr = Scheme(const_model, st).run(S)
    assert tr.AE[120:300, 0].all() and tr.latched[300:, 0].all()
    assert not tr.AE[300:400, 0].any()
    np.testing.assert_array_equal(tr.V[300:400, 2], S[300:400, 2])  # the reading itself
    assert tr.AE[400:, 0].all()
    assert not tr.learning[300:400].any()
    kept = Scheme(const_model, st.with_(domain_handback=False)).run(S)
    assert kept.AE[120:, 0].all()
    # a margin of 0 switches the check off altogether
    off = Scheme(const_model, st.with_(domain_margin=0.0)).run(S)
    assert off.AE[120:, 0].all()
