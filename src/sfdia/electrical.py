"""The electrical layer: sensor transfer functions, voltage-domain failures, out-of-range limits.

An engine controller (EMS) does not read kPa or °C: it reads a voltage at an ADC pin and turns it
into an engineering value with the sensor's transfer function (the seed's rig did the same in its
*Input Conversion* block, and wrote validated values back as voltages in *Output Conversion*,
seed §4.3 and appendix F). Two kinds of sensor are modelled:

* :class:`LinearTransducer`, a ratiometric pressure transducer: ``volts = offset_v + slope_v·value``
  at the nominal supply, the output scaling with the supply actually present;
* :class:`NtcDivider`, an NTC thermistor in a voltage divider with a pull-up resistor inside the
  EMS (seed Figure 8): ``R(T) = r25·exp(β·(1/T − 1/T25))`` (beta model, T in kelvin) and
  ``volts = supply·R / (R + pullup)``: non-linear and falling as the temperature rises.

Both convert both ways (:meth:`to_volts`, :meth:`to_value`), vectorised over NumPy arrays. The ADC
reads 0 V … ``supply_v``: a voltage outside is clipped there, and an NTC at the very rail (an
infinite or zero thermistor resistance) converts as 1 mV from it, so every voltage the ADC can show
has a finite engineering value, as an EMS's conversion table has.

Each transfer function also carries the EMS's **out-of-range limits** ``limits_v = (low, high)``:
a reading whose voltage is below ``low`` or above ``high`` is a circuit fault (J1939 FMI 4,
"voltage below normal or shorted to low source", or FMI 3, "voltage above normal or shorted to high
source"). The seed's engine (V-MAC IV, seed §4.1) flags BP below 0.1 V or above 4.55 V, CT below
0.17 V or above 4.92 V, FP below 0.3 V or above 4.75 V.

The seed gives its calibration only as plots (appendix F, no numbers), so the built-in figures
(:data:`SEED_ELECTRICAL`) are typical ones, chosen so that the seed's limits fall just outside each
sensor's working range (docs/electrical.md lists them):

* BP: 0.5 V at 50 kPa … 4.5 V at 450 kPa absolute (a 0.5–4.5 V ratiometric MAP sensor);
* FP: 0.5 V at 0 kPa … 4.5 V at 1000 kPa (gauge);
* CT: NTC r25 = 2.5 kΩ, β = 3500 K, 1 kΩ pull-up to 5 V: 4.92 V is −40 °C and 0.17 V is 195 °C.

A configuration overrides them per sensor with a ``[sensors.NAME.electrical]`` table
(:func:`electrical_from_dict`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sfdia.errors import ConfigError

#: Kelvin at 0 °C.
T0_K = 273.15
#: How close to a rail an NTC voltage is converted (an open or shorted thermistor has an infinite
#: or zero resistance: the conversion table of an EMS stops somewhere too).
NTC_RAIL_V = 1e-3

#: J1939 FMI for a voltage above normal / shorted to high source, and below normal / to low source.
FMI_VOLTAGE_HIGH, FMI_VOLTAGE_LOW = 3, 4


@dataclass(frozen=True)
class LinearTransducer:
    """A ratiometric linear sensor: ``volts = (offset_v + slope_v·value)·supply/supply_v``.

    ``offset_v`` [V] and ``slope_v`` [V per sensor unit] hold at the nominal supply ``supply_v``.
    ``limits_v``: the EMS's out-of-range limits (None: no check). ``open_v``: the voltage the EMS
    input shows with the signal wire open (its pull-down resistor: 0 V by default).
    """

    offset_v: float
    slope_v: float
    supply_v: float = 5.0
    limits_v: tuple[float, float] | None = None
    open_v: float = 0.0
    kind = "linear"

    def __post_init__(self) -> None:
        _check_common(self, "electrical")
        if not math.isfinite(self.offset_v):
            raise ConfigError(f"electrical.offset_v: must be finite, got {self.offset_v!r}")
        if not (math.isfinite(self.slope_v) and self.slope_v != 0.0):
            raise ConfigError("electrical.slope_v: must be finite and not 0 (the voltage must "
                              f"follow the value), got {self.slope_v!r}")

    def to_volts(self, value: Any, supply: float | None = None) -> np.ndarray:
        """Sensor output [V] for ``value`` (engineering units) at ``supply`` (None: nominal)."""
        v = self.offset_v + self.slope_v * np.asarray(value, dtype=np.float64)
        return v if supply is None else v * (float(supply) / self.supply_v)

    def to_value(self, volts: Any) -> np.ndarray:
        """The engineering value the EMS computes from ``volts`` (clipped to the ADC's 0 … supply)."""
        v = np.clip(np.asarray(volts, dtype=np.float64), 0.0, self.supply_v)
        return (v - self.offset_v) / self.slope_v

    def to_dict(self) -> dict[str, Any]:
        return _common_dict(self, {"kind": "linear", "offset_v": self.offset_v,
                                   "slope_v": self.slope_v})


@dataclass(frozen=True)
class NtcDivider:
    """An NTC thermistor (beta model) between the signal pin and ground, pulled up inside the EMS.

    ``r25_ohm`` is the resistance at ``t_ref_c`` (25 °C by default), ``beta_k`` the β constant [K],
    ``pullup_ohm`` the EMS's pull-up resistor to ``supply_v``. ``open_v``: the voltage with the
    thermistor disconnected (the pull-up lifts the pin to the supply).
    """

    r25_ohm: float
    beta_k: float
    pullup_ohm: float
    supply_v: float = 5.0
    t_ref_c: float = 25.0
    limits_v: tuple[float, float] | None = None
    open_v: float | None = None
    kind = "ntc"

    def __post_init__(self) -> None:
        _check_common(self, "electrical")
        for key in ("r25_ohm", "beta_k", "pullup_ohm"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"electrical.{key}: must be > 0, got {getattr(self, key)!r}")
        if not self.t_ref_c > -T0_K:
            raise ConfigError(f"electrical.t_ref_c: must be above absolute zero, got {self.t_ref_c}")
        if self.open_v is None:
            object.__setattr__(self, "open_v", self.supply_v)

    def resistance(self, value: Any) -> np.ndarray:
        """Thermistor resistance [Ω] at ``value`` °C."""
        tk = np.asarray(value, dtype=np.float64) + T0_K
        return self.r25_ohm * np.exp(self.beta_k * (1.0 / tk - 1.0 / (self.t_ref_c + T0_K)))

    def to_volts(self, value: Any, supply: float | None = None) -> np.ndarray:
        """Divider output [V] at ``value`` °C, the divider fed with ``supply`` (None: nominal)."""
        r = self.resistance(value)
        vs = self.supply_v if supply is None else float(supply)
        return vs * r / (r + self.pullup_ohm)

    def to_value(self, volts: Any) -> np.ndarray:
        """The temperature [°C] the EMS computes from ``volts`` (kept 1 mV inside the rails)."""
        v = np.clip(np.asarray(volts, dtype=np.float64), NTC_RAIL_V, self.supply_v - NTC_RAIL_V)
        r = self.pullup_ohm * v / (self.supply_v - v)
        inv_t = 1.0 / (self.t_ref_c + T0_K) + np.log(r / self.r25_ohm) / self.beta_k
        return 1.0 / inv_t - T0_K

    def to_dict(self) -> dict[str, Any]:
        return _common_dict(self, {"kind": "ntc", "r25_ohm": self.r25_ohm, "beta_k": self.beta_k,
                                   "pullup_ohm": self.pullup_ohm, "t_ref_c": self.t_ref_c})


TransferFunction = LinearTransducer | NtcDivider


def _check_common(tf: Any, where: str) -> None:
    if not (math.isfinite(tf.supply_v) and tf.supply_v > 0):
        raise ConfigError(f"{where}.supply_v: must be a positive voltage, got {tf.supply_v!r}")
    if tf.limits_v is not None:
        lo, hi = tf.limits_v
        if not 0.0 <= lo < hi <= tf.supply_v:
            raise ConfigError(f"{where}.limits_v: expected [low, high] with 0 <= low < high <= "
                              f"supply_v = {tf.supply_v}, got [{lo}, {hi}]")
        object.__setattr__(tf, "limits_v", (float(lo), float(hi)))
    if tf.open_v is not None and not 0.0 <= tf.open_v <= tf.supply_v:
        raise ConfigError(f"{where}.open_v: must be within 0 … supply_v = {tf.supply_v}, "
                          f"got {tf.open_v}")


def _common_dict(tf: Any, d: dict[str, Any]) -> dict[str, Any]:
    d["supply_v"] = tf.supply_v
    d["open_v"] = tf.open_v
    if tf.limits_v is not None:
        d["limits_v"] = list(tf.limits_v)
    return d


def range_codes(tf: TransferFunction, values: Any) -> np.ndarray:
    """Per reading: 0 inside the limits, FMI 3 above the high limit, FMI 4 below the low one.

    ``values`` are the engineering values the EMS converted; NaN (no reading) gives 0. Without
    ``limits_v`` every code is 0.
    """
    vals = np.asarray(values, dtype=np.float64)
    out = np.zeros(vals.shape, dtype=np.int64)
    if tf.limits_v is None:
        return out
    with np.errstate(invalid="ignore", over="ignore"):
        v = tf.to_volts(vals)
    lo, hi = tf.limits_v
    out[v > hi] = FMI_VOLTAGE_HIGH
    out[v < lo] = FMI_VOLTAGE_LOW
    return out


def value_limits(tf: TransferFunction) -> tuple[float, float] | None:
    """The out-of-range voltage limits as an engineering-value interval [low, high] (None: none).

    The transfer functions are monotonic, so "voltage outside ``limits_v``" is "value outside this
    interval" (an NTC's high voltage limit is its low temperature one).
    """
    if tf.limits_v is None:
        return None
    a, b = (float(x) for x in tf.to_value(np.array(tf.limits_v)))
    return (min(a, b), max(a, b))


def describe_code(tf: TransferFunction, value: float, code: int) -> str:
    """One line for a range-check code: the voltage and the limit it crossed."""
    v = float(tf.to_volts(value))
    lo, hi = tf.limits_v or (math.nan, math.nan)
    if code == FMI_VOLTAGE_HIGH:
        return f"voltage above normal ({v:.3f} V > {hi:g} V)"
    return f"voltage below normal ({v:.3f} V < {lo:g} V)"


def range_events(t: Any, codes: Any) -> list[dict[str, Any]]:
    """Runs of equal non-zero codes: ``{"fmi", "start_s", "end_s", "samples"}`` each (``end_s``:
    the first sample back in range, or the last sample's time when the run lasts to the end)."""
    t = np.asarray(t, dtype=np.float64)
    c = np.asarray(codes, dtype=np.int64)
    out: list[dict[str, Any]] = []
    k, n = 0, c.size
    while k < n:
        if c[k] == 0:
            k += 1
            continue
        j = k
        while j < n and c[j] == c[k]:
            j += 1
        out.append({"fmi": int(c[k]), "start_s": float(t[k]),
                    "end_s": float(t[j] if j < n else t[-1]), "samples": int(j - k)})
        k = j
    return out


def range_check(tfs: Mapping[str, TransferFunction], names: Sequence[str], t: Any, S: Any
                ) -> dict[str, list[dict[str, Any]]]:
    """The voltage range check of a recording: per sensor of ``tfs`` (those with ``limits_v``
    that are among ``names``, the columns of ``S``), the :func:`range_events` of its readings."""
    S = np.asarray(S, dtype=np.float64)
    return {n: range_events(t, range_codes(tf, S[:, list(names).index(n)]))
            for n, tf in tfs.items() if n in names and tf.limits_v is not None}


def range_lines(events: Mapping[str, Sequence[Mapping[str, Any]]], *, who: str = "sfdia",
                limit: int = 3) -> list[str]:
    """Console lines of a range check (:func:`range_check`): one per sensor with events, the first
    ``limit`` of them with their FMI and times, then how many more; one line when all is in range."""
    out = []
    for n, evs in events.items():
        if not evs:
            continue
        parts = [f"FMI {e['fmi']} ({'high' if e['fmi'] == FMI_VOLTAGE_HIGH else 'low'}) "
                 f"{e['start_s']:.1f}–{e['end_s']:.1f} s ({e['samples']} samples)"
                 for e in evs[:limit]]
        more = f", and {len(evs) - limit} more" if len(evs) > limit else ""
        out.append(f"voltage out of range ({who}), {n}: " + ", ".join(parts) + more)
    if not out and events:
        out.append(f"voltage range check ({who}): {', '.join(events)} always in range")
    return out


#: The seed's three monitored sensors with typical transfer functions and the seed's EMS limits.
SEED_ELECTRICAL: dict[str, TransferFunction] = {
    "BP": LinearTransducer(offset_v=0.0, slope_v=0.01, limits_v=(0.1, 4.55)),
    "CT": NtcDivider(r25_ohm=2500.0, beta_k=3500.0, pullup_ohm=1000.0, limits_v=(0.17, 4.92)),
    "FP": LinearTransducer(offset_v=0.5, slope_v=0.004, limits_v=(0.3, 4.75)),
}

_LINEAR_KEYS = ("kind", "offset_v", "slope_v", "supply_v", "limits_v", "open_v")
_NTC_KEYS = ("kind", "r25_ohm", "beta_k", "pullup_ohm", "supply_v", "t_ref_c", "limits_v", "open_v")


def electrical_from_dict(d: Mapping[str, Any], where: str = "electrical") -> TransferFunction:
    """A transfer function from a ``[sensors.NAME.electrical]`` table (mistakes named ``where.key``).

    ``kind = "linear"``: ``offset_v``, ``slope_v`` required; ``kind = "ntc"``: ``r25_ohm``,
    ``beta_k``, ``pullup_ohm`` required; both take ``supply_v`` (5), ``limits_v = [low, high]``,
    ``open_v``; ``ntc`` also ``t_ref_c`` (25).
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a table with kind = \"linear\" or \"ntc\"")
    kind = d.get("kind")
    if kind not in ("linear", "ntc"):
        raise ConfigError(f"{where}.kind: required, \"linear\" or \"ntc\", got {kind!r}")
    allowed = _LINEAR_KEYS if kind == "linear" else _NTC_KEYS
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}: unknown key for kind {kind}; allowed: "
                              f"{', '.join(sorted(allowed))}")
    need = ("offset_v", "slope_v") if kind == "linear" else ("r25_ohm", "beta_k", "pullup_ohm")
    kw: dict[str, Any] = {}
    for k in allowed[1:]:
        if k not in d:
            if k in need:
                raise ConfigError(f"{where}.{k}: required for kind {kind}")
            continue
        v = d[k]
        if k == "limits_v":
            if not isinstance(v, list | tuple) or len(v) != 2:
                raise ConfigError(f"{where}.limits_v: expected [low, high] in volts, got {v!r}")
            kw[k] = tuple(_num(f"{where}.limits_v", x) for x in v)
        else:
            kw[k] = _num(f"{where}.{k}", v)
    try:
        return LinearTransducer(**kw) if kind == "linear" else NtcDivider(**kw)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(where + msg[len("electrical"):] if msg.startswith("electrical") else msg) \
            from None


def _num(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{where}: expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def transfer_for(sensor: str, electrical: Mapping[str, TransferFunction] | None = None
                 ) -> TransferFunction:
    """The transfer function of ``sensor``: from ``electrical``, else the built-in seed figures."""
    if electrical and sensor in electrical:
        return electrical[sensor]
    if sensor in SEED_ELECTRICAL:
        return SEED_ELECTRICAL[sensor]
    known = sorted(set(electrical or {}) | set(SEED_ELECTRICAL))
    raise ConfigError(f"sensor {sensor!r} has no electrical transfer function (add a "
                      f"[sensors.{sensor}.electrical] table); known for: {', '.join(known)}")


__all__ = [
    "FMI_VOLTAGE_HIGH",
    "FMI_VOLTAGE_LOW",
    "SEED_ELECTRICAL",
    "LinearTransducer",
    "NtcDivider",
    "TransferFunction",
    "electrical_from_dict",
    "range_codes",
    "transfer_for",
    "value_limits",
]
