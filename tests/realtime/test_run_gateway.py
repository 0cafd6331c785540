"""``sfdia run`` as an inline gateway (sensor bus → sfdia → EMS bus) on python-can's virtual bus.

The gateway's forwarder and its scheme run in separate threads and the rewrite uses the scheme's
output only while it is fresh on the bus clock. On a real bus the scheme keeps up because frames
come no faster than the bus carries them; here the engine publishes as fast as it can, and the
gateway's sensor side is a :class:`KeepUp` bus that hands the forwarder the next frame only once
the scheme's latest output is fresh for it (or the scheme has failed, or is held on purpose).
The threads are then in step whatever the machine's load: no wall-clock pacing, no sleeps, and
what is rewritten, passed through or reported is the same on every run. A stalled scheme's
length is not slept either: the run's wall clock (``Runner(clock=...)``, a :class:`RunClock`) is
moved ahead by it, so the deadline overrun it causes is counted on every run, however fast the
machine.
"""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import PGN_IC1, pgn_of
from sfdia.realtime.bus import socketcan_available
from sfdia.realtime.run import Runner, RunOptions
from sfdia.scheme import Scheme

from .run_support import (
    BARO,
    BP_H,
    T0,
    dm1s,
    drain,
    new_channel,
    trained_model,
    truth,
    vbus,
)

#: how long a frame may wait for the scheme before the test gives up on it (a hang, not a pace)
PATIENCE_S = 60.0


class RunClock:
    """The gateway's wall clock: ``time.perf_counter`` plus :attr:`ahead`, which a stalled
    scheme increases by its stall instead of sleeping it."""

    def __init__(self) -> None:
        self.ahead = 0.0

    def __call__(self) -> float:
        return time.perf_counter() + self.ahead


