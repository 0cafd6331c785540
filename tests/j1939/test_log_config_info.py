"""``sfdia config --from-log``, ``sfdia info LOG`` and ``sfdia convert --all-spns`` on a small
synthetic truck bus with known content (every format sfdia reads), and the summary's numbers
computed by hand."""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest

from sfdia.cli import main
from sfdia.errors import ConfigError
from sfdia.io.canlog import frame_bits, read_can_log
from sfdia.j1939.codec import default_codec
from sfdia.j1939.logconfig import choose, config_from_log, survey
from sfdia.j1939.loginfo import summarise_frames
from sfdia.signals import load_config

T0 = 1_700_000_000.0
DURATION = 20.0
CODEC = default_codec()
NA8 = b"\xff" * 8

# (pgn, period s, sa, {spn: value(t)}) — what the synthetic engine sends
SENDS = [
    (61444, 0.05, 0, {190: lambda t: 1200.0 + 30.0 * t, 513: lambda t: 20.0 + t}),  # EEC1
    (65270, 0.5, 0, {102: lambda t: 40.0 + 2.0 * math.floor(t), 105: lambda t: 50.0}),  # IC1
    (65262, 1.0, 0, {110: lambda t: 90.0}),  # ET1: coolant steady, oil temperature n/a
    (65263, 0.5, 0, {100: lambda t: 200.0 + 8.0 * t}),  # EFL/P1: fuel pressure n/a
    (65269, 1.0, 0, {108: lambda t: 98.0}),  # AMB: barometric pressure
    (65266, 0.1, 0, {183: lambda t: 5.0 + 0.5 * t}),  # LFE from the engine
    (65266, 0.1, 49, {}),  # LFE repeated by the cab controller, every field n/a
    (65271, 1.0, 0, {168: lambda t: 14.0}),  # VEP1 from the engine ...
    (65271, 1.0, 49, {168: lambda t: 14.1}),  # ... and from the cab: two senders with values
    (65253, 5.0, 0, {247: lambda t: 1000.0 + t / 3600.0}),  # HOURS: a counter
]


def messages():
    out = []
    for k, (pgn, period, sa, fns) in enumerate(SENDS):
        n = 0
        while n * period < DURATION:
            t = n * period + 0.0007 * k
            cid, data = CODEC.encode(pgn, {s: f(t) for s, f in fns.items()}, sa=sa)
            out.append(can.Message(timestamp=T0 + t, arbitration_id=cid, is_extended_id=True,
                                   data=data, channel="can0"))
            n += 1
    out.append(can.Message(timestamp=T0 + 1.0, arbitration_id=0x123, is_extended_id=False,
                           data=b"\x01\x02", channel="can0"))  # a standard frame: not J1939
    out.sort(key=lambda m: m.timestamp)
    return out


@pytest.fixture(scope="module")
def msgs():
    return messages()


