"""The execution layer: the same ``map_unordered`` in this process, on a local cluster of worker
processes, or on a running Dask cluster (``dask.distributed``).

Choices (``docs/fleet.md``):

* **Processes, one thread each.** sfdia's work is compiled numba loops (which hold the GIL) and
  polars reading (which starts a thread pool of its own): threads in one process would serialise
  on the GIL and multiply polars' pools. A local cluster therefore runs ``workers`` worker
  processes with one thread each, and each worker process is told to keep polars, numba and the
  BLAS to one thread (``POLARS_MAX_THREADS`` and friends, set before anything is imported there),
  so N workers use N cores and no more.
* **Spawn, never fork.** Worker processes are started with ``multiprocessing``'s *spawn* method
  (a fresh interpreter): forking a process with live polars/numba thread pools can deadlock the
  child. That is what Dask's nanny does by default; it is set explicitly here all the same.
* **Failures are values.** A task that raises comes back as a failed :class:`Outcome` with one
  line naming the problem, and the other tasks go on. A worker that dies (killed, out of memory)
  takes its running tasks with it: the scheduler runs them again elsewhere (up to ``retries``
  deaths per task), and each task is reported exactly once.
* **No Dask unless asked.** Without ``workers`` > 1 and without a scheduler address the work runs
  in this process, in order, and :mod:`dask` is never imported.
"""

from __future__ import annotations

import contextlib
import logging
import os
import traceback
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from sfdia.errors import ConfigError, SfdiaError

