"""The hybrid ADALINE + EMRAN estimator of one output (seed eq. 11): ŷ = ŷ_lin(x) + ŷ_rbf(x).

Works in *scaled* units: the caller (a bank of estimators) scales inputs and target to [0, 1] over
the training data, because the thresholds E1 and E2 only make sense on inputs of order one.
Hyper-parameters live in :class:`EmranConfig` (names as in the seed: E1, E2, E3, λ); learned state
(ADALINE weights ``p``, RBF centres ``c``, widths ``sig``, weights ``w``, count ``N``, filtered
error ``ef``) in :class:`HybridEstimator`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.nets import emran as K
from sfdia.nets.adaline import adaline_predict_batch, fit_adaline


@dataclass(frozen=True)
class EmranConfig:
    """EMRAN hyper-parameters (seed §2.4 and Table 2; defaults: the seed's training settings).

    ``E2`` is the distance threshold; with ``E2_min`` unset it is constant (the seed reports a single
    E2 per model); set ``E2_min < E2`` for the reference code's decay E2(t) = max(E2·γᵗ, E2_min).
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

    def vector(self, eta: float | None = None) -> np.ndarray:
        """The kernel's parameter vector; ``eta`` overrides all three learning rates (online rate)."""
        P = np.zeros(K.N_PARAMS)
        P[K.P_E1] = self.E1
        P[K.P_E2MAX] = self.E2
        P[K.P_E2MIN] = self.E2 if self.E2_min is None else min(self.E2_min, self.E2)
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
    """ADALINE + EMRAN RBF network for one output, in scaled units.

    ``fit`` solves the ADALINE by least squares, then runs one (or more) sequential EMRAN passes on
    what the linear part leaves. ``predict`` is a pure batch forward pass.
    """

    def __init__(self, n_inputs: int, config: EmranConfig | None = None) -> None:
        self.config = config or EmranConfig()
        self.n_inputs = int(n_inputs)
        n_max = int(self.config.n_max)
        self.p = np.zeros(self.n_inputs + 1)
        # initial state (emran.md): one neuron at 0 with σ = 1e-4 and w = 0 contributes nothing
        self.cT = np.zeros((self.n_inputs, n_max))  # centres, input-major (see nets.emran)
        self.sig = np.full(n_max, K.SIGMA_MIN)
        self.isig = K.inverse_widths(self.sig)  # 1/(2σ²), kept in step with sig by the kernels
        self.w = np.zeros(n_max)
        self.count = np.ones(1, dtype=np.int64)
        self.ef = np.zeros(1)

    @property
    def c(self) -> np.ndarray:
        """Centres neuron-major, (N_max, n_inputs): a view of ``cT``."""
        return self.cT.T

    @property
    def neurons(self) -> int:
        return int(self.count[0])

    def fit(
        self,
        X: np.ndarray,
        y: np.ndarray,
        t: np.ndarray | None = None,
        passes: int = 1,
        mask: np.ndarray | None = None,
    ) -> HybridEstimator:
        """Fit on scaled inputs ``X`` (n, n_inputs) and target ``y`` (n,); ``t`` in seconds for the
        E2 schedule (default: 0.2 s steps, the seed's 5 Hz); ``mask`` marks usable rows."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
        if mask is not None:
            ok &= np.asarray(mask, dtype=bool)
        if ok.sum() < self.n_inputs + 2:
            from sfdia.errors import DataError

            raise DataError(f"only {int(ok.sum())} usable training samples for {self.n_inputs} inputs")
        self.p = fit_adaline(X[ok], y[ok])
        if t is None:
            t = np.arange(X.shape[0]) * 0.2
        Xf = np.where(np.isfinite(X), X, 0.0)
        y_lin = adaline_predict_batch(Xf, self.p)
        P = self.config.vector()
        for _ in range(int(passes)):
            K.emran_pass(Xf, y, y_lin, np.asarray(t, dtype=np.float64), ok, self.cT, self.sig,
                         self.isig, self.w, self.count, self.ef, P)
        return self

    def learn(self, X: np.ndarray, y: np.ndarray, t: np.ndarray, eta: float | None = None) -> np.ndarray:
        """Sequential predict-then-learn pass (online adaptation); returns the predictions."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        y_lin = adaline_predict_batch(X, self.p)
        learn = np.isfinite(y)
        return K.emran_pass(X, y, y_lin, np.asarray(t, dtype=np.float64), learn, self.cT,
                            self.sig, self.isig, self.w, self.count, self.ef,
                            self.config.vector(eta))

    def predict_linear(self, X: np.ndarray) -> np.ndarray:
        return adaline_predict_batch(np.ascontiguousarray(X, dtype=np.float64), self.p)

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        return adaline_predict_batch(X, self.p) + K.rbf_predict_batch(
            X, self.cT, self.isig, self.w, int(self.count[0])
        )

    def state(self) -> dict[str, np.ndarray]:
        n = self.neurons
        return {"p": self.p.copy(), "c": self.cT[:, :n].T.copy(), "sig": self.sig[:n].copy(),
                "w": self.w[:n].copy(), "ef": self.ef.copy()}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], config: EmranConfig) -> HybridEstimator:
        n_inputs = state["p"].shape[0] - 1
        est = cls(n_inputs, config)
        n = state["sig"].shape[0]
        est.p = np.array(state["p"], dtype=np.float64)
        est.cT[:, :n] = np.asarray(state["c"]).T
        est.sig[:n] = state["sig"]
        est.isig[:] = K.inverse_widths(est.sig)
        est.w[:n] = state["w"]
        est.count[0] = n
        est.ef[:] = state["ef"]
        return est
