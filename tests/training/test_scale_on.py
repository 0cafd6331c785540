"""train(scale_on=...): the input scaling, and with it the scheme's training domain, taken over the
training samples only or over the training and validation samples (docs/real-data.md)."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.faults import Fault, inject
from sfdia.io.table import Table
from sfdia.scheme import Scheme
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train, tune

RATE = 5.0


def _rows(tab: Table, keep: np.ndarray) -> Table:
    cfg = synthetic_config()
    names = cfg.names
    X = tab.array(names)[keep]
    t = np.arange(len(X)) / RATE
    return Table.from_arrays(t, {n: X[:, j] for j, n in enumerate(names)},
                             {s.name: s.unit for s in cfg.sensors})


@pytest.fixture(scope="module")
def models():
    cfg = synthetic_config()
    full = synthetic_table(1600, RATE, seed=40)
    speed = full.array(["SPEED"])[:, 0]
    # training data: only the slower half of the engine's speeds; validation: every speed
    tr = _rows(full, speed < np.median(speed))
    va = synthetic_table(800, RATE, seed=41)
    out = {}
    for scale_on in ("train", "train+val"):
        m = train(tr, va, cfg, rate_hz=RATE, grid=SearchGrid.single(10.0, 0.5, 0.8),
                  scale_on=scale_on).model
        m.settings = m.settings.with_(domain_margin=0.05, domain_handback=False)
        m.thresholds = tune(m, va, method="ours", settings=m.settings).thresholds
        out[scale_on] = m
    return out, tr, va


def test_the_domain_covers_the_validation_data_with_train_plus_val(models):
    out, tr, va = models
    j = synthetic_config().index("SPEED")
    v = va.array(["SPEED"])[:, 0]
    for scale_on, m in out.items():
        hi = m.lo[j] + m.span[j]
        assert m.training["scale_on"] == scale_on
        if scale_on == "train":
            assert hi == pytest.approx(np.max(tr.array(["SPEED"])[:, 0]))
            assert hi < v.max() - 100.0
        else:
            assert m.lo[j] == pytest.approx(min(v.min(), tr.array(["SPEED"])[:, 0].min()))
            assert hi == pytest.approx(v.max())


def test_a_step_where_only_the_validation_data_went_is_caught_with_train_plus_val(models):
    out, _, va = models
    cfg = synthetic_config()
    j = cfg.index("SPEED")
    speed = va.array(["SPEED"])[:, 0]
    m0 = out["train"]
    far = (speed - m0.lo[j]) / m0.span[j] > 1.1  # outside the train-only domain by > 5 %
    # an onset after the warm-up with 20 samples outside the train-only domain after it
    run = np.convolve(far, np.ones(20), mode="full")[19:len(far) + 19]
    onset = int(np.flatnonzero((run == 20) & (np.arange(len(far)) > 40 * RATE))[0])
    f = Fault(sensor="PRES", mode="step", start_s=float(va.t[onset]), amplitude_pct_range=50.0)
    S = inject(va.t, va.array(cfg.names), cfg.names, [f], ranges=m0.ranges(), seed=0)
    i = m0.monitored.index("PRES")
    caught = {}
    for scale_on, m in out.items():
        AE = Scheme(m, m.settings, rate_hz=RATE).run(S, va.t).AE[:, i]
        caught[scale_on] = bool(AE[onset:onset + 20].any())
    # train-only: the engine runs where the model was never trained, no decision is taken;
    # train+val: that is inside the domain the model was validated on, the step is caught
    assert caught == {"train": False, "train+val": True}


def test_scale_on_is_checked():
    cfg = synthetic_config()
    with pytest.raises(ConfigError, match="scale_on"):
        train(synthetic_table(100, RATE, seed=1), synthetic_table(50, RATE, seed=2), cfg,
              grid=SearchGrid.single(10.0, 0.5, 0.8), scale_on="val")


def test_scale_on_from_the_command_line(tmp_path):
    """``sfdia train --scale-on train+val`` reaches the model; an unknown value is refused."""
    from sfdia.cli import main
    from sfdia.io.formats import write_table
    from sfdia.synthetic import synthetic_table
    from sfdia.training import load_model

    tr, va = tmp_path / "tr.parquet", tmp_path / "va.parquet"
    write_table(synthetic_table(600.0, 5.0, seed=3), tr)
    write_table(synthetic_table(300.0, 5.0, seed=4), va)
    cfg = tmp_path / "cfg.toml"
    from sfdia.signals import config_to_toml
    from sfdia.synthetic import synthetic_config

    cfg.write_text(config_to_toml(synthetic_config()), encoding="utf-8")
    out = tmp_path / "m"
    assert main(["train", str(tr), "--val", str(va), "--config", str(cfg), "--out", str(out),
                 "--grid", "quick", "--family", "ridge", "--scale-on", "train+val"]) == 0
    assert load_model(out).training["scale_on"] == "train+val"
    assert main(["train", str(tr), "--val", str(va), "--config", str(cfg), "--out",
                 str(tmp_path / "m2"), "--scale-on", "val"]) == 2
