"""Every sensor monitored: the generalised scheme (sfdia.scheme.generalised, gkernel)."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError, ModelError
from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.scheme import gkernel as GK
from sfdia.scheme.generalised import GeneralisedScheme, make_scheme
from sfdia.signals import SensorConfig, config_from_dict

# --- the signature logic on hand-made patterns --------------------------------------------------
# three sensors, single sets: set k reads every sensor but k; every residual fine enough
SIG3 = np.array([[0, 1, 1],  # a failure of sensor 0: set 0 quiet, sets 1 and 2 fire
                 [1, 0, 1],
                 [1, 1, 0]], dtype=np.int8)


@pytest.mark.parametrize(("fired", "code", "hyp"), [
    ([0, 0, 0], GK.NOMINAL, -1),
    ([0, 1, 1], GK.ISOLATED, 0),
    ([1, 0, 1], GK.ISOLATED, 1),
    ([1, 1, 0], GK.ISOLATED, 2),
    ([0, 1, 0], GK.INCOMPLETE, -1),  # consistent with sensor 0 or 2, not yet complete
    ([1, 1, 1], GK.NOT_ISOLABLE, -1),  # two failures at once: no set is quiet
])
def test_signature_table_of_single_sets(fired, code, hyp):
    assert GK.match_pattern(np.array(fired, dtype=np.bool_), SIG3) == (code, hyp)


def test_a_may_fire_set_is_not_waited_for_and_a_quiet_one_decides():
    # sensor 0's residual in set 2 is too coarse: set 2 may fire for it, sensor 0 is isolated
    # as soon as set 1 fires; a failure that fires set 0 cannot be sensor 0's
    sig = SIG3.copy()
    sig[0, 2] = -1
    assert GK.match_pattern(np.array([0, 1, 0], dtype=np.bool_), sig) == (GK.ISOLATED, 0)
    assert GK.match_pattern(np.array([0, 1, 1], dtype=np.bool_), sig) == (GK.ISOLATED, 0)
    assert GK.match_pattern(np.array([1, 1, 0], dtype=np.bool_), sig) == (GK.ISOLATED, 2)


def test_pair_sets_isolate_two_failures():
    # 4 sensors, 4 single sets then the pair set {0, 1}; hypotheses: 4 singles, the pair (0, 1)
    sig = np.array([[0, 1, 1, 1, 0],
                    [1, 0, 1, 1, 0],
                    [1, 1, 0, 1, 1],
                    [1, 1, 1, 0, 1],
                    [1, 1, 1, 1, 0]], dtype=np.int8)
    assert GK.match_pattern(np.array([1, 1, 1, 1, 0], dtype=np.bool_), sig) == (GK.ISOLATED, 4)
    assert GK.match_pattern(np.array([0, 1, 1, 1, 0], dtype=np.bool_), sig) == (GK.ISOLATED, 0)
    # two failures without a pair set of their own: every set fires
    assert GK.match_pattern(np.ones(5, dtype=np.bool_), sig) == (GK.NOT_ISOLABLE, -1)


def test_a_partner_about_to_match_on_the_fast_scores_holds_the_isolation():
    """Sensors 0 and 1 mostly explain each other (each one's residual in the other's set is too
    coarse: −1). A failure of 0 fires set 2 first; sensor 1's only must-fire set is set 2, so
    the slow pattern names 1 for a moment while 0's second must-fire set (3) is still rising.
    When the fast score of set 3 is already over its threshold, 0 is as possible as 1: wait."""
    sig = np.array([[0, -1, 1, 1],  # sensor 0: set 0 quiet, sets 2 and 3 must fire
                    [-1, 0, 1, 0],  # sensor 1: set 1 quiet, set 2 must fire
                    [1, 1, 0, 1],
                    [1, 1, 1, 0]], dtype=np.int8)
    zs = np.array([0.3, 0.4, 1.6, 0.7])  # slow scores: only set 2 over its threshold
    fired = zs > 1.0
    assert GK.match_pattern(fired, sig) == (GK.ISOLATED, 1)
    rising = np.array([0.5, 0.6, 2.4, 1.2])  # fast: set 3 over too, set 0 still quiet
    assert GK.rival_pending(1, rising, zs, sig)
    calm = np.array([0.5, 0.6, 2.4, 0.9])  # fast: set 3 below: nothing else is as possible
    assert not GK.rival_pending(1, calm, zs, sig)
    # a rival whose quiet set fired on the slow scores is out, however its must-fire sets look
    assert not GK.rival_pending(1, rising, np.array([1.2, 0.4, 1.6, 0.7]), sig)
    # once 0's pattern is complete on the slow scores it matches alone (set 3 is 1's quiet set)
    assert GK.match_pattern(np.array([0, 0, 1, 1], dtype=np.bool_), sig) == (GK.ISOLATED, 0)
    assert not GK.rival_pending(0, rising, np.array([0.3, 0.4, 1.6, 1.1]), sig)


def test_two_columns_alike_are_not_isolable():
    sig = np.array([[0, 1], [0, 1]], dtype=np.int8)
    assert GK.match_pattern(np.array([0, 1], dtype=np.bool_), sig) == (GK.NOT_ISOLABLE, -1)


# --- a trained model --------------------------------------------------------------------------
def test_every_residual_of_set_k_is_blind_to_k(gos_model):
    m = gos_model
    names = m.config.names
    assert len(m.sets) == len(names) and len(m.residuals) == len(names) * (len(names) - 1)
    for r in m.residuals:
        srcs = {m.source(f) for f in r.inputs}
        assert r.excluded[0] not in srcs and r.target not in srcs and r.target != r.excluded[0]
    sens = m.sensitivity()
    assert np.array_equal(sens, ~np.eye(len(names), dtype=bool))
    assert m.isolability()["isolable"] == names


def test_a_step_on_each_sensor_is_isolated_to_it_and_the_nominal_run_is_quiet(gos_model, gos_data):
    m = gos_model
    te = gos_data[2]
    names = m.config.names
    X, t, rng = te.array(names), te.t, m.ranges()
    sch = GeneralisedScheme(m)
    nominal = run_metrics(sch.run(X, t), [], None)
    assert nominal["false_accommodations"] == []
    for s in names:
        f = Fault(s, "step", 300.0, amplitude=0.5 * rng[s])
        tr = sch.run(inject(t, X, names, [f], ranges=rng), t)
        fm = run_metrics(tr, [f], None)["faults"][0]
        assert fm["isolated_correctly"], (s, fm["isolation"])
        assert fm["accommodated_s"] is not None and fm["accommodated_s"] < 3.0, s
        # while accommodated, the validated value is the estimate from the others, near the truth
        j = names.index(s)
        acc = tr.AE[:, j]
        assert acc.any() and np.nanmax(np.abs(tr.V[acc, j] - X[acc, j])) < 0.3 * rng[s]


def test_two_simultaneous_failures_are_reported_not_isolable_and_nothing_is_replaced(
        gos_model, gos_data):
    m = gos_model
    te = gos_data[2]
    names = m.config.names
    X, t, rng = te.array(names), te.t, m.ranges()
    faults = [Fault("PRES", "step", 300.0, amplitude=0.5 * rng["PRES"]),
              Fault("FUELP", "step", 300.0, amplitude=0.5 * rng["FUELP"])]
    tr = GeneralisedScheme(m).run(inject(t, X, names, faults, ranges=rng), t)
    assert not tr.AE.any()
    summ = tr.isolation_summary()
    assert summ["not_isolable_count"] >= 1
    assert summ["not_isolable"][0]["start_s"] < 305.0
    assert summ["not_isolable_s"] > 500.0  # from the onset to the end of the run


def test_pair_sets_isolate_and_accommodate_two_failures(gos_data, gos_config):
    from sfdia.training.generalised import train_generalised, tune_generalised

    tr_d, va, te = gos_data
    cfg = SensorConfig("five", tuple(s for s in gos_config.sensors
                                     if s.name in ("LOAD", "SPEED", "TURBO", "PRES", "FUELP")))
    res = train_generalised(tr_d, va, cfg, pairs=True)
    m = res.model
    m.thresholds, _ = tune_generalised(m, va)
    assert len(m.sets) == 5 + 10
    names = m.config.names
    X, t, rng = te.array(names), te.t, m.ranges()
    faults = [Fault("PRES", "step", 300.0, amplitude=0.5 * rng["PRES"]),
              Fault("FUELP", "step", 300.0, amplitude=0.5 * rng["FUELP"])]
    tr = GeneralisedScheme(m).run(inject(t, X, names, faults, ranges=rng), t)
    after = tr.t > 310.0
    for s in ("PRES", "FUELP"):
        assert tr.AE[after, names.index(s)].mean() > 0.9, s
    for s in ("LOAD", "SPEED", "TURBO"):
        assert not tr.AE[:, names.index(s)].any(), s
    h = tr.hypothesis[after]
    assert tr.hypotheses[int(np.bincount(h[h >= 0]).argmax())] == "PRES+FUELP"


def test_streaming_equals_batch(gos_model, gos_data):
    m = gos_model
    te = gos_data[2]
    names = m.config.names
    X, t, rng = te.array(names)[:2000], te.t[:2000], m.ranges()
    S = inject(t, X, names, [Fault("TEMP", "intermittent", 150.0, amplitude=0.5 * rng["TEMP"],
                                   pulse_s=20.0, gap_s=20.0, pulses=3)], ranges=rng)
    S[700, 2] = np.nan  # an invalid value on the way
    batch = GeneralisedScheme(m).run(S, t)
    sch = GeneralisedScheme(m)
    V = np.array([sch.step(S[k], t[k])[0] for k in range(len(t))])
    assert np.array_equal(V, batch.V, equal_nan=True)
    assert batch.AE[:, names.index("TEMP")].any()
    # the loop form (closed loop) gives the same trace
    loop = GeneralisedScheme(m)
    n, mm = S.shape
    V2, A2, G2, R2, F2, S2 = (np.empty((n, mm)) for _ in range(6))
    LE, AE, LAT = (np.zeros((n, mm), dtype=bool) for _ in range(3))
    for k in range(n):
        loop.step_into(S[k], t[k], (V2[k], A2[k], G2[k], R2[k], F2[k], S2[k], LE[k], AE[k],
                                    LAT[k]))
    tr2 = loop.trace_of(t, S, V2, A2, G2, R2, F2, S2, LE, AE, LAT, np.zeros(n, dtype=bool))
    assert np.array_equal(tr2.V, batch.V, equal_nan=True)
    assert np.array_equal(tr2.pattern, batch.pattern)
    assert np.array_equal(tr2.Z_slow, batch.Z_slow)


def test_a_recording_at_another_rate_is_one_clear_error(gos_model, gos_data):
    """As the three-sensor scheme's run_recording: data at twice the rate would run sample by
    sample as stretches of their own; a recording with a gap runs as its stretches."""
    from sfdia.errors import DataError

    te = gos_data[2]
    X, t = te.array(gos_model.config.names)[:600], te.t[:600]
    sch = GeneralisedScheme(gos_model)
    with pytest.raises(DataError, match="not sampled at the scheme's"):
        sch.run_recording(X, (t - t[0]) / 2.0 + t[0])
    tg = t.copy()
    tg[300:] += 10.0
    whole = sch.run_recording(X, tg)
    one = GeneralisedScheme(gos_model)
    a = one.run(X[:300], tg[:300])
    b = one.run(X[300:], tg[300:], reset=False)
    assert np.array_equal(whole.V, np.vstack([a.V, b.V]), equal_nan=True)


def test_model_round_trip(gos_model, gos_data, tmp_path):
    from sfdia.training import load_model, save_model

    save_model(gos_model, tmp_path / "m")
    back = load_model(tmp_path / "m")
    te = gos_data[2]
    X, t = te.array(back.config.names)[:1500], te.t[:1500]
    a = GeneralisedScheme(gos_model).run(X, t)
    b = make_scheme(back).run(X, t)
    assert np.array_equal(a.V, b.V) and np.array_equal(a.Z_slow, b.Z_slow)


def test_a_damaged_model_file_is_one_error(gos_model, tmp_path):
    import json

    from sfdia.training import load_model, save_model

    save_model(gos_model, tmp_path / "m")
    mf = tmp_path / "m" / "manifest.json"
    doc = json.loads(mf.read_text())
    doc["networks"][0]["inputs"].append(doc["networks"][0]["sensor"])  # reads its own target
    mf.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=r"manifest.json: .*residual"):
        load_model(tmp_path / "m")


# --- bad configurations ------------------------------------------------------------------------
def test_too_few_sensors_all_monitored_is_one_error():
    doc = {"sensors": {n: {"unit": "u", "range": [0, 1], "role": "monitored"} for n in "AB"}}
    with pytest.raises(ConfigError, match=r"f.toml: every sensor .*at least 3 sensors"):
        config_from_dict(doc, "f.toml")


def test_the_three_sensor_scheme_refuses_an_all_monitored_configuration(gos_data, gos_config):
    from sfdia.training import train

    with pytest.raises(ConfigError, match=r"every sensor is monitored.*train_generalised"):
        train(gos_data[0], gos_data[1], gos_config)


def test_unsupported_family_and_settings_are_one_error(gos_data, gos_model, gos_config):
    from sfdia.scheme import SchemeSettings
    from sfdia.training.generalised import train_generalised

    with pytest.raises(ConfigError, match=r"family 'emran'.*ridge, poly2"):
        train_generalised(gos_data[0], gos_data[1], gos_config, family="emran")
    with pytest.raises(ConfigError, match=r"commission_s .*every sensor monitored"):
        GeneralisedScheme(gos_model, SchemeSettings(commission_s=60.0))
    with pytest.raises(ConfigError, match=r"history_suspect .*every sensor monitored"):
        GeneralisedScheme(gos_model, SchemeSettings(history_suspect=0.5))


def test_hdde9_all_is_shipped_with_every_sensor_monitored():
    from sfdia.signals import load_config

    cfg = load_config("hdde9_all")
    assert cfg.all_monitored and cfg.names == load_config("hdde9").names


def test_window_runs_equal_runs_from_the_start(gos_model, gos_data):
    """The demo's replays from a snapshot at the onset give the run from the start, sample for
    sample over the window."""
    from sfdia.demo.allmon import snapshots, window_run

    m = gos_model
    te = gos_data[2]
    names = m.config.names
    X, t, rng = te.array(names), te.t, m.ranges()
    faults = {on: [Fault("PRES", "step", on, amplitude=0.5 * rng["PRES"])] for on in (150.0, 400.0)}
    snaps = snapshots(GeneralisedScheme(m), X, t, list(faults))
    for on in faults:
        w = window_run(snaps, X, t, names, on, faults[on], rng, window_s=120.0)
        k0 = int(np.searchsorted(t, on - 1e-9))
        k1 = k0 + len(w.t)
        assert k1 - k0 == 600 and w.t[0] == t[k0]
        full = GeneralisedScheme(m).run(inject(t, X, names, faults[on], ranges=rng), t)
        for arr in ("V", "A", "AE", "latched", "pattern", "Z_slow"):
            assert np.array_equal(getattr(w, arr), getattr(full, arr)[k0:k1], equal_nan=True), arr
        assert run_metrics(w, faults[on], None)["faults"][0]["accommodated_s"] == run_metrics(
            full, faults[on], None)["faults"][0]["accommodated_s"]

