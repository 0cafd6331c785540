from __future__ import annotations

import numpy as np
import pytest

from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Model, Thresholds
from sfdia.signals import SensorConfig, SensorSpec


def constant_model(levels: dict[str, float], rate_hz: float = 10.0, n_max: int = 8) -> Model:
    """A model whose estimators all predict a constant: residuals are exactly S_i − level_i.

    Sensors X1, X2 trusted (range 0..100) and M1, M2 monitored (range 0..1000); scaling lo = 0,
    span = 1000 so a constant level L is the ADALINE bias L / 1000.
    """
    cfg = SensorConfig("test", (
        SensorSpec("X1", "u", 0.0, 100.0, "trusted"),
        SensorSpec("X2", "u", 0.0, 100.0, "trusted"),
        SensorSpec("M1", "u", 0.0, 1000.0, "monitored"),
        SensorSpec("M2", "u", 0.0, 1000.0, "monitored"),
    ))
    lo = np.zeros(4)
    span = np.full(4, 1000.0)
    ests_r, ests_a = [], []
    cfg_e = EmranConfig(n_max=n_max, eta_w=1e-3, eta_sigma=1e-3, eta_c=1e-3)
    for name in cfg.monitored:
        for bank, n_in in ((ests_r, 2), (ests_a, 3)):
            e = HybridEstimator(n_in, cfg_e)
            e.p[0] = levels[name] / 1000.0
            bank.append(e)
    return Model(
        config=cfg, rate_hz=rate_hz, features=[], lo=lo, span=span,
        residual=ests_r, residual_inputs=[["X1", "X2"], ["X1", "X2"]],
        approximation=ests_a, approximation_inputs=[["X1", "X2", "M2"], ["X1", "X2", "M1"]],
        thresholds=Thresholds(np.array([10.0, 10.0]), np.array([20.0, 20.0])),
        validation_range={"M1": (400.0, 600.0), "M2": (400.0, 600.0)},
    )


@pytest.fixture()
def const_model() -> Model:
    return constant_model({"M1": 500.0, "M2": 500.0})


@pytest.fixture(scope="session")
def synth_model():
    """A model trained and tuned on the synthetic process (shared by the scheme tests)."""
    from sfdia.scheme import Feature
    from sfdia.synthetic import synthetic_config, synthetic_table
    from sfdia.training import SearchGrid, train, tune

    cfg = synthetic_config()
    tr = synthetic_table(2400, 5.0, seed=11)
    va = synthetic_table(1200, 5.0, seed=12)
    res = train(tr, va, cfg, grid=SearchGrid.quick(), features=[Feature("LOAD", 60.0)])
    res.model.thresholds = tune(res.model, va, method="ours").thresholds
    return res.model
