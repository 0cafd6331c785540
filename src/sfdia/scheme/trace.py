"""What a scheme run records, sample by sample (the input of every metric and plot)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sfdia.errors import DataError


@dataclass
class SchemeTrace:
    """Arrays of one run. (n,) per sample; (n, m) all sensors; (n, k) monitored sensors.

    S raw sensor values fed to the scheme (faults included), V validated output, A approximation-bank
    estimates, G residual-bank estimates, R = S − G residuals, R_fast/R_slow filtered residuals,
    LE learning enable of each sensor (1 = its fast residual is below T_fast), AE accommodation
    (1 = replaced by A), latched, learning (1 = online learning on), thresholds per monitored sensor;
    T_slow_eff (n, k) the episode threshold in force at each sample where it varies (a threshold
    schedule or a transient allowance; None: the constant T_slow); commissioning the
    re-calibration of a run with a commissioning stretch.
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

    @property
    def n(self) -> int:
        return int(np.shape(self.t)[0])

    def sensor_index(self, sensor: str) -> int:
        """Column of ``sensor`` in S and V (all sensors)."""
        if sensor not in self.names:
            raise DataError(f"sensor {sensor!r} is not in the run; sensors: {', '.join(self.names)}")
        return self.names.index(sensor)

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
    return SchemeTrace(cat("t"), p0.names, p0.monitored, cat("S"), cat("V"), cat("A"), cat("G"),
                       cat("R"), cat("R_fast"), cat("R_slow"), cat("LE"), cat("AE"),
                       cat("latched"), cat("learning"), p0.T_fast, p0.T_slow, p0.T_release, eff,
                       parts[-1].commissioning)
