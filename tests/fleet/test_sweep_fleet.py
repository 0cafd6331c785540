"""``sfdia evaluate`` sweeps on the execution layer: the sweep document of the in-process run,
row for row; closed loops; a worker killed mid-sweep; a local cluster; a scheduler that cannot
be reached."""

from __future__ import annotations

import json
import os
import signal
import socket
from pathlib import Path

import pytest

from sfdia.cli import main
from sfdia.evaluation.scenario import scenario_from_dict
from sfdia.evaluation.sweep import run_sweep
from sfdia.fleet import executor
from sfdia.provenance import without_run_details

SWEEP = {"sensors": ["PRES", "FUELP"], "modes": ["step", "stuck"],
         "amplitudes_pct_range": [0.5, 50], "onsets_s": [40.0, 100.0], "window_s": 60.0}




def write_scenario(d: Path, log: Path, sweep: dict = SWEEP) -> Path:
    lines = ["[data]", f'file = "{log}"', "rate_hz = 5.0", "", "[sweep]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in sweep.items()]
    p = d / "sweep.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def evaluate(fleet_dir: Path, scn: Path, out: Path, *extra: str) -> int:
    return main(["evaluate", "--model", str(fleet_dir / "model"), "--scenario", str(scn),
                 "--json", str(out / "sweep.json"), "--cases", str(out / "cases"), *extra])


def test_a_sweep_on_a_cluster_is_the_in_process_sweep_row_for_row(fleet_dir, cluster, tmp_path):
    scn = write_scenario(tmp_path, fleet_dir / "logs" / "log1.parquet")
    a, b = tmp_path / "a", tmp_path / "b"
    assert evaluate(fleet_dir, scn, a) == 0
    assert evaluate(fleet_dir, scn, b, "--scheduler", cluster.scheduler.address) == 0
    da, db = (json.loads((d / "sweep.json").read_text()) for d in (a, b))
    assert len(db["cases"]) == 20 and db["nominal_case"] is not None
    assert [c["sweep_case"]["index"] for c in db["cases"]] == list(range(20))
    assert without_run_details(da) == without_run_details(db)
    assert da["cells"] and any(c["detected"] for c in db["cells"])  # a sweep that did detect
    assert (a / "sweep.csv").read_text() == (b / "sweep.csv").read_text()
    names = sorted(p.name for p in (b / "cases").iterdir())
    assert names == sorted(p.name for p in (a / "cases").iterdir()) and len(names) == 21
    for n in names:
        assert without_run_details(json.loads((a / "cases" / n).read_text())) == without_run_details(
            json.loads((b / "cases" / n).read_text()))
    assert db["timing"]["workers"] == 2 and "Dask" in db["timing"]["mode"]
    assert "Dask" not in da["timing"]["mode"]


def test_closed_loop_cases_run_on_the_cluster_as_in_process(small_hdde9_model, cluster):
    sweep = {"sensors": ["BP"], "modes": ["step"], "amplitudes_T_slow": [4.0], "signs": [1, -1],
             "onsets_s": [60.0], "window_s": 40.0}
    scn = scenario_from_dict({"data": {"plant": {"cycle": "whtc", "seed": 3, "duration_s": 120.0},
                                       "rate_hz": 10.0, "closed_loop": True},
                              "sweep": sweep}, "plant.toml")
    a = run_sweep(small_hdde9_model, scn)
    with executor(scheduler=cluster.scheduler.address) as ex:
        b = run_sweep(small_hdde9_model, scn, executor=ex)
    assert "engine" in b.results[0]  # closed loop: the engine scored against its baseline
    # bit for bit, the engine's floating-point figures (power, emission RMS %) included: they
    # differed in their last bits while the plant was compiled with fastmath (a kernel compiled
    # in this process and the same one loaded from numba's cache on a worker; docs/fleet.md)
    assert without_run_details(a.document()) == without_run_details(b.document())
    assert a.info["timing"]["workers"] == 1 and b.info["timing"]["workers"] == 2


def test_a_worker_killed_mid_sweep_loses_and_duplicates_no_case(fleet_dir, cluster, tmp_path):
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.training import load_model

    model = load_model(fleet_dir / "model")
    scn = load_scenario(write_scenario(tmp_path, fleet_dir / "logs" / "log4.parquet"),
                        names=model.config.names, ranges=model.ranges())
    ref = run_sweep(model, scn, workers=1)
    pids = list(cluster.run(os.getpid).values())
    seen: list[str] = []

    def progress(done: int, total: int, label: str) -> None:
        if label:
            seen.append(label)
        if len(seen) == 1 and label:  # cases run on both workers now: kill one of them
            os.kill(pids[0], signal.SIGKILL)

    with executor(scheduler=cluster.scheduler.address) as ex:
        got = run_sweep(model, scn, executor=ex, progress=progress)
    assert sorted(seen) == sorted([*(c.label for c in ref.cases), "nominal"])  # each case once
    assert without_run_details(got.document()) == without_run_details(ref.document())
    cluster.wait_for_workers(2, timeout=60)  # the nanny restarted it: the module's cluster is whole
    assert pids[0] not in cluster.run(os.getpid).values()  # the kill did happen


def test_processes_start_a_local_cluster(fleet_dir, tmp_path):
    small = {**SWEEP, "sensors": ["FUELP"], "modes": ["step"]}
    scn = write_scenario(tmp_path, fleet_dir / "logs" / "log1.parquet", small)
    assert evaluate(fleet_dir, scn, tmp_path / "a", "--workers", "2") == 0  # threads
    try:
        rc = evaluate(fleet_dir, scn, tmp_path / "b", "--workers", "2", "--processes")
    except Exception as exc:  # pragma: no cover - environments without subprocesses
        pytest.skip(f"no local cluster here: {exc}")
    assert rc == 0
    da, db = (json.loads((tmp_path / d / "sweep.json").read_text()) for d in ("a", "b"))
    assert without_run_details(da) == without_run_details(db)
    assert da["timing"]["workers"] == 2 and "Dask" not in da["timing"]["mode"]
    assert db["timing"]["mode"].endswith("on 2 Dask worker(s) (local)")


def test_cases_go_to_the_cluster_in_chunks():
    from sfdia.evaluation.sweep import CHUNK_MAX, chunk_size

    assert chunk_size(21, 2) == 2  # 21 cases in 11 tasks: ~8 per worker
    assert chunk_size(160, 2) == 10 and chunk_size(161, 2) == 11
    assert chunk_size(1081, 2) == CHUNK_MAX == 64  # bounded: a lost worker's share stays small
    assert chunk_size(5, 100) == 1 and chunk_size(1, 0) == 1


def free_port() -> int:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_one_line_and_status_2(fleet_dir, tmp_path, capsys,
                                                           monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    scn = write_scenario(tmp_path, fleet_dir / "logs" / "log1.parquet")
    port = free_port()
    rc = evaluate(fleet_dir, scn, tmp_path / "out", "--scheduler", f"tcp://127.0.0.1:{port}")
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"sfdia: error: --scheduler tcp://127.0.0.1:{port}: cannot reach")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--processes"], "--processes: give the number of worker processes with --workers N"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers and --scheduler: give one"),
    (["--workers", "2", "--processes", "--scheduler", "tcp://127.0.0.1:1"],
     "--processes and --scheduler: give one"),
])
def test_options_that_contradict_each_other_are_one_error(fleet_dir, tmp_path, capsys, args,
                                                          message):
    scn = write_scenario(tmp_path, fleet_dir / "logs" / "log1.parquet")
    assert evaluate(fleet_dir, scn, tmp_path / "out", *args) == 2
    assert message in capsys.readouterr().err


def test_a_scenario_without_a_sweep_refuses_the_cluster_options(fleet_dir, tmp_path, capsys):
    p = tmp_path / "one.toml"
    p.write_text(f'[data]\nfile = "{fleet_dir / "logs" / "log1.parquet"}"\n')
    assert main(["evaluate", "--model", str(fleet_dir / "model"), "--scenario", str(p), "--json",
                 str(tmp_path / "r.json"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--scheduler: only for a scenario with a [sweep] table" in capsys.readouterr().err
