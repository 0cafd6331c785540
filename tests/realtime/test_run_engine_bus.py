"""The engine on the bus: standard rates, source address 0, J1939 units, silence, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import (
    PGN_AMB,
    PGN_EEC1,
    PGN_EFL_P1,
    PGN_ET1,
    PGN_IC1,
    PGN_TC,
    pgn_of,
)
from sfdia.plant import EngineSimulator
from sfdia.plant.engine_bus import EngineBus, parse_silence

from .run_support import BARO, BP_H, SA, T0, drain, new_channel, vbus


def _publish(duration_s=10.0, **kw):
    ch = new_channel("eng")
    tx, rx = vbus(ch), vbus(ch)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=4, ambient_kpa=101.3, duration_s=duration_s)
        res = EngineBus(sim, tx, speed=None, t0=T0, **kw).run()
        got = drain(rx)
    finally:
        tx.shutdown()
        rx.shutdown()
    return res, got


def test_groups_at_their_standard_rates_from_address_0():
    res, got = _publish(10.0)
    assert len(got) == res.frames
    assert {m.arbitration_id & 0xFF for m in got} == {0}
    count = {}
    for m in got:
        count[pgn_of(m.arbitration_id)] = count.get(pgn_of(m.arbitration_id), 0) + 1
    assert count == {PGN_EEC1: 200, PGN_EFL_P1: 20, PGN_IC1: 20, PGN_ET1: 10, PGN_AMB: 10,
                     PGN_TC: 10}
    t = np.array([m.timestamp for m in got])
    assert np.all(np.diff(t) >= 0)
    eec1 = np.diff(t[[pgn_of(m.arbitration_id) == PGN_EEC1 for m in got]])
    assert np.allclose(eec1, 0.05, atol=1e-6)


def test_frames_carry_the_readings_in_j1939_units():
    res, got = _publish(5.0)
    codec = default_codec()
    tab = res.table
    for m in got[::5]:
        k = int(np.floor((m.timestamp - T0) * 20.0 + 1e-6))  # the plant sample held
        vals = {d.spn: d.value for d in codec.decode(m.arbitration_id, bytes(m.data))}
        row = {n: tab.array([n])[k, 0] for n in ("BP", "CT", "RPM", "VTS", "FP")}
        if 102 in vals:  # gauge on the bus: absolute − barometric pressure, 2 kPa steps
            assert vals[102] + BARO == pytest.approx(row["BP"], abs=1.0 + 0.25)
        if 110 in vals:
            assert vals[110] == pytest.approx(row["CT"], abs=0.5)
        if 190 in vals:
            assert vals[190] == pytest.approx(row["RPM"], abs=0.0625)
        if 103 in vals:  # rev/s in the configuration, rpm on the bus (4 rpm steps)
            assert vals[103] == pytest.approx(row["VTS"] * 60.0, abs=2.0)
        if 108 in vals:
            assert vals[108] == BARO


def test_silence_stops_a_message_and_faults_are_injected():
    _, got = _publish(10.0, silence=[("IC1", 4.0, 6.0)], faults=[])
    ic1 = [m.timestamp - T0 for m in got if pgn_of(m.arbitration_id) == PGN_IC1]
    assert not any(4.0 <= t < 6.0 for t in ic1) and len(ic1) == 16
    from sfdia.faults import parse_fault_spec

    _res, got = _publish(4.0, faults=[parse_fault_spec("CT:dropout:2")])
    codec = default_codec()
    ct = [(m.timestamp - T0, d) for m in got for d in codec.decode(m.arbitration_id,
                                                                    bytes(m.data)) if d.spn == 110]
    assert all(d.reason.name == "OK" for t, d in ct if t < 2.0)
    assert all(d.reason.name == "ERROR" for t, d in ct if t >= 2.0)  # error indicator


def test_parse_silence():
    assert parse_silence("IC1@60") == (PGN_IC1, 60.0, None)
    assert parse_silence("eec1@30-45") == (PGN_EEC1, 30.0, 45.0)
    assert parse_silence("65262@1") == (PGN_ET1, 1.0, None)
    for bad in ("IC1", "XYZ@3", "IC1@a", "IC1@5-4"):
        with pytest.raises(ConfigError):
            parse_silence(bad)


def test_closed_loop_plant_bus_monitor_bus_controller():
    """The EMS reads sfdia's validated BP: after the accommodation it no longer sees the fault."""
    from sfdia.faults import parse_fault_spec
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.scheme import Scheme

    from .run_support import trained_model

    ch = new_channel("loop")
    runner = Runner(Scheme(trained_model()), RunOptions(channel=ch, duration_s=59.0,
                                                        idle_advance_s=None))
    tx, fb = vbus(ch), vbus(ch)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=3, ambient_kpa=101.3, duration_s=60.0)
        eng = EngineBus(sim, tx, faults=[parse_fault_spec(f"BP:step:35:{BP_H}")], speed=40.0,
                        t0=T0, feedback_bus=fb, feedback_sa=SA)
        runner.start()
        res = eng.run()
        summary = runner.run()
    finally:
        tx.shutdown()
        fb.shutdown()
        runner.finish()
    assert any(spn == 102 for spn, _ in summary.dtcs_ever)
    t = np.arange(res.samples) / 20.0
    bp = res.table.array(["BP"])[:, 0]  # the sensor's reading before the injected fault
    assert np.allclose(res.readings[:, 1], np.where(t >= 35.0, bp + BP_H, bp))
    view = res.views[:, 1]  # what the EMS read
    before = t < 35.0
    # healthy: the EMS reads the sensor through sfdia (held at IC1's 0.5 s, 2 kPa steps)
    assert np.mean(np.abs(view[before] - bp[before])) < 3.0
    late = t > 45.0
    err_view = np.abs(view[late] - res.table.array(["BP_true"])[late, 0])
    assert np.mean(err_view) < 0.25 * BP_H
    assert np.mean(np.abs(view[late] - (bp[late] + BP_H))) > 0.6 * BP_H  # not the faulty one


def test_engine_keeps_publishing_through_receive_errors():
    """Listening for address claims, a failing receive is counted and the engine goes on."""
    import can

    from sfdia.plant.engine_bus import ENGINE_NAME

    class Flaky:
        def __init__(self, bus) -> None:
            self.bus, self.calls = bus, 0

        def recv(self, timeout=None):
            self.calls += 1
            if self.calls % 3 == 0:
                raise can.CanOperationError("Failed to receive: Network is down")
            return self.bus.recv(timeout=timeout)

        def send(self, msg, timeout=None):
            self.bus.send(msg, timeout=timeout)

    ch = new_channel("engflaky")
    tx, rx = vbus(ch), vbus(ch)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=4, ambient_kpa=101.3, duration_s=5.0)
        eng = EngineBus(sim, Flaky(tx), speed=None, t0=T0, claim_name=ENGINE_NAME)
        res = eng.run()
        got = drain(rx)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert eng.recv_errors > 10 and res.samples == 100
    assert len(got) == res.frames + 1  # every group frame and the claim
