"""The building blocks on python-can's in-process ``virtual`` bus (SocketCAN where available).

Frames are sent with their recorded timestamps (``preserve_timestamps``), so the bus clock of the
test is deterministic and nothing depends on the machine's speed.
"""

from __future__ import annotations

import uuid

import can
import numpy as np
import pytest

from j1939.synth import T0, synthetic_messages
from sfdia.errors import ConfigError
from sfdia.j1939.channels import SensorMap
from sfdia.j1939.codec import Reason, default_codec
from sfdia.j1939.dm1 import DM1, DM1Publisher
from sfdia.j1939.fmi import choose_fmi
from sfdia.j1939.ids import PGN_DM1, PGN_EEC1, PGN_IC1, pgn_of
from sfdia.j1939.transport import BamReassembler
from sfdia.realtime.bus import open_bus, send_frames, socketcan_available
from sfdia.realtime.encoder import ValidatedEncoder
from sfdia.realtime.sampler import HoldSampler
from sfdia.realtime.stats import LatencyStats

SFDIA_SA = 0x80


@pytest.fixture
def channel():
    return f"sfdia-test-{uuid.uuid4().hex[:8]}"


def _drain(bus, timeout=0.2):
    out = []
    while (m := bus.recv(timeout=timeout)) is not None:
        out.append(m)
    return out


def test_open_bus_errors():
    with pytest.raises(ConfigError, match="not a python-can interface"):
        open_bus("nonsense", "x")
    bus = open_bus("virtual", "sfdia-open-test")
    bus.shutdown()


def test_sampler_on_virtual_bus_with_stopped_message(hdde9, channel):
    """Engine frames over the bus -> held samples; EEC1 stops at 2 s -> TIMEOUT -> FMI 9 in DM1."""
    msgs = [m for m in synthetic_messages(4.0)
            if not (pgn_of(m.arbitration_id) == PGN_EEC1 and m.timestamp - T0 > 2.0)]
    # malformed traffic on the same bus: survived
    msgs.insert(10, can.Message(timestamp=T0 + 0.05, arbitration_id=0x18FEEE00, data=b"\x01",
                                is_extended_id=True))
    msgs.insert(11, can.Message(timestamp=T0 + 0.05, arbitration_id=0x123, is_remote_frame=True,
                                is_extended_id=False))
    msgs.insert(12, can.Message(timestamp=T0 + 0.05, is_error_frame=True))
    engine = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    monitor = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        for m in msgs:
            engine.send(m)
        received = _drain(monitor)
        assert len(received) == len(msgs)
        smap = SensorMap.from_config(hdde9)
        sampler = HoldSampler(smap, ignore_sa=[SFDIA_SA], start_t=T0)
        pub = DM1Publisher(sa=SFDIA_SA)
        col = {n: i for i, n in enumerate(hdde9.names)}
        stats = LatencyStats(deadline_s=0.005)
        k = 0
        samples = []
        for step in range(1, 41):  # the scheme at 10 Hz on the bus clock
            t = T0 + 0.1 * step
            while k < len(received) and received[k].timestamp <= t:
                sampler.feed_message(received[k])
                k += 1
            smp = sampler.sample(t)
            samples.append(smp)
            faults = []
            for name in ("RPM", "CT", "BP"):
                r = smp.reasons[col[name]]
                if r in (Reason.TIMEOUT, Reason.ERROR):
                    spec = hdde9[name]
                    faults.append((spec.spn, choose_fmi(spec, reason=r).fmi))
            pub.set_active(faults)
            frames = pub.poll(t)
            errors: list[str] = []
            _, failed = send_frames(monitor, frames, t=t, errors=errors)
            assert failed == 0, errors
            stats.add(0.0001)
        # values held between messages, equal to the truth
        mid = samples[14]  # t = 1.5 s
        assert mid.values[col["CT"]] == 90.0 and mid.values[col["BP"]] == 40.0 + 2.0 + 98.0
        assert mid.values[col["RPM"]] == pytest.approx(1200 + 100 * 1.5, abs=100 * 0.02 + 0.125)
        assert mid.reasons[col["CT"]] == Reason.OK
        # the 1-byte ET1 frame at 0.05 s holds CT but not OT (bytes 3-4): counted for OT
        assert sampler.reason_counts[("OT", "frame too short")] == 1
        # EEC1 stopped at 2 s: timed out after 3 x 50 ms
        assert samples[21].reasons[col["RPM"]] == Reason.TIMEOUT
        assert samples[19].reasons[col["RPM"]] == Reason.OK
        dm1s = [DM1.from_bytes(bytes(m.data)) for m in _drain(listener)
                if pgn_of(m.arbitration_id) == PGN_DM1 and m.arbitration_id & 0xFF == SFDIA_SA]
        assert dm1s[0].dtcs == ()
        assert any((d.spn, d.fmi) == (190, 9) for m in dm1s for d in m.dtcs)
        assert stats.count == 40
    finally:
        for b in (engine, monitor, listener):
            b.shutdown()


