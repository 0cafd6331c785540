"""The seed's cycle statistics (seed §5.4, Tables 14–16 and 37; ``docs/cycle-statistics.md``).

The seed showed that its hardware did not change the engine's behaviour in two ways, both
computed here:

* **Repeatability of integrated results** (seed eq. 27, Tables 14–16): the coefficient of
  variation of repeat runs, COV = 100 · s / |x̄| (s the sample standard deviation, N − 1, as
  40 CFR 1065.602(c)), and the **ASTM E178** outlier test at 1 % significance: Grubbs' statistic
  T = (x_max − x̄)/s (or (x̄ − x_min)/s) against its critical value, and the *outlier limits*
  x̄ ± T_crit · s the seed tabulates. The critical values are computed from the formula E178
  gives for its table (Grubbs),

      T_crit(n, α) = (n − 1)/√n · √(t² / (n − 2 + t²)),   t = t_{α/n, n−2}

  (t the upper α/n point of Student's t with n − 2 degrees of freedom, one-sided test at level
  α; the two-sided test at level α takes the one-sided value at α/2), not copied from a table.
* **Cycle validation** (seed Table 37): **40 CFR 1065.514** — least-squares regressions of the
  feedback on the reference, y = a1 · x + a0, for speed, torque and power (1065.602(h)–(k): slope
  a1, intercept a0, standard error of the estimate SEE = √(Σ(y − a0 − a1 x)²/(N − 2)),
  coefficient of determination r² = 1 − Σ(y − a0 − a1 x)²/Σ(y − ȳ)²), with the point-omission
  rules of its Table 1 (paragraph (d)) and the default criteria of its Table 2 (paragraph (f)),
  which :class:`CycleLimits` computes from the engine's warm idle speed, maximum test speed,
  maximum mapped torque and maximum mapped power.

Every function here raises :class:`~sfdia.errors.DataError` naming the problem for input it
cannot give a right number for (too few values, NaN, a constant reference, a zero mean), never a
silently wrong one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sfdia.errors import ConfigError, DataError

if TYPE_CHECKING:
    from sfdia.io.table import Table
    from sfdia.plant.cycles import Cycle

#: the three regressions of 40 CFR 1065.514(e), in the order of its Table 2
SIGNALS = ("speed", "torque", "power")
#: the four statistics of each regression
STATISTICS = ("slope", "intercept", "see", "r2")
#: the point-omission rules of 1065.514 Table 1 (speed-and-torque cycles), by our name:
#: ``motoring`` — minimum demand, T_ref < 0 (motoring): omit power and torque;
#: ``idle`` — minimum demand, f_nref = 0 % and T_ref = 0 % and |T − T_ref| < 2 % T_max: omit
#: power and speed; ``enhanced-idle`` — minimum demand, f_nref below the enhanced-idle speed and
#: T_ref > 0: omit power and speed; ``min-demand`` — minimum demand, f_n > f_nref or T > T_ref
#: (but not both beyond 102 % f_nref and T_ref + 2 % T_max): omit power and torque or speed;
#: ``max-demand`` — maximum demand, f_n < f_nref or T < T_ref (but not both below 98 % f_nref and
#: T_ref − 2 % T_max): omit power and torque or speed
OMISSION_RULES = ("motoring", "idle", "enhanced-idle", "min-demand", "max-demand")
#: slope and r² are rounded to the decimals their criteria are written with (1065.514(e))
CRITERIA_DECIMALS = 3
#: significance levels E178 tabulates most (the seed used 1 %)
SIGNIFICANCE = (0.01, 0.05)
#: rpm · N·m → kW
_KW = math.pi / 30.0 / 1000.0


# --- repeatability: COV and ASTM E178 ------------------------------------------------------------
def _values(values: Sequence[float] | np.ndarray, what: str, n_min: int) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size < n_min:
        raise DataError(f"{what}: {x.size} value(s); at least {n_min} are needed")
    bad = int(np.sum(~np.isfinite(x)))
    if bad:
        raise DataError(f"{what}: {bad} of {x.size} value(s) are not finite numbers")
    return x


def cov_pct(values: Sequence[float] | np.ndarray) -> float:
    """Seed eq. 27: the coefficient of variation in percent, 100 · s / |x̄|, s the sample
    standard deviation (N − 1 in the denominator, 40 CFR 1065.602(c)). At least two values."""
    x = _values(values, "coefficient of variation", 2)
    mean = float(np.mean(x))
    if mean == 0.0:
        raise DataError("coefficient of variation: the mean is zero (the COV is undefined)")
    return 100.0 * float(np.std(x, ddof=1)) / abs(mean)


def _sided(sided: str) -> str:
    if sided not in ("two", "high", "low"):
        raise ConfigError(f"sided: expected 'two', 'high' or 'low', got {sided!r}")
    return sided


def _alpha(alpha: float) -> float:
    a = float(alpha)
    if not 0.0 < a < 0.5:
        raise ConfigError(f"alpha: the significance level must be in (0, 0.5), got {alpha!r}")
    return a


def grubbs_critical(n: int, alpha: float = 0.01, sided: str = "two") -> float:
    """ASTM E178's critical value of Grubbs' statistic for ``n`` observations.

    ``sided``: ``"high"`` or ``"low"`` — the one-sided test at level ``alpha`` of the largest (the
    smallest) observation, the values of E178's Table 1; ``"two"`` — either extreme at level
    ``alpha`` (E178: use the one-sided value at α/2). Computed from the formula E178 gives,
    T = (n − 1)/√n · √(t²/(n − 2 + t²)), t the upper α/n (α/2n two-sided) point of Student's t
    with n − 2 degrees of freedom. ``n`` ≥ 3.
    """
    from scipy import stats

    a = _alpha(alpha)
    if _sided(sided) == "two":
        a /= 2.0
    if int(n) != n or n < 3:
        raise DataError(f"Grubbs' test needs at least 3 observations, got {n!r}")
    n = int(n)
    t = float(stats.t.isf(a / n, n - 2))
    return (n - 1) / math.sqrt(n) * math.sqrt(t * t / (n - 2 + t * t))


def grubbs_statistics(values: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """(T_n, T_1): Grubbs' statistics of the largest, (x_max − x̄)/s, and of the smallest,
    (x̄ − x_min)/s, observation (s with N − 1). Both 0 when every value is the same."""
    x = _values(values, "Grubbs' statistic", 3)
    span = float(np.ptp(x))
    if span == 0.0:
        return 0.0, 0.0
    # shifted and scaled first (the statistics are invariant): values far from zero give no
    # rounding noise, tiny ones no underflow
    d = (x - x[0]) / span
    s = float(np.std(d, ddof=1))
    m = float(np.mean(d))
    return (float(np.max(d)) - m) / s, (m - float(np.min(d))) / s


@dataclass(frozen=True)
class OutlierTest:
    """ASTM E178's test of repeat results (seed Tables 14–16).

    ``mean``, ``sd`` (N − 1) and ``cov_pct`` of the ``n`` values; ``critical`` Grubbs' critical
    value at ``alpha`` (``sided`` as :func:`grubbs_critical`); ``lower``/``upper`` the outlier
    limits x̄ ∓ critical · s (None on the side a one-sided test does not look at);
    ``statistic`` Grubbs' statistic of the extreme tested, ``suspect`` its index in the values
    given; ``outlier`` True when the statistic exceeds the critical value.
    """

    n: int
    mean: float
    sd: float
    cov_pct: float | None
    alpha: float
    sided: str
    critical: float
    lower: float | None
    upper: float | None
    statistic: float
    suspect: int
    outlier: bool

    def within(self, value: float) -> bool:
        """Whether ``value`` lies inside the outlier limits (a new run against these runs)."""
        return ((self.lower is None or value >= self.lower)
                and (self.upper is None or value <= self.upper))

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def outlier_test(values: Sequence[float] | np.ndarray, alpha: float = 0.01,
                 sided: str = "two") -> OutlierTest:
    """ASTM E178 on repeat results: Grubbs' test of the most extreme value and the outlier limits.

    With 3 values Grubbs' statistic can never exceed (n − 1)/√n = 1.1547, which is the 1 %
    critical value to four digits: three runs can show a dispersion (COV) but practically never
    an outlier; the limits are still the seed's.
    """
    x = _values(values, "outlier test", 3)
    sided = _sided(sided)
    crit = grubbs_critical(x.size, alpha, sided)
    hi, lo = grubbs_statistics(x)
    m, s = float(np.mean(x)), float(np.std(x, ddof=1))
    if sided == "high" or (sided == "two" and hi >= lo):
        stat, idx = hi, int(np.argmax(x))
    else:
        stat, idx = lo, int(np.argmin(x))
    return OutlierTest(
        n=int(x.size), mean=m, sd=s, cov_pct=100.0 * s / abs(m) if m != 0.0 else None,
        alpha=float(alpha), sided=sided, critical=crit,
        lower=m - crit * s if sided in ("two", "low") else None,
        upper=m + crit * s if sided in ("two", "high") else None,
        statistic=stat, suspect=idx, outlier=bool(stat > crit))


def repeatability(runs: Mapping[str, Sequence[float]], alpha: float = 0.01,
                  sided: str = "two") -> dict[str, OutlierTest]:
    """Quantity → its :func:`outlier_test` over the repeat runs (one value per run each), as
    the seed's Tables 14–16 (total work, brake-specific HC, NOx, CO, CO2)."""
    return {k: outlier_test(v, alpha, sided) for k, v in runs.items()}


