"""The estimator against the reference EMRAN code where a detail matters: the decaying distance
threshold E2(t), the neuron replaced when the network is full, a floor above E2, non-finite rows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.errors import ConfigError, DataError
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.nets import emran as K

# E2 starts at 0.5 and decays by 1 % per second to the floor 0.2
DECAY = EmranConfig(E1=0.1, E2=0.5, E2_min=0.2, E2_gamma=0.99, E3=0.0, lam=1.0)


def _state(n_max=4, n_in=1):
    cT = np.zeros((n_in, n_max))
    sig = np.full(n_max, K.SIGMA_MIN)
    w = np.zeros(n_max)
    return cT, sig, w, np.ones(1, dtype=np.int64), np.zeros(1)


def _step(x, y, t, cT, sig, w, count, ef, P):
    """One predict-then-learn step through the two kernels, as a pass makes it."""
    n = sig.shape[0]
    d2, phi = np.empty(n), np.empty(n)
    isig = K.inverse_widths(sig)
    yr, imin, dmin, ifar = K.rbf_forward(x, cT, isig, w, count[0], d2, phi)
    return K.emran_learn(x, y - yr, t, cT, sig, isig, w, count, ef, P, d2, phi, dmin, imin, ifar)


# --- E2(t) -------------------------------------------------------------------------------------
def test_decaying_e2_follows_the_reference_formula_by_hand():
    # E2(t) = max(0.5 · 0.99^t, 0.2): 0.99^50 = exp(50 · ln 0.99) = exp(−0.50251679) = 0.60500607;
    # 0.99^80 = exp(−0.80402687) = 0.44752321; 0.99^100 = 0.36603234 → 0.18301617 < floor
    assert DECAY.decays
    assert DECAY.E2_at(0.0) == 0.5
    assert DECAY.E2_at(50.0) == pytest.approx(0.30250303, rel=1e-7)
    assert DECAY.E2_at(80.0) == pytest.approx(0.22376161, rel=1e-7)
    assert DECAY.E2_at(100.0) == 0.2 and DECAY.E2_at(1e6) == 0.2
    np.testing.assert_allclose(DECAY.E2_at(np.array([0.0, 50.0, 100.0])),
                               [0.5, 0.30250303, 0.2], rtol=1e-7)


@pytest.mark.parametrize(("d", "t", "grows"), [
    (0.31, 0.0, False),    # below E2(0) = 0.5
    (0.31, 50.0, True),    # above E2(50) = 0.3025
    (0.30, 50.0, False),   # just below it
    (0.21, 80.0, False),   # below E2(80) = 0.2238
    (0.21, 100.0, True),   # above the floor 0.2 that E2(100) = 0.183 is raised to
    (0.19, 1e5, False),    # never below the floor
])
def test_growth_uses_the_decayed_threshold(d, t, grows):
    cT, sig, w, count, ef = _state()
    action = _step(np.array([d]), 1.0, t, cT, sig, w, count, ef, DECAY.vector())
    assert (action == 1) is grows
    assert count[0] == (2 if grows else 1)


def test_the_default_e2_is_constant_and_time_has_no_effect():
    cfg = EmranConfig(E1=0.05, E2=0.15, lam=0.5, n_max=40, eta_w=1e-2, eta_sigma=1e-3,
                      eta_c=1e-3)
    assert not cfg.decays and cfg.E2_min is None
    np.testing.assert_array_equal(cfg.E2_at(np.array([0.0, 1e3, 1e7])), [0.15] * 3)
    rng = np.random.default_rng(4)
    X = rng.random((800, 3))
    y = np.sin(4 * X[:, 0]) * X[:, 1]
    a = HybridEstimator(3, cfg).fit(X, y, t=np.arange(800) * 0.2)
    b = HybridEstimator(3, cfg).fit(X, y, t=1e6 + np.arange(800) * 0.2)
    for k, v in a.state().items():
        np.testing.assert_array_equal(v, b.state()[k])
    # a floor equal to E2, or γ = 1, is the constant E2 too
    assert not EmranConfig(E2=0.3, E2_min=0.3).decays
    assert EmranConfig(E2=0.3, E2_min=0.2, E2_gamma=1.0).E2_at(1e4) == 0.3


def test_with_the_decay_on_the_training_time_matters_and_runs_on_over_the_passes():
    rng = np.random.default_rng(5)
    X = rng.random((600, 2))
    y = np.cos(3 * X[:, 0]) + X[:, 1] ** 2
    t = np.arange(600) * 0.2  # 0 … 119.8 s: E2 falls from 0.5 to its floor 0.2 at t ≈ 91 s
    cfg = EmranConfig(E1=0.01, E2=0.5, E2_min=0.2, E2_gamma=0.99, E3=0.0, lam=0.8, n_max=80)
    const = HybridEstimator(2, EmranConfig(E1=0.01, E2=0.5, E3=0.0, lam=0.8, n_max=80)).fit(X, y, t)
    dec = HybridEstimator(2, cfg).fit(X, y, t)
    assert dec.neurons > const.neurons  # the lower threshold lets it place more neurons
    # two passes: the second at t + 119.8 s, exactly as a pass run by hand on the learning clock
    two = HybridEstimator(2, cfg).fit(X, y, t, passes=2)
    by_hand = HybridEstimator(2, cfg).fit(X, y, t)
    ok = np.ones(600, dtype=bool)
    K.emran_pass(X, y, by_hand.predict_linear(X), t + 119.8, ok, by_hand.cT, by_hand.sig,
                 by_hand.isig, by_hand.w, by_hand.count, by_hand.ef, cfg.vector())
    for k, v in two.state().items():
        np.testing.assert_array_equal(v, by_hand.state()[k])


def test_a_floor_above_e2_and_a_bad_decay_are_one_error_naming_both():
    with pytest.raises(ConfigError, match=r"E2_min: expected ≤ E2 = 0\.2 .* got 0\.3"):
        EmranConfig(E2=0.2, E2_min=0.3)
    for g in (0.0, 1.5):
        with pytest.raises(ConfigError, match="E2_gamma: expected 0 < E2_gamma ≤ 1"):
            EmranConfig(E2_gamma=g)
    for g in (-0.1, math.nan):
        with pytest.raises(ConfigError, match="E2_gamma: expected a number ≥ 0"):
            EmranConfig(E2_gamma=g)


# --- the neuron replaced when the network is full ------------------------------------------------
def _reference_least_activated(x, cT, sig, n):
    """The reference code's pruning index: the first neuron of smallest exp(−d²/(2σ²))."""
    act_min, k = 1e100, 0
    for i in range(n):
        d2 = float(np.sum((x - cT[:, i]) ** 2))
        a = math.exp(-d2 / (2.0 * sig[i] * sig[i]))
        if a < act_min:
            act_min, k = a, i
    return k


