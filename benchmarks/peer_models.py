"""Peer estimators for ``peers.py``: the simple models a residual bank is measured against.

Each peer estimates one monitored sensor from the same inputs as our residual bank (the trusted
sensors, optionally with low-pass history copies), scaled min–max on the training data as ours
are, and chooses its hyper-parameters on the validation data by the seed's RMS % (eq. 26), as our
EMRAN search does. Every peer is deterministic (fixed seeds, one BLAS/OpenMP thread).

* ``RidgePeer(1)`` — ridge regression, α from a grid;
* ``RidgePeer(2)`` — the same on every product of two inputs (``PolynomialFeatures(2)``);
* ``GBTPeer`` — gradient-boosted trees (``HistGradientBoostingRegressor``), leaves and number
  of trees chosen on validation;
* ``PCAPeer`` — PCA on the standardised [inputs, sensor]; the sensor's reconstruction error is
  e = C_jj · (z_j − z*_j) with C = I − P·Pᵀ and z*_j = −Σ_{k≠j} C_jk z_k / C_jj, the value of the
  sensor that the other signals imply (reconstruction-based estimate, Dunia & Qin). A residual
  in sensor units S − z*_j is the reconstruction error divided by the constant C_jj, so it gives
  the same decisions once the thresholds are calibrated on it, and z*_j does not depend on the
  sensor itself: it is the peer's estimate (and its replacement). Components chosen on
  validation;
* ``MSETPeer`` — Multivariate State Estimation Technique, inferential form: a memory matrix D
  of training states (the extremes of every signal, then states evenly spaced in the order of
  their norm), Gaussian similarity s(x, d) = exp(−‖x − d‖² / h²), weights w = (G + λI)⁻¹ s(x)
  with G the similarity of the memory with itself, normalised to sum 1, estimate ŷ = y_Dᵀ w.
  Bandwidth h and regularisation λ chosen on validation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.ensemble import HistGradientBoostingRegressor
from sklearn.linear_model import Ridge
from sklearn.preprocessing import PolynomialFeatures
from threadpoolctl import threadpool_limits

from sfdia.evaluation.metrics import rms_pct


def rms(y: np.ndarray, yhat: np.ndarray) -> float:
    r = rms_pct(y, yhat)
    return math.inf if r is None or not math.isfinite(r) else float(r)


def edges(chosen: dict[str, tuple[float, Sequence[float]]], upper_only: Sequence[str] = ()
          ) -> list[str]:
    """The hyper-parameters whose chosen value lies at an end of a grid of several values
    (``upper_only``: only the upper end counts, e.g. a ridge α at its smallest is least squares)."""
    return [k for k, (v, grid) in chosen.items()
            if len(grid) > 1 and (v == max(grid) or (v == min(grid) and k not in upper_only))]


class MinMax:
    """Inputs scaled to [0, 1] over the training data, as our estimators' inputs are."""

    def __init__(self, X: np.ndarray) -> None:
        self.lo = X.min(axis=0)
        span = X.max(axis=0) - self.lo
        self.span = np.where(span > 1e-12, span, 1.0)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return (X - self.lo) / self.span


