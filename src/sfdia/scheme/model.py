"""A trained SFDIA model: the two estimator banks, their inputs and scaling, and the thresholds.

* residual bank — one estimator g_i per monitored sensor, inputs: trusted features only;
* approximation bank — one estimator f_i per monitored sensor, inputs: every other sensor's feature
  taken from the validated vector.

Features are the sensors themselves plus optional low-pass filtered copies (``Feature``), scaled to
[0, 1] with ``lo``/``span`` taken over the training data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, ModelError
from sfdia.nets import HybridEstimator
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import SensorConfig


@dataclass(frozen=True)
class Feature:
    """A low-pass filtered copy of sensor ``source`` with time constant ``tau_s`` (history input)."""

    source: str
    tau_s: float

    @property
    def name(self) -> str:
        return f"{self.source}@lp{self.tau_s:g}s"

    def coefficient(self, rate_hz: float) -> float:
        return math.exp(-1.0 / (rate_hz * self.tau_s))

    @classmethod
    def parse(cls, text: str) -> Feature:
        """``"CT@lp60s"`` or ``"CT:60"``."""
        try:
            if "@lp" in text:
                src, tau = text.split("@lp")
                tau = tau.rstrip("s")
            else:
                src, tau = text.split(":")
            tau_s = float(tau)
            if not src.strip():
                raise ValueError(text)
        except ValueError:
            raise ConfigError(
                f"history feature {text!r}: expected SENSOR@lpTAUs or SENSOR:TAU (e.g. RPM@lp30s)"
            ) from None
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise ConfigError(f"history feature {text!r}: time constant must be a finite number "
                              "of seconds > 0")
        return cls(src, tau_s)


#: the jump test's residual (:class:`Thresholds`, ``jump``)
JUMP_FILTERS = ("fast", "slow")


@dataclass
class Thresholds:
    """Per monitored sensor: T_fast (LE), T_slow (AE), and how they were calibrated.

    ``schedule`` (optional, per sensor): T_slow as a step function of the activity act of the
    sensor's residual-bank estimate (see :mod:`sfdia.scheme.kernel`, step 5): ``{name:
    (edges, values)}`` with ``len(values) == len(edges) + 1``, edges increasing (act in sensor units
    per second), values positive and non-decreasing; T_slow of a scheduled sensor is ``values[0]``
    (its threshold in calm operation). Sensors without an entry keep their constant T_slow.

    ``schedule_on`` (optional, per scheduled sensor): a *regime* schedule — the step variable is
    the named feature of the model (a trusted sensor or a history feature of one, e.g.
    ``OT@lp60s``, in its own units) instead of act; its values may fall or rise with it (a warm-up
    below the edge, warm operation above), and T_slow of such a sensor is ``values[-1]`` (the
    regime above the last edge: the warm engine). :class:`sfdia.scheme.runtime.Scheme` refuses a
    variable that reads a monitored sensor: a failure must not move its own threshold.

    ``dwell`` (optional, per regime-scheduled sensor): seconds the variable must have stayed at
    or above the last edge before the top regime's T_slow applies (until then the regime below
    it holds); counted from the time it got there or the run (re)started, e.g. a warm restart
    whose oil is hot at once while the coolant's thermostat is still finding its place.

    ``stuck`` (optional, per sensor): the stuck-at check's ``(stuck_s, stuck_move)`` (see
    :mod:`sfdia.scheme.kernel`, step 5): an episode while a reading has not changed for stuck_s
    seconds and the residual-bank estimate moved over at least stuck_move (sensor units)
    meanwhile. Sensors without an entry have no stuck-at check.

    ``jump`` (optional, per sensor): the jump test's ``(filter, tau_s, T_jump)`` (see
    :mod:`sfdia.scheme.kernel`, step 5): an episode also starts when the ``"fast"`` or
    ``"slow"`` filtered residual J has moved by more than T_jump from B, its own low-pass over
    tau_s seconds (held during an episode), and ends only once |J − B| is back below
    release_ratio × T_jump as well.
    A step is a jump from where the residual has been, whatever an engine's own offset; a slowly
    moving residual (a warm-up the estimate lags, a drift) is left to T_slow. Sensors without an
    entry have no jump test.
    """

    T_fast: np.ndarray
    T_slow: np.ndarray
    method: str = "manual"
    details: dict[str, Any] = field(default_factory=dict)
    schedule: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    stuck: dict[str, tuple[float, float]] = field(default_factory=dict)
    schedule_on: dict[str, str] = field(default_factory=dict)
    dwell: dict[str, float] = field(default_factory=dict)
    jump: dict[str, tuple[str, float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        bad = sorted(set(self.schedule_on) - set(self.schedule))
        if bad:
            raise ModelError(f"threshold schedule of {bad[0]}: a regime variable "
                             f"({self.schedule_on[bad[0]]}) but no schedule")
        bad = sorted(set(self.dwell) - set(self.schedule_on))
        if bad:
            raise ModelError(f"threshold schedule of {bad[0]}: a dwell but no regime schedule")
        for name, d in self.dwell.items():
            if not (isinstance(d, int | float) and not isinstance(d, bool) and math.isfinite(d)
                    and d >= 0):
                raise ModelError(f"threshold schedule of {name}: expected a dwell >= 0 s, got "
                                 f"{d!r}")
        for name, (filt, tau, tj) in self.jump.items():
            if filt not in JUMP_FILTERS or not (math.isfinite(tau) and tau > 0
                                                and math.isfinite(tj) and tj > 0):
                raise ModelError(f"jump test of {name}: expected a filter ({', '.join(JUMP_FILTERS)}), "
                                 f"a time constant > 0 s and a threshold > 0, got {filt!r}, "
                                 f"{tau!r} s and {tj!r}")
        for name, (dur, move) in self.stuck.items():
            if not (math.isfinite(dur) and dur > 0 and math.isfinite(move) and move >= 0):
                raise ModelError(f"stuck-at check of {name}: expected a duration > 0 s and a "
                                 f"movement >= 0, got {dur!r} s and {move!r}")
        for name, (edges, values) in self.schedule.items():
            e = np.asarray(edges, dtype=np.float64)
            v = np.asarray(values, dtype=np.float64)
            if name in self.schedule_on:
                # a regime schedule: edges in the feature's units (any sign), values either way
                if (e.ndim != 1 or v.shape != (e.size + 1,) or not np.all(np.isfinite(e))
                        or np.any(np.diff(e) <= 0) or not np.all(v > 0)
                        or not np.all(np.isfinite(v))):
                    raise ModelError(
                        f"threshold schedule of {name} on {self.schedule_on[name]}: expected "
                        f"increasing finite edges and one more positive value, got edges "
                        f"{e.tolist()}, values {v.tolist()}")
                continue
            if (e.ndim != 1 or v.shape != (e.size + 1,) or not np.all(np.isfinite(e))
                    or np.any(np.diff(e) <= 0) or np.any(e < 0) or not np.all(v > 0)
                    or not np.all(np.isfinite(v)) or np.any(np.diff(v) < 0)):
                raise ModelError(
                    f"threshold schedule of {name}: expected increasing edges >= 0 and one more "
                    f"positive, non-decreasing value, got edges {e.tolist()}, values {v.tolist()}")

    def stuck_on_continuous(self) -> list[str]:
        """Sensors whose stuck-at check was calibrated on readings that never repeated (no flat
        stretch in the validation data: a simulation's continuous values). Such a check cannot
        tell a quantised reading's flat stretch from a frozen one, so where the readings arrive
        quantised (a J1939 or OBD-II bus) it is turned off (:meth:`Scheme.disable_stuck_check`)."""
        rep = (self.details or {}).get("stuck") or {}
        return [n for n in self.stuck if rep.get(n, {}).get("flat_runs", 1) == 0]

    def schedule_arrays(self, monitored: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(edges (k, nb − 1), values (k, nb)) for the compiled step: unscheduled sensors get
        their constant T_slow; shorter schedules are padded (edges +inf, the last value)."""
        bad = sorted(set(self.schedule) - set(monitored))
        if bad:
            raise ModelError(f"threshold schedule for {bad[0]}: not a monitored sensor; "
                             f"monitored: {', '.join(monitored)}")
        nb = max([len(v) for _, v in self.schedule.values()] + [1])
        k = len(monitored)
        edges = np.full((k, nb - 1), np.inf)
        values = np.empty((k, nb))
        for i, name in enumerate(monitored):
            e, v = self.schedule.get(name, ([], [float(self.T_slow[i])]))
            edges[i, : len(e)] = e
            values[i, : len(v)] = v
            values[i, len(v):] = v[-1]
        return edges, values

    def to_dict(self, monitored: list[str]) -> dict[str, Any]:
        d = {
            "method": self.method,
            "T_fast": {n: float(v) for n, v in zip(monitored, self.T_fast, strict=True)},
            "T_slow": {n: float(v) for n, v in zip(monitored, self.T_slow, strict=True)},
            "details": self.details,
        }
        if self.stuck:
            d["stuck"] = {n: {"stuck_s": float(a), "stuck_move": float(b)}
                          for n, (a, b) in self.stuck.items()}
        if self.jump:
            d["jump"] = {n: {"filter": f, "tau_s": float(a), "T_jump": float(b)}
                         for n, (f, a, b) in self.jump.items()}
        if self.schedule:
            d["T_slow_schedule"] = {
                n: ({"on": self.schedule_on[n], "edges": [float(x) for x in e]}
                    if n in self.schedule_on else {"act_edges": [float(x) for x in e]})
                | {"T_slow": [float(x) for x in v]}
                | ({"dwell_s": float(self.dwell[n])} if n in self.dwell else {})
                for n, (e, v) in self.schedule.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], monitored: list[str]) -> Thresholds:
        try:
            tf = np.array([float(d["T_fast"][n]) for n in monitored])
            ts = np.array([float(d["T_slow"][n]) for n in monitored])
            raw = d.get("T_slow_schedule") or {}
            sched = {str(n): ([float(x) for x in (e["edges"] if "on" in e else e["act_edges"])],
                              [float(x) for x in e["T_slow"]]) for n, e in raw.items()}
            sched_on = {str(n): str(e["on"]) for n, e in raw.items() if "on" in e}
            dwell = {str(n): float(e["dwell_s"]) for n, e in raw.items() if "dwell_s" in e}
            stuck = {str(n): (float(e["stuck_s"]), float(e["stuck_move"]))
                     for n, e in (d.get("stuck") or {}).items()}
            jump = {str(n): (str(e["filter"]), float(e["tau_s"]), float(e["T_jump"]))
                    for n, e in (d.get("jump") or {}).items()}
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelError(f"thresholds: missing or invalid entry {exc}") from None
        for label, entries in (("stuck-at check", stuck), ("jump test", jump)):
            bad = sorted(set(entries) - set(monitored))
            if bad:
                raise ModelError(f"thresholds: {label} for {bad[0]}: not a monitored sensor; "
                                 f"monitored: {', '.join(monitored)}")
        return cls(tf, ts, d.get("method", "manual"), d.get("details", {}), sched, stuck,
                   sched_on, dwell, jump)


