"""A radial-basis-function network fitted in one batch: centres by k-means, widths from the
centres' spacing, weights by ridge regression together with the polynomial part.

The same network as EMRAN's (ŷ = pᵀφ(x) + Σᵢ wᵢ exp(−‖x − cᵢ‖²/2σᵢ²), no bias in the RBF part),
so the scheme's compiled step evaluates it unchanged; only the fitting differs. EMRAN places
neurons one sample at a time and adjusts them by small gradient steps in one pass, which leaves
much of a smooth map unfitted; the classic two-stage RBF fit places N centres where the training
data are (k-means), sets σᵢ = λ·(distance from cᵢ to its nearest other centre), and solves all
weights at once by least squares — a kernel regression in the spirit of MSET, the strongest
peer measured on boost pressure (``benchmarks/peers.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.vq import kmeans2

from sfdia.nets.basis import design

#: fewest training rows per centre (fewer rows: fewer centres)
ROWS_PER_CENTRE = 20


def choose_centres(X: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` centres (n, d) by k-means++ on the rows of ``X`` (seeded, so reproducible); empty
    clusters are dropped, duplicates removed."""
    X = np.asarray(X, dtype=np.float64)
    n = int(max(1, min(n, len(X) // ROWS_PER_CENTRE)))
    rng = np.random.default_rng(seed)
    # k-means on at most 20 000 rows: the centres are where the data are, not a fit of them
    sub = X if len(X) <= 20_000 else X[rng.choice(len(X), 20_000, replace=False)]
    C, lab = kmeans2(sub, n, minit="++", seed=rng, iter=20)
    used = np.unique(lab)
    return np.unique(C[used], axis=0)


def widths(C: np.ndarray, lam: float, floor: float = 1e-4) -> np.ndarray:
    """σᵢ = λ·(distance from centre i to its nearest other centre), at least ``floor``."""
    if len(C) < 2:
        return np.full(len(C), max(lam, floor))
    d2 = ((C[:, None, :] - C[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    return np.maximum(lam * np.sqrt(d2.min(axis=1)), floor)


def rbf_design(X: np.ndarray, C: np.ndarray, sig: np.ndarray) -> np.ndarray:
    """Φ (n, N): exp(−‖xₖ − cᵢ‖² / 2σᵢ²)."""
    X = np.asarray(X, dtype=np.float64)
    d2 = (X * X).sum(1)[:, None] + (C * C).sum(1)[None, :] - 2.0 * X @ C.T
    np.maximum(d2, 0.0, out=d2)
    return np.exp(-d2 / (2.0 * sig * sig)[None, :])


def gram(X: np.ndarray, y: np.ndarray, kind: int, C: np.ndarray, sig: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray]:
    """(AᵀA, Aᵀy) of A = [φ(x), Φ(x)], accumulated in blocks of rows (bounded memory)."""
    nb = design(X[:1], kind).shape[1] + len(C)
    G = np.zeros((nb, nb))
    b = np.zeros(nb)
    for a in range(0, len(X), 16_384):
        A = np.hstack([design(X[a:a + 16_384], kind), rbf_design(X[a:a + 16_384], C, sig)])
        G += A.T @ A
        b += A.T @ y[a:a + 16_384]
    return G, b


def solve(G: np.ndarray, b: np.ndarray, n_poly: int, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge weights (p, w) from the normal equations: penalty α·trace(G)/size on every weight
    but the intercept (the same relative penalty as :func:`sfdia.nets.basis.fit_basis`)."""
    reg = float(alpha) * max(1.0, float(np.trace(G)) / G.shape[0]) * np.ones(G.shape[0])
    reg[0] = 0.0
    z = np.linalg.solve(G + np.diag(reg), b)
    return z[:n_poly], z[n_poly:]
