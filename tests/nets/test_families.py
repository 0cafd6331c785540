"""Every estimator family behind one interface: the conformance checks run over each of them,
plus the linear bases against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError, DataError
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.nets.basis import (
    KIND_AFFINE,
    KIND_QUADRATIC,
    basis_forward,
    basis_size,
    design,
    fit_basis,
)
from sfdia.nets.estimator import FAMILIES

CFG = EmranConfig(E1=0.05, E2=0.05, lam=0.8, n_max=60, eta_w=1e-3, eta_sigma=1e-3, eta_c=0.0)


def _data(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 1, (n, 3))
    y = 0.2 + 0.5 * X[:, 0] - 0.3 * X[:, 1] * X[:, 2] + 0.05 * np.sin(6 * X[:, 0])
    return X, y


def test_quadratic_basis_by_hand():
    x = np.array([2.0, 3.0])
    # φ = [1, x1, x2, x1², x1x2, x2²]
    np.testing.assert_array_equal(design(x[None], KIND_QUADRATIC)[0], [1, 2, 3, 4, 6, 9])
    p = np.array([1.0, 0.5, -1.0, 0.25, 2.0, -0.5])
    assert basis_forward(x, p, KIND_QUADRATIC) == pytest.approx(1 + 1 - 3 + 1 + 12 - 4.5)
    assert basis_size(KIND_QUADRATIC, 2) == 6 and basis_size(KIND_AFFINE, 2) == 3
    assert basis_forward(x, p[:3], KIND_AFFINE) == pytest.approx(1 + 1 - 3)


def test_quadratic_ridge_recovers_a_quadratic_exactly():
    rng = np.random.default_rng(1)
    X = rng.uniform(0, 1, (400, 2))
    y = 1.0 + 0.5 * X[:, 0] - X[:, 1] + 0.25 * X[:, 0] ** 2 + 2.0 * X[:, 0] * X[:, 1] - 0.5 * X[:, 1] ** 2
    np.testing.assert_allclose(fit_basis(X, y, KIND_QUADRATIC, 1e-12),
                               [1.0, 0.5, -1.0, 0.25, 2.0, -0.5], atol=1e-8)


def _seed_adaline(X, y, ridge=1e-9):
    """The seed's ADALINE as the project computed it before the families: least squares by the
    normal equations with a tiny ridge, not on the bias."""
    A = np.column_stack([np.ones(len(X)), X])
    G = A.T @ A
    reg = ridge * max(1.0, float(np.trace(G)) / G.shape[0]) * np.eye(G.shape[0])
    reg[0, 0] = 0.0
    return np.linalg.solve(G + reg, A.T @ y)


def test_the_seed_family_keeps_the_seed_adaline_bit_for_bit():
    X, y = _data()
    est = HybridEstimator(3, CFG, family="emran").fit(X, y)
    p = _seed_adaline(X, y)
    np.testing.assert_array_equal(est.p, p)
    np.testing.assert_allclose(est.predict_linear(X), p[0] + X @ p[1:], rtol=1e-13)


def test_a_stronger_ridge_shrinks_the_weights():
    X, y = _data()
    w = [np.linalg.norm(HybridEstimator(3, family="poly2", ridge=a).fit(X, y).p[1:])
         for a in (1e-9, 1e-2, 1.0)]
    assert w[0] > w[1] > w[2]


@pytest.mark.parametrize("family", list(FAMILIES))
def test_conformance(family):
    """The shared checks every family must pass (scikit-learn's estimator_checks in spirit)."""
    X, y = _data()
    est = HybridEstimator(3, CFG, family=family)
    # hyper-parameters only in the constructor; nothing learned yet predicts the bias (zero)
    np.testing.assert_array_equal(est.predict(X[:5]), np.zeros(5))
    assert est.fit(X, y) is est
    yhat = est.predict(X)
    assert yhat.shape == (len(X),) and np.all(np.isfinite(yhat))
    # better than the mean by a wide margin (the affine ridge cannot fit the product and the
    # sine: it gets 0.24 of the spread; every nonlinear family about 0.15)
    limit = 0.3 if family == "ridge" else 0.2
    assert np.sqrt(np.mean((yhat - y) ** 2)) < limit * np.std(y)
    # predict is pure
    before = est.state()
    np.testing.assert_array_equal(est.predict(X), yhat)
    for k, v in est.state().items():
        np.testing.assert_array_equal(v, before[k])
    # state round trip, bit for bit
    back = HybridEstimator.from_state(est.state(), CFG, family, est.ridge)
    np.testing.assert_array_equal(back.predict(X), yhat)
    assert back.family == family and back.has_rbf == (FAMILIES[family][1] is not None)
    # a family without an RBF part has no neurons, and online learning cannot give it any
    if not est.has_rbf:
        assert est.neurons == 0
        est.learn(X[:200], y[:200] + 1.0, np.arange(200) * 0.1, eta=1e-2)
        np.testing.assert_array_equal(est.predict(X), yhat)
    # streaming = batch: one row at a time gives the batch pass's predictions and state
    a = HybridEstimator.from_state(est.state(), CFG, family, est.ridge)
    b = HybridEstimator.from_state(est.state(), CFG, family, est.ridge)
    t = np.arange(300) * 0.1
    batch = a.learn(X[:300], y[:300] + 0.2, t, eta=1e-3)
    stream = np.concatenate([b.learn(X[k:k + 1], y[k:k + 1] + 0.2, t[k:k + 1], eta=1e-3)
                             for k in range(300)])
    np.testing.assert_array_equal(batch, stream)
    for k, v in a.state().items():
        np.testing.assert_array_equal(v, b.state()[k])
    # one NaN row neither crashes nor poisons the weights
    Xn = X[:50].copy()
    Xn[10, 1] = np.nan
    out = a.learn(Xn, y[:50], t[:50], eta=1e-3)
    assert np.isnan(out[10]) and np.all(np.isfinite(np.delete(out, 10)))
    assert all(np.all(np.isfinite(v)) for v in a.state().values())


def test_bad_family_and_state_are_refused():
    with pytest.raises(ConfigError, match=r"family 'cubic'.*allowed: emran, ridge, poly2"):
        HybridEstimator(2, family="cubic")
    with pytest.raises(ConfigError, match="ridge"):
        HybridEstimator(2, family="ridge", ridge=-1.0)
    est = HybridEstimator(3, family="emran").fit(*_data())
    with pytest.raises(ConfigError, match="basis weights"):
        HybridEstimator.from_state(est.state(), CFG, "poly2")
    with pytest.raises(DataError, match="usable training samples"):
        HybridEstimator(3, family="poly2").fit(*(a[:5] for a in _data()))


def test_a_distance_floor_above_the_start_is_refused():
    """E2(t) = max(E2·γᵗ, E2_min) starts at E2: E2_min > E2 used to be clamped silently."""
    with pytest.raises(ConfigError, match="E2_min: expected ≤ E2"):
        EmranConfig(E2=0.2, E2_min=0.3)
    assert EmranConfig(E2=0.5, E2_min=0.2).vector()[2] == 0.2
