"""SAE J1939 identifiers: packing, unpacking and parameter group numbers (PGNs).

A J1939 frame has a 29-bit identifier::

    priority (3) | reserved R (1) | data page DP (1) | PDU format PF (8) | PDU specific PS (8)
    | source address SA (8)

``PGN = R·2^17 + DP·2^16 + PF·2^8 + (PS if PF >= 240 else 0)``. For PF < 240 (PDU1) the PS byte is a
destination address; for PF >= 240 (PDU2) it is part of the PGN (broadcast). Messages are matched by
PGN, never by the full identifier: the same PGN arrives from different source addresses and
priorities. The vectorised :func:`pgns_of` serves the whole-log decoder.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Parameter groups used by sfdia (see docs/j1939.md).
PGN_EEC1 = 61444  # electronic engine controller 1: engine speed
PGN_ET1 = 65262  # engine temperature 1: coolant, oil temperature
PGN_EFL_P1 = 65263  # engine fluid level / pressure 1: fuel delivery, oil pressure
PGN_IC1 = 65270  # inlet / exhaust conditions 1: boost pressure and temperature
PGN_AMB = 65269  # ambient conditions: barometric pressure, air inlet temperature
PGN_TC = 65245  # turbocharger: turbo 1 speed
PGN_DM1 = 65226  # active diagnostic trouble codes
PGN_DM2 = 65227  # previously active diagnostic trouble codes (sent on request)
PGN_DM3 = 65228  # clear previously active DTCs (requested)
PGN_DM11 = 65235  # clear / reset active DTCs (requested)
PGN_TP_CM = 60416  # transport protocol, connection management (BAM announce)
PGN_TP_DT = 60160  # transport protocol, data transfer

GLOBAL_ADDRESS = 0xFF
NULL_ADDRESS = 0xFE
MAX_ID = (1 << 29) - 1


class J1939Id(NamedTuple):
    """An unpacked identifier. ``da`` is the destination address (PDU1) or ``None`` (PDU2)."""

    priority: int
    pgn: int
    sa: int
    da: int | None


def is_pdu1(pgn: int) -> bool:
    """True when the PGN's PDU format byte is below 240, i.e. the PS byte is a destination."""
    return ((pgn >> 8) & 0xFF) < 240


def pgn_of(can_id: int) -> int:
    """PGN of a 29-bit identifier (the PS byte counts only for PDU2 messages)."""
    pf = (can_id >> 16) & 0xFF
    pgn = (can_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if pf < 240 else pgn


def pgns_of(can_ids: np.ndarray) -> np.ndarray:
    """Vectorised :func:`pgn_of` over an array of identifiers (returns uint32)."""
    ids = np.asarray(can_ids, dtype=np.uint32)
    pgn = (ids >> np.uint32(8)) & np.uint32(0x3FFFF)
    pdu1 = ((ids >> np.uint32(16)) & np.uint32(0xFF)) < 240
    return np.where(pdu1, pgn & np.uint32(0x3FF00), pgn).astype(np.uint32)


def pack_id(priority: int, pgn: int, sa: int, da: int | None = None) -> int:
    """Build a 29-bit identifier. ``da`` is the destination of PDU1 PGNs (default: global 0xFF);
    for PDU2 PGNs it must be ``None`` or equal to the PGN's PS byte."""
    if not 0 <= priority <= 7:
        raise ValueError(f"J1939 priority must be 0..7, got {priority}")
    if not 0 <= pgn < (1 << 18):
        raise ValueError(f"PGN must be 0..{(1 << 18) - 1}, got {pgn}")
    if not 0 <= sa <= 0xFF:
        raise ValueError(f"source address must be 0..255, got {sa}")
    if is_pdu1(pgn):
        if pgn & 0xFF:
            raise ValueError(f"PDU1 PGN {pgn} must have a zero PS byte")
        ps = GLOBAL_ADDRESS if da is None else da
        if not 0 <= ps <= 0xFF:
            raise ValueError(f"destination address must be 0..255, got {da}")
    else:
        ps = pgn & 0xFF
        if da is not None and da != ps:
            raise ValueError(f"PGN {pgn} is broadcast (PDU2); it takes no destination address")
    return (priority << 26) | ((pgn & 0x3FF00) << 8) | (ps << 8) | sa


def unpack_id(can_id: int) -> J1939Id:
    """Split a 29-bit identifier into priority, PGN, source and destination address."""
    if not 0 <= can_id <= MAX_ID:
        raise ValueError(f"not a 29-bit identifier: {can_id:#x}")
    pgn = pgn_of(can_id)
    da = (can_id >> 8) & 0xFF if is_pdu1(pgn) else None
    return J1939Id((can_id >> 26) & 0x7, pgn, can_id & 0xFF, da)