class KeepUp:
    """The gateway's sensor-side bus: ``recv`` hands over the next frame only once the output
    the forwarder will rewrite it with is fresh — the scheme's latest sample at most two sample
    periods before the frame (the rewrite's limit is three). Before the scheme has started (its
    first samples wait for every sensor) it waits until the scheme has taken in the frames
    handed so far. It does not wait once the scheme failed or the run is stopping, nor for a
    frame up to ``hold_until`` (bus time, set by a stalled scheme): those flow as they would past
    a scheme that stalls."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.runner: Runner | None = None
        self.given: list[float] = []  # bus times of the frames handed to the forwarder
        self.hold_until: float | None = None
        self.waiting_for: float | None = None  # the frame held back, while it is
        self.gave_up = 0

    def _ready(self, t: float) -> bool:
        r = self.runner
        if r.stop_event.is_set() or r.scheme_error is not None:
            return True
        if self.hold_until is not None and t <= self.hold_until:
            return True
        # t_last first: once it covers the frames handed, t_start tells whether that feed began
        # the scheme (it is set before t_last within a feed)
        fed = r.core.t_last is not None and bool(self.given) and r.core.t_last >= self.given[-1]
        if r.core.t_start is None:
            return fed or not self.given
        snap = r.rewriter.snapshot
        return snap is not None and t - snap.t <= 2.0 * r.period_s + 1e-9

    def recv(self, timeout: float | None = None):
        msg = self.bus.recv(timeout=timeout)
        if msg is None:
            return None
        t = float(msg.timestamp)
        limit = time.monotonic() + PATIENCE_S
        while not self._ready(t):
            self.waiting_for = t
            if time.monotonic() > limit:
                self.gave_up += 1
                break
            time.sleep(0.0002)  # waits on the scheme's state, not a pace: no outcome depends on it
        self.waiting_for = None
        self.given.append(t)
        return msg

    def send(self, msg, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout=timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def run_gateway(duration_s: float, faults=(), scheme=None, back=(), **opts):
    from sfdia.faults import parse_fault_spec
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    ch = new_channel("gw")
    sch = scheme or Scheme(trained_model())
    side_in = KeepUp(vbus(ch + "-in"))
    side_out = vbus(ch + "-out")
    clock = RunClock()
    runner = Runner(sch, RunOptions(channel=ch + "-in", out_channel=ch + "-out",
                                    duration_s=duration_s - 1.0, idle_advance_s=None, **opts),
                    bus=side_in, out_bus=side_out, clock=clock)
    side_in.runner = runner
    if isinstance(sch, Failing):
        sch.keep_up, sch.clock = side_in, clock
    ems = vbus(ch + "-out")
    sensors = vbus(ch + "-in")
    tap = vbus(ch + "-in")  # what the sensor side sees (frames sent back by the gateway)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=3, ambient_kpa=101.3, duration_s=duration_s)
        eng = EngineBus(sim, sensors, faults=[parse_fault_spec(f) for f in faults], speed=None,
                        t0=T0)
        runner.start()
        for m in back:
            ems.send(m)
        res = eng.run()
        summary = runner.run()
        out = drain(ems)
        seen_in = drain(tap)
    finally:
        runner.finish()
        for b in (ems, sensors, tap, side_in, side_out):
            b.shutdown()
    assert side_in.gave_up == 0, "the scheme never caught up with a frame"
    return summary, res, out, seen_in, runner


def _engine_frames(seen_in):
    return [m for m in seen_in if m.arbitration_id & 0xFF == 0]


@pytest.fixture(scope="module")
def gw_step():
    back = [can.Message(timestamp=T0 + 0.5, arbitration_id=0x0CFE6CEE, is_extended_id=True,
                        data=bytes(range(8))),
            can.Message(timestamp=T0 + 0.6, arbitration_id=0x18FEF100 | 0x17,
                        is_extended_id=True, data=b"\x01\x02")]
    return run_gateway(70.0, faults=[f"BP:step:30:{BP_H}"], back=back)


def test_gateway_forwards_every_frame_and_rewrites_accommodated_bp(gw_step):
    summary, res, out, seen_in, _runner = gw_step
    src = _engine_frames(seen_in)
    fwd = [m for m in out if m.arbitration_id & 0xFF == 0]
    # every sensor-side frame up to the end of the run reached the EMS side, in order
    assert len(fwd) == summary.counters["frames_in"]
    assert [m.arbitration_id for m in fwd] == [m.arbitration_id for m in src[: len(fwd)]]
    codec = default_codec()
    t_dtc = next(t for t, d in dm1s(out) if any(x.spn == 102 for x in d.dtcs))
    assert T0 + 30.0 < t_dtc < T0 + 40.0
    rewritten, unchanged_late = [], 0
    for a, b in zip(src, fwd, strict=False):
        assert a.timestamp == b.timestamp
        if pgn_of(a.arbitration_id) != PGN_IC1:
            assert bytes(a.data) == bytes(b.data)  # only IC1 carries a monitored sensor here
            continue
        da = {d.spn: d.value for d in codec.decode(a.arbitration_id, bytes(a.data))}
        db = {d.spn: d.value for d in codec.decode(b.arbitration_id, bytes(b.data))}
        assert db[105] == da[105]  # BT untouched
        assert bytes(a.data)[0] == bytes(b.data)[0] and bytes(a.data)[2:] == bytes(b.data)[2:]
        if a.timestamp < T0 + 30.0:
            assert bytes(a.data) == bytes(b.data)  # healthy: the fresh measurement, unchanged
        elif db[102] != da[102]:
            rewritten.append((b.timestamp, db[102]))
        elif a.timestamp > t_dtc + 0.5:
            unchanged_late += 1
    assert len(rewritten) == summary.counters["rewritten"]
    # a scheme that keeps up: after the DTC every IC1 frame is rewritten, none passed unchanged
    assert unchanged_late == 0 and summary.counters["passthrough_failopen"] == 0
    assert len(rewritten) > 30
    # the EMS reads an estimate close to the truth instead of the faulty reading
    t_b = np.array([t for t, _ in rewritten])
    v_b = np.array([v for _, v in rewritten])
    err = np.abs(v_b + BARO - truth(res, "BP", t_b))
    assert np.mean(err) < 0.25 * BP_H
    assert summary.scheme_error is None


def test_gateway_forwards_the_ems_side_back_unchanged(gw_step):
    summary, _, _, seen_in, _ = gw_step
    back = [m for m in seen_in if m.arbitration_id in (0x0CFE6CEE, 0x18FEF117)]
    assert [bytes(m.data) for m in back] == [bytes(range(8)), b"\x01\x02"]
    assert summary.counters["frames_back"] == 2


class Failing(Scheme):
    """A scheme that raises at its ``n``-th step, or (``stall_s``) stalls there: the frames of
    the next ``stall_s`` of bus time flow past it to the EMS side (:attr:`KeepUp.hold_until`)
    while it is stuck, and the run's clock moves two sample periods ahead (a deadline overrun
    of that step, whatever the machine's speed)."""

    def __init__(self, model, n, stall_s=None):
        super().__init__(model)
        self.n, self.k, self.stall_s = n, 0, stall_s
        self.keep_up: KeepUp | None = None
        self.clock: RunClock | None = None
        self.t_stalled: float | None = None

    def step(self, sample, t=None):
        self.k += 1
        if self.k == self.n:
            if self.stall_s is None:
                raise RuntimeError("numerical trouble")
            gate = self.keep_up
            self.t_stalled = gate.runner.core.t_start + t  # bus time of the stalled sample
            gate.hold_until = self.t_stalled + self.stall_s
            limit = time.monotonic() + PATIENCE_S
            # stuck until every frame of the stall went past and the next one waits for us
            while not (gate.waiting_for is not None and gate.waiting_for > gate.hold_until):
                assert time.monotonic() < limit, "no frame came past the stalled scheme"
                time.sleep(0.0002)
            self.clock.ahead += 2.0 / self.rate_hz  # the stall's length, on the run's clock
            gate.hold_until = None
        return super().step(sample, t)


