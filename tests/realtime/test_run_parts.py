"""The parts ``sfdia run`` is built of: the counted send and the receive that rides out errors
(:mod:`sfdia.realtime.port`), the bus clock, the core's own summary, and a run that leaves its
caller's options alone. No timing is asserted: the concurrency tests count."""

from __future__ import annotations

import threading
import time
from dataclasses import asdict

import can
import pytest

from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import PGN_IC1
from sfdia.realtime.loops import BusClock
from sfdia.realtime.monitor import CoreOptions, ValidationCore
from sfdia.realtime.port import BusPort, FailureStreak, last_errors, traffic
from sfdia.realtime.run import Runner, RunOptions
from sfdia.scheme import Scheme

from .run_support import new_channel, trained_model, vbus


class RacyBus:
    """A bus whose ``send`` notices when two sends overlap: it reads, yields the interpreter to
    the other threads, then writes back (a send from another thread in between is lost from
    :attr:`sent`, and seen in :attr:`overlaps`). Every ``fail_every``-th send raises."""

    def __init__(self, fail_every: int = 0) -> None:
        self.sent = 0
        self.inside = 0
        self.overlaps = 0
        self.calls = 0
        self.fail_every = fail_every

    def send(self, msg, timeout=None) -> None:
        self.inside += 1
        if self.inside > 1:
            self.overlaps += 1
        self.calls += 1
        k = self.calls
        n = self.sent
        time.sleep(0)  # a thread switch right here, if the port let one in
        try:
            if self.fail_every and k % self.fail_every == 0:
                raise can.CanError(f"queue full at send {k}")
            self.sent = n + 1
        finally:
            self.inside -= 1


def _hammer(port: BusPort, threads: int, per_thread: int, counter: str) -> None:
    msg = can.Message(arbitration_id=0x18FEF100, is_extended_id=True, data=bytes(8))
    go = threading.Barrier(threads)

    def work() -> None:
        go.wait()
        for _ in range(per_thread):
            port.send(msg, counter)

    ths = [threading.Thread(target=work) for _ in range(threads)]
    for th in ths:
        th.start()
    for th in ths:
        th.join()


def _port(bus, side: str = "EMS", limit_s: float = 2.0) -> BusPort:
    return BusPort(bus, side, send_timeout_s=0.005, recv_error_limit_s=limit_s)


