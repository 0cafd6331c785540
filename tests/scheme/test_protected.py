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
