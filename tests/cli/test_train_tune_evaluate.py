"""End to end through the command line: train → tune → evaluate on synthetic data, and bad input."""

from __future__ import annotations

import json

import pytest

from sfdia.cli import main
from sfdia.io.formats import write_table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(3600, 5.0, seed=21), d / "train.parquet")
    write_table(synthetic_table(900, 5.0, seed=22), d / "val.csv")
    write_table(synthetic_table(600, 5.0, seed=23), d / "test.parquet")
    rc = main(["train", str(d / "train.parquet"), "--val", str(d / "val.csv"), "--config",
               str(d / "cfg.toml"), "--out", str(d / "model"), "--grid", "quick",
               "--feature", "LOAD@lp60s"])
    assert rc == 0
    # a wider slow margin than the default: 15 min of validation data is short
    assert main(["tune", "--model", str(d / "model"), "--val", str(d / "val.csv"),
                 "--slow-factor", "1.5"]) == 0
    return d


def test_train_writes_a_complete_model(workdir):
    mf = json.loads((workdir / "model" / "manifest.json").read_text())
    assert mf["format"] == "sfdia-model/1"
    assert mf["thresholds"]["method"] == "ours"
    rows = {r["sensor"]: r for r in mf["thresholds"]["details"]["rows"]}
    assert rows["TEMP"]["T_slow"] == pytest.approx(
        1.5 * max(rows["TEMP"]["max_slow"], 0.75 * rows["TEMP"]["max_fast"]))
    assert set(mf["thresholds"]["T_slow"]) == {"PRES", "TEMP", "FUELP"}
    assert [f["source"] for f in mf["features"]] == ["LOAD"]
    assert mf["versions"]["numba"] and mf["training"]["train_samples"] == 18000
    assert len(mf["networks"]) == 6


def test_tune_seed_method_rewrites_thresholds(workdir, tmp_path, capsys):
    import shutil

    model = tmp_path / "model"
    shutil.copytree(workdir / "model", model)
    rc = main(["tune", "--model", str(model), "--val", str(workdir / "val.csv"),
               "--method", "seed", "--slow-factor", "PRES=1.2"])
    assert rc == 0
    mf = json.loads((model / "manifest.json").read_text())
    rows = {r["sensor"]: r for r in mf["thresholds"]["details"]["rows"]}
    # seed rule: T_fast = 1.1·max|fast|, T_slow = k·max|fast| with k = 1.2 for PRES, 1.15 otherwise
    assert rows["PRES"]["T_fast"] == pytest.approx(1.1 * rows["PRES"]["max_fast"])
    assert rows["PRES"]["T_slow"] == pytest.approx(1.2 * rows["PRES"]["max_fast"])
    assert rows["TEMP"]["T_slow"] == pytest.approx(1.15 * rows["TEMP"]["max_fast"])
    assert "Thresholds (seed calibration" in capsys.readouterr().out


def _scenario(d, name, body):
    p = d / f"{name}.toml"
    p.write_text(body)
    return p


def test_evaluate_step_fault_and_plots(workdir):
    scn = _scenario(workdir, "step", f"""
[data]
file = "{workdir / 'test.parquet'}"
rate_hz = 5.0
[[fault]]
sensor = "FUELP"
mode = "step"
start_s = 200.0
amplitude_pct_range = 50
""")
    out = workdir / "r.json"
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(out), "--plots", str(workdir / "plots")])
    assert rc == 0
    r = json.loads(out.read_text())
    f = r["faults"][0]
    assert r["format"] == "sfdia-evaluation/1" and r["samples"] == 3000
    assert f["accommodated_s"] is not None and f["accommodated_s"] <= 3.0
    assert f["learning_stopped_s"] <= f["accommodated_s"]
    assert f["rms_pct_accommodated"] < 5.0
    assert r["false_accommodations"] == []
    assert r["provenance"]["versions"]["sfdia"]
    assert (workdir / "plots" / "FUELP.png").stat().st_size > 10_000


def test_nominal_run_has_no_false_accommodation(workdir):
    scn = _scenario(workdir, "nominal", f'[data]\nfile = "{workdir / "test.parquet"}"\n')
    out = workdir / "nominal.json"
    assert main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
                 str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["faults"] == [] and r["false_accommodations"] == []
    assert r["nominal_hours"] == pytest.approx(600 / 3600, rel=1e-3)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('[data]\nfile = "{d}/test.parquet"\n[[fault]]\nsensor = "XX"\nmode = "step"\nstart_s = 1.0\namplitude = 1.0\n',
         "unknown sensor 'XX'"),
        ('[data]\nfile = "{d}/test.parquet"\n[[fault]]\nsensor = "PRES"\nmode = "melt"\nstart_s = 1.0\n',
         "mode"),
        ('[data]\nfile = "{d}/test.parquet"\n[[fault]]\nsensor = "PRES"\nmode = "step"\nstart_s = 9999.0\namplitude = 1.0\n',
         "outside the data"),
        ('[data]\nfile = "{d}/missing.csv"\n', "no such data file"),
        ('[data]\nfile = "{d}/test.parquet"\n[scheme]\nlogic = "magic"\n', "allowed: unified"),
    ],
)
def test_bad_scenarios_give_one_clear_error(workdir, capsys, body, match):
    scn = _scenario(workdir, "bad", body.format(d=workdir))
    out = workdir / "bad.json"
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_model_and_data(workdir, tmp_path, capsys):
    rc = main(["evaluate", "--model", str(tmp_path), "--scenario", str(workdir / "nominal.toml"),
               "--json", str(tmp_path / "x.json")])
    assert rc == 2 and "not a model directory" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,LOAD\n0,1\n1,abc\n")
    rc = main(["train", str(bad), "--val", str(bad), "--config", str(workdir / "cfg.toml"),
               "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.csv" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()


def test_model_trained_on_other_sensors_is_rejected(workdir, tmp_path, capsys):
    from sfdia.signals import load_config

    p = tmp_path / "hd.csv"
    import numpy as np

    from sfdia.io.table import Table

    cfg = load_config("hdde9")
    write_table(Table.from_arrays(np.arange(100) / 5.0, {n: np.full(100, s.lo + 1) for n, s in
                                                       zip(cfg.names, cfg.sensors, strict=True)}), p)
    scn = _scenario(tmp_path, "other", f'[data]\nfile = "{p}"\n')
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "LOAD" in err


def test_tune_skips_the_warm_up_of_every_joined_recording(workdir):
    """Two validation files joined: the filters restart at the second file's start too, and its
    first seconds (a start transient) must not set the thresholds."""
    from sfdia.io.load import load_many
    from sfdia.training import load_model, tune

    model = load_model(workdir / "model")
    one = tune(model, load_many([workdir / "val.csv"], model.config, 5.0), method="seed")
    both = load_many([workdir / "val.csv", workdir / "val.csv"], model.config, 5.0)
    assert [round(p["start_s"], 6) for p in both.meta["parts"]] == [0.0, 900.2]
    two = tune(model, both, method="seed")
    # the same recording twice, its warm-up skipped both times: the same peaks
    for a, b in zip(one.rows, two.rows, strict=True):
        assert b["max_fast"] == pytest.approx(a["max_fast"], rel=0.05)
