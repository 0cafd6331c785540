"""A small synthetic J1939 bus recording with known values, for the protocol and real-time tests."""

from __future__ import annotations

import math

from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import (
    PGN_AMB,
    PGN_EEC1,
    PGN_EFL_P1,
    PGN_ET1,
    PGN_IC1,
    PGN_TC,
)

# message -> (period s, {spn: value(t)}): known truth of the synthetic log
TRUTH = {
    PGN_EEC1: (0.02, {190: lambda t: 1200.0 + 100.0 * t}),
    PGN_ET1: (1.0, {110: lambda t: 90.0, 175: lambda t: 100.0}),
    PGN_EFL_P1: (0.5, {94: lambda t: 400.0, 100: lambda t: 300.0}),
    PGN_IC1: (0.5, {102: lambda t: 40.0 + 2.0 * math.floor(t), 105: lambda t: 50.0}),
    PGN_AMB: (1.0, {108: lambda t: 98.0, 171: lambda t: 20.0, 172: lambda t: 25.0}),
    PGN_TC: (1.0, {103: lambda t: 60000.0}),
}
T0 = 1_700_000_000.0


def synthetic_messages(duration_s: float = 5.0, sa: int = 0):
    """python-can Messages of a small engine bus, sorted by time."""
    import can

    codec = default_codec()
    out = []
    for pgn, (period, fns) in TRUTH.items():
        k = 0
        while k * period < duration_s:
            t = k * period + 0.001 * (pgn % 7)
            cid, data = codec.encode(pgn, {s: f(t) for s, f in fns.items()}, sa=sa)
            out.append(can.Message(timestamp=T0 + t, arbitration_id=cid, is_extended_id=True,
                                   data=data, channel="can0"))
            k += 1
    out.sort(key=lambda m: m.timestamp)
    return out


