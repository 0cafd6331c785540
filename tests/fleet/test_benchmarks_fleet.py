"""The benchmark studies on the execution layer (soak.py, peers.py, real_data_study.py,
real_data_loto.py, real_data_cv.py, cold_start_study.py): the results of the run in this process
(only wall times, memory figures and provenance differ). The real-data studies skip, saying why,
where ../shared/data is absent."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from sfdia.fleet import executor

ROOT = Path(__file__).resolve().parents[2]


def _module(name: str, cluster: Any) -> ModuleType:
    """A benchmark script as a module, importable by the same name here and on the workers
    (``benchmarks/`` on their path), so its task functions travel by reference."""
    import site

    bench = str(ROOT / "benchmarks")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    cluster.run(site.addsitedir, bench)
    return importlib.import_module(name)


def drop_timing(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: drop_timing(v) for k, v in x.items()
                if k not in ("wall_s", "rss_mb", "rss_ref_mb", "rss_end_mb", "rss_start_mb",
                             "peak_rss_mb", "growth", "memory_flat")}
    if isinstance(x, list):
        return [drop_timing(v) for v in x]
    return x


def test_the_soak_s_probes_on_a_cluster_are_the_in_process_probes(small_hdde9_model, cluster):
    soak = _module("soak", cluster)
    model = small_hdde9_model
    trips = soak.plan_trips(0.3, seed=3, engine="nominal", aging_end=1.0, ambient_c=(5.0, 30.0),
                            ambient_kpa=(101.3, 101.3), cycles=("whtc", "urban"),
                            trip_s=(240.0, 300.0))
    pts = soak.probe_points(trips, 0)
    kw: dict[str, Any] = {"rate_hz": 5.0, "probe_s": 400.0}
    a = soak.run_soak(model, model.settings, trips, pts, **kw)
    with executor(scheduler=cluster.scheduler.address) as ex:
        b = soak.run_soak(model, model.settings, trips, pts, executor=ex, **kw)
    assert [p["point"] for p in b["probes"]] == ["early", "late"]
    assert all(list(p["runs"]) == ["nominal", "FM1", "FM2"] for p in b["probes"])
    assert drop_timing(a["probes"]) == drop_timing(b["probes"])  # bit for bit
    assert drop_timing(a["trips"]) == drop_timing(b["trips"])
    assert drop_timing(a["summary"]) == drop_timing(b["summary"])


def test_peers_scheme_runs_on_a_cluster_are_the_in_process_runs(small_hdde9_model, cluster):
    import pytest

    pytest.importorskip("sklearn", reason="benchmarks/peers.py needs scikit-learn")
    peers = _module("peers", cluster)
    from sfdia.plant import EngineSimulator

    recs = []
    for seed, hold in ((100, False), (109, True)):
        tab = EngineSimulator(cycle="whtc", seed=seed, rate_hz=peers.TEST_RATE, ambient_c=25.0,
                              ambient_kpa=101.3, duration_s=500.0).run()
        recs.append(peers.Recording(f"WHTC {seed}", seed, hold, tab.t, tab.array(peers.NAMES),
                                    tab.array([f"{n}_true" for n in peers.NAMES])))
    row = peers.Row("small scheme", "scheme", "small scheme", model=small_hdde9_model)
    H = {"BP": 77.0, "CT": 9.0, "FP": 60.0}
    a = peers.evaluate_scheme(row, recs, H, [150.0])
    with executor(scheduler=cluster.scheduler.address) as ex:
        b = peers.evaluate_scheme(row, recs, H, [150.0], ex)
    assert len(a["cases"]) == 2 * 3 * (2 * (4 + 2) + 1 + 2 * 2)  # recordings × sensors × cases
    assert any(c["delay_s"] is not None for c in a["cases"])  # cases that were caught
    assert a == b  # bit for bit, case for case, in the same order


# --- the studies: real_data_study, real_data_loto, real_data_cv, cold_start_study -------------


def _real_data(mod: ModuleType) -> None:
    """Skip where the Toyota Etios trips the real-data studies read are absent."""
    import pytest

    data = getattr(mod, "DATA", None) or mod.study.DATA
    if not data.is_dir():
        pytest.skip(f"real data folder {data} is absent (../shared/data beside the clone)")


def _doc(path: Path) -> Any:
    import json

    from sfdia.provenance import without_run_details

    return without_run_details(json.loads(path.read_text()))


def test_real_data_study_on_a_cluster_is_the_in_process_study(cluster, tmp_path):
    mod = _module("real_data_study", cluster)
    _real_data(mod)
    args = ["--quick", "--only", "linear"]
    assert mod.main([*args, "--json", str(tmp_path / "a.json")]) == 0
    assert mod.main([*args, "--json", str(tmp_path / "b.json"),
                     "--scheduler", cluster.scheduler.address]) == 0
    a, b = _doc(tmp_path / "a.json"), _doc(tmp_path / "b.json")
    assert [r["variant"] for r in a] == ["linear"]
    assert len(a[0]["faults"]) == 3 * (3 * 3 + 1)  # sensors × (3 modes × 3 amplitudes + stuck)
    assert a[0]["nominal"]["hours"] > 1.0  # the 7 evaluation trips were run
    assert a == b  # every figure, bit for bit


def test_real_data_loto_folds_on_a_cluster_are_the_in_process_folds(cluster, tmp_path):
    mod = _module("real_data_loto", cluster)
    _real_data(mod)
    args = ["--quick", "--only-folds", "0,1", "--onsets", "1"]
    cache = tmp_path / "cache"
    assert mod.main([*args, "--no-cache", "--json", str(tmp_path / "a.json")]) == 0
    # on the cluster the workers write the fold's networks to the cache ...
    assert mod.main([*args, "--cache", str(cache), "--json", str(tmp_path / "b.json"),
                     "--scheduler", cluster.scheduler.address]) == 0
    entries = sorted(p.name for p in cache.iterdir())
    assert len(entries) == 2 and not any(n.startswith(".") for n in entries)  # no leftovers
    # ... and a run in process reads them back
    assert mod.main([*args, "--cache", str(cache), "--json", str(tmp_path / "c.json")]) == 0
    a, b, c = (_doc(tmp_path / f"{k}.json") for k in "abc")
    assert [f["fold"] for f in a["folds"]] == [0, 1]
    assert a["summary"]["steps"]["CT"]["onsets"] > 0
    assert a == b == c


def test_real_data_cv_on_a_cluster_is_the_in_process_cv(cluster, tmp_path):
    mod = _module("real_data_cv", cluster)
    _real_data(mod)
    args = ["--quick", "--candidates", "2", "--held", "2"]
    assert mod.main([*args, "--json", str(tmp_path / "a.json")]) == 0
    assert mod.main([*args, "--json", str(tmp_path / "b.json"),
                     "--scheduler", cluster.scheduler.address]) == 0
    a, b = _doc(tmp_path / "a.json"), _doc(tmp_path / "b.json")
    assert len(a["candidates"]) == 2 and a["held_out"] == ["drive6", "long3"]
    assert all(r["onsets"] > 0 for r in a["candidates"])
    assert a == b


def test_cold_start_set_ups_on_a_cluster_are_the_in_process_set_ups(cluster):
    import json

    mod = _module("cold_start_study", cluster)
    d = mod.prepare(train_s=1800.0, val_s=1200.0)  # short cycles: still a cold start in each
    a = mod.run_study(d, None, ["hot", "static"])
    with executor(scheduler=cluster.scheduler.address) as ex:
        b = mod.run_study(d, ex, ["hot", "static"])
    rows, notes = a
    assert [(r["inputs"], r["calibration"]) for r in rows] == (
        [("hot", c) for c, _ in mod.calibrations("hot")]
        + [("static", c) for c, _ in mod.calibrations("static")])
    assert all(("closed_loop" in r) == (r["calibration"] == "ours") for r in rows)
    assert "act_CT_warmup_mean" in notes and set(notes) >= {"hot", "static"}
    # as the JSON document has them (NaN written as NaN: equal text, where NaN != NaN)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
