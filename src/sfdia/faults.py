"""Failure injection: sensor failure modes as pure functions of time.

Following the seed (§3.2, eq. 12–15), a failed sensor reads

    S(t) = Y(t) + F(t − t_f)

where Y is the reading without the failure (true value plus measurement noise) and F the failure
signal starting at the onset t_f. The seed's three modes add F:

* ``step`` (FM1, eq. 13): F = H for t ≥ t_f;
* ``ramp`` (FM2, eq. 14): F = H·(t − t_f)/T_R while t − t_f < T_R, then H;
* ``intermittent`` (FM3, eq. 15): F = H during ``pulses`` pulses of width ``pulse_s`` separated by
  ``gap_s``, the first starting at t_f.

The modes engineers meet in the field go beyond additive ones:

* ``stuck``: the sensor keeps showing its last valid reading at (or before) the onset;
* ``gain``: S = Y·(1 + H), H relative (0.15 = reads 15 % high);
* ``noise``: white Gaussian noise of standard deviation H is added (seeded);
* ``spike``: single-sample spikes of height H, one every ``period_s`` from the onset;
* ``dropout``: the sensor is unavailable, its value missing (NaN).

Electrical modes act on the sensor's voltage, through its transfer function
(:mod:`sfdia.electrical`: the configuration's ``[sensors.NAME.electrical]`` table, else the
built-in figures for BP, CT and FP), and give the engineering value the EMS's conversion computes
from the faulty voltage:

* ``open``: the signal wire is open, the input shows its pull resistor's voltage (``open_v``:
  0 V for the linear transducers, the supply for an NTC divider);
* ``short_gnd`` / ``short_supply``: the signal is shorted to ground (0 V) / to the sensor supply;
* ``supply_shift``: the sensor's supply (its reference) is off by H volts (H = −0.5: 4.5 V instead
  of 5 V) while the EMS converts against its own nominal reference: a ratiometric output, and an
  NTC divider's, scale by (supply + H) / supply.

Every mode is active on [start_s, end_s) (``end_s`` None = to the end: the sensor never heals). An
amplitude is given in sensor units or as ``amplitude_pct_range`` percent of a range passed in
(normally the validation-data range stored with the model, as the seed's H = 50 % of that range).

Several faults, on one or several sensors, are applied in the order given, each to the signal as the
previous ones left it. :func:`inject` works on whole arrays; :class:`FaultInjector` applies the same
faults sample by sample and gives the same numbers (noise included, for the same seed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sfdia.electrical import TransferFunction, transfer_for
from sfdia.errors import ConfigError, DataError

#: Modes acting on the sensor's voltage through its transfer function (sfdia.electrical).
ELECTRICAL_MODES = ("open", "short_gnd", "short_supply", "supply_shift")
MODES = ("step", "ramp", "intermittent", "stuck", "gain", "noise", "spike", "dropout",
         *ELECTRICAL_MODES)
#: Modes that need an amplitude (``supply_shift``: in volts).
AMPLITUDE_MODES = ("step", "ramp", "intermittent", "gain", "noise", "spike", "supply_shift")
#: Extra parameters, and the modes they apply to.
MODE_PARAMS: dict[str, tuple[str, ...]] = {
    "ramp_s": ("ramp",),
    "pulse_s": ("intermittent",),
    "gap_s": ("intermittent",),
    "pulses": ("intermittent",),
    "period_s": ("spike",),
}
#: Seconds after a fault ends during which the scheme's reaction still belongs to it
#: (evaluation.md).
WINDOW_TAIL_S = 10.0

FAULT_KEYS = (
    "sensor", "mode", "start_s", "amplitude", "amplitude_pct_range", "end_s",
    "ramp_s", "pulse_s", "gap_s", "pulses", "period_s",
)


def _err(where: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}.{key}: {msg}" if where else f"{key}: {msg}")


@dataclass(frozen=True)
class Fault:
    """One injected sensor failure (see the module docstring for the modes).

    ``amplitude`` is in sensor units (``gain``: relative); alternatively ``amplitude_pct_range``
    is a percent of the sensor's range, turned into units by :meth:`resolved`.
    """

    sensor: str
    mode: str
    start_s: float
    amplitude: float | None = None
    amplitude_pct_range: float | None = None
    end_s: float | None = None
    ramp_s: float = 100.0
    pulse_s: float = 20.0
    gap_s: float = 20.0
    pulses: int = 3
    period_s: float = 10.0

    def __post_init__(self) -> None:
        _check(self, "fault")

    # --- amplitude ------------------------------------------------------------------------------
    def resolved(self, ranges: Mapping[str, float] | None) -> Fault:
        """The same fault with the amplitude in sensor units (``amplitude_pct_range`` resolved)."""
        if self.amplitude_pct_range is None:
            return self
        if not ranges or self.sensor not in ranges:
            known = ", ".join(sorted(ranges)) if ranges else "none"
            raise ConfigError(
                f"fault on {self.sensor}: amplitude_pct_range needs the range of {self.sensor} "
                f"(the model's validation range); ranges known for: {known}"
            )
        span = float(ranges[self.sensor])
        if not math.isfinite(span) or span <= 0:
            raise ConfigError(f"fault on {self.sensor}: the range of {self.sensor} is {span!r}, "
                              "a positive number is needed for amplitude_pct_range")
        return replace(self, amplitude=self.amplitude_pct_range / 100.0 * span,
                       amplitude_pct_range=None)

    # --- time ---------------------------------------------------------------------------------
    def _intervals(self, horizon: float = math.inf) -> list[tuple[float, float]]:
        """Active intervals [a, b) clipped to ``end_s`` and ``horizon``."""
        stop = min(self.end_s if self.end_s is not None else math.inf, horizon)
        if self.mode != "intermittent":
            return [(self.start_s, stop)] if stop > self.start_s else []
        out = []
        for k in range(self.pulses):
            a = self.start_s + k * (self.pulse_s + self.gap_s)
            b = min(a + self.pulse_s, stop)
            if b > a:
                out.append((a, b))
        return out

    def active_intervals(self, run_end_s: float) -> list[tuple[float, float]]:
        """Where the fault is active, [start, end) in s, clipped to the run (one per pulse)."""
        return self._intervals(run_end_s)

    def fault_end(self, run_end_s: float) -> float:
        """When the fault is over: ``end_s``, the end of the last pulse, or the end of the run."""
        iv = self._intervals(run_end_s)
        return iv[-1][1] if iv else min(self.start_s, run_end_s)

    def window(self, run_end_s: float) -> tuple[float, float]:
        """The fault window [t₀, fault end + 10 s], clipped to the run's end (evaluation.md)."""
        end = self.fault_end(run_end_s)
        return self.start_s, min(end + WINDOW_TAIL_S, run_end_s)

    def to_dict(self) -> dict[str, Any]:
        """The fault as a scenario ``[[fault]]`` table: mode-irrelevant keys left out."""
        d: dict[str, Any] = {"sensor": self.sensor, "mode": self.mode, "start_s": self.start_s}
        if self.amplitude is not None:
            d["amplitude"] = self.amplitude
        if self.amplitude_pct_range is not None:
            d["amplitude_pct_range"] = self.amplitude_pct_range
        for key, modes in MODE_PARAMS.items():
            if self.mode in modes:
                d[key] = getattr(self, key)
        d["end_s"] = self.end_s
        return d

    def to_spec(self) -> str:
        """The command-line shorthand that :func:`parse_fault_spec` reads back to this fault."""
        parts = [self.sensor, self.mode, repr(float(self.start_s))]
        if self.amplitude is not None:
            parts.append(repr(float(self.amplitude)))
        elif self.amplitude_pct_range is not None:
            parts.append(f"{float(self.amplitude_pct_range)!r}%")
        for key, modes in MODE_PARAMS.items():
            if self.mode in modes:
                v = getattr(self, key)
                parts.append(f"{key}={int(v) if key == 'pulses' else repr(float(v))}")
        if self.end_s is not None:
            parts.append(f"end_s={float(self.end_s)!r}")
        return ":".join(parts)


