from __future__ import annotations

import dataclasses

import pytest

from sfdia.signals import SensorConfig


def all_monitored_synthetic() -> SensorConfig:
    """The synthetic process (:mod:`sfdia.synthetic`) with every sensor monitored."""
    from sfdia.synthetic import synthetic_config

    cfg = synthetic_config()
    return SensorConfig("synthetic_all", tuple(dataclasses.replace(s, role="monitored")
                                               for s in cfg.sensors), "every sensor monitored")


@pytest.fixture(scope="session")
def gos_data():
    from sfdia.synthetic import synthetic_table

    return (synthetic_table(2400, 5.0, seed=11), synthetic_table(1200, 5.0, seed=12),
            synthetic_table(900, 5.0, seed=13))


@pytest.fixture(scope="session")
def gos_model(gos_data):
    """A small all-monitored model trained and tuned on the synthetic process."""
    from sfdia.scheme import Feature
    from sfdia.training.generalised import train_generalised, tune_generalised

    tr, va, _ = gos_data
    res = train_generalised(tr, va, all_monitored_synthetic(), features=[Feature("LOAD", 60.0)])
    res.model.thresholds, _ = tune_generalised(res.model, va)
    return res.model


@pytest.fixture(scope="session")
def gos_config() -> SensorConfig:
    return all_monitored_synthetic()
