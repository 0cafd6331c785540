"""Bad input on the command line: one clear line naming the problem, exit status 2, no traceback,
no output left behind; or a documented, reported handling (never silently wrong numbers).

One small synthetic model (20 min of training data, one grid point) serves every test; the broken
inputs are made from it and from small synthetic tables.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.io.formats import read_table, write_table
from sfdia.io.table import Table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table

GRID = ["--E1", "0.05", "--E2", "0.2", "--lambda", "0.6"]
KENWORTH = "j1939_truck/kenworth_candump_short.log"


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    """Good inputs: cfg.toml, train.parquet, val.csv, test.parquet, a trained and tuned model, a
    nominal scenario; and a file ``afile`` to put where a folder is expected."""
    d = tmp_path_factory.mktemp("badinput")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(1200, 5.0, seed=21), d / "train.parquet")
    write_table(synthetic_table(600, 5.0, seed=22), d / "val.csv")
    write_table(synthetic_table(300, 5.0, seed=23), d / "test.parquet")
    assert main(["train", str(d / "train.parquet"), "--val", str(d / "val.csv"), "--config",
                 str(d / "cfg.toml"), "--out", str(d / "model"), *GRID]) == 0
    (d / "nominal.toml").write_text(f'[data]\nfile = "{d / "test.parquet"}"\n')
    (d / "afile").write_text("not a folder\n")
    return d


def variant(d: Path, name: str, edit) -> Path:
    """A copy of test.parquet's table with ``edit(columns)`` applied, as CSV."""
    tab = read_table(d / "test.parquet")
    cols = {c: tab.array([c])[:, 0].copy() for c in tab.channels}
    t = tab.t.copy()
    t = edit(t, cols) if edit is not None else t
    p = d / f"{name}.csv"
    write_table(Table.from_arrays(t, cols, tab.units), p)
    return p


def fails(capsys, argv: list[str], *needles: str, outputs=()) -> str:
    """Run ``argv``: exit status 2, one error line holding every needle, no traceback, none of
    ``outputs`` (nor a temporary file beside one) left behind. Returns the error line."""
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert rc == 2, cap.err + cap.out
    assert "Traceback" not in cap.err + cap.out
    lines = [x for x in cap.err.splitlines() if x.strip()]
    assert len(lines) == 1, cap.err
    for n in needles:
        assert n in lines[0], lines[0]
    for o in outputs:
        o = Path(o)
        assert not o.exists(), f"{o} left behind"
        if o.parent.is_dir():
            assert not list(o.parent.glob(f".{o.name}.*")), "temporary file left behind"
    return lines[0]


# --- outputs that cannot be written: checked before any work, one line ---------------------------
@pytest.mark.parametrize("case", [
    "simulate", "convert", "evaluate-json", "evaluate-plots", "validate-out", "validate-summary",
    "validate-plots", "train", "demo-out", "demo-cache",
])
def test_output_below_a_file_is_refused_up_front(d, capsys, case):
    bad = d / "afile" / "sub"
    m, scn, test = d / "model", d / "nominal.toml", d / "test.parquet"
    argv = {
        "simulate": ["simulate", "--duration-s", "5", "--out", bad / "s.csv"],
        "convert": ["convert", d / "val.csv", "--config", d / "cfg.toml", "--out", bad / "c.csv"],
        "evaluate-json": ["evaluate", "--model", m, "--scenario", scn, "--json", bad / "r.json"],
        "evaluate-plots": ["evaluate", "--model", m, "--scenario", scn, "--json", d / "r.json",
                           "--plots", bad],
        "validate-out": ["validate", test, "--model", m, "--out", bad / "v.parquet"],
        "validate-summary": ["validate", test, "--model", m, "--out", d / "v.parquet",
                             "--summary", bad / "s.json"],
        "validate-plots": ["validate", test, "--model", m, "--out", d / "v.parquet", "--plots",
                           bad],
        "train": ["train", d / "train.parquet", "--val", d / "val.csv", "--config", d / "cfg.toml",
                  "--out", bad / "m", *GRID],
        "demo-out": ["demo", "--quick", "--out", bad],
        "demo-cache": ["demo", "--quick", "--cache", bad, "--out", d / "demo"],
    }[case]
    fails(capsys, argv, "afile is a file, not a directory",
          outputs=[d / "r.json", d / "v.parquet", d / "demo"])


