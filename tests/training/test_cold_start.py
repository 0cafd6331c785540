"""Cold starts (docs/scheme.md, "Cold starts"): warm-ups found in the data, an engine restart
after a soak calibrated as a recording of its own, and the warm-up inputs, end to end on a short
cold-start run of the built-in engine."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.io.table import Table
from sfdia.plant import EngineSimulator, make_cycle
from sfdia.scheme import Feature, Scheme, Thresholds
from sfdia.signals import load_config
from sfdia.training import SearchGrid, train, tune
from sfdia.training.robust import (
    _lowpass_hold,
    engine_starts,
    find_warmups,
    nominal_residuals,
    recording_ranges,
    warmup_features,
    warmup_mask,
    warmup_peaks,
)

CFG = load_config("hdde9")
RATE = 5.0
RUN = 10.0
LOAD = ("VTS@lp30s", "VTS@lp120s", "VTS@lp300s", "RPM@lp120s")


@pytest.fixture(scope="module")
def data():
    """As benchmarks/cold_start_study.py: 2 h of the training cycle (cold starts at 0, 2180 and
    6226 s), 40 min of validation (cold start at −6 °C), at 5 Hz, seed 0; a cold-start and a hot
    WHTC (1500 s) at 10 Hz."""
    tr = EngineSimulator(make_cycle("training", seed=0, duration_s=7200.0), rate_hz=RATE,
                         seed=0, ambient_kpa=101.3).run()
    va = EngineSimulator(make_cycle("validation", seed=0, duration_s=2400.0), rate_hz=RATE,
                         seed=0, ambient_kpa=101.3).run()
    cold = EngineSimulator("whtc", rate_hz=RUN, seed=3, cold_start=True, duration_s=1500.0).run()
    hot = EngineSimulator("whtc", rate_hz=RUN, seed=3, duration_s=1500.0).run()
    return tr, va, cold, hot


@pytest.fixture(scope="module")
def models(data):
    """The seed's static inputs and the recommendation (warm-up inputs with the demo's load
    history), both tuned with the default method."""
    tr, va, _, _ = data
    grid = SearchGrid.single(0.05, 0.2, 0.6)
    static = train(tr, va, CFG, rate_hz=RATE, grid=grid, n_jobs=2).model
    feats = [Feature.parse(f) for f in LOAD] + warmup_features(find_warmups(tr, CFG), CFG)
    warm = train(tr, va, CFG, rate_hz=RATE, grid=grid, features=feats, feature_search=True,
                 own_history="residual", n_jobs=2).model
    for m in (static, warm):
        m.thresholds = tune(m, va).thresholds
    return static, warm


def test_warmups_are_found_where_the_engine_starts_cold(data):
    tr, _, cold, hot = data
    assert engine_starts(tr) == [0.0, 2180.0, 6226.0]
    wu = find_warmups(tr, CFG)
    # coolant and oil warm up after each of the two cold starts; charge air (follows the load)
    # and inlet air (follows the ambient) do not count
    assert sorted((w.sensor, w.recording) for w in wu) == [
        ("CT", 0), ("CT", 1), ("CT", 2), ("OT", 0), ("OT", 1), ("OT", 2)]
    ct = [w for w in wu if w.sensor == "CT"]
    assert ct[1].start_s == 2180.0
    x = tr.array(["CT"])[:, 0]
    k = int(2180.0 * RATE)
    assert ct[1].from_value == pytest.approx(x[k], abs=0.5)  # the low-pass starts at the value
    assert ct[1].to_value == pytest.approx(np.max(x[k:]), abs=3.0)
    assert 300.0 < ct[1].end_s - ct[1].start_s < 1000.0
    assert [w.sensor for w in find_warmups(cold, CFG)] == ["OT", "CT"]
    assert find_warmups(hot, CFG) == []
    # both ends included
    assert warmup_mask(tr, ct).sum() == round(sum(w.end_s - w.start_s for w in ct) * RATE) + 3
    assert [f.name for f in warmup_features(wu, CFG)] == ["OT@lp10s", "OT@lp60s", "CT@lp10s",
                                                          "CT@lp60s"]
    assert [f.name for f in warmup_features(wu, CFG, trusted_only=True)] == ["OT@lp10s",
                                                                             "OT@lp60s"]
    # the low-pass of the detection, by hand: a = 0.5, a gap repeats the last valid value
    np.testing.assert_allclose(_lowpass_hold(np.array([np.nan, 1.0, 2.0, np.nan, 4.0]), 0.5),
                               [np.nan, 1.0, 1.5, 1.75, 2.875])
    with pytest.raises(ConfigError, match="rise_pct"):
        find_warmups(tr, CFG, rise_pct=0.0)


def test_a_restart_after_a_soak_is_calibrated_as_a_recording_of_its_own(data, models):
    tr, _, _, _ = data
    static, _ = models
    assert recording_ranges(tr) == [(0, int(2180 * RATE)), (int(2180 * RATE), int(6226 * RATE)),
                          (int(6226 * RATE), len(tr))]
    st = static.settings
    fast, _, use, _ = nominal_residuals(static, tr, st)
    a = int(2180 * RATE)
    inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
    b = int(6226 * RATE)
    alone = Scheme(static, st.with_(online_learning=False, accommodation=False), inf).run(
        tr.array(CFG.names)[a:b], tr.t[a:b])
    np.testing.assert_array_equal(fast[a:b], np.abs(alone.R_fast))
    warm = int(st.warmup_s * RATE)
    assert not use[a:a + warm].any() and use[a + warm]
    # the default calibration restarts there too: its thresholds are those of the two
    # recordings replayed apart, and the restart's first seconds are left out
    th = tune(static, tr).thresholds
    joined = Table.from_arrays(tr.t, {n: tr.array([n])[:, 0] for n in CFG.names}, tr.units)
    th_joined = tune(static, joined).thresholds  # no soak in its meta: one recording
    assert th_joined.details["val_samples"] - th.details["val_samples"] == 2 * 30 * RATE
    whole = np.concatenate([np.abs(Scheme(static, st.with_(online_learning=False,
                                                           accommodation=False), inf).run(
        tr.array(CFG.names)[p:q], tr.t[p:q]).R_fast)[int(max(st.warmup_s, 10) * RATE):]
        for p, q in recording_ranges(tr)])
    np.testing.assert_allclose(th.T_fast, 1.25 * np.nanmax(whole, axis=0))


def _accommodated(model, tab, fault, **settings):
    names = CFG.names
    S = inject(tab.t, tab.array(names), names, [fault] if fault else [], seed=0)
    trace = Scheme(model, model.settings.with_(**settings), rate_hz=RUN).run(S, tab.t)
    m = run_metrics(trace, [fault] if fault else [], tab.array([f"{n}_true" for n in names]))
    return m


def test_warmup_inputs_keep_the_coolant_threshold_tight_and_catch_ct_steps_at_once(data, models):
    _, va, cold, hot = data
    static, warm = models
    i = static.monitored.index("CT")
    # the static map, fitted over warm-ups and warm operation, is poor in both (max |slow| 9.3
    # in the warm-up, 7.9 warm): its CT threshold is three times the warm-up inputs' one
    assert static.thresholds.T_slow[i] > 3.0 * warm.thresholds.T_slow[i]
    peaks = {r["sensor"]: r for r in warmup_peaks(warm, va, find_warmups(va, CFG))}["CT"]
    assert peaks["max_slow_warmup"] < 3.0 and peaks["max_slow_warm"] < 3.0
    # no false accommodation on the cold-start run nor on the hot one (the static inputs: three,
    # on FP, on the cold-start run). This small model's FP estimator (2 h of training, one grid
    # point) needs its correction to follow the engine within minutes of a cold start: with the
    # default prior (4 h of samples) FP is falsely accommodated once, for 1.3 s, at 327 s; with an
    # hour it is not — the trade-off of track_prior_s (docs/scheme.md), the coolant unaffected
    assert _accommodated(warm, hot, None)["false_accommodations"] == []
    assert _accommodated(warm, cold, None, track_prior_s=3600.0)["false_accommodations"] == []
    assert [e["sensor"] for e in _accommodated(warm, cold, None)["false_accommodations"]] \
        in ([], ["FP"])
    # (with the seed's online learning; the protected adaptation happens to ride this one out)
    assert len(_accommodated(static, cold, None, adaptation="seed")["false_accommodations"]) >= 1
    amp = 0.25 * warm.ranges()["CT"]  # 25 % of the validation range: 23.8 °C
    for t0 in (300.0, 1300.0):  # during the warm-up (CT ≈ 39 °C) and on the warm engine
        f = Fault("CT", "step", t0, amplitude=amp)
        d_warm = _accommodated(warm, cold, f)["faults"][0]["accommodated_s"]
        d_static = _accommodated(static, cold, f)["faults"][0]["accommodated_s"]
        assert d_warm is not None and d_warm < 1.0
        assert d_static is None or d_static > d_warm
    # during the warm-up the static map with the seed's online learning needs more than a
    # minute (81 s: it learns the step); the protected adaptation does not learn it
    f = Fault("CT", "step", 300.0, amplitude=amp)
    assert _accommodated(static, cold, f, adaptation="seed")["faults"][0]["accommodated_s"] > 60.0
    assert _accommodated(static, cold, f)["faults"][0]["accommodated_s"] < 5.0


def test_the_limit_a_slow_ct_ramp_is_caught_late_or_never(data, models):
    """What still does not work: a CT ramp of 23.8 °C over 300 s on the warm engine. The warm-up
    inputs' estimate follows CT's own recent past (a drift as slow as a warm-up looks like one);
    the static map's threshold is 11.6 °C. Neither accommodates it before 100 s (before 200 s
    with the seed's online learning, which learns part of the drift)."""
    _, _, _, hot = data
    for model in models:
        f = Fault("CT", "ramp", 900.0, amplitude=0.25 * model.ranges()["CT"], ramp_s=300.0)
        d = _accommodated(model, hot, f)["faults"][0]["accommodated_s"]
        assert d is None or d > 100.0
        d = _accommodated(model, hot, f, adaptation="seed")["faults"][0]["accommodated_s"]
        assert d is None or d > 200.0


