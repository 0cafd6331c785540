"""The hold sampler (latest value, timeouts -> FMI 9) and the encoder of validated values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.errors import ConfigError
from sfdia.j1939.channels import DEFAULT_BARO_KPA, SensorMap
from sfdia.j1939.codec import Reason, default_codec
from sfdia.j1939.ids import PGN_AMB, PGN_EEC1, PGN_ET1, PGN_IC1, PGN_TC, pack_id
from sfdia.realtime.encoder import ValidatedEncoder
from sfdia.realtime.sampler import HoldSampler
from sfdia.signals import config_from_dict

CODEC = default_codec()


@pytest.fixture(scope="module")
def smap(hdde9):
    return SensorMap.from_config(hdde9)


def _frame(pgn, values, sa=0, template=None):
    return CODEC.encode(pgn, values, sa=sa, template=template)


def test_map_units_and_conversions(smap, hdde9):
    bp, vts = smap.channel("BP"), smap.channel("VTS")
    assert bp.add_baro and not smap.channel("OP").add_baro
    assert bp.to_sensor(40.0, 98.0) == 138.0 and bp.to_j1939(138.0, 98.0) == 40.0
    assert vts.to_sensor(60000.0) == 1000.0 and vts.to_j1939(1000.0) == pytest.approx(60000.0)
    assert set(smap.spns) == {172, 102, 100, 175, 110, 94, 105, 190, 103, 108}


def test_map_config_errors(hdde9):
    doc = hdde9.to_dict()
    doc["sensors"]["CT"]["spn"] = 9999
    with pytest.raises(ConfigError, match=r"sensors\.CT\.spn = 9999"):
        SensorMap.from_config(config_from_dict(doc, "x.toml"))
    doc = hdde9.to_dict()
    doc["sensors"]["CT"]["unit"] = "kPa"
    with pytest.raises(ConfigError, match=r"sensors\.CT\.unit"):
        SensorMap.from_config(config_from_dict(doc, "x.toml"))
    doc = hdde9.to_dict()
    doc["sensors"]["BP"]["unit"] = "kPa(g)"  # declared gauge: no barometric correction
    assert not SensorMap.from_config(config_from_dict(doc, "x.toml")).channel("BP").add_baro


def test_sampler_holds_latest_and_times_out(smap, hdde9):
    s = HoldSampler(smap, start_t=0.0)
    names = hdde9.names
    col = {n: i for i, n in enumerate(names)}
    smp = s.sample(0.0)
    assert np.all(smp.reasons == Reason.NO_DATA) and np.isnan(smp.values).all()
    s.feed(0.01, *_frame(PGN_EEC1, {190: 1500.0}))
    s.feed(0.02, *_frame(PGN_ET1, {110: 90.0}))  # oil temperature: not available
    s.feed(0.03, *_frame(PGN_IC1, {102: 40.0, 105: 50.0}))
    s.feed(0.04, *_frame(PGN_AMB, {108: 98.0}))
    smp = s.sample(0.1)
    assert smp.values[col["RPM"]] == 1500.0 and smp.reasons[col["RPM"]] == Reason.OK
    assert smp.values[col["CT"]] == 90.0
    assert math.isnan(smp.values[col["OT"]]) and smp.reasons[col["OT"]] == Reason.NOT_AVAILABLE
    assert smp.values[col["BP"]] == 138.0  # gauge 40 + barometric 98
    assert smp.age_s[col["RPM"]] == pytest.approx(0.09)
    # held between messages
    assert s.sample(0.14).values[col["RPM"]] == 1500.0
    # EEC1 (50 ms nominal) times out after 3 periods; ET1 (1 s) does not yet
    smp = s.sample(0.17)
    assert smp.reasons[col["RPM"]] == Reason.TIMEOUT and math.isnan(smp.values[col["RPM"]])
    assert smp.reasons[col["CT"]] == Reason.OK
    assert smp.timed_out(names) == ["RPM"]
    # TC never seen: NO_DATA until one timeout (3 s) after the start, then TIMEOUT
    assert smp.reasons[col["VTS"]] == Reason.NO_DATA
    assert s.sample(3.5).reasons[col["VTS"]] == Reason.TIMEOUT
    # back when the message comes back
    s.feed(3.6, *_frame(PGN_EEC1, {190: 1600.0}))
    assert s.sample(3.61).values[col["RPM"]] == 1600.0
    # barometric pressure stale (AMB timeout 3 s): the default is used
    s.feed(3.6, *_frame(PGN_IC1, {102: 40.0}))
    assert s.sample(3.61).values[col["BP"]] == 40.0 + DEFAULT_BARO_KPA


def test_sampler_error_values_and_own_address(smap, hdde9):
    col = {n: i for i, n in enumerate(hdde9.names)}
    s = HoldSampler(smap, ignore_sa=[0x80], start_t=0.0)
    s.feed(0.0, pack_id(6, PGN_ET1, 0), bytes.fromhex("FEFF00FEFFFFFFFF"))  # Navistar's ET1
    smp = s.sample(0.1)
    assert smp.reasons[col["CT"]] == Reason.ERROR and math.isnan(smp.values[col["CT"]])
    assert s.reason_counts[("CT", "error indicator")] == 1
    # our own published values are not read back
    s.feed(0.2, *_frame(PGN_ET1, {110: 20.0}, sa=0x80))
    assert s.sample(0.3).reasons[col["CT"]] == Reason.ERROR
    assert s.frames_ignored == 1
    # a short frame and a frame of another PGN are survived
    s.feed(0.4, pack_id(6, PGN_ET1, 0), b"")
    assert s.sample(0.5).reasons[col["CT"]] == Reason.SHORT_FRAME
    assert s.feed(0.5, 0x18FEDF00, b"\x00" * 8) == 0


def test_sampler_second_sender_reported_or_filtered(smap, hdde9):
    col = {n: i for i, n in enumerate(hdde9.names)}
    # any sender: a second node's ET1 overwrites the engine's, and it is reported
    s = HoldSampler(smap, start_t=0.0)
    s.feed(0.0, *_frame(PGN_ET1, {110: 90.0}, sa=0))
    s.feed(0.1, *_frame(PGN_ET1, {110: 40.0}, sa=5))
    assert s.sample(0.2).values[col["CT"]] == pytest.approx(40.0)
    (msg,) = s.sender_problems()
    assert f"PGN {PGN_ET1} came from source addresses 0, 5" in msg and "(sensor_sa)" in msg
    # the engine's address chosen: the other sender is ignored, nothing to report
    f = HoldSampler(smap, start_t=0.0, sensor_sa=0)
    f.feed(0.0, *_frame(PGN_ET1, {110: 90.0}, sa=0))
    f.feed(0.1, *_frame(PGN_ET1, {110: 40.0}, sa=5))
    assert f.sample(0.2).values[col["CT"]] == pytest.approx(90.0)
    assert f.frames_ignored == 1 and f.sender_problems() == []
    # a chosen address that never sends a group: reported too
    g = HoldSampler(smap, start_t=0.0, sensor_sa=3)
    g.feed(0.0, *_frame(PGN_ET1, {110: 90.0}, sa=0))
    assert math.isnan(g.sample(0.1).values[col["CT"]])
    assert "not from the sensors' source address (sensor_sa) 3" in g.sender_problems()[0]


def test_sampler_timeout_override(smap):
    s = HoldSampler(smap, timeout_s={PGN_EEC1: 1.0}, start_t=0.0)
    assert s.timeout_s[PGN_EEC1] == 1.0 and s.timeout_s[PGN_TC] == 3.0


@settings(max_examples=50, deadline=None)
@given(st.floats(50, 500), st.floats(-40, 130), st.floats(0, 3000), st.floats(80, 105))
def test_encoder_round_trip_through_sampler(hdde9, bp, ct, vts, baro):
    smap = SensorMap.from_config(hdde9)
    enc = ValidatedEncoder(smap, sensors=["BP", "CT", "VTS"])
    values = np.full(len(hdde9), np.nan)
    col = {n: i for i, n in enumerate(hdde9.names)}
    bp = max(bp, baro)  # an absolute boost below the ambient is not representable as gauge >= 0
    values[col["BP"]], values[col["CT"]], values[col["VTS"]] = bp, ct, vts
    s = HoldSampler(smap, start_t=0.0)
    s.feed(0.0, *_frame(PGN_AMB, {108: baro}))
    baro_q = s.baro_at(0.0)
    for cid, data in enc.frames(values, sa=0x80, baro_kpa=baro_q):
        assert cid & 0xFF == 0x80
        s.feed(0.01, cid, data)
    got = s.sample(0.02).values
    assert got[col["BP"]] == pytest.approx(bp, abs=1.0 + 1e-9)  # 2 kPa resolution
    assert got[col["CT"]] == pytest.approx(ct, abs=0.5 + 1e-9)
    assert got[col["VTS"]] == pytest.approx(vts, abs=4 / 60 / 2 + 1e-9)


def test_encoder_rewrite_in_place(smap, hdde9):
    enc = ValidatedEncoder(smap)  # the monitored sensors: BP, CT, FP
    assert [c.sensor for c in enc.channels] == ["BP", "CT", "FP"]
    col = {n: i for i, n in enumerate(hdde9.names)}
    values = np.full(len(hdde9), np.nan)
    values[col["BP"]] = 150.0
    original = bytes.fromhex("FF1761FFFFFFFFFF")  # research truck IC1: 46 kPa gauge, 57 degC
    out = enc.rewrite(0x18FEF600, original, values, baro_kpa=84.0)
    assert out == bytes.fromhex("FF2161FFFFFFFFFF")  # (150 - 84) / 2 = 33 = 0x21
    # an unrelated frame passes untouched; a NaN validated value is sent as "error"
    eec1 = bytes.fromhex("219B9BDD2F000F9B")
    assert enc.rewrite(0x0CF00400, eec1, values) == eec1
    et1 = bytes.fromhex("84FF40269AFFFFFF")
    assert enc.rewrite(0x18FEEE00, et1, values) == bytes.fromhex("FEFF40269AFFFFFF")


def test_sample_clock():
    from sfdia.realtime.sampler import SampleClock

    c = SampleClock(200.0, max_catchup=3)
    assert c.due(10.0) == [10.0]
    assert c.due(10.004) == []
    assert c.due(10.0051) == pytest.approx([10.005])
    assert c.due(10.0151) == pytest.approx([10.01, 10.015])
    # 100 ms late: only the 3 latest samples are run, the others counted as skipped
    got = c.due(10.1151)
    assert got == pytest.approx([10.105, 10.11, 10.115]) and c.skipped == 17
    assert c.next_time() == pytest.approx(10.12)
    with pytest.raises(ValueError):
        SampleClock(0.0)
