"""The execution layer: in process without Dask, on a cluster with failures per item, a worker
killed mid-run, a scheduler that cannot be reached."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sfdia.errors import ConfigError, DataError
from sfdia.fleet import executor

SRC = str(Path(__file__).resolve().parents[2] / "src")


def work(x: int) -> int:
    if x == 3:
        raise DataError("item 3 is bad")
    if x == 4:
        raise RuntimeError("a bug")
    return x * x


def slow_write(args: tuple[str, int]) -> int:
    """A task with a side effect: an output file per item, written atomically."""
    from sfdia.io.atomic import write_text_atomic

    out, i = args
    time.sleep(0.2)
    write_text_atomic(Path(out) / f"{i}.txt", f"{i}\n")
    return os.getpid()


def check_outcomes(outs) -> None:
    by = {o.index: o for o in outs}
    assert sorted(by) == list(range(6))
    assert [by[i].value for i in (0, 1, 2, 5)] == [0, 1, 4, 25]
    assert by[3].kind == "error" and by[3].error == "item 3 is bad"
    assert isinstance(by[3].exception, DataError)
    assert by[4].kind == "crash" and by[4].error == "RuntimeError: a bug"
    assert "Traceback" in by[4].detail


def test_in_process_returns_failures_per_item_and_never_imports_dask():
    code = ("import sys; from sfdia.fleet import executor\n"
            "with executor() as ex:\n"
            "    r = [o.kind for o in ex.map_unordered(abs, [1, -2, 'x'])]\n"
            "import sfdia.cli.validate\n"
            "print(ex.kind, r, any(m == 'dask' or m.startswith(('dask.', 'distributed'))"
            " for m in sys.modules))\n")
    env = {**os.environ, "PYTHONPATH": SRC}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout.split()
    assert out == ["in-process", "['ok',", "'ok',", "'crash']", "False"]
    with executor(workers=1) as ex:
        assert ex.kind == "in-process"
        check_outcomes(list(ex.map_unordered(work, range(6))))


def test_one_worker_on_a_local_cluster_when_asked():
    """``cluster=True``: a local cluster even for one worker (the benchmark's measure of the
    layer's own cost per task); the outcomes are those of the loop in process."""
    with executor(workers=1, cluster=True) as ex:
        assert ex.kind == "local" and ex.workers == 1
        check_outcomes(list(ex.map_unordered(work, range(6))))


def test_on_a_cluster_failures_come_back_per_item(cluster):
    with executor(scheduler=cluster.scheduler.address) as ex:
        assert ex.kind == "cluster" and ex.workers == 2
        check_outcomes(list(ex.map_unordered(work, range(6))))


def scaled(shared: tuple[int, dict], x: int) -> int:
    k, d = shared
    return k * x + d["add"]


def test_a_shared_value_reaches_every_task_whole(cluster):
    """``shared`` (here a tuple, which Dask would otherwise scatter element by element) is
    given to every task as it is, in process and on the cluster."""
    for ex_kw in ({}, {"scheduler": cluster.scheduler.address}):
        with executor(**ex_kw) as ex:
            outs = list(ex.map_unordered(scaled, range(5), shared=(3, {"add": 1})))
        assert sorted((o.index, o.value) for o in outs) == [(i, 3 * i + 1) for i in range(5)]
    with executor() as ex:  # None is a shared value like any other
        assert [o.value for o in ex.map_unordered(lambda s, x: (s, x), [1], shared=None)] == [
            (None, 1)]


def test_the_environment_names_the_scheduler(cluster, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster.scheduler.address)
    with executor() as ex:
        assert ex.kind == "cluster" and ex.address == cluster.scheduler.address
    with pytest.raises(ConfigError, match="give one"):
        with executor(workers=2, scheduler=cluster.scheduler.address):
            pass


def test_a_killed_worker_loses_nothing_and_duplicates_nothing(cluster, tmp_path):
    items = [(str(tmp_path), i) for i in range(16)]
    pids = list(cluster.run(os.getpid).values())
    assert len(pids) == 2
    seen: list[int] = []
    killed = False
    with executor(scheduler=cluster.scheduler.address) as ex:
        for o in ex.map_unordered(slow_write, items):
            assert o.ok, o.error
            seen.append(o.index)
            if not killed:  # tasks are running on both workers now: kill one of them
                os.kill(pids[0], signal.SIGKILL)
                killed = True
    assert sorted(seen) == list(range(16))  # every item reported, exactly once
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == sorted(
        f"{i}.txt" for i in range(16))
    assert all((tmp_path / f"{i}.txt").read_text() == f"{i}\n" for i in range(16))
    cluster.wait_for_workers(2, timeout=60)  # the nanny restarted it: the module's cluster is whole
    assert pids[0] not in cluster.run(os.getpid).values()  # the kill did happen


def test_a_scheduler_that_cannot_be_reached_is_one_clear_error():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match=f"tcp://127.0.0.1:{port}: cannot reach the Dask "
                                          "scheduler"):
        with executor(scheduler=f"tcp://127.0.0.1:{port}", timeout_s=1.0):
            pass


def _allocator_env(_: int) -> tuple[str | None, str | None, str | None]:
    return (os.environ.get("MALLOC_ARENA_MAX"), os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            os.environ.get("OPENBLAS_NUM_THREADS"))


def test_local_workers_get_the_allocator_settings_and_this_process_keeps_its_own(monkeypatch):
    """One malloc arena in each local worker, and not Dask's MALLOC_TRIM_THRESHOLD_ (which pins
    glibc's mmap threshold: the per-log work ran ≈ 25 % slower for the two); set before the
    spawn, and this process's own environment unchanged afterwards."""
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    monkeypatch.delenv("MALLOC_ARENA_MAX", raising=False)
    before = dict(os.environ)
    with executor(workers=1, cluster=True) as ex:
        (out,) = list(ex.map_unordered(_allocator_env, [0]))
    assert out.value == ("1", None, "1")
    assert dict(os.environ) == before