def test_writers_turn_an_unwritable_place_into_one_error(d, tmp_path):
    """The library writers too (a caller without the command-line checks)."""
    from sfdia.errors import DataError
    from sfdia.evaluation.results import write_result
    from sfdia.training import load_model, save_model

    bad = d / "afile" / "x"
    with pytest.raises(DataError, match="cannot write there"):
        write_table(synthetic_table(10, 5.0), bad / "t.csv")
    with pytest.raises(DataError, match=r"r\.json: cannot write"):
        write_result(bad / "r.json", {"format": "sfdia-evaluation/1"})
    with pytest.raises(DataError, match="cannot write the model there"):
        save_model(load_model(d / "model"), bad / "m")


# --- an output never overwrites an input --------------------------------------------------------
def test_outputs_never_overwrite_inputs(d, tmp_path, capsys):
    scn = tmp_path / "s.toml"
    scn.write_text((d / "nominal.toml").read_text())
    before = scn.read_text()
    fails(capsys, ["evaluate", "--model", d / "model", "--scenario", scn, "--json", scn],
          "would overwrite the input")
    assert scn.read_text() == before
    fails(capsys, ["evaluate", "--model", d / "model", "--scenario", scn, "--json",
                   d / "model" / "manifest.json"], "would overwrite the input")
    val = tmp_path / "val.csv"
    shutil.copy(d / "val.csv", val)
    fails(capsys, ["convert", val, "--config", d / "cfg.toml", "--out", val],
          "would overwrite the input")
    # a model directory is replaced whole: training data inside it would be lost
    model = tmp_path / "m"
    shutil.copytree(d / "model", model)
    shutil.copy(d / "train.parquet", model / "train.parquet")
    fails(capsys, ["train", model / "train.parquet", "--val", d / "val.csv", "--config",
                   d / "cfg.toml", "--out", model, *GRID], "would overwrite the input")
    assert (model / "train.parquet").is_file()
    cyc = tmp_path / "cycle.csv"
    cyc.write_text("time_s,speed_rpm,torque_nm\n0,800,100\n1,900,200\n2,900,200\n")
    fails(capsys, ["simulate", "--cycle", cyc, "--out", cyc], "would overwrite the input")


def test_convert_of_a_table_needs_no_j1939_spns(d, tmp_path, capsys):
    """A data file (already a table) converts with a configuration that has no SPNs; only a CAN
    log needs them."""
    out = tmp_path / "c.parquet"
    assert main(["convert", str(d / "val.csv"), "--config", str(d / "cfg.toml"), "--rate-hz", "5",
                 "--out", str(out), "-q"]) == 0
    assert len(read_table(out)) == 3000


# --- a damaged or hand-edited model directory ---------------------------------------------------
def _edit_manifest(fn):
    def edit(m: Path) -> None:
        doc = json.loads((m / "manifest.json").read_text())
        fn(doc)
        (m / "manifest.json").write_text(json.dumps(doc))
    return edit


def _edit_npz(fn):
    def edit(m: Path) -> None:
        a = dict(np.load(m / "networks.npz"))
        fn(a)
        np.savez(m / "networks.npz", **a)
    return edit


def _w_key(a: dict) -> str:
    return next(k for k in a if k.endswith(".w"))


