"""Duty cycles: the WHTC de-normalised for the built-in engine, and seeded composite cycles.

A :class:`Cycle` is a speed and torque demand on a uniform time grid (linearly interpolated by the
simulator), motoring flags (fuel cut, the dynamometer drives the engine), an optional ambient
schedule (temperature, pressure) and soak events (the engine stood long enough to cool to ambient:
a cold start follows).

**WHTC** (UN GTR No. 4, ``sfdia/data/engine/whtc_normalized.csv``, 1800 points at 1 Hz) is
de-normalised with the regulation's rule

    n = n% · (0.45 n_lo + 0.45 n_pref + 0.1 n_hi − n_idle) · 2.0327 / 100 + n_idle,
    M = M% / 100 · M_max(n)

for this engine n_idle = 500, n_lo = 749, n_pref = 1225, n_hi = 1922 rpm and M_max the shipped
full-load curve. Its time axis starts at 0 (the file's 1 s is our 0 s).

**Composite cycles** (``training``, default 3.6 h, and ``validation``, default 1.17 h, as the seed's
data sets; also ``steady``, ``ramps``, ``urban``, ``highway``, ``warmup``) are built from seeded
segments: steady points, ramps, urban stop-and-go, highway cruise with grades and motoring descents,
cold start and warm-up; composite ones are a sequence of "runs" each with its own ambient
temperature (−10…40 °C) and pressure (78…103 kPa: sea level to about 2 km altitude). Every kind
draws from its own seed stream (``SeedSequence([seed, kind])``), so training and validation never
share a sample with each other or with the WHTC (tested).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.plant.params import data_path

N_IDLE = 500.0
N_LO = 749.0
N_PREF = 1225.0
N_HI = 1922.0
N_MIN = 500.0
N_MAX = 2000.0
#: ambient conditions the engine model covers (as the simulator's --ambient-c / --ambient-kpa)
AMBIENT_C = (-50.0, 60.0)
AMBIENT_KPA = (50.0, 110.0)

#: default durations [s]
DEFAULT_DURATION = {
    "training": 3.6 * 3600.0,
    "validation": 1.17 * 3600.0,
    "steady": 1800.0,
    "ramps": 1800.0,
    "urban": 1800.0,
    "highway": 1800.0,
    "warmup": 1200.0,
}
#: seed-stream key per generated kind: different kinds never share random numbers
_STREAM = {"training": 1, "validation": 2, "steady": 3, "ramps": 4, "urban": 5, "highway": 6,
           "warmup": 7}
CYCLES: tuple[str, ...] = ("whtc", *DEFAULT_DURATION)


@dataclass
class Cycle:
    """Speed/torque demand on a uniform grid ``t`` [s] starting at 0.

    ``torque_nm`` is NaN at motoring points (``motoring`` True). ``ambient_c``/``ambient_kpa`` are
    None (the simulator's constant ambient) or arrays on ``t``. ``soak_s`` are times at which the
    engine has cooled to ambient (cold start). ``segments`` lists (start_s, end_s, kind).
    """

    name: str
    t: np.ndarray
    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    motoring: np.ndarray
    ambient_c: np.ndarray | None = None
    ambient_kpa: np.ndarray | None = None
    soak_s: tuple[float, ...] = ()
    seed: int | None = None
    segments: list[tuple[float, float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64)
        n = self.t.size
        if n < 2:
            raise DataError(f"cycle {self.name!r}: needs at least two points")
        d = np.diff(self.t)
        if abs(self.t[0]) > 1e-9 or np.any(np.abs(d - d[0]) > 1e-6 * d[0]) or d[0] <= 0:
            raise DataError(f"cycle {self.name!r}: time must start at 0 on a uniform increasing grid")
        self.speed_rpm = np.asarray(self.speed_rpm, dtype=np.float64)
        self.torque_nm = np.asarray(self.torque_nm, dtype=np.float64)
        self.motoring = np.asarray(self.motoring, dtype=bool)
        for name in ("speed_rpm", "torque_nm", "motoring"):
            if getattr(self, name).shape != (n,):
                raise DataError(f"cycle {self.name!r}: {name} must have one value per time point")
        for name in ("ambient_c", "ambient_kpa"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.asarray(arr, dtype=np.float64)
                if arr.shape != (n,):
                    raise DataError(f"cycle {self.name!r}: {name} must have one value per point")
                setattr(self, name, arr)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def duration_s(self) -> float:
        """Length: the last point is held for one grid step."""
        return float(self.t[-1] + self.dt)

    def positive_work_kwh(self) -> float:
        """Positive work the demand asks for [kWh] (linear interpolation, motoring excluded)."""
        m = np.where(self.motoring | ~np.isfinite(self.torque_nm), 0.0,
                     np.maximum(self.torque_nm, 0.0))
        p = m * self.speed_rpm * np.pi / 30.0
        return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(self.t)) / 3.6e6)

    def truncated(self, duration_s: float) -> Cycle:
        """The first ``duration_s`` seconds."""
        if duration_s <= 0:
            raise ConfigError(f"duration_s must be positive, got {duration_s}")
        n = max(2, min(self.t.size, int(np.ceil(duration_s / self.dt - 1e-9))))
        cut = (lambda a: None if a is None else a[:n].copy())  # noqa: E731
        return replace(
            self, t=self.t[:n].copy(), speed_rpm=self.speed_rpm[:n].copy(),
            torque_nm=self.torque_nm[:n].copy(), motoring=self.motoring[:n].copy(),
            ambient_c=cut(self.ambient_c), ambient_kpa=cut(self.ambient_kpa),
            soak_s=tuple(s for s in self.soak_s if s < n * self.dt),
            segments=[(a, min(b, n * self.dt), k) for a, b, k in self.segments if a < n * self.dt],
        )


# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def full_load_curve() -> tuple[np.ndarray, np.ndarray]:
    """(speed_rpm, max_torque_nm) of the shipped full-load curve."""
    text = data_path("full_load_torque_curve.csv").read_text()
    arr = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    return arr[:, 0].copy(), arr[:, 1].copy()


def max_torque(n_rpm: np.ndarray | float) -> np.ndarray:
    """Full-load torque [Nm] at speed ``n_rpm`` (clamped to the curve's 500–2000 rpm)."""
    n, m = full_load_curve()
    return np.interp(np.asarray(n_rpm, dtype=np.float64), n, m)


def whtc_speed(speed_pct: np.ndarray) -> np.ndarray:
    """The GTR No. 4 de-normalisation of speed for this engine."""
    k = (0.45 * N_LO + 0.45 * N_PREF + 0.1 * N_HI - N_IDLE) * 2.0327 / 100.0
    return np.asarray(speed_pct) * k + N_IDLE


@lru_cache(maxsize=1)
def _whtc() -> Cycle:
    text = data_path("whtc_normalized.csv").read_text()
    rows = list(csv.DictReader(io.StringIO(text)))
    sp = np.array([float(r["speed_pct"]) for r in rows])
    mot = np.array([r["motoring"].strip() == "1" for r in rows])
    tq = np.array([float(r["torque_pct"]) if r["torque_pct"].strip() else np.nan for r in rows])
    n = whtc_speed(sp)
    m = np.where(mot, np.nan, tq / 100.0 * max_torque(n))
    t = np.arange(len(rows), dtype=np.float64)
    return Cycle("whtc", t, n, m, mot, segments=[(0.0, float(len(rows)), "whtc")])


def whtc() -> Cycle:
    """The WHTC de-normalised for the built-in engine (1800 s, 1 Hz)."""
    c = _whtc()
    return replace(c, t=c.t.copy(), speed_rpm=c.speed_rpm.copy(), torque_nm=c.torque_nm.copy(),
                   motoring=c.motoring.copy(), segments=list(c.segments))


# --------------------------------------------------------------------------------------------
class _Builder:
    """Accumulates a 1 Hz speed / load-fraction trace segment by segment, continuously."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.n: list[float] = [N_IDLE]
        self.load: list[float] = [0.02]   # fraction of full-load torque; < 0 = motoring
        self.ta: list[float] = [20.0]
        self.pa: list[float] = [101.3]
        self.soaks: list[float] = []
        self.segments: list[tuple[float, float, str]] = []
        self.amb = (20.0, 101.3)

    @property
    def time(self) -> float:
        return float(len(self.n) - 1)

    def go(self, n1: float, l1: float, secs: float) -> None:
        """Linear move from the current point to (n1, l1) over ``secs`` seconds."""
        m = max(1, round(secs))
        n0, l0 = self.n[-1], self.load[-1]
        f = np.arange(1, m + 1) / m
        self.n.extend((n0 + (n1 - n0) * f).tolist())
        self.load.extend((l0 + (l1 - l0) * f).tolist())
        self.ta.extend([self.amb[0]] * m)
        self.pa.extend([self.amb[1]] * m)

    def hold(self, secs: float, wobble_n: float = 0.0, wobble_l: float = 0.0) -> None:
        """Hold the current point with slow random fluctuations (Ornstein–Uhlenbeck)."""
        m = max(1, round(secs))
        n0, l0 = self.n[-1], self.load[-1]
        a = np.exp(-1.0 / 15.0)
        dn, dl = 0.0, 0.0
        for _ in range(m):
            dn = a * dn + wobble_n * np.sqrt(1 - a * a) * self.rng.standard_normal()
            dl = a * dl + wobble_l * np.sqrt(1 - a * a) * self.rng.standard_normal()
            self.n.append(float(np.clip(n0 + dn, N_MIN, N_MAX)))
            self.load.append(float(np.clip(l0 + dl, -0.2, 1.0)) if l0 >= 0 else l0)
            self.ta.append(self.amb[0])
            self.pa.append(self.amb[1])

    def mark(self, start: float, kind: str) -> None:
        self.segments.append((start, self.time, kind))


def _seg_steady(b: _Builder, secs: float) -> None:
    end = b.time + secs
    while b.time < end:
        n1 = b.rng.uniform(600.0, 1950.0)
        l1 = b.rng.uniform(0.03, 1.0)
        b.go(n1, l1, b.rng.uniform(8.0, 25.0))
        b.hold(b.rng.uniform(30.0, 90.0), wobble_n=3.0, wobble_l=0.005)


def _seg_ramps(b: _Builder, secs: float) -> None:
    end = b.time + secs
    while b.time < end:
        n1 = b.rng.uniform(550.0, 2000.0)
        l1 = b.rng.uniform(-0.1, 1.0)
        l1 = l1 if l1 > 0.0 else -0.05
        b.go(n1, l1, b.rng.uniform(15.0, 90.0))


def _seg_urban(b: _Builder, secs: float) -> None:
    end = b.time + secs
    while b.time < end:
        b.go(N_IDLE + b.rng.uniform(0, 30), 0.02, b.rng.uniform(3.0, 6.0))
        b.hold(b.rng.uniform(5.0, 40.0), wobble_n=2.0)
        for _ in range(int(b.rng.integers(1, 4))):  # accelerate through a few gears
            b.go(b.rng.uniform(1100.0, 1700.0), b.rng.uniform(0.4, 0.95), b.rng.uniform(3.0, 8.0))
            b.go(b.rng.uniform(800.0, 1100.0), b.rng.uniform(0.3, 0.7), 1.0)  # gear change
        b.go(b.rng.uniform(900.0, 1400.0), b.rng.uniform(0.1, 0.45), b.rng.uniform(2.0, 5.0))
        b.hold(b.rng.uniform(5.0, 40.0), wobble_n=40.0, wobble_l=0.06)
        b.go(b.n[-1] * b.rng.uniform(0.75, 0.95), -0.05, b.rng.uniform(2.0, 4.0))
        b.hold(b.rng.uniform(3.0, 10.0))  # motoring
        b.go(N_IDLE + b.rng.uniform(60.0, 250.0), -0.05, b.rng.uniform(3.0, 8.0))


def _seg_highway(b: _Builder, secs: float) -> None:
    end = b.time + secs
    n_cr = b.rng.uniform(1100.0, 1500.0)
    b.go(n_cr, b.rng.uniform(0.3, 0.6), b.rng.uniform(20.0, 40.0))
    while b.time < end:
        r = b.rng.uniform()
        if r < 0.55:
            b.go(n_cr + b.rng.uniform(-60, 60), b.rng.uniform(0.25, 0.65), b.rng.uniform(10, 30))
            b.hold(b.rng.uniform(30.0, 120.0), wobble_n=15.0, wobble_l=0.05)
        elif r < 0.8:  # uphill grade
            b.go(n_cr - b.rng.uniform(0, 200), b.rng.uniform(0.8, 1.0), b.rng.uniform(10, 25))
            b.hold(b.rng.uniform(20.0, 90.0), wobble_n=10.0, wobble_l=0.02)
        else:  # descent, engine braking
            b.go(n_cr + b.rng.uniform(0, 200), -0.05, b.rng.uniform(5, 10))
            b.hold(b.rng.uniform(10.0, 40.0), wobble_n=10.0)


def _seg_warmup(b: _Builder, secs: float) -> None:
    """After a cold start: idle, then light to moderate load until ``secs``."""
    end = b.time + secs
    b.go(N_IDLE + 100.0, 0.03, 3.0)
    b.hold(b.rng.uniform(60.0, 180.0), wobble_n=3.0, wobble_l=0.005)
    while b.time < end:
        b.go(b.rng.uniform(700.0, 1400.0), b.rng.uniform(0.05, 0.45), b.rng.uniform(10.0, 30.0))
        b.hold(b.rng.uniform(20.0, 80.0), wobble_n=10.0, wobble_l=0.03)


_SEGMENTS = {"steady": _seg_steady, "ramps": _seg_ramps, "urban": _seg_urban,
             "highway": _seg_highway, "warmup": _seg_warmup}


def _composite(b: _Builder, duration: float) -> None:
    """Runs of 12–30 min, each with its own ambient; some start cold after a soak."""
    first = True
    while b.time < duration:
        b.amb = (float(b.rng.uniform(-10.0, 40.0)), float(b.rng.uniform(78.0, 103.0)))
        start = b.time
        if first or b.rng.uniform() < 0.3:
            # the engine stood and cooled to the new ambient: a cold start at the new conditions
            if first:
                b.ta[-1], b.pa[-1] = b.amb
            else:
                b.go(N_IDLE, 0.02, 1.0)
            b.soaks.append(b.time)
            _seg_warmup(b, b.rng.uniform(300.0, 700.0))
            b.mark(start, "cold start + warm-up")
        else:  # warm engine, new conditions: ambient drifts over two minutes at light load
            s2 = b.time
            old = (b.ta[-1], b.pa[-1])
            b.go(N_IDLE + 200.0, 0.1, 120.0)
            m = 120
            f = np.arange(1, m + 1) / m
            b.ta[-m:] = (old[0] + (b.amb[0] - old[0]) * f).tolist()
            b.pa[-m:] = (old[1] + (b.amb[1] - old[1]) * f).tolist()
            b.mark(s2, "transition")
        first = False
        run_len = b.rng.uniform(720.0, 1800.0)
        end = start + run_len
        kinds = ("steady", "ramps", "urban", "highway")
        while b.time < end and b.time < duration:
            kind = kinds[int(b.rng.integers(len(kinds)))]
            s = b.time
            _SEGMENTS[kind](b, b.rng.uniform(180.0, 420.0))
            b.mark(s, kind)


def _build(kind: str, seed: int, duration: float) -> Cycle:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _STREAM[kind]]))
    b = _Builder(rng)
    if kind in ("training", "validation"):
        _composite(b, duration)
        amb_t, amb_p = np.array(b.ta), np.array(b.pa)
    else:
        if kind == "warmup":
            b.soaks.append(0.0)
        while b.time < duration:
            s = b.time
            _SEGMENTS[kind](b, duration - b.time)
            b.mark(s, kind)
        amb_t = amb_p = None
    n = np.clip(np.array(b.n), N_MIN, N_MAX)
    load = np.array(b.load)
    mot = load < 0.0
    m = np.where(mot, np.nan, np.clip(load, 0.0, 1.0) * max_torque(n))
    t = np.arange(n.size, dtype=np.float64)
    c = Cycle(kind, t, n, m, mot, amb_t, amb_p, tuple(b.soaks), int(seed), b.segments)
    return c.truncated(duration)


def load_cycle_csv(path: str | Path) -> Cycle:
    """A user cycle: CSV with ``time_s,speed_rpm,torque_nm`` (+ optional ``motoring``,
    ``ambient_c``, ``ambient_kpa``), uniform time grid starting at 0; empty torque = motoring."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such cycle file")
    try:
        rows = list(csv.DictReader(p.open(newline="")))
    except (OSError, csv.Error, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: cannot read as CSV: {exc}") from None
    need = {"time_s", "speed_rpm", "torque_nm"}
    if not rows or not need <= set(rows[0]):
        raise DataError(f"{p}: needs columns {', '.join(sorted(need))} and at least two rows")

    def col(name: str, empty: float = np.nan) -> np.ndarray:
        out = []
        for i, r in enumerate(rows):
            s = (r.get(name) or "").strip()
            try:
                out.append(float(s) if s else empty)
            except ValueError:
                raise DataError(f"{p}: row {i + 2}, {name}: not a number: {s!r}") from None
        return np.array(out)

    def within(name: str, x: np.ndarray, lo: float, hi: float, what: str) -> np.ndarray:
        # the engine model is valid inside these bounds only: outside, it extrapolates to
        # nonsense (oil at 250 degC at 5000 rpm) or divides by zero
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(~(np.isfinite(x) & (x >= lo) & (x <= hi)))
        if bad.size:
            i = int(bad[0])
            raise DataError(f"{p}: row {i + 2}, {name}: {x[i]:g} is outside {what} "
                            f"[{lo:g}, {hi:g}]")
        return x

    t = col("time_s")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise DataError(f"{p}: row {i + 2}, time_s: missing")
    t = t - t[0]
    speed = within("speed_rpm", col("speed_rpm"), 0.0, N_MAX,
                   "the engine's speed range (its full-load curve)")
    tq = col("torque_nm")
    if np.any(np.isinf(tq)):
        i = int(np.flatnonzero(np.isinf(tq))[0])
        raise DataError(f"{p}: row {i + 2}, torque_nm: {tq[i]:g} is not a torque (empty: motoring)")
    mot = (col("motoring", 0.0) > 0.5) if "motoring" in rows[0] else ~np.isfinite(tq)
    amb_t = (within("ambient_c", col("ambient_c"), AMBIENT_C[0], AMBIENT_C[1],
                    "the ambient temperatures the engine model covers")
             if "ambient_c" in rows[0] else None)
    amb_p = (within("ambient_kpa", col("ambient_kpa"), AMBIENT_KPA[0], AMBIENT_KPA[1],
                    "the ambient pressures the engine model covers")
             if "ambient_kpa" in rows[0] else None)
    return Cycle(p.stem, t, speed, np.where(mot, np.nan, tq), mot, amb_t, amb_p)


def make_cycle(name: str, seed: int = 0, duration_s: float | None = None) -> Cycle:
    """A cycle by name (``whtc``, ``training``, ``validation``, ``steady``, ``ramps``, ``urban``,
    ``highway``, ``warmup``) or a CSV file path; ``duration_s`` truncates (WHTC, files) or sets the
    length (generated kinds)."""
    key = str(name).strip().lower()
    if duration_s is not None and not (duration_s > 0):
        raise ConfigError(f"duration_s must be positive, got {duration_s}")
    if key == "whtc":
        c = whtc()
        return c.truncated(duration_s) if duration_s is not None else c
    if key in DEFAULT_DURATION:
        return _build(key, seed, float(duration_s or DEFAULT_DURATION[key]))
    if key.endswith(".csv"):
        c = load_cycle_csv(name)
        return c.truncated(duration_s) if duration_s is not None else c
    raise ConfigError(f"unknown cycle {name!r}; allowed: {', '.join(CYCLES)} or a .csv file")