# --- cycle validation: 40 CFR 1065.514 -----------------------------------------------------------
@dataclass(frozen=True)
class Regression:
    """Least-squares regression of a feedback y on its reference x with a floating intercept,
    y = slope · x + intercept (40 CFR 1065.602(h)(1), (i), (j)(1), (k)); ``n`` points."""

    slope: float
    intercept: float
    see: float
    r2: float
    n: int

    def to_dict(self) -> dict[str, Any]:
        return {"slope": self.slope, "intercept": self.intercept, "see": self.see, "r2": self.r2,
                "n": self.n}


def regression(reference: Sequence[float] | np.ndarray,
               feedback: Sequence[float] | np.ndarray) -> Regression:
    """1065.602's regression of ``feedback`` on ``reference``: a1 = Σ(y − ȳ)(x − x̄)/Σ(x − x̄)²,
    a0 = ȳ − a1 x̄, SEE = √(Σ(y − a0 − a1 x)²/(N − 2)), r² = 1 − Σ(y − a0 − a1 x)²/Σ(y − ȳ)².
    At least 3 pairs (SEE has N − 2 degrees of freedom); the reference must vary."""
    x = np.asarray(reference, dtype=np.float64).ravel()
    y = np.asarray(feedback, dtype=np.float64).ravel()
    if x.size != y.size:
        raise DataError(f"regression: {x.size} reference and {y.size} feedback values")
    if x.size < 3:
        raise DataError(f"regression: {x.size} pair(s); at least 3 are needed")
    bad = int(np.sum(~(np.isfinite(x) & np.isfinite(y))))
    if bad:
        raise DataError(f"regression: {bad} of {x.size} pair(s) are not finite numbers")
    dx = x - x.mean()
    sxx = float(dx @ dx)
    if sxx == 0.0:
        raise DataError("regression: the reference is constant (no slope)")
    dy = y - y.mean()
    a1 = float(dx @ dy) / sxx
    a0 = float(y.mean()) - a1 * float(x.mean())
    e = y - a0 - a1 * x
    sse = float(e @ e)
    syy = float(dy @ dy)
    # a constant feedback: no variance to explain (r² undefined); 0 marks it failed, not passed
    r2 = 1.0 - sse / syy if syy > 0.0 else 0.0
    return Regression(slope=a1, intercept=a0, see=math.sqrt(sse / (x.size - 2)), r2=r2,
                      n=int(x.size))