# --- validation
def _num(where: str, key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise _err(where, key, f"expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise _err(where, key, f"expected a finite number, got {v!r}")
    return float(v)


def _check(f: Fault, where: str) -> None:
    if f.mode not in MODES:
        raise _err(where, "mode", f"unknown mode {f.mode!r}; allowed: {', '.join(MODES)}")
    if not isinstance(f.sensor, str) or not f.sensor:
        raise _err(where, "sensor", f"expected a sensor name, got {f.sensor!r}")
    _num(where, "start_s", f.start_s)
    if f.end_s is not None and _num(where, "end_s", f.end_s) <= f.start_s:
        raise _err(where, "end_s", f"must be after start_s = {f.start_s}, got {f.end_s}")
    if f.mode in AMPLITUDE_MODES:
        given = [k for k in ("amplitude", "amplitude_pct_range") if getattr(f, k) is not None]
        if not given:
            unit = {"gain": "relative, e.g. 0.15 for +15 %",
                    "supply_shift": "volts, e.g. -0.5"}.get(f.mode, "sensor units")
            raise _err(where, "amplitude",
                       f"mode {f.mode} needs amplitude ({unit}) or amplitude_pct_range "
                       "(percent of the sensor's range)")
        if len(given) == 2:
            raise _err(where, "amplitude_pct_range",
                       "give either amplitude or amplitude_pct_range, not both")
        if f.mode == "gain" and f.amplitude_pct_range is not None:
            raise _err(where, "amplitude_pct_range",
                       "not for mode gain: its amplitude is relative (0.15 = reads 15 % high)")
        if f.mode == "supply_shift" and f.amplitude_pct_range is not None:
            raise _err(where, "amplitude_pct_range",
                       "not for mode supply_shift: its amplitude is in volts (-0.5 = 4.5 V "
                       "instead of 5 V)")
        val = _num(where, given[0], getattr(f, given[0]))
        if f.mode == "noise" and val < 0:
            raise _err(where, given[0], f"noise standard deviation must be >= 0, got {val}")
        if f.mode == "gain" and val <= -1:
            raise _err(where, "amplitude", f"gain amplitude must be > -1 (a factor 1 + amplitude "
                       f"> 0), got {val}")
    else:
        for k in ("amplitude", "amplitude_pct_range"):
            if getattr(f, k) is not None:
                raise _err(where, k, f"mode {f.mode} takes no amplitude; modes with an amplitude: "
                           f"{', '.join(AMPLITUDE_MODES)}")
    if f.mode == "ramp" and _num(where, "ramp_s", f.ramp_s) <= 0:
        raise _err(where, "ramp_s", f"ramp duration must be > 0 s, got {f.ramp_s}")
    if f.mode == "intermittent":
        if _num(where, "pulse_s", f.pulse_s) <= 0:
            raise _err(where, "pulse_s", f"pulse width must be > 0 s, got {f.pulse_s}")
        if _num(where, "gap_s", f.gap_s) < 0:
            raise _err(where, "gap_s", f"gap between pulses must be >= 0 s, got {f.gap_s}")
        if isinstance(f.pulses, bool) or not isinstance(f.pulses, int | np.integer) or f.pulses < 1:
            raise _err(where, "pulses",
                       f"number of pulses must be an integer >= 1, got {f.pulses!r}")
    if f.mode == "spike" and _num(where, "period_s", f.period_s) <= 0:
        raise _err(where, "period_s", f"spike period must be > 0 s, got {f.period_s}")


def fault_from_dict(d: Mapping[str, Any], where: str = "fault") -> Fault:
    """Build a :class:`Fault` from a ``[[fault]]`` table, every mistake named with ``where.key``.

    Keys of other modes (``ramp_s`` on a step, ...) are accepted and have no effect: the contract's
    own example scenario lists them all on one step fault.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a table of fault keys ({', '.join(FAULT_KEYS)})")
    for k in d:
        if k not in FAULT_KEYS:
            raise _err(where, str(k), f"unknown key; allowed: {', '.join(FAULT_KEYS)}")
    for k in ("sensor", "mode", "start_s"):
        if k not in d:
            extra = f"; allowed: {', '.join(MODES)}" if k == "mode" else ""
            raise _err(where, k, "required" + extra)
    mode = d["mode"]
    if not isinstance(mode, str) or mode not in MODES:
        raise _err(where, "mode", f"unknown mode {mode!r}; allowed: {', '.join(MODES)}")
    kw: dict[str, Any] = {"sensor": d["sensor"], "mode": mode}
    for k in ("start_s", "end_s", "amplitude", "amplitude_pct_range", "ramp_s", "pulse_s", "gap_s",
              "period_s"):
        if k in d and d[k] is not None:
            kw[k] = _num(where, k, d[k])
    if "pulses" in d:
        p = d["pulses"]
        if isinstance(p, bool) or not isinstance(p, int):
            raise _err(where, "pulses", f"number of pulses must be an integer >= 1, got {p!r}")
        kw["pulses"] = p
    if not isinstance(kw["sensor"], str) or not kw["sensor"]:
        raise _err(where, "sensor", f"expected a sensor name, got {kw['sensor']!r}")
    try:
        return Fault(**kw)
    except ConfigError as exc:
        # Re-label the dataclass's own check with the caller's location.
        msg = str(exc)
        raise ConfigError(where + msg[len("fault"):] if msg.startswith("fault.") else msg) from None


def check_sensors(faults: Sequence[Fault], names: Sequence[str], where: str = "fault") -> None:
    """Every fault's sensor must be one of ``names``."""
    for k, f in enumerate(faults):
        if f.sensor not in names:
            label = f"{where}[{k}]" if len(faults) > 1 else where
            raise _err(label, "sensor", f"unknown sensor {f.sensor!r}; allowed: {', '.join(names)}")


def parse_fault_spec(text: str) -> Fault:
    """Parse the command-line shorthand ``SENSOR:MODE:START[:AMPLITUDE][:key=value...]``.

    ``AMPLITUDE`` is in sensor units, or percent of the range with a ``%`` suffix. Examples:
    ``BP:step:200:107.085``, ``CT:ramp:400:5.63:ramp_s=100``, ``BP:step:200:50%``,
    ``FP:intermittent:400:87.5:pulses=3:pulse_s=20:gap_s=20``, ``BP:stuck:200:end_s=300``.
    """
    where = f"fault {text!r}"
    parts = [p.strip() for p in str(text).split(":")]
    if len(parts) < 3 or not all(parts[:3]):
        raise ConfigError(f"{where}: expected SENSOR:MODE:START[:AMPLITUDE][:key=value...], "
                          "e.g. BP:step:200:107.085 or CT:ramp:400:50%:ramp_s=100")
    d: dict[str, Any] = {"sensor": parts[0], "mode": parts[1]}

    def number(key: str, s: str) -> float | int:
        try:
            return int(s) if key == "pulses" else float(s)
        except ValueError:
            kind = "an integer" if key == "pulses" else "a number"
            raise _err(where, key, f"expected {kind}, got {s!r}") from None

    d["start_s"] = number("start_s", parts[2])
    for k, p in enumerate(parts[3:]):
        if "=" in p:
            key, _, val = p.partition("=")
            key = key.strip()
            if key not in FAULT_KEYS or key in ("sensor", "mode"):
                allowed = [x for x in FAULT_KEYS if x not in ("sensor", "mode")]
                raise _err(where, key, f"unknown key; allowed: {', '.join(allowed)}")
            d[key] = number(key, val.strip())
        elif k == 0 and p:
            if p.endswith("%"):
                d["amplitude_pct_range"] = number("amplitude_pct_range", p[:-1])
            else:
                d["amplitude"] = number("amplitude", p)
        else:
            raise ConfigError(f"{where}: unexpected part {p!r}; after the amplitude use key=value")
    return fault_from_dict(d, where)


# --- the failure signals
def _rng(seed: int, k: int) -> np.random.Generator:
    # One independent stream per fault (by its position in the list), so both paths draw alike.
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(k)]))


