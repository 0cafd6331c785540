"""Each estimator family inside the scheme: the compiled step evaluates exactly what the
estimator predicts, and the training search picks a family by what it is asked to."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.nets import rbfls
from sfdia.nets.estimator import FAMILIES
from sfdia.scheme import Feature, Scheme, Thresholds
from sfdia.scheme.model import feature_matrix
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train


@pytest.fixture(scope="module")
def tables():
    return synthetic_table(1800, 5.0, seed=21), synthetic_table(900, 5.0, seed=22)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_the_step_evaluates_what_the_estimator_predicts(tables, family):
    tr, va = tables
    res = train(tr, va, synthetic_config(), grid=SearchGrid.quick(),
                features=[Feature("LOAD", 30.0)], families=(family,))
    model = res.model
    assert all(e.family == family for e in model.residual + model.approximation)
    k = len(model.monitored)
    model.thresholds = Thresholds(np.full(k, 1e9), np.full(k, 1e9))
    st = model.settings.with_(online_learning=False, domain_margin=0.0)
    S = va.array(model.config.names)
    trace = Scheme(model, st).run(S, va.t)
    F = feature_matrix(model, S)
    for i, (est, ins) in enumerate(zip(model.residual, model.residual_inputs, strict=True)):
        j = model.config.index(model.monitored[i])
        idx = [model.feature_index(n) for n in ins]
        want = model.lo[j] + model.span[j] * est.predict(F[:, idx])
        np.testing.assert_allclose(trace.G[:, i], want, rtol=1e-12, atol=1e-9)


def test_detection_selection_reports_the_peak_and_may_differ_from_rms(tables):
    tr, va = tables
    fams = ("emran", "poly2", "poly2+rbf")
    by = {sel: train(tr, va, synthetic_config(), grid=SearchGrid.quick(), families=fams,
                     select=sel) for sel in ("rms", "detection")}
    for r in by["detection"].reports:
        if r.bank == "residual":
            assert np.isfinite(r.peak_val) and r.peak_val > 0
            # the chosen one has the lowest peak of every candidate tried
            assert r.peak_val <= min(g["peak_val"] for g in r.grid) + 1e-12
        else:
            assert np.isnan(r.peak_val)  # the approximation bank is chosen by RMS
    for r in by["rms"].reports:
        assert r.rms_pct_val <= min(g["rms_pct_val"] for g in r.grid) + 1e-12


def test_batch_rbf_widths_and_design_by_hand():
    C = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    np.testing.assert_allclose(rbfls.widths(C, 2.0), [2.0, 2 * np.sqrt(18.0), 2.0])
    X = np.array([[0.0, 0.0], [1.0, 1.0]])
    sig = np.array([1.0, 2.0, 0.5])
    Phi = rbfls.rbf_design(X, C, sig)
    assert Phi[0, 0] == pytest.approx(1.0)
    assert Phi[1, 1] == pytest.approx(np.exp(-(4 + 9) / 8.0))
    assert Phi[1, 2] == pytest.approx(np.exp(-1.0 / 0.5))
    # centres are seeded: the same data give the same centres
    rng = np.random.default_rng(0)
    Z = rng.random((2000, 3))
    np.testing.assert_array_equal(rbfls.choose_centres(Z, 30), rbfls.choose_centres(Z, 30))
    assert len(rbfls.choose_centres(Z[:100], 30)) <= 5  # 20 rows per centre at least
