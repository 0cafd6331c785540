"""Result files: every contract field, strict JSON, provenance; plots are real PNGs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sfdia.errors import DataError
from sfdia.evaluation import build_result, read_result, write_result
from sfdia.evaluation.plots import write_plots
from sfdia.evaluation.results import CONTRACT_FIELDS, FAULT_FIELDS, FORMAT
from sfdia.evaluation.scenario import scenario_from_dict
from sfdia.faults import Fault

FAULTS = [Fault("BP", "step", 200.0, amplitude=107.085),
          Fault("CT", "intermittent", 320.0, amplitude=5.63)]


@pytest.fixture(scope="module")
def run(toy_scheme):
    return toy_scheme(FAULTS)


def test_result_has_every_contract_field(run, tmp_path):
    trace, y = run
    scn = scenario_from_dict({"data": {"plant": {"cycle": "whtc", "seed": 3}, "rate_hz": 10.0},
                              "fault": [f.to_dict() for f in FAULTS]}, "toy.toml")
    res = build_result(trace, FAULTS, y, scenario=scn, model_path=tmp_path / "model",
                       configuration={"preset": "seed"}, seed=3,
                       engine={"power_rms_pct": 0.61, "nox_rms_pct": 1.36},
                       timing={"samples_per_s": 250000.0})
    out = write_result(tmp_path / "out" / "result.json", res)
    assert [p.name for p in out.parent.iterdir()] == ["result.json"]  # no temporary left behind
    doc = json.loads(out.read_text())
    assert doc == read_result(out)
    for k in CONTRACT_FIELDS:
        assert k in doc, k
    assert doc["format"] == FORMAT == "sfdia-evaluation/1"
    assert doc["samples"] == 6000 and doc["rate_hz"] == 10.0 and doc["duration_s"] == 600.0
    assert doc["sensors"] == ["AT", "BP", "CT", "RPM"] and doc["monitored"] == ["BP", "CT"]
    assert len(doc["faults"]) == 2
    for f in doc["faults"]:
        for k in FAULT_FIELDS:
            assert k in f, k
        for e in f["episodes"]:
            assert set(e) >= {"start_s", "end_s"}
    bp, ct = doc["faults"]
    assert bp["end_s"] is None and bp["amplitude"] == 107.085
    assert 0 <= bp["learning_stopped_s"] <= bp["accommodated_s"] < 5.0
    assert bp["episodes"][0]["end_s"] is None  # still accommodated at the end
    assert len(ct["episodes"]) == 3 and ct["latched_s"] is not None
    assert all(p["accommodated_s"] is not None for p in ct["pulse_metrics"])
    assert doc["false_accommodations"] == [] and doc["false_learning_stops"] == 0
    assert doc["engine"]["power_rms_pct"] == 0.61 and doc["timing"]["samples_per_s"] == 250000.0
    prov = doc["provenance"]
    assert set(prov["versions"]) >= {"sfdia", "numpy", "numba", "python"}
    assert prov["seed"] == 3 and prov["configuration"] == {"preset": "seed"}
    assert prov["model"].endswith("model") and prov["scenario"]["source"] == "toy.toml"
    assert prov["scenario"]["data"]["plant"]["cycle"] == "whtc"


def test_nan_becomes_null_and_json_is_strict(run, tmp_path):
    trace, y = run
    res = build_result(trace, [], y, timing={"samples_per_s": float("nan"), "n": np.int64(3)})
    assert res["timing"] == {"samples_per_s": None, "n": 3}
    text = (write_result(tmp_path / "r.json", res)).read_text()
    assert "NaN" not in text and json.loads(text)["faults"] == []
    assert "engine" not in res  # optional, only when the caller has one


def test_read_result_errors(tmp_path):
    with pytest.raises(DataError, match="no such result file"):
        read_result(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text('{"format": "other/1"}')
    with pytest.raises(DataError, match="format is 'other/1'"):
        read_result(tmp_path / "bad.json")


def test_plots_are_png(run, tmp_path):
    trace, y = run
    paths = write_plots(trace, tmp_path / "plots", true_values=y, faults=FAULTS,
                        units={"BP": "kPa", "CT": "degC"})
    assert [p.name for p in paths] == ["BP.png", "BP_fault0.png", "CT.png", "CT_fault1.png"]
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert sorted(x.name for x in (tmp_path / "plots").iterdir()) == sorted(p.name for p in paths)


def test_scheme_record_type_is_accepted(run):
    """The scheme's own record type (same field names) works with the metrics and plots."""
    scheme_trace = pytest.importorskip("sfdia.scheme.trace")
    trace, y = run
    other = scheme_trace.SchemeTrace(**{k: getattr(trace, k) for k in (
        "t", "names", "monitored", "S", "V", "A", "G", "R", "R_fast", "R_slow", "LE", "AE",
        "latched", "learning", "T_fast", "T_slow", "T_release")})
    assert build_result(other, FAULTS, y)["faults"] == build_result(trace, FAULTS, y)["faults"]


def test_long_runs_are_drawn_from_an_envelope():
    from sfdia.evaluation.plots import MAX_POINTS, _envelope, _flags

    t = np.arange(10 * MAX_POINTS) / 200.0
    y = np.zeros_like(t)
    y[12345] = 9.0  # a one-sample spike
    y[50_000:50_100] = np.nan  # a dropout
    tt, yy = _envelope(t, y)
    assert tt.size <= MAX_POINTS + 50 and np.nanmax(yy) == 9.0 and np.all(np.diff(tt) >= 0)
    f = np.zeros(t.size, bool)
    f[77_777] = True
    tf, ff = _flags(t, f)
    assert tf.size <= MAX_POINTS + 50 and ff.sum() == 1
    assert _envelope(t[:100], y[:100])[0] is t[:100] or _envelope(t[:100], y[:100])[0].size == 100
