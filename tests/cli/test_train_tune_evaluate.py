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


def _tune_a_copy(workdir, tmp_path, *options: str):
    """``sfdia tune`` on a copy of the module's model (the original stays as trained)."""
    import shutil

    model = tmp_path / "model"
    shutil.copytree(workdir / "model", model)
    assert main(["tune", "--model", str(model), "--val", str(workdir / "val.csv"),
                 *options]) == 0
    return model


def test_tune_seed_method_rewrites_thresholds(workdir, tmp_path, capsys):
    model = _tune_a_copy(workdir, tmp_path, "--method", "seed", "--slow-factor", "PRES=1.2")
    mf = json.loads((model / "manifest.json").read_text())
    rows = {r["sensor"]: r for r in mf["thresholds"]["details"]["rows"]}
    # seed rule: T_fast = 1.1·max|fast|, T_slow = k·max|fast| with k = 1.2 for PRES, 1.15 otherwise
    assert rows["PRES"]["T_fast"] == pytest.approx(1.1 * rows["PRES"]["max_fast"])
    assert rows["PRES"]["T_slow"] == pytest.approx(1.2 * rows["PRES"]["max_fast"])
    assert rows["TEMP"]["T_slow"] == pytest.approx(1.15 * rows["TEMP"]["max_fast"])
    assert "Thresholds (seed calibration" in capsys.readouterr().out


def test_tune_regime_calibrates_the_upper_regime_on_its_own(workdir, tmp_path, capsys):
    import numpy as np

    from sfdia.training import load_model

    model = _tune_a_copy(workdir, tmp_path, "--slow-factor", "1.5", "--regime", "LOAD@lp60s=50")
    assert "T_slow by regime of LOAD@lp60s (edge 50" in capsys.readouterr().out
    th = load_model(model).thresholds
    det = th.details["regime"]
    assert det["feature"] == "LOAD@lp60s" and det["edge"] == 50.0
    rows = {r["sensor"]: r for r in th.details["rows"]}
    assert set(th.schedule) == set(det["scheduled"]) == set(th.schedule_on)
    for i, name in enumerate(load_model(model).monitored):
        below, above = rows[name]["regime"]
        assert below["share"] + above["share"] == pytest.approx(1.0)
        if name in th.schedule:
            # the upper regime's own threshold is the sensor's T_slow; below, the constant one
            assert th.T_slow[i] == above["T_slow"] < 0.95 * rows[name]["T_slow_constant"]
            np.testing.assert_allclose(th.schedule[name][1],
                                       [rows[name]["T_slow_constant"], above["T_slow"]])
        else:
            assert above["T_slow"] >= 0.95 * th.T_slow[i]
    assert th.dwell == {}
    # with a dwell: the upper regime holds fewer samples, its schedule records the dwell, and
    # `sfdia info` shows it
    held = _tune_a_copy(workdir, tmp_path / "held", "--slow-factor", "1.5", "--regime",
                        "LOAD@lp60s=50", "--regime-dwell", "30")
    assert "T_slow by regime of LOAD@lp60s (edge 50, held 30 s" in capsys.readouterr().out
    th2 = load_model(held).thresholds
    assert th2.details["regime"]["dwell_s"] == 30.0
    assert th2.dwell == dict.fromkeys(th2.schedule_on, 30.0)
    rows2 = {r["sensor"]: r for r in th2.details["rows"]}
    for name in rows:
        assert rows2[name]["regime"][1]["share"] < rows[name]["regime"][1]["share"]
    # `sfdia info` shows a regime schedule's dwell
    from sfdia.scheme import Thresholds
    from sfdia.training import save_model

    m = load_model(held)
    name = m.monitored[0]
    m.thresholds = Thresholds(th2.T_fast, th2.T_slow, schedule={name: ([50.0], [9.0, 4.0])},
                              schedule_on={name: "LOAD@lp60s"}, dwell={name: 30.0})
    save_model(m, held)
    capsys.readouterr()
    assert main(["info", str(held)]) == 0
    out = capsys.readouterr().out
    assert "on LOAD@lp60s: 9 < 50," in out and "(held 30 s)" in out
    assert "per regime of a trusted feature" in out


