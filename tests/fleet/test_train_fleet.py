"""``sfdia train``'s search on the execution layer: the same networks, bit for bit, as the
search in this process (RBF, ridge and batch-RBF families, selection by detection peak); a
worker killed mid-search; a scheduler that cannot be reached."""

from __future__ import annotations

import json
import os
import signal
import socket

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.fleet import executor
from sfdia.io.formats import write_table
from sfdia.scheme.model import Feature
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train

FAMILIES = "emran,ridge,poly2+rbf"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("trainfleet")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(1500, 5.0, seed=31), d / "train.parquet")
    write_table(synthetic_table(500, 5.0, seed=32), d / "val.parquet")
    return d


def states(model) -> list[np.ndarray]:
    """Every array of every network of ``model``, in bank and sensor order."""
    return [v for est in model.residual + model.approximation for v in est.state().values()]


def train_cli(d, out, *extra: str) -> int:
    return main(["train", str(d / "train.parquet"), "--val", str(d / "val.parquet"), "--config",
                 str(d / "cfg.toml"), "--out", str(out), "--grid", "quick", "--family", FAMILIES,
                 "--n-max", "15", "--select", "detection", "--feature", "LOAD@lp60s",
                 *extra])


def test_the_search_on_a_cluster_chooses_the_same_networks_bit_for_bit(data, cluster, tmp_path):
    assert train_cli(data, tmp_path / "a") == 0
    assert train_cli(data, tmp_path / "b", "--scheduler", cluster.scheduler.address) == 0
    with np.load(tmp_path / "a" / "networks.npz") as za, \
            np.load(tmp_path / "b" / "networks.npz") as zb:
        assert sorted(za.files) == sorted(zb.files) and za.files
        for k in za.files:
            assert za[k].dtype == zb[k].dtype and za[k].tobytes() == zb[k].tobytes(), k
    ma, mb = (json.loads((tmp_path / d / "manifest.json").read_text()) for d in ("a", "b"))
    assert ma == mb
    print(sorted((n["family"], n["neurons"]) for n in ma["networks"]))


def test_a_worker_killed_mid_search_changes_nothing(data, cluster):
    from sfdia.io.load import load_many
    from sfdia.signals import load_config

    cfg = load_config(str(data / "cfg.toml"))
    tr = load_many([str(data / "train.parquet")], cfg, 5.0)
    va = load_many([str(data / "val.parquet")], cfg, 5.0)
    kw = {"features": [Feature("LOAD", 60.0)], "grid": SearchGrid.quick(),
          "families": ("emran", "ridge")}
    ref = train(tr, va, cfg, **kw)
    pids = list(cluster.run(os.getpid).values())
    seen = []

    def progress(done, total, label):
        seen.append(done)
        if done == 1:
            os.kill(pids[0], signal.SIGKILL)

    with executor(scheduler=cluster.scheduler.address) as ex:
        got = train(tr, va, cfg, executor=ex, progress=progress, **kw)
    total = len(ref.reports) * len(ref.reports[0].grid)
    assert seen == list(range(1, total + 1))  # every candidate fit reported, exactly once
    assert repr(ref.table_rows()) == repr(got.table_rows())  # NaN peaks: compared as text
    assert [r.grid for r in ref.reports] == [r.grid for r in got.reports]
    for x, y in zip(states(ref.model), states(got.model), strict=True):
        assert x.tobytes() == y.tobytes()
    cluster.wait_for_workers(2, timeout=60)
    assert pids[0] not in cluster.run(os.getpid).values()


def test_an_unreachable_scheduler_is_one_line_and_status_2(data, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = train_cli(data, tmp_path / "m", "--scheduler", f"tcp://127.0.0.1:{port}")
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"sfdia: error: --scheduler tcp://127.0.0.1:{port}: cannot reach")
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--jobs", "2", "--workers", "2"], "--jobs and --workers: give one"),
    (["--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "--jobs and --scheduler: give one"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers and --scheduler: give one"),
    (["--workers", "0"], "--workers 0: expected a number of worker processes >= 1"),
])
def test_options_that_contradict_each_other_are_one_error(data, tmp_path, capsys, args, message):
    assert train_cli(data, tmp_path / "m", *args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
