"""What a scheme run records, sample by sample (the input of every metric and plot)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sfdia.errors import DataError


@dataclass(frozen=True)
class HandBack:
    """One stretch of consecutive samples where a suspect sensor (in an episode or latched) was
    passed on to the EMS unreplaced because the inputs were outside the training domain:
    first and last sample times (s), samples, whether it was latched, and the largest
    deviation S − A of the reading from the sensor's estimate over the stretch (sensor unit)."""

    sensor: str
    t_start: float
    t_end: float
    samples: int
    latched: bool
    max_deviation: float

    def to_dict(self) -> dict:
        return {"sensor": self.sensor, "t_start_s": self.t_start, "t_end_s": self.t_end,
                "samples": self.samples, "latched": self.latched,
                "max_deviation": self.max_deviation}


def hand_back_summary(items: list[HandBack]) -> dict:
    """Counts per sensor (stretches, samples) and the list, for result files."""
    per: dict[str, dict[str, int]] = {}
    for h in items:
        d = per.setdefault(h.sensor, {"stretches": 0, "samples": 0})
        d["stretches"] += 1
        d["samples"] += h.samples
    return {"count": len(items), "samples": int(sum(h.samples for h in items)),
            "per_sensor": per, "list": [h.to_dict() for h in items]}


def hand_back_lines(items: list[HandBack], unit: dict[str, str] | None = None,
                    limit: int = 10) -> list[str]:
    """Console lines: a count, then one line per stretch (at most ``limit``)."""
    if not items:
        return []
    n = sum(h.samples for h in items)
    lines = [f"handed back to the EMS outside the training domain: {len(items)} stretch(es), "
             f"{n} sample(s) (the raw reading of a suspect sensor went on unreplaced)"]
    for h in items[:limit]:
        u = f" {unit[h.sensor]}" if unit and h.sensor in unit else ""
        dev = (f"{h.max_deviation:+.4g}{u}" if h.max_deviation is not None
               and math.isfinite(h.max_deviation) else "n/a (no estimate)")
        lines.append(f"  {h.sensor}: {h.t_start:.1f}–{h.t_end:.1f} s, {h.samples} samples"
                     f"{' (latched)' if h.latched else ''}, reading − estimate up to {dev}")
    if len(items) > limit:
        lines.append(f"  … and {len(items) - limit} more (see the result file)")
    return lines


@dataclass
class SchemeTrace:
    """Arrays of one run. (n,) per sample; (n, m) all sensors; (n, k) monitored sensors.

    S raw sensor values fed to the scheme (faults included), V validated output, A approximation-bank
    estimates, G residual-bank estimates, R = S − G residuals, R_fast/R_slow filtered residuals,
    LE learning enable of each sensor (1 = its fast residual is below T_fast), AE accommodation
    (1 = replaced by A), latched, learning (1 = online learning on), thresholds per monitored sensor;
    T_slow_eff (n, k) the episode threshold in force at each sample where it varies (a threshold
    schedule or a transient allowance; None: the constant T_slow); commissioning the
    re-calibration of a run with a commissioning stretch; handed_back (n, k) 1 where a sensor in
    an episode or latched was handed back to the EMS because the inputs had left the training
    domain (V = S there; None: not recorded).
    """

    t: np.ndarray
    names: list[str]
    monitored: list[str]
    S: np.ndarray
    V: np.ndarray
    A: np.ndarray
    G: np.ndarray
    R: np.ndarray
    R_fast: np.ndarray
    R_slow: np.ndarray
    LE: np.ndarray
    AE: np.ndarray
    latched: np.ndarray
    learning: np.ndarray
    T_fast: np.ndarray
    T_slow: np.ndarray
    T_release: np.ndarray
    T_slow_eff: np.ndarray | None = None
    #: with ``commission_s`` > 0: :meth:`sfdia.scheme.runtime.Scheme.commissioning` after the run
    commissioning: dict | None = None
    handed_back: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(np.shape(self.t)[0])

    def sensor_index(self, sensor: str) -> int:
        """Column of ``sensor`` in S and V (all sensors)."""
        if sensor not in self.names:
            raise DataError(f"sensor {sensor!r} is not in the run; sensors: {', '.join(self.names)}")
        return self.names.index(sensor)

    def hand_backs(self) -> list[HandBack]:
        """The stretches where a suspect sensor was handed back to the EMS, in time order."""
        if self.handed_back is None or self.n == 0:
            return []
        out = []
        hb = np.asarray(self.handed_back, dtype=bool)
        for i, sensor in enumerate(self.monitored):
            col = hb[:, i]
            if not col.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate(([0], col.astype(np.int8), [0]))))
            j = self.sensor_index(sensor)
            for a, b in zip(edges[::2], edges[1::2], strict=True):
                dev = self.S[a:b, j] - self.A[a:b, i]
                k = int(np.nanargmax(np.abs(dev))) if np.isfinite(dev).any() else 0
                out.append(HandBack(sensor, float(self.t[a]), float(self.t[b - 1]), int(b - a),
                                    bool(self.latched[a:b, i].any()), float(dev[k])))
        return sorted(out, key=lambda h: (h.t_start, h.sensor))

    def monitored_index(self, sensor: str) -> int:
        """Column of monitored ``sensor`` in the (n, k) arrays."""
        if sensor not in self.monitored:
            raise DataError(f"sensor {sensor!r} is not monitored; monitored: {', '.join(self.monitored)}")
        return self.monitored.index(sensor)


def concat_traces(parts: list[SchemeTrace]) -> SchemeTrace:
    """Consecutive runs of one scheme (its state carried from one to the next) as one trace;
    thresholds from the first, the commissioning report from the last."""
    if len(parts) == 1:
        return parts[0]
    p0 = parts[0]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=0)

    eff = None if p0.T_slow_eff is None else cat("T_slow_eff")
    hb = None if any(p.handed_back is None for p in parts) else cat("handed_back")
    return SchemeTrace(cat("t"), p0.names, p0.monitored, cat("S"), cat("V"), cat("A"), cat("G"),
                       cat("R"), cat("R_fast"), cat("R_slow"), cat("LE"), cat("AE"),
                       cat("latched"), cat("learning"), p0.T_fast, p0.T_slow, p0.T_release, eff,
                       parts[-1].commissioning, hb)
