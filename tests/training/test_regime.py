"""Regime thresholds (``tune(..., regime=(FEATURE, EDGE))``): T_slow calibrated on the warm
regime, the warm-up keeping the whole data's threshold (docs/scheme.md, "Regime thresholds")."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Model, Scheme, SchemeSettings, Thresholds
from sfdia.signals import SensorConfig, SensorSpec
from sfdia.training import tune

SETTINGS = SchemeSettings(online_learning=False, domain_margin=0.0)


def pair_model() -> Model:
    """M1's estimate is the trusted X1, M2's the constant 50 (tests/scheme/test_per_sensor.py)."""
    cfg = SensorConfig("pair", (
        SensorSpec("X1", "u", 0.0, 1000.0, "trusted"),
        SensorSpec("M1", "u", 0.0, 1000.0, "monitored"),
        SensorSpec("M2", "u", 0.0, 1000.0, "monitored"),
    ))

    def est(p: list[float]) -> HybridEstimator:
        e = HybridEstimator(1, EmranConfig(n_max=4))
        e.p[:] = p
        return e

    return Model(cfg, 1.0, [], np.zeros(3), np.full(3, 100.0),
                 [est([0.0, 1.0]), est([0.5, 0.0])], [["X1"], ["X1"]],
                 [est([0.0, 1.0]), est([0.5, 0.0])], [["X1"], ["X1"]],
                 thresholds=Thresholds(np.array([1e3, 1e3]), np.array([1e3, 1e3])),
                 settings=SETTINGS,
                 validation_range={"M1": (0.0, 1000.0), "M2": (0.0, 1000.0)})


@pytest.fixture(scope="module")
def data() -> tuple[Table, np.ndarray]:
    # 3 h at 1 Hz; X1 below the edge (100) for the first 40 min, above after. M1 = X1 + noise of
    # σ 1 throughout; M2 = 50 + noise of σ 3 below the edge and σ 1 above (a warm-up's larger
    # nominal error)
    rng = np.random.default_rng(5)
    n = 3 * 3600
    t = np.arange(float(n))
    x1 = np.where(t < 2400.0, 60.0, 150.0)
    m1 = x1 + rng.normal(0.0, 1.0, n)
    m2 = 50.0 + rng.normal(0.0, 1.0, n) * np.where(x1 < 100.0, 3.0, 1.0)
    return Table.from_arrays(t, {"X1": x1, "M1": m1, "M2": m2}), x1 >= 100.0


def test_the_warm_regime_gets_its_own_threshold(data):
    table, above = data
    model = pair_model()
    whole = tune(model, table, method="ours").thresholds
    warm = tune(model, table, method="ours", mask=above).thresholds
    res = tune(model, table, method="ours", regime=("X1", 100.0))
    th = res.thresholds
    # M2: scheduled; above the edge the threshold calibrated on those samples alone, below it
    # the whole data's (which its σ 3 samples set)
    assert th.schedule_on == {"M2": "X1"}
    assert th.schedule["M2"][0] == [100.0]
    np.testing.assert_allclose(th.schedule["M2"][1], [whole.T_slow[1], warm.T_slow[1]])
    assert warm.T_slow[1] < 0.5 * whole.T_slow[1]
    assert th.T_slow[1] == warm.T_slow[1]
    # M1's nominal error is the same in both regimes: one constant threshold
    assert "M1" not in th.schedule and th.T_slow[0] == whole.T_slow[0]
    assert res.thresholds.details["regime"] == {"feature": "X1", "edge": 100.0,
                                                "scheduled": ["M2"]}
    assert [r["share"] for r in res.rows[1]["regime"]] == pytest.approx(
        [1.0 - above[30:].mean(), above[30:].mean()], abs=1e-3)
    assert [r["recordings"] for r in res.rows[1]["regime"]] == [1, 1]
    # the calibrated schedule runs: the validation data raise no episode, and a residual of
    # twice the warm threshold is caught above the edge only
    model.thresholds = th
    assert not Scheme(model, SETTINGS).run_recording(table.array(model.config.names),
                                                     table.t).AE.any()
    S = table.array(model.config.names)
    S[:, 2] = 50.0 + 2.0 * warm.T_slow[1]
    ae = Scheme(model, SETTINGS).run_recording(S, table.t).AE[:, 1]
    assert not ae[:2400].any() and ae[2420:].all()


def test_a_regime_variable_must_be_a_trusted_feature(data):
    table, _ = data
    with pytest.raises(ConfigError, match="regime variable 'M1' reads M1, a monitored sensor"):
        tune(pair_model(), table, method="ours", regime=("M1", 100.0))
    with pytest.raises(ConfigError, match="regime variable 'OT' is not a feature"):
        tune(pair_model(), table, method="ours", regime=("OT", 100.0))
    with pytest.raises(ConfigError, match="need the ours tuning method"):
        tune(pair_model(), table, method="seed", regime=("X1", 100.0))


def test_a_dwell_calibrates_the_first_minutes_of_the_warm_regime_with_the_warm_up():
    # M2's error stays large (σ 3) for 10 min after X1 crosses the edge at 40 min (a warm
    # restart's thermostat settling): without a dwell the warm regime's threshold carries them,
    # with a dwell of 600 s it is the one calibrated on the settled samples alone
    rng = np.random.default_rng(6)
    n = 3 * 3600
    t = np.arange(float(n))
    x1 = np.where(t < 2400.0, 60.0, 150.0)
    m2 = 50.0 + rng.normal(0.0, 1.0, n) * np.where(t < 3000.0, 3.0, 1.0)
    table = Table.from_arrays(t, {"X1": x1, "M1": x1 + rng.normal(0.0, 1.0, n), "M2": m2})
    model = pair_model()
    plain = tune(model, table, method="ours", regime=("X1", 100.0)).thresholds
    settled = tune(model, table, method="ours", mask=t >= 3000.0).thresholds
    res = tune(model, table, method="ours", regime=("X1", 100.0), regime_dwell_s=600.0)
    th = res.thresholds
    assert "M2" in th.schedule_on and th.dwell == dict.fromkeys(th.schedule_on, 600.0)
    assert th.T_slow[1] == settled.T_slow[1] < 0.6 * plain.T_slow[1]
    assert res.thresholds.details["regime"]["dwell_s"] == 600.0
    assert [r["share"] for r in res.rows[1]["regime"]] == pytest.approx(
        [2970.0 / (n - 30), 1.0 - 2970.0 / (n - 30)], abs=1e-4)  # after the 30-s warm-up
    # the calibrated schedule runs on its own validation data without an episode
    model.thresholds = th
    assert not Scheme(model, SETTINGS).run_recording(table.array(model.config.names),
                                                     table.t).AE.any()
    # two recordings of it: each regime's threshold rests on both; one cut before the edge
    # holds a warm-up only
    from sfdia.io.load import join_recordings

    X = table.array(["X1", "M1", "M2"])
    short = Table.from_arrays(t[:2000], {k: X[:2000, j] for j, k in enumerate(("X1", "M1", "M2"))})
    both = join_recordings([table, short, table], ["a", "b", "c"], 1.0)
    rows = tune(model, both, method="ours", regime=("X1", 100.0),
                regime_dwell_s=600.0).rows
    assert [r["recordings"] for r in rows[1]["regime"]] == [3, 2]
    with pytest.raises(ConfigError, match="needs a regime"):
        tune(model, table, method="ours", regime_dwell_s=60.0)
    with pytest.raises(ConfigError, match="regime dwell: expected a number of seconds"):
        tune(model, table, method="ours", regime=("X1", 100.0), regime_dwell_s=-1.0)
