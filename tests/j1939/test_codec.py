"""The J1939 codec: round trips for every parameter, error / not-available rules, batch equals
stream."""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.j1939.codec import J1939Codec, Reason, default_codec, load_parameters
from sfdia.j1939.ids import pack_id

CODEC = default_codec()
PARAMS = CODEC.parameters

# the table of docs/j1939.md (the seed's signals): spn -> (pgn, first byte 1-based, bytes,
# resolution, offset)
SEED_TABLE = {
    190: (61444, 4, 2, 0.125, 0), 110: (65262, 1, 1, 1, -40), 175: (65262, 3, 2, 0.03125, -273),
    94: (65263, 1, 1, 4, 0), 100: (65263, 4, 1, 4, 0), 102: (65270, 2, 1, 2, 0),
    105: (65270, 3, 1, 1, -40), 172: (65269, 6, 1, 1, -40), 171: (65269, 4, 2, 0.03125, -273),
    108: (65269, 1, 1, 0.5, 0), 103: (65245, 2, 2, 4, 0),
}
# every parameter of the DBC, from SAE J1939-71 (the table of docs/realtime.md, "The J1939
# database"), in the same layout
TABLE = {
    # EEC1
    512: (61444, 2, 1, 1, -125), 513: (61444, 3, 1, 1, -125), 190: (61444, 4, 2, 0.125, 0),
    2432: (61444, 8, 1, 1, -125),
    # EEC2
    91: (61443, 2, 1, 0.4, 0), 92: (61443, 3, 1, 1, 0), 974: (61443, 4, 1, 0.4, 0),
    29: (61443, 5, 1, 0.4, 0), 3357: (61443, 7, 1, 0.4, 0),
    # EEC3
    514: (65247, 1, 1, 1, -125), 515: (65247, 2, 2, 0.125, 0), 2978: (65247, 5, 1, 1, -125),
    3236: (65247, 6, 2, 0.2, 0),
    # ET1
    110: (65262, 1, 1, 1, -40), 174: (65262, 2, 1, 1, -40), 175: (65262, 3, 2, 0.03125, -273),
    176: (65262, 5, 2, 0.03125, -273), 52: (65262, 7, 1, 1, -40), 1134: (65262, 8, 1, 0.4, 0),
    # ET2
    1135: (65188, 1, 2, 0.03125, -273), 1136: (65188, 3, 2, 0.03125, -273),
    411: (65188, 5, 2, 0.0078125, 0), 412: (65188, 7, 2, 0.03125, -273),
    # EFL_P1
    94: (65263, 1, 1, 4, 0), 22: (65263, 2, 1, 0.05, 0), 98: (65263, 3, 1, 0.4, 0),
    100: (65263, 4, 1, 4, 0), 101: (65263, 5, 2, 0.0078125, -250), 109: (65263, 7, 1, 2, 0),
    111: (65263, 8, 1, 0.4, 0),
    # EFL_P2
    164: (65243, 1, 2, 0.00390625, 0), 157: (65243, 3, 2, 0.00390625, 0),
    156: (65243, 5, 2, 0.00390625, 0), 1349: (65243, 7, 2, 0.00390625, 0),
    # IC1
    81: (65270, 1, 1, 0.5, 0), 102: (65270, 2, 1, 2, 0), 105: (65270, 3, 1, 1, -40),
    106: (65270, 4, 1, 2, 0), 107: (65270, 5, 1, 0.05, 0), 173: (65270, 6, 2, 0.03125, -273),
    112: (65270, 8, 1, 0.5, 0),
    # LFE
    183: (65266, 1, 2, 0.05, 0), 184: (65266, 3, 2, 0.001953125, 0),
    185: (65266, 5, 2, 0.001953125, 0), 51: (65266, 7, 1, 0.4, 0), 3673: (65266, 8, 1, 0.4, 0),
    # HOURS
    247: (65253, 1, 4, 0.05, 0), 249: (65253, 5, 4, 1000, 0),
    # LFC
    182: (65257, 1, 4, 0.5, 0), 250: (65257, 5, 4, 0.5, 0),
    # AMB
    108: (65269, 1, 1, 0.5, 0), 170: (65269, 2, 2, 0.03125, -273),
    171: (65269, 4, 2, 0.03125, -273), 172: (65269, 6, 1, 1, -40),
    79: (65269, 7, 2, 0.03125, -273),
    # CCVS
    84: (65265, 2, 2, 0.00390625, 0), 86: (65265, 6, 1, 1, 0),
    # VD
    244: (65248, 1, 4, 0.125, 0), 245: (65248, 5, 4, 0.125, 0),
    # TC
    104: (65245, 1, 1, 4, 0), 103: (65245, 2, 2, 4, 0),
    # EGF1
    2659: (61450, 1, 2, 0.05, 0), 132: (61450, 3, 2, 0.05, 0),
    # EEC7
    27: (64916, 1, 2, 0.0025, 0),
    # EI
    1209: (65170, 2, 2, 0.0078125, -250),
    # VEP1
    114: (65271, 1, 1, 1, -125), 115: (65271, 2, 1, 1, 0), 167: (65271, 3, 2, 0.05, 0),
    168: (65271, 5, 2, 0.05, 0), 158: (65271, 7, 2, 0.05, 0),
    # DD
    80: (65276, 1, 1, 0.4, 0), 96: (65276, 2, 1, 0.4, 0), 95: (65276, 3, 1, 2, 0),
    99: (65276, 4, 1, 0.5, 0), 38: (65276, 7, 1, 0.4, 0),
    # ETC1
    191: (61442, 2, 2, 0.125, 0), 522: (61442, 4, 1, 0.4, 0), 161: (61442, 6, 2, 0.125, 0),
    # ETC2
    524: (61445, 1, 1, 1, -125), 526: (61445, 2, 2, 0.001, 0), 523: (61445, 4, 1, 1, -125),
    # AT1IG1
    3216: (61454, 1, 2, 0.05, -200), 3217: (61454, 3, 2, 0.000514, -12),
    # AT1OG1
    3226: (61455, 1, 2, 0.05, -200), 3227: (61455, 3, 2, 0.000514, -12),
    # AT1IG2
    3241: (64948, 1, 2, 0.03125, -273), 3242: (64948, 3, 2, 0.03125, -273),
    # AT1IMG
    3249: (64946, 1, 2, 0.03125, -273), 3250: (64946, 3, 2, 0.03125, -273),
    3251: (64946, 5, 2, 0.1, 0),
    # AT1OG2
    3245: (64947, 1, 2, 0.03125, -273), 3246: (64947, 3, 2, 0.03125, -273),
    # AT1T1I
    1761: (65110, 1, 1, 0.4, 0), 3031: (65110, 2, 1, 1, -40),
}


