"""The ``[sweep]`` table of a scenario, parsed and checked (:class:`SweepSpec`).

Its own module so that the scenario reader (:mod:`sfdia.evaluation.scenario`) can parse a sweep
without depending on the machinery that runs one (:mod:`sfdia.evaluation.sweep`, which reads
scenarios): the keys and their checks are documented in that module's docstring and in
``docs/evaluation.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.faults import MODES

SWEEP_KEYS = (
    "sensors", "modes", "amplitudes_T_slow", "amplitudes_pct_range", "signs", "onsets",
    "onsets_s", "first_onset_s", "last_onset_s", "window_s", "ramp_s", "ramp_slope", "pulse_s",
    "gap_s", "pulses", "period_s", "max_delay_s", "nominal",
)
#: Modes without an amplitude: one case per onset (no amplitude, no sign).
NO_AMPLITUDE_MODES = ("stuck", "dropout", "open", "short_gnd", "short_supply")
#: Modes whose amplitude has no sign (the noise's standard deviation): one case per amplitude.
UNSIGNED_MODES = ("noise", *NO_AMPLITUDE_MODES)
#: Amplitude units of a sweep: the key that gives them.
UNIT_KEYS = {"T_slow": "amplitudes_T_slow", "pct_range": "amplitudes_pct_range"}

def sweep_error(source: str, key: str, msg: str) -> ConfigError:
    """The one error of a bad sweep: the file, ``sweep.KEY`` and what is wrong."""
    return ConfigError(f"{source}: sweep.{key}: {msg}" if key else f"{source}: sweep: {msg}")


def _number(source: str, key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise sweep_error(source, key, f"expected a finite number, got {v!r}")
    return float(v)


def _list(source: str, key: str, v: Any, allowed: Sequence[str] | None = None) -> list[Any]:
    if not isinstance(v, list):
        hint = f" of {', '.join(allowed)}" if allowed else ""
        raise sweep_error(source, key, f"expected a list{hint}, got {v!r}")
    if not v:
        hint = f"; allowed: {', '.join(allowed)}" if allowed else ""
        raise sweep_error(source, key, f"empty list: give at least one value{hint}")
    seen = set()
    for x in v:
        h = repr(x)
        if h in seen:
            raise sweep_error(source, key, f"{x!r} is given twice")
        seen.add(h)
    return v


@dataclass(frozen=True)
class SweepSpec:
    """A parsed ``[sweep]`` table (see the module docstring); :meth:`from_dict` checks it.

    ``sensors`` None = every monitored sensor of the model; ``unit`` says what ``amplitudes``
    are in (``"T_slow"``: multiples of each sensor's T_slow; ``"pct_range"``: percent of its
    validation range). Either ``onsets`` (a count spread evenly over ``first_onset_s`` ..
    ``last_onset_s``, None = the data's end minus ``window_s``) or ``onsets_s`` is used.
    ``ramp_slope`` (amplitude units per second) sets each ramp's duration to amplitude / slope
    instead of ``ramp_s``. ``max_delay_s`` bounds the delay a detection may take (None: any
    accommodation in the fault's window counts).
    """

    sensors: tuple[str, ...] | None = None
    modes: tuple[str, ...] = ("step",)
    amplitudes: tuple[float, ...] = ()
    unit: str = "T_slow"
    signs: tuple[int, ...] = (1, -1)
    onsets: int | None = 5
    onsets_s: tuple[float, ...] | None = None
    first_onset_s: float = 200.0
    last_onset_s: float | None = None
    window_s: float = 300.0
    ramp_s: float = 100.0
    ramp_slope: float | None = None
    pulse_s: float = 20.0
    gap_s: float = 20.0
    pulses: int = 3
    period_s: float = 10.0
    max_delay_s: float | None = None
    nominal: bool = True
    source: str = field(default="<sweep>", compare=False)

    def __post_init__(self) -> None:
        src = self.source
        for key in ("sensors", "modes", "signs", "onsets_s"):
            v = getattr(self, key)
            if v is not None and len(v) == 0:
                raise sweep_error(src, key, "empty: give at least one value")
        bad = [m for m in self.modes if m not in MODES]
        if bad:
            raise sweep_error(src, "modes", f"unknown mode {bad[0]!r}; allowed: {', '.join(MODES)}")
        if "supply_shift" in self.modes:
            # its amplitude is in volts, not in T_slow nor in % of the range
            raise sweep_error(src, "modes", "supply_shift cannot be swept (its amplitude is in "
                              "volts); give it as a [[fault]] of a scenario")
        if self.unit not in UNIT_KEYS:
            raise sweep_error(src, "unit", f"unknown amplitude unit {self.unit!r}; allowed: "
                        f"{', '.join(UNIT_KEYS)}")
        key = UNIT_KEYS[self.unit]
        need = [m for m in self.modes if m not in NO_AMPLITUDE_MODES]
        if need and not self.amplitudes:
            raise sweep_error(src, key, f"required for mode{'s' if len(need) > 1 else ''} "
                        f"{', '.join(need)}: give amplitudes_T_slow = [...] (multiples of each "
                        "sensor's T_slow) or amplitudes_pct_range = [...] (% of its range); "
                        f"modes without amplitude: {', '.join(NO_AMPLITUDE_MODES)}")
        for a in self.amplitudes:
            if not (math.isfinite(a) and a > 0):
                raise sweep_error(src, key, f"amplitudes must be > 0 (the sign comes from signs), "
                            f"got {a!r}")
        for s in self.signs:
            if s not in (1, -1):
                raise sweep_error(src, "signs", f"expected 1 and/or -1, got {s!r}")
        if self.onsets_s is None:
            if self.onsets is None or isinstance(self.onsets, bool) or self.onsets < 1:
                raise sweep_error(src, "onsets", f"expected a number of onsets >= 1, got {self.onsets!r}")
            if self.last_onset_s is not None and self.last_onset_s < self.first_onset_s:
                raise sweep_error(src, "last_onset_s", f"{self.last_onset_s:g} s is before "
                            f"first_onset_s = {self.first_onset_s:g} s")
        for k in ("window_s", "ramp_s", "pulse_s", "period_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise sweep_error(src, k, f"must be a number of seconds > 0, got {v!r}")
        if not (math.isfinite(self.gap_s) and self.gap_s >= 0):
            raise sweep_error(src, "gap_s", f"must be >= 0 s, got {self.gap_s!r}")
        if isinstance(self.pulses, bool) or not isinstance(self.pulses, int) or self.pulses < 1:
            raise sweep_error(src, "pulses", f"expected an integer >= 1, got {self.pulses!r}")
        if self.ramp_slope is not None and not (math.isfinite(self.ramp_slope)
                                                and self.ramp_slope > 0):
            raise sweep_error(src, "ramp_slope", f"must be > 0 (amplitude units per second), got "
                        f"{self.ramp_slope!r}")
        if self.max_delay_s is not None and not (math.isfinite(self.max_delay_s)
                                                 and self.max_delay_s > 0):
            raise sweep_error(src, "max_delay_s", f"must be a number of seconds > 0, got "
                        f"{self.max_delay_s!r}")

    # --- TOML ---------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<scenario>") -> SweepSpec:
        """Build a spec from a ``[sweep]`` table; every mistake one :class:`ConfigError` naming
        ``source`` and the key (``sweep.<key>``) with the allowed values."""
        if not isinstance(d, Mapping):
            raise sweep_error(source, "", f"expected a [sweep] table of keys ({', '.join(SWEEP_KEYS)})")
        for k in d:
            if k not in SWEEP_KEYS:
                raise sweep_error(source, str(k), f"unknown key; allowed: {', '.join(SWEEP_KEYS)}")
        kw: dict[str, Any] = {"source": source}
        if "sensors" in d:
            v = _list(source, "sensors", d["sensors"])
            for s in v:
                if not isinstance(s, str) or not s:
                    raise sweep_error(source, "sensors", f"expected sensor names, got {s!r}")
            kw["sensors"] = tuple(v)
        if "modes" in d:
            v = _list(source, "modes", d["modes"], MODES)
            for m in v:
                if not isinstance(m, str) or m not in MODES:
                    raise sweep_error(source, "modes", f"unknown mode {m!r}; allowed: {', '.join(MODES)}")
            kw["modes"] = tuple(v)
        given = [u for u, k in UNIT_KEYS.items() if k in d]
        if len(given) == 2:
            raise sweep_error(source, "amplitudes_pct_range", "give either amplitudes_T_slow or "
                        "amplitudes_pct_range, not both")
        if given:
            key = UNIT_KEYS[given[0]]
            vals = [_number(source, key, x) for x in _list(source, key, d[key])]
            for a in vals:
                if a <= 0:
                    raise sweep_error(source, key, f"amplitudes must be > 0 (the sign comes from "
                                f"signs), got {a:g}")
            kw["unit"] = given[0]
            kw["amplitudes"] = tuple(sorted(vals))
        if "signs" in d:
            v = _list(source, "signs", d["signs"], ("1", "-1"))
            for x in v:
                if isinstance(x, bool) or x not in (1, -1):
                    raise sweep_error(source, "signs", f"expected 1 and/or -1, got {x!r}")
            kw["signs"] = tuple(int(x) for x in v)
        if "onsets" in d and "onsets_s" in d:
            raise sweep_error(source, "onsets_s", "give either onsets = N (spread evenly) or "
                        "onsets_s = [...], not both")
        if "onsets_s" in d:
            for k in ("first_onset_s", "last_onset_s"):
                if k in d:
                    raise sweep_error(source, k, "only with onsets = N; onsets_s lists the onsets "
                                "themselves")
            vals = [_number(source, "onsets_s", x) for x in _list(source, "onsets_s", d["onsets_s"])]
            kw["onsets_s"] = tuple(sorted(vals))
            kw["onsets"] = None
        if "onsets" in d:
            n = d["onsets"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise sweep_error(source, "onsets", f"expected a number of onsets >= 1 (or onsets_s = "
                            f"[...] for the times), got {n!r}")
            kw["onsets"] = n
        for k in ("first_onset_s", "last_onset_s", "window_s", "ramp_s", "ramp_slope",
                  "pulse_s", "gap_s", "period_s", "max_delay_s"):
            if k in d:
                kw[k] = _number(source, k, d[k])
        if "ramp_s" in d and "ramp_slope" in d:
            raise sweep_error(source, "ramp_slope", "give either ramp_s (every ramp's duration) or "
                        "ramp_slope (amplitude units per second), not both")
        if "pulses" in d:
            p = d["pulses"]
            if isinstance(p, bool) or not isinstance(p, int):
                raise sweep_error(source, "pulses", f"expected an integer >= 1, got {p!r}")
            kw["pulses"] = p
        if "nominal" in d:
            if not isinstance(d["nominal"], bool):
                raise sweep_error(source, "nominal", f"expected true or false, got {d['nominal']!r}")
            kw["nominal"] = d["nominal"]
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """The spec as a ``[sweep]`` table (what :meth:`from_dict` reads back)."""
        d: dict[str, Any] = {}
        if self.sensors is not None:
            d["sensors"] = list(self.sensors)
        d["modes"] = list(self.modes)
        if self.amplitudes:
            d[UNIT_KEYS[self.unit]] = list(self.amplitudes)
        d["signs"] = list(self.signs)
        if self.onsets_s is not None:
            d["onsets_s"] = list(self.onsets_s)
        else:
            d["onsets"] = self.onsets
            d["first_onset_s"] = self.first_onset_s
            if self.last_onset_s is not None:
                d["last_onset_s"] = self.last_onset_s
        d["window_s"] = self.window_s
        if "ramp" in self.modes:
            if self.ramp_slope is not None:
                d["ramp_slope"] = self.ramp_slope
            else:
                d["ramp_s"] = self.ramp_s
        if "intermittent" in self.modes:
            d.update(pulse_s=self.pulse_s, gap_s=self.gap_s, pulses=self.pulses)
        if "spike" in self.modes:
            d["period_s"] = self.period_s
        if self.max_delay_s is not None:
            d["max_delay_s"] = self.max_delay_s
        d["nominal"] = self.nominal
        return d

    # --- against the model and the data -------------------------------------------------------
    def sensor_list(self, monitored: Sequence[str]) -> list[str]:
        """The sensors swept, checked against the model's monitored sensors."""
        if self.sensors is None:
            return list(monitored)
        for s in self.sensors:
            if s not in monitored:
                raise sweep_error(self.source, "sensors", f"unknown sensor {s!r}: a sweep faults "
                            f"monitored sensors; allowed: {', '.join(monitored)}")
        return list(self.sensors)

    def onset_times(self, span: tuple[float, float]) -> list[float]:
        """The onsets on data that run from ``span[0]`` to ``span[1]`` seconds (checked)."""
        a, b = float(span[0]), float(span[1])
        where = f"the data run from {a:g} s to {b:g} s"
        if self.onsets_s is not None:
            for x in self.onsets_s:
                if not a <= x < b:
                    raise sweep_error(self.source, "onsets_s", f"onset {x:g} s is outside the data: "
                                f"{where}")
            return list(self.onsets_s)
        first = self.first_onset_s
        if not a <= first < b:
            raise sweep_error(self.source, "first_onset_s", f"{first:g} s is outside the data: {where}")
        if self.last_onset_s is not None:
            last = self.last_onset_s
            if not a <= last < b:
                raise sweep_error(self.source, "last_onset_s", f"{last:g} s is outside the data: "
                            f"{where}")
        else:
            last = b - self.window_s
            if self.onsets == 1:
                last = first
            elif last < first:
                raise sweep_error(self.source, "last_onset_s", f"{where}: with window_s = "
                            f"{self.window_s:g} s the last onset would be {last:g} s, before "
                            f"first_onset_s = {first:g} s; give last_onset_s, a shorter "
                            "window_s or an earlier first_onset_s")
        n = int(self.onsets or 1)
        if n == 1:
            return [round(first, 6)]
        return [round(float(x), 6) for x in np.linspace(first, last, n)]


