"""DM1 encode / decode with 0..N DTCs, BAM packetisation and reassembly, the DM1 publisher."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.errors import DataError
from sfdia.j1939.dm1 import DM1, DTC, LAMP_ON, DM1Publisher, Lamps, dm1_frames
from sfdia.j1939.ids import PGN_DM1, PGN_TP_CM, PGN_TP_DT, pack_id, unpack_id
from sfdia.j1939.transport import BamReassembler, bam_frames

dtcs = st.builds(DTC, st.integers(1, (1 << 19) - 1), st.integers(0, 31), st.integers(1, 126))
lamps = st.builds(Lamps, *(st.integers(0, 3),) * 4)


def test_dtc_bytes_by_hand():
    # SPN 102 (0x66), FMI 16, count 1
    assert DTC(102, 16, 1).to_bytes() == bytes([0x66, 0x00, 0x10, 0x01])
    # SPN 520 192 = 0x7F0C0: high bits 0b111 go to the top of byte 3
    assert DTC(0x7F0C0, 9, 5).to_bytes() == bytes([0xC0, 0xF0, 0xE0 | 9, 5])
    assert DTC.from_bytes(bytes([0xC0, 0xF0, 0xE9, 0x85])) == DTC(0x7F0C0, 9, 5, 1)


def test_no_dtc_layout_and_real_frame():
    assert DM1(Lamps()).to_bytes() == bytes.fromhex("00FF00000000FFFF")
    # as broadcast in the real captures (research truck, Navistar: amber lamp on, no DTC)
    assert DM1.from_bytes(bytes.fromhex("00FF00000000FFFF")) == DM1(Lamps(), ())
    d = DM1.from_bytes(bytes.fromhex("40FF00000000FFFF"))
    assert d.lamps == Lamps(mil=1) and d.dtcs == ()
    assert Lamps(amber=LAMP_ON).to_byte() == 0x04


def test_one_dtc_is_one_frame():
    m = DM1(Lamps(amber=1), (DTC(110, 0, 3),))
    frames = dm1_frames(m, sa=0x80)
    assert len(frames) == 1
    cid, data = frames[0]
    assert unpack_id(cid) == (6, PGN_DM1, 0x80, None) and len(data) == 8
    assert data == bytes([0x04, 0xFF, 110, 0, 0, 3, 0xFF, 0xFF])
    assert DM1.from_bytes(data) == m


@settings(max_examples=80, deadline=None)
@given(lamps, st.lists(dtcs, min_size=0, max_size=40, unique_by=lambda d: (d.spn, d.fmi)),
       st.integers(0, 253))
def test_dm1_round_trip_through_bam(lmp, codes, sa):
    m = DM1(lmp, tuple(codes))
    frames = dm1_frames(m, sa)
    r = BamReassembler()
    if len(codes) <= 1:
        assert len(frames) == 1
        assert DM1.from_bytes(frames[0][1]) == m
        return
    size = 2 + 4 * len(codes)
    assert len(frames) == 1 + (size + 6) // 7
    assert unpack_id(frames[0][0]) == (7, PGN_TP_CM, sa, 0xFF)
    assert all(unpack_id(c)[1] == PGN_TP_DT for c, _ in frames[1:])
    done = [r.feed(cid, d, 0.05 * k) for k, (cid, d) in enumerate(frames)]
    assert done[:-1] == [None] * (len(frames) - 1)
    src, pgn, payload = done[-1]
    assert (src, pgn) == (sa, PGN_DM1) and len(payload) == size
    assert DM1.from_bytes(payload) == m
    assert not r.errors


@given(st.binary(min_size=9, max_size=1785), st.integers(0, 253), st.integers(0, 0x3FFFF))
def test_bam_round_trip_any_payload(payload, sa, pgn):
    r = BamReassembler()
    out = [r.feed(c, d, 0.0) for c, d in bam_frames(pgn, payload, sa)]
    assert out[-1] == (sa, pgn, payload)


def test_bam_interleaved_senders_and_broken_transfers():
    a = bam_frames(PGN_DM1, bytes(range(20)), 0x10)
    b = bam_frames(PGN_DM1, bytes(range(30)), 0x20)
    r = BamReassembler()
    results = []
    for k in range(max(len(a), len(b))):
        for fr in (a, b):
            if k < len(fr):
                results.append(r.feed(*fr[k], 0.01 * k))
    done = [x for x in results if x]
    assert sorted(done) == [(0x10, PGN_DM1, bytes(range(20))), (0x20, PGN_DM1, bytes(range(30)))]
    # a lost packet: out of sequence, dropped and counted
    r = BamReassembler()
    for k, fr in enumerate(a):
        if k != 2:
            assert r.feed(*fr, 0.0) is None
    assert r.errors["packet out of sequence"] == 1
    # a pause longer than T1 (750 ms)
    r = BamReassembler()
    for k, fr in enumerate(a):
        assert r.feed(*fr, 0.0 if k < 2 else 2.0) is None
    assert r.errors["timeout"] == 1
    assert r.errors["data packet without announce"] == 2  # the rest of the broken transfer
    # a data packet without an announce, an RTS, a short frame: counted, never fatal
    r = BamReassembler()
    r.feed(*a[1], 3.0)
    r.feed(pack_id(7, PGN_TP_CM, 0x10, 0x00), bytes([16, 20, 0, 3, 3, 0xCA, 0xFE, 0]), 3.0)
    r.feed(a[0][0], b"\x20\x14", 3.0)
    assert r.errors["data packet without announce"] == 1
    assert r.errors["connection-mode transfer (not handled)"] == 1
    assert r.errors["short TP frame"] == 1


def test_bam_bad_sizes():
    with pytest.raises(ValueError):
        bam_frames(PGN_DM1, b"12345678", 0)
    r = BamReassembler()
    # the Navistar capture announces 1785 bytes in 255 packets: a valid size
    assert r.feed(0x18ECFF01, bytes.fromhex("20F906FFFF01FE00"), 0.0) is None
    assert 0x01 in r.sessions
    assert r.feed(0x18ECFF02, bytes.fromhex("2014000AFFCAFE00"), 0.0) is None  # 20 B in 10?
    assert r.errors["bad BAM size"] == 1


def test_dm1_decode_too_short():
    with pytest.raises(DataError):
        DM1.from_bytes(b"\x00\xff")


def test_publisher_periodic_on_change_and_bam_spacing():
    p = DM1Publisher(sa=0x80, period_s=1.0, gap_s=0.05)
    sent = []
    t = 0.0
    while t < 5.0 + 1e-9:
        if abs(t - 1.5) < 1e-9:
            p.set_active([(102, 16)])
        if abs(t - 2.5) < 1e-9:
            p.set_active([(102, 16), (110, 9), (94, 2)])
        if abs(t - 4.0) < 1e-9:
            p.set_active([])
        for f in p.poll(t):
            sent.append((round(t, 3), f))
        t = round(t + 0.01, 3)
    r = BamReassembler()
    msgs = []
    for tt, (cid, data) in sent:
        pgn = unpack_id(cid).pgn
        if pgn == PGN_DM1:
            msgs.append((tt, DM1.from_bytes(data)))
        else:
            done = r.feed(cid, data, tt)
            if done:
                msgs.append((tt, DM1.from_bytes(done[2])))
    times = [tt for tt, _ in msgs]
    # periodic at 0, 1; on change at 1.5; periodic 2.5 coincides with the change; BAM done later
    assert times[:3] == [0.0, 1.0, 1.5]
    assert msgs[2][1].dtcs == (DTC(102, 16, 1),) and msgs[2][1].lamps.amber == LAMP_ON
    three = [m for tt, m in msgs if len(m.dtcs) == 3]
    assert three and {(d.spn, d.fmi) for d in three[0].dtcs} == {(102, 16), (110, 9), (94, 2)}
    # BAM packets 50 ms apart: announce + 2 packets (14 bytes)
    tp = [tt for tt, (cid, _) in sent if unpack_id(cid).pgn in (PGN_TP_CM, PGN_TP_DT)]
    assert tp[:3] == pytest.approx([2.5, 2.55, 2.6])
    # cleared at 4.0: a "no DTC" DM1 at once, amber off
    last = [m for tt, m in msgs if tt >= 4.0]
    assert last[0].dtcs == () and last[0].lamps.amber == 0
    # a message starts (single frame or BAM announce) at least once a second
    starts = [tt for tt, (cid, _) in sent if unpack_id(cid).pgn in (PGN_DM1, PGN_TP_CM)]
    assert starts == pytest.approx([0.0, 1.0, 1.5, 2.5, 3.5, 4.0, 5.0])


def test_publisher_occurrence_counts():
    p = DM1Publisher(sa=1)
    p.set_active([(102, 16)])
    p.set_active([])
    p.set_active([(102, 16)])
    assert p.message.dtcs == (DTC(102, 16, 2),)
    p.set_active([(102, 16)])  # unchanged: no new occurrence
    assert p.message.dtcs[0].oc == 2


def test_dm1_from_real_and_synthetic_recordings(shared_data):
    import numpy as np

    from sfdia.io.canlog import read_can_log
    from sfdia.j1939.dm1 import dm1_from_frames

    p = shared_data / "j1939_truck" / "navistar_maxxforce_candump.log"
    if not p.is_file():
        pytest.skip(f"{p} is absent")
    fr = read_can_log(p)
    found = dm1_from_frames(fr.t, fr.can_id, fr.data, fr.dlc)
    assert len(found) > 30
    assert all(sa == 0x00 for _, sa, _ in found)
    assert found[0][2].lamps.mil == LAMP_ON and found[0][2].dtcs == ()  # 40 FF 00 00 00 00 FF FF
    # a BAM-carried DM1 with three DTCs among other frames
    dm1 = DM1(Lamps(amber=1), (DTC(102, 16), DTC(110, 9), DTC(94, 2)))
    frames = [(0x0CF00400, bytes(8)), *dm1_frames(dm1, sa=0x80)]
    ids = np.array([c for c, _ in frames], dtype=np.uint32)
    data = np.array([list(d) for _, d in frames], dtype=np.uint8)
    got = dm1_from_frames(0.05 * np.arange(len(frames)), ids, data)
    assert len(got) == 1 and got[0][1] == 0x80 and len(got[0][2].dtcs) == 3