def test_dbc_matches_the_table():
    assert {p.spn for p in PARAMS} == set(TABLE)
    assert all(TABLE[k] == v for k, v in SEED_TABLE.items())
    for p in PARAMS:
        pgn, byte1, nbytes, res, off = TABLE[p.spn]
        assert (p.pgn, p.start, p.length, p.scale, p.offset) == (pgn, (byte1 - 1) * 8, nbytes * 8,
                                                                 res, off)
    assert CODEC.by_spn[102].pressure_ref == "gauge"
    assert CODEC.by_spn[190].period_s == pytest.approx(0.05)


def test_valid_ranges_from_the_table():
    # upper ends of the ranges in docs/j1939.md
    assert CODEC.by_spn[190].raw_max_valid * 0.125 == pytest.approx(8031.875)
    assert CODEC.by_spn[110].raw_max_valid - 40 == 210
    assert CODEC.by_spn[103].raw_max_valid * 4 == 257020
    assert CODEC.by_spn[94].raw_max_valid * 4 == 1000


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"SPN{p.spn}")
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_every_parameter(p, data):
    raw = data.draw(st.integers(p.raw_min_valid, p.raw_max_valid))
    value = raw * p.scale + p.offset
    sa = data.draw(st.integers(0, 253))
    cid, payload = CODEC.encode(p.pgn, {p.spn: value}, sa=sa)
    dec = {d.spn: d for d in CODEC.decode(cid, payload)}
    assert dec[p.spn].reason == Reason.OK
    assert dec[p.spn].value == value
    # the other parameters of the message were left "not available"
    assert all(d.reason == Reason.NOT_AVAILABLE for s, d in dec.items() if s != p.spn)
    # an arbitrary value decodes to the nearest representable one, clipped to the range
    x = data.draw(st.floats(p.minimum - 100, p.maximum + 100, allow_nan=False))
    cid, payload = CODEC.encode(p.pgn, {p.spn: x}, sa=sa)
    got = {d.spn: d for d in CODEC.decode(cid, payload)}[p.spn].value
    assert got == pytest.approx(min(max(x, p.minimum), p.raw_max_valid * p.scale + p.offset),
                                abs=p.scale / 2 + 1e-9)


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"SPN{p.spn}")
def test_error_not_available_reserved(p):
    nb = p.length // 8
    cases = {
        0xFF << (8 * (nb - 1)): Reason.NOT_AVAILABLE,
        (1 << p.length) - 1: Reason.NOT_AVAILABLE,
        0xFE << (8 * (nb - 1)): Reason.ERROR,
        (0xFE << (8 * (nb - 1))) | ((1 << (8 * (nb - 1))) - 1): Reason.ERROR,
        0xFB << (8 * (nb - 1)): Reason.RESERVED,
        0xFD << (8 * (nb - 1)) | 0x12 * (nb > 1): Reason.RESERVED,
        0xFA << (8 * (nb - 1)): Reason.OK,
    }
    for raw, why in cases.items():
        word = (0xFFFFFFFFFFFFFFFF & ~(p.raw_mask << p.start)) | (raw << p.start)
        payload = word.to_bytes(8, "little")
        d = {x.spn: x for x in CODEC.decode(pack_id(6, p.pgn, 0), payload)}[p.spn]
        assert d.reason == why, hex(raw)
        assert math.isnan(d.value) == (why != Reason.OK)
        arr = CODEC.decode_arrays(np.array([pack_id(6, p.pgn, 0)]),
                                  np.frombuffer(payload, np.uint8).reshape(1, 8))[p.spn]
        assert arr.reason[0] == why
        assert np.isnan(arr.value[0]) == (why != Reason.OK)


