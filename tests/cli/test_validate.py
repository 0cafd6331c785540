"""``sfdia validate`` end to end: logs in, validated tables, summaries, plots and fault codes out;
bad input gives one clear line and exit status 2, with nothing written."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.faults import Fault, inject
from sfdia.io.formats import read_table, write_table
from sfdia.io.table import Table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table

ONSET = 200.0


def rc_of(argv: list[str]) -> int:
    """The exit status the console script gives."""
    return main(argv)


@pytest.fixture(scope="module")
def wd(tmp_path_factory):
    d = tmp_path_factory.mktemp("validate")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(3600, 5.0, seed=21), d / "train.parquet")
    write_table(synthetic_table(900, 5.0, seed=22), d / "val.csv")
    assert main(["train", str(d / "train.parquet"), "--val", str(d / "val.csv"), "--config",
                 str(d / "cfg.toml"), "--out", str(d / "model"), "--grid", "quick",
                 "--feature", "LOAD@lp60s"]) == 0
    assert main(["tune", "--model", str(d / "model"), "--val", str(d / "val.csv"),
                 "--slow-factor", "1.5"]) == 0
    nominal = synthetic_table(600, 5.0, seed=23)
    write_table(nominal, d / "nominal.parquet")
    names = synthetic_config().names
    S = inject(nominal.t, nominal.array(names), names,
               [Fault("FUELP", "step", ONSET, amplitude=250.0)])
    write_table(Table.from_arrays(nominal.t, dict(zip(names, S.T, strict=True)),
                                  dict(nominal.units)), d / "step.csv")
    return d


def test_one_log_to_one_table_and_a_json_summary(wd, tmp_path, capsys):
    out, summ = tmp_path / "step.validated.csv", tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(wd / "model"), str(wd / "step.csv"), "--out",
                  str(out), "--summary", str(summ)]) == 0
    printed = capsys.readouterr().out
    assert "accommodation episodes" in printed and "FUELP" in printed
    tab = read_table(out)
    assert tab.units["FUELP"] == "kPa" and tab.units["FUELP_accommodated"] == "-"
    acc = tab.array(["FUELP_accommodated"])[:, 0] == 1
    t0 = tab.t[np.flatnonzero(acc)[0]]
    assert ONSET <= t0 <= ONSET + 3.0
    V, A = tab.array(["FUELP"])[:, 0], tab.array(["FUELP_est"])[:, 0]
    np.testing.assert_array_equal(V[acc], A[acc])
    # provenance in the file's metadata
    prov = tab.meta["provenance"]
    assert prov["input"] == str(wd / "step.csv")
    assert prov["model"]["path"] == str(wd / "model") and prov["model"]["format"] == "sfdia-model/1"
    assert prov["model"]["thresholds_method"] == "ours" and len(prov["model"]["sha256"]) == 64
    doc = json.loads(summ.read_text())
    assert doc["format"] == "sfdia-validate/1" and doc["accommodated"]
    f = doc["files"][0]
    assert f["output"] == str(out) and f["episodes"][0]["sensor"] == "FUELP"
    assert f["episodes"][0]["start_s"] == pytest.approx(t0)


def test_several_logs_a_directory_a_csv_summary_and_plots(wd, tmp_path):
    out, plots = tmp_path / "out", tmp_path / "plots"
    assert rc_of(["validate", "--model", str(wd / "model"), str(wd / "nominal.parquet"),
                  str(wd / "step.csv"), "--out", str(out), "--summary", str(tmp_path / "s.csv"),
                  "--plots", str(plots), "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["nominal.validated.parquet",
                                                     "step.validated.parquet"]
    nom = read_table(out / "nominal.validated.parquet")
    raw = read_table(wd / "nominal.parquet")
    for n in synthetic_config().names:  # nominal: nothing accommodated, V = the raw values
        np.testing.assert_array_equal(nom.array([n])[:, 0], raw.array([n])[:, 0])
    assert not nom.array(["PRES_accommodated", "TEMP_accommodated",
                          "FUELP_accommodated"]).any()
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0].startswith("file,sensor,start_s,")
    side = json.loads((tmp_path / "s.csv.meta.json").read_text())
    assert side["format"] == "sfdia-validate/1" and len(side["files"]) == 2
    rows = lines[1:]
    assert rows and all(r.startswith(f"{wd / 'step.csv'},FUELP,") for r in rows)
    for stem in ("nominal", "step"):
        assert sorted(p.name for p in (plots / stem).iterdir()) == ["FUELP.png", "PRES.png",
                                                                   "TEMP.png"]


def test_csv_parquet_and_mf4_outputs_read_back_equal(wd, tmp_path):
    tabs = {}
    for ext in ("csv", "parquet", "mf4"):
        o = tmp_path / f"o.{ext}"
        assert rc_of(["validate", "--model", str(wd / "model"), str(wd / "step.csv"), "--out",
                      str(o), "-q"]) == 0
        tabs[ext] = read_table(o)
    a = tabs["parquet"]
    for ext in ("csv", "mf4"):
        b = tabs[ext]
        assert b.frame.columns == a.frame.columns
        np.testing.assert_array_equal(b.array(b.channels), a.array(a.channels))
        np.testing.assert_array_equal(b.t, a.t)
        assert b.units == a.units
        assert b.meta["provenance"]["settings"] == a.meta["provenance"]["settings"]
    assert tabs["csv"].notes == a.notes


def test_fail_on_accommodation(wd, tmp_path):
    args = ["validate", "--model", str(wd / "model"), "--fail-on-accommodation", "-q"]
    assert rc_of([*args, str(wd / "nominal.parquet"), "--out", str(tmp_path / "n.parquet")]) == 0
    assert rc_of([*args, str(wd / "step.csv"), "--out", str(tmp_path / "s.parquet")]) == 1
    assert (tmp_path / "s.parquet").is_file()  # the table is written all the same


@pytest.fixture(scope="module")
def bad_inputs(wd):
    d = wd / "bad"
    d.mkdir()
    (d / "sheet.xlsx").write_bytes(b"PK\x03\x04")
    (d / "bus.log").write_text("(1700000000.000000) can0 18F00400#FFFFFF8C0FFFFFFF\n")
    nominal = read_table(wd / "nominal.parquet")
    write_table(Table(nominal.frame.drop(["PRES", "LOAD"]), dict(nominal.units)), d / "less.csv")
    shutil.copytree(wd / "model", d / "untuned")
    mf = json.loads((d / "untuned" / "manifest.json").read_text())
    mf["thresholds"] = None
    (d / "untuned" / "manifest.json").write_text(json.dumps(mf))
    (d / "other").mkdir()
    shutil.copy(wd / "step.csv", d / "other" / "step.csv")
    return d


@pytest.mark.parametrize(("args", "match"), [
    (["{w}/absent.csv"], "absent.csv: no such file"),
    (["{b}/sheet.xlsx"], "sheet.xlsx: unsupported file type '.xlsx'; supported: .csv"),
    (["{b}/less.csv"], "lacks sensor(s) the model needs: LOAD (trusted), PRES (monitored)"),
    (["{w}/step.csv", "--model", "{b}/untuned"], "the model has no thresholds yet"),
    (["{w}/step.csv", "--model", "{w}"], "not a model directory"),
    (["{w}/step.csv", "--config", "nosuch"], "no built-in configuration of that name"),
    (["{w}/step.csv", "--config", "hdde9"], "the model was trained on LOAD"),
    (["{w}/step.csv", "{b}/other/step.csv"], "would both be written to"),
    (["{w}/step.csv", "--summary", "{t}/s.txt"], "allowed: .json, .csv"),
    (["{w}/step.csv", "--rate-hz", "-1"], "--rate-hz: expected a rate in Hz in (0, 10000], got -1.0"),
    (["{b}/bus.log"], "has no J1939 SPNs to decode it with"),
    (["{w}/step.csv", "--format", "csv", "--out", "{t}/o.parquet"], "but --format is csv"),
    (["{w}/step.csv", "--source-address", "0x1ff"], "--source-address: expected 0..253"),
])
def test_bad_input_gives_one_line_and_writes_nothing(wd, bad_inputs, tmp_path, capsys, args,
                                                     match):
    fill = {"w": wd, "b": bad_inputs, "t": tmp_path}
    argv = ["validate", "--model", str(wd / "model"), "--out", str(tmp_path / "out")]
    argv += [a.format(**fill) for a in args]
    capsys.readouterr()
    assert rc_of(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_output_may_not_overwrite_an_input(wd, tmp_path, capsys):
    log = tmp_path / "step.csv"
    shutil.copy(wd / "step.csv", log)
    before = log.read_bytes()
    assert rc_of(["validate", "--model", str(wd / "model"), str(log), "--out", str(log)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    # into a directory: x.parquet's table would replace the input x.validated.parquet
    d = tmp_path / "d"
    d.mkdir()
    for name in ("x.parquet", "x.validated.parquet"):
        shutil.copy(wd / "nominal.parquet", d / name)
    kept = (d / "x.validated.parquet").read_bytes()
    assert rc_of(["validate", "--model", str(wd / "model"), str(d / "x.parquet"),
                  str(d / "x.validated.parquet"), "--out", str(d)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert (d / "x.validated.parquet").read_bytes() == kept
    assert sorted(p.name for p in d.iterdir()) == ["x.parquet", "x.validated.parquet"]
    assert log.read_bytes() == before


# --- a raw CAN capture of the built-in engine, validated in one step ------------------------------
class _LogBus:
    """A stand-in bus: every frame sent goes to a python-can log writer."""

    def __init__(self, writer) -> None:
        self.writer = writer

    def send(self, msg, timeout=None) -> None:
        self.writer.on_message_received(msg)

    def recv(self, timeout=None):
        return None


@pytest.fixture(scope="module")
def hd_model_dir(tmp_path_factory, small_hdde9_model):
    from sfdia.training import save_model

    return save_model(small_hdde9_model, tmp_path_factory.mktemp("hd") / "model")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".mf4"])
def test_can_capture_with_a_boost_failure_gives_spn_102(hd_model_dir, tmp_path, suffix):
    import can

    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    log = tmp_path / f"truck{suffix}"
    with can.Logger(str(log)) as writer:
        sim = EngineSimulator("whtc", rate_hz=5.0, seed=3, ambient_kpa=101.3, duration_s=300)
        EngineBus(sim, _LogBus(writer), faults=[Fault("BP", "step", ONSET, amplitude=77.0)],
                  speed=None, t0=1_700_000_000.0).run()
    summ = tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(hd_model_dir), str(log), "--out",
                  str(tmp_path / "truck.parquet"), "--summary", str(summ), "-q"]) == 0
    f = json.loads(summ.read_text())["files"][0]
    assert any("zero-order hold" in n for n in f["notes"])
    # the scheme starts once every sensor has sent a value (IC1 comes after EEC1), as live
    assert any("before every sensor on the bus had sent a value" in n for n in f["notes"])
    assert 0 < f["start_s"] < 1.0
    bp = [e for e in f["episodes"] if e["sensor"] == "BP"]
    assert len(bp) == 1 and ONSET <= bp[0]["start_s"] <= ONSET + 3.0
    assert bp[0]["spn"] == 102 and bp[0]["fmi"] in (15, 16)  # offset high
    tab = read_table(tmp_path / "truck.parquet")
    assert {"BP_fmi", "CT_fmi", "FP_fmi"} <= set(tab.channels)
    assert tab.meta["input_meta"]["format"] == {".log": "candump-log"}.get(suffix, suffix[1:])
    if suffix == ".log":  # the engine sends from source address 0: choosing another is refused
        assert rc_of(["validate", "--model", str(hd_model_dir), str(log), "--out",
                      str(tmp_path / "t7.parquet"), "--source-address", "7", "-q"]) == 2
        assert not (tmp_path / "t7.parquet").exists()
        assert rc_of(["validate", "--model", str(hd_model_dir), str(log), "--out",
                      str(tmp_path / "t0.parquet"), "--source-address", "0", "-q"]) == 0


@pytest.mark.parametrize("how, fmi, nature", [
    ("error", 19, "error / not-available values received"),  # BP sent as the error indicator
    ("stopped", 9, "message timed out"),  # IC1 (BP, BT) no longer sent
])
def test_can_capture_with_a_missing_boost_gives_the_live_fmi(hd_model_dir, tmp_path, how, fmi,
                                                             nature):
    """A missing reading in a CAN log keeps its reason, so the episode's DTC is the one the live
    DM1 sends (FMI 19 for error values, 9 for a message that stopped), not FMI 2."""
    import can

    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    log = tmp_path / f"{how}.log"
    faults = [Fault("BP", "dropout", ONSET, end_s=ONSET + 20.0)] if how == "error" else []
    silence = [("IC1", ONSET, ONSET + 20.0)] if how == "stopped" else []
    with can.Logger(str(log)) as writer:
        sim = EngineSimulator("whtc", rate_hz=5.0, seed=3, ambient_kpa=101.3, duration_s=260)
        EngineBus(sim, _LogBus(writer), faults=faults, silence=silence, speed=None,
                  t0=1_700_000_000.0).run()
    summ = tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(hd_model_dir), str(log), "--out",
                  str(tmp_path / "o.parquet"), "--summary", str(summ), "-q"]) == 0
    f = json.loads(summ.read_text())["files"][0]
    bp = [e for e in f["episodes"] if e["sensor"] == "BP"]
    assert bp and ONSET <= bp[0]["start_s"] <= ONSET + 2.0  # 3 periods of IC1 at most (1.5 s)
    assert (bp[0]["spn"], bp[0]["fmi"], bp[0]["fmi_nature"]) == (102, fmi, nature)
    assert bp[0]["invalid_samples"] > 0


def test_real_truck_capture_lacks_trusted_sensors(hd_model_dir, shared_data, tmp_path, capsys):
    log = shared_data / "j1939_truck" / "research_truck_drive_normal.log"
    if not log.is_file():
        pytest.skip(f"{log} is absent")
    out = tmp_path / "o.parquet"
    assert rc_of(["validate", "--model", str(hd_model_dir), str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    # AT and OT are "not available" on that truck: the estimates cannot be built without them
    assert "trusted sensor(s) AT, OT never have a valid value" in err
    # and the next step: a configuration of what this truck sends
    assert f"sfdia config --from-log {log} -o CONFIG.toml" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


# --- a real OBD-II trip with a small model trained here -------------------------------------------
def test_real_obd_trip(shared_data, tmp_path):
    obd = shared_data / "obd_toyota_etios"
    if not (obd / "idle6.csv").is_file():
        pytest.skip("the Etios trips are absent from the shared data folder")
    model = tmp_path / "model"
    assert main(["train", str(obd / "drive7.csv"), "--val", str(obd / "drive5.csv"),
                 "--config", "obd_toyota_etios", "--out", str(model), "--rate-hz", "1",
                 "--E1", "0.3", "--E2", "0.5", "--lambda", "0.8", "--no-feature-search",
                 "--hygiene", "--jobs", "2", "--set", "persist_s=8"]) == 0
    summ = tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(model), str(obd / "idle6.csv"), "--out",
                  str(tmp_path / "idle6.csv"), "--summary", str(summ), "--hygiene", "-q"]) == 0
    f = json.loads(summ.read_text())["files"][0]
    assert f["samples"] == 1070 and f["rate_hz"] == 1.0
    # the reader's repairs are carried into the output
    assert any("ENGINE_RUN_TINE" in n for n in f["notes"])
    assert f["hygiene"]["samples"] == 1070 and f["hygiene"]["usable_samples"] < 1070
    tab = read_table(tmp_path / "idle6.csv")
    assert len(tab) == 1070 and tab.units["COOLANT_TEMPERATURE"] == "degC"
    assert any("ENGINE_RUN_TINE" in n for n in tab.notes)
    acc = tab.array(["INTAKE_MANIFOLD_PRESSURE_accommodated"])[:, 0] == 1
    V, S = (tab.array([c])[:, 0] for c in ("INTAKE_MANIFOLD_PRESSURE",
                                           "INTAKE_MANIFOLD_PRESSURE_meas"))
    np.testing.assert_array_equal(V[~acc], S[~acc])


def test_the_console_script_passes_a_command_exit_status_on(monkeypatch):
    """A command that ends with click's Exit(1) (demo checks failed, run's scheme failed,
    validate --fail-on-accommodation) gives status 1, not 0."""
    import click

    from sfdia import cli as cli_mod

    @click.command("failing")
    def failing() -> None:
        raise click.exceptions.Exit(1)

    monkeypatch.setitem(cli_mod.COMMANDS, "failing", ("sfdia.cli.validate", "test"))
    monkeypatch.setattr(cli_mod.LazyGroup, "get_command",
                        lambda self, ctx, name: failing if name == "failing" else None)
    assert main(["failing"]) == 1


def test_keep_going_validates_the_others_and_reports_the_failed_log(wd, bad_inputs, tmp_path,
                                                                     capsys):
    out = tmp_path / "v"
    logs = [str(wd / "step.csv"), str(bad_inputs / "less.csv")]
    # without --keep-going: one clear error, nothing is left half-done for the bad log
    assert rc_of(["validate", "--model", str(wd / "model"), *logs, "--out", str(out), "-q"]) == 2
    assert "lacks sensor(s) the model needs" in capsys.readouterr().err
    assert not (out / "less.validated.parquet").exists()
    summ = tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(wd / "model"), *logs, "--out", str(out),
                  "--summary", str(summ), "--keep-going", "-q"]) == 2
    err = capsys.readouterr().err
    assert "less.csv: skipped: " in err
    doc = json.loads(summ.read_text())
    assert [f["file"] for f in doc["files"]] == [logs[0]]
    assert doc["failed"][0]["file"] == logs[1] and "lacks sensor" in doc["failed"][0]["error"]
    assert (out / "step.validated.parquet").exists()
    assert not (out / "less.validated.parquet").exists()
    csv_summ = tmp_path / "s.csv"
    assert rc_of(["validate", "--model", str(wd / "model"), *logs, "--out", str(out),
                  "--summary", str(csv_summ), "--keep-going", "-q"]) == 2
    side = json.loads((tmp_path / "s.csv.meta.json").read_text())  # the CSV's sidecar
    assert side["failed"][0]["file"] == logs[1] and "lacks sensor" in side["failed"][0]["error"]


def test_commissioning_per_log(wd, tmp_path, capsys):
    summ = tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(wd / "model"), str(wd / "step.csv"), "--out",
                  str(tmp_path / "o.parquet"), "--summary", str(summ),
                  "--commission-s", "60"]) == 0
    assert "commissioning (60 s after the warm-up, applied): " in capsys.readouterr().out
    f = json.loads(summ.read_text())["files"][0]
    com = f["commissioning"]
    assert com["applied"] and com["commission_s"] == 60.0
    assert all(v["samples"] > 0 for v in com["sensors"].values())
    # the failure after the stretch is still accommodated, from within a few seconds of onset
    ep = [e for e in f["episodes"] if e["start_s"] >= ONSET]
    assert ep and ep[0]["start_s"] <= ONSET + 5.0
    assert "commission_s" in json.dumps(json.loads(summ.read_text())["provenance"]["settings"])
    assert rc_of(["validate", "--model", str(wd / "model"), str(wd / "step.csv"), "--out",
                  str(tmp_path / "o2.parquet"), "--commission-s", "-1"]) == 2
    assert "commission_s: expected" in capsys.readouterr().err
    assert not (tmp_path / "o2.parquet").exists()


def test_hand_backs_are_printed_counted_and_in_the_summary(wd, tmp_path, capsys):
    """FUELP stepped at ONSET; from 400 s SPEED far above its training range: the console
    lists FUELP's hand-back with its times and samples, the last line counts it, the JSON
    summary holds the same numbers as the table's FUELP_handed_back column."""
    step = read_table(wd / "step.csv")
    names = synthetic_config().names
    S = step.array(names).copy()
    S[step.t >= 400.0, names.index("SPEED")] = 2900.0
    log = tmp_path / "ood.csv"
    write_table(Table.from_arrays(step.t, dict(zip(names, S.T, strict=True)),
                                  dict(step.units)), log)
    out, summ = tmp_path / "ood.validated.parquet", tmp_path / "s.json"
    assert rc_of(["validate", "--model", str(wd / "model"), str(log), "--out", str(out),
                  "--summary", str(summ)]) == 0
    printed = capsys.readouterr().out
    f = json.loads(summ.read_text())["files"][0]
    hb = f["hand_backs"]
    flag = read_table(out).array(["FUELP_handed_back"])[:, 0]
    assert hb["count"] >= 1 and hb["per_sensor"]["FUELP"]["samples"] == int(flag.sum()) > 0
    first = hb["list"][0]
    assert (f"handed back to the EMS outside the training domain: {hb['count']} stretch(es), "
            f"{hb['samples']} sample(s)") in printed
    assert f"FUELP: {first['t_start_s']:.1f}–{first['t_end_s']:.1f} s, {first['samples']} samples" \
        in printed
    assert f"{hb['count']} hand-back(s) outside the training domain" in printed
