"""Estimator settings through training and the model file: the decaying E2 (off by default, on
with ``base.E2_min``), a floor above the grid refused, and the warm-up a calibration records is
the one it skipped."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest

from sfdia.errors import ConfigError, ModelError
from sfdia.nets import EmranConfig
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, load_model, save_model, train, tune
from sfdia.training.nominal import MIN_WARMUP_S, calibration_warmup

GRID = SearchGrid(E1=(0.05,), E2=(0.4,), lam=(0.6,))
SEED_BASE = dict(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6)


@pytest.fixture(scope="module")
def data():
    return synthetic_table(1200, 5.0, seed=41), synthetic_table(500, 5.0, seed=42)


@pytest.fixture(scope="module")
def constant(data):
    return train(*data, synthetic_config(), grid=GRID).model


@pytest.fixture(scope="module")
def decaying(data):
    base = EmranConfig(E2=0.4, E2_min=0.1, E2_gamma=0.99, **SEED_BASE)
    return train(*data, synthetic_config(), grid=GRID, base=base).model


def _nets(model):
    return model.residual + model.approximation


def test_by_default_e2_is_constant_in_every_network(constant):
    for est in _nets(constant):
        assert est.config.E2_min is None and not est.config.decays
        assert est.config.E2_at(1e4) == 0.4
    assert constant.training["base"]["E2_min"] is None


def test_the_decay_is_a_setting_kept_in_the_model_file(decaying, constant, data, tmp_path):
    for est in _nets(decaying):
        c = est.config
        assert (c.E2, c.E2_min, c.E2_gamma) == (0.4, 0.1, 0.99) and c.decays
        # training ran 1200 s: E2 reached its floor after ln(0.25)/ln(0.99) = 137.9 s
        assert c.E2_at(137.0) > 0.1 and c.E2_at(138.0) == 0.1
    assert decaying.training["base"]["E2_min"] == 0.1
    # a lower threshold lets EMRAN place more neurons than with the constant E2
    assert sum(e.neurons for e in _nets(decaying)) > sum(e.neurons for e in _nets(constant))
    save_model(decaying, tmp_path / "m")
    hyper = [n["hyper"] for n in json.loads((tmp_path / "m" / "manifest.json").read_text())
             ["networks"]]
    assert all((h["E2_min"], h["E2_gamma"]) == (0.1, 0.99) for h in hyper)
    back = load_model(tmp_path / "m")
    X = np.random.default_rng(0).random((50, len(decaying.residual_inputs[0])))
    for a, b in zip(_nets(decaying), _nets(back), strict=True):
        assert b.config == a.config
        np.testing.assert_array_equal(b.predict(X[:, :b.n_inputs]), a.predict(X[:, :a.n_inputs]))


def test_a_floor_above_the_grid_is_refused_before_training(data):
    base = EmranConfig(E2=0.5, E2_min=0.3, **SEED_BASE)
    with pytest.raises(ConfigError, match=r"E2_min = 0\.3 is above the search grid's E2 = 0\.2"):
        train(*data, synthetic_config(), grid=SearchGrid(E1=(0.05,), E2=(0.2, 0.5),
                                                         lam=(0.6,)), base=base)


def test_a_model_file_with_a_floor_above_e2_names_the_network_and_both(constant, tmp_path):
    save_model(constant, tmp_path / "m")
    mf = tmp_path / "m" / "manifest.json"
    doc = json.loads(mf.read_text())
    doc["networks"][1]["hyper"]["E2_min"] = 0.9
    mf.write_text(json.dumps(doc))
    net = doc["networks"][1]
    with pytest.raises(ModelError, match=rf"networks entry {net['bank']}\.{net['sensor']}: "
                                         r"hyper: EMRAN parameter E2_min: expected ≤ E2 = 0\.4"):
        load_model(tmp_path / "m")
    shutil.rmtree(tmp_path / "m")


# --- the warm-up the calibration skips is the one it records ------------------------------------
@pytest.mark.parametrize("method", ["ours", "seed", "robust"])
@pytest.mark.parametrize("warmup_s", [0.0, 45.0])
def test_the_recorded_warm_up_is_the_one_skipped(constant, data, method, warmup_s, tmp_path):
    va = data[1]
    st = constant.settings.with_(warmup_s=warmup_s)
    th = tune(constant, va, method=method, settings=st).thresholds
    used = max(warmup_s, MIN_WARMUP_S)  # 10 s at least: the filters start at zero
    assert calibration_warmup(st) == used
    assert th.details["warmup_s"] == used
    # one recording, nothing masked: the samples calibrated on are those after the warm-up
    assert th.details["val_samples"] == int(np.sum(va.t - va.t[0] >= used))
    model = copy.copy(constant)
    model.thresholds = th
    save_model(model, tmp_path / "m")
    assert load_model(tmp_path / "m").thresholds.details["warmup_s"] == used