#: The environment variable Dask itself reads for a scheduler's address.
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
#: Environment of each local worker process: one thread for every pool a worker could start.
WORKER_ENV = {"POLARS_MAX_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
              "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: glibc's allocator in each local worker, set before the process starts (malloc reads it once).
#: Dask sets MALLOC_TRIM_THRESHOLD_, which also pins glibc's mmap threshold: every array over
#: 128 KiB is mapped and unmapped afresh (alone, in process: 117 → 144 ms a 10-minute log); and a
#: task runs on a worker thread, with a malloc arena of its own. Without the one and with a single
#: arena a worker runs the logs as fast as the loop in process (docs/benchmarks.md, "Fleet
#: validation").
WORKER_MALLOC_ENV: dict[str, Any] = {"MALLOC_ARENA_MAX": "1", "MALLOC_TRIM_THRESHOLD_": None}
#: A local cluster's housekeeping, slowed down: its scheduler shares this machine's cores with
#: the workers, and at Dask's defaults (event-loop tick every 20 ms, memory and system monitors,
#: the statistical profiler every 10 ms) an idle worker used 5 % of a core and the scheduler 7 %;
#: with these 0.5 % and 1 %. Nothing of ours reads the profiles, and the dashboard is off.
LOCAL_CLUSTER_QUIET: dict[str, Any] = {
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}


@dataclass
class Outcome:
    """What became of one item: ``value`` when it succeeded, else ``error`` (one line).

    ``kind`` is ``"ok"``, ``"error"`` (an :class:`~sfdia.errors.SfdiaError`: bad input, explained
    in ``error``), ``"crash"`` (any other exception: a bug; ``detail`` holds its traceback) or
    ``"lost"`` (the task's workers kept dying, or its result could not be brought back).
    ``exception`` is the exception itself where it could be carried back."""

    index: int
    item: Any
    kind: str = "ok"
    value: Any = None
    error: str | None = None
    detail: str | None = None
    exception: BaseException | None = None

    @property
    def ok(self) -> bool:
        return self.kind == "ok"


#: ``map_unordered(..., shared=NOTHING)``: no shared value (``None`` is a value like any other)
NOTHING: Any = object()


def _call(fn: Callable[..., Any], item: Any, shared: Any = NOTHING
          ) -> tuple[str, Any, str | None, Any]:
    """Run ``fn(item)`` (``fn(shared, item)`` with a shared value), turning an exception into a
    value: (kind, value, detail, exception)."""
    try:
        return "ok", (fn(item) if shared is NOTHING else fn(shared, item)), None, None
    except SfdiaError as exc:
        return "error", str(exc), None, exc
    except Exception as exc:
        return ("crash", f"{type(exc).__name__}: {exc}", traceback.format_exc(),
                _picklable(exc))


def _picklable(exc: BaseException) -> BaseException | None:
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return None
    return exc


def _outcome(index: int, item: Any, res: tuple[str, Any, str | None, Any]) -> Outcome:
    kind, value, detail, exc = res
    if kind == "ok":
        return Outcome(index, item, "ok", value)
    return Outcome(index, item, kind, None, value, detail, exc)


class Executor(Protocol):
    """What :func:`executor` yields."""

    kind: str  #: ``"in-process"``, ``"local"`` (a local cluster) or ``"cluster"`` (by address)
    address: str | None  #: the scheduler's address (None in process)

    @property
    def workers(self) -> int: ...

    def map_unordered(self, fn: Callable[..., Any], items: Iterable[Any], *,
                      shared: Any = NOTHING, contexts: Sequence[Any] | None = None
                      ) -> Iterator[Outcome]: ...


def _split(items: list[Any], shared: Any, contexts: Sequence[Any] | None
           ) -> list[tuple[Any, Any]]:
    """(shared value or NOTHING, argument) of each item: with ``contexts`` each item is a pair
    ``(k, argument)`` whose shared value is ``contexts[k]``."""
    if contexts is None:
        return [(shared, item) for item in items]
    if shared is not NOTHING:
        raise TypeError("map_unordered: shared or contexts, not both")
    out = []
    for item in items:
        k, arg = item
        if not 0 <= k < len(contexts):
            raise IndexError(f"map_unordered: context {k} of {len(contexts)}")
        out.append((contexts[k], arg))
    return out


class InProcess:
    """The work in this process, item after item, in order (no Dask)."""

    kind = "in-process"
    address = None

    @property
    def workers(self) -> int:
        return 1

    def map_unordered(self, fn: Callable[..., Any], items: Iterable[Any], *,
                      shared: Any = NOTHING, contexts: Sequence[Any] | None = None
                      ) -> Iterator[Outcome]:
        """``fn(item)`` for each item, in order; with ``shared``: ``fn(shared, item)``; with
        ``contexts``: each item is ``(k, arg)`` and runs ``fn(contexts[k], arg)``."""
        items = list(items)
        for i, (item, (sh, arg)) in enumerate(zip(items, _split(items, shared, contexts),
                                                  strict=True)):
            yield _outcome(i, item, _call(fn, arg, sh))


class Threads:
    """The work on a pool of ``n`` threads of this process, outcomes as they complete: for work
    that releases the GIL (the compiled batch replay of a recording); not a cluster (``kind``
    ``"in-process"``, no Dask)."""

    kind = "in-process"
    address = None

    def __init__(self, n: int) -> None:
        self.n = max(1, int(n))

    @property
    def workers(self) -> int:
        return self.n

    def map_unordered(self, fn: Callable[..., Any], items: Iterable[Any], *,
                      shared: Any = NOTHING, contexts: Sequence[Any] | None = None
                      ) -> Iterator[Outcome]:
        """As :meth:`InProcess.map_unordered`, ``n`` items at a time."""
        import concurrent.futures as cf

        items = list(items)
        calls = _split(items, shared, contexts)
        with cf.ThreadPoolExecutor(max_workers=self.n) as pool:
            futs = {pool.submit(_call, fn, arg, sh): i for i, (sh, arg) in enumerate(calls)}
            try:
                for f in cf.as_completed(futs):
                    i = futs[f]
                    yield _outcome(i, items[i], f.result())
            finally:
                for f in futs:
                    f.cancel()


class DaskExecutor:
    """The work on a Dask cluster through a :class:`distributed.Client`."""

    def __init__(self, client: Any, kind: str, retries: int) -> None:
        self.client = client
        self.kind = kind
        self.address = client.scheduler.address
        self.retries = retries

    @property
    def workers(self) -> int:
        return sum(w.get("nthreads", 1)
                   for w in self.client.scheduler_info()["workers"].values()) or 0

    def map_unordered(self, fn: Callable[..., Any], items: Iterable[Any], *,
                      shared: Any = NOTHING, contexts: Sequence[Any] | None = None
                      ) -> Iterator[Outcome]:
        """``fn(item)`` for each item as a task, outcomes as they complete; with ``shared``:
        ``fn(shared, item)``, ``shared`` sent to every worker once (scattered, broadcast), not
        once per task; with ``contexts``: each item is ``(k, arg)`` and runs
        ``fn(contexts[k], arg)``, every context sent to every worker once. A worker that dies
        loses its copy only: the others keep theirs, and a worker that joins later fetches it
        from them."""
        from distributed import as_completed

        items = list(items)
        if not items:
            return
        tag = uuid.uuid4().hex[:12]
        handles: list[Any] = []
        if contexts is not None:
            if shared is not NOTHING:
                raise TypeError("map_unordered: shared or contexts, not both")
            used = sorted({k for k, _ in items})
            if used and not (0 <= used[0] and used[-1] < len(contexts)):
                raise IndexError(f"map_unordered: contexts {used[0]}..{used[-1]} of "
                                 f"{len(contexts)}")
            sent = dict(zip(used, self.client.scatter([contexts[k] for k in used],
                                                      broadcast=True, hash=False), strict=True))
            handles = list(sent.values())
            calls = [(arg, (sent[k],)) for k, arg in items]
        else:
            extra: tuple[Any, ...] = ()
            if shared is not NOTHING:
                # in a list of one: scatter sends a list, tuple or dict element by element
                extra = (self.client.scatter([shared], broadcast=True, hash=False)[0],)
                handles = list(extra)
            calls = [(item, extra) for item in items]
        futures = [self.client.submit(_call, fn, arg, *ex, key=f"sfdia-{tag}-{i}",
                                      pure=False, retries=self.retries)
                   for i, (arg, ex) in enumerate(calls)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures, loop=self.client.loop):
                i = index[fut.key]
                try:
                    res = fut.result()
                except Exception as exc:  # KilledWorker, a result that cannot be unpickled, ...
                    yield Outcome(i, items[i], "lost", None,
                                  f"the task was lost on the cluster: {type(exc).__name__}: {exc}")
                else:
                    yield _outcome(i, items[i], res)
                fut.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()])
            for h in handles:
                h.release()