MODEL_DAMAGE = {
    "manifest-binary": (lambda m: (m / "manifest.json").write_bytes(bytes(range(256)) * 4),
                        "manifest.json: not valid JSON"),
    "manifest-list": (lambda m: (m / "manifest.json").write_text("[1, 2]"),
                      "manifest.json: expected a JSON object"),
    "npz-truncated": (lambda m: (m / "networks.npz").write_bytes(
        (m / "networks.npz").read_bytes()[:3000]), "networks.npz: not a readable array file"),
    "npz-missing": (lambda m: (m / "networks.npz").unlink(), "networks.npz: missing"),
    "lo-short": (_edit_npz(lambda a: a.update(lo=a["lo"][:2])),
                 "array 'lo' has shape (2,), expected (7,)"),
    "weights-nan": (_edit_npz(lambda a: a.update({_w_key(a): a[_w_key(a)] * np.nan})),
                    "holds NaN or infinite values"),
    "span-zero": (_edit_npz(lambda a: a.update(span=a["span"] * 0)),
                  "array 'span' must be positive"),
    "weights-text": (_edit_npz(lambda a: a.update(lo=np.array(["a"] * len(a["lo"])))),
                     "array 'lo' holds"),
    "rate-zero": (_edit_manifest(lambda m: m.update(rate_hz=0)),
                  "rate_hz: expected a positive number"),
    "inputs-count": (_edit_manifest(lambda m: m["networks"][0].update(inputs=["LOAD", "SPEED"])),
                     "has shape"),
    "network-twice": (_edit_manifest(lambda m: m.update(networks=m["networks"] + m["networks"][:1])),
                      "given more than once"),
    "network-missing": (_edit_manifest(lambda m: m.update(networks=m["networks"][:3])),
                        "no estimator for approximation.PRES"),
    "feature-tau": (_edit_manifest(lambda m: m["features"].append({"source": "LOAD", "tau_s": -3})),
                    "features[0].tau_s: expected a positive number"),
    "feature-sensor": (_edit_manifest(lambda m: m["features"].append({"source": "NOPE",
                                                                      "tau_s": 3})),
                       "features[0]: source must be one of"),
    "validation-range": (_edit_manifest(lambda m: m.update(validation_range={"PRES": ["a", "b"]})),
                         "validation_range.PRES"),
    "threshold-zero": (_edit_manifest(lambda m: m["thresholds"]["T_fast"].update(PRES=0.0)),
                       "thresholds.T_fast.PRES: expected a positive number"),
    "settings": (_edit_manifest(lambda m: m["settings"].update(omega_slow=-1)),
                 "manifest.json: omega_slow"),
}


@pytest.mark.parametrize("case", sorted(MODEL_DAMAGE))
def test_damaged_model_is_one_error_naming_the_file(d, tmp_path, capsys, case):
    edit, needle = MODEL_DAMAGE[case]
    model = tmp_path / "m"
    shutil.copytree(d / "model", model)
    edit(model)
    out = tmp_path / "v.parquet"
    line = fails(capsys, ["validate", d / "test.parquet", "--model", model, "--out", out],
                 needle, outputs=[out])
    assert str(model) in line


def test_info_shows_a_damaged_model_and_warns(d, tmp_path, capsys):
    model = tmp_path / "m"
    shutil.copytree(d / "model", model)
    MODEL_DAMAGE["lo-short"][0](model)
    assert main(["info", str(model)]) == 0
    cap = capsys.readouterr()
    assert "this model cannot be used" in cap.err and "array 'lo'" in cap.err
    MODEL_DAMAGE["manifest-list"][0](model)
    fails(capsys, ["info", model], "expected a JSON object")


