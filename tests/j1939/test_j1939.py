"""J1939 identifier packing and PGN extraction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sfdia.j1939.ids import is_pdu1, pack_id, pgn_of, pgns_of, unpack_id

pdu2_pgn = st.builds(lambda dp, pf, ps: dp << 16 | pf << 8 | ps,
                     st.integers(0, 3), st.integers(240, 255), st.integers(0, 255))
pdu1_pgn = st.builds(lambda dp, pf: dp << 16 | pf << 8, st.integers(0, 3), st.integers(0, 239))


@given(st.integers(0, 7), pdu2_pgn, st.integers(0, 255))
def test_pdu2_round_trip(prio, pgn, sa):
    cid = pack_id(prio, pgn, sa)
    assert 0 <= cid < 1 << 29
    assert unpack_id(cid) == (prio, pgn, sa, None)


@given(st.integers(0, 7), pdu1_pgn, st.integers(0, 255), st.integers(0, 255))
def test_pdu1_round_trip(prio, pgn, sa, da):
    cid = pack_id(prio, pgn, sa, da)
    assert unpack_id(cid) == (prio, pgn, sa, da)
    assert is_pdu1(pgn)


@given(st.integers(0, (1 << 29) - 1))
def test_unpack_pack_is_identity(cid):
    prio, pgn, sa, da = unpack_id(cid)
    assert pack_id(prio, pgn, sa, da) == cid
    assert pgns_of(np.array([cid]))[0] == pgn_of(cid)


def test_known_ids():
    # EEC1 from the engine (SA 0), priority 3, as in the real logs
    assert unpack_id(0x0CF00400) == (3, 61444, 0x00, None)
    assert pgn_of(0x18FEEE00) == 65262
    assert pgn_of(0x18FECA31) == 65226  # DM1 from SA 0x31
    assert unpack_id(0x18EC0001) == (6, 60416, 0x01, 0x00)  # TP.CM to DA 0
    assert unpack_id(0x1CECFF00) == (7, 60416, 0x00, 0xFF)  # BAM (global)
    assert pack_id(7, 60160, 0x80) == 0x1CEBFF80


def test_bad_arguments():
    with pytest.raises(ValueError):
        pack_id(8, 61444, 0)
    with pytest.raises(ValueError):
        pack_id(3, 61444, 0, da=5)
    with pytest.raises(ValueError):
        pack_id(6, 60417, 0)
    with pytest.raises(ValueError):
        unpack_id(1 << 29)
