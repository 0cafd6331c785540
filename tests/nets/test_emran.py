"""EMRAN kernels against hand-computed steps (emran.md), and batch = stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.nets import emran as K
from sfdia.nets.basis import KIND_AFFINE, fit_basis


def _state(n_max=4, n_in=2):
    """Initial state; centres input-major as the kernels store them: c[:, i] is neuron i."""
    c = np.zeros((n_in, n_max))
    sig = np.full(n_max, K.SIGMA_MIN)
    w = np.zeros(n_max)
    count = np.ones(1, dtype=np.int64)
    ef = np.zeros(1)
    return c, sig, w, count, ef


def _step(x, y, t, c, sig, w, count, ef, P):
    """Forward + learn as the scheme does; 1/(2σ²) derived from ``sig`` as the estimator keeps it."""
    d = np.empty(sig.shape[0])
    phi = np.empty(sig.shape[0])
    isig = K.inverse_widths(sig)
    yr, imin, dmin, ifar = K.rbf_forward(x, c, isig, w, count[0], d, phi)
    action = K.emran_learn(x, y - yr, t, c, sig, isig, w, count, ef, P, d, phi, dmin, imin, ifar)
    np.testing.assert_array_equal(isig, K.inverse_widths(sig))  # kept in step by the kernel
    return action, yr


def test_forward_matches_hand_computation():
    c = np.array([[0.0, 0.0], [1.0, 1.0]]).T
    sig = np.array([0.5, 2.0])
    w = np.array([2.0, -1.0])
    x = np.array([0.3, 0.4])
    d = np.empty(2)
    phi = np.empty(2)
    y, imin, dmin, ifar = K.rbf_forward(x, c, K.inverse_widths(sig), w, 2, d, phi)
    d0, d1 = 0.5, math.sqrt(0.49 + 0.36)
    expect = 2.0 * math.exp(-(d0**2) / (2 * 0.25)) - 1.0 * math.exp(-(d1**2) / (2 * 4.0))
    assert y == pytest.approx(expect, rel=1e-14)
    assert imin == 0 and dmin == pytest.approx(0.5)
    # least activated: the larger ‖x − c‖² / 2σ² (0.125 / 0.5 = 0.25 vs 0.85 / 8 = 0.106)
    assert ifar == 0
    assert phi[1] == pytest.approx(math.exp(-0.85 / 8.0))


def test_exponential_matches_the_library_one_over_its_range():
    """The forward pass's own exp(−q) (a polynomial that vectorises) against math.exp, densely
    over [0, 40] and at the ends; beyond the cut-off the activation is exactly 0."""
    q = np.concatenate([np.linspace(0.0, 40.0, 200_001), [1e-300, 5e-324, 39.999999999]])
    got = np.array([K.neg_exp(v) for v in q[::97]] + [K.neg_exp(v) for v in q[-3:]])
    ref = np.exp(-np.concatenate([q[::97], q[-3:]]))
    assert np.max(np.abs(got - ref) / ref) < 3e-14
    assert K.neg_exp(0.0) == 1.0
    # through the forward pass, with neurons on both sides of the cut-off
    c = np.zeros((1, 3))
    sig = np.array([1.0, 0.1, 0.05])
    w = np.array([1.0, 1.0, 1.0])
    phi = np.empty(3)
    K.rbf_forward(np.array([0.9]), c, K.inverse_widths(sig), w, 3, np.empty(3), phi)
    assert phi[0] == pytest.approx(math.exp(-0.405), rel=3e-14)
    assert phi[1] == 0.0 and phi[2] == 0.0  # q = 40.5 and 162: cut off


def test_growth_from_initial_state():
    """Initial state N=1, c=0, σ=1e-4, w=0; a far sample with a large error adds neuron 2."""
    c, sig, w, count, ef = _state()
    P = EmranConfig(E1=0.2, E2=0.3, E3=0.01, lam=0.6, pole=0.5).vector()
    action, yr = _step(np.array([0.3, 0.4]), 0.5, 0.0, c, sig, w, count, ef, P)
    assert yr == 0.0
    assert action == 1 and count[0] == 2
    assert ef[0] == pytest.approx(0.25)  # 0.5·0 + 0.5·0.5
    np.testing.assert_array_equal(c[:, 1], [0.3, 0.4])
    assert sig[1] == pytest.approx(0.6 * 0.5)  # λ · d_min
    assert w[1] == pytest.approx(0.5)  # w = e


def test_no_growth_below_each_criterion():
    for x, e, why in (([0.3, 0.4], 0.1, "E1"), ([0.1, 0.1], 0.5, "E2")):
        c, sig, w, count, ef = _state()
        P = EmranConfig(E1=0.2, E2=0.3, E3=0.01).vector()
        action, _ = _step(np.array(x), e, 0.0, c, sig, w, count, ef, P)
        assert action == 3 and count[0] == 1, why
    # E3: the filtered error must also exceed E3
    c, sig, w, count, ef = _state()
    P = EmranConfig(E1=0.2, E2=0.3, E3=0.3, pole=0.5).vector()
    action, _ = _step(np.array([0.3, 0.4]), 0.5, 0.0, c, sig, w, count, ef, P)
    assert action == 3 and count[0] == 1


def test_update_of_nearest_neuron_hand_computed():
    """Gradient step with σ-modification: σ first, then w, then c with the new w and σ."""
    c, sig, w, count, ef = _state(n_in=1)
    c[0, 0], sig[0], w[0] = 0.5, 0.2, 0.8
    c[0, 1], sig[1], w[1] = 0.9, 0.1, -0.3
    count[0] = 2
    eta, gam = 1e-2, 1e-3
    P = EmranConfig(E1=10.0, E2=0.3, eta_w=eta, eta_sigma=eta, eta_c=eta,
                    gamma_w=gam, gamma_sigma=gam, gamma_c=gam).vector()
    x = np.array([0.55])
    d = np.empty(4)
    phi = np.empty(4)
    isig = K.inverse_widths(sig)
    yr, imin, dmin, ifar = K.rbf_forward(x, c, isig, w, 2, d, phi)
    y = 1.0
    e = y - yr
    # hand computation for neuron 0 (nearest)
    d0 = 0.05
    phi0 = math.exp(-(d0**2) / (2 * 0.04))
    s_new = 0.2 + eta * 0.8 * d0**2 * phi0 / 0.2**3 * e - eta * gam * 0.2
    w_new = 0.8 + eta * phi0 * e - eta * gam * 0.8
    c_new = 0.5 + eta * w_new * (0.55 - 0.5) * phi0 / s_new**2 * e - eta * gam * 0.5
    action = K.emran_learn(x, e, 0.0, c, sig, isig, w, count, ef, P, d, phi, dmin, imin, ifar)
    assert action == 3
    assert sig[0] == pytest.approx(s_new, rel=1e-13)
    assert w[0] == pytest.approx(w_new, rel=1e-13)
    assert c[0, 0] == pytest.approx(c_new, rel=1e-13)
    # the far neuron is untouched with radius 0 (EMRAN: nearest only)
    assert (c[0, 1], sig[1], w[1]) == (0.9, 0.1, -0.3)


def test_radius_updates_all_neurons_within_reach():
    c, sig, w, count, ef = _state(n_in=1)
    c[0, :2] = [0.5, 0.9]
    sig[:2] = [0.2, 0.3]
    w[:2] = [0.8, -0.3]
    count[0] = 2
    P = EmranConfig(E1=10.0, radius=1.0, eta_w=1e-2, eta_sigma=1e-2, eta_c=0.0).vector()
    before = w[:2].copy()
    _step(np.array([0.55]), 1.0, 0.0, c, sig, w, count, ef, P)
    assert np.all(w[:2] != before)
    assert c[0, 1] == 0.9  # η_c = 0 skips the centre update


def test_replace_least_activated_when_full():
    c, sig, w, count, ef = _state(n_max=2, n_in=1)
    c[0, :2] = [0.0, 1.0]
    sig[:2] = [0.1, 0.1]
    w[:2] = [0.1, 0.2]
    count[0] = 2
    P = EmranConfig(E1=0.1, E2=0.2, E3=0.0, lam=1.0).vector()
    # x = 0.4 is nearer 0 (φ larger) than 1: neuron 1 has the smallest φ and is replaced
    action, _ = _step(np.array([0.4]), 1.0, 0.0, c, sig, w, count, ef, P)
    assert action == 2 and count[0] == 2
    assert c[0, 1] == 0.4 and sig[1] == pytest.approx(0.4) and w[1] == pytest.approx(1.0 - w[0] * math.exp(-0.16 / 0.02))
    # without pruning a full network updates instead
    c2, sig2, w2, count2, ef2 = _state(n_max=1, n_in=1)
    P2 = EmranConfig(E1=0.1, E2=0.2, E3=0.0, prune=False).vector()
    action, _ = _step(np.array([0.4]), 1.0, 0.0, c2, sig2, w2, count2, ef2, P2)
    assert action == 3


def test_e2_decays_with_time_not_samples():
    P = EmranConfig(E1=0.1, E2=0.5, E2_min=0.2, E2_gamma=0.99, E3=0.0).vector()
    # d_min = 0.3: below E2 at t = 0 (0.5), above at t = 60 s (0.5·0.99^60 = 0.274)
    for t, grows in ((0.0, False), (60.0, True)):
        c, sig, w, count, ef = _state(n_in=1)
        action, _ = _step(np.array([0.3]), 1.0, t, c, sig, w, count, ef, P)
        assert (action == 1) is grows


def test_clipping():
    c, sig, w, count, ef = _state(n_in=1)
    P = EmranConfig(E1=0.1, E2=0.1, E3=0.0, lam=1000.0, lim_w=0.25, lim_sigma=2.0, lim_c=0.35).vector()
    _step(np.array([0.5]), 1.0, 0.0, c, sig, w, count, ef, P)
    assert w[1] == 0.25 and sig[1] == 2.0 and c[0, 1] == 0.35


def test_adaline_least_squares_recovers_weights():
    rng = np.random.default_rng(0)
    X = rng.random((200, 3))
    y = 0.5 + X @ np.array([1.0, -2.0, 0.25])
    np.testing.assert_allclose(fit_basis(X, y, KIND_AFFINE, 1e-9), [0.5, 1.0, -2.0, 0.25], atol=1e-6)


def test_batch_pass_equals_stream_and_final_state():
    rng = np.random.default_rng(1)
    X = rng.random((3000, 3))
    y = np.sin(4 * X[:, 0]) * X[:, 1] + 0.2 * X[:, 2]
    cfg = EmranConfig(E1=0.05, E2=0.15, lam=0.5, n_max=40, eta_w=1e-2, eta_sigma=1e-3, eta_c=1e-3)
    a = HybridEstimator(3, cfg).fit(X[:500], y[:500])
    b = HybridEstimator.from_state(a.state(), cfg)
    t = np.arange(3000) * 0.1
    batch = a.learn(X, y, t)
    # stream: the same kernels called one sample at a time from Python
    P = cfg.vector()
    stream = np.empty(3000)
    d = np.empty(40)
    phi = np.empty(40)
    for k in range(3000):
        yl = b.p[0] + X[k] @ b.p[1:]
        yr, imin, dmin, ifar = K.rbf_forward(X[k], b.cT, b.isig, b.w, b.count[0], d, phi)
        stream[k] = yl + yr
        K.emran_learn(X[k], y[k] - stream[k], t[k], b.cT, b.sig, b.isig, b.w, b.count, b.ef, P,
                      d, phi, dmin, imin, ifar)
    np.testing.assert_allclose(batch, stream, rtol=0, atol=1e-12)
    assert a.neurons == b.neurons > 1
    for key in ("c", "sig", "w", "ef"):
        np.testing.assert_allclose(a.state()[key], b.state()[key], rtol=0, atol=1e-12)


def test_fit_reduces_error_on_a_nonlinear_target():
    rng = np.random.default_rng(2)
    X = rng.random((8000, 2))
    y = np.exp(-((X[:, 0] - 0.5) ** 2) / 0.02) * 0.6
    est = HybridEstimator(2, EmranConfig(E1=0.05, E2=0.05, lam=0.8, n_max=120)).fit(X, y)
    lin = np.sqrt(np.mean((est.predict_linear(X) - y) ** 2))
    full = np.sqrt(np.mean((est.predict(X) - y) ** 2))
    assert est.neurons > 10
    assert full < 0.7 * lin


def test_bad_hyper_parameters_are_rejected():
    with pytest.raises(ConfigError, match="pole"):
        EmranConfig(pole=1.5)
    with pytest.raises(ConfigError, match="E1"):
        EmranConfig(E1=-1)
    with pytest.raises(ConfigError, match="unknown EMRAN parameter"):
        EmranConfig.from_dict({"E4": 1})