def test_generic_dbc_decoder_would_give_numbers():
    # the reason for checking raw values first: cantools scales 0xFF coolant to 215 degC
    db = cantools.database.load_file(str(CODEC_DBC_PATH()), frame_id_mask=0x3FFFF00)
    assert db.get_message_by_frame_id(0x18FEEE00).decode(b"\xff" * 8)["EngineCoolantTemp"] == 215
    assert math.isnan(CODEC.decode(0x18FEEE00, b"\xff" * 8)[0].value)


def CODEC_DBC_PATH():
    from sfdia.j1939.codec import _dbc_path

    return _dbc_path(None)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(CODEC.by_pgn)), st.integers(0, 255),
                          st.binary(min_size=0, max_size=8)), min_size=1, max_size=30))
def test_vectorised_equals_per_frame_and_cantools(frames):
    ids = np.array([pack_id(6, pgn, sa) for pgn, sa, _ in frames], dtype=np.uint32)
    data = np.full((len(frames), 8), 0xFF, np.uint8)
    dlc = np.array([len(b) for *_, b in frames], dtype=np.uint8)
    for i, (*_, b) in enumerate(frames):
        data[i, : len(b)] = np.frombuffer(b, np.uint8)
    arrs = CODEC.decode_arrays(ids, data, dlc)
    db = cantools.database.load_file(str(CODEC_DBC_PATH()), frame_id_mask=0x3FFFF00)
    for spn, a in arrs.items():
        for k, i in enumerate(a.index):
            d = {x.spn: x for x in CODEC.decode(int(ids[i]), frames[i][2])}[spn]
            assert d.reason == a.reason[k]
            assert (math.isnan(d.value) and np.isnan(a.value[k])) or d.value == a.value[k]
            if d.reason == Reason.OK:  # a valid raw value: the same number as cantools
                msg = db.get_message_by_frame_id(int(ids[i]))
                ref = msg.decode(bytes(data[i]), decode_choices=False, scaling=True)
                assert ref[a.parameter.name] == pytest.approx(d.value)