class Peer:
    """fit(X_train, y_train, X_val, y_val) on raw inputs; predict(X) in sensor units."""

    name = "peer"

    def __init__(self, quick: bool = False) -> None:
        self.quick = quick
        self.chosen: dict[str, Any] = {}
        self.edge: list[str] = []
        self.val_rms = math.nan

    def fit(self, Xtr: np.ndarray, ytr: np.ndarray, Xva: np.ndarray, yva: np.ndarray) -> Peer:
        self.scale = MinMax(Xtr)
        with threadpool_limits(1):
            self._fit(self.scale(Xtr), ytr, self.scale(Xva), yva)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        with threadpool_limits(1):
            return self._predict(self.scale(X))

    def _fit(self, Ztr, ytr, Zva, yva) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def _predict(self, Z: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class RidgePeer(Peer):
    def __init__(self, degree: int, quick: bool = False) -> None:
        super().__init__(quick)
        self.degree = degree
        self.name = "ridge" if degree == 1 else "quadratic ridge"

    def _expand(self, Z: np.ndarray) -> np.ndarray:
        return Z if self.degree == 1 else self.poly.transform(Z)

    def _fit(self, Ztr, ytr, Zva, yva) -> None:
        self.poly = PolynomialFeatures(self.degree, include_bias=False).fit(Ztr)
        Ptr, Pva = self._expand(Ztr), self._expand(Zva)
        alphas = (1e-6, 1e-3, 1.0) if self.quick else tuple(10.0 ** np.arange(-8, 5))
        best = None
        for a in alphas:
            m = Ridge(alpha=a).fit(Ptr, ytr)
            r = rms(yva, m.predict(Pva))
            if best is None or r < best[0]:
                best = (r, a, m)
        self.val_rms, alpha, self.model = best
        self.chosen = {"alpha": alpha, "terms": int(Ptr.shape[1])}
        self.edge = edges({"alpha": (alpha, alphas)}, upper_only=("alpha",))

    def _predict(self, Z: np.ndarray) -> np.ndarray:
        return self.model.predict(self._expand(Z))


class GBTPeer(Peer):
    name = "gradient-boosted trees"

    def _fit(self, Ztr, ytr, Zva, yva) -> None:
        leaves = (31,) if self.quick else (7, 15, 31, 63)
        n_iter = 100 if self.quick else 1000
        best = None
        for nl in leaves:
            m = HistGradientBoostingRegressor(
                max_iter=n_iter, learning_rate=0.1, max_leaf_nodes=nl, min_samples_leaf=20,
                early_stopping=False, random_state=0).fit(Ztr, ytr)
            for k, p in enumerate(m.staged_predict(Zva)):
                r = rms(yva, p)
                if best is None or r < best[0]:
                    best = (r, nl, k + 1, m)
        self.val_rms, nl, self.n_trees, self.model = best
        self.chosen = {"max_leaf_nodes": nl, "trees": self.n_trees, "learning_rate": 0.1}
        self.edge = edges({"max_leaf_nodes": (nl, leaves), "trees": (self.n_trees, (1, n_iter))})

    def _predict(self, Z: np.ndarray) -> np.ndarray:
        # the first n_trees trees of the fitted ensemble (no subsampling: the same trees a fit
        # with max_iter = n_trees grows)
        for k, p in enumerate(self.model.staged_predict(Z)):
            if k + 1 == self.n_trees:
                return p
        raise AssertionError("fewer trees than chosen")


class PCAPeer(Peer):
    name = "PCA reconstruction"

    def fit(self, Xtr, ytr, Xva, yva) -> PCAPeer:
        # PCA works on standardised signals (z-scores over the training data), sensor included
        V = np.column_stack([Xtr, ytr])
        self.mu = V.mean(axis=0)
        sd = V.std(axis=0)
        self.sd = np.where(sd > 1e-12, sd, 1.0)
        Z = (V - self.mu) / self.sd
        _, vecs = np.linalg.eigh(np.cov(Z, rowvar=False))
        vecs = vecs[:, ::-1]  # by decreasing variance
        p = Z.shape[1]
        Zva = (np.column_stack([Xva, yva]) - self.mu) / self.sd
        best = None
        for a in range(1, p):
            P = vecs[:, :a]
            C = np.eye(p) - P @ P.T
            if C[-1, -1] < 1e-9:
                continue
            coef = -C[-1, :-1] / C[-1, -1]
            r = rms(yva, self.mu[-1] + self.sd[-1] * (Zva[:, :-1] @ coef))
            if best is None or r < best[0]:
                best = (r, a, coef, float(C[-1, -1]))
        self.val_rms, a, self.coef, cjj = best
        self.chosen = {"components": a, "of": p, "C_jj": cjj}
        self.edge = []  # every number of components is tried
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        Z = (X - self.mu[:-1]) / self.sd[:-1]
        return self.mu[-1] + self.sd[-1] * (Z @ self.coef)


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d = (A * A).sum(axis=1)[:, None] + (B * B).sum(axis=1)[None, :] - 2.0 * (A @ B.T)
    return np.maximum(d, 0.0)


def memory_states(Z: np.ndarray, M: int) -> np.ndarray:
    """Indices of ``M`` representative rows of ``Z`` (rows = states, columns scaled to [0, 1]):
    the row of the minimum and of the maximum of every column, then rows evenly spaced in the
    order of their Euclidean norm (MSET's min–max and vector-ordering selection)."""
    idx = set()
    for j in range(Z.shape[1]):
        idx.add(int(np.argmin(Z[:, j])))
        idx.add(int(np.argmax(Z[:, j])))
    order = np.argsort(np.linalg.norm(Z, axis=1), kind="stable")
    for k in np.linspace(0, len(order) - 1, max(M - len(idx), 0)).round().astype(int):
        idx.add(int(order[k]))
    return np.array(sorted(idx))


class MSETPeer(Peer):
    name = "MSET"
    CHUNK = 4096

    def _fit(self, Ztr, ytr, Zva, yva) -> None:
        M = 300 if self.quick else 1000
        ylo, yspan = float(ytr.min()), float(np.ptp(ytr)) or 1.0
        # the memory covers the states of inputs and sensor together
        sel = memory_states(np.column_stack([Ztr, (ytr - ylo) / yspan]), M)
        self.D, self.yD = Ztr[sel], ytr[sel]
        hs = (1.0,) if self.quick else (0.3, 0.6, 1.0, 1.6, 2.5, 4.0)
        lams = (0.1,) if self.quick else (1e-4, 1e-3, 1e-2, 0.1, 1.0)
        dDD = _sqdist(self.D, self.D)
        dVD = _sqdist(Zva, self.D)
        Y1 = np.column_stack([self.yD, np.ones(len(self.yD))])
        best = None
        for h in hs:
            # (G + λI)⁻¹ for every λ from one eigendecomposition of G
            ev, U = np.linalg.eigh(np.exp(-dDD / h**2))
            SU = np.exp(-dVD / h**2) @ U
            UY = U.T @ Y1
            for lam in lams:
                W = SU @ (UY / (ev + lam)[:, None])  # [s·G⁻¹·y_D, s·G⁻¹·1] per sample
                r = rms(yva, W[:, 0] / W[:, 1])
                if best is None or r < best[0]:
                    best = (r, h, lam, U @ (UY / (ev + lam)[:, None]))
        self.val_rms, self.h, self.lam, GY = best
        # ŷ = (s·G⁻¹·y_D) / (s·G⁻¹·1): two vectors instead of the inverse
        self.wy, self.w1 = GY[:, 0], GY[:, 1]
        self.chosen = {"memory": len(self.D), "h": self.h, "lambda": self.lam}
        self.edge = edges({"h": (self.h, hs), "lambda": (self.lam, lams)})

    def _predict(self, Z: np.ndarray) -> np.ndarray:
        out = np.empty(len(Z))
        for a in range(0, len(Z), self.CHUNK):
            S = np.exp(-_sqdist(Z[a : a + self.CHUNK], self.D) / self.h**2)
            out[a : a + self.CHUNK] = (S @ self.wy) / (S @ self.w1)
        return out


def make_peers(quick: bool) -> list[Peer]:
    return [RidgePeer(1, quick), RidgePeer(2, quick), GBTPeer(quick), PCAPeer(quick),
            MSETPeer(quick)]


def peer_names() -> Sequence[str]:
    return [p.name for p in make_peers(True)]