def max_test_speed(speed_rpm: Sequence[float] | np.ndarray,
                   power_kw: Sequence[float] | np.ndarray) -> float:
    """Maximum test speed f_ntest from a power map (40 CFR 1065.610(a)(1)).

    f_nPmax is the mean of the lowest and highest speeds at 98 % of P_max; the map is normalised
    (speed by f_nPmax, power by P_max); f_ntest is the mean of the lowest and highest speeds where
    the sum of squares f_nnorm² + P_norm² reaches 98 % of its maximum (linear interpolation
    between map points)."""
    n = np.asarray(speed_rpm, dtype=np.float64).ravel()
    p = np.asarray(power_kw, dtype=np.float64).ravel()
    if n.size != p.size or n.size < 2:
        raise DataError("max_test_speed: the map needs at least two (speed, power) points")
    if not (np.all(np.isfinite(n)) and np.all(np.isfinite(p))) or np.any(np.diff(n) <= 0):
        raise DataError("max_test_speed: the map's speeds must be finite and increasing")
    pmax = float(np.max(p))
    if pmax <= 0.0:
        raise DataError("max_test_speed: the map has no positive power")
    lo, hi = _crossings(n, p, 0.98 * pmax)
    f_pmax = 0.5 * (lo + hi) if hi > lo else float(n[int(np.argmax(p))])
    ss = (n / f_pmax) ** 2 + (p / pmax) ** 2
    lo, hi = _crossings(n, ss, 0.98 * float(np.max(ss)))
    return 0.5 * (lo + hi) if hi > lo else float(n[int(np.argmax(ss))])