@pytest.fixture(scope="module")
def trusted(data):
    """The warm-up inputs of the trusted sensors only (``--warmup-inputs --own-history none``:
    OT's low-passes here), with the load history; tuned with the default method."""
    tr, va, _, _ = data
    feats = [Feature.parse(f) for f in LOAD] + warmup_features(find_warmups(tr, CFG), CFG,
                                                                trusted_only=True)
    model = train(tr, va, CFG, rate_hz=RATE, grid=SearchGrid.single(0.05, 0.2, 0.6),
                  features=feats, feature_search=True, n_jobs=2).model
    model.thresholds = tune(model, va).thresholds
    return model


def test_trusted_warmup_inputs_leave_a_slow_ct_ramp_visible(data, models, trusted):
    """Without CT's own past among its inputs the residual of a CT drift is not followed away:
    the ramp of the test above (23.8 °C over 300 s) is accommodated on the warm engine within
    200 s (169 s measured), where the own-history estimate needs more than 250 s (282 s); steps
    are still caught within seconds, in the warm-up and warm (3.1 / 3.3 s measured)."""
    _, _, cold, hot = data
    _, warm = models
    assert not any(f.source in CFG.monitored for f in trusted.features)
    amp = 0.25 * trusted.ranges()["CT"]
    ramp = Fault("CT", "ramp", 900.0, amplitude=amp, ramp_s=300.0)
    d_trusted = _accommodated(trusted, hot, ramp)["faults"][0]["accommodated_s"]
    d_own = _accommodated(warm, hot, ramp)["faults"][0]["accommodated_s"]
    assert d_trusted is not None and d_trusted < 200.0
    assert d_own is None or d_own > d_trusted + 50.0
    for t0 in (300.0, 1300.0):
        d = _accommodated(trusted, cold, Fault("CT", "step", t0, amplitude=amp))
        assert d["faults"][0]["accommodated_s"] is not None
        assert d["faults"][0]["accommodated_s"] < 5.0
    assert _accommodated(trusted, hot, None)["false_accommodations"] == []


