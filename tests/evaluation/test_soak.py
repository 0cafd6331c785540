"""benchmarks/soak.py on tiny settings: the trip plan (aging, season, starts), one scheme carried
across trips, probes that leave the soak's scheme alone, and the summary computed from the runs."""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _soak_module() -> ModuleType:
    bench = str(ROOT / "benchmarks")
    if bench not in sys.path:  # the script imports its sibling study_fleet.py, as when run
        sys.path.insert(0, bench)
    spec = importlib.util.spec_from_file_location("soak_bench", ROOT / "benchmarks" / "soak.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


soak = _soak_module()


def _plan(hours: float = 0.4) -> list[Any]:
    # the nominal engine: the small model knows no other
    return soak.plan_trips(hours, seed=3, engine="nominal", aging_end=1.0,
                           ambient_c=(5.0, 30.0), ambient_kpa=(101.3, 101.3),
                           cycles=("whtc", "urban", "steady"), trip_s=(240.0, 360.0))


def test_the_plan_covers_the_hours_ages_linearly_and_starts_cold_after_long_stops():
    trips = _plan(2.0)
    assert sum(t.duration_s for t in trips) >= 2.0 * 3600.0
    assert all(240.0 <= t.duration_s <= 360.0 for t in trips)
    assert trips[0].aging == 0.0 and trips[-1].aging == pytest.approx(1.0)
    assert trips[0].variant == "nominal" and trips[-1].variant == "aged@1+nominal"
    assert all(b.aging > a.aging for a, b in itertools.pairwise(trips))
    assert all(5.0 <= t.ambient_c <= 30.0 and t.ambient_kpa == 101.3 for t in trips)
    assert all((t.start == "cold") == (t.stop_h >= soak.COLD_AFTER_H) for t in trips)
    assert trips[0].start == "cold"
    # a short stop is a warm restart, the engine cooled over it (--hot-restarts: fully hot)
    warm = [t for t in trips if t.start != "cold"]
    assert warm and all(t.start == "warm" for t in warm)
    assert all(t.plant()["stop_s"] == pytest.approx(t.stop_h * 3600.0) for t in warm)
    assert all("stop_s" not in t.plant() and t.plant()["cold_start"] for t in trips
               if t.start == "cold")
    hot = soak.plan_trips(2.0, seed=3, engine="nominal", aging_end=1.0, ambient_c=(5.0, 30.0),
                          ambient_kpa=(101.3, 101.3), cycles=("whtc", "urban", "steady"),
                          trip_s=(240.0, 360.0), restarts="hot")
    assert [dataclasses.replace(t, start="warm") if t.start == "hot" else t for t in hot] == trips
    assert all("stop_s" not in t.plant() for t in hot)
    assert _plan(2.0) == trips  # seeded
    pts = soak.probe_points(trips, 1)
    assert pts[min(pts)] == "early" and pts[max(pts)] == "late" and len(pts) == 3


@pytest.fixture(scope="module")
def soaked(small_hdde9_model):
    model = small_hdde9_model
    trips = _plan()
    kw: dict[str, Any] = {"rate_hz": 5.0, "probe_s": 700.0}
    with_probes = soak.run_soak(model, model.settings, trips, soak.probe_points(trips, 0), **kw)
    without = soak.run_soak(model, model.settings, trips, {}, **kw)
    return model, trips, with_probes, without


def test_one_scheme_is_carried_and_the_probes_leave_it_alone(soaked):
    _model, trips, res, bare = soaked
    rows = res["trips"]
    assert len(rows) == len(trips) >= 3
    learned = [r["corrections"]["residual"]["BP"]["samples"] for r in rows]
    # kept over restarts (a trip may learn nothing: the small model's domain is narrow)
    assert all(b >= a for a, b in itertools.pairwise(learned)) and learned[-1] > learned[0]

    def same(r: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in r.items() if k not in ("wall_s", "rss_mb")}

    assert [same(r) for r in rows] == [same(r) for r in bare["trips"]]
    assert [p["point"] for p in res["probes"]] == ["early", "late"] and not bare["probes"]
    for p in res["probes"]:
        assert set(p["runs"]) == {"nominal", "FM1", "FM2"}
        assert {f["sensor"] for f in p["runs"]["FM1"]["faults"]} == {"BP", "CT", "FP"}


def test_the_summary_is_computed_from_the_runs(soaked, tmp_path):
    _model, _trips, res, _bare = soaked
    s = res["summary"]
    assert s["false_accommodations"] == sum(r["false_accommodations"] for r in res["trips"])
    # events merge a sensor's episodes within seconds of each other: never more than episodes
    assert s["false_accommodation_events"] == sum(r["false_accommodation_events"]
                                                  for r in res["trips"])
    assert all(0 < r["false_accommodation_events"] <= r["false_accommodations"]
               or r["false_accommodations"] == r["false_accommodation_events"] == 0
               for r in res["trips"])
    # the time a healthy sensor was replaced: none without an episode, at most the trip
    assert s["false_accommodated_s"] == pytest.approx(sum(r["false_accommodated_s"]
                                                          for r in res["trips"]))
    for r in res["trips"]:
        assert r["false_accommodations"] > 0 or r["false_accommodated_s"] == 0, r
        assert 0 <= r["false_accommodated_s"] <= r["duration_s"] * len(r["false_sensors"]), r
    t = s["targets"]
    assert t["false_accommodations"]["met"] == (s["false_accommodations"] == 0)
    assert t["hours"]["met"] is False  # 0.4 h is no soak
    early, late = res["probes"]
    for mode, per in t["late_as_fast_as_early"]["per_sensor"].items():
        for sensor, v in per.items():
            assert v["early_s"] == soak.delay_of(early, mode, sensor)
            assert v["late_s"] == soak.delay_of(late, mode, sensor)
            if v["early_s"] is None or v["late_s"] is None:
                assert v["met"] is False
    assert sum(b["trips"] for b in s["per_10h"]) == len(res["trips"])
    soak.print_report(s, res["probes"], res["wall_s"])
    out = tmp_path / "soak.json"
    soak.write_json(out, {"summary": s, "probes": res["probes"]})
    assert json.loads(out.read_text())["summary"]["trips"] == len(res["trips"])
    assert [p.name for p in tmp_path.iterdir()] == ["soak.json"]
