"""SAE J1939-81 address claiming: the 64-bit NAME and the claim / contention state machine.

Every node that transmits on a J1939 network owns its source address by *claiming* it: it sends
**Address Claimed** (PGN 60928 = 0xEE00, to the global address 0xFF, data = its 8-byte NAME,
little-endian) and waits 250 ms before any other traffic, so a node already holding the address
can contest it. Two claims for the same address are decided by the NAME: the **lower NAME wins**
and re-sends its claim; the loser, if it is *arbitrary address capable*, claims another address
(here the next one not claimed by others in the self-configurable range 128-247, after its
current one, wrapping), otherwise - or when none is free - it sends **Cannot Claim** (Address
Claimed from the null address 0xFE) and stops transmitting. A **Request** (PGN 59904 = 0xEA00,
data = the requested PGN, 3 bytes little-endian) for PGN 60928, to the global address or to our
address, is answered with our claim (or Cannot Claim once we lost).

NAME layout (bit 0 the least significant; J1939-81 §4.1)::

    bits  0-20  identity number (21 bits: serial number, unique per manufacturer)
    bits 21-31  manufacturer code (11 bits, assigned by SAE)
    bits 32-34  ECU instance (3)          bits 35-39  function instance (5)
    bits 40-47  function (8)              bit  48     reserved (0)
    bits 49-55  vehicle system (7)        bits 56-59  vehicle system instance (4)
    bits 60-62  industry group (3)        bit  63     arbitrary address capable

:class:`AddressClaimer` is pure protocol logic on a clock the caller chooses (``sfdia run`` uses
the bus clock, like the rest of :mod:`sfdia.realtime`): it takes received frames and returns the
frames to send, as ``(can_id, data)``. It keeps the addresses claimed by the other nodes
(:attr:`AddressClaimer.others`).

Also from J1939-81: a node that cannot claim answers a Request for the claim with Cannot Claim
after a **pseudo-random delay of 0-153 ms** (0.6 ms × a number 0-255), so that several such nodes,
whose answers all carry the identifier of the null address, do not collide; the frames wait in
the claimer and :meth:`AddressClaimer.due` hands them out when their time comes (the numbers are
drawn from a generator seeded by the NAME: reproducible, different per node). A **Commanded
Address** (PGN 65240 = 0xFED8: the 8-byte NAME of the node addressed, then the new address; 9
bytes, so sent by BAM) with our NAME makes us claim the address commanded, contested like any
claim. What it does not do: a commanded address by a connection-mode (RTS/CTS) transfer, which
:mod:`sfdia.j1939.transport` counts and drops. Requests for the other PGNs are answered by
the node that owns the claimer (:meth:`sfdia.realtime.monitor.ValidationCore.feed`:
DM1 and the validated groups on request, a NACK, :func:`nack_frame`, to a request addressed to
us for anything else).
"""

from __future__ import annotations

import enum
import random
import socket
import zlib
from dataclasses import dataclass

from sfdia.j1939.ids import GLOBAL_ADDRESS, NULL_ADDRESS, PGN_TP_CM, PGN_TP_DT, pack_id, pgn_of
from sfdia.j1939.transport import BamReassembler, bam_frames

PGN_ADDRESS_CLAIMED = 0xEE00  # 60928
PGN_REQUEST = 0xEA00  # 59904
PGN_ACKNOWLEDGMENT = 0xE800  # 59392: ACK / NACK (J1939-21)
PGN_COMMANDED_ADDRESS = 0xFED8  # 65240
CANNOT_CLAIM_DELAY_STEP_S = 0.0006  # × 0..255: the 0-153 ms pseudo-random delay
HOLDOFF_S = 0.25  # J1939-81: wait after a claim before other traffic
SELF_CONFIGURABLE = (128, 247)  # the range an arbitrary-address-capable node may move within

