"""The research truck's capture end to end through the command line (docs/real-data.md, "A real
truck"): a configuration built from the log, trained on 0-15 s and 25-30 s, the held-back
15-25 s validated without an accommodation, and a step of 25 % of the validation range on boost
accommodated within 5 s. Skips without the shared data."""

from __future__ import annotations

import json

import pytest

from sfdia.cli import main
from sfdia.signals import load_config

LOG = "research_truck_drive_normal.log"


@pytest.fixture(scope="module")
def truck(shared_data, tmp_path_factory):
    log = shared_data / "j1939_truck" / LOG
    if not log.is_file():
        pytest.skip(f"{log} is absent from the shared data folder")
    d = tmp_path_factory.mktemp("truck")
    cfg = d / "truck.toml"
    assert main(["config", "--from-log", str(log), "--exclude", "EGR_T", "-o", str(cfg),
                 "-q"]) == 0
    for name, window in (("a", ["--end-s", "15"]), ("b", ["--start-s", "25"]),
                         ("held", ["--start-s", "15", "--end-s", "25"])):
        assert main(["convert", str(log), "--config", str(cfg), "-o", str(d / f"{name}.parquet"),
                     "-q", *window]) == 0
    assert main(["train", str(d / "a.parquet"), str(d / "b.parquet"), "--val",
                 str(d / "a.parquet"), "--config", str(cfg), "--out", str(d / "model"),
                 "--grid", "quick", "--family", "ridge", "--set", "warmup_s=2",
                 "--set", "persist_s=1", "--jobs", "2"]) == 0
    return d, cfg, log


def test_configuration_of_the_truck(truck):
    _, cfg, _ = truck
    c = load_config(cfg)
    # FP, OT, AT are not available on this truck, coolant is steady over the 30 s: the rule
    # monitors boost, oil pressure and the air mass flow
    assert c.monitored == ["OP", "BP", "MAF"]
    assert {"RPM", "TQ", "FUEL_RATE", "VTS"} <= set(c.trusted) and "EGR_T" not in c.trusted
    assert "CT" not in c.names and "FP" not in c.names


def test_held_back_stretch_has_no_accommodation(truck):
    d, _, _ = truck
    s = d / "held.json"
    assert main(["validate", "--model", str(d / "model"), str(d / "held.parquet"),
                 "-o", str(d / "held.validated.parquet"), "--summary", str(s), "-q"]) == 0
    f = json.loads(s.read_text())["files"][0]
    assert f["episodes"] == [] and not f["accommodated"]


def test_boost_step_is_accommodated_within_5_s(truck):
    d, _, _ = truck
    sc = d / "bp.toml"
    sc.write_text(f'[data]\nfile = "{d / "held.parquet"}"\nrate_hz = 10.0\n'
                  'accommodation = true\n\n[[fault]]\nsensor = "BP"\nmode = "step"\n'
                  'start_s = 19.0\namplitude_pct_range = 25\n')
    out = d / "bp.json"
    assert main(["evaluate", "--model", str(d / "model"), "--scenario", str(sc),
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    (fault,) = r["faults"]
    assert fault["accommodated_s"] is not None and fault["accommodated_s"] <= 5.0
    assert r["false_accommodations"] == []


def test_the_other_trucks_are_refused_with_the_next_step(truck, shared_data, capsys):
    d, _, _ = truck
    other = shared_data / "j1939_truck" / "navistar_maxxforce_candump.log"
    if not other.is_file():
        pytest.skip(f"{other} is absent")
    capsys.readouterr()
    assert main(["validate", "--model", str(d / "model"), str(other),
                 "-o", str(d / "nav.parquet")]) == 2
    err = capsys.readouterr().err
    assert "never have a valid value" in err and "sfdia config --from-log" in err