def resolve_scheduler(scheduler: str | None, workers: int | None) -> str | None:
    """The scheduler's address to use: ``scheduler``, else ``$DASK_SCHEDULER_ADDRESS`` unless a
    local cluster is asked for with ``workers``; None: no cluster by address."""
    if scheduler is not None and workers is not None:
        raise ConfigError("{workers} and {scheduler}: give one ({workers} starts a local "
                          "cluster; {scheduler} uses a running one)",
                          refs=("workers", "scheduler"))
    if scheduler is not None:
        return scheduler
    if workers is None:
        return os.environ.get(SCHEDULER_ENV) or None
    return None


@contextlib.contextmanager
def executor(workers: int | None = None, scheduler: str | None = None, *,
             warmup: Callable[[], None] | None = None, retries: int = 2,
             timeout_s: float = 5.0, cluster: bool = False) -> Iterator[Executor]:
    """The execution layer for one run (a context manager).

    ``scheduler`` (or ``$DASK_SCHEDULER_ADDRESS`` when ``workers`` is not given): a running Dask
    cluster, e.g. ``tcp://10.0.0.5:8786``; one that does not answer within ``timeout_s`` is one
    :class:`ConfigError`. ``workers`` > 1: a local cluster of that many single-threaded worker
    processes, closed at the end. Neither (or ``workers`` = 1): in this process, without Dask.
    ``warmup`` runs once on each worker as it joins (e.g. loading compiled numba kernels), not in
    process. ``retries``: resubmissions of a task beyond the scheduler's own re-runs after worker
    deaths (a task's own exception is never retried: it comes back as a failed :class:`Outcome`).
    ``cluster``: a local cluster even for one worker (to measure the layer's own cost per task
    against the loop in process, ``benchmarks/bench_fleet.py``).
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError("expected a number of worker processes >= 1", param="workers",
                          value=workers)
    address = resolve_scheduler(scheduler, workers)
    if address is None and (workers is None or (workers == 1 and not cluster)):
        yield InProcess()
        return
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError("{workers} / {scheduler} need Dask: pip install 'sfdia[fleet]' "
                          "(dask[distributed])", refs=("workers", "scheduler")) from None
    if address is not None:
        with _client(address, timeout_s) as client:
            _warm(client, warmup)
            yield DaskExecutor(client, "cluster", retries)
    else:
        assert workers is not None
        with _local_cluster(workers) as client:
            _warm(client, warmup)
            yield DaskExecutor(client, "local", retries)


@contextlib.contextmanager
def _client(address: str, timeout_s: float) -> Iterator[Any]:
    from distributed import Client

    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot reach the Dask scheduler within {timeout_s:g} s ({msg})",
                          param="scheduler", value=address) from None
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close()


@contextlib.contextmanager
def _local_cluster(workers: int) -> Iterator[Any]:
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                          "distributed.scheduler.allowed-failures": 3,
                          "distributed.worker.daemon": False,
                          **LOCAL_CLUSTER_QUIET,
                          **{f"distributed.nanny.pre-spawn-environ.{k}": v
                             for k, v in WORKER_MALLOC_ENV.items()}}), _quiet_dask(), \
            _environ_restored():
        try:
            with warnings.catch_warnings():  # "port 8787 in use": the HTTP server moves, fine
                warnings.simplefilter("ignore", UserWarning)
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None,
                                       silence_logs=logging.ERROR, env=dict(WORKER_ENV))
        except Exception as exc:  # no sockets, no processes allowed, ...
            raise ConfigError(f"cannot start a local Dask cluster ({type(exc).__name__}: "
                              f"{exc})", param="workers", value=workers) from None
        try:
            client = Client(cluster, set_as_default=False)
            try:
                yield client
            finally:
                with contextlib.suppress(Exception):
                    client.close()
        finally:
            with contextlib.suppress(Exception):
                cluster.close()


@contextlib.contextmanager
def _environ_restored() -> Iterator[None]:
    """This process's environment as it was, once the cluster is closed: Dask's nanny writes the
    workers' pre-spawn variables (``MALLOC_ARENA_MAX``, ...) into it before each spawn, and they
    would reach every process this one starts later."""
    before = dict(os.environ)
    try:
        yield
    finally:
        for k in set(os.environ) - set(before):
            del os.environ[k]
        for k, v in before.items():
            if os.environ.get(k) != v:
                os.environ[k] = v


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's own log lines (a worker restarted, a connection closed while shutting down) are for
    the cluster's operator, not the command's output: only errors pass while the cluster runs."""
    loggers = [logging.getLogger(n) for n in ("distributed", "tornado")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels, strict=True):
            lg.setLevel(lv)


def _warm(client: Any, warmup: Callable[[], None] | None) -> None:
    if warmup is None:
        return
    from sfdia.fleet._dask import WarmupPlugin

    client.register_plugin(WarmupPlugin(warmup), name="sfdia-warmup")


__all__ = ["NOTHING", "SCHEDULER_ENV", "WORKER_ENV", "DaskExecutor", "Executor", "InProcess", "Outcome",
           "Threads", "executor", "resolve_scheduler"]