# --- train --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("extra", "needle"), [
    (["--rate-hz", "inf"], "--rate-hz inf: expected a rate in Hz in (0, 10000]"),
    (["--rate-hz", "1e6"], "--rate-hz 1e+06: expected a rate in Hz in (0, 10000]"),
    (["--jobs", "0"], "--jobs: expected a number of parallel fits >= 1"),
    (["--jobs", "-3"], "--jobs: expected a number of parallel fits >= 1"),
    (["--feature", "LOAD@lp30s", "--feature", "LOAD@lp30s"], "--feature LOAD@lp30s is given more"),
    (["--feature", "LOAD@lpinfs"], "time constant must be a finite number"),
    (["--feature", "@lp30s"], "expected SENSOR@lpTAUs"),
    (["--family", "cubic"], "--family: estimator family 'cubic'; allowed: emran, ridge, poly2"),
    (["--family", "poly2,poly2"], "--family: expected distinct family names"),
    (["--family", ","], "--family: expected distinct family names"),
    (["--set", "adaptation=fast"], "adaptation 'fast'; allowed: protected, seed"),
    (["--set", "track_bound=2"], "track_bound: expected a fraction of T_slow in [0, 1]"),
])
def test_train_options_out_of_range(d, tmp_path, capsys, extra, needle):
    out = tmp_path / "m"
    fails(capsys, ["train", d / "train.parquet", "--val", d / "val.csv", "--config",
                   d / "cfg.toml", "--out", out, *GRID, *extra], needle, outputs=[out])


def test_train_refuses_data_without_a_rate_and_a_foreign_out_folder(d, tmp_path, capsys):
    one = variant(d, "one_row", lambda t, c: t[:1] if not c.update(
        {k: v[:1] for k, v in c.items()}) else t)
    out = tmp_path / "m"
    fails(capsys, ["train", one, "--val", d / "val.csv", "--config", d / "cfg.toml", "--out", out,
                   *GRID], "one_row.csv: 1 sample(s): the sample rate cannot be inferred",
          outputs=[out])
    other = tmp_path / "stuff"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    fails(capsys, ["train", d / "train.parquet", "--val", d / "val.csv", "--config",
                   d / "cfg.toml", "--out", other, *GRID], "is not a model directory")
    assert (other / "keep.txt").read_text() == "mine"


def test_train_does_not_learn_out_of_range_values_and_says_so(d, tmp_path, capsys):
    """PRES = 1e300 in 100 samples: the scaling would squash every real value to 0 (a useless
    model, silently); those samples are left out, reported and counted in the manifest."""
    def huge(t, c):
        c["PRES"][300:400] = 1e300
        return t
    bad = variant(d, "huge", huge)
    out = tmp_path / "m"
    assert main(["train", str(bad), "--val", str(d / "val.csv"), "--config", str(d / "cfg.toml"),
                 "--out", str(out), *GRID]) == 0
    assert "value outside its sensor's range are not used (PRES 100)" in capsys.readouterr().out
    mf = json.loads((out / "manifest.json").read_text())
    assert mf["training"]["train_out_of_range"] == {"PRES": 100}
    assert mf["training"]["train_usable"] == 1500 - 100
    lo, span = mf["scaling"]["lo"][4], mf["scaling"]["span"][4]  # PRES
    assert 0.0 <= lo and lo + span <= 500.0  # inside the configured range [0, 500] kPa


