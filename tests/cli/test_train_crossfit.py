"""``sfdia train --cross-fit K``: thresholds calibrated on every log, each replayed by an inner
model trained without it — checked against inner models trained here by the command itself."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.io.formats import write_table
from sfdia.io.load import load_many
from sfdia.signals import config_to_toml, load_config
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import load_model, tune
from sfdia.training.crossfit import models_by_recording

#: a one-point search: the inner models are as quick to train as the final one
FAST = ["--E1", "0.3", "--E2", "0.5", "--lambda", "0.8", "--no-feature-search"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("crossfit")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    (d / "car1").mkdir()
    (d / "car2").mkdir()
    data = []
    for n, seed in enumerate((61, 62, 63, 64)):
        p = d / ("car1" if n < 2 else "car2") / f"train{n}.parquet"
        write_table(synthetic_table(900, 5.0, seed=seed), p)
        data.append(str(p))
    val = []
    for n, seed in enumerate((65, 66)):
        p = d / f"car{n + 1}" / f"val{n}.parquet"
        write_table(synthetic_table(500, 5.0, seed=seed), p)
        val.append(str(p))
    return d, data, val


def _train(d, data, val, out, *extra):
    args = ["train", *data, *[x for v in val for x in ("--val", v)], "--config",
            str(d / "cfg.toml"), "--out", str(out), *FAST, *extra]
    return main(args)


def test_cross_fitted_thresholds_come_from_the_out_of_fold_models(logs, tmp_path):
    d, data, val = logs
    assert _train(d, data, val, tmp_path / "m", "--cross-fit", "2") == 0
    mf = json.loads((tmp_path / "m" / "manifest.json").read_text())
    cf = mf["training"]["cross_fit"]
    assert cf["k"] == 2 and cf["by"] == "file"
    groups = cf["groups"]
    assert sorted(x for g in groups for x in g) == sorted(data + val)
    assert mf["thresholds"]["details"]["cross_fitted"] == 2
    # the inner models again, by the command itself (no tuning): training is deterministic
    inner = []
    for gi, g in enumerate(groups):
        tr_f = [p for p in data if p not in g]
        va_f = [p for p in val if p not in g]
        assert tr_f and va_f
        assert _train(d, tr_f, va_f, tmp_path / f"inner{gi}", "--no-tune") == 0
        inner.append(load_model(tmp_path / f"inner{gi}"))
    final = load_model(tmp_path / "m")
    order = [p for g in groups for p in g]
    cal = load_many(order, load_config(str(d / "cfg.toml")), 5.0)
    part_models = [m for g, m in zip(groups, inner, strict=True) for _ in g]
    th = tune(final, cal, method="ours", recording_models=models_by_recording(cal, part_models)
              ).thresholds
    np.testing.assert_allclose(final.thresholds.T_fast, th.T_fast, rtol=1e-12)
    np.testing.assert_allclose(final.thresholds.T_slow, th.T_slow, rtol=1e-12)
    # and they are not the thresholds of the final model on its own validation logs
    assert _train(d, data, val, tmp_path / "plain") == 0
    plain = load_model(tmp_path / "plain")
    with np.load(tmp_path / "plain" / "networks.npz") as a, \
            np.load(tmp_path / "m" / "networks.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:  # the same networks: only the calibration differs
            np.testing.assert_array_equal(a[key], b[key])
    assert not np.allclose(plain.thresholds.T_slow, final.thresholds.T_slow)


def test_bad_cross_fit_options_are_one_line_each(logs, tmp_path, capsys):
    d, data, val = logs
    cases = [
        (["--cross-fit", "1"], "expected 2 to 6 groups"),
        (["--cross-fit", "7"], "expected 2 to 6 groups"),
        (["--cross-fit", "2", "--no-tune"], "needs --tune"),
        (["--cross-fit", "2", "--tune-method", "seed"], "needs --tune"),
        # by folder: two groups, car1 and car2, each holding one of the two --val logs is fine;
        # with both --val logs in car2, the group of car2 leaves its inner model none
        (["--cross-fit", "3", "--cross-fit-by", "folder"], "expected 2 to 2 groups"),
    ]
    for extra, msg in cases:
        rc = _train(d, data, val, tmp_path / "bad", *extra)
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err, (extra, err)
    moved = d / "car2" / "val0b.parquet"
    write_table(synthetic_table(500, 5.0, seed=67), moved)
    rc = _train(d, data, [str(moved), val[1]], tmp_path / "bad", "--cross-fit", "2",
                "--cross-fit-by", "folder")
    err = capsys.readouterr().err
    assert rc == 2 and "holds every --val log" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()  # nothing written
