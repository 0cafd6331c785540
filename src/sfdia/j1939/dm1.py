"""DM1, the active diagnostic trouble codes message (PGN 65226), and its periodic publisher.

Layout (SAE J1939-73, see ``docs/j1939.md``): byte 1 lamp status, 2 bits each, most significant
first: malfunction indicator (MIL), red stop, amber warning, protect (00 off, 01 on); byte 2 the
flash status in the same layout (0xFF: not flashing / not available); then 4 bytes per DTC::

    b0 = SPN & 0xFF
    b1 = (SPN >> 8) & 0xFF
    b2 = ((SPN >> 11) & 0xE0) | FMI        # the 3 high SPN bits, the 5-bit FMI
    b3 = (CM << 7) | occurrence_count      # CM = 0 (SPN conversion method 4), count 1..126

With no active DTC the message is ``lamps, FF, 00 00 00 00, FF FF``. Up to one DTC fits the 8
bytes of one frame; more are sent with the BAM transport protocol (:mod:`sfdia.j1939.transport`).

:class:`DM1Publisher` schedules the frames, independent of any bus: once a second and at once when
the set of active DTCs changes (a new set waits for a transfer in progress to finish), with the BAM
data packets spaced :data:`~sfdia.j1939.transport.BAM_GAP_S` apart. Occurrence counts count
inactive -> active transitions of each (SPN, FMI), as J1939-73 defines them.

DM2 (PGN 65227, the *previously active* DTCs: every (SPN, FMI) that was active and is no longer,
with its occurrence count; the same layout, lamps off) is sent on request, through the same queue
(one transport session per sender at a time); DM3 clears that list and its counts
(:meth:`DM1Publisher.clear_previous`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from sfdia.errors import DataError
from sfdia.j1939.ids import PGN_DM1, PGN_DM2, PGN_TP_CM, PGN_TP_DT, pack_id, pgns_of
from sfdia.j1939.transport import BAM_GAP_S, BamReassembler, bam_frames

LAMP_OFF, LAMP_ON, LAMP_RESERVED, LAMP_NA = 0, 1, 2, 3
FLASH_SLOW, FLASH_FAST, FLASH_NA = 0, 1, 3


@dataclass(frozen=True, order=True)
class DTC:
    """A diagnostic trouble code: suspect parameter number, failure mode identifier, count."""

    spn: int
    fmi: int
    oc: int = 1  # occurrence count, 0..126 (127: not available)
    cm: int = 0  # SPN conversion method bit (0 for current J1939-73)

    def __post_init__(self) -> None:
        if not 0 <= self.spn < 1 << 19:
            raise ValueError(f"SPN must be 0..524287, got {self.spn}")
        if not 0 <= self.fmi <= 31:
            raise ValueError(f"FMI must be 0..31, got {self.fmi}")
        if not 0 <= self.oc <= 127:
            raise ValueError(f"occurrence count must be 0..127, got {self.oc}")
        if self.cm not in (0, 1):
            raise ValueError(f"CM must be 0 or 1, got {self.cm}")

    def to_bytes(self) -> bytes:
        s = self.spn
        return bytes([s & 0xFF, (s >> 8) & 0xFF, ((s >> 11) & 0xE0) | self.fmi,
                      (self.cm << 7) | self.oc])

    @classmethod
    def from_bytes(cls, b: bytes) -> DTC:
        spn = b[0] | (b[1] << 8) | ((b[2] & 0xE0) << 11)
        return cls(spn, b[2] & 0x1F, b[3] & 0x7F, b[3] >> 7)


@dataclass(frozen=True)
class Lamps:
    """Lamp (or flash) status: 2 bits each, MIL, red stop, amber warning, protect."""

    mil: int = LAMP_OFF
    red_stop: int = LAMP_OFF
    amber: int = LAMP_OFF
    protect: int = LAMP_OFF

    def to_byte(self) -> int:
        return (self.mil << 6) | (self.red_stop << 4) | (self.amber << 2) | self.protect

    @classmethod
    def from_byte(cls, b: int) -> Lamps:
        return cls((b >> 6) & 3, (b >> 4) & 3, (b >> 2) & 3, b & 3)


FLASH_NONE = Lamps(FLASH_NA, FLASH_NA, FLASH_NA, FLASH_NA)


@dataclass(frozen=True)
class DM1:
    """Content of one DM1 message."""

    lamps: Lamps = Lamps()
    dtcs: tuple[DTC, ...] = ()
    flash: Lamps = FLASH_NONE

    def to_bytes(self) -> bytes:
        """Payload: 8 bytes for up to one DTC, else 2 + 4·n (sent by BAM)."""
        head = bytes([self.lamps.to_byte(), self.flash.to_byte()])
        if not self.dtcs:
            return head + b"\x00\x00\x00\x00\xff\xff"
        body = b"".join(d.to_bytes() for d in self.dtcs)
        out = head + body
        return out + b"\xff" * (8 - len(out)) if len(out) < 8 else out

    @classmethod
    def from_bytes(cls, payload: bytes) -> DM1:
        """Decode a DM1 payload (one frame or reassembled). The "no DTC" placeholder (SPN 0,
        FMI 0) and all-ones padding are not DTCs."""
        if len(payload) < 6:
            raise DataError(f"DM1 payload of {len(payload)} bytes; at least 6 expected")
        lamps, flash = Lamps.from_byte(payload[0]), Lamps.from_byte(payload[1])
        dtcs = []
        for k in range(2, len(payload) - 3, 4):
            b = payload[k: k + 4]
            if b == b"\x00\x00\x00\x00" or b == b"\xff\xff\xff\xff":
                continue
            d = DTC.from_bytes(b)
            if d.spn == 0 and d.fmi == 0:
                continue
            dtcs.append(d)
        return cls(lamps, tuple(dtcs), flash)


def dm1_frames(dm1: DM1, sa: int, priority: int = 6,
               pgn: int = PGN_DM1) -> list[tuple[int, bytes]]:
    """Frames of one DM1 (or of a message of its layout, ``pgn``: DM2): a single frame, or BAM
    announce + data packets for more than one DTC."""
    payload = dm1.to_bytes()
    if len(payload) <= 8:
        return [(pack_id(priority, pgn, sa), payload)]
    return bam_frames(pgn, payload, sa)


@dataclass
class DM1Publisher:
    """Schedules DM1 frames: every ``period_s`` and on change; BAM packets ``gap_s`` apart.

    Feed it the active faults with :meth:`set_active` whenever the scheme's decisions change (or
    every sample: unchanged sets cost nothing) and call :meth:`poll` with the bus clock; it returns
    the frames due, as ``(can_id, data)``."""

    sa: int
    period_s: float = 1.0
    gap_s: float = BAM_GAP_S
    priority: int = 6
    amber_when_active: bool = True  # light the amber warning lamp while any DTC is active
    _active: tuple[tuple[int, int], ...] = field(default=(), init=False)
    _counts: dict[tuple[int, int], int] = field(default_factory=dict, init=False)
    _next_periodic: float | None = field(default=None, init=False)
    _changed: bool = field(default=True, init=False)
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list, init=False)
    _dm2_at: float | None = field(default=None, init=False)  # a DM2 requested, not yet sent
    sent_messages: int = field(default=0, init=False)

    def set_active(self, faults: Iterable[tuple[int, int]]) -> None:
        """Set the active (SPN, FMI) pairs; a change triggers a DM1 at the next :meth:`poll`."""
        new = tuple(sorted(set(faults)))
        if new == self._active:
            return
        for key in set(new) - set(self._active):
            self._counts[key] = min(self._counts.get(key, 0) + 1, 126)
        self._active = new
        self._changed = True

    @property
    def message(self) -> DM1:
        dtcs = tuple(DTC(s, f, self._counts.get((s, f), 1)) for s, f in self._active)
        lamps = Lamps(amber=LAMP_ON if (dtcs and self.amber_when_active) else LAMP_OFF)
        return DM1(lamps, dtcs)

    def request(self) -> None:
        """A Request for DM1 arrived: send it at the next :meth:`poll` (after a transfer in
        progress), as on change."""
        self._changed = True

    @property
    def previous(self) -> DM1:
        """DM2: the previously active DTCs (active once, not now) with their counts."""
        dtcs = tuple(DTC(s, f, n) for (s, f), n in sorted(self._counts.items())
                     if (s, f) not in self._active)
        return DM1(Lamps(), dtcs)

    def request_previous(self, now: float) -> None:
        """A Request for DM2 arrived: queue it (after a transfer in progress)."""
        self._dm2_at = now

    def clear_previous(self) -> int:
        """DM3: forget the previously active DTCs and their counts (the active ones keep
        theirs); returns how many were cleared."""
        gone = [key for key in self._counts if key not in self._active]
        for key in gone:
            del self._counts[key]
        return len(gone)

    @property
    def busy(self) -> bool:
        """True while a BAM transfer is still being sent."""
        return bool(self._queue)

    def poll(self, now: float) -> list[tuple[int, bytes]]:
        """Frames due at ``now`` (seconds on the bus clock)."""
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-9:
            _, cid, data = self._queue.pop(0)
            out.append((cid, data))
        if self._queue:
            return out  # a transfer in progress finishes before the next message starts
        if self._dm2_at is not None:
            self._dm2_at = None
            frames = dm1_frames(self.previous, self.sa, self.priority, PGN_DM2)
            out.append(frames[0])
            self._queue = [(now + k * self.gap_s, cid, d) for k, (cid, d) in
                           enumerate(frames[1:], start=1)]
            if self._queue:
                return out
        due = self._next_periodic is None or now >= self._next_periodic - 1e-9
        if self._changed or due:
            frames = dm1_frames(self.message, self.sa, self.priority)
            out.append(frames[0])
            self._queue = [(now + k * self.gap_s, cid, d) for k, (cid, d) in
                           enumerate(frames[1:], start=1)]
            self._changed = False
            self._next_periodic = now + self.period_s
            self.sent_messages += 1
        return out


def dm1_from_frames(
    t, can_id, data, dlc=None, reassembler=None
) -> list[tuple[float, int, DM1]]:
    """Every DM1 in a recording, single-frame or BAM: ``(time, source address, DM1)``.

    ``t``, ``can_id``, ``data`` (``(n, 8)`` bytes) and ``dlc`` as in
    :class:`sfdia.io.canlog.CanFrames`. Malformed DM1 payloads and broken transfers are skipped
    (the reassembler's ``errors`` count the latter)."""
    import numpy as np

    r = reassembler if reassembler is not None else BamReassembler()
    ids = np.asarray(can_id, dtype=np.uint32)
    pgn = pgns_of(ids)
    sel = np.flatnonzero((pgn == PGN_DM1) | (pgn == PGN_TP_CM) | (pgn == PGN_TP_DT))
    out = []
    for i in sel:
        n = int(dlc[i]) if dlc is not None else 8
        payload = bytes(data[i, :n])
        cid = int(ids[i])
        if pgn[i] == PGN_DM1:
            got: tuple[int, int, bytes] | None = (cid & 0xFF, PGN_DM1, payload)
        else:
            got = r.feed(cid, payload, float(t[i]))
        if got is None or got[1] != PGN_DM1:
            continue
        try:
            out.append((float(t[i]), got[0], DM1.from_bytes(got[2])))
        except DataError:
            continue
    return out
