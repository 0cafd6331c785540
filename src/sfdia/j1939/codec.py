"""J1939 parameter codec: raw frames <-> engineering values, with J1939's missing-value rules.

The parameters come from a DBC file (by default ``sfdia_j1939.dbc`` in this package, written from
the table in ``docs/j1939.md``); cantools parses it, and sfdia does the decoding itself, because a
generic DBC decoder scales every raw value, so a "not available" coolant byte 0xFF becomes 215 °C.
Here the raw value is checked first (SAE J1939-71 ranges, for a parameter of ``L`` bits, ``L`` a
multiple of 8, by its most significant byte):

==========  ==================  ===========================
top byte    meaning             :class:`Reason`
==========  ==================  ===========================
0x00–0xFA   valid signal        ``OK``
0xFB–0xFD   reserved            ``RESERVED``
0xFE        error indicator     ``ERROR``
0xFF        not available       ``NOT_AVAILABLE``
==========  ==================  ===========================

(for status fields of fewer than 8 bits: all ones = not available, all ones minus one = error).
A valid raw value whose scaled value is outside the DBC's [min, max] is ``RESERVED`` as well, and a
frame too short to hold the parameter gives ``SHORT_FRAME``. Anything but ``OK`` is a missing value
(NaN) with its reason; never a number.

Messages are matched by PGN from any source address. Two decoders share these rules:
:meth:`J1939Codec.decode` for one frame (the live path) and :meth:`J1939Codec.decode_arrays`,
vectorised with NumPy over whole logs (each frame's 8 data bytes read as one little-endian 64-bit
word, a parameter is a shift and a mask of it). :meth:`J1939Codec.encode` /
:meth:`J1939Codec.rewrite` go the other way, for publishing validated values or rewriting them
in place in forwarded frames.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.io.formats import register_bus_source
from sfdia.j1939.ids import pack_id, pgn_of, pgns_of

DEFAULT_DBC = "sfdia_j1939.dbc"


class Reason(enum.IntEnum):
    """Why a value is (or is not) available. Codes are stored as uint8 in arrays."""

    OK = 0
    ERROR = 1  # J1939 error indicator (0xFE / 0xFExx): the sender reports a sensor/circuit fault
    NOT_AVAILABLE = 2  # 0xFF / 0xFFxx: parameter not supported or not available
    RESERVED = 3  # 0xFB–0xFD / 0xFBxx–0xFDxx, or beyond the defined range
    SHORT_FRAME = 4  # the frame's data length does not reach the parameter
    TIMEOUT = 5  # the parameter's message stopped arriving (J1939 FMI 9)
    NO_DATA = 6  # no message carrying the parameter has been seen yet

    @property
    def text(self) -> str:
        return _REASON_TEXT[self]


_REASON_TEXT = {
    Reason.OK: "valid",
    Reason.ERROR: "error indicator",
    Reason.NOT_AVAILABLE: "not available",
    Reason.RESERVED: "reserved / out of range",
    Reason.SHORT_FRAME: "frame too short",
    Reason.TIMEOUT: "message timed out",
    Reason.NO_DATA: "no message yet",
}


@dataclass(frozen=True)
class Parameter:
    """One J1939 parameter (SPN) of a parameter group, little-endian,
    ``value = raw·scale + offset``."""

    name: str
    spn: int
    pgn: int
    start: int  # first bit, 0-based, little-endian (byte b, bit 0 = b·8)
    length: int  # bits
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    message: str
    period_s: float | None = None  # nominal transmission period of its message
    pressure_ref: str = "none"  # "gauge" / "absolute" for pressures whose reference matters
    #: what the value is (DBC attribute ``SignalKind``): "measured" (a sensor), "computed" (the
    #: controller's estimate: torque, load, fuel rate), "counter" (an accumulating total: hours,
    #: distance, fuel used) or "setting" (a set point or selection)
    kind: str = "measured"
    short_name: str = ""  # DBC attribute ``ShortName``: the sensor name ``sfdia config`` gives it

    @property
    def resolution(self) -> float:
        """One raw step in the parameter's unit."""
        return abs(self.scale)

    @property
    def sensor_name(self) -> str:
        """The name of the sensor built from this parameter: its short name, else the signal's."""
        return self.short_name or self.name

    @property
    def n_bytes_needed(self) -> int:
        """Data length code a frame needs to carry this parameter."""
        return (self.start + self.length + 7) // 8

    @property
    def raw_mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_max_valid(self) -> int:
        """Largest raw value that is a valid signal (J1939 range and the DBC's maximum)."""
        if self.length >= 8 and self.length % 8 == 0:
            top = 0xFA << (self.length - 8) | ((1 << (self.length - 8)) - 1)
        else:
            top = self.raw_mask - 2
        by_dbc = math.floor((self.maximum - self.offset) / self.scale + 1e-9)
        return int(max(0, min(top, by_dbc)))

    @property
    def raw_min_valid(self) -> int:
        return int(max(0, math.ceil((self.minimum - self.offset) / self.scale - 1e-9)))

    @property
    def raw_error(self) -> int:
        if self.length >= 8 and self.length % 8 == 0:
            return 0xFE << (self.length - 8) | ((1 << (self.length - 8)) - 1)
        return self.raw_mask - 1

    @property
    def raw_not_available(self) -> int:
        return self.raw_mask

    def classify(self, raw: int) -> Reason:
        """The reason for one raw value (``OK`` if it is a valid signal)."""
        if self.length >= 8 and self.length % 8 == 0:
            top = raw >> (self.length - 8)
            if top == 0xFF:
                return Reason.NOT_AVAILABLE
            if top == 0xFE:
                return Reason.ERROR
        else:
            if raw == self.raw_mask:
                return Reason.NOT_AVAILABLE
            if raw == self.raw_mask - 1:
                return Reason.ERROR
        if raw > self.raw_max_valid or raw < self.raw_min_valid:
            return Reason.RESERVED
        return Reason.OK

    def classify_array(self, raw: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`classify` (uint8 reason codes)."""
        out = np.full(raw.shape, Reason.OK, dtype=np.uint8)
        out[(raw > self.raw_max_valid) | (raw < self.raw_min_valid)] = Reason.RESERVED
        if self.length >= 8 and self.length % 8 == 0:
            top = raw >> np.uint64(self.length - 8)
            out[top == 0xFE] = Reason.ERROR
            out[top == 0xFF] = Reason.NOT_AVAILABLE
        else:
            out[raw == self.raw_mask - 1] = Reason.ERROR
            out[raw == self.raw_mask] = Reason.NOT_AVAILABLE
        return out

    def to_raw(self, value: float, missing: Reason = Reason.ERROR) -> int:
        """Raw value for ``value``, rounded and clipped to the valid range; NaN becomes ``missing``
        (``ERROR`` or ``NOT_AVAILABLE``)."""
        if value is None or not math.isfinite(value):
            return self.raw_not_available if missing == Reason.NOT_AVAILABLE else self.raw_error
        raw = round((value - self.offset) / self.scale)
        return int(min(max(raw, self.raw_min_valid), self.raw_max_valid))


@dataclass(frozen=True)
class Decoded:
    """One parameter of one frame: value (NaN unless ``reason`` is OK)."""

    spn: int
    name: str
    value: float
    reason: Reason


@dataclass
class DecodedArrays:
    """One parameter decoded over a whole log: ``index`` into the log's frames, value, reason
    code."""

    parameter: Parameter
    index: np.ndarray  # int64, frames carrying the parameter's PGN
    value: np.ndarray  # float64, NaN where reason != OK
    reason: np.ndarray  # uint8 Reason codes

    def counts(self) -> dict[str, int]:
        """Number of frames per reason (only non-zero entries, by reason text)."""
        bc = np.bincount(self.reason, minlength=len(Reason))
        return {Reason(i).text: int(n) for i, n in enumerate(bc) if n}


def _dbc_path(dbc: str | Path | None) -> Path:
    if dbc is None:
        res = resources.files("sfdia.j1939") / DEFAULT_DBC
        return Path(str(res))
    p = Path(dbc)
    if not p.is_file():
        raise ConfigError(f"{p}: no such DBC file")
    return p


def _enum_attr(sig, defs: Mapping, name: str, default: str) -> str:
    attrs = sig.dbc.attributes if sig.dbc is not None else {}
    if name not in attrs:
        return default
    v = attrs[name].value
    choices = defs[name].choices if name in defs and defs[name].choices else None
    if isinstance(v, int) and choices:
        return str(choices[v])
    return str(v)


def load_parameters(dbc: str | Path | None = None) -> list[Parameter]:
    """Parameters of a J1939 DBC: every signal with an ``SPN`` attribute, little-endian, unsigned,
    on an extended-id message. Other signals are skipped."""
    import cantools

    path = _dbc_path(dbc)
    try:
        db = cantools.database.load_file(str(path), strict=False)
    except Exception as exc:
        raise ConfigError(f"{path}: not a readable DBC file: {exc}") from None
    defs = db.dbc.attribute_definitions if db.dbc is not None else {}
    params: list[Parameter] = []
    for msg in db.messages:
        if not msg.is_extended_frame:
            continue
        pgn = pgn_of(msg.frame_id & 0x1FFFFFFF)
        period = msg.cycle_time / 1000.0 if msg.cycle_time else None
        for sig in msg.signals:
            spn_attr = sig.dbc.attributes.get("SPN") if sig.dbc is not None else None
            spn = int(spn_attr.value) if spn_attr is not None else 0
            if spn <= 0 or sig.byte_order != "little_endian" or sig.is_signed or sig.is_float:
                continue
            if sig.start + sig.length > 64:
                continue
            params.append(
                Parameter(
                    name=sig.name, spn=spn, pgn=pgn, start=sig.start, length=sig.length,
                    scale=float(sig.scale), offset=float(sig.offset),
                    minimum=float(sig.minimum if sig.minimum is not None else sig.offset),
                    maximum=float(
                        sig.maximum if sig.maximum is not None
                        else sig.offset + sig.scale * ((1 << sig.length) - 1)
                    ),
                    unit=sig.unit or "", message=msg.name, period_s=period,
                    pressure_ref=_enum_attr(sig, defs, "PressureReference", "none"),
                    kind=_enum_attr(sig, defs, "SignalKind", "measured"),
                    short_name=_enum_attr(sig, defs, "ShortName", ""),
                )
            )
    if not params:
        raise ConfigError(
            f"{path}: no little-endian signals with an SPN attribute on J1939 messages"
        )
    return params


class J1939Codec:
    """Decode and encode the parameters of a DBC by PGN. See the module docstring for the rules."""

    def __init__(self, dbc: str | Path | None = None) -> None:
        self.parameters: list[Parameter] = load_parameters(dbc)
        self.by_spn: dict[int, Parameter] = {}
        self.by_pgn: dict[int, list[Parameter]] = {}
        for p in self.parameters:
            if p.spn in self.by_spn:
                raise ConfigError(f"SPN {p.spn} appears twice in the DBC ({p.message}.{p.name})")
            self.by_spn[p.spn] = p
            self.by_pgn.setdefault(p.pgn, []).append(p)

    def parameter(self, spn: int) -> Parameter:
        try:
            return self.by_spn[spn]
        except KeyError:
            raise ConfigError(
                f"SPN {spn} is not in the J1939 database; known SPNs: "
                + ", ".join(str(s) for s in sorted(self.by_spn))
            ) from None

    # --- one frame ---------------------------------------------------------------------------
    def decode(self, can_id: int, data: bytes) -> list[Decoded]:
        """Parameters carried by one frame (empty if its PGN is not in the database)."""
        params = self.by_pgn.get(pgn_of(can_id))
        if not params:
            return []
        n = len(data)
        word = int.from_bytes(bytes(data[:8]), "little")
        out = []
        for p in params:
            if n < p.n_bytes_needed:
                out.append(Decoded(p.spn, p.name, math.nan, Reason.SHORT_FRAME))
                continue
            raw = (word >> p.start) & p.raw_mask
            r = p.classify(raw)
            v = raw * p.scale + p.offset if r == Reason.OK else math.nan
            out.append(Decoded(p.spn, p.name, v, r))
        return out

    def encode(
        self,
        pgn: int,
        values: Mapping[int, float],
        sa: int,
        priority: int = 6,
        template: bytes | None = None,
        missing: Reason = Reason.ERROR,
    ) -> tuple[int, bytes]:
        """Identifier and 8 data bytes of message ``pgn`` from source ``sa`` carrying ``values``
        (by SPN). Parameters not in ``values`` keep the ``template``'s bits, else are "not
        available"; bytes outside every parameter are 0xFF. NaN values are sent as ``missing``."""
        if pgn not in self.by_pgn:
            raise ConfigError(f"PGN {pgn} is not in the J1939 database")
        base = bytes(template) if template is not None else b"\xff" * 8
        return pack_id(priority, pgn, sa), self._write(pgn, base, values, missing, keep=template)

    def rewrite(
        self, can_id: int, data: bytes, values: Mapping[int, float], missing: Reason = Reason.ERROR
    ) -> bytes:
        """``data`` with the parameters in ``values`` (by SPN) replaced, every other bit untouched:
        the gateway's in-place rewrite. SPNs not carried by the frame's PGN are ignored."""
        pgn = pgn_of(can_id)
        if pgn not in self.by_pgn:
            return bytes(data)
        return self._write(pgn, bytes(data), values, missing, keep=data)

    def _write(self, pgn, base: bytes, values, missing, keep) -> bytes:
        n = len(base)
        word = int.from_bytes(base[:8].ljust(8, b"\xff"), "little")
        for p in self.by_pgn[pgn]:
            if p.spn in values:
                raw = p.to_raw(values[p.spn], missing)
            elif keep is not None:
                continue
            else:
                raw = p.raw_not_available
            if p.n_bytes_needed > n:
                continue  # a short forwarded frame cannot carry it; leave the frame as it is
            word = (word & ~(p.raw_mask << p.start)) | (raw << p.start)
        out = word.to_bytes(8, "little")
        return out[: max(n, 0)] if keep is not None else out

    # --- whole logs ---------------------------------------------------------------------------
    def decode_arrays(
        self,
        can_id: np.ndarray,
        data: np.ndarray,
        dlc: np.ndarray | None = None,
        extended: np.ndarray | None = None,
        spns: list[int] | None = None,
    ) -> dict[int, DecodedArrays]:
        """Vectorised decode of many frames: ``can_id`` (n,), ``data`` (n, 8) uint8 (bytes past the
        data length may hold anything), ``dlc`` (n,) and ``extended`` (n,) bool (standard 11-bit
        frames are never J1939). Returns, per SPN (all, or ``spns``), the frames carrying it."""
        ids = np.asarray(can_id, dtype=np.uint32)
        d = np.ascontiguousarray(data, dtype=np.uint8)
        if d.ndim != 2 or d.shape[1] != 8 or d.shape[0] != ids.shape[0]:
            raise DataError(
                f"frame data must be (n, 8) bytes for n={ids.shape[0]} ids; got {d.shape}"
            )
        word = d.view("<u8").reshape(-1)
        pgn = pgns_of(ids)
        if extended is not None:
            pgn = np.where(np.asarray(extended, dtype=bool), pgn, np.uint32(0xFFFFFFFF))
        want = set(spns) if spns is not None else None
        out: dict[int, DecodedArrays] = {}
        for pgn_value, params in self.by_pgn.items():
            params = [p for p in params if want is None or p.spn in want]
            if not params:
                continue
            idx = np.flatnonzero(pgn == pgn_value)
            w = word[idx]
            lens = np.asarray(dlc)[idx] if dlc is not None else None
            for p in params:
                raw = (w >> np.uint64(p.start)) & np.uint64(p.raw_mask)
                reason = p.classify_array(raw)
                if lens is not None:
                    reason[lens < p.n_bytes_needed] = Reason.SHORT_FRAME
                value = raw.astype(np.float64) * p.scale + p.offset
                value[reason != Reason.OK] = np.nan
                out[p.spn] = DecodedArrays(p, idx.astype(np.int64), value, reason)
        return out


@lru_cache(maxsize=4)
def default_codec() -> J1939Codec:
    """The codec of the package's own DBC (parsed once)."""
    return J1939Codec(None)


def mf4_bus_source(spn: int) -> tuple[str, str] | None:
    """The MF4 source of a channel decoded from a CAN log: ``("J1939 PGN 65270 (IC1)", "SPN 102
    decoded by sfdia")`` for an SPN of the package's DBC, None for another."""
    p = default_codec().by_spn.get(int(spn))
    if p is None:
        return None
    return f"J1939 PGN {p.pgn} ({p.message})", f"SPN {spn} decoded by sfdia"


# the table writers know no protocol: the J1939 database names a decoded channel's MF4 source
register_bus_source(mf4_bus_source)
