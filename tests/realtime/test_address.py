"""J1939-81 address claiming: the NAME, the claim state machine, and ``sfdia run`` on a bus."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sfdia.j1939.address import (
    CANNOT_CLAIM_DELAY_STEP_S,
    PGN_ACKNOWLEDGMENT,
    PGN_ADDRESS_CLAIMED,
    AddressClaimer,
    ClaimState,
    J1939Name,
    claim_frame,
    commanded_address_frames,
    nack_frame,
    request_frame,
)
from sfdia.j1939.ids import PGN_DM1, pgn_of

from .run_support import SA, T0, dm1s, run_monitor

NAME = J1939Name(identity_number=0x1234, manufacturer_code=0x2AB, function=130)
LOWER = J1939Name(identity_number=1, function=0, arbitrary_address_capable=False)  # wins
HIGHER = J1939Name(identity_number=0x1FFFFF, manufacturer_code=2047, function=255,
                   industry_group=7)


def _claim_from(sa: int, name: J1939Name | int) -> tuple[int, bytes]:
    return claim_frame(name, sa)


# --- the NAME --------------------------------------------------------------------------------

def test_name_fields_pack_as_j1939_81_lays_them_out():
    n = J1939Name(identity_number=0x12345, manufacturer_code=0x345, ecu_instance=5,
                  function_instance=0x11, function=0x81, vehicle_system=0x3F,
                  vehicle_system_instance=0xA, industry_group=1, arbitrary_address_capable=True)
    # by hand: upper word 1<<31 | 1<<28 | 0xA<<24 | 0x3F<<17 | 0x81<<8 | 0x11<<3 | 5 = 0x9A7E818D,
    # lower word 0x345<<21 | 0x12345 = 0x68A12345
    want = (0x12345 | 0x345 << 21 | 5 << 32 | 0x11 << 35 | 0x81 << 40 | 0x3F << 49 | 0xA << 56
            | 1 << 60 | 1 << 63)
    assert int(n) == want == 0x9A7E818D_68A12345
    assert n.to_bytes() == want.to_bytes(8, "little")
    assert J1939Name.from_bytes(n.to_bytes()) == n
    with pytest.raises(ValueError, match="identity_number"):
        J1939Name(identity_number=1 << 21)
    with pytest.raises(ValueError, match="function"):
        J1939Name(function=256)


@given(st.integers(0, (1 << 64) - 1))
def test_name_round_trips_every_64_bit_value(v):
    assert int(J1939Name.from_int(v)) == v


# --- the state machine -----------------------------------------------------------------------

def test_claim_first_with_the_right_id_and_data_then_hold_off():
    c = AddressClaimer(NAME, 0x80)
    frames = c.start(10.0)
    assert frames == [(0x18EEFF80, int(NAME).to_bytes(8, "little"))]
    assert pgn_of(frames[0][0]) == PGN_ADDRESS_CLAIMED == 60928
    assert c.state is ClaimState.CLAIMING and not c.may_send(10.0)
    assert not c.may_send(10.2499)
    assert c.may_send(10.25) and c.state is ClaimState.CLAIMED and c.address == 0x80


def test_hold_off_anchored_at_the_first_frame_when_started_without_a_clock():
    c = AddressClaimer(NAME, 0x80)
    c.start(None)
    c.feed(500.0, 0x0CF00400, bytes(8))  # any frame: the bus clock is known from here
    assert not c.may_send(500.2) and c.may_send(500.25)


def test_requests_for_the_claim_are_answered_global_or_to_us_only():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    mine = claim_frame(NAME, 0x80)
    assert c.feed(0.1, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17)) == [mine]  # global
    assert c.feed(0.2, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17, da=0x80)) == [mine]
    assert c.feed(0.3, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17, da=0x81)) == []
    assert c.feed(0.4, *request_frame(65262, sa=0x17)) == []  # another PGN: not ours
    assert c.feed(0.5, 0x18EAFF17, b"\x00\xee") == []  # too short to be a request
    assert c.requests_answered == 2


def test_contest_won_by_the_lower_name_keeps_the_address():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    out = c.feed(0.1, *_claim_from(0x80, HIGHER))
    assert out == [claim_frame(NAME, 0x80)]  # we say so again
    assert c.address == 0x80 and c.may_send(0.3)
    assert 0x80 not in c.others  # the loser does not hold it


def test_contest_lost_moves_to_the_next_free_address_and_claims_it():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    c.feed(0.05, *_claim_from(0x81, HIGHER))  # 0x81 is taken by another node
    assert c.may_send(0.3)
    out = c.feed(1.0, *_claim_from(0x80, LOWER))
    assert out == [claim_frame(NAME, 0x82)]
    assert c.address == 0x82 and c.state is ClaimState.CLAIMING
    assert not c.may_send(1.2) and c.may_send(1.25)  # a new hold-off for the new address
    assert c.others == {0x80: int(LOWER), 0x81: int(HIGHER)}
    # the range wraps: from 247 the next free one is 128
    d = AddressClaimer(NAME, 247)
    d.start(0.0)
    assert d.feed(0.1, *_claim_from(247, LOWER)) == [claim_frame(NAME, 128)]


def test_a_moved_node_frees_its_old_address():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    c.feed(0.1, *_claim_from(0x90, HIGHER))
    c.feed(0.2, *_claim_from(0x91, HIGHER))
    assert c.others == {0x91: int(HIGHER)}


def test_cannot_claim_when_not_arbitrary_address_capable():
    fixed = J1939Name(identity_number=5, arbitrary_address_capable=False)
    c = AddressClaimer(fixed, 0x80)
    c.start(0.0)
    out = c.feed(0.1, *_claim_from(0x80, LOWER))
    assert out == [(0x18EEFFFE, int(fixed).to_bytes(8, "little"))]  # from the null address
    assert c.state is ClaimState.LOST and c.address is None and not c.may_send(5.0)
    # a request for the claim is answered with Cannot Claim (after its random delay, below);
    # one to a specific address is not
    assert c.feed(1.0, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17)) == []
    assert c.due(1.0 + 0.153) == out
    assert c.feed(1.2, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17, da=0x80)) == []
    assert c.due(10.0) == []


def _lost(name: J1939Name) -> AddressClaimer:
    c = AddressClaimer(name, 0x80)
    c.start(0.0)
    c.feed(0.1, *_claim_from(0x80, LOWER))
    assert c.lost
    return c


def _cannot_claim_delays(c: AddressClaimer, n: int) -> list[float]:
    delays = []
    for k in range(n):
        t = 10.0 + k
        assert c.feed(t, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17)) == []
        sent = None
        for step in range(0, 260):  # poll every 0.6 ms from the request on
            if c.due(t + step * CANNOT_CLAIM_DELAY_STEP_S):
                sent = step
                break
        assert sent is not None, "Cannot Claim never sent"
        delays.append(sent * CANNOT_CLAIM_DELAY_STEP_S)
    return delays


def test_cannot_claim_answers_after_a_pseudo_random_delay_of_0_to_153_ms():
    """J1939-81: nodes that cannot claim all answer with the null address's identifier, so
    each waits 0-153 ms (0.6 ms steps) drawn anew per request; seeded by the NAME."""
    fixed = J1939Name(identity_number=5, arbitrary_address_capable=False)
    d = _cannot_claim_delays(_lost(fixed), 60)
    assert all(0.0 <= x <= 0.153 + 1e-12 for x in d)
    assert len(set(d)) > 20 and max(d) > 0.1 and min(d) < 0.05  # spread over the window
    assert _cannot_claim_delays(_lost(fixed), 60) == d  # reproducible for one NAME
    other = J1939Name(identity_number=6, arbitrary_address_capable=False)
    assert _cannot_claim_delays(_lost(other), 60) != d  # another node waits otherwise
    # each answer is sent once
    c = _lost(fixed)
    c.feed(1.0, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17))
    c.feed(1.0, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x18))
    assert len(c.due(2.0)) == 2 and c.due(3.0) == []


def _command(c: AddressClaimer, t: float, name, new: int, by: int = 0x27):
    from sfdia.j1939.transport import bam_frames

    # built by hand: commanded_address_frames refuses an address outside 0..253
    frames = bam_frames(0xFED8, int(name).to_bytes(8, "little") + bytes([new]), by, 6)
    out = []
    for k, (cid, data) in enumerate(frames):
        out += c.feed(t + 0.05 * k, cid, data)
    return out


def test_commanded_address_frames_are_a_bam_of_name_and_address():
    frames = commanded_address_frames(NAME, 0x91, 0x27)
    assert [pgn_of(cid) for cid, _ in frames] == [0xEC00, 0xEB00, 0xEB00]
    cm = frames[0][1]
    assert cm[0] == 32 and cm[1:3] == b"\x09\x00" and cm[3] == 2  # BAM, 9 bytes, 2 packets
    assert int.from_bytes(cm[5:8], "little") == 65240
    body = frames[1][1][1:] + frames[2][1][1:]
    assert body[:9] == NAME.to_bytes() + b"\x91" and body[9:] == b"\xff" * 5
    with pytest.raises(ValueError):
        commanded_address_frames(NAME, 254, 0x27)


def test_commanded_address_moves_our_claim_and_ignores_other_names():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    assert c.may_send(0.3)
    assert _command(c, 1.0, HIGHER, 0x91) == []  # for another node
    assert c.address == 0x80
    out = _command(c, 2.0, NAME, 0x91)
    assert out == [claim_frame(NAME, 0x91)]
    assert c.address == 0x91 and c.state is ClaimState.CLAIMING
    assert not c.may_send(2.3) and c.may_send(2.1 + 0.25)  # a new hold-off from the last packet
    assert _command(c, 3.0, NAME, 0x91) == [claim_frame(NAME, 0x91)]  # the same: said again
    assert _command(c, 4.0, NAME, 0xFE) == [] and c.address == 0x91  # not an address
    assert any("refused" in e for _, e in c.events)
    assert c.summary()["commanded"] == 2
    # the commanded address is contested like any claim
    c.feed(5.0, *_claim_from(0x91, LOWER))
    assert c.address == 0x92
    # a node that had lost its address claims the one commanded
    fixed = _lost(J1939Name(identity_number=5, arbitrary_address_capable=False))
    fixed.feed(6.0, *request_frame(PGN_ADDRESS_CLAIMED, sa=0x17))  # a Cannot Claim waiting
    assert _command(fixed, 6.001, fixed.name, 0x33) == [claim_frame(fixed.name, 0x33)]
    assert fixed.due(7.0) == [] and fixed.may_send(6.5)  # the void Cannot Claim is not sent
    # switched off
    off = AddressClaimer(NAME, 0x80, commanded_address=False)
    off.start(0.0)
    assert _command(off, 1.0, NAME, 0x91) == [] and off.address == 0x80


def test_cannot_claim_when_the_whole_range_is_taken():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    for a in range(128, 248):
        c.feed(0.01, *_claim_from(a, J1939Name(identity_number=a, function=0)))
    assert c.state is ClaimState.LOST  # 0x80 was among them and lost
    assert c.next_free(0x80) is None


def test_our_own_name_is_never_a_contest():
    c = AddressClaimer(NAME, 0x80)
    c.start(0.0)
    assert c.feed(0.1, *_claim_from(0x80, NAME)) == []  # an echo, or a clone: counted
    assert c.address == 0x80 and c.same_name_claims == 1 and c.may_send(0.3)


# --- the validation core ---------------------------------------------------------------------

def _core(name: J1939Name):
    from sfdia.realtime.monitor import CoreOptions, ValidationCore
    from sfdia.scheme import Scheme

    from .run_support import trained_model

    return ValidationCore(Scheme(trained_model()), options=CoreOptions(claim_name=name))


def _synthetic(duration_s: float):
    from j1939.synth import synthetic_messages

    return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in
            synthetic_messages(duration_s)]


def test_core_publishes_nothing_before_the_hold_off_and_nothing_after_losing():
    fixed = J1939Name(identity_number=9, arbitrary_address_capable=False)
    core = _core(fixed)
    assert core.start_claim(None) == [claim_frame(fixed, SA)]
    sent = []
    frames = _synthetic(12.0)
    t_first = frames[0][0]
    for t, cid, data in frames:
        if t >= t_first + 6.0 and core.claimer.state is not ClaimState.LOST:
            sent += core.feed(t, *_claim_from(SA, LOWER))
        sent += core.feed(t, cid, data)
    own = [(t, cid) for t, cid, _ in sent if cid & 0xFF == SA]
    assert own and min(t for t, _ in own) >= t_first + 0.25  # hold-off on the bus clock
    assert max(t for t, _ in own) < t_first + 6.0  # silent once the address is lost
    cannot = [(t, cid, d) for t, cid, d in sent if cid & 0xFF == 0xFE]
    assert cannot == [(cannot[0][0], 0x18EEFFFE, int(fixed).to_bytes(8, "little"))]
    # decoding and the scheme go on
    assert core.snapshot.t > t_first + 11.0 and len(core.recorder) == core.steps
    assert core.steps >= 5 * 11


def test_core_answers_requests_dm1_groups_nack_and_obeys_a_commanded_address():
    core = _core(NAME)
    core.start_claim(None)
    frames = _synthetic(6.0)
    for t, cid, data in frames[: len(frames) // 2]:
        core.feed(t, cid, data)
    t = frames[len(frames) // 2][0]
    assert core.may_send(t)

    def ask(pgn, da=0xFF, sa=0x17, dt=0.0):
        return core.feed(t + dt, *request_frame(pgn, sa=sa, da=da))

    # DM1 at once, from our address, global or to us
    for da in (0xFF, SA):
        out = ask(PGN_DM1, da=da)
        assert [pgn_of(cid) for _, cid, _ in out if pgn_of(cid) == PGN_DM1] == [PGN_DM1]
        assert all(cid & 0xFF == SA for _, cid, _ in out)
    # a PGN we do not send: NACK when addressed to us, silence when global or for another node
    out = ask(0xFEE5, da=SA, dt=0.001)
    assert out == [(t + 0.001, *nack_frame(0xFEE5, 0x17, SA))]
    cid, data = out[0][1:]
    assert pgn_of(cid) == PGN_ACKNOWLEDGMENT and (cid >> 8) & 0xFF == 0xFF
    assert data == bytes([1, 0xFF, 0xFF, 0xFF, 0x17, 0xE5, 0xFE, 0x00])
    assert ask(0xFEE5, dt=0.002) == [] and ask(0xFEE5, da=0x33, dt=0.003) == []
    assert ask(0xFEE5, da=SA, sa=SA, dt=0.004) == []  # our own request echoed
    assert core.counters.extra["requests refused (NACK)"] == 1
    # a commanded address: the claim moves, DM1 follows
    out = []
    for k, (cid, data) in enumerate(commanded_address_frames(NAME, 0x95, 0x27)):
        out += core.feed(t + 0.01 + 0.05 * k, cid, data)
    assert [(cid, d) for _, cid, d in out if pgn_of(cid) == PGN_ADDRESS_CLAIMED] == \
        [claim_frame(NAME, 0x95)]
    sent = []
    for tt, cid, data in frames[len(frames) // 2:]:
        sent += core.feed(tt + 0.2, cid, data)
    dm1_from = {cid & 0xFF for _, cid, _ in sent if pgn_of(cid) == PGN_DM1}
    assert dm1_from == {0x95}


# --- sfdia run on the virtual bus ------------------------------------------------------------

class _Injector:
    """Wraps the engine's bus: sends extra frames once the engine's clock passes their time."""

    def __init__(self, bus, extra: list[tuple[float, int, bytes]]) -> None:
        self.bus, self.extra = bus, sorted(extra)

    def send(self, msg, timeout=None):
        while self.extra and msg.timestamp >= T0 + self.extra[0][0]:
            _, cid, data = self.extra.pop(0)
            self.bus.send(can.Message(timestamp=msg.timestamp, arbitration_id=cid,
                                      is_extended_id=True, data=data))
        self.bus.send(msg, timeout=timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout=timeout)


def _own(heard, sa):
    return [m for m in heard if m.arbitration_id & 0xFF == sa]


def _late(heard, sa, t, name):
    """Frames sfdia sent from ``sa`` after bus time ``T0 + t`` (not the competitor's claim, not
    the first claim, stamped with the wall clock)."""
    return [m for m in _own(heard, sa) if T0 + t + 1e-6 < m.timestamp < T0 + 1e6
            and not (pgn_of(m.arbitration_id) == PGN_ADDRESS_CLAIMED
                     and bytes(m.data) != name.to_bytes())]


def _claims(heard, sa):
    return [m for m in _own(heard, sa) if pgn_of(m.arbitration_id) == PGN_ADDRESS_CLAIMED]


def test_run_claims_first_holds_off_answers_requests_and_wins():
    name = J1939Name(identity_number=77)
    extra = [(5.0, *_claim_from(SA, HIGHER)), (6.0, *request_frame(PGN_ADDRESS_CLAIMED, 0x17)),
             (7.0, *request_frame(PGN_ADDRESS_CLAIMED, 0x17, da=SA))]
    run = run_monitor(20.0, bus_wrapper=lambda b: _Injector(b, extra), name=name)
    own = _own(run.heard, SA)
    assert own[0].arbitration_id == 0x18EEFF80 and bytes(own[0].data) == name.to_bytes()
    t_first = min(m.timestamp for m in run.heard if m.arbitration_id & 0xFF == 0)
    normal = [m for m in own if pgn_of(m.arbitration_id) != PGN_ADDRESS_CLAIMED]
    assert normal and min(m.timestamp for m in normal) >= t_first + 0.25
    ours = [m for m in _claims(run.heard, SA) if bytes(m.data) == name.to_bytes()]
    again = [round(m.timestamp - T0) for m in ours[1:]]
    assert again == [5, 6, 7]  # contest won, then two requests answered
    s = run.summary
    assert s.address["state"] == "claimed" and s.address["address"] == SA
    assert dm1s(run.heard)[-1][0] > T0 + 15.0  # DM1 went on


def test_run_loses_its_address_and_moves_to_the_next_free_one():
    name = J1939Name(identity_number=78)
    run = run_monitor(20.0, bus_wrapper=lambda b: _Injector(b, [(8.0, *_claim_from(SA, 0))]),
                      name=name)
    moved = _own(run.heard, SA + 1)
    assert moved[0].arbitration_id == 0x18EEFF81 and bytes(moved[0].data) == name.to_bytes()
    assert _late(run.heard, SA, 8.0, name) == []
    assert min(m.timestamp for m in moved[1:]) >= T0 + 8.25
    assert dm1s(run.heard, sa=SA + 1), "DM1 continues from the new address"
    a = run.summary.address
    assert a["address"] == SA + 1 and a["state"] == "claimed" and "0x80" in a["others"]


def test_run_that_cannot_claim_keeps_decoding_and_logging(tmp_path):
    fixed = J1939Name(identity_number=79, arbitrary_address_capable=False)
    log = tmp_path / "st.csv"
    run = run_monitor(20.0, bus_wrapper=lambda b: _Injector(b, [(8.0, *_claim_from(SA, 0))]),
                      name=fixed, status_log=log)
    cannot = _own(run.heard, 0xFE)
    assert [bytes(m.data) for m in cannot] == [fixed.to_bytes()]
    assert _late(run.heard, SA, 8.0, fixed) == []
    s = run.summary
    assert s.address["state"] == "cannot claim" and s.address["address"] is None
    assert any("no J1939 address" in p and "decoding" in p for p in s.problems)
    assert s.steps >= 5 * 17 and s.status_rows == s.steps  # the scheme ran to the end
    from sfdia.cli.status import summary_lines

    assert any("cannot claim" in line for line in summary_lines(s))


def test_run_obeys_a_commanded_address_and_publishes_from_it():
    name = J1939Name(identity_number=80)
    cmd = commanded_address_frames(name, 0x9A, 0x27)
    extra = [(6.0 + 0.05 * k, cid, data) for k, (cid, data) in enumerate(cmd)]
    run = run_monitor(16.0, bus_wrapper=lambda b: _Injector(b, extra), name=name)
    moved = _claims(run.heard, 0x9A)
    assert moved and bytes(moved[0].data) == name.to_bytes()
    assert _late(run.heard, SA, 6.2, name) == []  # nothing more from the old address
    assert dm1s(run.heard, sa=0x9A), "DM1 continues from the commanded address"
    a = run.summary.address
    assert a["address"] == 0x9A and a["state"] == "claimed" and a["commanded"] == 1


def test_run_without_address_claim_sends_no_claim():
    run = run_monitor(6.0, address_claim=False)
    assert _claims(run.heard, SA) == [] and run.summary.address is None
    assert dm1s(run.heard)


# --- the engine on the bus -------------------------------------------------------------------

def test_engine_claims_address_0_answers_requests_and_goes_silent_when_it_loses():
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import ENGINE_NAME, EngineBus

    from .run_support import drain, new_channel, vbus

    ch = new_channel("engclaim")
    tx, rx, other = vbus(ch), vbus(ch), vbus(ch)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=4, ambient_kpa=101.3, duration_s=20.0)
        eng = EngineBus(sim, tx, speed=None, t0=T0, claim_name=ENGINE_NAME)
        eng.run(duration_s=5.0)
        cid, data = request_frame(PGN_ADDRESS_CLAIMED, sa=0x17)
        other.send(can.Message(timestamp=T0 + 5.0, arbitration_id=cid, is_extended_id=True,
                               data=data))
        eng.run(duration_s=8.0)
        cid, data = claim_frame(0, 0x00)  # NAME 0 beats the engine's NAME 1 for address 0
        other.send(can.Message(timestamp=T0 + 8.0, arbitration_id=cid, is_extended_id=True,
                               data=data))
        res = eng.run()
        got = drain(rx)
    finally:
        for b in (tx, rx, other):
            b.shutdown()
    first = got[0]
    assert (first.arbitration_id, bytes(first.data)) == claim_frame(ENGINE_NAME, 0)
    assert first.timestamp == pytest.approx(T0 - 0.25)  # 250 ms before the first frame
    assert got[1].timestamp >= T0
    mine = [m for m in got if bytes(m.data) == ENGINE_NAME.to_bytes()]
    assert [(m.arbitration_id, round(m.timestamp - T0)) for m in mine] == [
        (0x18EEFF00, 0), (0x18EEFF00, 5), (0x18EEFFFE, 8)]  # claim, answer, Cannot Claim
    engine_frames = [m for m in got if m.arbitration_id & 0xFF == 0
                     and pgn_of(m.arbitration_id) != PGN_ADDRESS_CLAIMED]
    assert max(m.timestamp for m in engine_frames) < T0 + 8.1
    assert eng.claimer.lost and eng.suppressed > 0 and res.frames == len(engine_frames)


def test_run_serves_dm2_dm3_and_dm11_like_a_diagnostic_tool_expects(tmp_path):
    """A service tool on the bus: DM2 lists a code that was active, DM3 clears it, DM11 (after
    a 'repair' that did not happen) clears the latched BP, which stays accommodated (its residual
    is still high) and latches again after its episode has lasted t_persist (30 s)."""
    from sfdia.io.formats import read_table
    from sfdia.j1939.ids import PGN_DM2, PGN_DM3, PGN_DM11

    from .run_support import BP_H

    tool = 0x27
    extra = [(50.0, *request_frame(PGN_DM2, tool, da=SA)),
             (52.0, *request_frame(PGN_DM3, tool, da=SA)),
             (54.0, *request_frame(PGN_DM2, tool)),
             (100.0, *request_frame(PGN_DM11, tool, da=SA))]
    log = tmp_path / "st.parquet"
    run = run_monitor(140.0, faults=[f"BP:step:20:{BP_H}:end_s=30", f"BP:step:60:{BP_H}"],
                      bus_wrapper=lambda b: _Injector(b, extra), status_log=log)
    dm2 = dm1s(run.heard, pgn=PGN_DM2)
    assert [round(t - T0) for t, _ in dm2] == [50, 54]
    first, second = dm2[0][1], dm2[1][1]
    assert [(d.spn, d.oc) for d in first.dtcs] == [(102, 1)]  # BP, active once, not now
    assert second.dtcs == ()  # cleared by DM3
    acks = [bytes(m.data) for m in _own(run.heard, SA)
            if pgn_of(m.arbitration_id) == PGN_ACKNOWLEDGMENT]
    assert acks == [bytes([0, 0xFF, 0xFF, 0xFF, tool]) + PGN_DM3.to_bytes(3, "little"),
                    bytes([0, 0xFF, 0xFF, 0xFF, tool]) + PGN_DM11.to_bytes(3, "little")]
    tab = read_table(log)
    t = tab.t + (run.summary.t0 - T0)  # bus time since T0
    lat, acc = tab.array(["BP_latched", "BP_accommodated"]).T
    assert lat[(t > 95.0) & (t < 100.0)].all()  # latched since the second step
    after = (t > 100.5) & (t < 125.0)
    assert not lat[after].any() and acc[after].all()  # cleared, still replaced: still failed
    assert lat[t > 133.0].all()  # the new episode lasted t_persist: latched again
    assert all(any(x.spn == 102 for x in d.dtcs) for tt, d in dm1s(run.heard)
               if tt > T0 + 61.0)  # and the DTC never went off
    ev = run.summary.service_events
    assert [e[2].split(":")[0] for e in ev] == ["DM3", "DM11"] and "BP" in ev[1][2]


def test_dm11_refused_when_clearing_is_off():
    from sfdia.j1939.ids import PGN_DM11
    from sfdia.realtime.monitor import CoreOptions, ValidationCore
    from sfdia.scheme import Scheme

    from .run_support import trained_model

    core = ValidationCore(Scheme(trained_model()),
                          options=CoreOptions(claim_name=NAME, accept_clear=False))
    core.start_claim(None)
    frames = _synthetic(2.0)
    for t, cid, data in frames:
        core.feed(t, cid, data)
    t = frames[-1][0] + 0.01
    out = core.feed(t, *request_frame(PGN_DM11, sa=0x27, da=SA))
    assert out == [(t, *nack_frame(PGN_DM11, 0x27, SA))]
    out = core.feed(t + 0.01, *request_frame(PGN_DM11, sa=0x27))
    assert not [f for f in out if pgn_of(f[1]) == PGN_ACKNOWLEDGMENT]  # global: no answer
    assert [e[2] for e in core.service_events] == ["DM11 refused (accept_clear off)"] * 2