def _crossings(x: np.ndarray, y: np.ndarray, level: float) -> tuple[float, float]:
    """The lowest and highest x where y ≥ ``level``, interpolated at the crossings."""
    above = np.flatnonzero(y >= level)
    i, j = int(above[0]), int(above[-1])
    lo = float(x[i]) if i == 0 else float(np.interp(level, [y[i - 1], y[i]], [x[i - 1], x[i]]))
    hi = (float(x[j]) if j == x.size - 1 else
          float(np.interp(level, [y[j + 1], y[j]], [x[j + 1], x[j]])))
    return lo, hi


@dataclass(frozen=True)
class CycleLimits:
    """The engine's figures behind 40 CFR 1065.514's default criteria (its Table 2).

    ``warm_idle_rpm`` warm idle speed; ``max_test_speed_rpm`` f_ntest (1065.610(a));
    ``max_torque_nm`` maximum mapped torque; ``max_power_kw`` maximum mapped power.
    """

    warm_idle_rpm: float
    max_test_speed_rpm: float
    max_torque_nm: float
    max_power_kw: float

    def __post_init__(self) -> None:
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"cycle limits: {k} must be a positive number, got {v!r}")

    @classmethod
    def from_map(cls, speed_rpm: Sequence[float] | np.ndarray,
                 max_torque_nm: Sequence[float] | np.ndarray, warm_idle_rpm: float) -> CycleLimits:
        """From a full-load (maximum torque) map: T_max, P_max = max T·ω, f_ntest by
        :func:`max_test_speed` on the map refined to 1 rpm (the map is linear between points)."""
        n = np.asarray(speed_rpm, dtype=np.float64).ravel()
        m = np.asarray(max_torque_nm, dtype=np.float64).ravel()
        if n.size != m.size or n.size < 2:
            raise DataError("cycle limits: the map needs at least two (speed, torque) points")
        fine = np.arange(float(n[0]), float(n[-1]) + 0.5, 1.0)
        mf = np.interp(fine, n, m)
        pf = mf * fine * _KW
        return cls(warm_idle_rpm=float(warm_idle_rpm), max_test_speed_rpm=max_test_speed(fine, pf),
                   max_torque_nm=float(np.max(m)), max_power_kw=float(np.max(pf)))

    def table(self) -> dict[str, dict[str, tuple[float | None, float | None]]]:
        """1065.514 Table 2: signal → statistic → (lowest, highest) allowed value (None: no
        bound). The intercept's bounds are on a0 itself: |a0| ≤ limit."""
        ti, tm, pm = 0.10 * self.warm_idle_rpm, 0.02 * self.max_torque_nm, 0.02 * self.max_power_kw
        return {
            "speed": {"slope": (0.950, 1.030), "intercept": (-ti, ti),
                      "see": (0.0, 0.05 * self.max_test_speed_rpm), "r2": (0.970, None)},
            "torque": {"slope": (0.830, 1.030), "intercept": (-tm, tm),
                       "see": (0.0, 0.10 * self.max_torque_nm), "r2": (0.850, None)},
            "power": {"slope": (0.830, 1.030), "intercept": (-pm, pm),
                      "see": (0.0, 0.10 * self.max_power_kw), "r2": (0.910, None)},
        }

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _meets(stat: str, value: float, bounds: tuple[float | None, float | None]) -> bool:
    lo, hi = bounds
    v = round(value, CRITERIA_DECIMALS) if stat in ("slope", "r2") else value
    return (lo is None or v >= lo) and (hi is None or v <= hi)