def test_match_by_pgn_from_any_source_and_priority():
    payload = bytes.fromhex("219B9BDD2F000F9B")  # an EEC1 frame of the research truck
    for cid in (0x0CF00400, 0x18F00431, 0x0CF004FE, 0x00F00403):
        d = {x.spn: x for x in CODEC.decode(cid, payload)}
        assert d[190].value == pytest.approx(0x2FDD * 0.125)  # 1531.625 rpm
        # driver's demand, actual and engine demand torque: 0x9B - 125 = 30 %
        assert d[512].value == d[513].value == d[2432].value == 30.0
    assert {x.spn for x in CODEC.decode(0x0CF00300, payload)} == {91, 92, 974, 29, 3357}  # EEC2
    assert CODEC.decode(0x0CFFFF00, payload) == []  # a PGN the database does not have


def test_short_frame_is_missing_with_reason():
    d = {x.spn: x for x in CODEC.decode(0x0CF00400, bytes.fromhex("219B9BDD"))}
    assert d[190].reason == Reason.SHORT_FRAME and math.isnan(d[190].value)  # bytes 4-5
    assert d[513].reason == Reason.OK and d[513].value == 30.0  # byte 3 is there
    assert d[2432].reason == Reason.SHORT_FRAME
    a = CODEC.decode_arrays(np.array([0x0CF00400]), np.full((1, 8), 0x10, np.uint8),
                            np.array([4]))[190]
    assert a.reason[0] == Reason.SHORT_FRAME


def test_standard_frames_never_decode():
    a = CODEC.decode_arrays(np.array([0x0CF00400]), np.zeros((1, 8), np.uint8),
                            extended=np.array([False]))
    assert a[190].index.size == 0


def test_rewrite_in_place_keeps_other_bits():
    payload = bytes.fromhex("FF1761ABCDEF0123")
    out = CODEC.rewrite(0x18FEF600, payload, {102: 100.0})
    assert out == bytes.fromhex("FF3261ABCDEF0123")
    assert CODEC.rewrite(0x18FEF600, payload, {190: 5.0}) == payload  # not in this PGN
    assert CODEC.rewrite(0x18FEF600, payload, {102: float("nan")})[1] == 0xFE  # error indicator
    nav = CODEC.rewrite(0x18FEF600, payload, {102: float("nan")}, missing=Reason.NOT_AVAILABLE)
    assert nav[1] == 0xFF
    assert CODEC.rewrite(0x18FEF600, payload[:3], {102: 100.0}) == bytes.fromhex("FF3261")


def test_encode_keeps_template():
    cid, out = CODEC.encode(65262, {110: 90.0}, sa=0x80, template=bytes.fromhex("84FF40269AFFFFFF"))
    assert out == bytes.fromhex("82FF40269AFFFFFF")
    assert cid == 0x18FEEE80


def test_bad_dbc(tmp_path):
    from sfdia.errors import ConfigError

    with pytest.raises(ConfigError, match="no such DBC"):
        J1939Codec(tmp_path / "none.dbc")
    (tmp_path / "x.dbc").write_text("this is not a dbc")
    with pytest.raises(ConfigError):
        load_parameters(tmp_path / "x.dbc")
    with pytest.raises(ConfigError, match="SPN 999"):
        CODEC.parameter(999)