# --- tune ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("extra", "needle"), [
    (["--fast-factor", "0"], "--fast-factor: expected a factor > 0"),
    (["--fast-factor", "-1"], "--fast-factor: expected a factor > 0"),
    (["--fast-factor", "nan"], "--fast-factor: expected a factor > 0"),
    (["--slow-factor", "PRES=-1"], "--slow-factor PRES: expected a factor > 0"),
    (["--slow-factor", "inf"], "--slow-factor: expected a factor > 0"),
    (["--slow-factor", "XX=1.2"], "--slow-factor: XX is not a monitored sensor"),
    (["--target-hours", "0"], "--target-hours: expected a positive number of hours"),
    (["--target-hours", "nan"], "--target-hours: expected a positive number of hours"),
    (["--method", "seed", "--target-hours", "5"], "the seed method has no extreme-value floor"),
    (["--method", "robust", "--schedule-bins", "inf"], "--schedule-bins 'inf': expected whole"),
    (["--regime", "LOAD@lp60s"], "--regime 'LOAD@lp60s': expected FEATURE=EDGE"),
    (["--regime", "LOAD@lp60s=warm"], "--regime 'LOAD@lp60s=warm': expected FEATURE=EDGE"),
    (["--regime", "PRES=100"], "regime variable 'PRES' reads PRES, a monitored sensor"),
    (["--method", "seed", "--regime", "LOAD=50"], "regime thresholds (regime) need the ours"),
    (["--regime-dwell", "60"], "--regime-dwell: needs --regime FEATURE=EDGE"),
    (["--regime", "LOAD=50", "--regime-dwell", "-5"], "--regime-dwell: expected a number of s"),
    (["--regime", "LOAD=50", "--regime-dwell", "nan"], "--regime-dwell: expected a number of s"),
    (["--jump", "PRES"], "--jump 'PRES': expected SENSOR=FILTER:SECONDS"),
    (["--jump", "PRES=medium:30"], "--jump 'PRES=medium:30': expected SENSOR=FILTER:SECONDS"),
    (["--jump", "PRES=fast:-3"], "--jump 'PRES=fast:-3': expected SENSOR=FILTER:SECONDS"),
    (["--jump", "PRES=fast:30", "--jump", "PRES=slow:30"], "--jump: PRES given twice"),
    (["--jump", "LOAD=fast:30"], "--jump: LOAD is not a monitored sensor"),
    (["--method", "seed", "--jump", "PRES=fast:30"], "--jump: the jump test is calibrated by"),
    (["--jump-factor", "2"], "--jump-factor: needs --jump"),
    (["--jump", "PRES=fast:30", "--jump-factor", "0"], "--jump-factor: expected a factor > 0"),
])
def test_tune_options_out_of_range_leave_the_model_alone(d, tmp_path, capsys, extra, needle):
    model = tmp_path / "m"
    shutil.copytree(d / "model", model)
    before = (model / "manifest.json").read_text()
    fails(capsys, ["tune", "--model", model, "--val", d / "val.csv", *extra], needle)
    assert (model / "manifest.json").read_text() == before


def test_tune_refuses_a_sensor_without_valid_validation_values(d, tmp_path, capsys):
    """PRES all missing: its residuals are held, the peaks would be 0 and so the thresholds (a
    model that then cannot be loaded). One error naming PRES instead."""
    def no_pres(t, c):
        c["PRES"][:] = np.nan
        return t
    val = variant(d, "no_pres", no_pres)
    model = tmp_path / "m"
    shutil.copytree(d / "model", model)
    before = (model / "manifest.json").read_text()
    for method in ("ours", "seed"):
        fails(capsys, ["tune", "--model", model, "--val", val, "--method", method],
              "validation data: PRES is missing or outside its range")
    assert (model / "manifest.json").read_text() == before


def test_tune_over_a_time_gap_carries_the_state(d, tmp_path):
    """Validation data with a 1e5 s hole: tuned (it was refused), and as the scheme steps by
    sample the thresholds equal those of the same data without the hole."""
    def gap(t, c):
        t[700:] += 1e5
        return t
    with_gap = variant(d, "gap", gap)
    plain = variant(d, "plain", None)
    th = []
    for val in (plain, with_gap):
        model = tmp_path / val.stem
        shutil.copytree(d / "model", model)
        assert main(["tune", "--model", str(model), "--val", str(val)]) == 0
        th.append(json.loads((model / "manifest.json").read_text())["thresholds"])
    for key in ("T_fast", "T_slow"):
        assert th[1][key] == pytest.approx(th[0][key], rel=1e-9)


