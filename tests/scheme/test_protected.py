"""The protected online adaptation (kernel step 7): a failure is never learned, whatever its size,
sign or shape; learning of healthy sensors goes on; the correction is exact RLS and bounded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.scheme import Scheme
from sfdia.scheme import kernel as KN
from sfdia.synthetic import synthetic_table

RATE = 5.0
T0 = 500.0  # onset: after the warm-up and long enough for the correction to have learned


@pytest.fixture(scope="module")
def data():
    return synthetic_table(T0 + 200.0, RATE, seed=31)


def _faults(model, sensor):
    i = model.monitored.index(sensor)
    ts = float(model.thresholds.T_slow[i])
    lo, hi = model.validation_range[sensor]
    H = 0.5 * (hi - lo)  # the seed's amplitude: 50 % of the validation range
    return {
        "step +1.5 T_slow": Fault(sensor, "step", T0, amplitude=1.5 * ts),
        "step -1.5 T_slow": Fault(sensor, "step", T0, amplitude=-1.5 * ts),
        "step +5 T_slow": Fault(sensor, "step", T0, amplitude=5.0 * ts),
        "ramp, the seed's slope": Fault(sensor, "ramp", T0, amplitude=H, ramp_s=100.0),
        "ramp, half the seed's slope": Fault(sensor, "ramp", T0, amplitude=-H, ramp_s=200.0),
        "intermittent": Fault(sensor, "intermittent", T0, amplitude=2.0 * ts, pulse_s=20.0,
                              gap_s=20.0, pulses=3),
        "stuck": Fault(sensor, "stuck", T0),
    }


@pytest.mark.parametrize("sensor", ["PRES", "TEMP", "FUELP"])
def test_a_failure_is_never_learned_and_the_healthy_sensors_keep_learning(synth_model, data,
                                                                          sensor):
    model = synth_model
    names = model.config.names
    clean = data.array(names)
    for label, f in _faults(model, sensor).items():
        S = inject(data.t, clean, names, [f], seed=0)
        sch = Scheme(model)
        assert sch.settings.adaptation == "protected"
        trace = sch.run(S, data.t)
        m = run_metrics(trace, [f], clean)["faults"][0]
        assert m["accommodated_s"] is not None, f"{sensor} {label}: not detected"
        cor = sch.corrections()
        # no network that sees the failed sensor ever learned a sample from the onset on ...
        for bank in ("residual", "approximation"):
            for name in (model.monitored if bank == "approximation" else [sensor]):
                last = cor[bank][name]["last_learned_s"]
                assert last is not None and last < T0, (sensor, label, bank, name, last)
        # ... while the residual networks of the healthy sensors went on learning
        for name in model.monitored:
            if name != sensor:
                assert cor["residual"][name]["last_learned_s"] > T0 + 60.0, (label, name)


def test_the_seed_adaptation_does_learn_a_failure(synth_model, data):
    """The control: the seed's online learning changes the networks after a mid-size onset (what
    the protected adaptation prevents), so the check above can fail."""
    model = synth_model
    names = model.config.names
    f = _faults(model, "PRES")["step +1.5 T_slow"]
    S = inject(data.t, data.array(names), names, [f], seed=0)
    k0 = int(np.searchsorted(data.t, T0))
    seed = model.settings.with_(adaptation="seed")
    before = Scheme(model, seed)
    before.run(S[:k0], data.t[:k0])
    after = Scheme(model, seed)
    after.run(S, data.t)
    changed = [not np.array_equal(before.network_state()[k], after.network_state()[k])
               for k in ("W", "SIG", "CNT")]
    assert any(changed)


def test_streaming_equals_batch_with_the_correction(synth_model, data):
    names = synth_model.config.names
    S = data.array(names)[:2000]
    t = data.t[:2000]
    a = Scheme(synth_model)
    tr = a.run(S, t)
    b = Scheme(synth_model)
    for k in range(len(t)):
        V, st = b.step(S[k], t[k])
        np.testing.assert_array_equal(st.G, tr.G[k])
        np.testing.assert_array_equal(V, tr.V[k])
    assert a.corrections() == b.corrections()
    np.testing.assert_array_equal(a._lstate, b._lstate)
    assert a.corrections()["residual"]["PRES"]["samples"] > 0


def test_rls_step_by_hand():
    """One step of the correction's least squares against the textbook formulas."""
    lp = np.zeros(KN.N_LPARAMS)
    lp[KN.L_BOUND], lp[KN.L_FORGET], lp[KN.L_P0] = 0.5, 0.99, 0.1
    ls = np.zeros(KN.N_LSTATE)
    ls[KN.L_P00] = ls[KN.L_P11] = 0.1
    yb, y = 0.4, 0.45
    KN._rls_learn(ls, lp, yb, y, 3.0)
    phi = np.array([1.0, yb])
    P = 0.1 * np.eye(2)
    k = P @ phi / (0.99 + phi @ P @ phi)
    th = k * (y - yb)
    P = (P - np.outer(k, phi @ P)) / 0.99
    np.testing.assert_allclose([ls[KN.L_TH0], ls[KN.L_TH1]], th, rtol=1e-14)
    np.testing.assert_allclose([ls[KN.L_P00], ls[KN.L_P01], ls[KN.L_P11]],
                               [P[0, 0], P[0, 1], P[1, 1]], rtol=1e-14)
    assert ls[KN.L_LEARNED] == 1 and ls[KN.L_TLAST] == 3.0
    # the correction applied is clipped to ±B, whatever θ
    ls[KN.L_TH0], ls[KN.L_TH1] = 0.5, 0.5
    assert KN._correction(ls, lp, 1.0) == 0.5
    ls[KN.L_TH0], ls[KN.L_TH1] = -0.5, -0.5
    assert KN._correction(ls, lp, 1.0) == -0.5