def test_sfdia_train_reports_the_warmups_and_adds_the_warmup_inputs(data, tmp_path, capsys):
    import json

    from sfdia.cli import main
    from sfdia.io.formats import write_table

    tr, va, _, _ = data
    write_table(tr, tmp_path / "tr.parquet")
    write_table(va, tmp_path / "va.parquet")
    base = ["train", str(tmp_path / "tr.parquet"), "--val", str(tmp_path / "va.parquet"),
            "--E1", "0.05", "--E2", "0.2", "--lambda", "0.6", "--jobs", "2"]
    assert main([*base, "--out", str(tmp_path / "plain")]) == 0
    out = capsys.readouterr().out
    assert "warm-ups (cold starts) in the validation data: OT -6 → 102 degC" in out
    assert "--warmup-inputs makes" in out
    man = json.loads((tmp_path / "plain" / "manifest.json").read_text())
    assert [w["sensor"] for w in man["training"]["warmups"]["validation"]] == ["OT", "CT"]
    assert main([*base, "--out", str(tmp_path / "warm"), "--warmup-inputs"]) == 0
    out = capsys.readouterr().out
    assert "warm-up inputs: OT@lp10s, OT@lp60s, CT@lp10s, CT@lp60s (own history: residual)" in out
    assert "--warmup-inputs makes" not in out
    man = json.loads((tmp_path / "warm" / "manifest.json").read_text())
    assert man["training"]["own_history"] == "residual"
    assert [f"{f['source']}@lp{f['tau_s']:g}s" for f in man["features"]] == [
        "OT@lp10s", "OT@lp60s", "CT@lp10s", "CT@lp60s"]
    # --own-history none: the trusted sensors' warm-ups only, and no own history
    assert main([*base, "--out", str(tmp_path / "trusted"), "--warmup-inputs",
                 "--own-history", "none", "--no-tune"]) == 0
    out = capsys.readouterr().out
    assert "warm-up inputs: OT@lp10s, OT@lp60s (own history: none)" in out
    man = json.loads((tmp_path / "trusted" / "manifest.json").read_text())
    assert man["training"]["own_history"] == "none"
    assert [f"{f['source']}@lp{f['tau_s']:g}s" for f in man["features"]] == [
        "OT@lp10s", "OT@lp60s"]