@pytest.fixture(scope="module")
def log(tmp_path_factory, msgs):
    p = tmp_path_factory.mktemp("truck") / "truck.log"
    with can.Logger(str(p)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    return p


def test_frame_bits_by_hand():
    # extended 8 bytes: 1 + 29 + 3 (SRR, IDE, RTR) + 2 + 4 + 64 + 16 + 2 + 7 + 3 = 131
    base, worst = frame_bits(np.array([True, False]), np.array([8, 0], np.uint8))
    assert base.tolist() == [131, 47]
    # stuffing over SOF..CRC: 118 bits -> at most 29 stuff bits; standard, no data: 34 -> 8
    assert worst.tolist() == [131 + 29, 47 + 8]


def test_summary_of_a_known_bus(log, msgs):
    fr = read_can_log(log)
    s = summarise_frames(fr, bitrate=250_000)
    assert s["frames"] == len(msgs) and s["timestamps"] == "absolute"
    assert s["start"].startswith("2023-11-14T22:13:20")
    dur = msgs[-1].timestamp - msgs[0].timestamp
    assert s["duration_s"] == pytest.approx(dur, abs=1e-6)
    bits = 131 * (len(msgs) - 1) + (47 + 16)  # every J1939 frame has 8 bytes; one std 2-byte
    assert s["bus_load"]["mean_pct"] == pytest.approx(100 * bits / (dur * 250_000), rel=1e-9)
    g = {(x["pgn"], x["sa"]): x for x in s["groups"]}
    assert g[(61444, 0)]["frames"] == 400 and g[(61444, 0)]["rate_hz"] == pytest.approx(20.0)
    assert g[(61444, 0)]["acronym"] == "EEC1" and g[(65266, 49)]["frames"] == 200
    assert g[(65253, 0)]["frames"] == 4 and g[(65253, 0)]["max_gap_s"] == pytest.approx(5.0)
    assert {a["sa"]: a["name"] for a in s["source_addresses"]} == {
        0: "Engine #1", 49: "Cab Controller - Primary"}
    p = {(r["spn"], r["sa"]): r for r in s["parameters"]}
    assert p[(190, 0)]["min"] == 1200.0 and p[(190, 0)]["valid_share"] == 1.0
    assert p[(175, 0)]["not_available"] == 20 and p[(175, 0)]["min"] is None  # oil temp n/a
    assert p[(183, 49)]["valid"] == 0 and p[(183, 0)]["valid"] == 200
    assert p[(168, 0)]["max"] == 14.0 and p[(168, 49)]["max"] == pytest.approx(14.1)
    e = s["errors"]
    assert e["standard_frames"] == 1 and e["garbage"] == 0 and e["out_of_order"] == 0
    assert e["groups_not_decoded"] == 0


def test_garbage_and_out_of_order_are_counted(tmp_path):
    p = tmp_path / "bad.log"
    p.write_text("(1.000000) can0 0CF00400#219B9BDD2F000F9B\n"
                 "(0.500000) can0 0CF00400#219B9BDD2F000F9B\n"  # earlier than the line before
                 "this is not a frame\n"
                 "(2.000000) can0 18FF0000#0102030405060708\n")  # a proprietary group
    s = summarise_frames(read_can_log(p))
    assert s["errors"]["garbage"] == 1 and s["errors"]["out_of_order"] == 1
    assert s["errors"]["garbage_examples"][0]["line"] == 3
    assert s["errors"]["frames_not_decoded"] == 1
    assert {g["pgn"]: g["name"] for g in s["groups"]}[65280] == "Proprietary B"


def test_config_rule_on_the_known_bus(log):
    cfg, cands = config_from_log(log)
    by = {c.name: c for c in cands}
    # monitored: boost and oil pressure (coolant is steady, fuel pressure not available)
    assert cfg.monitored == ["OP", "BP"]
    assert set(cfg.trusted) == {"RPM", "TQ", "FUEL_RATE"}
    assert by["CT"].why.startswith("steady") and by["FP"].why.startswith("never valid")
    assert by["BT"].why.startswith("steady") and by["OT"].why.startswith("never valid")
    assert "several senders" in by["BATT_V"].why and by["BATT_V"].senders == [0, 49]
    assert by["ENGINE_HOURS"].why == "a counter, not a sensor"
    assert by["FUEL_RATE"].sa == 0 and by["FUEL_RATE"].senders == [0]
    # units and ranges from the DBC; boost absolute (gauge range + the barometer's)
    assert cfg["BP"].unit == "kPa" and (cfg["BP"].lo, cfg["BP"].hi) == (0.0, 625.0)
    assert cfg["RPM"].spn == 190 and cfg["RPM"].hi == 8031.875
    assert cfg["FUEL_RATE"].unit == "L/h"


def test_config_overrides(log):
    cands = survey(read_can_log(log))
    choose(cands, monitor=["CT", "102"], trust=["EngineSpeed"], exclude=["TQ"])
    roles = {c.name: c.role for c in cands if c.role}
    assert roles == {"CT": "monitored", "BP": "monitored", "RPM": "trusted"}
    with pytest.raises(ConfigError, match="not a parameter with values"):
        choose(cands, monitor=["NOPE"])
    with pytest.raises(ConfigError, match=r"OT.*cannot be a sensor"):
        choose(cands, trust=["OT"])
    with pytest.raises(ConfigError, match="both monitor and trust") as got:
        choose(cands, monitor=["BP"], trust=["BP"])
    # the command line names its flags instead (sfdia.cli.common.FLAGS)
    from sfdia.cli.common import error_line

    assert error_line(got.value).startswith("named both --monitor and --trust: BP")


def test_config_cli_writes_a_configuration_the_other_commands_read(log, tmp_path, capsys):
    out = tmp_path / "truck.toml"
    assert main(["config", "--from-log", str(log), "-o", str(out), "--max-trusted", "2"]) == 0
    text = out.read_text()
    assert "#   CT" in text and "steady" in text  # the survey heads the file
    cfg = load_config(out)
    assert cfg.monitored == ["OP", "BP"] and cfg.trusted == ["TQ", "RPM"]
    # the configuration decodes the log it came from
    tab = tmp_path / "t.parquet"
    assert main(["convert", str(log), "--config", str(out), "--out", str(tab), "-q",
                 "--start-s", "5", "--end-s", "15"]) == 0
    from sfdia.io.formats import read_table

    t = read_table(tab)
    assert t.channels == ["TQ", "RPM", "OP", "BP"]
    assert t.t[0] == pytest.approx(5.0) and t.t[-1] == pytest.approx(14.9)
    rpm = t.frame["RPM"].to_numpy()
    assert np.nanmax(np.abs(rpm - (1200.0 + 30.0 * t.t))) <= 30.0 * 0.05 + 0.125
    # boost absolute: gauge 40 + 2·floor(t) plus the 98 kPa barometric pressure
    bp = t.frame["BP"].to_numpy()
    assert set(np.unique(bp[np.isfinite(bp)])) <= {138.0 + 2 * k for k in range(4, 16)}
    capsys.readouterr()
    assert main(["config", "--from-log", str(log), "--monitor", "NOPE"]) == 2
    assert "not a parameter with values in this log" in capsys.readouterr().err


def test_convert_all_spns(log, tmp_path):
    out = tmp_path / "all.parquet"
    assert main(["convert", str(log), "--all-spns", "--out", str(out), "-q"]) == 0
    from sfdia.io.formats import read_table

    t = read_table(out)
    # every parameter with a valid value from one sender; battery voltage has two
    assert set(t.channels) == {"RPM", "TQ", "BP", "BT", "CT", "OP", "BARO", "FUEL_RATE",
                               "ENGINE_HOURS"}
    assert t.units["FUEL_RATE"] == "L/h" and t.units["ENGINE_HOURS"] == "h"
    assert np.nanmax(t.frame["CT"].to_numpy()) == 90.0
    assert main(["convert", str(log), "--all-spns", "--config", "hdde9",
                 "--out", str(out)]) == 2


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".mf4"])
def test_info_json_of_every_format(tmp_path, msgs, suffix, capsys):
    p = tmp_path / f"bus{suffix}"
    with can.Logger(str(p)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    capsys.readouterr()
    assert main(["info", str(p), "--json", "--bitrate", "500"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == len(msgs) and s["bitrate"] == 500_000
    g = {(x["pgn"], x["sa"]): x["frames"] for x in s["groups"]}
    assert g[(61444, 0)] == 400 and g[(65270, 0)] == 40 and g[(65271, 49)] == 20
    spns = {r["spn"] for r in s["parameters"] if r["valid"]}
    assert {190, 513, 102, 105, 110, 100, 108, 183, 168, 247} <= spns
    # the console view too, naming groups and the next step
    assert main(["info", str(p)]) == 0
    text = capsys.readouterr().out
    assert "EEC1" in text and "bus load at 250 kbit/s" in text and "sfdia config" in text


def test_info_bad_bitrate_is_one_line(log, capsys):
    assert main(["info", str(log), "--bitrate", "0"]) == 2
    assert "--bitrate" in capsys.readouterr().err
