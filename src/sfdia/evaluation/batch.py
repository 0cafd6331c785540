"""Many scenarios in one run: ``sfdia evaluate --model DIR a.toml b.toml sweeps/ --out OUT``.

Every scenario is evaluated exactly as on its own (``sfdia evaluate --scenario``): a scenario
with ``[[fault]]`` tables gives its ``sfdia-evaluation/1`` result, one with a ``[sweep]`` table
its ``sfdia-sweep/1`` document. What is new is that their work shares one execution layer
(:mod:`sfdia.fleet`): a plain scenario is one task, a sweep's cases are tasks in chunks (its data
read or simulated once, here, and sent with the model to each worker once), all in one queue, so
two workers stay busy across the scenarios, not only within one sweep. The results are those of
the scenarios run one by one in this process, row for row (``docs/evaluation.md``, "Many
scenarios"; ``docs/fleet.md``).

A scenario that cannot be read, checked or run is reported as failed (one line naming the
problem) and the others go on; a sweep whose case fails is failed whole (a sweep with a hole in
its grid would summarise wrong). :func:`run_batch` calls ``on_done`` as each scenario completes,
so each result can be written as soon as it exists.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sfdia.errors import SfdiaError
from sfdia.evaluation.pipeline import evaluate
from sfdia.evaluation.sweep import (
    SweepContext,
    SweepPlan,
    SweepResult,
    _mode,
    chunk_size,
    finish_sweep,
    plan_sweep,
    run_cases_in,
)

if TYPE_CHECKING:
    from sfdia.evaluation.scenario import Scenario
    from sfdia.fleet.executor import Executor, Outcome
    from sfdia.scheme import Model, SchemeSettings

#: The ``--summary`` document of a run over many scenarios.
FORMAT = "sfdia-evaluate-batch/1"


@dataclass(frozen=True)
class BatchContext:
    """What the plain scenarios of a batch share (sent to each worker once): the model, the
    settings overriding the model's and the model's path (for the results' provenance)."""

    model: Model
    settings: SchemeSettings | None
    model_path: str | Path | None


@dataclass(frozen=True)
class ScenarioTask:
    """One plain scenario as a task: its index in the batch, the scenario and where its plots
    go (None: none)."""

    index: int
    scenario: Scenario
    plots_dir: str | None = None


def run_scenario_in(ctx: BatchContext, task: ScenarioTask) -> dict[str, Any]:
    """One plain scenario's ``sfdia-evaluation/1`` result (its plots written, if asked, where it
    ran: they need the run's trace, which stays there)."""
    m = ctx.model
    run = evaluate(m, task.scenario, model_path=ctx.model_path, settings=ctx.settings)
    if task.plots_dir is not None:
        from sfdia.evaluation.plots import write_plots

        write_plots(run.trace, task.plots_dir, true_values=run.truth,
                    faults=list(task.scenario.faults),
                    units={s.name: s.unit for s in m.config.sensors})
    return run.result


def run_batch_task(ctx: BatchContext | SweepContext, item: Any) -> Any:
    """A task of a batch: a plain scenario (:func:`run_scenario_in`) or a chunk of a sweep's
    cases (:func:`~sfdia.evaluation.sweep.run_cases_in`)."""
    if isinstance(ctx, SweepContext):
        return run_cases_in(ctx, item)
    return run_scenario_in(ctx, item)


@dataclass
class BatchEntry:
    """What became of one scenario of a batch.

    ``source``: the scenario file; ``kind``: ``"scenario"`` or ``"sweep"`` (None when it could
    not be read); ``status``: ``"ok"`` or ``"failed"`` with ``error`` (one line); ``result``:
    the ``sfdia-evaluation/1`` result or, for a sweep, the ``sfdia-sweep/1`` document (``sweep``
    the :class:`~sfdia.evaluation.sweep.SweepResult`); ``cases``: runs it made (1, or the sweep's
    cases with the nominal one); ``wall_s``: its result's ``timing.wall_s`` (a plain scenario:
    its run; a sweep: from reading its data to its document, waits in the queue included).
    """

    index: int
    source: str
    scenario: Scenario | None = None
    kind: str | None = None
    status: str = "ok"
    error: str | None = None
    result: dict[str, Any] | None = None
    sweep: SweepResult | None = None
    cases: int = 0
    wall_s: float | None = None
    exception: BaseException | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def name(self) -> str:
        return Path(self.source).stem


def _fail(entry: BatchEntry, exc: BaseException | str, *, crash: bool = False) -> None:
    entry.status = "failed"
    entry.error = ("internal error: " if crash else "") + str(exc)
    if isinstance(exc, BaseException):
        entry.exception = exc


def run_batch(
    model: Model,
    scenarios: Sequence[tuple[str, Scenario | BaseException]],
    *,
    executor: Executor,
    settings: SchemeSettings | None = None,
    model_path: str | Path | None = None,
    max_delay_s: float | None = None,
    plots_of: Callable[[int], str | Path | None] | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    on_done: Callable[[BatchEntry], None] | None = None,
) -> list[BatchEntry]:
    """Evaluate every scenario on ``executor`` (:mod:`sfdia.fleet`: in this process, on threads,
    or on a Dask cluster); return one :class:`BatchEntry` per scenario, in the given order.

    ``scenarios``: (source, scenario) pairs, the scenario already loaded or the exception its
    loading raised (reported as that scenario's failure). ``plots_of(i)``: where scenario
    ``i``'s plots go, for plain scenarios (None: none). ``max_delay_s``: the sweeps' delay bound
    (as ``sfdia evaluate --max-delay-s``). ``progress(done, total, failed)``: cases done of all
    scenarios, scenarios failed. ``on_done(entry)``: as each scenario completes (ok or failed).
    """
    entries = [BatchEntry(i, str(src)) for i, (src, _) in enumerate(scenarios)]
    done_entries: set[int] = set()

    def finish(e: BatchEntry) -> None:
        if e.index in done_entries:
            return
        done_entries.add(e.index)
        if on_done is not None:
            on_done(e)

    plans = _plan_all(model, scenarios, entries, settings=settings, model_path=model_path,
                      max_delay_s=max_delay_s)
    for e in entries:
        if not e.ok:
            finish(e)
    queue = _TaskQueue.of(entries, plans, BatchContext(model, settings, model_path), plots_of,
                          max(1, executor.workers))
    total = sum(e.cases for e in entries if e.ok)
    tasks_left = {e.index: 0 for e in entries}
    for i in queue.owner:
        tasks_left[i] += 1
    collected: dict[int, list[dict[str, Any] | None]] = {
        i: [None] * plans[i].total for i in plans if entries[i].ok}
    done = 0

    def n_failed() -> int:
        return sum(1 for e in entries if not e.ok)

    if progress is not None:
        progress(0, total, n_failed())
    for o in executor.map_unordered(run_batch_task, queue.items, contexts=queue.contexts):
        e = entries[queue.owner[o.index]]
        tasks_left[e.index] -= 1
        done += 1 if e.kind == "scenario" else len(o.item[1])
        if e.ok:
            _take_outcome(e, o, queue.offset[o.index], collected)
        if e.ok and tasks_left[e.index] == 0 and e.kind == "sweep":
            _finish_sweep(e, plans[e.index], collected.pop(e.index), executor)
        if tasks_left[e.index] == 0:
            finish(e)
        if progress is not None:
            progress(done, total, n_failed())
    for e in entries:  # a scenario without tasks (none here) or failed before running
        finish(e)
    return entries


def _plan_all(model: Model, scenarios: Sequence[tuple[str, Scenario | BaseException]],
              entries: list[BatchEntry], *, settings: SchemeSettings | None,
              model_path: str | Path | None, max_delay_s: float | None) -> dict[int, SweepPlan]:
    """Every sweep planned (checked, its data read or simulated once) before any case runs;
    each entry gets its scenario, kind and number of cases, or its failure."""
    plans: dict[int, SweepPlan] = {}
    for e, (_, scn) in zip(entries, scenarios, strict=True):
        if isinstance(scn, BaseException):
            _fail(e, scn, crash=not isinstance(scn, SfdiaError))
            continue
        e.scenario = scn
        e.kind = "sweep" if getattr(scn, "sweep", None) is not None else "scenario"
        if e.kind == "sweep":
            try:
                plans[e.index] = plan_sweep(model, scn, settings=settings,
                                            model_path=model_path, max_delay_s=max_delay_s)
            except SfdiaError as exc:
                _fail(e, exc)
            except Exception as exc:
                _fail(e, f"{type(exc).__name__}: {exc}", crash=True)
        else:
            e.cases = 1
    for e in entries:
        if e.index in plans:
            e.cases = plans[e.index].total
    return plans


@dataclass
class _TaskQueue:
    """One queue of tasks for the executor: plain scenarios (context 0) and chunks of every
    sweep (its context). Per task: ``items`` (context index, task), ``owner`` its scenario's
    index, ``offset`` its first case in its sweep (0: a plain scenario)."""

    contexts: list[Any]
    items: list[tuple[int, Any]] = field(default_factory=list)
    owner: list[int] = field(default_factory=list)
    offset: list[int] = field(default_factory=list)

    @classmethod
    def of(cls, entries: list[BatchEntry], plans: dict[int, SweepPlan], base: BatchContext,
           plots_of: Callable[[int], str | Path | None] | None, workers: int) -> _TaskQueue:
        """The tasks of the entries still ok; a sweep in chunks sized for ``workers``."""
        q = cls([base])
        for e in entries:
            if not e.ok:
                continue
            if e.kind == "scenario":
                pdir = plots_of(e.index) if plots_of is not None else None
                q.items.append((0, ScenarioTask(e.index, e.scenario,
                                                None if pdir is None else str(pdir))))
                q.owner.append(e.index)
                q.offset.append(0)
            else:
                plan = plans[e.index]
                q.contexts.append(plan.ctx)
                k = len(q.contexts) - 1
                its = plan.items
                size = chunk_size(len(its), workers)
                for j in range(0, len(its), size):
                    q.items.append((k, its[j:j + size]))
                    q.owner.append(e.index)
                    q.offset.append(j)
        return q


def _take_outcome(e: BatchEntry, o: Outcome, pos: int,
                  collected: dict[int, list[dict[str, Any] | None]]) -> None:
    """One task's outcome ``o`` into its entry ``e`` (still ok): its failure, a scenario's result,
    or a sweep chunk's case results from the sweep's case ``pos`` on."""
    if not o.ok:
        if o.kind == "crash":
            _fail(e, o.error or "", crash=True)
        else:
            _fail(e, o.exception if o.exception is not None else (o.error or ""))
            if o.exception is None and e.kind == "sweep":
                first, last = o.item[1][0], o.item[1][-1]
                e.error = f"sweep cases {first.label} … {last.label}: {o.error}"
    elif e.kind == "scenario":
        e.result = o.value
        e.wall_s = (o.value.get("timing") or {}).get("wall_s")
    else:
        for c, res in enumerate(o.value):
            collected[e.index][pos + c] = res


def _finish_sweep(e: BatchEntry, plan: SweepPlan, got: list[dict[str, Any] | None],
                  executor: Executor) -> None:
    """The sweep document of a sweep whose cases all came back (in case order)."""
    assert all(r is not None for r in got)  # every case exactly once
    res = [r for r in got if r is not None]
    nominal = res[0] if plan.spec.nominal else None
    results = res[1:] if plan.spec.nominal else res
    on_cluster = executor.kind != "in-process"
    try:
        sweep = finish_sweep(plan, nominal, results, workers=executor.workers,
                             mode=_mode(plan.closed, executor if on_cluster else None))
    except SfdiaError as exc:
        _fail(e, exc)
        return
    except Exception as exc:
        _fail(e, f"{type(exc).__name__}: {exc}", crash=True)
        return
    e.sweep = sweep
    e.result = sweep.document()
    e.wall_s = sweep.info["timing"]["wall_s"]


def entry_row(e: BatchEntry) -> dict[str, Any]:
    """One scenario's line of the batch summary: ``scenario`` (its file), ``name``, ``kind``,
    ``status``, ``error``, ``cases``; from its result ``faults`` (fault cases), ``accommodated``,
    ``detected`` (a sweep: within its ``max_delay_s``; a plain scenario: = accommodated),
    ``isolated_correctly``, ``false_accommodations`` (a sweep: its nominal case's; None without
    one) and ``wall_s``."""
    row: dict[str, Any] = {"scenario": e.source, "name": e.name, "kind": e.kind,
                           "status": e.status, "error": e.error, "cases": e.cases,
                           "faults": None, "accommodated": None, "detected": None,
                           "isolated_correctly": None, "false_accommodations": None,
                           "wall_s": e.wall_s}
    r = e.result
    if r is None:
        return row
    if e.kind == "sweep":
        cells = r.get("cells", [])
        nom = r.get("nominal")
        row.update(faults=len(r.get("cases", [])),
                   accommodated=sum(c["accommodated"] for c in cells),
                   detected=sum(c["detected"] for c in cells),
                   isolated_correctly=sum(c["isolated_correctly"] for c in cells),
                   false_accommodations=None if nom is None else nom["false_accommodations"])
    else:
        fms = r.get("faults", [])
        acc = sum(1 for fm in fms if fm.get("accommodated_s") is not None)
        row.update(faults=len(fms), accommodated=acc, detected=acc,
                   isolated_correctly=sum(1 for fm in fms if fm.get("isolated_correctly") is True),
                   false_accommodations=len(r.get("false_accommodations", [])))
    return row


def batch_document(entries: Sequence[BatchEntry], *, model_path: str | Path | None,
                   execution: dict[str, Any], outputs: Sequence[str | None]) -> dict[str, Any]:
    """The ``sfdia-evaluate-batch/1`` summary: one row per scenario (:func:`entry_row`, with
    ``output``: its result file, None when it failed), the counts, the execution layer and the
    versions."""
    from sfdia.provenance import jsonable, versions

    rows = [entry_row(e) | {"output": o} for e, o in zip(entries, outputs, strict=True)]
    return jsonable({
        "format": FORMAT, "scenarios": rows,
        "ok": sum(1 for e in entries if e.ok), "failed": sum(1 for e in entries if not e.ok),
        "cases": sum(e.cases for e in entries if e.ok),
        "model": None if model_path is None else str(model_path),
        "execution": execution, "versions": versions()})


__all__ = ["FORMAT", "BatchContext", "BatchEntry", "ScenarioTask", "batch_document", "entry_row",
           "run_batch", "run_batch_task", "run_scenario_in"]
