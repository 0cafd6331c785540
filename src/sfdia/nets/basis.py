"""The linear-in-parameters part of an estimator: ŷ_lin(x) = pᵀ φ(x) over a fixed basis φ.

Two bases, in scaled inputs x ∈ Rⁿ:

* ``affine`` (kind 0): φ(x) = [1, x₁, …, xₙ] — the seed's ADALINE (eq. 11);
* ``quadratic`` (kind 1): φ(x) = [1, x₁, …, xₙ, x₁x₁, x₁x₂, …, xₙxₙ] — every product xₐx_b with
  a ≤ b, in that order: a second-order polynomial (the "quadratic ridge" peer, and the linear part
  of the ``poly2+emran`` family).

Weights p are fitted by ridge regression (:func:`fit_basis`); the intercept is not penalised.
:func:`basis_forward` is the compiled evaluation the scheme's step inlines.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sfdia.errors import ConfigError

BASES = ("affine", "quadratic")
KIND_AFFINE = 0
KIND_QUADRATIC = 1


def basis_kind(name: str) -> int:
    if name not in BASES:
        raise ConfigError(f"estimator basis {name!r}; allowed: {', '.join(BASES)}")
    return BASES.index(name)


def basis_size(kind: int, n_inputs: int) -> int:
    """Length of φ(x) (and of the weight vector p) for ``n_inputs`` inputs."""
    n = int(n_inputs)
    return 1 + n if kind == KIND_AFFINE else 1 + n + n * (n + 1) // 2


@njit(cache=True)
def basis_forward(x, p, kind):
    """pᵀ φ(x) for the basis ``kind`` (module docstring), summed in φ's order."""
    n = x.shape[0]
    s = p[0]
    for j in range(n):
        s += p[j + 1] * x[j]
    if kind == KIND_QUADRATIC:
        q = n + 1
        for a in range(n):
            xa = x[a]
            for b in range(a, n):
                s += p[q] * (xa * x[b])
                q += 1
    return s


@njit(cache=True)
def basis_predict_batch(X, p, kind):
    out = np.empty(X.shape[0])
    for k in range(X.shape[0]):
        out[k] = basis_forward(X[k], p, kind)
    return out


def design(X: np.ndarray, kind: int) -> np.ndarray:
    """φ(x) of every row of ``X``, (n, basis_size) — the order of :func:`basis_forward`."""
    X = np.asarray(X, dtype=np.float64)
    n, m = X.shape
    cols = [np.ones((n, 1)), X]
    if kind == KIND_QUADRATIC:
        a, b = np.triu_indices(m)
        cols.append(X[:, a] * X[:, b])
    return np.hstack(cols)


def fit_basis(X: np.ndarray, y: np.ndarray, kind: int, ridge: float) -> np.ndarray:
    """Ridge weights p of y ≈ pᵀ φ(x) over the rows with no NaN: (ΦᵀΦ + αI′) p = Φᵀy with
    α = ``ridge`` · trace(ΦᵀΦ)/size (a penalty relative to the data's own scale) and I′ the
    identity without the intercept. A tiny ``ridge`` (1e-9) is plain least squares that stays
    well posed when inputs are collinear (the seed's ADALINE)."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
    A = design(X[ok], kind)
    G = A.T @ A
    reg = float(ridge) * max(1.0, float(np.trace(G)) / G.shape[0]) * np.eye(G.shape[0])
    reg[0, 0] = 0.0
    return np.linalg.solve(G + reg, A.T @ y[ok])
