"""Cross-fitted calibration (sfdia.training.crossfit; tune's ``recording_models``): the groups,
the inner models' bookkeeping, and thresholds from each recording replayed by its own model."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.io.formats import write_table
from sfdia.io.load import load_many
from sfdia.scheme import Scheme, Thresholds
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train, tune
from sfdia.training.crossfit import cross_fit, deal
from sfdia.training.robust import nominal_residuals, recording_ranges


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("crossfit")
    cfg = synthetic_config()
    for k, seed in enumerate((41, 42, 43)):
        write_table(synthetic_table(400, 5.0, seed=seed), d / f"v{k}.parquet")
    grid = SearchGrid.single(0.3, 0.5, 0.8)
    # two models that differ: trained on different data (as two inner models of a cross-fit)
    m1 = train(synthetic_table(1200, 5.0, seed=40), synthetic_table(400, 5.0, seed=44), cfg,
               grid=grid).model
    m2 = train(synthetic_table(600, 5.0, seed=45), synthetic_table(400, 5.0, seed=46), cfg,
               grid=grid).model
    va = load_many([d / f"v{k}.parquet" for k in range(3)], cfg, 5.0)
    return m1, m2, va


def test_deal_puts_every_item_in_one_group_and_spreads_the_kinds():
    items = [f"{kd}{n}" for kd in ("drive", "idle", "long") for n in range(4)]
    groups = deal(items, 4, seed=7, kind=lambda s: s.rstrip("0123456789"))
    assert sorted(x for g in groups for x in g) == sorted(items)
    for g in groups:
        # 12 items of 3 kinds into 4 groups: one of each kind per group, in the items' order
        assert sorted(x.rstrip("0123456789") for x in g) == ["drive", "idle", "long"]
        assert g == sorted(g, key=items.index)
    assert deal(items, 4, seed=7, kind=lambda s: s[:-1]) == groups  # seeded
    assert deal(items, 4, seed=8, kind=lambda s: s[:-1]) != groups
    with pytest.raises(ConfigError, match="2 to 12 groups"):
        deal(items, 13, seed=0)
    with pytest.raises(ConfigError, match="2 to 12 groups"):
        deal(items, 1, seed=0)


def test_cross_fit_trains_each_model_without_its_group():
    seen: list[tuple[list[str], list[str]]] = []
    items = ["a", "b", "a", "c", "d", "e"]  # a name twice: groups are by position, not by value

    def fit(others, group):
        seen.append((others, group))
        return len(seen)  # a stand-in for the model: which call made it

    cf = cross_fit(items, 3, fit, seed=1)
    assert len(seen) == 3 and cf.models == [1, 2, 3]
    for (others, group), g in zip(seen, cf.groups, strict=True):
        assert group == g and len(others) + len(g) == len(items)
        assert sorted(others + g) == sorted(items)
    assert sorted(cf.order) == sorted(items)
    assert cf.recording_models == [m for g, m in zip(cf.groups, cf.models, strict=True) for _ in g]


def _by_hand(models, va, st):
    """|fast| and |slow| of each recording replayed alone by its model, and the usable mask."""
    off = st.with_(online_learning=False, accommodation=False)
    inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
    S = va.array(models[0].config.names)
    fast = np.full((len(va), 3), np.nan)
    slow = np.full((len(va), 3), np.nan)
    for (a, b), m in zip(recording_ranges(va), models, strict=True):
        tr = Scheme(m, off, inf).run(S[a:b], va.t[a:b])
        fast[a:b], slow[a:b] = np.abs(tr.R_fast), np.abs(tr.R_slow)
    return fast, slow


@pytest.mark.parametrize("method", ["robust", "ours"])
def test_each_recording_is_calibrated_on_its_own_models_residuals(setup, method):
    m1, m2, va = setup
    st = m1.settings
    models = [m1, m2, m1]
    fast, slow = _by_hand(models, va, st)
    _, _, use, _ = nominal_residuals(m1, va, st)
    got, _, _, _ = nominal_residuals(m1, va, st, recording_models=models)
    np.testing.assert_array_equal(got[use], fast[use])
    kw = {"resolution_steps": 0.0} if method == "robust" else {}
    if method == "robust":
        from sfdia.training.robust import tune_robust
        th, _ = tune_robust(m1, va, settings=st, margin_fast=1.3, margin_slow=1.2,
                            recording_models=models, **kw)
        assert th.details["cross_fitted"] == 2
    else:
        th = tune(m1, va, method="ours", fast_factor=1.3, slow_factor=1.2,
                  recording_models=models, stuck=False).thresholds
    for i in range(3):
        assert th.T_fast[i] == pytest.approx(1.3 * fast[use, i].max())
        if method == "robust":
            assert th.T_slow[i] == pytest.approx(1.2 * slow[use, i].max())
    # the same model for every recording is the plain calibration, to the bit
    plain = tune(m1, va, method=method, stuck=False).thresholds
    same = tune(m1, va, method=method, stuck=False, recording_models=[m1] * 3).thresholds
    np.testing.assert_array_equal(plain.T_fast, same.T_fast)
    np.testing.assert_array_equal(plain.T_slow, same.T_slow)
    # and another model's residuals on the middle recording change the calibration
    assert not np.array_equal(plain.T_fast, tune(m1, va, method=method, stuck=False,
                                                 recording_models=models).thresholds.T_fast)


def test_a_model_per_recording_is_checked(setup):
    m1, m2, va = setup
    with pytest.raises(ConfigError, match="2 models for 3 validation recordings"):
        tune(m1, va, method="robust", recording_models=[m1, m2])
    with pytest.raises(ConfigError, match="needs the ours or robust"):
        tune(m1, va, method="seed", recording_models=[m1, m2, m1])
    other = train(synthetic_table(600, 5.0, seed=47), synthetic_table(300, 5.0, seed=48),
                  synthetic_config().subset(synthetic_config().names[:-1]),
                  grid=SearchGrid.single(0.3, 0.5, 0.8)).model
    with pytest.raises(ConfigError, match="other sensors"):
        tune(m1, va, method="ours", recording_models=[m1, other, m1])
