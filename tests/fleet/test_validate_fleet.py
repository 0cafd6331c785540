"""``sfdia validate`` on a fleet: the same tables and summaries as in process, row for row; one
task per vehicle with the scheme carried over; --resume; a failing log; a scheduler that cannot
be reached."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from sfdia.cli import main
from sfdia.io.formats import read_table


def validate(fleet_dir: Path, logs: list[Path], out: Path, *extra: str) -> int:
    return main(["validate", "--model", str(fleet_dir / "model"), *map(str, logs), "--out",
                 str(out), "-q", *extra])


def logs_of(d: Path) -> list[Path]:
    return sorted(d.rglob("*.parquet"))


def assert_same_outputs(a: Path, b: Path) -> None:
    """Every table of ``a`` equals the one of ``b``: columns, values, units, metadata."""
    names = sorted(p.relative_to(a) for p in a.rglob("*.parquet"))
    assert names and names == sorted(p.relative_to(b) for p in b.rglob("*.parquet"))
    for n in names:
        x, y = read_table(a / n), read_table(b / n)
        assert x.frame.equals(y.frame), n
        assert x.units == y.units
        mx, my = dict(x.meta), dict(y.meta)
        for m in (mx, my):
            m.pop("source")
            m["validate_job"].pop("key")  # keys name the output path
            m["validate_job"]["summary"].pop("output")
        assert mx == my


def files_of(doc: dict) -> list[dict]:
    return [{k: v for k, v in f.items() if k != "output"} for f in doc["files"]]


def test_on_a_cluster_the_results_equal_the_in_process_run(fleet_dir, cluster, tmp_path):
    logs = logs_of(fleet_dir / "logs")
    a, b = tmp_path / "a", tmp_path / "b"
    assert validate(fleet_dir, logs, a / "out", "--summary", str(a / "s.json"),
                    "--summary", str(a / "s.parquet")) == 0
    assert validate(fleet_dir, logs, b / "out", "--summary", str(b / "s.json"),
                    "--summary", str(b / "s.parquet"),
                    "--scheduler", cluster.scheduler.address) == 0
    assert_same_outputs(a / "out", b / "out")
    da, db = (json.loads((d / "s.json").read_text()) for d in (a, b))
    assert files_of(da) == files_of(db) and da["episodes"] == db["episodes"] >= 2
    assert [f["file"] for f in db["files"]] == list(map(str, logs))  # in the order given
    assert db["provenance"]["execution"] == {"kind": "cluster", "workers": 2,
                                             "by_vehicle": False}
    ta, tb = (pq.read_table(d / "s.parquet").to_pylist() for d in (a, b))
    assert len(ta) == len(logs) and [r["status"] for r in tb] == ["ok"] * len(logs)
    assert ([{k: v for k, v in r.items() if k != "output"} for r in ta]
            == [{k: v for k, v in r.items() if k != "output"} for r in tb])
    assert [r["FUELP_episodes"] > 0 for r in tb] == [False, True, False, False, True, False]
    meta = json.loads(pq.read_schema(b / "s.parquet").metadata[b"sfdia"])
    assert meta["format"] == "sfdia-validate/1" and meta["provenance"]["versions"]["sfdia"]


def test_by_vehicle_carries_the_scheme_and_equals_the_in_process_run(fleet_dir, cluster,
                                                                    tmp_path):
    logs = logs_of(fleet_dir / "trucks")
    assert validate(fleet_dir, logs, tmp_path / "a", "--by-vehicle") == 0
    assert validate(fleet_dir, logs, tmp_path / "b", "--by-vehicle", "--scheduler",
                    cluster.scheduler.address) == 0
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    assert sorted(str(p.relative_to(tmp_path / "b")) for p in logs_of(tmp_path / "b")) == [
        "A/2024-01-01.validated.parquet", "A/2024-01-02.validated.parquet",
        "B/2024-01-01.validated.parquet", "B/2024-01-02.validated.parquet"]
    # the first trip of a vehicle is a fresh scheme's; the second goes on from the first
    from sfdia.evaluation.apply import read_log, validate_table
    from sfdia.scheme import Scheme
    from sfdia.training import load_model

    model = load_model(fleet_dir / "model")
    t1, t2 = (read_log(p, model.config, model.rate_hz) for p in logs[:2])
    first = read_table(tmp_path / "b" / "A" / "2024-01-01.validated.parquet")
    second = read_table(tmp_path / "b" / "A" / "2024-01-02.validated.parquet")
    assert first.frame.equals(validate_table(model, t1).table.frame)
    sch = Scheme(model, rate_hz=model.rate_hz)
    validate_table(model, t1, scheme=sch)
    carried = validate_table(model, t2, scheme=sch, continued=True).table
    assert second.frame.equals(carried.frame)
    assert not second.frame.equals(validate_table(model, t2).table.frame)  # it did carry over


def test_resume_keeps_what_is_up_to_date_and_redoes_what_changed(fleet_dir, cluster, tmp_path):
    import shutil

    src = tmp_path / "logs"
    shutil.copytree(fleet_dir / "logs", src)
    logs = logs_of(src)
    out = tmp_path / "out"
    assert validate(fleet_dir, logs, out, "--summary", str(tmp_path / "full.json")) == 0
    stamp = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    shutil.copy(src / "log4.parquet", src / "log0.parquet")  # log0's content changes
    (out / "log2.validated.parquet").unlink()  # log2's output is lost
    assert validate(fleet_dir, logs, out, "--resume", "--scheduler", cluster.scheduler.address,
                    "--summary", str(tmp_path / "s.json"), "--summary",
                    str(tmp_path / "s.parquet")) == 0
    rows = {Path(r["file"]).name: r["status"] for r in
            pq.read_table(tmp_path / "s.parquet").to_pylist()}
    assert rows == {"log0.parquet": "ok", "log1.parquet": "resumed", "log2.parquet": "ok",
                    "log3.parquet": "resumed", "log4.parquet": "resumed",
                    "log5.parquet": "resumed"}
    now = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert [n for n in sorted(now) if now[n] != stamp.get(n)] == [
        "log0.validated.parquet", "log2.validated.parquet"]
    full, res = (json.loads((tmp_path / n).read_text()) for n in ("full.json", "s.json"))
    assert files_of(res)[1:] == files_of(full)[1:]  # what was kept reads back as it was made
    assert res["files"][0]["episodes"] == full["files"][4]["episodes"]  # log0 is now log4
    # another model setting: nothing is up to date any more
    assert validate(fleet_dir, logs, out, "--resume", "--commission-s", "20",
                    "--summary", str(tmp_path / "c.parquet")) == 0
    assert {r["status"] for r in pq.read_table(tmp_path / "c.parquet").to_pylist()} == {"ok"}


def test_a_failing_log_is_reported_and_the_others_go_on(fleet_dir, cluster, tmp_path, capsys):
    bad = tmp_path / "broken.csv"
    bad.write_text("time_s,LOAD\n0,1\n0.2,2\n")
    logs = [*logs_of(fleet_dir / "logs")[:3], bad]
    assert validate(fleet_dir, logs, tmp_path / "out", "--scheduler",
                    cluster.scheduler.address, "--summary", str(tmp_path / "s.json")) == 2
    assert "broken.csv: skipped: " in capsys.readouterr().err
    doc = json.loads((tmp_path / "s.json").read_text())
    assert len(doc["files"]) == 3 and [f["file"] for f in doc["failed"]] == [str(bad)]
    assert "lacks sensor(s)" in doc["failed"][0]["error"]
    assert len(list((tmp_path / "out").iterdir())) == 3


def test_workers_start_a_local_cluster(fleet_dir, tmp_path):
    logs = logs_of(fleet_dir / "logs")[:3]
    assert validate(fleet_dir, logs, tmp_path / "a") == 0
    try:
        rc = validate(fleet_dir, logs, tmp_path / "b", "--workers", "2", "--summary",
                      str(tmp_path / "s.json"))
    except Exception as exc:  # pragma: no cover - environments without subprocesses
        pytest.skip(f"no local cluster here: {exc}")
    assert rc == 0
    assert json.loads((tmp_path / "s.json").read_text())["provenance"]["execution"]["kind"] \
        == "local"
    assert_same_outputs(tmp_path / "a", tmp_path / "b")


def test_an_unreachable_scheduler_is_one_line_and_status_2(fleet_dir, tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = os.environ.pop("DASK_SCHEDULER_ADDRESS", None)
    try:
        rc = validate(fleet_dir, logs_of(fleet_dir / "logs")[:1], tmp_path / "out",
                      "--scheduler", f"tcp://127.0.0.1:{port}")
    finally:
        if env is not None:
            os.environ["DASK_SCHEDULER_ADDRESS"] = env
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"sfdia: error: --scheduler tcp://127.0.0.1:{port}: cannot reach")
    assert not (tmp_path / "out").exists()


def test_logs_batched_into_tasks_keep_their_order_and_each_log_once():
    from sfdia.evaluation.fleet_validate import LOGS_PER_TASK, TASKS_PER_WORKER, LogJob, batched

    jobs = [LogJob(i, Path(f"l{i}.csv"), Path(f"o{i}.parquet")) for i in range(203)]
    for workers in (1, 2, 7, 64):
        tasks = batched(jobs, workers)
        assert [j for t in tasks for j in t] == jobs
        per = max(len(t) for t in tasks)
        assert per <= LOGS_PER_TASK and all(len(t) == per for t in tasks[:-1])
        # enough tasks to balance the workers, unless every log already has its own
        assert len(tasks) >= min(len(jobs), TASKS_PER_WORKER * workers)
    assert batched(jobs[:5], 2) == [(j,) for j in jobs[:5]]
    assert batched([], 2) == []


def test_a_failing_log_does_not_fail_the_others_of_its_task(fleet_dir, cluster, tmp_path,
                                                             capsys, monkeypatch):
    """With two logs a task (fewer tasks a worker than usual), a broken log shares its task with a
    good one: the good one is validated exactly as in process."""
    import sfdia.evaluation.fleet_validate as fv

    monkeypatch.setattr(fv, "TASKS_PER_WORKER", 1)
    bad = tmp_path / "broken.csv"
    bad.write_text("time_s,LOAD\n0,1\n0.2,2\n")
    good = logs_of(fleet_dir / "logs")[:3]
    assert validate(fleet_dir, good, tmp_path / "a") == 0
    assert validate(fleet_dir, [good[0], bad, *good[1:]], tmp_path / "b", "--scheduler",
                    cluster.scheduler.address, "--summary", str(tmp_path / "s.json")) == 2
    assert "broken.csv: skipped: " in capsys.readouterr().err
    doc = json.loads((tmp_path / "s.json").read_text())
    assert [f["file"] for f in doc["failed"]] == [str(bad)] and len(doc["files"]) == 3
    assert_same_outputs(tmp_path / "a", tmp_path / "b")


def test_the_html_fleet_report_lists_vehicles_sensors_and_failures(fleet_dir, tmp_path):
    """``--summary FILE.html``: one page whose tables are the Parquet summary's, summed per
    vehicle and per sensor by hand here; a failed log listed with its error; two plots."""
    import re

    from sfdia.evaluation.fleet_report import sensor_table, vehicle_table

    bad = tmp_path / "broken.csv"
    bad.write_text("time_s,LOAD\n0,1\n0.2,2\n")
    logs = [*logs_of(fleet_dir / "logs")[:3], bad]
    rep, js, pqt = tmp_path / "fleet.html", tmp_path / "s.json", tmp_path / "s.parquet"
    assert validate(fleet_dir, logs, tmp_path / "out", "--keep-going", "--summary", str(rep),
                    "--summary", str(js), "--summary", str(pqt)) == 2
    doc = json.loads(js.read_text())
    rows = [r for r in pq.read_table(pqt).to_pylist() if r["status"] != "failed"]
    veh = vehicle_table(doc)
    assert [v["vehicle"] for v in veh if v["logs"]] == sorted(
        (r["file"] for r in rows), key=lambda f: (-next(r["episodes"] for r in rows
                                                        if r["file"] == f), f))
    for v in veh:
        mine = [r for r in rows if r["file"] == v["vehicle"]]
        if mine:
            assert v["episodes"] == mine[0]["episodes"] and v["logs"] == 1
    sens = {s["sensor"]: s for s in sensor_table(doc)}
    for m in doc["files"][0]["monitored"]:
        assert sens[m]["episodes"] == sum(r[f"{m}_episodes"] for r in rows)
        assert sens[m]["peak_slow_ratio"] == max(r[f"{m}_peak_slow_ratio"] for r in rows)
    page = rep.read_text()
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert "broken.csv" in page and "lacks sensor(s)" in page
    assert len(re.findall(r"src='data:image/png;base64,", page)) == 2
    assert not list(tmp_path.glob("*.tmp*"))


def test_an_unknown_summary_type_names_the_html_report_too(fleet_dir, tmp_path, capsys):
    assert validate(fleet_dir, logs_of(fleet_dir / "logs")[:1], tmp_path / "o",
                    "--summary", str(tmp_path / "s.xlsx")) == 2
    err = capsys.readouterr().err
    assert "unsupported file type '.xlsx'" in err and ".html" in err