@dataclass(frozen=True)
class SignalValidation:
    """One regression of 1065.514 with its limits and verdicts (``passed``: statistic → bool)."""

    signal: str
    regression: Regression
    limits: dict[str, tuple[float | None, float | None]]
    passed: dict[str, bool]
    #: points left out by the omission rules, and by which rule
    omitted: int = 0
    omitted_by: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(self.passed.values())

    def to_dict(self) -> dict[str, Any]:
        return {"signal": self.signal, **self.regression.to_dict(),
                "limits": {k: list(v) for k, v in self.limits.items()},
                "passed": dict(self.passed), "ok": self.ok, "omitted": self.omitted,
                "omitted_by": dict(self.omitted_by)}


@dataclass(frozen=True)
class CycleValidation:
    """40 CFR 1065.514 on one test interval: a :class:`SignalValidation` per signal, the
    engine's :class:`CycleLimits`, the reference points used (``points``), the feedback's time
    shift (``shift_s``, 1065.514(c)) and, when given, the feedback and reference cycle work."""

    signals: dict[str, SignalValidation]
    limits: CycleLimits
    points: int
    shift_s: float = 0.0
    work_kwh: float | None = None
    reference_work_kwh: float | None = None

    @property
    def passed(self) -> bool:
        """Every statistic of every signal within its Table 2 criterion."""
        return all(s.ok for s in self.signals.values())

    @property
    def failures(self) -> list[str]:
        """``"torque r2"``-style names of the statistics outside their criteria."""
        return [f"{s} {k}" for s, v in self.signals.items() for k, ok in v.passed.items() if not ok]

    @property
    def work_ratio(self) -> float | None:
        """Feedback over reference cycle work (the seed's Table 37 reports both)."""
        if self.work_kwh is None or not self.reference_work_kwh:
            return None
        return self.work_kwh / self.reference_work_kwh

    def to_dict(self) -> dict[str, Any]:
        return {"standard": "40 CFR 1065.514", "passed": self.passed, "failures": self.failures,
                "points": self.points, "shift_s": self.shift_s, "limits": self.limits.to_dict(),
                "work_kwh": self.work_kwh, "reference_work_kwh": self.reference_work_kwh,
                "signals": {k: v.to_dict() for k, v in self.signals.items()}}


def _rules(omit: bool | Iterable[str]) -> set[str]:
    if omit is True:
        return set(OMISSION_RULES)
    if omit is False or omit is None:
        return set()
    rules = {str(r) for r in omit}  # type: ignore[union-attr]
    unknown = rules - set(OMISSION_RULES)
    if unknown:
        raise ConfigError(f"omit: unknown rule(s) {', '.join(sorted(unknown))}; allowed: "
                          f"{', '.join(OMISSION_RULES)}")
    return rules