# --- evaluate -----------------------------------------------------------------------------------
def test_evaluate_scenario_rates_and_too_short_data(d, tmp_path, capsys):
    out = tmp_path / "r.json"
    scn = tmp_path / "s.toml"
    scn.write_text(f'[data]\nfile = "{d / "test.parquet"}"\nrate_hz = 1e6\n')
    fails(capsys, ["evaluate", "--model", d / "model", "--scenario", scn, "--json", out],
          "data.rate_hz: expected a number of samples per second in (0, 10000]", outputs=[out])
    scn.write_text(f'[data]\nfile = "{d / "test.parquet"}"\nrate_hz = 1e-6\n')
    fails(capsys, ["evaluate", "--model", d / "model", "--scenario", scn, "--json", out],
          "1 sample(s) at the scheme's 1e-06 Hz; a run needs at least 2", outputs=[out])
    one = variant(d, "one", lambda t, c: t[:1] if not c.update(
        {k: v[:1] for k, v in c.items()}) else t)
    scn.write_text(f'[data]\nfile = "{one}"\n')
    fails(capsys, ["evaluate", "--model", d / "model", "--scenario", scn, "--json", out],
          "one.csv: 1 sample(s)", outputs=[out])


def test_validate_at_a_rate_too_low_for_the_log(d, tmp_path, capsys):
    out = tmp_path / "v.parquet"
    fails(capsys, ["validate", "--model", d / "model", d / "test.parquet", "--out", out,
                   "--rate-hz", "1e-4"], "1 sample(s) at 0.0001 Hz; at least 2 are needed",
          outputs=[out])


def test_evaluate_reports_what_the_reader_found(d, tmp_path, capsys):
    """A sensor missing throughout: the run is scored (the scheme accommodates it), and the
    result file and the summary say the data had no PRES values."""
    def no_pres(t, c):
        c["PRES"][:] = np.nan
        return t
    data = variant(d, "nopres", no_pres)
    scn = tmp_path / "s.toml"
    scn.write_text(f'[data]\nfile = "{data}"\n')
    out = tmp_path / "r.json"
    assert main(["evaluate", "--model", str(d / "model"), "--scenario", str(scn), "--json",
                 str(out)]) == 0
    r = json.loads(out.read_text())
    assert "missing in the recorded data (invalid to the scheme), samples of 1500: PRES 1500" in (
        r["notes"])
    assert [f["sensor"] for f in r["false_accommodations"]] == ["PRES"]
    assert "note: missing in the recorded data" in capsys.readouterr().out


def test_times_too_large_for_the_grid_are_refused(d, tmp_path, capsys):
    """Times near 1e15 s (microseconds read as seconds) cannot resolve a 0.2 s step in float64:
    resampling would put every sample up to one step off."""
    big = variant(d, "big", lambda t, c: t + 1e15)
    out = tmp_path / "m"
    fails(capsys, ["train", big, "--val", d / "val.csv", "--config", d / "cfg.toml", "--out",
                   out, "--rate-hz", "5", *GRID], "big.csv: time values reach 1e+15 s",
          outputs=[out])


# --- simulate -----------------------------------------------------------------------------------
def test_simulate_arguments(tmp_path, capsys):
    out = tmp_path / "s.csv"
    for cmd in (["simulate", "--out", str(out)], ["demo", "--quick", "--out", str(tmp_path)]):
        # a click usage error (usage line + error line), not a traceback deep in NumPy
        assert main([*cmd, "--seed", "-1"]) == 2
        cap = capsys.readouterr()
        assert "Invalid value for '--seed': -1 is not in the range x>=0" in cap.err
        assert "Traceback" not in cap.err + cap.out and not out.exists()
    fails(capsys, ["simulate", "--cycle", "training", "--duration-s", "1e9", "--out", out],
          "at most 10,000,000", outputs=[out])
    fails(capsys, ["simulate", "--duration-s", "20", "--fault", "BP:step:1e9:5", "--out", out],
          "--fault BP:step:1e9:5: start_s 1e+09 s is outside the run", outputs=[out])
    fails(capsys, ["simulate", "--duration-s", "20", "--fault", "BP:step:-10:5", "--out", out],
          "start_s -10 s is outside the run", outputs=[out])
    scn = tmp_path / "f.toml"
    scn.write_text('[[fault]]\nsensor = "XX"\nmode = "step"\nstart_s = 1.0\namplitude = 5.0\n')
    fails(capsys, ["simulate", "--duration-s", "20", "--fault", scn, "--out", out],
          f"{scn}: fault[0]: unknown sensor 'XX'", outputs=[out])