def _n_spikes_upto(f: Fault, t: np.ndarray) -> np.ndarray:
    """Number of spike instants start_s + j·period_s that are <= t (0 before the onset).

    ``floor`` gives a first guess; the exact comparison then uses the same float expression as the
    streaming path, so both agree to the last sample.
    """
    t = np.asarray(t, dtype=np.float64)
    j = np.floor((t - f.start_s) / f.period_s)
    j = np.where(np.isfinite(j), j, -1.0)
    # Correct the guess by one step either way where rounding misled it.
    j = np.where(f.start_s + (j + 1.0) * f.period_s <= t, j + 1.0, j)
    j = np.where((j >= 0) & (f.start_s + j * f.period_s > t), j - 1.0, j)
    return np.maximum(j + 1.0, 0.0)


def _n_spikes_upto_scalar(f: Fault, t: float) -> float:
    """:func:`_n_spikes_upto` for one time, with the very same float operations (streaming path)."""
    q = (t - f.start_s) / f.period_s
    j = float(math.floor(q)) if math.isfinite(q) else -1.0
    if f.start_s + (j + 1.0) * f.period_s <= t:
        j += 1.0
    if j >= 0 and f.start_s + j * f.period_s > t:
        j -= 1.0
    return max(j + 1.0, 0.0)


