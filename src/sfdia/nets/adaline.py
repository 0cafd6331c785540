"""ADALINE: the linear part of the hybrid estimator, ŷ_lin(x) = p₀ + Σⱼ pⱼ xⱼ.

The seed computes the weights by least squares on nominal training data (its Table 1) and freezes
them online; so do we. A small ridge term keeps the solve well posed when inputs are collinear.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def fit_adaline(X: np.ndarray, y: np.ndarray, ridge: float = 1e-9) -> np.ndarray:
    """Least-squares weights ``p`` (bias first) of ``y ≈ p[0] + X @ p[1:]``, rows with NaN skipped."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
    A = np.column_stack([np.ones(int(ok.sum())), X[ok]])
    b = y[ok]
    # normal equations with a tiny ridge (not on the bias) are stable for these small systems
    G = A.T @ A
    reg = ridge * max(1.0, float(np.trace(G)) / G.shape[0]) * np.eye(G.shape[0])
    reg[0, 0] = 0.0
    return np.linalg.solve(G + reg, A.T @ b)


@njit(cache=True)
def adaline_forward(x, p):
    s = p[0]
    for j in range(x.shape[0]):
        s += p[j + 1] * x[j]
    return s


@njit(cache=True)
def adaline_predict_batch(X, p):
    out = np.empty(X.shape[0])
    for k in range(X.shape[0]):
        out[k] = adaline_forward(X[k], p)
    return out