@pytest.mark.parametrize(("rows", "needle"), [
    ("0,-800,100\n10,900,100\n", "row 2, speed_rpm: -800 is outside the engine's speed range"),
    ("0,800,100\n10,1e5,100\n", "row 3, speed_rpm: 100000 is outside"),
    ("0,800,100\n10,,100\n", "row 3, speed_rpm: nan is outside"),
    ("0,800,inf\n10,900,100\n", "row 2, torque_nm: inf is not a torque"),
])
def test_simulate_cycle_file_outside_the_engine(tmp_path, capsys, rows, needle):
    cyc = tmp_path / "cycle.csv"
    cyc.write_text("time_s,speed_rpm,torque_nm\n" + rows)
    out = tmp_path / "s.csv"
    fails(capsys, ["simulate", "--cycle", cyc, "--out", out], needle, outputs=[out])


# --- configuration files ------------------------------------------------------------------------
def test_binary_configuration_file(d, tmp_path, capsys):
    cfg = tmp_path / "bin.toml"
    cfg.write_bytes(bytes(range(128, 256)))
    fails(capsys, ["info", cfg], "bin.toml: not a text (UTF-8) file")


def test_a_directory_as_configuration(d, tmp_path, capsys):
    out = tmp_path / "m"
    fails(capsys, ["train", d / "train.parquet", "--val", d / "val.csv", "--config", tmp_path,
                   "--out", out], "a directory, not a configuration file", outputs=[out])


@pytest.mark.parametrize("name", ["time_s", "PRES@lp30s"])
def test_a_sensor_named_like_the_time_column_or_a_history_input(d, tmp_path, capsys, name):
    cfg = tmp_path / "c.toml"
    cfg.write_text((d / "cfg.toml").read_text().replace('[sensors."PRES"]',
                                                          f'[sensors."{name}"]'))
    fails(capsys, ["info", cfg], "may not be called 'time_s' nor contain '@'")


def test_an_output_folder_that_cannot_be_created(d, tmp_path, capsys):
    """atomic_path: a folder where the output goes cannot be made (a file is in the way)."""
    from sfdia.errors import DataError
    from sfdia.io.atomic import write_text_atomic

    (tmp_path / "f").write_text("x")
    with pytest.raises(DataError, match="cannot write there"):
        write_text_atomic(tmp_path / "f" / "sub" / "o.txt", "y")


def test_real_can_log_with_a_configuration_without_spns(d, shared_data, tmp_path, capsys):
    out = tmp_path / "c.csv"
    fails(capsys, ["convert", shared_data / KENWORTH, "--config", d / "cfg.toml", "--out", out],
          "no sensor has a J1939 spn", outputs=[out])


def test_convert_reads_the_format_asked_for(shared_data, tmp_path, capsys):
    """--format picks the reader: a BLF under another suffix is read, and a candump text given as
    BLF is refused (it was read by suffix as candump and labelled BLF)."""
    import can

    log = shared_data / KENWORTH
    blf = tmp_path / "bus.dat"
    with can.BLFWriter(str(blf)) as w:
        for m in can.LogReader(str(log)):
            w.on_message_received(m)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["convert", str(blf), "--format", "blf", "--out", str(a), "-q"]) == 0
    assert main(["convert", str(log), "--out", str(b), "-q"]) == 0
    assert read_table(a).frame.equals(read_table(b).frame)
    out = tmp_path / "c.csv"
    fails(capsys, ["convert", log, "--format", "blf", "--out", out],
          "cannot open as a blf CAN log", outputs=[out])