def test_tune_jump_calibrates_a_jump_test_and_info_shows_it(workdir, tmp_path, capsys):
    from sfdia.training import load_model

    model = _tune_a_copy(workdir, tmp_path, "--jump", "PRES=fast:20", "--jump-factor", "1.6")
    out = capsys.readouterr().out
    th = load_model(model).thresholds
    rows = {r["sensor"]: r for r in th.details["rows"]}
    filt, tau, tj = th.jump["PRES"]
    assert (filt, tau) == ("fast", 20.0) and set(th.jump) == {"PRES"}
    assert tj == pytest.approx(1.6 * rows["PRES"]["jump"]["max"])
    assert f"jump test PRES: the fast residual {tj:.3g}" in out
    # the T_fast / T_slow of the same calibration without the test
    plain = load_model(_tune_a_copy(workdir, tmp_path / "plain")).thresholds
    assert list(th.T_slow) == list(plain.T_slow)
    capsys.readouterr()
    assert main(["info", str(model)]) == 0
    out = capsys.readouterr().out
    assert "jump test" in out and f"{tj:.4g} (fast," in out  # (a cell may wrap after it)


def _scenario(d, name, body):
    p = d / f"{name}.toml"
    p.write_text(body)
    return p


STEP = """
[data]
file = "{d}/test.parquet"
rate_hz = 5.0
[[fault]]
sensor = "FUELP"
mode = "step"
start_s = 200.0
amplitude_pct_range = 50
"""


def test_evaluate_step_fault_and_plots(workdir):
    scn = _scenario(workdir, "step", STEP.format(d=workdir))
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
    assert f["isolation"] == {"PRES": None, "TEMP": None, "FUELP": f["accommodated_s"]}
    assert f["isolated_correctly"] is True
    assert r["isolation_matrix"] == {"FUELP": {"PRES": 0, "TEMP": 0, "FUELP": 1}}



def test_evaluate_prints_the_isolation(workdir, capsys):
    out = workdir / "r2.json"
    scn = _scenario(workdir, "step2", STEP.format(d=workdir))
    assert main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn),
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    acc = json.loads(out.read_text())["faults"][0]["accommodated_s"]
    assert "isolated (s)" in text and f"FUELP {acc:.2f}" in text


SWEEP = """
[data]
file = "{d}/test.parquet"
rate_hz = 5.0

[sweep]
sensors = ["PRES", "FUELP"]
modes = ["step", "stuck"]
amplitudes_pct_range = [1, 50]
signs = [1, -1]
onsets = 2
first_onset_s = 150.0
last_onset_s = 400.0
window_s = 120.0
"""


def test_evaluate_a_sweep(workdir, capsys):
    scn = _scenario(workdir, "sweep", SWEEP.format(d=workdir))
    out = workdir / "sweep" / "sweep.json"
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(out), "--plots", str(workdir / "sweep_plots"), "--cases",
               str(workdir / "sweep_cases")])
    text = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "sfdia-sweep/1" and doc["onsets_s"] == [150.0, 400.0]
    # 2 sensors × (2 amplitudes × 2 signs × 2 onsets + 2 stuck onsets)
    assert len(doc["cases"]) == 20 and doc["nominal_case"]["faults"] == []
    assert all(c["format"] == "sfdia-evaluation/1" for c in doc["cases"])
    md = {(m["sensor"], m["mode"]): m for m in doc["min_detectable"]}
    assert md["PRES", "step"]["amplitude_pct_range"] == 50.0
    assert md["FUELP", "step"]["amplitude_pct_range"] == 50.0
    assert (workdir / "sweep" / "sweep.csv").read_text().startswith("sensor,mode,")
    assert (workdir / "sweep_plots" / "sweep_PRES.png").stat().st_size > 20_000
    assert len(list((workdir / "sweep_cases").glob("case-*.json"))) == 20
    assert "Sweep cells" in text and "minimum detectable PRES step: 50 % of range" in text
    assert "minimum detectable FUELP stuck: no amplitude" in text