def _active_mask(f: Fault, t: np.ndarray) -> np.ndarray:
    m = np.zeros(t.shape, dtype=bool)
    for a, b in f._intervals():
        m |= (t >= a) & (t < b)
    return m


def _resolve_all(faults: Sequence[Fault], ranges: Mapping[str, float] | None) -> list[Fault]:
    out = []
    for f in faults:
        if not isinstance(f, Fault):
            raise ConfigError(f"expected Fault objects, got {type(f).__name__}")
        out.append(f.resolved(ranges))
    return out


def _transfers(faults: Sequence[Fault], electrical: Mapping[str, TransferFunction] | None
               ) -> list[TransferFunction | None]:
    """The transfer function of each electrical fault's sensor (None for the other modes)."""
    out: list[TransferFunction | None] = []
    for f in faults:
        if f.mode not in ELECTRICAL_MODES:
            out.append(None)
            continue
        try:
            tf = transfer_for(f.sensor, electrical)
        except ConfigError as exc:
            raise ConfigError(f"fault on {f.sensor}: mode {f.mode} acts on the voltage; {exc}") \
                from None
        if f.mode == "supply_shift" and not tf.supply_v + float(f.amplitude or 0.0) > 0:
            raise ConfigError(f"fault on {f.sensor}: supply_shift of {f.amplitude} V leaves no "
                              f"supply (nominal {tf.supply_v} V); the amplitude must be > "
                              f"{-tf.supply_v}")
        out.append(tf)
    return out