class FeatureSpace:
    """The estimators' inputs of a model with a ``config`` and history ``features``: every
    sensor, then each history feature (what :func:`feature_matrix` builds), by name."""

    config: SensorConfig
    features: list[Feature]

    @property
    def feature_names(self) -> list[str]:
        return self.config.names + [f.name for f in self.features]

    def feature_index(self, name: str) -> int:
        names = self.feature_names
        if name not in names:
            raise ModelError(f"estimator input {name!r} is not a feature of this model: {names}")
        return names.index(name)


@dataclass
class Model(FeatureSpace):
    config: SensorConfig
    rate_hz: float
    features: list[Feature]
    lo: np.ndarray
    span: np.ndarray
    residual: list[HybridEstimator]
    residual_inputs: list[list[str]]
    approximation: list[HybridEstimator]
    approximation_inputs: list[list[str]]
    settings: SchemeSettings = field(default_factory=SchemeSettings)
    thresholds: Thresholds | None = None
    validation_range: dict[str, tuple[float, float]] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    t_trained_s: float = 0.0

    @property
    def monitored(self) -> list[str]:
        return self.config.monitored

    def ranges(self) -> dict[str, float]:
        """Validation range (max − min) per sensor, for amplitudes given in % of range."""
        out = {n: self.config[n].span for n in self.config.names}
        out.update({n: hi - lo for n, (lo, hi) in self.validation_range.items()})
        return out

    def memory_bytes(self) -> int:
        total = self.lo.nbytes + self.span.nbytes
        for est in self.residual + self.approximation:
            total += sum(a.nbytes for a in (est.p, est.c, est.sig, est.w, est.count, est.ef))
        return total