def test_gateway_fails_open_when_the_scheme_raises():
    # BP fault at 32 s (after the scheme's 30 s warm-up), accommodated by ~36 s; the scheme
    # raises at its 225th step (~45 s)
    summary, _res, out, seen_in, runner = run_gateway(
        60.0, faults=[f"BP:step:32:{BP_H}"], scheme=Failing(trained_model(), 225))
    src = _engine_frames(seen_in)
    fwd = [m for m in out if m.arbitration_id & 0xFF == 0]
    assert len(fwd) == summary.counters["frames_in"] == len(src[: len(fwd)])
    assert fwd[-1].timestamp > T0 + 58.0  # frames kept flowing to the end
    assert summary.scheme_error and "numerical trouble" in summary.scheme_error
    assert any("the scheme raised" in p for p in summary.problems)
    t_fail = runner.core.t_last
    changed = [a.timestamp for a, b in zip(src, fwd, strict=False)
               if bytes(a.data) != bytes(b.data)]
    assert changed, "no rewrite before the failure"
    assert max(changed) <= t_fail + runner.stale_s
    # after the failure, every frame is the sensor's own
    for a, b in zip(src, fwd, strict=False):
        if a.timestamp > t_fail + runner.stale_s:
            assert bytes(a.data) == bytes(b.data)
    assert summary.counters["passthrough_failopen"] > 0


def test_gateway_fails_open_when_the_scheme_stalls():
    # BP accommodated from ~30.5 s (after the scheme's 30 s warm-up); the scheme stalls at its
    # 175th step (~35 s) while 5 s of bus time flows past it: the rewrite must not wait for it,
    # and forwards the stale-output frames unchanged
    sch = Failing(trained_model(), 175, stall_s=5.0)
    summary, _res, out, seen_in, _runner = run_gateway(
        50.0, faults=[f"BP:step:10:{BP_H}"], scheme=sch)
    src = _engine_frames(seen_in)
    fwd = [m for m in out if m.arbitration_id & 0xFF == 0]
    assert len(fwd) == summary.counters["frames_in"]
    assert [m.arbitration_id for m in fwd] == [m.arbitration_id for m in src[: len(fwd)]]
    assert summary.counters["passthrough_failopen"] > 0
    assert any("stale" in p for p in summary.problems)
    # the stalled step's latency is at least two periods on the run's clock: one overrun at least
    assert summary.sample_latency["overruns"] >= 1
    # the accommodated BP: unchanged while the output is stale, rewritten once caught up
    ic1 = [(a, b) for a, b in zip(src, fwd, strict=False) if pgn_of(a.arbitration_id) == PGN_IC1]
    t_s = sch.t_stalled
    stale = [(a, b) for a, b in ic1 if t_s + 1.0 < a.timestamp <= t_s + 5.0]
    again = [(a, b) for a, b in ic1 if a.timestamp > t_s + 6.0]
    assert stale and all(bytes(a.data) == bytes(b.data) for a, b in stale)
    assert again and all(bytes(a.data) != bytes(b.data) for a, b in again)


def test_gateway_that_cannot_claim_forwards_unchanged_and_sends_nothing_of_its_own():
    from sfdia.j1939.address import J1939Name, claim_frame

    fixed = J1939Name(identity_number=80, arbitrary_address_capable=False)
    cid, data = claim_frame(0, 0x80)  # the lowest NAME claims sfdia's address on the EMS side
    back = [can.Message(timestamp=T0, arbitration_id=cid, is_extended_id=True, data=data)]
    summary, _res, out, seen_in, _runner = run_gateway(
        40.0, faults=[f"BP:step:25:{BP_H}"], back=back, name=fixed)
    for side in (out, seen_in):  # the claim and the Cannot Claim went to both sides
        mine = [m for m in side if bytes(m.data) == fixed.to_bytes()]
        assert [m.arbitration_id for m in mine] == [0x18EEFF80, 0x18EEFFFE]
    assert summary.address["state"] == "cannot claim"
    src = _engine_frames(seen_in)
    fwd = [m for m in out if m.arbitration_id & 0xFF == 0]
    assert len(fwd) == summary.counters["frames_in"]
    assert all(bytes(a.data) == bytes(b.data) for a, b in zip(src, fwd, strict=False))
    assert summary.counters["rewritten"] == 0 and summary.counters["passthrough_failopen"] > 0
    assert not [d for _, d in dm1s(out) if d.dtcs]  # the BP fault is not reported by DM1
    assert any("no J1939 address" in p and "fail open" in p for p in summary.problems)


@pytest.mark.skipif(not socketcan_available("vcan0"),
                    reason="SocketCAN vcan0 is not available here")
def test_gateway_on_socketcan():  # pragma: no cover - needs vcan0 and vcan1
    runner = Runner(Scheme(trained_model()),
                    RunOptions(interface="socketcan", channel="vcan0", out_channel="vcan1",
                               duration_s=1.0))
    runner.start()
    runner.wait(0.2)
    s = runner.finish()
    assert s.scheme_error is None