def _electrical(f: Fault, tf: TransferFunction, y: np.ndarray) -> np.ndarray:
    """The value the EMS converts from the faulty voltage of an electrical mode (``y``: readings)."""
    if f.mode == "open":
        v = np.full(y.shape, float(tf.open_v))
    elif f.mode == "short_gnd":
        v = np.zeros(y.shape)
    elif f.mode == "short_supply":
        v = np.full(y.shape, tf.supply_v)
    else:  # supply_shift: a ratiometric output follows its supply, the EMS's reference does not
        v = tf.to_volts(y) * ((tf.supply_v + float(f.amplitude or 0.0)) / tf.supply_v)
    return tf.to_value(v)


def inject(
    t: np.ndarray,
    values: np.ndarray,
    names: Sequence[str],
    faults: Sequence[Fault],
    *,
    ranges: Mapping[str, float] | None = None,
    seed: int = 0,
    electrical: Mapping[str, TransferFunction] | None = None,
) -> np.ndarray:
    """Return a copy of ``values`` (n samples × m sensors, columns named ``names``) with ``faults``.

    ``t`` are the sample times in seconds (the time axis ``start_s``/``end_s`` refer to). ``ranges``
    maps sensor → range for ``amplitude_pct_range``. ``seed`` drives the ``noise`` mode.
    ``electrical``: sensor → transfer function for the electrical modes (missing sensors: the
    built-in figures of :data:`sfdia.electrical.SEED_ELECTRICAL`).
    """
    t = np.asarray(t, dtype=np.float64)
    out = np.array(values, dtype=np.float64, copy=True)
    if out.ndim != 2 or t.ndim != 1 or out.shape[0] != t.shape[0]:
        raise ConfigError(
            f"inject: expected t (n,) and values (n, m), got {t.shape} and {out.shape}")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise DataError("inject: sample times must be strictly increasing")
    names = list(names)
    if out.shape[1] != len(names):
        raise ConfigError(f"inject: values have {out.shape[1]} columns but {len(names)} names")
    resolved = _resolve_all(faults, ranges)
    check_sensors(resolved, names)
    tfs = _transfers(resolved, electrical)
    for k, f in enumerate(resolved):
        col = names.index(f.sensor)
        y = out[:, col]
        act = _active_mask(f, t)
        H = f.amplitude if f.amplitude is not None else 0.0
        if f.mode in ("step", "intermittent"):
            y[act] = y[act] + H
        elif f.mode == "ramp":
            y[act] = y[act] + H * np.minimum((t[act] - f.start_s) / f.ramp_s, 1.0)
        elif f.mode == "gain":
            y[act] = y[act] * (1.0 + H)
        elif f.mode == "noise":
            y[act] = y[act] + H * _rng(seed, k).standard_normal(int(act.sum()))
        elif f.mode == "spike":
            n_le = _n_spikes_upto(f, t)
            prev = np.concatenate(([0.0], n_le[:-1]))
            hit = act & (n_le > prev)
            y[hit] = y[hit] + H
        elif f.mode == "dropout":
            y[act] = np.nan
        elif f.mode in ELECTRICAL_MODES:
            y[act] = _electrical(f, tfs[k], y[act])
        elif f.mode == "stuck":
            idx = np.flatnonzero(act)
            if idx.size:
                # The last valid reading at or before the onset sample stays on the display.
                head = y[: idx[0] + 1]
                ok = np.flatnonzero(np.isfinite(head))
                y[idx] = head[ok[-1]] if ok.size else np.nan
    return out