def test_monitor_publishes_validated_values_and_bam_dm1(hdde9, channel):
    monitor = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        smap = SensorMap.from_config(hdde9)
        enc = ValidatedEncoder(smap)
        values = np.full(len(hdde9), np.nan)
        col = {n: i for i, n in enumerate(hdde9.names)}
        values[col["BP"]], values[col["CT"]], values[col["FP"]] = 180.0, 85.0, 400.0
        send_frames(monitor, enc.frames(values, SFDIA_SA, baro_kpa=100.0))
        pub = DM1Publisher(sa=SFDIA_SA)
        pub.set_active([(102, 16), (110, 2)])
        for t in (0.0, 0.05, 0.1, 0.15):
            send_frames(monitor, pub.poll(t))
        got = _drain(listener)
        # the listener, a plain J1939 reader, decodes the validated values from SA 0x80
        s = HoldSampler(smap, start_t=0.0)
        for m in got:
            s.feed(0.0, m.arbitration_id, bytes(m.data))
        smp = s.sample(0.01)
        assert smp.values[col["CT"]] == 85.0 and smp.values[col["FP"]] == 400.0
        assert smp.values[col["BP"]] == pytest.approx(180.0 - 100.0 + s.baro_at(0.01))
        r = BamReassembler()
        done = [x for m in got if (x := r.feed(m.arbitration_id, bytes(m.data), 0.0))]
        assert len(done) == 1 and done[0][:2] == (SFDIA_SA, PGN_DM1)
        dm1 = DM1.from_bytes(done[0][2])
        assert {(d.spn, d.fmi) for d in dm1.dtcs} == {(102, 16), (110, 2)}
    finally:
        monitor.shutdown()
        listener.shutdown()


def test_gateway_rewrites_in_place(hdde9, channel):
    """Forward every frame from one bus to another, rewriting the validated BP in IC1 only."""
    ch_in, ch_out = channel + "-in", channel + "-out"
    engine = can.Bus(interface="virtual", channel=ch_in, preserve_timestamps=True)
    gw_in = can.Bus(interface="virtual", channel=ch_in)
    gw_out = can.Bus(interface="virtual", channel=ch_out, preserve_timestamps=True)
    ems = can.Bus(interface="virtual", channel=ch_out)
    try:
        msgs = synthetic_messages(2.0)
        for m in msgs:
            engine.send(m)
        smap = SensorMap.from_config(hdde9)
        enc = ValidatedEncoder(smap)
        sampler = HoldSampler(smap)
        values = np.full(len(hdde9), np.nan)
        col = {n: i for i, n in enumerate(hdde9.names)}
        values[col["BP"]], values[col["CT"]], values[col["FP"]] = 200.0, 90.0, 400.0
        for m in _drain(gw_in):
            sampler.feed_message(m)
            data = enc.rewrite(m.arbitration_id, bytes(m.data), values,
                               sampler.baro_at(m.timestamp))
            gw_out.send(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                    is_extended_id=True, data=data))
        out = _drain(ems)
        assert len(out) == len(msgs)
        codec = default_codec()
        for a, b in zip(msgs, out, strict=True):
            assert a.arbitration_id == b.arbitration_id and a.timestamp == b.timestamp
            if pgn_of(a.arbitration_id) == PGN_IC1:
                da = {d.spn: d.value for d in codec.decode(a.arbitration_id, bytes(a.data))}
                db = {d.spn: d.value for d in codec.decode(b.arbitration_id, bytes(b.data))}
                assert db[105] == da[105]  # boost temperature untouched
                # 200 kPa absolute as gauge: - 98 kPa (AMB), or - 101.3 before the first AMB
                assert db[102] in (102.0, 98.0)
            elif pgn_of(a.arbitration_id) == PGN_EEC1:
                assert bytes(a.data) == bytes(b.data)
    finally:
        for b in (engine, gw_in, gw_out, ems):
            b.shutdown()


@pytest.mark.skipif(not socketcan_available("vcan0"),
                    reason="SocketCAN vcan0 is not available here")
def test_socketcan_round_trip():  # pragma: no cover - needs a vcan interface
    tx, rx = open_bus("socketcan", "vcan0"), open_bus("socketcan", "vcan0")
    try:
        cid, data = default_codec().encode(PGN_EEC1, {190: 1500.0}, sa=0)
        send_frames(tx, [(cid, data)])
        m = rx.recv(timeout=1.0)
        assert m is not None and bytes(m.data) == data
    finally:
        tx.shutdown()
        rx.shutdown()
