"""Mapping between a sensor configuration and J1939 parameters, with unit conversion.

Each sensor of a :class:`~sfdia.signals.SensorConfig` that has an ``spn`` becomes a
:class:`SensorChannel`: which parameter carries it and how to turn the J1939 value into the sensor's
unit and back. Two conversions matter for the built-in ``hdde9`` configuration:

* SPN 102 (boost) is *gauge* pressure on J1939 (the DBC marks it ``PressureReference = gauge``),
  while a configuration's pressure in ``kPa`` is taken as absolute, as the seed's BP is: the
  barometric pressure (SPN 108) is added when it is known, else :data:`DEFAULT_BARO_KPA`. A sensor
  whose unit is written as gauge (``kPa(g)``, ``kPag``, ``kPa_g``) gets the gauge value unchanged.
* SPN 103 (turbo speed) is in rpm; the configuration's VTS is in rev/s.

The same mapping serves the log converter, the live sampler and the encoder of validated values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sfdia.errors import ConfigError
from sfdia.j1939.codec import J1939Codec, Parameter, default_codec
from sfdia.signals import SensorConfig

DEFAULT_BARO_KPA = 101.3  # standard sea-level atmosphere, used when SPN 108 is not on the bus
SPN_BARO = 108

_ALIASES = {
    "°c": "degC", "degc": "degC", "c": "degC", "deg c": "degC", "k": "K",
    "rpm": "rpm", "1/min": "rpm", "rev/min": "rpm", "rev/s": "rev/s", "rps": "rev/s", "hz": "Hz",
    "krpm": "krpm", "rad/s": "rad/s",
    "kpa": "kPa", "pa": "Pa", "bar": "bar", "mpa": "MPa",
}
_GAUGE_MARKS = ("kpa(g)", "kpag", "kpa_g", "kpa gauge", "kpa g")

# (J1939 unit, sensor unit) -> (scale, offset): sensor = j1939 * scale + offset
_CONVERSIONS: dict[tuple[str, str], tuple[float, float]] = {
    ("rpm", "rpm"): (1.0, 0.0),
    ("rpm", "rev/s"): (1.0 / 60.0, 0.0),
    ("rpm", "Hz"): (1.0 / 60.0, 0.0),
    ("rpm", "krpm"): (1e-3, 0.0),
    ("rpm", "rad/s"): (2.0 * math.pi / 60.0, 0.0),
    ("degC", "degC"): (1.0, 0.0),
    ("degC", "K"): (1.0, 273.15),
    ("kPa", "kPa"): (1.0, 0.0),
    ("kPa", "Pa"): (1000.0, 0.0),
    ("kPa", "MPa"): (1e-3, 0.0),
    ("kPa", "bar"): (0.01, 0.0),
}


def _norm_unit(u: str) -> tuple[str, bool]:
    low = u.strip().lower()
    if low in ("", "1", "-"):  # dimensionless (gear ratio, a count)
        return "1", False
    gauge = low in _GAUGE_MARKS
    if gauge:
        return "kPa", True
    return _ALIASES.get(low, u.strip()), False


@dataclass(frozen=True)
class SensorChannel:
    """One sensor on the bus: ``sensor = (j1939 [+ baro]) * scale + offset``."""

    sensor: str
    index: int  # column in the configuration
    parameter: Parameter
    unit: str
    scale: float
    offset: float
    add_baro: bool

    @property
    def spn(self) -> int:
        return self.parameter.spn

    @property
    def pgn(self) -> int:
        return self.parameter.pgn

    def to_sensor(self, value, baro=DEFAULT_BARO_KPA):
        """J1939 value(s) -> sensor unit (scalars or arrays; NaN stays NaN)."""
        v = value + baro if self.add_baro else value
        return v * self.scale + self.offset

    def to_j1939(self, value, baro=DEFAULT_BARO_KPA):
        """Sensor value(s) -> J1939 value (inverse of :meth:`to_sensor`)."""
        v = (value - self.offset) / self.scale
        return v - baro if self.add_baro else v


@dataclass
class SensorMap:
    """The sensors of a configuration that are carried by J1939 parameters."""

    config: SensorConfig
    channels: list[SensorChannel]
    not_on_bus: list[str] = field(default_factory=list)  # sensors without an SPN
    baro: Parameter | None = None
    baro_default_kpa: float = DEFAULT_BARO_KPA

    @classmethod
    def from_config(
        cls,
        config: SensorConfig,
        codec: J1939Codec | None = None,
        baro_default_kpa: float = DEFAULT_BARO_KPA,
    ) -> SensorMap:
        codec = codec or default_codec()
        chans, off = [], []
        for i, s in enumerate(config.sensors):
            if s.spn is None:
                off.append(s.name)
                continue
            if s.spn not in codec.by_spn:
                raise ConfigError(
                    f"{config.source}: sensors.{s.name}.spn = {s.spn} is not in the J1939 "
                    "database; "
                    f"known SPNs: {', '.join(str(k) for k in sorted(codec.by_spn))}"
                )
            p = codec.by_spn[s.spn]
            j_unit, _ = _norm_unit(p.unit)
            s_unit, s_gauge = _norm_unit(s.unit)
            # the same unit on both sides needs no conversion (%, L/h, kg/h, V, ...)
            conv = (1.0, 0.0) if j_unit == s_unit else _CONVERSIONS.get((j_unit, s_unit))
            if conv is None:
                allowed = sorted({b for a, b in _CONVERSIONS if a == j_unit} | {p.unit or "1"})
                raise ConfigError(
                    f"{config.source}: sensors.{s.name}.unit = {s.unit!r} cannot be converted from "
                    f"SPN {s.spn}'s unit {p.unit!r}; allowed: {', '.join(allowed)}"
                )
            add_baro = p.pressure_ref == "gauge" and not s_gauge
            chans.append(SensorChannel(s.name, i, p, s.unit, conv[0], conv[1], add_baro))
        if not chans:
            raise ConfigError(
                f"{config.source}: no sensor has a J1939 spn; nothing to take from the bus"
            )
        baro = codec.by_spn.get(SPN_BARO)
        return cls(config, chans, off, baro, float(baro_default_kpa))

    @property
    def needs_baro(self) -> bool:
        return any(c.add_baro for c in self.channels)

    @property
    def spns(self) -> list[int]:
        """SPNs to decode: the channels', plus barometric pressure when a gauge conversion needs
        it."""
        out = [c.spn for c in self.channels]
        if self.needs_baro and self.baro is not None and self.baro.spn not in out:
            out.append(self.baro.spn)
        return out

    @property
    def pgns(self) -> list[int]:
        return sorted({self_c.pgn for self_c in self.channels})

    def channel(self, sensor: str) -> SensorChannel:
        for c in self.channels:
            if c.sensor == sensor:
                return c
        raise ConfigError(
            f"sensor {sensor!r} is not on the bus; on the bus: "
            f"{', '.join(c.sensor for c in self.channels)}"
        )

    def baro_or_default(self, baro: np.ndarray | float) -> np.ndarray | float:
        """Measured barometric pressure where finite, else the default."""
        if isinstance(baro, np.ndarray):
            return np.where(np.isfinite(baro), baro, self.baro_default_kpa)
        return baro if baro is not None and math.isfinite(baro) else self.baro_default_kpa
