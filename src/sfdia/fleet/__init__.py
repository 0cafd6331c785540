"""Fleet scale: one execution layer for work that outgrows one process (``docs/fleet.md``).

:func:`executor` gives the same small API in three places:

* in this process (no ``--workers``, no scheduler): the default, and Dask is not even imported;
* a local cluster of ``workers`` worker *processes* on this machine (``--workers N``, N > 1);
* a running Dask cluster by its scheduler's address (``--scheduler tcp://HOST:8786`` or the
  environment variable ``DASK_SCHEDULER_ADDRESS``).

.. code-block:: python

    from sfdia.fleet import executor

    with executor(workers=2) as ex:
        for out in ex.map_unordered(fn, items):
            if out.ok:
                use(out.index, out.value)
            else:
                report(out.index, out.error)

A task that raises is returned as a failed :class:`Outcome` (never raised into the caller); a
task whose worker died is run again on another worker (up to ``retries`` deaths) and reported
once. :mod:`sfdia.evaluation.fleet_validate` puts ``sfdia validate`` on it.
"""

from __future__ import annotations

from sfdia.fleet.executor import (
    SCHEDULER_ENV,
    Executor,
    InProcess,
    Outcome,
    Threads,
    executor,
    resolve_scheduler,
)

__all__ = ["SCHEDULER_ENV", "Executor", "InProcess", "Outcome", "Threads", "executor", "resolve_scheduler"]
