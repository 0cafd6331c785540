"""Sensitivity sweeps (sfdia.evaluation.sweep): the [sweep] table and its errors, the cases, the
summary math on hand-built case results, a small sweep on a recording and on the plant, files
and plots."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.evaluation.results import read_result
from sfdia.evaluation.scenario import scenario_from_dict
from sfdia.evaluation.sweep import (
    CELL_FIELDS,
    FORMAT,
    SweepCase,
    SweepSpec,
    build_cases,
    cell_table,
    csv_path,
    min_detectable,
    read_sweep,
    run_sweep,
    summarize,
    write_sweep,
)

RATE = 5.0


# --- the [sweep] table -------------------------------------------------------------------------
def _scn(sweep, faults=None, source="s.toml"):
    doc = {"data": {"file": "x.parquet"}, "sweep": sweep}
    if faults is not None:
        doc["fault"] = faults
    return scenario_from_dict(doc, source, check_file=False)


def test_sweep_table_parses_and_reads_back():
    s = _scn({"sensors": ["BP", "CT"], "modes": ["step", "ramp", "stuck"],
              "amplitudes_T_slow": [3, 1.5, 2], "signs": [1, -1], "onsets": 4,
              "first_onset_s": 100.0, "last_onset_s": 400.0, "window_s": 200.0,
              "ramp_slope": 0.05, "max_delay_s": 30.0}).sweep
    assert s.sensors == ("BP", "CT") and s.modes == ("step", "ramp", "stuck")
    assert s.unit == "T_slow" and s.amplitudes == (1.5, 2.0, 3.0)
    assert s.onsets == 4 and s.onsets_s is None and s.window_s == 200.0
    assert s.ramp_slope == 0.05 and s.max_delay_s == 30.0 and s.nominal is True
    assert SweepSpec.from_dict(s.to_dict(), "s.toml") == s
    assert s.onset_times((0.0, 1000.0)) == [100.0, 200.0, 300.0, 400.0]
    p = _scn({"modes": ["step"], "amplitudes_pct_range": [10], "onsets_s": [300, 100],
              "nominal": False}).sweep
    assert p.unit == "pct_range" and p.onsets_s == (100.0, 300.0) and p.sensors is None
    assert p.onset_times((0.0, 1000.0)) == [100.0, 300.0]
    assert SweepSpec.from_dict(p.to_dict(), "s.toml") == p


def test_default_onsets_end_a_window_before_the_data():
    s = SweepSpec(amplitudes=(1.0,), onsets=3, first_onset_s=100.0, window_s=200.0)
    assert s.onset_times((0.0, 900.0)) == [100.0, 400.0, 700.0]
    assert SweepSpec(amplitudes=(1.0,), onsets=1).onset_times((0.0, 250.0)) == [200.0]


def test_a_stuck_only_sweep_needs_no_amplitude():
    s = _scn({"modes": ["stuck", "dropout"], "onsets": 2}).sweep
    assert s.amplitudes == ()


@pytest.mark.parametrize(
    ("sweep", "match"),
    [
        ({"amplitude": [1]}, r"s\.toml: sweep\.amplitude: unknown key; allowed: sensors, modes"),
        ({"sensors": [], "amplitudes_T_slow": [1]}, r"sweep\.sensors: empty list"),
        ({"modes": [], "amplitudes_T_slow": [1]},
         r"sweep\.modes: empty list.*allowed: step, ramp, intermittent, stuck"),
        ({"modes": ["melt"], "amplitudes_T_slow": [1]},
         r"sweep\.modes: unknown mode 'melt'; allowed: step, ramp, intermittent, stuck"),
        ({"amplitudes_T_slow": []}, r"sweep\.amplitudes_T_slow: empty list"),
        ({"amplitudes_T_slow": [1, 0]}, r"sweep\.amplitudes_T_slow: amplitudes must be > 0"),
        ({"amplitudes_pct_range": [-5]}, r"sweep\.amplitudes_pct_range: amplitudes must be > 0"),
        ({"amplitudes_T_slow": [1, 1]}, r"sweep\.amplitudes_T_slow: 1 is given twice"),
        ({"amplitudes_T_slow": ["big"]}, r"sweep\.amplitudes_T_slow: expected a finite number"),
        ({"amplitudes_T_slow": [1], "amplitudes_pct_range": [5]},
         r"either amplitudes_T_slow or amplitudes_pct_range"),
        ({"modes": ["step", "stuck"]}, r"sweep\.amplitudes_T_slow: required for mode step"),
        ({"amplitudes_T_slow": [1], "signs": [2]}, r"sweep\.signs: expected 1 and/or -1"),
        ({"amplitudes_T_slow": [1], "onsets": 0}, r"sweep\.onsets: expected a number of onsets"),
        ({"amplitudes_T_slow": [1], "onsets": 2, "onsets_s": [1.0]},
         r"sweep\.onsets_s: give either onsets"),
        ({"amplitudes_T_slow": [1], "onsets_s": [1.0], "first_onset_s": 5.0},
         r"sweep\.first_onset_s: only with onsets = N"),
        ({"amplitudes_T_slow": [1], "first_onset_s": 500.0, "last_onset_s": 100.0},
         r"sweep\.last_onset_s: 100 s is before first_onset_s = 500 s"),
        ({"amplitudes_T_slow": [1], "window_s": 0}, r"sweep\.window_s: must be a number"),
        ({"amplitudes_T_slow": [1], "ramp_s": 50, "ramp_slope": 1},
         r"sweep\.ramp_slope: give either ramp_s"),
        ({"amplitudes_T_slow": [1], "max_delay_s": -1}, r"sweep\.max_delay_s: must be"),
        ({"amplitudes_T_slow": [1], "nominal": "yes"}, r"sweep\.nominal: expected true or false"),
        ([{"amplitudes_T_slow": [1]}], r"s\.toml: sweep: expected a \[sweep\] table"),
    ],
)
def test_bad_sweep_tables_give_one_clear_error(sweep, match):
    with pytest.raises(ConfigError, match=match):
        _scn(sweep)


def test_a_spec_built_in_python_is_checked_too():
    with pytest.raises(ConfigError, match=r"mine: sweep\.sensors: empty"):
        SweepSpec(sensors=(), amplitudes=(1.0,), source="mine")
    with pytest.raises(ConfigError, match=r"sweep\.modes: unknown mode 'melt'"):
        SweepSpec(modes=("melt",), amplitudes=(1.0,))
    with pytest.raises(ConfigError, match=r"sweep\.amplitudes_pct_range: amplitudes must be > 0"):
        SweepSpec(unit="pct_range", amplitudes=(-1.0,))


def test_sweep_and_faults_together_are_refused():
    with pytest.raises(ConfigError, match=r"s\.toml: sweep: a sweep makes its own faults"):
        _scn({"amplitudes_T_slow": [1]},
             faults=[{"sensor": "BP", "mode": "step", "start_s": 1.0, "amplitude": 1.0}])


@pytest.mark.parametrize(
    ("spec", "span", "match"),
    [
        (SweepSpec(amplitudes=(1.0,), onsets_s=(100.0, 700.0), source="s.toml"), (0.0, 600.0),
         r"s\.toml: sweep\.onsets_s: onset 700 s is outside the data: the data run from 0 s "
         r"to 600 s"),
        (SweepSpec(amplitudes=(1.0,), first_onset_s=800.0, source="s.toml"), (0.0, 600.0),
         r"sweep\.first_onset_s: 800 s is outside the data"),
        (SweepSpec(amplitudes=(1.0,), last_onset_s=650.0, source="s.toml"), (0.0, 600.0),
         r"sweep\.last_onset_s: 650 s is outside the data"),
        (SweepSpec(amplitudes=(1.0,), window_s=500.0, source="s.toml"), (0.0, 600.0),
         r"sweep\.last_onset_s: .*with window_s = 500 s the last onset would be 100 s, before "
         r"first_onset_s = 200 s"),
    ],
)
def test_onsets_outside_the_data(spec, span, match):
    with pytest.raises(ConfigError, match=match):
        spec.onset_times(span)


# --- the cases ----------------------------------------------------------------------------------
def _fake_model():
    return SimpleNamespace(monitored=["BP", "CT"], thresholds=SimpleNamespace(
        T_slow=np.array([20.0, 4.0])), ranges=lambda: {"BP": 200.0, "CT": 10.0, "RPM": 1000.0})


def test_cases_in_t_slow_units():
    spec = SweepSpec(modes=("step", "ramp", "stuck", "noise"), amplitudes=(1.5, 2.0),
                     onsets_s=(100.0, 500.0), window_s=300.0, ramp_slope=0.05)
    cases = build_cases(spec, _fake_model(), (0.0, 700.0))
    # per sensor: step 2 amplitudes × 2 signs × 2 onsets, ramp the same, stuck 2 onsets,
    # noise 2 amplitudes × 2 onsets (no sign)
    assert len(cases) == 2 * (8 + 8 + 2 + 4)
    assert [c.index for c in cases] == list(range(len(cases)))
    c = next(c for c in cases if c.sensor == "CT" and c.mode == "step" and c.amplitude == 2.0
             and c.sign == -1 and c.onset_s == 500.0)
    assert c.fault.amplitude == pytest.approx(-8.0) and c.amplitude_units == pytest.approx(8.0)
    assert c.amplitude_T_slow == 2.0 and c.amplitude_pct_range == pytest.approx(80.0)
    assert c.until_s == 700.0 and c.fault.start_s == 500.0  # the data end before the window
    r = next(c for c in cases if c.mode == "ramp" and c.amplitude == 1.5)
    assert r.fault.ramp_s == pytest.approx(1.5 / 0.05)  # a constant slope, in T_slow per s
    st = [c for c in cases if c.mode == "stuck" and c.sensor == "BP"]
    assert [(c.amplitude, c.sign, c.fault.amplitude, c.onset_s) for c in st] == [
        (None, None, None, 100.0), (None, None, None, 500.0)]
    nz = [c for c in cases if c.mode == "noise" and c.sensor == "BP"]
    assert {c.sign for c in nz} == {None} and {c.fault.amplitude for c in nz} == {30.0, 40.0}
    assert cases[0].until_s == 400.0
    assert cases[0].label == "BP step 1.5 + @ 100 s"


def test_cases_in_pct_of_range_and_gain():
    spec = SweepSpec(sensors=("CT",), modes=("step", "gain"), unit="pct_range",
                     amplitudes=(10.0,), signs=(1,), onsets_s=(100.0,))
    cases = build_cases(spec, _fake_model(), (0.0, 700.0), levels={"CT": 80.0})
    step, gain = cases
    assert step.fault.amplitude == pytest.approx(1.0) and step.amplitude_T_slow == pytest.approx(
        0.25)
    # a gain amplitude is the offset it makes at the sensor's mean level: 1 °C at 80 °C
    assert gain.fault.amplitude == pytest.approx(1.0 / 80.0)
    with pytest.raises(ConfigError, match=r"sweep\.amplitudes_pct_range: 10 on CT is a gain of "
                                          r"-1\.25.*a gain must be > -1"):
        build_cases(SweepSpec(sensors=("CT",), modes=("gain",), unit="pct_range",
                              amplitudes=(10.0,), signs=(-1,), onsets_s=(100.0,)),
                    _fake_model(), (0.0, 700.0), levels={"CT": 0.8})


def test_only_monitored_sensors_are_swept():
    spec = SweepSpec(sensors=("BP", "RPM"), amplitudes=(1.0,), source="s.toml")
    with pytest.raises(ConfigError, match=r"s\.toml: sweep\.sensors: unknown sensor 'RPM': a "
                                          r"sweep faults monitored sensors; allowed: BP, CT"):
        build_cases(spec, _fake_model(), (0.0, 700.0))


# --- the summary, on hand-built case results ----------------------------------------------------
def _res(sensor, mode, amp, sign, onset, acc, *, iso=True, rms=None, false_at=()):
    """A case result with only what the summary reads."""
    case = SweepCase(0, sensor, mode, amp, amp, None if amp is None else 10.0 * amp,
                     None if amp is None else 2.0 * amp, sign, onset)
    return {"sweep_case": case.to_dict(),
            "faults": [{"accommodated_s": acc, "isolated_correctly": iso if acc is not None
                        else False, "rms_pct_accommodated": rms}],
            "false_accommodations": [{"sensor": "CT", "start_s": t, "end_s": t + 1.0,
                                      "during_fault_on": []} for t in false_at],
            "isolation_matrix": {sensor: {"BP": int(acc is not None), "CT": 0}}}


@pytest.fixture
def synthetic_results():
    r = []
    for onset in (100.0, 300.0):
        # 1 × T_slow: missed once (+, 300 s) and detected late once (−, 100 s)
        r.append(_res("BP", "step", 1.0, 1, onset, 12.0 if onset == 100.0 else None, rms=4.0))
        r.append(_res("BP", "step", 1.0, -1, onset, 40.0 if onset == 100.0 else 8.0, rms=2.0,
                      iso=onset == 300.0))
        # 2 × T_slow: every case, with one false accommodation before and one after an onset
        r.append(_res("BP", "step", 2.0, 1, onset, 1.0 if onset == 100.0 else 3.0, rms=1.0,
                      false_at=(50.0, onset + 20.0)))
        r.append(_res("BP", "step", 2.0, -1, onset, 2.0, rms=3.0))
        # 3 × T_slow: one miss (a larger amplitude that fails)
        r.append(_res("BP", "step", 3.0, 1, onset, 0.5))
        r.append(_res("BP", "step", 3.0, -1, onset, None if onset == 300.0 else 0.5))
        r.append(_res("BP", "stuck", None, None, onset, 30.0 if onset == 100.0 else None))
        r.append(_res("CT", "ramp", 1.0, 1, onset, 50.0))
        r.append(_res("CT", "ramp", 2.0, 1, onset, 20.0))
    return r


def test_cell_table_math(synthetic_results):
    cells = cell_table(synthetic_results)
    by = {(c["sensor"], c["mode"], c["amplitude"], c["sign"]): c for c in cells}
    assert len(cells) == 9 and set(cells[0]) >= set(CELL_FIELDS)
    c = by["BP", "step", 1.0, 1]
    assert (c["cases"], c["accommodated"], c["detected"]) == (2, 1, 1)
    assert c["detection_share"] == 0.5 and c["delay_median_s"] == 12.0 and c["delay_max_s"] == 12.0
    assert c["isolated_correctly"] == 1 and c["isolated_correctly_share"] == 0.5
    assert c["rms_pct_median"] == 4.0
    c = by["BP", "step", 1.0, -1]
    assert c["detection_share"] == 1.0 and c["delay_median_s"] == 24.0 and c["delay_max_s"] == 40.0
    assert c["isolated_correctly_share"] == 0.5
    c = by["BP", "step", 2.0, 1]
    # the false accommodations at 50 s come before both onsets: the nominal case's, not counted
    assert c["false_accommodations"] == 2 and c["delay_median_s"] == 2.0
    assert c["amplitude_T_slow"] == 2.0 and c["amplitude_pct_range"] == 20.0
    assert c["amplitude_units"] == 4.0
    c = by["BP", "stuck", None, None]
    assert c["cases"] == 2 and c["detection_share"] == 0.5 and c["amplitude_T_slow"] is None
    # a delay bound: 40 s is too late for 30 s
    late = {(c["sensor"], c["mode"], c["amplitude"], c["sign"]): c
            for c in cell_table(synthetic_results, max_delay_s=30.0)}
    assert late["BP", "step", 1.0, -1]["detected"] == 1
    assert late["BP", "step", 1.0, -1]["accommodated"] == 2
    assert late["BP", "stuck", None, None]["detected"] == 1


def test_minimum_detectable_fault(synthetic_results):
    md = {(m["sensor"], m["mode"]): m for m in min_detectable(cell_table(synthetic_results))}
    # BP step: 2 × T_slow catches every case, but 3 × T_slow misses one: no amplitude from which
    # on every case was detected
    assert md["BP", "step"]["amplitude"] is None and md["BP", "step"]["all_detected"] is False
    assert (md["BP", "step"]["cases"], md["BP", "step"]["detected"]) == (4, 3)
    assert md["BP", "step"]["largest_swept"] == 3.0
    # CT ramp: every amplitude detected: the smallest
    assert md["CT", "ramp"]["amplitude"] == 1.0 and md["CT", "ramp"]["all_detected"] is True
    assert md["CT", "ramp"]["amplitude_pct_range"] == 10.0
    assert md["CT", "ramp"]["amplitude_units"] == 2.0
    assert (md["CT", "ramp"]["cases"], md["CT", "ramp"]["detected"]) == (4, 4)
    # stuck has no amplitude: whether every case was detected
    assert md["BP", "stuck"]["amplitude"] is None and md["BP", "stuck"]["all_detected"] is False
    assert "largest_swept" not in md["BP", "stuck"]
    # without the miss at 3 × T_slow, BP step is detectable from 2 × T_slow
    fixed = [r for r in synthetic_results
             if not (r["sweep_case"]["amplitude"] == 3.0 and r["faults"][0]["accommodated_s"] is None)]
    md2 = {(m["sensor"], m["mode"]): m for m in min_detectable(cell_table(fixed))}
    assert md2["BP", "step"]["amplitude"] == 2.0
    assert (md2["BP", "step"]["cases"], md2["BP", "step"]["detected"]) == (7, 7)
    # and with a delay bound of 2.5 s, 2 × T_slow (one case at 3 s) no longer qualifies
    md3 = {(m["sensor"], m["mode"]): m
           for m in min_detectable(cell_table(fixed, max_delay_s=2.5), max_delay_s=2.5)}
    assert md3["BP", "step"]["amplitude"] == 3.0 and md3["BP", "step"]["max_delay_s"] == 2.5


def test_summarize_adds_isolation_and_nominal(synthetic_results):
    nominal = {"sweep_case": SweepCase(None).to_dict(), "faults": [],
               "false_accommodations": [{"sensor": "CT", "start_s": 5.0}],
               "false_accommodations_per_hour": 2.0, "false_learning_stops": 1,
               "nominal_hours": 0.5}
    s = summarize([nominal, *synthetic_results])
    assert s["nominal"] == {"false_accommodations": 1, "false_accommodations_per_hour": 2.0,
                            "false_learning_stops": 1, "nominal_hours": 0.5}
    assert len(s["cells"]) == 9
    assert s["faults_per_sensor"] == {"BP": 14, "CT": 4}
    assert s["isolation_matrix"]["BP"] == {"BP": 11, "CT": 0}  # 14 cases, 3 missed
    assert summarize(synthetic_results)["nominal"] is None


# --- a small sweep on a recording ---------------------------------------------------------------
@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """A small synthetic model and a 10-minute recording it has not seen."""
    from sfdia.io.formats import write_table
    from sfdia.scheme.model import Feature
    from sfdia.synthetic import synthetic_config, synthetic_table
    from sfdia.training import SearchGrid, train, tune

    d = tmp_path_factory.mktemp("sweep")
    cfg = synthetic_config()
    tr, va = synthetic_table(3600, RATE, seed=21), synthetic_table(900, RATE, seed=22)
    res = train(tr, va, cfg, features=[Feature("LOAD", 60.0)],
                grid=SearchGrid(E1=(0.05,), E2=(0.2,), lam=(0.6,)))
    res.model.thresholds = tune(res.model, va, slow_factor=1.5).thresholds
    write_table(synthetic_table(600, RATE, seed=23), d / "test.parquet")
    return SimpleNamespace(model=res.model, dir=d, file=d / "test.parquet")


def _rec_scenario(rec, sweep):
    return scenario_from_dict({"data": {"file": str(rec.file), "rate_hz": RATE},
                               "sweep": sweep}, str(rec.dir / "sweep.toml"))


SMALL = {"sensors": ["PRES", "FUELP"], "modes": ["step", "stuck"],
         "amplitudes_pct_range": [0.5, 50], "onsets_s": [150.0, 400.0], "window_s": 120.0}


@pytest.fixture(scope="module")
def small(rec):
    return run_sweep(rec.model, _rec_scenario(rec, SMALL), workers=2)


def test_small_sweep_on_a_recording(rec, small):
    r = small
    # 2 sensors × (2 amplitudes × 2 signs × 2 onsets + 2 stuck onsets), and the nominal case
    assert len(r.cases) == len(r.results) == 20 and r.nominal is not None
    assert all(x["format"] == "sfdia-evaluation/1" for x in [*r.results, r.nominal])
    cells = {(c["sensor"], c["mode"], c["amplitude"], c["sign"]): c for c in r.cells}
    for s in ("PRES", "FUELP"):
        for sign in (1, -1):
            big = cells[s, "step", 50.0, sign]
            # a step of half the range: every onset caught within seconds, the right sensor
            assert big["detection_share"] == 1.0 and big["delay_max_s"] < 5.0
            assert big["isolated_correctly_share"] == 1.0
            # half a percent of the range is far below T_slow: never
            small_ = cells[s, "step", 0.5, sign]
            assert small_["detection_share"] == 0.0 and small_["delay_median_s"] is None
        assert cells[s, "stuck", None, None]["cases"] == 2
    md = {(m["sensor"], m["mode"]): m for m in r.min_detectable}
    for s in ("PRES", "FUELP"):
        assert md[s, "step"]["amplitude"] == 50.0
        assert md[s, "step"]["amplitude_pct_range"] == 50.0
        rng = rec.model.ranges()[s]
        assert md[s, "step"]["amplitude_units"] == pytest.approx(0.5 * rng)
        ts = float(rec.model.thresholds.T_slow[rec.model.monitored.index(s)])
        assert md[s, "step"]["amplitude_T_slow"] == pytest.approx(0.5 * rng / ts)
    # each case is scored over [onset, onset + window_s]: its run ends there
    for case, res in zip(r.cases, r.results, strict=True):
        assert res["sweep_case"]["index"] == case.index
        assert res["faults"][0]["window_s"] == [case.onset_s, pytest.approx(case.onset_s + 120.0)]
        assert res["faults"][0]["start_s"] == case.onset_s
    assert r.nominal["duration_s"] == pytest.approx(600.0)
    # the summary agrees with the case results it came from
    stuck = [x for x in r.results if x["sweep_case"]["mode"] == "stuck"
             and x["sweep_case"]["sensor"] == "PRES"]
    assert cells["PRES", "stuck", None, None]["detected"] == sum(
        x["faults"][0]["accommodated_s"] is not None for x in stuck)


def test_a_case_is_the_scenario_run_on_its_own(rec, small):
    """A sweep case gives exactly the result of evaluating its fault as an ordinary scenario
    (the data read once, the run stopped at onset + window_s)."""
    from sfdia.evaluation.pipeline import evaluate

    case = next(c for c in small.cases if c.sensor == "FUELP" and c.amplitude == 50.0
                and c.sign == -1 and c.onset_s == 400.0)
    got = small.results[case.index]
    scn = scenario_from_dict({"data": {"file": str(rec.file), "rate_hz": RATE},
                              "fault": [case.fault.to_dict()]}, "one.toml")
    ref = evaluate(rec.model, scn, until_s=case.until_s).result
    # the sweep adds the nominal baseline of the replacement (checked below) and nothing else
    got = {**got, "faults": [{k: v for k, v in f.items() if k != "rms_pct_nominal_same_samples"}
                             for f in got["faults"]]}
    for k in ("faults", "false_accommodations", "false_learning_stops", "samples",
              "isolation_matrix"):
        assert got[k] == ref[k], k


def test_the_nominal_baseline_is_the_estimate_on_the_same_samples(rec, small):
    """Each accommodated case carries the replacement's RMS % without the fault, on its own
    accommodated samples: recomputed here from a fresh nominal run and a fresh run of the case."""
    from sfdia.evaluation.pipeline import evaluate
    from sfdia.evaluation.sweep import accommodated_mask
    from sfdia.nets.accuracy import rms_pct

    scn0 = scenario_from_dict({"data": {"file": str(rec.file), "rate_hz": RATE}}, "nom.toml")
    nom = evaluate(rec.model, scn0)
    names, mon = rec.model.config.names, list(rec.model.monitored)
    checked = 0
    for case, res in zip(small.cases, small.results, strict=True):
        fm = res["faults"][0]
        if fm["rms_pct_accommodated"] is None:
            assert "rms_pct_nominal_same_samples" not in fm
            continue
        scn = scenario_from_dict({"data": {"file": str(rec.file), "rate_hz": RATE},
                                  "fault": [case.fault.to_dict()]}, "one.toml")
        ev = evaluate(rec.model, scn, until_s=case.until_s)
        t = np.asarray(ev.trace.t)
        w0, w1 = fm["window_s"]
        AE = np.asarray(ev.trace.AE, dtype=bool)[:, mon.index(case.sensor)]
        sel = AE & (t >= w0) & (t <= w1)
        # the mask rebuilt from the result is the run's own
        assert np.array_equal(accommodated_mask(t, fm), sel)
        y = ev.truth[:, names.index(case.sensor)]
        a = np.asarray(nom.trace.A)[: len(t), mon.index(case.sensor)]
        want = rms_pct(y[sel], a[sel], span=float(np.nanmax(y) - np.nanmin(y)))
        assert fm["rms_pct_nominal_same_samples"] == pytest.approx(want, rel=1e-12)
        checked += 1
    assert checked >= 8
    cells = {(c["sensor"], c["mode"], c["amplitude"], c["sign"]): c for c in small.cells}
    big = cells["PRES", "step", 50.0, 1]
    ratios = [r["faults"][0]["rms_pct_accommodated"] / r["faults"][0]["rms_pct_nominal_same_samples"]
              for r in small.results if r["sweep_case"]["sensor"] == "PRES"
              and r["sweep_case"]["mode"] == "step" and r["sweep_case"]["amplitude"] == 50.0
              and r["sweep_case"]["sign"] == 1]
    assert big["rms_ratio_median"] == pytest.approx(float(np.median(ratios)))
    # a residual-bank-free replacement of a step: the failure hardly spoils the estimate
    assert 0.5 < big["rms_ratio_median"] < 2.0


def test_threads_give_the_same_results_as_one(rec, small):
    one = run_sweep(rec.model, _rec_scenario(rec, {**SMALL, "sensors": ["FUELP"],
                                                   "nominal": False}), workers=1)
    mine = [x for x in small.results if x["sweep_case"]["sensor"] == "FUELP"]
    assert len(one.results) == len(mine) and one.nominal is None
    def bare(fs):  # without a nominal case there is no baseline of the replacement
        return [{k: v for k, v in f.items() if k != "rms_pct_nominal_same_samples"} for f in fs]

    for a, b in zip(one.results, mine, strict=True):
        assert "rms_pct_nominal_same_samples" not in a["faults"][0]
        assert a["faults"] == bare(b["faults"])
        assert a["false_accommodations"] == b["false_accommodations"]


def test_sweep_errors_before_any_case_runs(rec):
    with pytest.raises(ConfigError, match=r"sweep\.sensors: unknown sensor 'LOAD'.*allowed: "
                                          r"PRES, TEMP, FUELP"):
        run_sweep(rec.model, _rec_scenario(rec, {**SMALL, "sensors": ["LOAD"]}))
    with pytest.raises(ConfigError, match=r"sweep\.onsets_s: onset 900 s is outside the data: "
                                          r"the data run from 0 s to 599\.8 s"):
        run_sweep(rec.model, _rec_scenario(rec, {**SMALL, "onsets_s": [100.0, 900.0]}))
    with pytest.raises(ConfigError, match="workers: expected a number of threads"):
        run_sweep(rec.model, _rec_scenario(rec, SMALL), workers=0)
    with pytest.raises(ConfigError, match="max_delay_s: must be"):
        run_sweep(rec.model, _rec_scenario(rec, SMALL), max_delay_s=0.0)
    plain = scenario_from_dict({"data": {"file": str(rec.file)}}, "plain.toml")
    with pytest.raises(ConfigError, match=r"plain\.toml: no \[sweep\] table"):
        run_sweep(rec.model, plain)


def test_sweep_files(small, tmp_path):
    out = tmp_path / "out" / "sweep.json"
    w = write_sweep(out, small, cases_dir=tmp_path / "cases")
    assert w["csv"] == csv_path(out) == tmp_path / "out" / "sweep.csv"
    doc = read_sweep(out)
    assert doc["format"] == FORMAT and doc["unit"] == "pct_range"
    assert doc["onsets_s"] == [150.0, 400.0] and doc["monitored"] == ["PRES", "TEMP", "FUELP"]
    assert set(doc["T_slow"]) == set(doc["ranges"]) == {"PRES", "TEMP", "FUELP"}
    assert doc["provenance"]["versions"]["sfdia"]
    assert doc["provenance"]["scenario"]["sweep"]["modes"] == ["step", "stuck"]
    assert doc["cells"] == json.loads(json.dumps(small.cells))
    assert len(doc["cases"]) == 20 and doc["nominal_case"]["sweep_case"]["nominal"] is True
    rows = list(csv.DictReader(w["csv"].open()))
    assert len(rows) == len(small.cells) and list(rows[0]) == list(CELL_FIELDS)
    stuck = next(r for r in rows if r["mode"] == "stuck")
    assert stuck["amplitude_T_slow"] == "" and stuck["sign"] == ""
    # every case in the evaluation format, readable as one
    assert len(w["cases"]) == 21
    one = read_result(tmp_path / "cases" / "case-0003.json")
    assert one["sweep_case"]["index"] == 3 and one["format"] == "sfdia-evaluation/1"
    assert read_result(tmp_path / "cases" / "nominal.json")["faults"] == []
    # summarising the file again, with a delay bound, needs no run
    again = summarize([*doc["cases"], doc["nominal_case"]], max_delay_s=0.1)
    assert all(c["detected"] == 0 for c in again["cells"])


def test_sweep_plots(small, tmp_path):
    from sfdia.evaluation.plots import write_sweep_plots

    paths = write_sweep_plots(small.document(), tmp_path / "plots")
    assert [p.name for p in paths] == ["sweep_PRES.png", "sweep_FUELP.png"]
    assert all(p.stat().st_size > 20_000 for p in paths)


# --- the plant: simulated once when open loop, baseline reused when closed ---------------------
def test_plant_sweep_simulates_once_open_loop_and_reruns_closed(small_hdde9_model, monkeypatch):
    from sfdia.plant import EngineSimulator

    calls = []
    orig = EngineSimulator.run

    def counted(self, *a, **k):
        calls.append(self.n_samples)
        return orig(self, *a, **k)

    monkeypatch.setattr(EngineSimulator, "run", counted)
    sweep = {"sensors": ["BP"], "modes": ["step"], "amplitudes_T_slow": [4.0], "signs": [1, -1],
             "onsets_s": [120.0], "window_s": 60.0}
    res = {}
    for closed in (False, True):
        calls.clear()
        scn = scenario_from_dict({"data": {"plant": {"cycle": "whtc", "seed": 3,
                                                     "duration_s": 240.0},
                                           "rate_hz": 10.0, "closed_loop": closed},
                                  "sweep": sweep}, "plant.toml")
        r = run_sweep(small_hdde9_model, scn)
        # open loop: one simulation serves every case; closed loop: one baseline (the cases
        # run the plant sample by sample with the scheme in the loop)
        assert len(calls) == 1
        res[closed] = r
    for closed, r in res.items():
        assert [c["detection_share"] for c in r.cells] == [1.0, 1.0]
        assert all(x["samples"] == 1801 for x in r.results)  # 0 .. 180 s at 10 Hz
        assert ("engine" in r.results[0]) is closed
    assert res[True].info["timing"]["workers"] == 1


def test_the_example_sweep_parses():
    from pathlib import Path

    from sfdia.evaluation.scenario import load_scenario

    p = Path(__file__).resolve().parents[2] / "examples" / "sweep_bp.toml"
    scn = load_scenario(p, check_file=False)
    assert scn.sweep is not None and scn.faults == () and not scn.nominal
    assert scn.sweep.modes == ("step", "ramp", "stuck") and scn.sweep.onsets == 6
    assert scn.to_dict()["sweep"] == scn.sweep.to_dict()