class FaultInjector:
    """Apply faults sample by sample, with the same numbers as :func:`inject` on the whole array.

    Feed samples in time order; state (the stuck value, the noise stream, the spike counter) lives
    here. ``reset()`` starts over.
    """

    def __init__(
        self,
        faults: Sequence[Fault],
        names: Sequence[str],
        *,
        ranges: Mapping[str, float] | None = None,
        seed: int = 0,
        electrical: Mapping[str, TransferFunction] | None = None,
    ) -> None:
        self.names = list(names)
        self.faults = _resolve_all(faults, ranges)
        check_sensors(self.faults, self.names)
        self._tfs = _transfers(self.faults, electrical)
        self.seed = int(seed)
        self._cols = [self.names.index(f.sensor) for f in self.faults]
        self._iv = [f._intervals() for f in self.faults]
        self.reset()

    def reset(self) -> None:
        self._rngs = [_rng(self.seed, k) for k in range(len(self.faults))]
        self._stuck: list[float | None] = [None] * len(self.faults)
        self._last_valid: list[float] = [math.nan] * len(self.faults)
        self._spikes = [0.0] * len(self.faults)

    def apply(self, t: float, y: np.ndarray) -> np.ndarray:
        """Sensor vector ``y`` (m,) at time ``t`` → a copy with the faults active at ``t``."""
        out = np.array(y, dtype=np.float64, copy=True)
        if out.shape != (len(self.names),):
            raise ConfigError(
                f"FaultInjector.apply: expected {len(self.names)} values, got {out.shape}")
        t = float(t)
        for k, f in enumerate(self.faults):
            act = False
            for a, b in self._iv[k]:
                if a <= t < b:
                    act = True
                    break
            mode = f.mode
            if not act and mode not in ("stuck", "spike"):
                continue  # the common case: nothing to do
            c = self._cols[k]
            v = float(out[c])
            H = f.amplitude if f.amplitude is not None else 0.0
            if mode == "stuck":
                if self._stuck[k] is None:
                    if math.isfinite(v):
                        self._last_valid[k] = v
                    if act:
                        self._stuck[k] = self._last_valid[k]
                if act:
                    out[c] = self._stuck[k]
            elif mode == "spike":
                n_le = _n_spikes_upto_scalar(f, t)
                if act and n_le > self._spikes[k]:
                    out[c] = v + H
                self._spikes[k] = n_le
            elif mode in ("step", "intermittent"):
                out[c] = v + H
            elif mode == "ramp":
                out[c] = v + H * min((t - f.start_s) / f.ramp_s, 1.0)
            elif mode == "gain":
                out[c] = v * (1.0 + H)
            elif mode == "noise":
                out[c] = v + H * float(self._rngs[k].standard_normal())
            elif mode == "dropout":
                out[c] = math.nan
            elif mode in ELECTRICAL_MODES:
                # the same array operation as the batch path, on one sample
                out[c] = float(_electrical(f, self._tfs[k], np.array([v]))[0])
        return out


__all__ = [
    "ELECTRICAL_MODES", "FAULT_KEYS", "MODES", "Fault", "FaultInjector", "check_sensors", "fault_from_dict", "inject",
    "parse_fault_spec",
]