def test_replacement_is_the_reference_argmin_wherever_activations_do_not_underflow():
    rng = np.random.default_rng(7)
    n_max, checked = 30, 0
    d2, phi = np.empty(n_max), np.empty(n_max)
    for _ in range(400):
        n_in = int(rng.integers(1, 6))
        cT = rng.random((n_in, n_max))
        sig = rng.uniform(0.05, 1.0, n_max)
        x = rng.random(n_in)
        _, _, _, ifar = K.rbf_forward(x, cT, K.inverse_widths(sig), np.ones(n_max), n_max, d2, phi)
        q = d2 / (2 * sig * sig)
        assert q.max() < 700  # no activation underflows here
        assert ifar == _reference_least_activated(x, cT, sig, n_max)
        checked += 1
    assert checked == 400


def test_on_underflow_the_farthest_neuron_is_replaced_not_the_first():
    # three neurons far from x = 0 in units of their width: ‖x − c‖²/2σ² = 1250, 5000, 2812.5;
    # the reference's activations all underflow to 0.0, so its strict < keeps the first
    cT, sig, w, count, ef = _state(n_max=3)
    cT[0, :] = [0.5, 1.0, 0.75]
    sig[:] = 0.01
    w[:] = [0.1, 0.2, 0.3]
    count[0] = 3
    x = np.array([0.0])
    assert all(math.exp(-(c * c) / (2e-4)) == 0.0 for c in cT[0])
    assert _reference_least_activated(x, cT, sig, 3) == 0
    action = _step(x, 1.0, 0.0, cT, sig, w, count, ef,
                   EmranConfig(E1=0.1, E2=0.2, E3=0.0, lam=1.0).vector())
    # ours: the neuron farthest in that measure (index 1) makes room for the new one at x
    assert action == 2 and count[0] == 3
    np.testing.assert_array_equal(cT[0], [0.5, 0.0, 0.75])
    assert w[0] == 0.1 and w[2] == 0.3 and w[1] == 1.0
    assert sig[1] == pytest.approx(0.5)  # λ · d_min, d_min = 0.5 (neuron 0)


