"""benchmarks/soak.py and benchmarks/peers.py on the execution layer: the results of the run in
this process (only wall times and memory figures differ)."""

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
