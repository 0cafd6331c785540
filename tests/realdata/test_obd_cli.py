"""The Etios OBD-II logs end to end through the command line (docs/real-data.md), on a few small
trips: train (history inputs, own history, hygiene), tune (robust), evaluate nominal and faulted
scenarios; plus the robust calibration's building blocks on real data. Skips without the data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sfdia.cli import main

TRAIN = ("drive7", "ufpe3")
TUNE = ("drive5",)
TEST = "idle6"
FEATURES = ("THROTTLE@lp2s", "THROTTLE@lp4s", "ENGINE_RPM@lp4s", "COOLANT_TEMPERATURE@lp30s",
            "COOLANT_TEMPERATURE@lp300s", "INTAKE_AIR_TEMP@lp30s", "INTAKE_AIR_TEMP@lp300s")


@pytest.fixture(scope="module")
def obd(shared_data):
    d = shared_data / "obd_toyota_etios"
    if not (d / f"{TEST}.csv").is_file():
        pytest.skip("the Etios trips are absent from the shared data folder")
    return d


@pytest.fixture(scope="module")
def model_dir(obd, tmp_path_factory):
    out = tmp_path_factory.mktemp("obd") / "model"
    args = ["train", *(str(obd / f"{n}.csv") for n in TRAIN)]
    for n in TUNE:
        args += ["--val", str(obd / f"{n}.csv")]
    for f in FEATURES:
        args += ["--feature", f]
    args += ["--config", "obd_toyota_etios", "--out", str(out), "--rate-hz", "1",
             "--E1", "0.3,10", "--E2", "0.5", "--lambda", "0.8", "--no-feature-search",
             "--own-history", "residual", "--hygiene", "--no-tune", "--jobs", "2",
             "--set", "omega_slow=1.0", "--set", "persist_s=8", "--set", "release_on=slow",
             "--set", "domain_margin=0.05", "--set", "domain_handback=false",
             "--set", "persist_s@COOLANT_TEMPERATURE=2",
             "--set", "activity_gain@INTAKE_MANIFOLD_PRESSURE=1"]
    assert main(args) == 0
    assert main(["tune", "--model", str(out), "--val", str(obd / f"{TUNE[0]}.csv"),
                 "--method", "robust", "--target-hours", "10",
                 "--schedule-bins", "INTAKE_MANIFOLD_PRESSURE=4"]) == 0
    return out


def scenario(tmp_path, obd, faults: str = "", trip: str = TEST) -> str:
    p = tmp_path / "s.toml"
    p.write_text(f'[data]\nfile = "{obd / (trip + ".csv")}"\nrate_hz = 1.0\n' + faults)
    return str(p)


def test_model_records_history_hygiene_and_robust_thresholds(model_dir):
    mf = json.loads((model_dir / "manifest.json").read_text())
    assert mf["thresholds"]["method"] == "robust"
    assert mf["settings"]["persist_s"] == 8 and mf["settings"]["domain_margin"] == 0.05
    assert mf["settings"]["sensors"] == {"COOLANT_TEMPERATURE": {"persist_s": 2.0},
                                         "INTAKE_MANIFOLD_PRESSURE": {"activity_gain": 1.0}}
    assert mf["training"]["own_history"] == "residual"
    # hygiene: engine-off and engine-start rows are not trained on
    assert mf["training"]["train_usable"] < mf["training"]["train_samples"]
    nets = {(n["bank"], n["sensor"]): n["inputs"] for n in mf["networks"]}
    assert "COOLANT_TEMPERATURE@lp30s" in nets[("residual", "COOLANT_TEMPERATURE")]
    assert "COOLANT_TEMPERATURE@lp30s" not in nets[("approximation", "COOLANT_TEMPERATURE")]
    assert "COOLANT_TEMPERATURE" not in nets[("residual", "COOLANT_TEMPERATURE")]
    rows = {r["sensor"]: r for r in mf["thresholds"]["details"]["rows"]}
    # whole-degree OBD temperatures: never a threshold below two quantisation steps
    assert rows["INTAKE_AIR_TEMP"]["resolution"] == 1.0
    assert mf["thresholds"]["T_slow"]["INTAKE_AIR_TEMP"] >= 2.0
    # MAP's T_slow per activity bin: 4 bins, non-decreasing, its T_slow the calm bin's
    sched = mf["thresholds"]["T_slow_schedule"]
    assert set(sched) == {"INTAKE_MANIFOLD_PRESSURE"}
    e, v = sched["INTAKE_MANIFOLD_PRESSURE"]["act_edges"], sched["INTAKE_MANIFOLD_PRESSURE"]["T_slow"]
    assert len(e) == 3 and len(v) == 4 and np.all(np.diff(e) > 0) and np.all(np.diff(v) >= 0)
    assert v[0] == mf["thresholds"]["T_slow"]["INTAKE_MANIFOLD_PRESSURE"]


def test_coolant_step_is_accommodated_within_ten_rows(model_dir, obd, tmp_path):
    # live14: a trip on which this small model (2 training trips) has no false accommodation at
    # all; on idle6 its coolant is falsely accommodated from row 32 on, so a step there would be
    # "caught" at once by an episode that was already open
    s = scenario(tmp_path, obd, '[[fault]]\nsensor = "COOLANT_TEMPERATURE"\nmode = "step"\n'
                 'start_s = 150.0\namplitude_pct_range = 25.0\n', trip="live14")
    out = tmp_path / "r.json"
    assert main(["evaluate", "--model", str(model_dir), "--scenario", s, "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    f = r["faults"][0]
    assert not f["pre_accommodated"] and r["false_accommodations"] == []
    # 2 rows of CT persistence (per-sensor setting; MAP keeps 8)
    assert f["accommodated_s"] is not None and 1.0 <= f["accommodated_s"] <= 3.0
    assert f["learning_stopped_s"] <= f["accommodated_s"]
    assert f["latched_s"] is not None  # the held history keeps the residual: it latches


def test_map_step_is_accommodated_within_ten_rows(model_dir, obd, tmp_path):
    s = scenario(tmp_path, obd, '[[fault]]\nsensor = "INTAKE_MANIFOLD_PRESSURE"\nmode = "step"\n'
                 'start_s = 150.0\namplitude_pct_range = 50.0\n')
    out = tmp_path / "r.json"
    assert main(["evaluate", "--model", str(model_dir), "--scenario", s, "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    f = r["faults"][0]
    # 8 rows of persistence: accommodated 8-10 rows after the onset, never before it
    assert f["accommodated_s"] is not None and 7.0 <= f["accommodated_s"] <= 10.0
    # (this small model, 2 training trips, is not free of false accommodations of the
    # temperatures before the onset; MAP has none)
    assert all(d["sensor"] != "INTAKE_MANIFOLD_PRESSURE" for d in r["false_accommodations"])


def test_nominal_trip_and_cli_errors(model_dir, obd, tmp_path, capsys):
    out = tmp_path / "n.json"
    assert main(["evaluate", "--model", str(model_dir), "--scenario", scenario(tmp_path, obd),
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["samples"] == 1070 and r["rate_hz"] == 1.0
    # bad input: one clear line, exit 2
    capsys.readouterr()
    rc = main(["train", str(obd / "drive7.csv"), "--val", str(obd / "drive5.csv"), "--config",
               "obd_toyota_etios", "--out", str(tmp_path / "m"), "--set", "omega_slwo=1"])
    assert rc == 2
    err = capsys.readouterr()
    assert "omega_slwo" in err.err + err.out
    rc = main(["train", str(obd / "drive7.csv"), "--val", str(obd / "drive5.csv"), "--config",
               "obd_toyota_etios", "--out", str(tmp_path / "m"), "--set", "persist_s@RPM=2"])
    assert rc == 2
    err = capsys.readouterr()
    assert "sensors.RPM: not a monitored sensor" in err.err + err.out
    for bad, msg in (("INTAKE_MANIFOLD_PRESSURE=2.5", "whole numbers of bins"),
                     ("RPM=4", "schedule bins for RPM: not a monitored sensor")):
        rc = main(["tune", "--model", str(model_dir), "--val", str(obd / "drive5.csv"),
                   "--method", "robust", "--schedule-bins", bad])
        assert rc == 2
        err = capsys.readouterr()
        assert msg in err.err + err.out
    rc = main(["tune", "--model", str(model_dir), "--val", str(obd / "drive5.csv"),
               "--schedule-bins", "4"])  # the default method, ours: no schedule
    assert rc == 2
    assert "need the robust tuning method" in "".join(capsys.readouterr())


def test_hygiene_mask_and_robust_building_blocks_on_real_trips(obd):
    from sfdia.io.load import load_many
    from sfdia.signals import load_config
    from sfdia.training.robust import hygiene_mask, persistent_level, recording_ranges, resolution

    cfg = load_config("obd_toyota_etios")
    paths = [obd / f"{n}.csv" for n in TRAIN]
    tab = load_many(paths, cfg, 1.0)
    mask = hygiene_mask(paths, cfg, 1.0)
    assert mask.shape == (len(tab),)
    parts = recording_ranges(tab)
    assert len(parts) == 2 and parts[0][0] == 0 and parts[1][1] == len(tab)
    assert not mask[parts[0][1]]  # the sample joining two trips is never usable
    # each trip starts with the engine off: those rows are excluded
    rpm = tab.array(["ENGINE_RPM"])[:, 0]
    assert not mask[(rpm == 0)].any()
    assert resolution(tab.array(["COOLANT_TEMPERATURE"])[:, 0]) == 1.0
    x = np.array([0.0, 5.0, 6.0, 1.0, 7.0, 8.0, 9.0])
    # the level held for 3 samples: the running minimum over the last 3
    np.testing.assert_array_equal(persistent_level(x, 3), [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 7.0])