def omission_masks(reference_speed: np.ndarray, reference_torque: np.ndarray,
                   feedback_speed: np.ndarray, feedback_torque: np.ndarray,
                   limits: CycleLimits, *, motoring: np.ndarray | None = None,
                   demand: np.ndarray | None = None, omit: bool | Iterable[str] = True,
                   enhanced_idle_rpm: float | None = None
                   ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, int]]]:
    """The points 1065.514 Table 1 lets us omit: (signal → boolean mask of points *kept*,
    signal → rule → points it omitted). Arrays are per reference point.

    ``motoring``: the reference's motoring points (default: where the reference torque is
    negative or missing — WHTC's "m"). ``demand``: the operator demand per point, −1 at its
    minimum, +1 at its maximum, 0 between (default: minimum at motoring points and where the
    reference asks zero torque or less, never maximum). A speed at 0 % is the warm idle speed, a
    torque at 0 % is 0 N·m. ``min-demand`` / ``max-demand`` omit power and the one of torque or
    speed that is further beyond its reference (in units of its 2 % tolerance), and nothing more
    at a point whose torque another rule already left out (the rule allows one of the two).
    """
    nr = np.asarray(reference_speed, dtype=np.float64)
    tr = np.asarray(reference_torque, dtype=np.float64)
    nf = np.asarray(feedback_speed, dtype=np.float64)
    tf = np.asarray(feedback_torque, dtype=np.float64)
    k = nr.size
    if not (tr.size == nf.size == tf.size == k):
        raise DataError(f"cycle validation: {nr.size} reference speeds, {tr.size} reference "
                        f"torques, {nf.size} feedback speeds, {tf.size} feedback torques")
    rules = _rules(omit)
    with np.errstate(invalid="ignore"):
        mot = (np.asarray(motoring, dtype=bool) if motoring is not None
               else ~np.isfinite(tr) | (tr < 0))
        if demand is None:
            dem = np.where(mot | (np.nan_to_num(tr, nan=-1.0) <= 0.0), -1, 0)
        else:
            dem = np.asarray(demand, dtype=np.int64)
        if mot.size != k or dem.size != k:
            raise DataError(f"cycle validation: motoring and demand need {k} values, one per "
                            "reference point")
        keep = {s: np.ones(k, dtype=bool) for s in SIGNALS}
        by: dict[str, dict[str, int]] = {s: {} for s in SIGNALS}

        def drop(rule: str, mask: np.ndarray, signals: Sequence[str]) -> None:
            for s in signals:
                new = mask & keep[s]
                if new.any():
                    by[s][rule] = by[s].get(rule, 0) + int(new.sum())
                keep[s] &= ~mask

        low, high = dem < 0, dem > 0
        tol_t = 0.02 * limits.max_torque_nm
        if "motoring" in rules:
            drop("motoring", low & mot, ("torque", "power"))
        if "idle" in rules:
            idle = (np.isclose(nr, limits.warm_idle_rpm, rtol=0.0, atol=1e-6) & (tr == 0.0)
                    & (np.abs(tf - tr) < tol_t))
            drop("idle", low & idle, ("speed", "power"))
        if "enhanced-idle" in rules and enhanced_idle_rpm is not None:
            drop("enhanced-idle", low & (nr < float(enhanced_idle_rpm)) & (tr > 0.0),
                 ("speed", "power"))
        # excess over (below) the reference in units of its tolerance: the larger one is omitted
        ex_n = (nf - nr) / (0.02 * np.maximum(nr, 1e-9))
        ex_t = (tf - tr) / tol_t
        for rule, sel, sgn in (("min-demand", low, 1.0), ("max-demand", high, -1.0)):
            if rule not in rules:
                continue
            en, et = sgn * ex_n, sgn * np.nan_to_num(ex_t, nan=-np.inf)
            beyond_both = (en > 1.0) & (et > 1.0)
            cand = sel & ((en > 0.0) | (et > 0.0)) & ~beyond_both & keep["torque"] & keep["speed"]
            tq = cand & (et >= en)
            drop(rule, tq, ("torque", "power"))
            drop(rule, cand & ~tq, ("speed", "power"))
    return keep, by


def validate_cycle(reference_speed: Sequence[float] | np.ndarray,
                   reference_torque: Sequence[float] | np.ndarray,
                   feedback_speed: Sequence[float] | np.ndarray,
                   feedback_torque: Sequence[float] | np.ndarray,
                   limits: CycleLimits, *, motoring: Sequence[bool] | np.ndarray | None = None,
                   demand: Sequence[int] | np.ndarray | None = None,
                   omit: bool | Iterable[str] = True, enhanced_idle_rpm: float | None = None,
                   shift_s: float = 0.0, work_kwh: float | None = None,
                   reference_work_kwh: float | None = None) -> CycleValidation:
    """40 CFR 1065.514 on one test interval given per reference point (rpm, N·m).

    Power is speed × torque for reference and feedback alike (kW). ``omit``: True applies every
    rule of :data:`OMISSION_RULES` (they are permissions, 1065.514(d)), False none, or a subset
    by name; ``motoring``, ``demand``, ``enhanced_idle_rpm`` as :func:`omission_masks`. A point
    kept in a regression must have finite reference and feedback values. ``shift_s``,
    ``work_kwh`` and ``reference_work_kwh`` are recorded in the result (the caller sampled the
    feedback; see :func:`validate_plant_run`).
    """
    nr, tr, nf, tf = (np.asarray(a, dtype=np.float64).ravel()
                      for a in (reference_speed, reference_torque, feedback_speed, feedback_torque))
    keep, by = omission_masks(nr, tr, nf, tf, limits,
                              motoring=None if motoring is None else np.asarray(motoring).ravel(),
                              demand=None if demand is None else np.asarray(demand).ravel(),
                              omit=omit, enhanced_idle_rpm=enhanced_idle_rpm)
    pairs = {"speed": (nr, nf), "torque": (tr, tf), "power": (tr * nr * _KW, tf * nf * _KW)}
    table = limits.table()
    out = {}
    for s in SIGNALS:
        x, y = pairs[s]
        m = keep[s]
        missing = int(np.sum(m & ~(np.isfinite(x) & np.isfinite(y))))
        if missing:
            hint = (" (motoring points: allow the 'motoring' omission or give their motoring "
                    "torque)" if s != "speed" and "motoring" not in _rules(omit) else "")
            raise DataError(f"cycle validation, {s}: {missing} kept point(s) have no finite "
                            f"reference or feedback value{hint}")
        try:
            reg = regression(x[m], y[m])
        except DataError as e:
            raise DataError(f"cycle validation, {s}: {e}") from None
        passed = {k: _meets(k, getattr(reg, k), table[s][k]) for k in STATISTICS}
        out[s] = SignalValidation(s, reg, table[s], passed, int(nr.size - m.sum()), by[s])
    return CycleValidation(out, limits, int(nr.size), float(shift_s), work_kwh, reference_work_kwh)