# --- non-finite rows -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(2)
    X = rng.random((700, 3))
    y = np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2]
    cfg = EmranConfig(E1=0.05, E2=0.1, lam=0.6, n_max=40, eta_w=1e-2, eta_sigma=1e-3,
                      eta_c=1e-3)
    return HybridEstimator(3, cfg).fit(X[:400], y[:400]), X[400:], y[400:] + 0.1, cfg


@pytest.mark.parametrize(("where", "value"), [("x", np.nan), ("x", np.inf), ("x", -np.inf),
                                              ("y", np.nan), ("y", np.inf)])
def test_a_non_finite_row_is_skipped_counted_and_leaves_the_state_of_learning_without_it(
        fitted, where, value):
    est, X, y, cfg = fitted
    t = np.arange(len(X)) * 0.2
    Xb, yb = X.copy(), y.copy()
    if where == "x":
        Xb[37, 1] = value
    else:
        yb[37] = value
    a = HybridEstimator.from_state(est.state(), cfg)
    out = a.learn(Xb, yb, t, eta=1e-3)
    b = HybridEstimator.from_state(est.state(), cfg)
    keep = np.arange(len(X)) != 37
    ref = b.learn(X[keep], y[keep], t[keep], eta=1e-3)
    for k, v in a.state().items():
        assert np.all(np.isfinite(v)), k
        np.testing.assert_array_equal(v, b.state()[k], err_msg=k)
    np.testing.assert_array_equal(out[keep], ref)
    assert np.isnan(out[37]) if where == "x" else np.isfinite(out[37])
    assert a.last_skipped == 1 and a.rows_skipped == 1 and b.rows_skipped == 0
    a.learn(Xb[30:40], yb[30:40], t[30:40], eta=1e-3)
    assert a.last_skipped == 1 and a.rows_skipped == 2


def test_learn_refuses_arrays_that_do_not_fit_and_a_bad_rate(fitted):
    est, X, y, _ = fitted
    t = np.arange(len(X)) * 0.2
    with pytest.raises(DataError, match=r"expected X of \(n, 3\) and y of \(n,\)"):
        est.learn(X[:, :2], y, t)
    with pytest.raises(DataError, match="299 time stamps for 300 rows"):
        est.learn(X, y, t[:-1])
    for eta in (math.nan, -1e-3, math.inf):
        with pytest.raises(ConfigError, match=r"eta .* expected a number ≥ 0"):
            est.learn(X, y, t, eta=eta)


def test_the_learning_step_never_takes_a_non_finite_error():
    cT, sig, w, count, ef = _state()
    before = [a.copy() for a in (cT, sig, w, count, ef)]
    for e in (math.nan, math.inf):
        n = sig.shape[0]
        d2, phi = np.empty(n), np.empty(n)
        isig = K.inverse_widths(sig)
        _, imin, dmin, ifar = K.rbf_forward(np.array([0.5]), cT, isig, w, 1, d2, phi)
        assert K.emran_learn(np.array([0.5]), e, 0.0, cT, sig, isig, w, count, ef,
                             DECAY.vector(), d2, phi, dmin, imin, ifar) == 0
    for a, b in zip((cT, sig, w, count, ef), before, strict=True):
        np.testing.assert_array_equal(a, b)
