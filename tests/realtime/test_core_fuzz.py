"""Garbage on the bus: the validation core keeps running, answers only with well-formed frames,
and samples on time, whatever frames arrive between the real ones (property test)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from j1939.synth import TRUTH, synthetic_messages
from sfdia.j1939.address import (
    PGN_ACKNOWLEDGMENT,
    PGN_ADDRESS_CLAIMED,
    PGN_COMMANDED_ADDRESS,
    PGN_REQUEST,
    J1939Name,
)
from sfdia.j1939.ids import PGN_DM1, PGN_TP_CM, PGN_TP_DT, is_pdu1, pack_id

from .run_support import SA

# a NAME that wins every contest (the address stays, so requests to it are exercised) and one
# that loses half of them to random claims (the address moves)
NAMES = [J1939Name(identity_number=3, function=0, arbitrary_address_capable=False),
         J1939Name(identity_number=4242)]
# the groups the core reads or answers, so that garbage reaches every path, plus any PGN
_PGNS = [*sorted(TRUTH), PGN_ADDRESS_CLAIMED, PGN_REQUEST, PGN_ACKNOWLEDGMENT, PGN_TP_CM,
         PGN_TP_DT, PGN_DM1, PGN_COMMANDED_ADDRESS]

_ids = st.one_of(
    st.builds(lambda p, pgn, sa, da: pack_id(p, pgn, sa, da if is_pdu1(pgn) else None),
              st.integers(0, 7),
              st.sampled_from(_PGNS), st.sampled_from([0, 1, SA, 0xFE, 0xFF, 0x17]),
              st.sampled_from([SA, 0xFF, 0x00, 0x33])),
    st.builds(lambda sa, da: pack_id(6, PGN_REQUEST, sa, da), st.sampled_from([0x17, 0, 0xFE]),
              st.sampled_from([SA, 0xFF])),
    st.integers(0, (1 << 29) - 1),
)
# requests for what the core answers or acts on (DM1, DM2, DM3, DM11, the claim, a group)
_requests = st.tuples(st.floats(0.3, 3.0),
                      st.builds(lambda sa, da: pack_id(6, PGN_REQUEST, sa, da),
                                st.sampled_from([0x17, 0, 0xFE]), st.sampled_from([SA, 0xFF])),
                      st.sampled_from([PGN_DM1, 65227, 65228, 65235, PGN_ADDRESS_CLAIMED,
                                       *TRUTH]).map(lambda p: p.to_bytes(3, "little")))
_garbage = st.lists(st.one_of(
    st.tuples(st.floats(0.3, 3.0), _ids, st.binary(min_size=0, max_size=8)), _requests),
    min_size=1, max_size=80)


def _core(name: J1939Name):
    from sfdia.realtime.monitor import CoreOptions, ValidationCore
    from sfdia.scheme import Scheme

    from .run_support import trained_model

    return ValidationCore(Scheme(trained_model()), options=CoreOptions(claim_name=name))


_REAL = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in synthetic_messages(3.0)]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_garbage, st.sampled_from(NAMES))
def test_core_survives_garbage_frames_and_samples_on_time(garbage, name):
    core = _core(name)
    core.start_claim(None)
    t0 = _REAL[0][0]
    frames = sorted(_REAL + [(t0 + dt, cid, data) for dt, cid, data in garbage],
                    key=lambda f: f[0])
    sent = []
    for t, cid, data in frames:
        sent += core.feed(t, cid, data)
    sent += core.advance(t0 + 3.5)
    for t, cid, data in sent:  # only well-formed frames go out
        assert math.isfinite(t) and 0 <= cid < 1 << 29 and len(data) <= 8
    a = core.claimer.address
    assert (a is None) == core.claimer.lost and (a is None or 0 <= a <= 253)
    # the clock is the bus's: every sample instant from the first frame on was stepped once
    rate = core.scheme.rate_hz
    assert abs(core.steps - (math.floor(3.5 * rate + 1e-9) + 1)) <= 1
    assert len(core.recorder) == core.steps
    V = core.snapshot.V
    assert np.all(np.isfinite(V) | np.isnan(V))  # no inf passed on
