"""What a scheme run records, sample by sample (the input of every metric and plot)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SchemeTrace:
    """Arrays of one run. (n,) per sample; (n, m) all sensors; (n, k) monitored sensors.

    S raw sensor values fed to the scheme (faults included), V validated output, A approximation-bank
    estimates, G residual-bank estimates, R = S − G residuals, R_fast/R_slow filtered residuals,
    LE learning enable of each sensor (1 = its fast residual is below T_fast), AE accommodation
    (1 = replaced by A), latched, learning (1 = online learning on), thresholds per monitored sensor.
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

    def col(self, sensor: str) -> int:
        """Column of ``sensor`` in the (n, k) arrays."""
        return self.monitored.index(sensor)