_FIELDS = (  # (name, first bit, width)
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


def default_identity() -> int:
    """A stable 21-bit identity number for this machine (CRC-32 of the host name): two sfdia
    nodes on different machines get different NAMEs without configuration. Set it explicitly
    (``--name-identity``) when several run on one machine."""
    return zlib.crc32(socket.gethostname().encode()) & 0x1FFFFF


@dataclass(frozen=True)
class J1939Name:
    """The 64-bit J1939 NAME (see the module docstring for the layout). ``int(name)`` is its
    value: the lower value has the higher priority in an address contest."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 255
    reserved: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: bool = True

    def __post_init__(self) -> None:
        for field_name, _, width in _FIELDS:
            v = int(getattr(self, field_name))
            if not 0 <= v < (1 << width):
                raise ValueError(f"NAME {field_name} must be 0..{(1 << width) - 1}, got {v}")

    def __int__(self) -> int:
        v = 0
        for field_name, bit, _ in _FIELDS:
            v |= int(getattr(self, field_name)) << bit
        return v

    @property
    def value(self) -> int:
        return int(self)

    def to_bytes(self) -> bytes:
        """The 8 data bytes of Address Claimed (little-endian)."""
        return int(self).to_bytes(8, "little")

    @classmethod
    def from_int(cls, value: int) -> J1939Name:
        if not 0 <= value < 1 << 64:
            raise ValueError(f"a NAME is 64 bits, got {value:#x}")
        kw = {f: (value >> bit) & ((1 << w) - 1) for f, bit, w in _FIELDS}
        kw["arbitrary_address_capable"] = bool(kw["arbitrary_address_capable"])
        return cls(**kw)

    @classmethod
    def from_bytes(cls, data: bytes) -> J1939Name:
        if len(data) != 8:
            raise ValueError(f"a NAME is 8 bytes, got {len(data)}")
        return cls.from_int(int.from_bytes(data, "little"))

    def __str__(self) -> str:
        return f"{int(self):016X}"


class ClaimState(enum.Enum):
    IDLE = "not claimed"
    CLAIMING = "claiming"  # claim sent, within the 250 ms hold-off
    CLAIMED = "claimed"
    LOST = "cannot claim"  # lost the contest, no address left: transmit nothing
    DISABLED = "not claimed (address claiming off)"


def claim_frame(name: J1939Name | int, sa: int, priority: int = 6) -> tuple[int, bytes]:
    """Address Claimed from ``sa`` to the global address (``sa`` 0xFE: Cannot Claim)."""
    value = int(name)
    return pack_id(priority, PGN_ADDRESS_CLAIMED, sa, GLOBAL_ADDRESS), value.to_bytes(8, "little")


def request_frame(pgn: int, sa: int, da: int = GLOBAL_ADDRESS,
                  priority: int = 6) -> tuple[int, bytes]:
    """Request for ``pgn`` (e.g. :data:`PGN_ADDRESS_CLAIMED`) from ``sa`` to ``da``."""
    return pack_id(priority, PGN_REQUEST, sa, da), pgn.to_bytes(3, "little")


ACK, NACK = 0, 1  # control bytes of the Acknowledgment


def ack_frame(pgn: int, requester: int, sa: int, control: int = ACK,
              priority: int = 6) -> tuple[int, bytes]:
    """Acknowledgment (J1939-21, PGN 59392; ``control`` 0 ACK, 1 NACK) of a request for ``pgn``
    from ``requester``, sent from ``sa`` to the global address."""
    data = bytes([control, 0xFF, 0xFF, 0xFF, requester & 0xFF]) + \
        (pgn & 0xFFFFFF).to_bytes(3, "little")
    return pack_id(priority, PGN_ACKNOWLEDGMENT, sa, GLOBAL_ADDRESS), data


def nack_frame(pgn: int, requester: int, sa: int, priority: int = 6) -> tuple[int, bytes]:
    """Negative acknowledgment of a request for ``pgn`` (:func:`ack_frame` with NACK)."""
    return ack_frame(pgn, requester, sa, NACK, priority)


def requested_pgn(data: bytes) -> int | None:
    """The PGN a Request asks for (its first 3 data bytes), or None when it is too short."""
    return int.from_bytes(data[:3], "little") if len(data) >= 3 else None


def commanded_address_frames(name: J1939Name | int, new_address: int, sa: int,
                             priority: int = 6) -> list[tuple[int, bytes]]:
    """Commanded Address (PGN 65240) from ``sa``: the node with NAME ``name`` is to claim
    ``new_address``; 9 bytes, so a BAM announce and two data packets (send them 50-200 ms
    apart)."""
    if not 0 <= new_address <= 253:
        raise ValueError(f"a commanded address must be 0..253, got {new_address}")
    payload = int(name).to_bytes(8, "little") + bytes([new_address])
    return bam_frames(PGN_COMMANDED_ADDRESS, payload, sa, priority)


def is_network_management(can_id: int) -> bool:
    """True for the network-management frames a node answers or forwards to both sides of a
    gateway (Request, Address Claimed, Acknowledgment)."""
    return pgn_of(can_id) in (PGN_ADDRESS_CLAIMED, PGN_REQUEST, PGN_ACKNOWLEDGMENT)


class AddressClaimer:
    """One node's address claim (see the module docstring). Times are the caller's clock.

    ``start(t)`` returns the first claim; ``feed(t, can_id, data)`` every received frame (cheap
    for frames that are not network management) and returns the answers to send;
    ``may_send(t)`` says whether normal traffic is allowed at ``t`` (claimed and the hold-off
    over); ``due(t)`` the delayed answers whose time has come. ``start(None)`` anchors the
    hold-off at the first time fed (a monitor that claims before it has seen the bus clock).
    ``commanded_address=False`` ignores Commanded Address messages."""

    def __init__(self, name: J1939Name, preferred: int, *, holdoff_s: float = HOLDOFF_S,
                 priority: int = 6, span: tuple[int, int] = SELF_CONFIGURABLE,
                 commanded_address: bool = True) -> None:
        if not 0 <= preferred <= 253:
            raise ValueError(f"preferred address must be 0..253, got {preferred}")
        self.name = name
        self.value = int(name)
        self.preferred = int(preferred)
        self.holdoff_s = float(holdoff_s)
        self.priority = int(priority)
        self.span = span
        self.address: int | None = None  # the address claimed (or being claimed)
        self.state = ClaimState.IDLE
        self.others: dict[int, int] = {}  # address -> NAME of the node that claimed it
        self.events: list[tuple[float | None, str]] = []
        self.same_name_claims = 0  # claims of our address with our own NAME (echo or clone)
        self.requests_answered = 0
        self.commands_taken = 0  # Commanded Address messages obeyed
        self._ready_at: float | None = None
        self._anchor = False
        self._rng = random.Random(self.value)  # the Cannot Claim delays, reproducible per NAME
        self._pending: list[tuple[float, tuple[int, bytes]]] = []  # (due time, frame)
        self._tp = BamReassembler() if commanded_address else None

    # --- our side -------------------------------------------------------------------------------
    def _claim(self, t: float | None, sa: int) -> list[tuple[int, bytes]]:
        self.address = sa
        self.state = ClaimState.CLAIMING
        self._anchor = t is None
        self._ready_at = None if t is None else t + self.holdoff_s
        self.events.append((t, f"claiming address {sa:#04x} (NAME {self.name})"))
        return [claim_frame(self.value, sa, self.priority)]

    def start(self, t: float | None = None) -> list[tuple[int, bytes]]:
        """Claim the preferred address; the frames to send now."""
        return self._claim(t, self.preferred)

    def may_send(self, t: float) -> bool:
        """True when normal traffic may be sent at ``t`` under :attr:`address`."""
        if self.state is ClaimState.CLAIMING:
            if self._ready_at is None:
                self._ready_at = t + self.holdoff_s
                self._anchor = False
            if t >= self._ready_at - 1e-9:
                self.state = ClaimState.CLAIMED
                self.events.append((t, f"address {self.address:#04x} claimed"))
        return self.state is ClaimState.CLAIMED

    def due(self, t: float) -> list[tuple[int, bytes]]:
        """The delayed answers (Cannot Claim) due by ``t``, in order."""
        if not self._pending or self._pending[0][0] > t + 1e-12:
            return []
        out = [f for when, f in self._pending if when <= t + 1e-12]
        self._pending = [(when, f) for when, f in self._pending if when > t + 1e-12]
        return out

    @property
    def lost(self) -> bool:
        return self.state is ClaimState.LOST

    def next_free(self, after: int) -> int | None:
        """The next address of the self-configurable range after ``after`` (wrapping) that no
        other node claimed, or None."""
        lo, hi = self.span
        n = hi - lo + 1
        first = after + 1 if lo <= after <= hi else lo
        for k in range(n):
            a = lo + (first - lo + k) % n
            if a not in self.others and not (lo <= after <= hi and a == after):
                return a
        return None

    # --- received frames ------------------------------------------------------------------------
    def feed(self, t: float, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        """A received frame at time ``t``; returns the frames to send in answer."""
        pgn = pgn_of(can_id)
        if self._anchor and self.state is ClaimState.CLAIMING:
            self._ready_at = t + self.holdoff_s
            self._anchor = False
        if pgn == PGN_REQUEST:
            return self._request(t, can_id, data)
        if pgn == PGN_ADDRESS_CLAIMED:
            return self._claimed(t, can_id, data)
        if self._tp is not None and pgn in (PGN_TP_CM, PGN_TP_DT):
            done = self._tp.feed(can_id, data, t)
            if done is not None and done[1] == PGN_COMMANDED_ADDRESS:
                return self._commanded(t, done[0], done[2])
        return []

    def _commanded(self, t: float, by: int, payload: bytes) -> list[tuple[int, bytes]]:
        if len(payload) < 9 or int.from_bytes(payload[:8], "little") != self.value:
            return []  # addressed to another node
        new = payload[8]
        if new > 253:
            self.events.append((t, f"commanded address {new:#04x} from {by:#04x} refused "
                                   "(not 0..253)"))
            return []
        self.commands_taken += 1
        self.events.append((t, f"commanded to address {new:#04x} by {by:#04x}"))
        if new == self.address and self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED):
            return [claim_frame(self.value, new, self.priority)]
        self._pending.clear()  # a Cannot Claim still waiting is void once we claim again
        return self._claim(t, new)

    def _request(self, t: float, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        if requested_pgn(data) != PGN_ADDRESS_CLAIMED:
            return []
        da = (can_id >> 8) & 0xFF
        if self.state is ClaimState.LOST:
            if da != GLOBAL_ADDRESS:
                return []
            self.requests_answered += 1
            delay = CANNOT_CLAIM_DELAY_STEP_S * self._rng.randrange(256)
            self._pending.append((t + delay, claim_frame(self.value, NULL_ADDRESS,
                                                         self.priority)))
            return []
        if self.address is None or self.state not in (ClaimState.CLAIMING, ClaimState.CLAIMED):
            return []
        if da not in (GLOBAL_ADDRESS, self.address):
            return []
        self.requests_answered += 1
        return [claim_frame(self.value, self.address, self.priority)]

    def _claimed(self, t: float, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        if len(data) < 8:
            return []
        sa = can_id & 0xFF
        theirs = int.from_bytes(data[:8], "little")
        # a node that moved (or lost its address) no longer holds its old one
        for a in [a for a, v in self.others.items() if v == theirs and a != sa]:
            del self.others[a]
        if sa == NULL_ADDRESS:
            if theirs != self.value:
                self.events.append((t, f"a node (NAME {theirs:016X}) cannot claim an address"))
            return []
        if sa > 253:
            return []
        if theirs == self.value:  # our own frame echoed, or a node with the same NAME
            if sa == self.address:
                self.same_name_claims += 1
            return []
        if sa != self.address or self.state not in (ClaimState.CLAIMING, ClaimState.CLAIMED):
            self.others[sa] = theirs
            return []
        if self.value < theirs:  # we win: say so again, the other node has to move
            self.events.append((t, f"contest for {sa:#04x} won against NAME {theirs:016X}"))
            return [claim_frame(self.value, sa, self.priority)]
        self.others[sa] = theirs
        self.events.append((t, f"address {sa:#04x} lost to NAME {theirs:016X}"))
        nxt = self.next_free(sa) if self.name.arbitrary_address_capable else None
        if nxt is not None:
            return self._claim(t, nxt)
        self.state = ClaimState.LOST
        self.address = None
        why = "no free address in 128-247" if self.name.arbitrary_address_capable else \
            "not arbitrary address capable"
        self.events.append((t, f"cannot claim an address ({why}): Cannot Claim sent, "
                               "not transmitting"))
        return [claim_frame(self.value, NULL_ADDRESS, self.priority)]

    # --- report ---------------------------------------------------------------------------------
    def summary(self) -> dict:
        """State, address, NAME, the other nodes' claims and the events, for the run summary."""
        return {
            "state": self.state.value,
            "address": self.address,
            "preferred": self.preferred,
            "name": f"{self.value:016X}",
            "others": {f"{a:#04x}": f"{v:016X}" for a, v in sorted(self.others.items())},
            "same_name_claims": self.same_name_claims,
            "requests_answered": self.requests_answered,
            "commanded": self.commands_taken,
            "events": [(t, e) for t, e in self.events[-20:]],
        }


__all__ = [
    "ACK", "CANNOT_CLAIM_DELAY_STEP_S", "HOLDOFF_S", "NACK", "PGN_ACKNOWLEDGMENT",
    "PGN_ADDRESS_CLAIMED", "PGN_COMMANDED_ADDRESS", "PGN_REQUEST", "SELF_CONFIGURABLE",
    "AddressClaimer", "ClaimState", "J1939Name", "ack_frame", "claim_frame",
    "commanded_address_frames", "default_identity", "is_network_management", "nack_frame",
    "request_frame", "requested_pgn",
]
