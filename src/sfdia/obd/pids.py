"""SAE J1979 (ISO 15031-5) service 01 PIDs: formulas, sensor names, requests and responses.

A PID's value is computed from its data bytes ``A, B, …`` by the J1979 formula of its kind
(:data:`PIDS`); :meth:`Pid.encode` is the inverse (rounded to the encoding's resolution and
clipped to its range), what a simulated ECU sends. Sensor names of configurations and logs (the
carOBD / Torque upper-case names, python-OBD's names) map to PIDs by :func:`pid_for_sensor`.

Service 01 on ISO 15765-4 (``../shared/docs/obd-live.md``):

* request ``01 PID [PID …]``: one to six PIDs (:func:`request`);
* positive response ``41 PID data [PID data …]``: the PIDs the ECU supports, in any order, each
  followed by its data bytes (:func:`parse_response`; a PID of unknown length cannot be skipped:
  an error);
* negative response ``7F 01 NRC`` (:class:`NegativeResponse`);
* PIDs 0x00, 0x20, 0x40, … answer a 4-byte bitmap of the PIDs supported in the next 32 (bit 7 of
  ``A`` is PID base + 1, bit 0 of ``D`` is base + 32, which says whether the next bitmap PID is
  supported) (:func:`bitmap`, :func:`supported_in`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from sfdia.errors import ConfigError, DataError

SERVICE_01 = 0x01
POSITIVE_01 = 0x41
NEGATIVE = 0x7F
MAX_PIDS_PER_REQUEST = 6  # ISO 15765-4: up to six PIDs in one service 01 request
BITMAP_PIDS = (0x00, 0x20, 0x40, 0x60, 0x80, 0xA0, 0xC0)

#: J1979 / ISO 14229 negative response codes a service 01 request may get
NRC_TEXT = {0x10: "general reject", 0x11: "service not supported",
            0x12: "sub-function not supported", 0x13: "incorrect message length",
            0x21: "busy, repeat request", 0x22: "conditions not correct",
            0x31: "request out of range", 0x78: "response pending"}


class ObdError(DataError):
    """A malformed or unexpected OBD-II message."""


class NegativeResponse(ObdError):
    """``7F 01 NRC``: the ECU refused the request."""

    def __init__(self, nrc: int) -> None:
        self.nrc = nrc
        super().__init__(f"negative response 7F 01 {nrc:02X} "
                         f"({NRC_TEXT.get(nrc, 'unknown code')})")


@dataclass(frozen=True)
class Kind:
    """An encoding: bytes, the formula and its inverse on the raw integer, and the unit."""

    nbytes: int
    unit: str
    scale: float  # value = raw * scale + offset
    offset: float

    def decode(self, data: bytes) -> float:
        raw = int.from_bytes(data[: self.nbytes], "big")
        return raw * self.scale + self.offset

    def encode(self, value: float) -> bytes:
        top = (1 << (8 * self.nbytes)) - 1
        raw = round((value - self.offset) / self.scale) if math.isfinite(value) else 0
        return int(min(max(raw, 0), top)).to_bytes(self.nbytes, "big")

    @property
    def lo(self) -> float:
        return self.offset

    @property
    def hi(self) -> float:
        return ((1 << (8 * self.nbytes)) - 1) * self.scale + self.offset


BYTE = Kind(1, "", 1.0, 0.0)  # A (kPa, km/h)
TEMP = Kind(1, "degC", 1.0, -40.0)  # A − 40
PCT = Kind(1, "%", 100.0 / 255.0, 0.0)  # 100·A/255
TRIM = Kind(1, "%", 100.0 / 128.0, -100.0)  # 100·A/128 − 100
RPM = Kind(2, "rpm", 0.25, 0.0)  # (256·A + B)/4
CAT = Kind(2, "degC", 0.1, -40.0)  # (256·A + B)/10 − 40
VOLT = Kind(2, "V", 0.001, 0.0)  # (256·A + B)/1000
WORD = Kind(2, "", 1.0, 0.0)  # 256·A + B
MAF = Kind(2, "g/s", 0.01, 0.0)  # (256·A + B)/100
ADVANCE = Kind(1, "deg", 0.5, -64.0)  # A/2 − 64
RATIO = Kind(2, "1", 2.0 / 65536.0, 0.0)  # 2/65536 · (256·A + B)


@dataclass(frozen=True)
class Pid:
    """One service 01 PID: number, J1979 name, encoding, unit, and the sensor names it has in
    configurations and logs."""

    pid: int
    title: str
    kind: Kind
    unit: str
    names: tuple[str, ...]

    @property
    def nbytes(self) -> int:
        return self.kind.nbytes

    def decode(self, data: bytes) -> float:
        if len(data) < self.nbytes:
            raise ObdError(f"PID {self.pid:#04x}: {len(data)} data byte(s), expected "
                           f"{self.nbytes}")
        return self.kind.decode(data)

    def encode(self, value: float) -> bytes:
        return self.kind.encode(value)


def _p(pid: int, title: str, kind: Kind, unit: str, *names: str) -> Pid:
    return Pid(pid, title, kind, unit or kind.unit, names)


#: the PIDs sfdia decodes (J1979 formulas); names: carOBD / Torque style, then python-OBD's
PIDS: dict[int, Pid] = {p.pid: p for p in (
    _p(0x04, "calculated engine load", PCT, "%", "ENGINE_LOAD"),
    _p(0x05, "engine coolant temperature", TEMP, "degC", "COOLANT_TEMPERATURE", "COOLANT_TEMP"),
    _p(0x06, "short term fuel trim bank 1", TRIM, "%", "SHORT_TERM_FUEL_TRIM_BANK_1",
       "SHORT_FUEL_TRIM_1"),
    _p(0x07, "long term fuel trim bank 1", TRIM, "%", "LONG_TERM_FUEL_TRIM_BANK_1",
       "LONG_FUEL_TRIM_1"),
    _p(0x0B, "intake manifold absolute pressure", BYTE, "kPa", "INTAKE_MANIFOLD_PRESSURE",
       "INTAKE_PRESSURE"),
    _p(0x0C, "engine speed", RPM, "rpm", "ENGINE_RPM", "RPM"),
    _p(0x0D, "vehicle speed", BYTE, "km/h", "VEHICLE_SPEED", "SPEED"),
    _p(0x0E, "timing advance", ADVANCE, "deg", "TIMING_ADVANCE"),
    _p(0x0F, "intake air temperature", TEMP, "degC", "INTAKE_AIR_TEMP", "INTAKE_TEMP"),
    _p(0x10, "mass air flow rate", MAF, "g/s", "MAF"),
    _p(0x11, "throttle position", PCT, "%", "THROTTLE", "THROTTLE_POS"),
    _p(0x1F, "run time since engine start", WORD, "s", "ENGINE_RUN_TIME", "RUN_TIME"),
    _p(0x2E, "commanded evaporative purge", PCT, "%", "COMMANDED_EVAPORATIVE_PURGE"),
    _p(0x2F, "fuel tank level input", PCT, "%", "FUEL_TANK", "FUEL_LEVEL"),
    _p(0x33, "absolute barometric pressure", BYTE, "kPa", "ABSOLUTE_BAROMETRIC_PRESSURE",
       "BAROMETRIC_PRESSURE"),
    _p(0x3C, "catalyst temperature bank 1 sensor 1", CAT, "degC",
       "CATALYST_TEMPERATURE_BANK1_SENSOR1", "CATALYST_TEMP_B1S1"),
    _p(0x3E, "catalyst temperature bank 1 sensor 2", CAT, "degC",
       "CATALYST_TEMPERATURE_BANK1_SENSOR2", "CATALYST_TEMP_B1S2"),
    _p(0x42, "control module voltage", VOLT, "V", "CONTROL_MODULE_VOLTAGE"),
    _p(0x44, "commanded air-fuel equivalence ratio", RATIO, "1",
       "FUEL_AIR_COMMANDED_EQUIV_RATIO", "COMMANDED_EQUIV_RATIO"),
    _p(0x45, "relative throttle position", PCT, "%", "RELATIVE_THROTTLE_POSITION",
       "RELATIVE_THROTTLE_POS"),
    _p(0x46, "ambient air temperature", TEMP, "degC", "AMBIENT_AIR_TEMP", "AMBIANT_AIR_TEMP"),
    _p(0x47, "absolute throttle position B", PCT, "%", "ABSOLUTE_THROTTLE_B", "THROTTLE_POS_B"),
    _p(0x49, "accelerator pedal position D", PCT, "%", "PEDAL_D", "ACCELERATOR_POS_D"),
    _p(0x4A, "accelerator pedal position E", PCT, "%", "PEDAL_E", "ACCELERATOR_POS_E"),
    _p(0x4C, "commanded throttle actuator", PCT, "%", "COMMANDED_THROTTLE_ACTUATOR",
       "THROTTLE_ACTUATOR"),
    _p(0x5C, "engine oil temperature", TEMP, "degC", "OIL_TEMP"),
)}

_BY_NAME: dict[str, Pid] = {n: p for p in PIDS.values() for n in p.names}


def pid_for_sensor(name: str) -> Pid | None:
    """The PID a sensor name stands for (case-insensitive), or None."""
    return _BY_NAME.get(name.upper())


def pids_for_config(config) -> dict[str, Pid]:
    """Sensor name -> PID for every sensor of a configuration; a :class:`ConfigError` naming the
    sensors that are not OBD-II PIDs sfdia knows."""
    out: dict[str, Pid] = {}
    missing = []
    for s in config.sensors:
        p = pid_for_sensor(s.name)
        if p is None:
            missing.append(s.name)
        else:
            out[s.name] = p
    if missing:
        raise ConfigError(
            f"configuration {config.name!r}: sensor(s) {', '.join(missing)} are not OBD-II "
            f"service 01 PIDs sfdia knows (known names: {', '.join(sorted(_BY_NAME))})")
    return out


def length_of(pid: int) -> int | None:
    """Data bytes of ``pid`` in a response (bitmaps: 4), or None when unknown."""
    if pid in BITMAP_PIDS:
        return 4
    p = PIDS.get(pid)
    return p.nbytes if p is not None else None


def request(pids: Sequence[int]) -> bytes:
    """The service 01 request payload for one to six PIDs (``01 PID …``)."""
    pids = list(pids)
    if not 1 <= len(pids) <= MAX_PIDS_PER_REQUEST:
        raise ValueError(f"a service 01 request asks 1..{MAX_PIDS_PER_REQUEST} PIDs, got "
                         f"{len(pids)}")
    if any(not 0 <= p <= 0xFF for p in pids):
        raise ValueError(f"PIDs are 0..255, got {pids}")
    return bytes([SERVICE_01, *pids])


def parse_request(payload: bytes) -> list[int]:
    """The PIDs of a service 01 request payload (what an ECU reads)."""
    if len(payload) < 2 or payload[0] != SERVICE_01:
        raise ObdError(f"not a service 01 request: {payload.hex(' ')}")
    if len(payload) > 1 + MAX_PIDS_PER_REQUEST:
        raise ObdError(f"a service 01 request asks at most {MAX_PIDS_PER_REQUEST} PIDs: "
                       f"{payload.hex(' ')}")
    return list(payload[1:])


def response(values: Iterable[tuple[int, bytes]]) -> bytes:
    """A positive response payload ``41 PID data …`` from (PID, data) pairs."""
    out = bytearray([POSITIVE_01])
    for pid, data in values:
        out.append(pid)
        out += data
    return bytes(out)


def parse_response(payload: bytes) -> dict[int, bytes]:
    """PID -> data bytes of a positive response; a :class:`NegativeResponse` for ``7F 01 NRC``,
    an :class:`ObdError` for anything malformed (a PID of unknown length, data cut short)."""
    if len(payload) >= 3 and payload[0] == NEGATIVE and payload[1] == SERVICE_01:
        raise NegativeResponse(payload[2])
    if not payload or payload[0] != POSITIVE_01:
        raise ObdError(f"not a service 01 response: {payload.hex(' ') or '(empty)'}")
    out: dict[int, bytes] = {}
    i = 1
    while i < len(payload):
        pid = payload[i]
        n = length_of(pid)
        if n is None:
            raise ObdError(f"response {payload.hex(' ')}: PID {pid:#04x} of unknown length at "
                           f"byte {i}: the rest cannot be read")
        data = payload[i + 1: i + 1 + n]
        if len(data) < n:
            raise ObdError(f"response {payload.hex(' ')}: PID {pid:#04x} has {len(data)} of its "
                           f"{n} data bytes")
        out[pid] = bytes(data)
        i += 1 + n
    if not out:
        raise ObdError("empty service 01 response (41 and no PID)")
    return out


def bitmap(base: int, supported: Iterable[int]) -> bytes:
    """The 4-byte answer to bitmap PID ``base`` (0x00, 0x20, …): bit 7 of the first byte is
    PID base+1, bit 0 of the last base+32."""
    v = 0
    for p in supported:
        if base < p <= base + 32:
            v |= 1 << (32 - (p - base))
    return v.to_bytes(4, "big")


def supported_in(base: int, data: bytes) -> set[int]:
    """The PIDs a bitmap answer to ``base`` says are supported (base+32 included: the next
    bitmap PID)."""
    if len(data) < 4:
        raise ObdError(f"bitmap PID {base:#04x}: {len(data)} data byte(s), expected 4")
    v = int.from_bytes(data[:4], "big")
    return {base + k for k in range(1, 33) if v & (1 << (32 - k))}


def bitmaps_for(supported: Iterable[int]) -> dict[int, bytes]:
    """Every bitmap PID an ECU supporting ``supported`` answers (each one whose range, or a later
    one, holds a supported PID; base+32 set when a later bitmap follows)."""
    sup = set(supported)
    top = max((p for p in sup if p not in BITMAP_PIDS), default=0)
    out: dict[int, bytes] = {}
    for base in BITMAP_PIDS:
        if base > 0 and base >= top:
            break
        more = base + 32 < top
        out[base] = bitmap(base, sup | ({base + 32} if more else set()))
    return out


