"""``sfdia run`` in monitor mode, end to end on python-can's virtual bus (threads, one process).

The plant publishes as fast as it can with its own clock in the frames' timestamps
(``preserve_timestamps``); the monitor paces the scheme by those timestamps, so every run here is
deterministic and far faster than real time.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from sfdia.j1939.codec import default_codec
from sfdia.j1939.dm1 import LAMP_OFF, LAMP_ON
from sfdia.j1939.ids import PGN_ET1, PGN_IC1, pack_id, pgn_of
from sfdia.realtime.monitor import CoreOptions, ValidationCore
from sfdia.scheme import Scheme

from .run_support import BARO, BP_H, SA, T0, decoded, dm1s, run_monitor, trained_model, truth, zoh

ABOVE = {0, 15, 16}  # above normal: most / least / moderately severe


@pytest.fixture(scope="module")
def bp_step():
    return run_monitor(90.0, faults=[f"BP:step:40:{BP_H}"])


@pytest.fixture(scope="module")
def nominal():
    return run_monitor(90.0)


def test_bp_step_answered_by_dm1_with_spn_102(bp_step):
    msgs = dm1s(bp_step.heard)
    assert msgs, "no DM1 from sfdia"
    onset = T0 + 40.0
    before = [d for t, d in msgs if t < onset]
    assert before and all(not d.dtcs and d.lamps.amber == LAMP_OFF for d in before)
    first = next((t, d) for t, d in msgs if any(x.spn == 102 for x in d.dtcs))
    t_dtc, dm1 = first
    # the seed's step delay for these thresholds is about 3.6 s; bound it at 10 s
    assert onset < t_dtc <= onset + 10.0
    fmi = next(x.fmi for x in dm1.dtcs if x.spn == 102)
    assert fmi in ABOVE, f"FMI {fmi} does not say 'above normal'"
    assert dm1.lamps.amber == LAMP_ON
    assert next(x.oc for x in dm1.dtcs if x.spn == 102) == 1
    # nothing but BP is reported
    assert {x.spn for _, d in msgs for x in d.dtcs} == {102}
    s = bp_step.summary
    assert (102, fmi) in s.dtcs_ever and s.scheme_error is None and s.skipped == 0


def test_published_bp_follows_the_true_value(bp_step):
    res = bp_step.engine
    t_src, v_src = decoded(bp_step.heard, 102, sa=0)  # the faulty sensor (gauge)
    t_pub, v_pub = decoded(bp_step.heard, 102, sa=SA)  # sfdia's validated BP (gauge)
    assert t_pub.size > 100 and np.all(np.isfinite(v_pub))
    baro = BARO
    pub_abs = v_pub + baro
    true_abs = truth(res, "BP", t_pub)
    # before the fault sfdia republishes the measurement unchanged (V = S): same raw values
    pre = t_pub < T0 + 40.0
    src_at = zoh(t_src, v_src, t_pub[pre])
    assert np.array_equal(src_at, v_pub[pre])
    # accommodated: the estimate, close to the truth, far from the faulty reading
    dtc_t = next(t for t, d in dm1s(bp_step.heard) if d.dtcs)
    acc = t_pub > dtc_t + 0.5
    err_pub = np.abs(pub_abs[acc] - true_abs[acc])
    raw = zoh(t_src, v_src, t_pub[acc]) + baro
    err_raw = np.abs(raw - true_abs[acc])
    assert np.mean(err_raw) > 0.8 * BP_H
    assert np.mean(err_pub) < 0.25 * BP_H
    assert np.mean(err_pub) < 0.2 * np.mean(err_raw)


def test_nominal_run_publishes_no_dtc(nominal):
    msgs = dm1s(nominal.heard)
    # DM1 once a second of bus time (the first once every sensor has been heard)
    assert 85 <= len(msgs) <= 90
    assert all(not d.dtcs for _, d in msgs)
    assert all(d.lamps.amber == LAMP_OFF and d.lamps.mil == LAMP_OFF for _, d in msgs)
    s = nominal.summary
    assert s.dtcs_ever == [] and s.counters["decode_errors"] == 0 and s.problems == []
    # validated groups of the monitored sensors at their source's rates, from sfdia's address
    pub = [m for m in nominal.heard if m.arbitration_id & 0xFF == SA]
    by = {}
    for m in pub:
        by[pgn_of(m.arbitration_id)] = by.get(pgn_of(m.arbitration_id), 0) + 1
    assert by[PGN_IC1] == pytest.approx(2 * 89, abs=3)  # IC1 every 0.5 s
    assert by[PGN_ET1] == pytest.approx(89, abs=3)


def test_stopped_message_raises_fmi_9_and_is_accommodated():
    run = run_monitor(70.0, silence=[("IC1", 40.0, None)])
    msgs = dm1s(run.heard)
    hit = [(t, d) for t, d in msgs if any((x.spn, x.fmi) == (102, 9) for x in d.dtcs)]
    assert hit, "no DM1 with SPN 102 FMI 9"
    # the timeout is 3 periods of IC1 (1.5 s) after its last frame; DM1 at the next 5 Hz sample.
    # IC1 also carries BT (SPN 105): two DTCs, so the DM1 goes by BAM (2 packets, 50 ms apart)
    t_src, _ = decoded(run.heard, 102, sa=0)
    last = t_src[-1]
    assert last < T0 + 40.0
    assert last + 1.5 < hit[0][0] <= last + 1.5 + 0.2 + 2 * 0.05 + 1e-6
    assert {(x.spn, x.fmi) for x in hit[0][1].dtcs} == {(102, 9), (105, 9)}
    # from then on every DM1 carries it (the message never comes back)
    assert all(d.dtcs for t, d in msgs if t >= hit[0][0])
    # sfdia keeps publishing BP from the estimate while the sensor's message is silent
    t_pub, v_pub = decoded(run.heard, 102, sa=SA)
    late = t_pub > T0 + 42.0
    assert late.sum() >= 2 * 26  # every 0.5 s until the end
    assert np.all(np.isfinite(v_pub[late]))
    err = np.abs(v_pub[late] + BARO - truth(run.engine, "BP", t_pub[late]))
    assert np.mean(err) < 0.25 * BP_H
    assert (102, 9) in run.summary.dtcs_ever


class JunkBus:
    """Sends the engine's frames plus garbage on the same bus, deterministically interleaved."""

    def __init__(self, bus):
        self.bus = bus
        self.k = 0
        self.junk = 0

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)
        self.k += 1
        if self.k % 7:
            return
        t = msg.timestamp
        kind = (self.k // 7) % 6
        if kind == 0:  # an IC1 frame far too short to hold BP
            bad = can.Message(timestamp=t, arbitration_id=pack_id(6, PGN_IC1, 0x21), data=b"\x01",
                              is_extended_id=True)
        elif kind == 1:  # error frame
            bad = can.Message(timestamp=t, is_error_frame=True)
        elif kind == 2:  # remote frame, 11-bit
            bad = can.Message(timestamp=t, arbitration_id=0x7DF, is_remote_frame=True,
                              is_extended_id=False)
        elif kind == 3:  # an 11-bit data frame (OBD, not J1939)
            bad = can.Message(timestamp=t, arbitration_id=0x7E8, data=b"\x02\x01\x0c",
                              is_extended_id=False)
        elif kind == 4:  # an unknown PGN with random bytes
            bad = can.Message(timestamp=t, arbitration_id=0x18FF1234,
                              data=bytes((self.k * 37 + i) & 0xFF for i in range(8)),
                              is_extended_id=True)
        else:  # an empty frame of a known PGN
            bad = can.Message(timestamp=t, arbitration_id=pack_id(6, PGN_ET1, 0x22), data=b"",
                              is_extended_id=True)
        self.bus.send(bad, timeout)
        self.junk += 1


def test_malformed_frames_are_survived():
    holder = {}

    def wrap(bus):
        holder["j"] = JunkBus(bus)
        return holder["j"]

    run = run_monitor(60.0, bus_wrapper=wrap)
    s = run.summary
    junk = holder["j"].junk
    assert junk > 200
    assert s.scheme_error is None and s.skipped == 0
    assert s.counters["frames_in"] >= run.engine.frames  # engine + junk, until the end
    assert s.counters["non_j1939_frames"] > 0 and s.counters["decode_errors"] > 0
    # short frames are counted against the parameters they could not carry
    assert any("frame too short" in k for k in s.decode_breakdown)
    # the validated values kept flowing, every sample was run
    t_pub, v_pub = decoded(run.heard, 110, sa=SA)
    assert t_pub.size >= 55 and np.isfinite(v_pub).mean() > 0.9
    assert s.steps == pytest.approx(5 * 59, abs=3)


def test_streaming_core_equals_batch_replay(bp_step):
    """The core's per-sample outputs are exactly Scheme.run over the samples it fed."""
    rec = bp_step.runner.core.recorder
    tab = rec.table()
    names = bp_step.runner.core.names
    S = tab.array([f"{n}_meas" for n in names])
    V = tab.array(names)
    batch = Scheme(trained_model())
    # the core turned the stuck-at check off for the bus's quantised readings (calibrated on
    # continuous ones); the batch replay of what it fed does the same
    off = bp_step.runner.core.stuck_check_off
    assert set(off) == {"BP", "CT", "FP"}
    assert batch.disable_stuck_check(off) == off
    tr = batch.run(S, tab.t)
    assert np.allclose(tr.V, V, equal_nan=True, rtol=0, atol=1e-9)
    acc = tab.array(["BP_accommodated"])[:, 0]
    assert np.array_equal(tr.AE[:, 0].astype(float), acc)


def test_core_sample_sees_frames_stamped_at_or_before_it():
    """A frame stamped exactly at a sample instant is in that sample; a later one is not."""
    model = trained_model()
    core = ValidationCore(Scheme(model), options=CoreOptions(record=False))
    codec = default_codec()
    from sfdia.plant.engine_bus import EngineBus

    class Null:
        def send(self, *a, **k):
            pass

    from sfdia.plant import EngineSimulator

    eng = EngineBus(EngineSimulator("steady", 20.0, seed=1, duration_s=5.0), Null(), t0=0.0,
                    speed=None)
    y = eng.sim.measure()
    t = 0.0
    for _ in range(12):  # every group once at t (0.0): the core starts at its first instant
        for p in eng.period:
            cid, data = eng.frames_for(p, y, t)
            core.feed(t, cid, data)
    # the instant 0.0 came with the first frame, before every sensor was heard: not run
    assert core.steps == 0 and core.waiting_samples == 1
    bp_c = core.names.index("BP")
    baro = core.sampler.baro_at(0.2)
    cid, data = codec.encode(PGN_IC1, {102: 150.0, 105: 40.0}, sa=0)
    core.feed(0.2, cid, data)  # exactly the next 5 Hz instant: in that sample
    assert core.steps == 1
    assert core.snapshot.sample.values[bp_c] == pytest.approx(150.0 + baro)
    cid, data = codec.encode(PGN_IC1, {102: 160.0, 105: 40.0}, sa=0)
    core.feed(0.41, cid, data)  # after 0.4: the 0.4 sample still held 150
    assert core.steps == 2
    assert core.snapshot.t == pytest.approx(0.4)
    assert core.snapshot.sample.values[bp_c] == pytest.approx(150.0 + baro)
    assert math.isfinite(core.snapshot.V[bp_c])


def test_live_view_and_summary_show_values_states_and_dtcs(bp_step):
    from rich.console import Console

    from sfdia.cli.status import live_view, sensor_rows, summary_lines

    rows = {r["sensor"]: r for r in sensor_rows(bp_step.runner)}
    assert rows["BP"]["state"] in ("accommodated", "latched") and rows["BP"]["dtc"].startswith(
        "102/")
    assert rows["CT"]["state"] == "ok" and rows["RPM"]["state"] == "ok"
    assert rows["BP"]["slow"] > 1.0 > rows["CT"]["slow"]
    con = Console(record=True, width=160)
    con.print(live_view(bp_step.runner))
    text = con.export_text()
    for word in ("BP", "CT", "FP", rows["BP"]["state"], "p99", "frames in", "decode errors",
                 rows["BP"]["dtc"][:6]):
        assert word in text
    lines = summary_lines(bp_step.summary)
    assert any(line.startswith("  DTC  on SPN 102") for line in lines)


def test_monitor_reports_a_scheme_failure_and_still_writes_the_log(tmp_path):
    class Failing(Scheme):
        k = 0

        def step(self, sample, t=None):
            self.k += 1
            if self.k == 50:
                raise FloatingPointError("overflow in the estimator")
            return super().step(sample, t)

    log = tmp_path / "st.parquet"
    run = run_monitor(40.0, scheme=Failing(trained_model()), status_log=log)
    s = run.summary
    assert s.scheme_error == "FloatingPointError: overflow in the estimator"
    assert any("the scheme raised" in p for p in s.problems)
    assert s.steps == 49 and s.status_rows == 49 and log.is_file()


def test_a_silent_bus_still_times_out_by_the_wall_clock():
    """Every message stops (the whole bus is quiet): after idle_advance_s of wall time the bus
    clock moves on by the wall clock, and every sensor is reported with FMI 9."""
    import time

    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus
    from sfdia.realtime.run import Runner, RunOptions

    from .run_support import new_channel, vbus

    ch = new_channel("quiet")
    runner = Runner(Scheme(trained_model()), RunOptions(channel=ch, idle_advance_s=0.1,
                                                        core=CoreOptions(timeout_s=1.5)))
    listener, tx = vbus(ch), vbus(ch)
    try:
        runner.start()
        EngineBus(EngineSimulator("whtc", 20.0, seed=3, duration_s=35.0), tx, speed=None,
                  t0=time.time() - 35.0).run()
        got = []
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end:
            m = listener.recv(timeout=0.1)
            if m is not None:
                got.append(m)
            late = [d for _, d in dm1s(got)]
            if late and {x.spn for x in late[-1].dtcs} >= {190, 110, 102, 94}:
                break
        s = runner.finish()
    finally:
        listener.shutdown()
        tx.shutdown()
    last = dm1s(got)[-1][1]
    assert {x.fmi for x in last.dtcs} == {9}
    assert {x.spn for x in last.dtcs} >= {190, 110, 102, 94, 100, 175, 105, 172, 103}
    assert s.scheme_error is None


class _FlakyRecv:
    """sfdia's side of the bus, whose receive fails: ``fail(k)`` says whether call k raises."""

    def __init__(self, bus, fail) -> None:
        self.bus, self.fail, self.calls = bus, fail, 0

    def recv(self, timeout=None):
        self.calls += 1
        if self.fail(self.calls):
            raise can.CanOperationError("Failed to receive: No buffer space available")
        return self.bus.recv(timeout=timeout)

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout=timeout)