def test_rls_with_a_tracking_input_is_the_regularised_least_squares_by_hand():
    """δ = θ₀ + θ₁·ŷ + θ₂·z without forgetting: after n steps θ is the least-squares fit with the
    prior as a ridge, θ = (P₀⁻¹·I + ΦᵀΦ)⁻¹·Φᵀe, and P its inverse information."""
    lp = np.zeros(KN.N_LPARAMS)
    lp[KN.L_BOUND], lp[KN.L_FORGET], lp[KN.L_P0], lp[KN.L_ZFEAT] = 10.0, 1.0, 0.01, 4.0
    ls = np.zeros(KN.N_LSTATE)
    ls[KN.L_P00] = ls[KN.L_P11] = ls[KN.L_P22] = 0.01
    rng = np.random.default_rng(3)
    yb = rng.uniform(0.2, 0.8, 400)
    z = rng.uniform(0.0, 1.0, 400)
    # the engine reads 0.02 + 0.05·ŷ − 0.04·z off the estimate: the correction's true value
    err = 0.02 + 0.05 * yb - 0.04 * z
    for a, b in zip(yb, z, strict=True):
        KN._rls_learn3(ls, lp, a, a + 0.02 + 0.05 * a - 0.04 * b, b, 1.0)
    Phi = np.column_stack([np.ones_like(yb), yb, z])
    info = np.eye(3) / 0.01 + Phi.T @ Phi
    th = np.linalg.solve(info, Phi.T @ err)
    np.testing.assert_allclose([ls[KN.L_TH0], ls[KN.L_TH1], ls[KN.L_TH2]], th, rtol=1e-9)
    P = np.linalg.inv(info)
    np.testing.assert_allclose([ls[KN.L_P00], ls[KN.L_P01], ls[KN.L_P02], ls[KN.L_P11],
                                ls[KN.L_P12], ls[KN.L_P22]],
                               [P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]],
                               rtol=1e-9)
    assert ls[KN.L_LEARNED] == 400
    # the applied correction reads z, and the widening's standard error includes it
    d = KN._correction_z(ls, lp, 0.5, 0.25)
    assert d == pytest.approx(th @ [1.0, 0.5, 0.25], rel=1e-9)
    phi = np.array([1.0, 0.5, 0.25])
    u = math.sqrt(phi @ P @ phi / (0.01 * (phi @ phi)))
    assert KN._widening_z(ls, lp, 0.5, 0.25, 3.0) == pytest.approx(1.0 + 2.0 * u, rel=1e-9)


def test_an_undetected_offset_moves_the_estimate_by_at_most_the_bound(synth_model, data):
    """A bias below the thresholds is learned (it is indistinguishable from the engine), but
    never by more than track_bound · T_slow: a larger fault stays detectable for ever."""
    model = synth_model
    names = model.config.names
    i = model.monitored.index("PRES")
    ts = float(model.thresholds.T_slow[i])
    st = model.settings.with_(track_prior_s=10.0, track_tau_s=100.0)  # learn fast
    f = Fault("PRES", "step", 100.0, amplitude=0.5 * ts)  # below every threshold
    S = inject(data.t, data.array(names), names, [f], seed=0)
    sch = Scheme(model, st)
    tr = sch.run(S, data.t)
    assert not tr.AE[:, i].any()
    learnt = sch.corrections()["residual"]["PRES"]
    assert learnt["samples"] > 100
    bound = st.track_bound * ts
    assert learnt["bound"] == pytest.approx(bound)
    ref = Scheme(model, st.with_(online_learning=False)).run(S, data.t)
    assert np.nanmax(np.abs(tr.G[:, i] - ref.G[:, i])) <= bound * (1 + 1e-9)
    # and it did move toward the bias (the mechanism is alive)
    assert np.nanmax(tr.G[:, i] - ref.G[:, i]) > 0.3 * bound


