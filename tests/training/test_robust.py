"""The robust threshold calibration (sfdia.training.robust) on synthetic data: per-recording
restart, warm-up, persistence, resolution floor; and its registration in tune()."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.io.formats import write_table
from sfdia.io.load import load_many
from sfdia.scheme import Scheme, Thresholds
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train, tune
from sfdia.training.robust import (
    nominal_residuals,
    persistent_level,
    recording_ranges,
    resolution,
    tune_robust,
)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("robust")
    cfg = synthetic_config()
    for k, seed in enumerate((31, 32)):
        write_table(synthetic_table(400, 5.0, seed=seed), d / f"v{k}.parquet")
    res = train(synthetic_table(1200, 5.0, seed=30), synthetic_table(400, 5.0, seed=33), cfg,
                grid=SearchGrid.single(0.3, 0.5, 0.8))
    va = load_many([d / "v0.parquet", d / "v1.parquet"], cfg, 5.0)
    return res.model, va, d


def test_each_recording_is_replayed_on_its_own_after_its_warm_up(setup):
    model, va, _ = setup
    st = model.settings.with_(warmup_s=20.0)
    fast, _, use, _ = nominal_residuals(model, va, st)
    a, b = [(int(np.searchsorted(va.t, p["start_s"])),
             int(np.searchsorted(va.t, p["end_s"])) + 1) for p in va.meta["parts"]][1]
    inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
    alone = Scheme(model, st.with_(online_learning=False, accommodation=False), inf).run(
        va.array(model.config.names)[a:b], va.t[a:b])
    np.testing.assert_array_equal(fast[a:b], np.abs(alone.R_fast))
    # the first 20 s of each recording and the joining sample are never calibrated on
    assert not use[a:a + 100].any() and use[a + 100] and not use[:100].any()


def test_thresholds_are_margins_on_the_persistent_peaks(setup):
    model, va, _ = setup
    st = model.settings.with_(persist_s=1.0)
    th, rows = tune_robust(model, va, settings=st, margin_fast=1.3, margin_slow=1.2,
                           resolution_steps=0.0)
    fast, slow, use, _ = nominal_residuals(model, va, st)
    for i in range(len(rows)):
        assert th.T_fast[i] == pytest.approx(1.3 * fast[use, i].max())
        # persistence 1 s at 5 Hz: the level held over 6 samples, per recording
        lev = np.full(len(va), np.nan)
        for a, b in recording_ranges(va):
            lev[a:b] = persistent_level(slow[a:b, i], 6)
        assert th.T_slow[i] == pytest.approx(1.2 * np.nanmax(lev[use]))
        assert th.T_slow[i] < 1.2 * slow[use, i].max() + 1e-12
    assert th.method == "robust" and th.details["recordings"] == 2


def test_resolution_floor_and_tune_registration(setup):
    model, va, _ = setup
    assert resolution(np.array([1.0, 1.0, 3.0, 2.5, np.nan, 2.5])) == 0.5
    th, _ = tune_robust(model, va, resolution_steps=1e6)
    q = [resolution(va.array([n])[:, 0]) for n in model.monitored]
    np.testing.assert_allclose(th.T_slow, 1e6 * np.array(q))
    res = tune(model, va, method="robust", slow_factor={"PRES": 2.0})
    assert res.thresholds.method == "robust" and res.rows[0]["factor_slow"] == 2.0
    with pytest.raises(ConfigError, match="margins must be"):
        tune(model, va, method="robust", fast_factor=0.5)


def test_per_sensor_persistence_and_transient_allowance_in_the_calibration(setup):
    import math

    from sfdia.training.robust import activity

    model, va, _ = setup
    np.testing.assert_allclose(activity(np.array([0.0, 2.0, 2.0, -1.0]), 0.5),
                               [0.0, 1.0, 0.5, 1.75])
    # PRES: 1 s of persistence (6 samples at 5 Hz) and β = 0.5 s with τ = 2 s; the others: none
    st = model.settings.with_(persist_s=0.0, sensors={
        "PRES": {"persist_s": 1.0, "activity_gain": 0.5, "activity_tau_s": 2.0}})
    th, rows = tune_robust(model, va, settings=st, margin_slow=1.2, resolution_steps=0.0)
    _, slow0, use, _ = nominal_residuals(model, va, model.settings.with_(persist_s=0.0))
    inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
    S = va.array(model.config.names)
    lev = np.full(len(va), np.nan)
    for a, b in recording_ranges(va):
        tr = Scheme(model, st.with_(online_learning=False, accommodation=False), inf).run(
            S[a:b], va.t[a:b])
        excess = np.abs(tr.R_slow[:, 0]) - 0.5 * 5.0 * activity(tr.G[:, 0], math.exp(-1 / 10))
        lev[a:b] = persistent_level(excess, 6)
    assert th.T_slow[0] == pytest.approx(1.2 * np.nanmax(lev[use]))
    assert rows[0]["persist_s"] == 1.0 and rows[0]["activity_gain"] == 0.5
    # the other sensors: no persistence, no allowance, as without per-sensor settings
    np.testing.assert_allclose(th.T_slow[1:], 1.2 * slow0[use, 1:].max(axis=0))
    with pytest.raises(ConfigError, match="not a monitored sensor"):
        tune_robust(model, va, settings=st.with_(sensors={"LOAD": {"persist_s": 1.0}}))


def test_threshold_schedule_calibrated_per_activity_bin(setup):
    import math

    from sfdia.training.robust import activity, persistent_argmin

    model, va, _ = setup
    st = model.settings.with_(persist_s=0.0, sensors={"PRES": {"persist_s": 1.0,
                                                             "activity_tau_s": 2.0}})
    th, rows = tune_robust(model, va, settings=st, margin_slow=1.2, resolution_steps=0.0,
                           schedule_bins={"PRES": 3})
    # by hand: the persistent level of |slow| over 6 samples, the act of the sample where each
    # window has its minimum, edges at the act terciles, 1.2 x the largest level per bin, then
    # non-decreasing
    inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
    S = va.array(model.config.names)
    lev = np.full(len(va), np.nan)
    act_at = np.full(len(va), np.nan)
    for a, b in recording_ranges(va):
        tr = Scheme(model, st.with_(online_learning=False, accommodation=False), inf).run(
            S[a:b], va.t[a:b])
        act = activity(tr.G[:, 0], math.exp(-1 / 10))
        lv, at = persistent_argmin(np.abs(tr.R_slow[:, 0]), 6)
        lev[a:b], act_at[a:b] = lv, act[at]
    _, _, use, _ = nominal_residuals(model, va, st)
    L, A = lev[use], act_at[use]
    edges = np.quantile(A, [1 / 3, 2 / 3])
    b = np.searchsorted(edges, A, side="right")
    T = np.maximum.accumulate([1.2 * L[b == j].max() for j in range(3)])
    got_e, got_v = th.schedule["PRES"]
    np.testing.assert_allclose(got_e, 5.0 * edges)  # stored per second (5 Hz data)
    np.testing.assert_allclose(got_v, T)
    assert th.T_slow[0] == pytest.approx(T[0])
    assert T[0] < 1.2 * L.max() + 1e-12  # the calm bin is below the one constant threshold
    assert [r["share"] for r in rows[0]["schedule"]] == pytest.approx([1 / 3] * 3, abs=0.01)
    # other sensors: no schedule; the model runs with it and the manifest keeps it
    assert set(th.schedule) == {"PRES"}
    assert "T_slow_schedule" in th.to_dict(model.monitored)
    Scheme(model, st, th).run(S[:50], va.t[:50])
    with pytest.raises(ConfigError, match="schedule bins for LOAD"):
        tune_robust(model, va, settings=st, schedule_bins={"LOAD": 3})
    with pytest.raises(ConfigError, match="expected a whole number"):
        tune_robust(model, va, settings=st, schedule_bins=2.5)
    with pytest.raises(ConfigError, match="need the robust tuning method"):
        tune(model, va, method="ours", schedule_bins=3)


def test_joined_files_of_joined_recordings_keep_every_recording(tmp_path):
    """A population's file (its runs joined) given beside another file: every run of it is a
    recording of its own, shifted by the file's offset (a calibration on `--val pop.parquet
    --val other.parquet` must not replay a population as one engine)."""
    from sfdia.io.load import join_recordings

    cfg = synthetic_config()
    runs = [synthetic_table(100, 5.0, seed=s) for s in (41, 42, 43)]
    for tab, start in zip(runs, ("cold", "warm", "cold"), strict=True):
        tab.meta["population_run"] = {"start": start}
    pop = join_recordings(runs, ["run 0", "run 1", "run 2"], 5.0)
    write_table(pop, tmp_path / "pop.parquet")
    write_table(synthetic_table(80, 5.0, seed=44), tmp_path / "other.parquet")
    both = load_many([tmp_path / "other.parquet", tmp_path / "pop.parquet"], cfg, 5.0)
    recs = recording_ranges(both)
    # 80 s at 5 Hz, then one missing sample, then the population's three 100-s runs, each
    # followed by its own missing sample
    n_other = len(synthetic_table(80, 5.0, seed=44).t)
    n_run = len(runs[0].t)
    starts = [0, n_other + 1, n_other + 1 + n_run + 1, n_other + 1 + 2 * (n_run + 1)]
    assert recs == [(a, a + (n_other if k == 0 else n_run)) for k, a in enumerate(starts)]
    # each range holds finite samples only (no join gap inside a recording)
    x = both.array(cfg.names)
    for a, b in recs:
        assert np.isfinite(x[a:b]).all()
    # the starts the calibration can report: the population's runs say theirs, the other file
    # does not
    from sfdia.training.nominal import start_counts

    assert start_counts(both) == {"cold": 2, "warm": 1}
    assert start_counts(synthetic_table(80, 5.0, seed=44)) == {}
