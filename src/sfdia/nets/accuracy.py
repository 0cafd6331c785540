"""How closely an estimate follows its signal: the seed's RMS error in per cent of range.

Used by training (the hyper-parameter search picks by it) and by evaluation (the accuracy of
an accommodated sensor), so it lives below both (:mod:`sfdia.evaluation.metrics` re-exports it).
"""

from __future__ import annotations

import math

import numpy as np

from sfdia.errors import DataError


def rms_pct(y: np.ndarray, yhat: np.ndarray, span: float | None = None) -> float | None:
    """Seed eq. 26: 100 · sqrt(mean((y − ŷ)²)) / (max y − min y).

    Samples where either value is missing (NaN) are left out. ``span`` overrides the normaliser
    (max y − min y of the samples given). None when no sample is left or the range is zero.
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    yhat = np.asarray(yhat, dtype=np.float64).ravel()
    if y.shape != yhat.shape:
        raise DataError(f"rms_pct: y has {y.size} samples, the estimate {yhat.size}")
    ok = np.isfinite(y) & np.isfinite(yhat)
    if not ok.any():
        return None
    if span is None:
        span = float(y[ok].max() - y[ok].min())
    if not span > 0:
        return None
    return float(100.0 * math.sqrt(float(np.mean((y[ok] - yhat[ok]) ** 2))) / span)