def test_settings_are_checked():
    from sfdia.errors import ConfigError
    from sfdia.scheme import SchemeSettings

    for bad in ({"adaptation": "fast"}, {"confirm_s": -1.0}, {"track_bound": 2.0},
                {"track_tau_s": 0.0}, {"track_prior_s": math.inf}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            SchemeSettings(**bad)
    assert SchemeSettings.preset("seed-latch").adaptation == "seed"
    assert SchemeSettings.preset("seed-intermittent").adaptation == "seed"
    assert SchemeSettings.preset("unified").adaptation == "protected"


def test_learning_resumes_after_a_repair(synth_model, data):
    """A latched sensor's networks learn nothing while it is failed; once repaired and cleared
    (the DM11 service reset), they learn again after the confirmation horizon (seed rec. b)."""
    model = synth_model
    names = model.config.names
    i = model.monitored.index("PRES")
    ts = float(model.thresholds.T_slow[i])
    f = Fault("PRES", "step", 200.0, amplitude=5.0 * ts, end_s=400.0)  # healed at 400 s
    S = inject(data.t, data.array(names), names, [f], seed=0)
    k_fix = int(np.searchsorted(data.t, 420.0))
    sch = Scheme(model)
    tr = sch.run(S[:k_fix], data.t[:k_fix])
    assert tr.latched[-1, i]  # an episode longer than t_persist_s latched it
    before = sch.corrections()["residual"]["PRES"]["last_learned_s"]
    assert before < 200.0
    assert sch.clear_decisions(["PRES"]) == ["PRES"]
    sch.run(S[k_fix:], data.t[k_fix:], reset=False)
    after = sch.corrections()["residual"]["PRES"]["last_learned_s"]
    assert after > 420.0  # learning of the repaired sensor resumed


def _tracked_engine(n_s: float = 900.0, rate: float = 10.0):
    """An engine whose M1 reads 0.1·(X1 − 50) off the constant estimate 500: a difference that
    is a function of the trusted X1, not of the estimate (constant_model, tests/scheme/conftest.py)."""
    t = np.arange(0.0, n_s, 1.0 / rate)
    x1 = 50.0 + 40.0 * np.sin(2.0 * np.pi * t / 60.0)
    S = np.column_stack([x1, np.full_like(t, 50.0), 500.0 + 0.1 * (x1 - 50.0),
                         np.full_like(t, 500.0)])
    return t, S


def test_a_tracking_input_learns_a_difference_the_estimate_alone_cannot(const_model):
    from sfdia.errors import ModelError
    from sfdia.scheme import SchemeSettings

    # a weak prior (5 s of samples): the difference is learned within the run
    base = SchemeSettings(track_bound=1.0, track_prior_s=5.0, confirm_s=5.0, warmup_s=0.0,
                          domain_margin=0.0)
    # X1 scaled over its own range 0…100, as training scales every input (the estimators hold
    # constants, so nothing else changes)
    const_model.span[0] = 100.0
    t, S = _tracked_engine(1800.0)
    plain = Scheme(const_model, base)
    tp = plain.run(S, t)
    tracked = Scheme(const_model, base.with_(sensors={"M1": {"track_input": "X1"}}))
    tt = tracked.run(S, t)
    late = t > 1200.0
    rms = lambda r: float(np.sqrt(np.mean(r[late] ** 2)))  # noqa: E731
    # the difference's RMS is 0.1·40/√2 = 2.83: the plain correction (an offset, the estimate
    # being constant) leaves it; the tracked one learns it, but for the prior's pull toward no
    # correction (a ridge: 50 samples of prior against some 1 400 of information along z)
    assert rms(tp.R[:, 0]) == pytest.approx(2.83, rel=0.05)
    assert rms(tt.R[:, 0]) < 0.15
    cor = tracked.corrections()["residual"]["M1"]
    # δ = 0.1·(X1 − 50) units = 0.01·z − 0.005 in scaled units (z = X1/100, M1 per 1000)
    assert cor["track_input"] == "X1" and cor["theta2"] == pytest.approx(0.01, rel=0.05)
    # M2 has no difference and no tracking input: the same in both
    np.testing.assert_array_equal(tt.R[:, 1], tp.R[:, 1])
    assert "theta2" not in tracked.corrections()["residual"]["M2"]
    # streaming equals batch with a tracking input
    st = Scheme(const_model, base.with_(sensors={"M1": {"track_input": "X1"}}))
    R = np.array([st.step(S[r], float(t[r]))[1].R for r in range(len(t))])
    np.testing.assert_array_equal(R, tt.R)
    np.testing.assert_array_equal(st._lstate, tracked._lstate)
    # a correction with an input term cannot be folded into the networks
    with pytest.raises(ModelError, match="cannot be folded"):
        tracked.adapted_model()
    plain.adapted_model()  # the plain one can


def test_a_tracking_input_must_be_a_trusted_feature(const_model):
    from sfdia.errors import ConfigError, ModelError
    from sfdia.scheme import SchemeSettings

    with pytest.raises(ModelError, match="'M2' reads M2, a monitored sensor"):
        Scheme(const_model, SchemeSettings(sensors={"M1": {"track_input": "M2"}}))
    with pytest.raises(ModelError, match="'OT' is not a feature of this model"):
        Scheme(const_model, SchemeSettings(track_input="OT"))
    with pytest.raises(ConfigError, match=r"sensors\.M1\.track_input: expected a feature name"):
        SchemeSettings(sensors={"M1": {"track_input": 3}})