# --- the built-in engine -------------------------------------------------------------------------
def builtin_limits() -> CycleLimits:
    """:class:`CycleLimits` of the built-in engine: its full-load curve and 500 rpm warm idle."""
    from sfdia.plant.cycles import N_IDLE, full_load_curve

    n, m = full_load_curve()
    return CycleLimits.from_map(n, m, N_IDLE)


def validate_plant_run(table: Table, cycle: Cycle, *, limits: CycleLimits | None = None,
                       omit: bool | Iterable[str] = True, shift_s: float = 0.0
                       ) -> CycleValidation:
    """1065.514 on a run of the built-in engine (an ``EngineSimulator`` table) against its
    ``cycle`` (:class:`sfdia.plant.cycles.Cycle`, the reference points, 1 Hz for the WHTC).

    Feedback: the true engine speed (``RPM_true``, the dynamometer's) and the brake torque
    (``torque_nm``) at each reference point's time plus ``shift_s`` (1065.514(c); linear
    interpolation between samples, points past the record dropped). Operator demand: minimum at
    the reference's motoring points and where it asks zero torque or less; maximum where the
    EMS limited the fuel (``fuel_limited``: the torque controller asked more than the engine
    could give). Cycle work: positive brake power integrated over the run against the
    reference's positive work (:meth:`Cycle.positive_work_kwh`).
    """
    from sfdia.plant.simulator import summarize

    limits = limits or builtin_limits()
    t = np.asarray(table.t, dtype=np.float64)
    if t.size < 2:
        raise DataError("cycle validation: the run has fewer than two samples")
    need = ("RPM_true", "torque_nm", "fuel_limited")
    missing = [c for c in need if c not in table.channels]
    if missing:
        raise DataError(f"cycle validation: the run has no {', '.join(missing)} channel(s) "
                        "(a table of the built-in engine is needed)")
    sh = float(shift_s)
    if not math.isfinite(sh):
        raise ConfigError(f"shift_s: expected a finite number of seconds, got {shift_s!r}")
    tc = np.asarray(cycle.t, dtype=np.float64) + sh
    inside = (tc >= t[0] - 1e-9) & (tc <= t[-1] + 1e-9)
    if int(inside.sum()) < 3:
        raise DataError("cycle validation: fewer than 3 reference points fall inside the run")
    tc = tc[inside]
    nf, tf, lim = (np.interp(tc, t, table.array([c])[:, 0]) for c in need)
    tr = np.asarray(cycle.torque_nm, dtype=np.float64)[inside]
    mot = np.asarray(cycle.motoring, dtype=bool)[inside] | ~np.isfinite(tr)
    demand = np.where(mot | (np.nan_to_num(tr, nan=-1.0) <= 0.0), -1, np.where(lim > 0.5, 1, 0))
    ref_work = _reference_work(cycle, float(t[-1] + (t[1] - t[0])))
    return validate_cycle(np.asarray(cycle.speed_rpm, dtype=np.float64)[inside], tr, nf, tf,
                          limits, motoring=mot, demand=demand, omit=omit, shift_s=sh,
                          work_kwh=summarize(table)["work_kwh"], reference_work_kwh=ref_work)


def _reference_work(cycle: Cycle, duration_s: float) -> float:
    """The reference's positive work over the run's duration (kWh)."""
    if duration_s + 1e-9 < float(cycle.duration_s):
        cycle = cycle.truncated(duration_s)
    return float(cycle.positive_work_kwh())