def feature_matrix(model_or_names: Model, X: np.ndarray) -> np.ndarray:
    """Raw sensor matrix (n, m) → scaled feature matrix (n, m + q), low-pass features included.

    The low-pass filters start at the first sample's value, exactly as the compiled step does.
    """
    model = model_or_names
    n, m = X.shape
    F = np.empty((n, m + len(model.features)))
    F[:, :m] = X
    for e, feat in enumerate(model.features):
        a = feat.coefficient(model.rate_hz)
        src = X[:, model.config.index(feat.source)]
        F[:, m + e] = _lowpass(src, a)
    return (F - model.lo) / model.span


def _lowpass(x: np.ndarray, a: float) -> np.ndarray:
    """z_k = a·z_{k−1} + (1 − a)·x_k, restarted at z = x at the start of every run of finite
    values (a gap or a new recording must not leak the previous history); NaN where x is NaN."""
    from scipy.signal import lfilter

    out = np.full(len(x), np.nan)
    ok = np.isfinite(x)
    if not ok.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a0, b0 in zip(edges[::2], edges[1::2], strict=True):
        seg = x[a0:b0]
        out[a0] = seg[0]
        if b0 - a0 > 1:
            out[a0 + 1 : b0] = lfilter([1.0 - a], [1.0, -a], seg[1:], zi=[a * seg[0]])[0]
    return out