def test_receive_errors_are_ridden_out_and_reported():
    run = run_monitor(20.0, recv_wrapper=lambda b: _FlakyRecv(b, lambda k: 200 <= k < 203))
    s = run.summary
    assert s.counters["receive_errors"] == 3
    assert any("3 receive error(s)" in p and "No buffer space" in p for p in s.problems)
    # nothing was lost: the frames waited in the interface's queue, every sample was stepped
    assert s.skipped == 0 and s.steps >= 5 * 18 and s.scheme_error is None
    assert dm1s(run.heard)[-1][0] > T0 + 15.0


def test_a_receive_that_keeps_failing_ends_the_run_with_the_reason():
    run = run_monitor(20.0, recv_wrapper=lambda b: _FlakyRecv(b, lambda k: k >= 200),
                      recv_error_limit_s=0.3)
    s = run.summary
    assert any("receive on the bus side failing for" in p for p in s.problems)
    assert s.counters["receive_errors"] >= 2
    assert s.steps > 0 and s.bus_s < 19.0  # ended early, with its summary


def test_summary_counts_hand_backs_and_the_live_view_names_them(bp_step):
    """No hand-back in the BP-step run: no line; a summary with 12 hand-back samples says so.
    A handed-back latched sensor shows as such in the live view, not as plain 'latched'."""
    import dataclasses

    from sfdia.cli.status import sensor_rows, summary_lines

    s = bp_step.summary
    assert "hand_back_samples" not in s.counters
    assert not any("handed back" in ln for ln in summary_lines(s))
    s2 = dataclasses.replace(s, counters={**s.counters, "hand_back_samples": 12})
    assert any(ln.startswith("handed back outside the training domain: 12 sample(s)")
               for ln in summary_lines(s2))
    core = bp_step.runner.core
    snap = core.snapshot
    hb = np.zeros(len(core.monitored), dtype=bool)
    hb[core.monitored.index("BP")] = True
    lat = hb.copy()
    st = dataclasses.replace(snap.status, handed_back=hb, latched=lat)
    core.snapshot = dataclasses.replace(snap, status=st)
    try:
        rows = {r["sensor"]: r for r in sensor_rows(bp_step.runner)}
    finally:
        core.snapshot = snap
    assert rows["BP"]["state"] == "latched, handed back"
