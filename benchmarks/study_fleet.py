"""The benchmark studies on the execution layer of :mod:`sfdia.fleet` (``docs/fleet.md``): one
owner of their ``--workers N`` / ``--scheduler ADDRESS`` options, of opening the layer and of
running a study's independent units (variants, folds, set-ups, ...) as its tasks.

* :func:`add_options` adds the two options to a study's parser (help naming what runs there).
* :func:`layer` opens the execution layer of those options (in process without either), puts
  ``benchmarks/`` on the workers' module path (the studies import each other by name) and says
  where the work runs.
* :func:`run_tasks` runs ``fn(shared, item)`` for every item and returns the values in the items'
  order: in process a plain loop (exactly the study's own loop, errors raised as they always
  were); on a cluster one task per item, each with the BLAS threads of this process (LAPACK's
  results differ in their last bits with the number of BLAS threads: this keeps a task's numbers
  those of the same unit in process, bit for bit), the first failure raised here.

A study whose tasks are its own functions must run them from the module imported by its name,
not from ``__main__`` (the workers import them by reference)::

    if __name__ == "__main__":
        import real_data_study  # the tasks travel by this name, not as __main__'s

        raise SystemExit(real_data_study.main())
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import site
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from sfdia.fleet.executor import NOTHING  # run_tasks(..., shared=NOTHING): fn(item) only

BENCH = Path(__file__).resolve().parent


def add_options(ap: argparse.ArgumentParser, what: str) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` on ``ap``; ``what`` names the units that run
    as tasks (e.g. ``"the folds"``)."""
    ap.add_argument("--workers", type=int, default=None, metavar="N",
                    help=f"run {what} on a local Dask cluster of N worker processes "
                         "(docs/fleet.md); the results are those of the run in this process")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help=f"run {what} on a running Dask cluster (tcp://HOST:8786; default "
                         "$DASK_SCHEDULER_ADDRESS when set and --workers is not given)")


def on_cluster(ex: Any) -> bool:
    """Whether ``ex`` (an executor of :mod:`sfdia.fleet`, or None) runs its tasks elsewhere."""
    return ex is not None and ex.kind != "in-process"


def execution(ex: Any) -> dict[str, Any]:
    """Where a run ran (``kind``, ``workers``): a study document's ``provenance.execution``."""
    return {"kind": ex.kind, "workers": ex.workers}


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@contextlib.contextmanager
def layer(args: argparse.Namespace, what: str, *, warmup: Callable[[], None] | None = None,
          log: Callable[[str], None] = _stderr) -> Iterator[Any]:
    """The execution layer of ``args.workers`` / ``args.scheduler`` (a context manager; in
    process without either). On a cluster ``benchmarks/`` goes on the workers' module path (a
    remote cluster needs this folder at the same path: a shared file system) and one line says
    where ``what`` runs. A scheduler that does not answer, a bad ``--workers``: one
    :class:`~sfdia.errors.ConfigError`."""
    from sfdia.fleet import executor

    with executor(workers=args.workers, scheduler=args.scheduler, warmup=warmup) as ex:
        if on_cluster(ex):
            client = getattr(ex, "client", None)
            if client is not None:
                client.run(site.addsitedir, str(BENCH))
            log(f"{what} on {ex.workers} Dask worker(s) ({ex.kind}, {ex.address})")
        yield ex


def _with_blas(fn: Callable[..., Any], threads: int | None, *args: Any) -> Any:
    """``fn(*args)`` with ``threads`` BLAS threads (those of the submitting process)."""
    from sfdia.training.fit import blas_limit

    with blas_limit(threads):
        return fn(*args)


def run_tasks(ex: Any, fn: Callable[..., Any], items: Iterable[Any], *, shared: Any = NOTHING,
              name: Callable[[Any], str] = str,
              done: Callable[[Any, Any], None] | None = None) -> list[Any]:
    """``fn(shared, item)`` (``fn(item)`` without ``shared``) for every item; the values in the
    items' order. In process (``ex`` None or in process): a plain loop. On a cluster: one task
    per item, ``shared`` sent to every worker once; a task that fails raises its exception here
    (a bug's traceback printed first), ``name(item)`` naming it where the exception cannot
    travel. ``done(item, value)`` as each item is done (progress), in the order they finish."""
    items = list(items)
    if not on_cluster(ex):
        out = []
        for it in items:
            out.append(fn(it) if shared is NOTHING else fn(shared, it))
            if done is not None:
                done(it, out[-1])
        return out
    from sfdia.training.fit import blas_threads

    task = functools.partial(_with_blas, fn, blas_threads())
    got: dict[int, Any] = {}
    for o in ex.map_unordered(task, items, shared=shared):
        if not o.ok:
            if o.kind == "crash" and o.detail:
                _stderr(o.detail.rstrip())
            if o.exception is not None:
                raise o.exception
            raise RuntimeError(f"{name(o.item)}: {o.error}")
        got[o.index] = o.value
        if done is not None:
            done(o.item, o.value)
    return [got[i] for i in range(len(items))]
