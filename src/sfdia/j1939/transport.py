"""J1939 transport protocol, broadcast (BAM): messages longer than 8 bytes (SAE J1939-21).

A sender announces with a TP.CM frame (PGN 60416, to the global address)::

    32 (BAM), size LSB, size MSB, number of packets, 0xFF, PGN LSB, PGN, PGN MSB

then sends the packets as TP.DT frames (PGN 60160): sequence number 1..n and 7 data bytes each (the
last padded with 0xFF), 50–200 ms apart. :func:`bam_frames` builds them; :class:`BamReassembler`
collects them per source address and returns each completed message. A broken transfer (a packet
out of sequence, a new announce, more than :data:`T1_S` between packets, an impossible size) is
dropped and counted, never fatal. Connection-mode transfers (RTS/CTS) are not handled (counted).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from sfdia.j1939.ids import GLOBAL_ADDRESS, PGN_TP_CM, PGN_TP_DT, pack_id, pgn_of

BAM = 32
RTS, CTS, EOM_ACK, ABORT = 16, 17, 19, 255
BAM_GAP_S = 0.05  # between data packets: J1939-21 allows 50–200 ms
T1_S = 0.75  # receive timeout between packets of a BAM (J1939-21 T1)
MAX_SIZE = 1785  # 255 packets × 7 bytes


def bam_frames(pgn: int, payload: bytes, sa: int, priority: int = 7) -> list[tuple[int, bytes]]:
    """Announce and data packets of ``payload`` (9..1785 bytes) for ``pgn`` from ``sa``."""
    size = len(payload)
    if not 9 <= size <= MAX_SIZE:
        raise ValueError(f"BAM carries 9..{MAX_SIZE} bytes, got {size}")
    n = (size + 6) // 7
    cm = bytes([BAM, size & 0xFF, size >> 8, n, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16])
    out = [(pack_id(priority, PGN_TP_CM, sa, GLOBAL_ADDRESS), cm)]
    dt_id = pack_id(priority, PGN_TP_DT, sa, GLOBAL_ADDRESS)
    for k in range(n):
        chunk = payload[7 * k: 7 * k + 7]
        out.append((dt_id, bytes([k + 1]) + chunk + b"\xff" * (7 - len(chunk))))
    return out


@dataclass
class _Session:
    pgn: int
    size: int
    n: int
    t_last: float
    next_seq: int = 1
    data: bytearray = field(default_factory=bytearray)


@dataclass
class BamReassembler:
    """Reassembles BAM transfers from any number of senders. :meth:`feed` every frame."""

    timeout_s: float = T1_S
    sessions: dict[int, _Session] = field(default_factory=dict)
    errors: Counter = field(default_factory=Counter)
    completed: int = 0

    def feed(self, can_id: int, data: bytes, t: float) -> tuple[int, int, bytes] | None:
        """Returns ``(sa, pgn, payload)`` when a transfer completes, else None."""
        pgn = pgn_of(can_id)
        if pgn not in (PGN_TP_CM, PGN_TP_DT):
            return None
        sa = can_id & 0xFF
        da = (can_id >> 8) & 0xFF
        if len(data) < 8:
            self.errors["short TP frame"] += 1
            return None
        s = self.sessions.get(sa)
        if s is not None and t - s.t_last > self.timeout_s:
            self.errors["timeout"] += 1
            del self.sessions[sa]
            s = None
        if pgn == PGN_TP_CM:
            ctrl = data[0]
            if ctrl != BAM or da != GLOBAL_ADDRESS:
                if ctrl in (RTS, CTS, EOM_ACK, ABORT):
                    self.errors["connection-mode transfer (not handled)"] += 1
                else:
                    self.errors["bad TP.CM control byte"] += 1
                return None
            size = data[1] | (data[2] << 8)
            n = data[3]
            if not 9 <= size <= MAX_SIZE or n != (size + 6) // 7:
                self.errors["bad BAM size"] += 1
                self.sessions.pop(sa, None)
                return None
            if s is not None:
                self.errors["new announce aborted a transfer"] += 1
            self.sessions[sa] = _Session(data[5] | (data[6] << 8) | (data[7] << 16), size, n, t)
            return None
        # TP.DT
        if da != GLOBAL_ADDRESS:
            return None  # a connection-mode packet for someone else
        if s is None:
            self.errors["data packet without announce"] += 1
            return None
        if data[0] != s.next_seq:
            self.errors["packet out of sequence"] += 1
            del self.sessions[sa]
            return None
        s.data += bytes(data[1:8])
        s.next_seq += 1
        s.t_last = t
        if s.next_seq > s.n:
            del self.sessions[sa]
            self.completed += 1
            return sa, s.pgn, bytes(s.data[: s.size])
        return None
