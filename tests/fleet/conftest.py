"""Fixtures of the fleet tests: one local Dask cluster of two worker processes per module (the
tests skip, saying why, where Dask cannot start workers), a small trained model and a few logs."""

from __future__ import annotations

import logging
import warnings

import pytest

from sfdia.faults import Fault, inject
from sfdia.io.formats import write_table
from sfdia.io.table import Table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table


@pytest.fixture(scope="module")
def cluster_tmp(tmp_path_factory):
    """The temporary folder of the cluster's worker processes (their ``TMPDIR``): a test can
    see what they left there."""
    return tmp_path_factory.mktemp("worker-tmp")


@pytest.fixture(scope="module")
def cluster(cluster_tmp):
    """A running local cluster (2 worker processes, 1 thread each): its client."""
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed")
    import dask

    from sfdia.fleet.executor import WORKER_ENV

    try:
        with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}), \
                warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # port 8787 taken: moved elsewhere
            lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                          dashboard_address=None, silence_logs=logging.ERROR,
                                          env={**WORKER_ENV, "TMPDIR": str(cluster_tmp)})
    except Exception as exc:  # no sockets or no subprocesses in this environment
        pytest.skip(f"cannot start a local Dask cluster here: {type(exc).__name__}: {exc}")
    client = distributed.Client(lc, set_as_default=False)
    try:
        yield client
    finally:
        client.close()
        lc.close()


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    """A model of the synthetic plant and logs: ``logs/`` (6 of them, two with a failure) and
    ``trucks/<A|B>/`` (two trips per vehicle)."""
    from sfdia.cli import main

    d = tmp_path_factory.mktemp("fleet")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(1800, 5.0, seed=21), d / "train.parquet")
    write_table(synthetic_table(600, 5.0, seed=22), d / "val.csv")
    assert main(["train", str(d / "train.parquet"), "--val", str(d / "val.csv"), "--config",
                 str(d / "cfg.toml"), "--out", str(d / "model"), "--grid", "quick"]) == 0
    assert main(["tune", "--model", str(d / "model"), "--val", str(d / "val.csv"),
                 "--slow-factor", "1.5"]) == 0
    names = synthetic_config().names
    for i in range(6):
        tab = synthetic_table(900, 5.0, seed=100 + i)
        if i in (1, 4):
            S = inject(tab.t, tab.array(names), names,
                       [Fault("FUELP", "step", 60.0 + 10 * i, amplitude=250.0)])
            tab = Table.from_arrays(tab.t, dict(zip(names, S.T, strict=True)), dict(tab.units))
        write_table(tab, d / "logs" / f"log{i}.parquet")
    for v, seed in (("A", 200), ("B", 300)):
        for k in range(2):
            write_table(synthetic_table(900, 5.0, seed=seed + k),
                        d / "trucks" / v / f"2024-01-0{k + 1}.parquet")
    return d