def test_sends_from_many_threads_never_overlap_and_every_one_is_counted():
    bus = RacyBus(fail_every=7)
    port = _port(bus)
    _hammer(port, threads=6, per_thread=700, counter="frames_out")
    total = 6 * 700
    assert bus.overlaps == 0 and bus.calls == total
    # every 7th send raised: 600 dropped, the rest sent and counted
    assert port.counts() == {"frames_out": total - total // 7, "dropped": total // 7}
    assert bus.sent == total - total // 7
    assert last_errors([port])[0].startswith("queue full at send")
    assert len(port.send_errors()) == 20  # the last few kept, not all 600


def test_a_runs_traffic_sums_its_ports_under_their_names():
    a, b = _port(RacyBus(fail_every=100), "sensor"), _port(RacyBus(), "EMS")
    ths = [threading.Thread(target=_hammer, args=(a, 3, 400, "frames_back")),
           threading.Thread(target=_hammer, args=(b, 3, 400, "frames_out"))]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    a.send(can.Message(arbitration_id=1), "frames_out")  # a claim to the sensor side
    assert traffic(a, (a, None, b)) == {"frames_in": 0, "frames_out": 1201, "frames_back": 1188,
                                        "dropped": 12, "receive_errors": 0}


def test_send_frames_stamps_the_core_frames_with_their_bus_time():
    got = []

    class Keep:
        def send(self, msg, timeout=None):
            got.append((msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id))

    port = _port(Keep(), "bus")
    assert port.send_frames([(12.5, 0x18FECA80, b"\x01\x02"), (12.6, 0x0CF00400, b"")]) == 2
    assert got == [(12.5, 0x18FECA80, b"\x01\x02", True), (12.6, 0x0CF00400, b"", True)]
    assert port.counts() == {"frames_out": 2, "dropped": 0}


class FailingRecv:
    """``recv`` raises for the first ``n`` calls, then returns ``msg`` once, then raises."""

    def __init__(self, n: int, msg) -> None:
        self.n, self.msg, self.k = n, msg, 0

    def recv(self, timeout=None):
        self.k += 1
        if self.k == self.n + 1:
            return self.msg
        raise can.CanError(f"overflow {self.k}")


def test_receive_errors_read_as_no_frame_until_they_last_too_long():
    msg = can.Message(arbitration_id=1)
    port = _port(FailingRecv(3, msg), "sensor", limit_s=3600.0)
    assert [port.recv(0.0) for _ in range(3)] == [None, None, None]
    assert port.recv(0.0) is msg  # a frame ends the streak
    assert (port.recv_errors, port.received) == (3, 1)
    assert last_errors([port])[1] == "sensor: CanError: overflow 3"
    # a limit of 0 s: the first failure of a new streak is already too long
    stop = _port(FailingRecv(10**9, msg), "EMS", limit_s=0.0)
    with pytest.raises(can.CanError, match=r"receive on the EMS side failing for .*1 errors"):
        stop.recv(0.0)
    assert traffic(port, (port, stop))["receive_errors"] == 4
    assert last_errors([port, stop])[1] == "EMS: CanError: overflow 1"  # the latest of both


def test_failure_streak_counts_from_its_first_failure():
    s = FailureStreak(2.0)
    assert not s.over(10.0) and not s.over(11.5)
    assert s.over(12.0)  # 2 s after the first failure
    s.ok()
    assert not s.over(13.0) and s.failed(14.0) == pytest.approx(1.0)


def test_bus_clock_ends_on_bus_time_and_estimates_a_silent_bus():
    c = BusClock(duration_s=10.0, idle_advance_s=0.5)
    c.wall0 = 100.0
    assert not c.silent_end(109.9) and c.silent_end(110.0)  # nothing heard: wall time counts
    c.heard(1000.0, 101.0)
    assert not c.silent_end(200.0)
    c.heard(1009.5, 102.0)
    assert c.span_s == pytest.approx(9.5) and not c.reached_end()
    assert c.idle_time(102.4) is None  # quiet for less than idle_advance_s
    assert c.idle_time(103.0) == pytest.approx(1010.5)
    assert not c.idle_end(1009.9) and c.idle_end(1010.0)
    c.heard(1010.0, 102.6)
    assert c.reached_end()


def _fed_core(opt: CoreOptions | None = None) -> ValidationCore:
    """A core fed every engine group at 0 s, then IC1 at 0.2 s and 0.41 s (two 5 Hz steps, the
    first instant waiting for the sensors), an 11-bit frame, and IC1 from a second sender."""
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    class Null:
        def send(self, *a, **k):
            pass

    core = ValidationCore(Scheme(trained_model()), options=opt or CoreOptions(record=False))
    eng = EngineBus(EngineSimulator("steady", 20.0, seed=1, duration_s=5.0), Null(), t0=0.0,
                    speed=None)
    y = eng.sim.measure()
    for _ in range(12):
        for p in eng.period:
            core.feed(0.0, *eng.frames_for(p, y, 0.0))
    codec = default_codec()
    core.feed(0.2, *codec.encode(PGN_IC1, {102: 150.0, 105: 40.0}, sa=0))
    core.feed(0.41, *codec.encode(PGN_IC1, {102: 160.0, 105: 40.0}, sa=0))
    core.feed_message(can.Message(timestamp=0.42, arbitration_id=0x7E8, data=b"\x02",
                                  is_extended_id=False))
    core.feed(0.43, *codec.encode(PGN_IC1, {102: 160.0, 105: 40.0}, sa=5))
    return core


def test_the_core_reports_its_own_summary():
    core = _fed_core()
    s = core.summary()
    assert (s.steps, s.waiting, s.skipped, s.non_j1939_frames) == (2, 1, 0, 1)
    assert s.t0 == pytest.approx(0.2) and s.address is None and s.suppressed is None
    # EEC1 (engine speed, SPN 190) comes every 10 ms on a bus: sent only at 0 s here, it timed out
    # (3 periods) by the first step at 0.2 s: FMI 9, still active
    assert s.dtc_events == [(0.2, "on", 190, 9, "message timed out")]
    assert s.dtcs_active == s.dtcs_ever == [(190, 9)]
    assert any(f"PGN {PGN_IC1} came from source addresses 0, 5" in p for p in s.problems)
    assert repr(core.summary()) == repr(s)  # reading it changes nothing (repr: NaN == NaN)
    # 12 s of bus time later, at most max_catchup (5) of the 60 instants are run
    core.feed(12.43, *default_codec().encode(PGN_IC1, {102: 160.0, 105: 40.0}, sa=0))
    s = core.summary()
    assert s.skipped == core.clock.skipped > 0 and s.steps == 2 + 60 - s.skipped
    assert f"{s.skipped} sample(s) skipped: the loop fell behind" in s.problems


def test_the_core_keeps_its_own_copy_of_the_options():
    from sfdia.j1939.address import J1939Name

    opt = CoreOptions(record=False, claim_name=J1939Name(identity_number=7))
    core = _fed_core(opt)
    core._set_sa(0x91)  # as after a claim moved sfdia's address
    assert core.opt.sa == 0x91 and opt.sa == CoreOptions().sa
    assert core.summary().address["preferred"] == CoreOptions().sa


def test_a_run_leaves_the_callers_options_alone():
    core = CoreOptions(sa=0x90, record=False)
    opts = RunOptions(channel=new_channel("opts"), sa=0x85, core=core, fmi_settle_s=1.5,
                      address_claim=False, sensor_sa=0, accept_clear=False)
    before_core, before_run = asdict(core), asdict(opts)
    bus = vbus(opts.channel)
    try:
        r = Runner(Scheme(trained_model()), opts, bus=bus)
        assert asdict(core) == before_core and asdict(opts) == before_run
        # what the run decided is in the core's own copy
        got = r.core.opt
        assert got is not core
        assert (got.sa, got.publish, got.fmi_settle_s, got.sensor_sa, got.accept_clear,
                got.claim_name, got.record) == (0x85, True, 1.5, 0, False, None, False)
    finally:
        bus.shutdown()