@pytest.mark.parametrize(
    ("sweep", "extra", "match"),
    [
        ('modes = ["melt"]\namplitudes_T_slow = [1]', [],
         "sweep.modes: unknown mode 'melt'; allowed: step, ramp"),
        ('sensors = ["LOAD"]\namplitudes_T_slow = [1]', [],
         "sweep.sensors: unknown sensor 'LOAD': a sweep faults monitored sensors; allowed: "
         "PRES, TEMP, FUELP"),
        ('amplitudes_T_slow = [1]\nonsets_s = [100.0, 9000.0]', [],
         "sweep.onsets_s: onset 9000 s is outside the data"),
        ('amplitudes_T_slow = [0]', [], "sweep.amplitudes_T_slow: amplitudes must be > 0"),
        ('amplitudes_T_slow = [1]', ["--max-delay-s", "-1"],
         "--max-delay-s -1: expected a number of seconds > 0"),
    ],
)
def test_bad_sweep_gives_one_clear_error(workdir, capsys, sweep, extra, match):
    scn = _scenario(workdir, "badsweep", f'[data]\nfile = "{workdir}/test.parquet"\n'
                    f"[sweep]\n{sweep}\n")
    out = workdir / "badsweep.json"
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("sfdia: error: ") and match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists() and not out.with_suffix(".csv").exists()


def test_sweep_with_faults_and_sweep_options_without_a_sweep(workdir, capsys):
    scn = _scenario(workdir, "both", f"""
[data]
file = "{workdir / 'test.parquet'}"
[sweep]
amplitudes_T_slow = [1]
[[fault]]
sensor = "PRES"
mode = "step"
start_s = 100.0
amplitude = 1.0
""")
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn), "--json",
               str(workdir / "both.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "both.toml: sweep: a sweep makes its own faults" in err
    assert len(err.strip().splitlines()) == 1
    rc = main(["evaluate", "--model", str(workdir / "model"), "--scenario",
               str(_scenario(workdir, "step3", STEP.format(d=workdir))), "--json",
               str(workdir / "x.json"), "--cases", str(workdir / "cases")])
    err = capsys.readouterr().err
    assert rc == 2 and "--cases: only for a scenario with a [sweep] table" in err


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


def test_tune_warns_naming_a_sensor_its_thresholds_leave_blind(workdir, tmp_path, capsys):
    """A slow factor of 1000 on TEMP puts its T_slow far above H: one warning line naming TEMP
    (not an error), the same in the manifest; the other sensors keep their thresholds, no
    warning."""
    import shutil

    model = tmp_path / "model"
    shutil.copytree(workdir / "model", model)
    rc = main(["tune", "--model", str(model), "--val", str(workdir / "val.csv"),
               "--slow-factor", "TEMP=1000,PRES=1.5,FUELP=1.5"])
    assert rc == 0
    out = capsys.readouterr().out
    warn = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and "TEMP cannot be detected at these thresholds" in warn[0]
    assert "1 detectability warning(s)" in out
    mf = json.loads((model / "manifest.json").read_text())
    det = mf["thresholds"]["details"]["detectability"]
    assert [d["sensor"] for d in det] == ["TEMP"] and det[0]["level"] == "undetectable"
    assert det[0]["T_slow"] >= det[0]["H"]


def test_detectability_levels_by_hand():
    from sfdia.cli.train import detectability

    def row(sensor, T, lo=0.0, hi=100.0):
        H = 0.5 * (hi - lo)
        return {"sensor": sensor, "unit": "kPa", "T_slow": T, "H": H, "val_min": lo,
                "val_max": hi, "predicted_step_delay_s": float("inf") if T >= H else 1.0}

    rows = [row("A", 10.0), row("B", 30.0), row("C", 50.0), row("D", 60.0, 0.0, float("nan"))]
    trade = [{"sensor": "C", "predicted_step_delay_s": float("inf")},
             {"sensor": "B", "predicted_step_delay_s": 2.0}]
    got = {d["sensor"]: d for d in detectability(rows, trade)}
    assert set(got) == {"B", "C"}  # A: 10 % of range, fine; D: no validation range
    assert got["B"]["level"] == "weak" and got["B"]["min_step_pct"] == pytest.approx(30.0)
    assert got["C"]["level"] == "undetectable" and "estimator is too poor" in got["C"]["message"]
    assert "lower the slow factor" in got["B"]["message"]
