"""The estimators of one output: ŷ = ŷ_lin(x) + ŷ_rbf(x) (seed eq. 11, and its families).

Every estimator of the scheme has this one shape: a linear-in-parameters part over a basis
(:mod:`sfdia.nets.basis`) plus an optional EMRAN RBF network on what the linear part leaves. The
*family* names the combination (:data:`FAMILIES`):

* ``emran`` — the seed's hybrid: ADALINE (affine, least squares) + EMRAN RBF network, exactly;
* ``ridge`` — affine ridge regression, no RBF;
* ``poly2`` — quadratic ridge regression (every product of two inputs), no RBF;
* ``poly2+emran`` — quadratic ridge + EMRAN RBF network on its residual;
* ``poly2+rbf`` — quadratic + an RBF network fitted in one batch (k-means centres, widths from
  their spacing, all weights by ridge regression: :mod:`sfdia.nets.rbfls`) — the same network
  the step evaluates, fitted as a kernel regression instead of sequentially.

One interface for all (the discipline of scikit-learn and river): hyper-parameters only in the
constructor (``n_inputs``, ``config``, ``family``, ``ridge``), learned state private to the object
and saved/restored by :meth:`HybridEstimator.state` / :meth:`HybridEstimator.from_state`;
``fit(X, y)`` offline, ``predict(X)`` pure, ``learn(X, y, t)`` the sequential online pass. The
scheme's compiled step evaluates the same arrays (``p``, basis kind, RBF state), so an estimator
of any family behaves the same in a batch call and inside the step.

Works in *scaled* units: the caller (a bank of estimators) scales inputs and target to [0, 1] over
the training data, because the thresholds E1 and E2 only make sense on inputs of order one.
Hyper-parameters of the RBF part live in :class:`EmranConfig` (names as in the seed: E1, E2, E3,
λ); learned state (basis weights ``p``, RBF centres ``c``, widths ``sig``, weights ``w``, count
``N``, filtered error ``ef``) in :class:`HybridEstimator`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.nets import emran as K
from sfdia.nets.basis import basis_kind, basis_predict_batch, basis_size, fit_basis

#: estimator families: name → (basis of the linear part, how its RBF part is fitted: "emran"
#: sequentially, "ls" in one batch, None: no RBF part)
FAMILIES: dict[str, tuple[str, str | None]] = {
    "emran": ("affine", "emran"),
    "ridge": ("affine", None),
    "poly2": ("quadratic", None),
    "poly2+emran": ("quadratic", "emran"),
    "poly2+rbf": ("quadratic", "ls"),
}
#: the seed's ADALINE: least squares with a ridge term only to stay well posed
LSQ_RIDGE = 1e-9


def check_family(family: str) -> str:
    if family not in FAMILIES:
        raise ConfigError(f"estimator family {family!r}; allowed: {', '.join(FAMILIES)}")
    return family


@dataclass(frozen=True)
class EmranConfig:
    """EMRAN hyper-parameters (seed §2.4 and Table 2; defaults: the seed's training settings).

    ``E2`` is the distance threshold of the growth test. With ``E2_min`` unset (the default) it is
    constant, as the seed reports one E2 per model. Set ``E2_min`` below ``E2`` for the reference
    code's decay with learning time t in seconds, E2(t) = max(E2 · E2_gammaᵗ, E2_min)
    (:meth:`E2_at`): the network places neurons coarsely at first, then finer down to the floor
    ``E2_min`` (the reference's defaults: E2 0.3, E2_min 0.2, E2_gamma 0.999). ``E2_gamma`` is
    the decay per second, 0 < E2_gamma ≤ 1; it has no effect while ``E2_min`` is unset.
    """

    E1: float = 0.2
    E2: float = 0.3
    E2_min: float | None = None
    E2_gamma: float = 0.999
    E3: float = 0.01
    pole: float = 0.5
    lam: float = 0.5
    radius: float = 0.0
    prune: bool = True
    eta_w: float = 1e-6
    eta_sigma: float = 1e-6
    eta_c: float = 1e-6
    gamma_w: float = 1e-6
    gamma_sigma: float = 1e-6
    gamma_c: float = 1e-6
    lim_w: float = 1e6
    lim_sigma: float = 1e6
    lim_c: float = 1e6
    n_max: int = 200

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "E2_min" and v is None:
                continue
            if f.name == "prune":
                continue
            if not isinstance(v, int | float) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"EMRAN parameter {f.name}: expected a number ≥ 0, got {v!r}")
        if not 0 <= self.pole < 1:
            raise ConfigError(f"EMRAN parameter pole: expected 0 ≤ pole < 1, got {self.pole}")
        if int(self.n_max) < 1:
            raise ConfigError(f"EMRAN parameter n_max: expected ≥ 1, got {self.n_max}")
        if self.E2_min is not None and self.E2_min > self.E2:
            # E2(t) = max(E2·γᵗ, E2_min) starts at E2: a floor above the start is no schedule
            raise ConfigError(f"EMRAN parameter E2_min: expected ≤ E2 = {self.E2} (the floor of "
                              f"the decaying distance threshold), got {self.E2_min}")
        if not 0 < self.E2_gamma <= 1:
            raise ConfigError(f"EMRAN parameter E2_gamma: expected 0 < E2_gamma ≤ 1 (the decay "
                              f"of E2 per second), got {self.E2_gamma}")

    @property
    def decays(self) -> bool:
        """True when E2 decays with time (``E2_min`` below ``E2``, ``E2_gamma`` below 1)."""
        return self.E2_min is not None and self.E2_min < self.E2 and self.E2_gamma < 1

    def E2_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """The distance threshold at learning time ``t`` [s], as the learning step computes it
        (:func:`sfdia.nets.emran.distance_threshold`): E2 at every t unless it decays."""
        P = self.vector()
        if np.ndim(t) == 0:
            return float(K.distance_threshold(P, float(t)))
        return np.array([K.distance_threshold(P, float(v)) for v in np.ravel(t)]).reshape(
            np.shape(t))

    def vector(self, eta: float | None = None) -> np.ndarray:
        """The kernel's parameter vector; ``eta`` overrides all three learning rates (online rate)."""
        P = np.zeros(K.N_PARAMS)
        P[K.P_E1] = self.E1
        P[K.P_E2MAX] = self.E2
        P[K.P_E2MIN] = self.E2 if self.E2_min is None else self.E2_min
        P[K.P_E2GAMMA] = self.E2_gamma
        P[K.P_E3] = self.E3
        P[K.P_POLE] = self.pole
        P[K.P_LAMBDA] = self.lam
        P[K.P_RADIUS] = self.radius
        P[K.P_PRUNE] = 1.0 if self.prune else 0.0
        P[K.P_ETA_W] = self.eta_w if eta is None else eta
        P[K.P_ETA_S] = self.eta_sigma if eta is None else eta
        P[K.P_ETA_C] = self.eta_c if eta is None else (eta if self.eta_c > 0 else 0.0)
        P[K.P_GAM_W] = self.gamma_w
        P[K.P_GAM_S] = self.gamma_sigma
        P[K.P_GAM_C] = self.gamma_c
        P[K.P_LIM_W] = self.lim_w
        P[K.P_LIM_S] = self.lim_sigma
        P[K.P_LIM_C] = self.lim_c
        return P

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EmranConfig:
        known = {f.name for f in fields(cls)}
        bad = set(d) - known
        if bad:
            raise ConfigError(
                f"unknown EMRAN parameter(s) {sorted(bad)}; allowed: {', '.join(sorted(known))}"
            )
        return cls(**d)


class HybridEstimator:
    """One estimator of any family (module docstring), in scaled units.

    ``fit`` solves the linear part by (ridge) least squares, then, for a family with an RBF part,
    runs one (or more) sequential EMRAN passes on what the linear part leaves. ``predict`` is a
    pure batch forward pass. ``ridge`` is the relative ridge penalty of the linear part
    (:func:`sfdia.nets.basis.fit_basis`; default: plain least squares, the seed's ADALINE).
    """

    def __init__(self, n_inputs: int, config: EmranConfig | None = None, family: str = "emran",
                 ridge: float = LSQ_RIDGE) -> None:
        self.config = config or EmranConfig()
        self.family = check_family(family)
        if not (isinstance(ridge, int | float) and np.isfinite(ridge) and ridge >= 0):
            raise ConfigError(f"estimator ridge: expected a number ≥ 0, got {ridge!r}")
        self.ridge = float(ridge)
        self.n_inputs = int(n_inputs)
        self.kind = basis_kind(FAMILIES[family][0])
        self.rbf_fit = FAMILIES[family][1]
        self.has_rbf = self.rbf_fit is not None
        n_max = int(self.config.n_max)
        self.p = np.zeros(basis_size(self.kind, self.n_inputs))
        # initial state (emran.md): one neuron at 0 with σ = 1e-4 and w = 0 contributes nothing
        # (a family without an RBF part keeps exactly that neuron)
        self.cT = np.zeros((self.n_inputs, n_max))  # centres, input-major (see nets.emran)
        self.sig = np.full(n_max, K.SIGMA_MIN)
        self.isig = K.inverse_widths(self.sig)  # 1/(2σ²), kept in step with sig by the kernels
        self.w = np.zeros(n_max)
        self.count = np.ones(1, dtype=np.int64)
        self.ef = np.zeros(1)
        #: rows :meth:`learn` did not learn (a non-finite input or target): in all, last call
        self.rows_skipped = 0
        self.last_skipped = 0

    @property
    def c(self) -> np.ndarray:
        """Centres neuron-major, (N_max, n_inputs): a view of ``cT``."""
        return self.cT.T

    @property
    def neurons(self) -> int:
        return int(self.count[0]) if self.has_rbf else 0

    def online_vector(self, eta: float | None = None) -> np.ndarray:
        """The EMRAN kernel's parameter vector for online learning at rate ``eta``; for a family
        without an RBF part one that never grows nor updates (its RBF part stays empty)."""
        P = self.config.vector(eta)
        if not self.has_rbf:
            P[K.P_E1] = np.inf
            P[K.P_ETA_W] = P[K.P_ETA_S] = P[K.P_ETA_C] = 0.0
        return P

    @staticmethod
    def _usable(X: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.isfinite(y) & np.all(np.isfinite(X), axis=1)

    def fit(
        self,
        X: np.ndarray,
        y: np.ndarray,
        t: np.ndarray | None = None,
        passes: int = 1,
        mask: np.ndarray | None = None,
        linear: np.ndarray | None = None,
        rbf: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> HybridEstimator:
        """Fit on scaled inputs ``X`` (n, n_inputs) and target ``y`` (n,); ``t`` in seconds for the
        E2 schedule (default: 0.2 s steps, the seed's 5 Hz; with several ``passes`` the learning
        clock runs on, pass p at ``t + p·(t[-1] − t[0])``); ``mask`` marks usable rows.
        ``linear``: the linear part's weights when already fitted on the same rows with the same
        basis and penalty (a search over the RBF part shares one solve). ``rbf`` (``poly2+rbf``):
        (centres, widths, AᵀA, Aᵀy) already computed for these rows (:meth:`ls_centres`,
        :func:`sfdia.nets.rbfls.gram`), shared by a search over the penalty; by default
        ``config.n_max`` k-means centres with widths λ = ``config.lam`` times their spacing."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        ok = self._usable(X, y)
        if mask is not None:
            ok &= np.asarray(mask, dtype=bool)
        if ok.sum() < self.p.shape[0] + 1:
            raise DataError(f"only {int(ok.sum())} usable training samples for {self.n_inputs} "
                            f"inputs ({self.p.shape[0]} weights of the {self.family} family)")
        if self.rbf_fit == "ls":
            return self._fit_ls(X[ok], y[ok], rbf)
        if linear is not None:
            if np.shape(linear) != self.p.shape:
                raise ConfigError(f"estimator fit: {np.shape(linear)} linear weights given, the "
                                  f"{self.family} family of {self.n_inputs} inputs has "
                                  f"{self.p.shape[0]}")
            self.p = np.array(linear, dtype=np.float64)
        else:
            self.p = fit_basis(X[ok], y[ok], self.kind, self.ridge)
        if not self.has_rbf:
            return self
        t = (np.arange(X.shape[0]) * 0.2 if t is None
             else self._times(t, X.shape[0]))
        Xf = np.where(np.isfinite(X), X, 0.0)
        y_lin = basis_predict_batch(Xf, self.p, self.kind)
        P = self.config.vector()
        span = float(t[-1] - t[0]) if len(t) else 0.0
        for k in range(int(passes)):
            # time runs on over the passes (E2(t) decays with learning time; a constant E2 does
            # not depend on it), as the model's online clock continues from t_trained_s
            K.emran_pass(Xf, y, y_lin, t + k * span if k else t, ok, self.cT, self.sig,
                         self.isig, self.w, self.count, self.ef, P)
        return self

    def _times(self, t: np.ndarray, n: int) -> np.ndarray:
        t = np.ascontiguousarray(t, dtype=np.float64)
        if t.shape != (n,):
            raise DataError(f"estimator: {np.size(t)} time stamps for {n} rows")
        return t

    def ls_centres(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(centres, widths) of a ``poly2+rbf`` fit on the usable rows ``X`` (seeded k-means)."""
        from sfdia.nets import rbfls

        C = rbfls.choose_centres(X, int(self.config.n_max), seed=0)
        return C, rbfls.widths(C, self.config.lam)

    def _fit_ls(self, X: np.ndarray, y: np.ndarray,
                pre: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
                ) -> HybridEstimator:
        from sfdia.nets import rbfls

        if pre is None:
            C, sig = self.ls_centres(X)
            G, b = rbfls.gram(X, y, self.kind, C, sig)
        else:
            C, sig, G, b = pre
        self.p, w = rbfls.solve(G, b, self.p.shape[0], self.ridge)
        n = len(C)
        self.cT[:, :n] = C.T
        self.sig[:n] = sig
        self.isig[:] = K.inverse_widths(self.sig)
        self.w[:n] = np.clip(w, -self.config.lim_w, self.config.lim_w)
        self.count[0] = n
        return self

    def learn(self, X: np.ndarray, y: np.ndarray, t: np.ndarray, eta: float | None = None) -> np.ndarray:
        """Sequential predict-then-learn pass (online adaptation of the RBF part) over the rows
        of ``X`` (n, n_inputs), targets ``y`` (n,) at learning times ``t`` (n,) [s]; ``eta``
        overrides the learning rates. Returns the predictions made before each update.

        A row with a non-finite input (NaN, ±inf) or target is *skipped*: predicted (NaN where
        an input is not finite), never learned, so it changes no weight, width, centre nor the
        filtered error — the state is exactly that of learning without the row. Skipped rows
        are counted in :attr:`rows_skipped` (over the estimator's life) and
        :attr:`last_skipped` (this call)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_inputs or y.shape != (X.shape[0],):
            raise DataError(f"estimator learn: expected X of (n, {self.n_inputs}) and y of (n,), "
                            f"got {X.shape} and {y.shape}")
        t = self._times(t, X.shape[0])
        if eta is not None and not (isinstance(eta, int | float) and not isinstance(eta, bool)
                                    and math.isfinite(eta) and eta >= 0):
            raise ConfigError(f"estimator learn: eta (online learning rate) expected a number "
                              f"≥ 0, got {eta!r}")
        ok = self._usable(X, y)
        Xf = np.where(np.isfinite(X), X, 0.0)
        y_lin = basis_predict_batch(Xf, self.p, self.kind)
        out = K.emran_pass(Xf, y, y_lin, t, ok, self.cT, self.sig, self.isig, self.w,
                           self.count, self.ef, self.online_vector(eta))
        out[~np.all(np.isfinite(X), axis=1)] = np.nan
        self.last_skipped = int(len(ok) - ok.sum())
        self.rows_skipped += self.last_skipped
        return out

    def predict_linear(self, X: np.ndarray) -> np.ndarray:
        return basis_predict_batch(np.ascontiguousarray(X, dtype=np.float64), self.p, self.kind)

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        out = basis_predict_batch(X, self.p, self.kind)
        if self.has_rbf:
            out += K.rbf_predict_batch(X, self.cT, self.isig, self.w, int(self.count[0]))
        return out

    def describe(self) -> str:
        """One line for reports: the family and its size."""
        size = f"{self.p.shape[0]} weights"
        if self.has_rbf:
            size += f", {self.neurons} neurons"
        return f"{self.family} ({size})"

    def state(self) -> dict[str, np.ndarray]:
        n = int(self.count[0])
        return {"p": self.p.copy(), "c": self.cT[:, :n].T.copy(), "sig": self.sig[:n].copy(),
                "w": self.w[:n].copy(), "ef": self.ef.copy()}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], config: EmranConfig, family: str = "emran",
                   ridge: float = LSQ_RIDGE) -> HybridEstimator:
        n_inputs = np.asarray(state["c"]).shape[1]
        est = cls(n_inputs, config, family, ridge)
        if np.asarray(state["p"]).shape != est.p.shape:
            raise ConfigError(f"estimator state: {np.asarray(state['p']).shape[0]} basis weights, "
                              f"the {family} family of {n_inputs} inputs has {est.p.shape[0]}")
        n = state["sig"].shape[0]
        est.p = np.array(state["p"], dtype=np.float64)
        est.cT[:, :n] = np.asarray(state["c"]).T
        est.sig[:n] = state["sig"]
        est.isig[:] = K.inverse_widths(est.sig)
        est.w[:n] = state["w"]
        est.count[0] = n
        est.ef[:] = state["ef"]
        return est
