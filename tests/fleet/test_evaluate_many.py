"""``sfdia evaluate`` over many scenario files in one call: each result that of the scenario run
on its own, in process and on a cluster alike; a failing scenario reported while the others go
on; one summary row per scenario; folders and glob patterns as arguments."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sfdia.cli import main
from sfdia.cli.evaluate import scenario_files
from sfdia.errors import ConfigError
from sfdia.provenance import without_run_details

SWEEP = {"sensors": ["FUELP"], "modes": ["step", "stuck"], "amplitudes_pct_range": [0.5, 50],
         "onsets_s": [40.0, 100.0], "window_s": 60.0}




@pytest.fixture(scope="module")
def scenarios(fleet_dir, tmp_path_factory):
    """Three good scenarios (a step on a recording, a nominal run, a sweep) and a bad one (a
    sensor the model does not have)."""
    d = tmp_path_factory.mktemp("scenarios")
    log1, log4 = fleet_dir / "logs" / "log1.parquet", fleet_dir / "logs" / "log4.parquet"
    (d / "a_step.toml").write_text(
        f'[data]\nfile = "{log1}"\nrate_hz = 5.0\n\n[[fault]]\nsensor = "FUELP"\nmode = "step"\n'
        'start_s = 60.0\namplitude_pct_range = 50\n')
    (d / "b_nominal.toml").write_text(f'[data]\nfile = "{log4}"\n')
    lines = ["[data]", f'file = "{log4}"', "rate_hz = 5.0", "", "[sweep]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in SWEEP.items()]
    (d / "c_sweep.toml").write_text("\n".join(lines) + "\n")
    (d / "d_bad.toml").write_text(
        f'[data]\nfile = "{log1}"\n\n[[fault]]\nsensor = "NOPE"\nmode = "step"\nstart_s = 60.0\n'
        'amplitude = 1.0\n')
    return d


def run_many(fleet_dir, scenarios, out: Path, *extra: str) -> int:
    return main(["evaluate", "--model", str(fleet_dir / "model"), str(scenarios),
                 "--out", str(out), "--summary", str(out / "summary.json"), "--cases",
                 str(out / "cases"), *extra])


def test_many_scenarios_are_each_the_scenario_run_alone(fleet_dir, scenarios, tmp_path, capsys):
    out = tmp_path / "many"
    assert run_many(fleet_dir, scenarios, out) == 2  # the bad one failed, the others went on
    err = capsys.readouterr().err
    assert "d_bad.toml: failed: " in err and "NOPE" in err
    assert sorted(p.name for p in out.glob("*.json")) == [
        "a_step.json", "b_nominal.json", "c_sweep.json", "summary.json"]
    assert (out / "c_sweep.csv").is_file() and len(list((out / "cases" / "c_sweep").iterdir())) == 11  # 8 steps, 2 stuck, the nominal case
    for name in ("a_step", "b_nominal", "c_sweep"):
        alone = tmp_path / f"{name}.json"
        assert main(["evaluate", "--model", str(fleet_dir / "model"), "--scenario",
                     str(scenarios / f"{name}.toml"), "--json", str(alone)]) == 0
        assert without_run_details(json.loads(alone.read_text())) == without_run_details(json.loads((out / f"{name}.json")
                                                                        .read_text())), name
    assert (out / "c_sweep.csv").read_text() == (tmp_path / "c_sweep.csv").read_text()
    doc = json.loads((out / "summary.json").read_text())
    assert doc["format"] == "sfdia-evaluate-batch/1" and (doc["ok"], doc["failed"]) == (3, 1)
    rows = {r["name"]: r for r in doc["scenarios"]}
    assert [r["name"] for r in doc["scenarios"]] == ["a_step", "b_nominal", "c_sweep", "d_bad"]
    a = json.loads((out / "a_step.json").read_text())
    assert rows["a_step"]["faults"] == 1 and rows["a_step"]["accommodated"] == (
        a["faults"][0]["accommodated_s"] is not None)
    assert rows["b_nominal"]["faults"] == 0 and rows["b_nominal"]["false_accommodations"] == len(
        json.loads((out / "b_nominal.json").read_text())["false_accommodations"])
    sw = json.loads((out / "c_sweep.json").read_text())
    assert rows["c_sweep"]["cases"] == 11 and rows["c_sweep"]["kind"] == "sweep"
    assert rows["c_sweep"]["detected"] == sum(c["detected"] for c in sw["cells"])
    assert rows["d_bad"]["status"] == "failed" and "NOPE" in rows["d_bad"]["error"]
    assert rows["d_bad"]["output"] is None and rows["a_step"]["output"] == str(out / "a_step.json")
    assert doc["cases"] == 1 + 1 + 11


def test_many_scenarios_on_a_cluster_are_the_in_process_run(fleet_dir, scenarios, cluster,
                                                            tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run_many(fleet_dir, scenarios, a) == 2
    assert run_many(fleet_dir, scenarios, b, "--scheduler", cluster.scheduler.address) == 2
    for name in ("a_step", "b_nominal", "c_sweep"):
        da, db = (json.loads((d / f"{name}.json").read_text()) for d in (a, b))
        assert without_run_details(da) == without_run_details(db), name
    assert "Dask" in json.loads((b / "c_sweep.json").read_text())["timing"]["mode"]
    assert sorted(p.name for p in (b / "cases" / "c_sweep").iterdir()) == sorted(
        p.name for p in (a / "cases" / "c_sweep").iterdir())
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    keep = ("name", "kind", "status", "error", "cases", "faults", "accommodated", "detected",
            "isolated_correctly", "false_accommodations")
    assert [{k: r[k] for k in keep} for r in sa["scenarios"]] == [
        {k: r[k] for k in keep} for r in sb["scenarios"]]
    assert sb["execution"]["kind"] == "cluster" and sb["execution"]["workers"] == 2
    assert sa["execution"]["kind"] == "in-process"


def test_threads_give_the_same_results(fleet_dir, scenarios, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run_many(fleet_dir, scenarios, a) == 2
    assert run_many(fleet_dir, scenarios, b, "--workers", "2") == 2
    for name in ("a_step", "b_nominal", "c_sweep"):
        assert without_run_details(json.loads((a / f"{name}.json").read_text())) == without_run_details(
            json.loads((b / f"{name}.json").read_text())), name


def test_folders_and_patterns_expand_to_their_scenario_files(scenarios, tmp_path):
    names = ["a_step", "b_nominal", "c_sweep", "d_bad"]
    assert [p.stem for p in scenario_files([scenarios])] == names
    assert [p.stem for p in scenario_files([str(scenarios / "[ab]_*.toml")])] == names[:2]
    assert [p.stem for p in scenario_files([scenarios / "c_sweep.toml",
                                            scenarios / "a_step.toml"])] == ["c_sweep", "a_step"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "a_step.toml").write_text("")
    with pytest.raises(ConfigError, match="two scenarios named 'a_step'"):
        scenario_files([scenarios, other])
    with pytest.raises(ConfigError, match="given twice"):
        scenario_files([scenarios / "a_step.toml", scenarios])
    with pytest.raises(ConfigError, match="no scenario file matches"):
        scenario_files([str(scenarios / "z*.toml")])
    with pytest.raises(ConfigError, match="no such scenario file"):
        scenario_files([scenarios / "missing.toml"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="without scenario files"):
        scenario_files([tmp_path / "empty"])


@pytest.mark.parametrize(("args", "message"), [
    (["--json", "r.json"], "--json: one scenario's result file; for 2 scenarios"),
    ([], "SCENARIOS: give the folder of their results with --out DIR"),
    (["--out", "o", "--scenario", "x.toml"], "--scenario and SCENARIOS"),
    (["--out", "o", "--processes"], "--processes: give the number of worker processes"),
])
def test_many_scenarios_refuse_contradicting_options(fleet_dir, scenarios, tmp_path, capsys,
                                                     monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    rc = main(["evaluate", "--model", str(fleet_dir / "model"), str(scenarios / "a_step.toml"),
               str(scenarios / "b_nominal.toml"), *args])
    assert rc == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_one_scenario_as_argument_with_json_is_the_scenario_option(fleet_dir, scenarios,
                                                                   tmp_path):
    assert main(["evaluate", "--model", str(fleet_dir / "model"),
                 str(scenarios / "a_step.toml"), "--json", str(tmp_path / "x.json")]) == 0
    assert main(["evaluate", "--model", str(fleet_dir / "model"), "--scenario",
                 str(scenarios / "a_step.toml"), "--json", str(tmp_path / "y.json")]) == 0
    assert without_run_details(json.loads((tmp_path / "x.json").read_text())) == without_run_details(
        json.loads((tmp_path / "y.json").read_text()))
