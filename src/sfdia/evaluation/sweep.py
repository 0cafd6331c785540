"""Sensitivity sweeps: a grid of one-fault cases on one scenario's data (``docs/evaluation.md``).

A scenario with a ``[sweep]`` table (instead of ``[[fault]]`` tables) runs one case per sensor ×
mode × amplitude × sign × onset, each with the ordinary evaluation machinery
(:func:`~sfdia.evaluation.pipeline.evaluate`) and each scored in its own ``sfdia-evaluation/1``
result, plus one nominal case (no fault) for the false accommodations::

    [sweep]
    sensors = ["BP", "CT", "FP"]       # default: every monitored sensor
    modes = ["step", "ramp", "stuck"]  # any mode of sfdia.faults
    amplitudes_T_slow = [1.5, 2, 3]    # × each sensor's T_slow (model), or
    # amplitudes_pct_range = [10, 25]  # % of each sensor's validation range (model.ranges())
    signs = [1, -1]
    onsets = 6                         # evenly over [first_onset_s, last_onset_s], or
    # onsets_s = [200.0, 600.0]        # the onset times themselves
    first_onset_s = 200.0
    last_onset_s = 1400.0              # default: the data's end minus window_s
    window_s = 300.0                   # each case runs to onset + window_s (or the data's end)

The data are read (a recording) or simulated (an open-loop plant) once and shared by every case;
a closed-loop plant runs again per case, its fault-free run being the baseline. Batch replays run
on a thread pool (the compiled scheme releases the GIL); closed loops one after the other. Given
an execution layer on a cluster (``executor``, :mod:`sfdia.fleet`), every case is a task of it
instead, closed loops too, the data and the model sent to each worker once
(:class:`SweepContext`); the results are the same, case for case (``docs/fleet.md``).

:func:`summarize` turns the case results into the cell table (per sensor, mode, amplitude, sign:
detection share, delays, isolation, RMS %, false accommodations) and the minimum detectable fault
per sensor and mode; it reads only the results, so a sweep file can be summarised again (another
``max_delay_s``) without running anything.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import math
import os
import statistics
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sfdia.errors import ConfigError, DataError, ModelError, SfdiaError
from sfdia.evaluation.pipeline import evaluate, scenario_data
from sfdia.evaluation.sweep_spec import (
    NO_AMPLITUDE_MODES,
    SWEEP_KEYS,
    UNIT_KEYS,
    UNSIGNED_MODES,
    SweepSpec,
    sweep_error,
)
from sfdia.faults import Fault
from sfdia.io import remote
from sfdia.nets.accuracy import rms_pct

if TYPE_CHECKING:
    from sfdia.evaluation.pipeline import ScenarioData
    from sfdia.evaluation.scenario import Scenario
    from sfdia.fleet.executor import Executor
    from sfdia.scheme import Model, SchemeSettings

FORMAT = "sfdia-sweep/1"

#: Columns of the cell table (the CSV beside the sweep file).
CELL_FIELDS = (
    "sensor", "mode", "amplitude_T_slow", "amplitude_pct_range", "amplitude_units", "sign",
    "cases", "accommodated", "detected", "detection_share", "delay_median_s", "delay_max_s",
    "isolated_correctly", "isolated_correctly_share", "rms_pct_median", "false_accommodations",
    "rms_pct_nominal_median", "rms_ratio_median",
)
#: Default number of worker threads for batch replays (more rarely pays on a laptop).
MAX_WORKERS = 8


@dataclass(frozen=True)
class SweepCase:
    """One case of a sweep: one fault (None: the nominal case) and how far the run goes.

    ``amplitude`` is in the sweep's unit (None for a mode without amplitude); ``amplitude_units``
    the size of the fault in sensor units (for ``gain``: the offset it makes at the sensor's mean
    level); ``amplitude_T_slow`` and ``amplitude_pct_range`` the same size in both sweep units.
    ``until_s``: the run ends at the last sample at or before it (None: the data's end).
    """

    index: int | None
    sensor: str | None = None
    mode: str | None = None
    amplitude: float | None = None
    amplitude_T_slow: float | None = None
    amplitude_pct_range: float | None = None
    amplitude_units: float | None = None
    sign: int | None = None
    onset_s: float | None = None
    until_s: float | None = None
    fault: Fault | None = None

    @property
    def nominal(self) -> bool:
        """The nominal case: no sensor, no fault."""
        return self.sensor is None

    @property
    def label(self) -> str:
        if self.sensor is None:
            return "nominal"
        amp = "" if self.amplitude is None else f" {self.amplitude:g}"
        sign = "" if self.sign is None else (" +" if self.sign > 0 else " −")
        return f"{self.sensor} {self.mode}{amp}{sign} @ {self.onset_s:g} s"

    def to_dict(self) -> dict[str, Any]:
        """The ``sweep_case`` block of the case's result."""
        d = asdict(self)
        d.pop("fault")
        d["nominal"] = self.nominal
        return d


def _unit_sizes(model: Any, sensors: Sequence[str]) -> tuple[dict[str, float], dict[str, float]]:
    """(T_slow, range) per swept sensor, from the model."""
    if model.thresholds is None:
        raise ModelError("the model has no thresholds yet: run `sfdia tune` on it first")
    mon = list(model.monitored)
    t_slow = {s: float(model.thresholds.T_slow[mon.index(s)]) for s in sensors}
    ranges = model.ranges()
    return t_slow, {s: float(ranges[s]) for s in sensors}


def build_cases(spec: SweepSpec, model: Model, span: tuple[float, float],
                levels: Mapping[str, float] | None = None) -> list[SweepCase]:
    """Every case of ``spec`` on data spanning ``span`` (the nominal case not included), in
    sensor, mode, amplitude, sign, onset order. ``levels``: each sensor's mean absolute true
    value, which turns a ``gain`` amplitude into a relative gain (amplitude / level)."""
    sensors = spec.sensor_list(list(model.monitored))
    onsets = spec.onset_times(span)
    t_slow, rng = _unit_sizes(model, sensors)
    key = UNIT_KEYS[spec.unit]
    cases: list[SweepCase] = []
    for s in sensors:
        for mode in spec.modes:
            amps: Sequence[float | None] = (
                [None] if mode in NO_AMPLITUDE_MODES else spec.amplitudes)
            signs: Sequence[int | None] = [None] if mode in UNSIGNED_MODES else spec.signs
            for a in amps:
                if a is None:
                    h = at = ap = None
                elif spec.unit == "T_slow":
                    h = a * t_slow[s]
                    at, ap = a, 100.0 * h / rng[s]
                else:
                    h = a / 100.0 * rng[s]
                    at, ap = h / t_slow[s], a
                for sign in signs:
                    for t0 in onsets:
                        kw: dict[str, Any] = {}
                        if h is not None:
                            amp = h * (sign or 1)
                            if mode == "gain":
                                lvl = (levels or {}).get(s)
                                if not lvl or not math.isfinite(lvl):
                                    raise DataError(f"sweep: gain on {s}: the mean level of "
                                                    f"{s} in the data is {lvl!r}; a gain needs "
                                                    "a non-zero level")
                                amp = amp / lvl
                                if amp <= -1:
                                    raise sweep_error(spec.source, key, f"{a:g} on {s} is a gain of "
                                                f"{amp:+.3g} (an offset of {h:.4g} at the mean "
                                                f"level {lvl:.4g}): a gain must be > -1")
                            kw["amplitude"] = amp
                        if mode == "ramp":
                            kw["ramp_s"] = (a / spec.ramp_slope if spec.ramp_slope is not None
                                            and a is not None else spec.ramp_s)
                        if mode == "intermittent":
                            kw.update(pulse_s=spec.pulse_s, gap_s=spec.gap_s, pulses=spec.pulses)
                        if mode == "spike":
                            kw["period_s"] = spec.period_s
                        f = Fault(s, mode, float(t0), **kw)
                        cases.append(SweepCase(
                            len(cases), s, mode, a, at, ap, h, sign, float(t0),
                            min(t0 + spec.window_s, float(span[1])), f))
    return cases


# --- the summary --------------------------------------------------------------------------------
def _median(xs: Sequence[float]) -> float | None:
    return float(statistics.median(xs)) if xs else None


def _cell_key(c: Mapping[str, Any]) -> tuple:
    return (c["sensor"], c["mode"], c.get("amplitude"), c.get("sign"))


def _detected(fm: Mapping[str, Any], max_delay_s: float | None) -> bool:
    d = fm.get("accommodated_s")
    return d is not None and (max_delay_s is None or d <= max_delay_s)


def cell_table(results: Sequence[Mapping[str, Any]], *, max_delay_s: float | None = None
               ) -> list[dict[str, Any]]:
    """One row per sensor × mode × amplitude × sign from case results (each an
    ``sfdia-evaluation/1`` result with its ``sweep_case`` block; the nominal one is skipped).

    A case is *detected* when its fault was accommodated in its window, within ``max_delay_s``
    of the onset if given. ``detection_share`` = detected / cases; ``delay_median_s`` and
    ``delay_max_s`` over the accommodated cases; ``isolated_correctly_share`` = cases isolated
    correctly / cases; ``rms_pct_median`` the median RMS % while accommodated;
    ``rms_pct_nominal_median`` the median RMS % of the same estimate on the same samples of the
    nominal case (:func:`add_nominal_baseline`) and ``rms_ratio_median`` the median of the
    per-case ratios of the two (None without a nominal case); and ``false_accommodations`` the false accommodations starting at or after the onset (the
    wrong sensor isolated, or a false alarm after the window; before the onset a case is the
    nominal run and its false alarms are the nominal case's).
    """
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    order: list[tuple] = []
    for r in results:
        c = r["sweep_case"]
        if c.get("nominal"):
            continue
        k = _cell_key(c)
        if k not in groups:
            groups[k] = []
            order.append(k)
        groups[k].append(r)
    cells = []
    for k in order:
        rs = groups[k]
        c0 = rs[0]["sweep_case"]
        fms = [r["faults"][0] for r in rs]
        delays = [fm["accommodated_s"] for fm in fms if fm.get("accommodated_s") is not None]
        det = sum(_detected(fm, max_delay_s) for fm in fms)
        iso = sum(fm.get("isolated_correctly") is True for fm in fms)
        rms = [fm["rms_pct_accommodated"] for fm in fms
               if fm.get("rms_pct_accommodated") is not None]
        rms_nom = [fm["rms_pct_nominal_same_samples"] for fm in fms
                   if fm.get("rms_pct_nominal_same_samples") is not None]
        ratios = [fm["rms_pct_accommodated"] / fm["rms_pct_nominal_same_samples"] for fm in fms
                  if fm.get("rms_pct_accommodated") is not None
                  and fm.get("rms_pct_nominal_same_samples")]
        false_acc = sum(1 for r in rs for e in r.get("false_accommodations", [])
                        if e["start_s"] >= r["sweep_case"]["onset_s"])
        n = len(rs)
        cells.append({
            "sensor": c0["sensor"], "mode": c0["mode"], "amplitude": c0.get("amplitude"),
            "amplitude_T_slow": c0.get("amplitude_T_slow"),
            "amplitude_pct_range": c0.get("amplitude_pct_range"),
            "amplitude_units": c0.get("amplitude_units"), "sign": c0.get("sign"),
            "cases": n, "accommodated": len(delays), "detected": det,
            "detection_share": det / n, "delay_median_s": _median(delays),
            "delay_max_s": max(delays) if delays else None,
            "isolated_correctly": iso, "isolated_correctly_share": iso / n,
            "rms_pct_median": _median(rms), "false_accommodations": false_acc,
            "rms_pct_nominal_median": _median(rms_nom), "rms_ratio_median": _median(ratios),
        })
    return cells


def min_detectable(cells: Sequence[Mapping[str, Any]], *, max_delay_s: float | None = None
                   ) -> list[dict[str, Any]]:
    """Per sensor × mode, the minimum detectable fault from the cell table: the smallest swept
    amplitude from which on every case (every onset, every sign) was detected — at it *and at
    every larger swept amplitude*, so a miss at a larger amplitude is never hidden.

    ``amplitude`` (in the sweep's unit), ``amplitude_T_slow``, ``amplitude_pct_range`` and
    ``amplitude_units``: None when no swept amplitude qualifies, or the mode has none (stuck,
    dropout). ``all_detected``: a qualifying amplitude exists (no-amplitude modes: every case
    was detected). ``cases`` / ``detected``: the cases behind the verdict — those at and above the
    minimum detectable amplitude; when none qualifies, those at the largest swept amplitude
    (``largest_swept``); for a mode without amplitude, all of them. ``max_delay_s`` is recorded
    (the cells were counted with it).
    """
    groups: dict[tuple[str, str], dict[Any, list[Mapping[str, Any]]]] = {}
    for c in cells:
        groups.setdefault((c["sensor"], c["mode"]), {}).setdefault(c.get("amplitude"), []).append(c)
    out = []
    for (s, mode), by_amp in groups.items():
        full = {a: all(c["detected"] == c["cases"] for c in cs) for a, cs in by_amp.items()}
        entry: dict[str, Any] = {"sensor": s, "mode": mode, "amplitude": None,
                                 "amplitude_T_slow": None, "amplitude_pct_range": None,
                                 "amplitude_units": None}
        amps = sorted(a for a in by_amp if a is not None)
        if not amps:
            entry["all_detected"] = all(full.values())
            behind = [c for cs in by_amp.values() for c in cs]
        else:
            best = None
            for a in reversed(amps):
                if not full[a]:
                    break
                best = a
            entry["all_detected"] = best is not None
            if best is not None:
                c = by_amp[best][0]
                entry.update(amplitude=best, amplitude_T_slow=c.get("amplitude_T_slow"),
                             amplitude_pct_range=c.get("amplitude_pct_range"),
                             amplitude_units=c.get("amplitude_units"))
                behind = [c for a in amps if a >= best for c in by_amp[a]]
            else:
                behind = list(by_amp[amps[-1]])
            entry["largest_swept"] = amps[-1]
        entry["cases"] = sum(c["cases"] for c in behind)
        entry["detected"] = sum(c["detected"] for c in behind)
        entry["max_delay_s"] = max_delay_s
        out.append(entry)
    return out


def sweep_isolation_matrix(results: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, int]]:
    """The case results' isolation matrices summed: faulted sensor → monitored sensor → number
    of cases that saw it accommodated in the fault's window."""
    out: dict[str, dict[str, int]] = {}
    for r in results:
        for fs, row in (r.get("isolation_matrix") or {}).items():
            acc = out.setdefault(fs, {})
            for s, v in row.items():
                acc[s] = acc.get(s, 0) + int(v)
    return out


def accommodated_mask(t: np.ndarray, fm: Mapping[str, Any]) -> np.ndarray | None:
    """The samples of a fault result where its sensor was accommodated in the fault's window,
    rebuilt from the result's ``window_s`` and ``episodes``, as
    :func:`~sfdia.evaluation.metrics.fault_metrics` counts them. None when an episode was
    already open at the onset (``pre_accommodated``: its end is not in the result)."""
    if fm.get("pre_accommodated"):
        return None
    t = np.asarray(t, dtype=np.float64)
    w0, w1 = fm["window_s"]
    sel = np.zeros(t.shape, dtype=bool)
    for e in fm.get("episodes", []):
        a, b = e["start_s"], e["end_s"]
        # an episode's end is the first sample no longer accommodated (None: open at the end)
        sel |= (t >= a) & (t < (math.inf if b is None else b))
    return sel & (t >= w0 - 1e-9) & (t <= w1 + 1e-9)


def add_nominal_baseline(results: Sequence[dict[str, Any]], t: np.ndarray, A: np.ndarray,
                         truth: np.ndarray, names: Sequence[str], monitored: Sequence[str]
                         ) -> None:
    """Give each fault case the RMS % (seed eq. 26) that the scheme's replacement (the
    approximation bank's estimate A) has *without the fault*, on the very samples where the case
    was accommodated: ``rms_pct_nominal_same_samples`` in the case's fault result, with the same
    normaliser as its ``rms_pct_accommodated`` (the range of the true signal over the case's run).

    Their ratio is how much the failure itself spoils the replacement (1: not at all), which an
    RMS % taken against the validation data's range or another cycle cannot tell apart from the
    estimator's plain error on this cycle. ``t``, ``A`` (n, len(monitored)) and ``truth``
    (n, len(names)): the nominal case's trace and true values.
    """
    t = np.asarray(t, dtype=np.float64)
    for r in results:
        for fm in r.get("faults", []):
            if fm.get("rms_pct_accommodated") is None or fm["sensor"] not in monitored:
                continue
            until = r.get("sweep_case", {}).get("until_s")
            n = len(t) if until is None else int(np.searchsorted(t, until + 1e-9, side="right"))
            sel = accommodated_mask(t[:n], fm)
            y = truth[:n, list(names).index(fm["sensor"])]
            fin = y[np.isfinite(y)]
            if sel is None or not sel.any() or not fin.size:
                continue
            a = A[:n, list(monitored).index(fm["sensor"])]
            fm["rms_pct_nominal_same_samples"] = rms_pct(y[sel], a[sel],
                                                         span=float(fin.max() - fin.min()))


def nominal_summary(result: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The false-alarm figures of the nominal case (None: no nominal case)."""
    if result is None:
        return None
    return {"false_accommodations": len(result.get("false_accommodations", [])),
            "false_accommodations_per_hour": result.get("false_accommodations_per_hour"),
            "false_learning_stops": result.get("false_learning_stops"),
            "nominal_hours": result.get("nominal_hours")}


def summarize(results: Sequence[Mapping[str, Any]], *, max_delay_s: float | None = None
              ) -> dict[str, Any]:
    """The summary of a sweep from its case results (the nominal case's among them or not):
    ``cells``, ``min_detectable``, ``isolation_matrix`` (summed over the fault cases, with
    ``faults_per_sensor``) and ``nominal``."""
    faulted = [r for r in results if not r["sweep_case"].get("nominal")]
    nominal = next((r for r in results if r["sweep_case"].get("nominal")), None)
    cells = cell_table(faulted, max_delay_s=max_delay_s)
    per_sensor: dict[str, int] = {}
    for r in faulted:
        s = r["sweep_case"]["sensor"]
        per_sensor[s] = per_sensor.get(s, 0) + 1
    return {"max_delay_s": max_delay_s, "cells": cells,
            "min_detectable": min_detectable(cells, max_delay_s=max_delay_s),
            "isolation_matrix": sweep_isolation_matrix(faulted),
            "faults_per_sensor": per_sensor, "nominal": nominal_summary(nominal)}


# --- running ------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What a sweep produced: the cases, their results (``sfdia-evaluation/1``, each with its
    ``sweep_case`` block; aligned with ``cases``), the nominal case's result, the summary
    (:func:`summarize`) and the sweep document (:meth:`document`)."""

    spec: SweepSpec
    scenario: Scenario
    cases: list[SweepCase]
    results: list[dict[str, Any]]
    nominal: dict[str, Any] | None
    summary: dict[str, Any]
    info: dict[str, Any]

    @property
    def cells(self) -> list[dict[str, Any]]:
        return self.summary["cells"]

    @property
    def min_detectable(self) -> list[dict[str, Any]]:
        return self.summary["min_detectable"]

    def document(self) -> dict[str, Any]:
        """The ``sfdia-sweep/1`` document: summary first, then every case's full result."""
        from sfdia.provenance import jsonable

        doc: dict[str, Any] = {"format": FORMAT}
        doc.update(self.info["head"])
        doc["sweep"] = self.spec.to_dict()
        doc.update(self.summary)
        doc["cases"] = self.results
        doc["nominal_case"] = self.nominal
        doc["timing"] = self.info["timing"]
        doc["provenance"] = self.info["provenance"]
        return jsonable(doc)


def _sweep_of(scenario: Any) -> SweepSpec:
    spec = getattr(scenario, "sweep", None)
    if spec is None:
        raise ConfigError(f"{getattr(scenario, 'source', '<scenario>')}: no [sweep] table: give "
                          "the scenario a [sweep] table, or a SweepSpec as spec")
    return spec


def default_workers(closed_loop: bool) -> int:
    """Threads for the cases: one for closed loops (the sample loop holds the GIL), else up to
    the machine's cores (the compiled batch replay releases it)."""
    if closed_loop:
        return 1
    return max(1, min(MAX_WORKERS, os.cpu_count() or 1))


@dataclass(frozen=True)
class SweepContext:
    """What every case of a sweep shares: the model, the scenario without faults, its data
    (read or simulated once), the settings overriding the model's and the model's path (for
    the results' provenance). Sent once to each worker of a cluster."""

    model: Model
    base: Scenario
    data: ScenarioData
    settings: SchemeSettings | None
    model_path: str | Path | None


def warm_up(model: Model) -> None:
    """A worker's warm-up as it joins a cluster: a few samples through a scheme of ``model``,
    which loads the compiled kernels from numba's cache before the first case needs them."""
    from sfdia.scheme import Scheme

    cfg = model.config
    mid = np.array([(s.lo + s.hi) / 2 if np.isfinite(s.lo + s.hi) else 0.0 for s in cfg])
    n = 20
    Scheme(model, rate_hz=model.rate_hz).run(np.tile(mid, (n, 1)), np.arange(n) / model.rate_hz)


def run_case_in(ctx: SweepContext, case: SweepCase) -> dict[str, Any]:
    """One case's ``sfdia-evaluation/1`` result, with its ``sweep_case`` block (a task of the
    execution layer on a cluster; the thread pool's work in this process)."""
    scn = replace(ctx.base, faults=(case.fault,) if case.fault is not None else ())
    ev = evaluate(ctx.model, scn, model_path=ctx.model_path, settings=ctx.settings,
                  data=ctx.data, until_s=case.until_s)
    res = ev.result
    res["sweep_case"] = case.to_dict()
    if case.nominal:
        # what every case's nominal baseline needs from this run (add_nominal_baseline), so the
        # command does not run the nominal case (the longest: the whole data) again
        res[NOMINAL_BASELINE] = (np.asarray(ev.trace.t), np.asarray(ev.trace.A),
                                 np.asarray(ev.truth))
    return res


#: the key of the nominal case's (t, A, truth) in its result as it comes back from a task;
#: taken out before the result is used
NOMINAL_BASELINE = "_nominal_baseline"


#: a task on a cluster is a chunk of cases: about this many chunks per worker (load balance,
#: a lost worker's share re-run) and at most ``CHUNK_MAX`` cases in one (a case of a batch replay
#: is ~10 ms, of the order of the cluster's own cost per task)
CHUNKS_PER_WORKER = 8
CHUNK_MAX = 64


def run_cases_in(ctx: SweepContext, cases: Sequence[SweepCase]) -> list[dict[str, Any]]:
    """A chunk of cases, one after the other (:func:`run_case_in`): one task on a cluster."""
    return [run_case_in(ctx, c) for c in cases]


def chunk_size(cases: int, workers: int) -> int:
    """Cases per task for ``cases`` cases on ``workers`` workers (:data:`CHUNKS_PER_WORKER`)."""
    return max(1, min(CHUNK_MAX, math.ceil(cases / (max(1, workers) * CHUNKS_PER_WORKER))))


def _run_on(executor: Executor, ctx: SweepContext, cases: list[SweepCase], nominal: bool,
            tick: Callable[[str], None]) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """Every case (the nominal one first) on ``executor``, in chunks (:func:`chunk_size`);
    (nominal, results in case order; the nominal one still holding its baseline arrays,
    :data:`NOMINAL_BASELINE`). The first case that fails stops the sweep with its error (the
    rest cancelled)."""
    items = ([SweepCase(None)] if nominal else []) + list(cases)
    size = chunk_size(len(items), executor.workers)
    chunks = [items[i:i + size] for i in range(0, len(items), size)]
    out: list[dict[str, Any] | None] = [None] * len(items)
    for o in executor.map_unordered(run_cases_in, chunks, shared=ctx):
        if not o.ok:
            if o.exception is not None:  # as in this process: the case's own exception
                raise o.exception
            # a task lost on the cluster (its workers kept dying) or an exception that could
            # not be brought back
            raise SfdiaError(f"sweep cases {o.item[0].label} … {o.item[-1].label}: {o.error}")
        for k, (case, res) in enumerate(zip(o.item, o.value, strict=True)):
            out[o.index * size + k] = res
            tick(case.label)
    got = [r for r in out if r is not None]
    assert len(got) == len(items)  # every case exactly once (map_unordered reports each once)
    return (got[0] if nominal else None), (got[1:] if nominal else got)


def _mode(closed: bool, executor: Executor | None) -> str:
    what = ("closed loop (streaming)" if closed else "batch replay of the data read once")
    if executor is None:
        return what + (", one case at a time" if closed else "")
    return f"{what}, on {executor.workers} Dask worker(s) ({executor.kind})"


@dataclass
class SweepPlan:
    """A sweep ready to run (:func:`plan_sweep`): its spec, the scenario, the shared context
    (:class:`SweepContext`: model, data read or simulated once), its cases (the nominal one not
    included), the delay bound and whether it is a closed loop. :func:`finish_sweep` turns the
    case results into the :class:`SweepResult`."""

    spec: SweepSpec
    scenario: Scenario
    ctx: SweepContext
    cases: list[SweepCase]
    bound: float | None
    closed: bool
    t_start: float

    @property
    def items(self) -> list[SweepCase]:
        """Every case to run, the nominal case (``SweepCase(None)``) first when the spec has it."""
        return ([SweepCase(None)] if self.spec.nominal else []) + list(self.cases)

    @property
    def total(self) -> int:
        return len(self.cases) + int(self.spec.nominal)

    def nominal_evaluation(self) -> Any:
        """The nominal case's run (its trace gives every case the replacement's nominal error,
        :func:`add_nominal_baseline`)."""
        c = self.ctx
        return evaluate(c.model, c.base, model_path=c.model_path, settings=c.settings,
                        data=c.data, until_s=None)


def plan_sweep(model: Model, scenario: Scenario, *, spec: SweepSpec | None = None,
               settings: SchemeSettings | None = None, model_path: str | Path | None = None,
               max_delay_s: float | None = None) -> SweepPlan:
    """Check a sweep, read (or simulate) its data once and build its cases, before any case
    runs (the arguments as :func:`run_sweep`)."""
    spec = spec or _sweep_of(scenario)
    source = getattr(scenario, "source", spec.source)
    if scenario.faults:
        raise ConfigError(f"{source}: sweep: a sweep makes its own faults; remove the [[fault]] "
                          "tables (or the [sweep] table)")
    if max_delay_s is not None and not (math.isfinite(max_delay_s) and max_delay_s > 0):
        raise ConfigError(f"max_delay_s: must be a number of seconds > 0, got {max_delay_s!r}")
    bound = max_delay_s if max_delay_s is not None else spec.max_delay_s
    spec.sensor_list(list(model.monitored))
    _unit_sizes(model, [])  # thresholds present
    t_start = time.perf_counter()
    closed = scenario.file is None and scenario.closed_loop
    data = scenario_data(model, scenario)
    names = model.config.names
    levels = {}
    for s in spec.sensor_list(list(model.monitored)):
        y = data.truth[:, names.index(s)]
        y = y[np.isfinite(y)]
        levels[s] = float(np.mean(np.abs(y))) if y.size else math.nan
    cases = build_cases(spec, model, data.span, levels)
    base = replace(scenario, sweep=None, faults=())
    ctx = SweepContext(model, base, data, settings, model_path)
    return SweepPlan(spec, scenario, ctx, cases, bound, closed, t_start)


def finish_sweep(plan: SweepPlan, nominal: dict[str, Any] | None, results: list[dict[str, Any]],
                 *, workers: int, mode: str, nominal_ev: Any = None) -> SweepResult:
    """The :class:`SweepResult` of a planned sweep from its case results (in case order) and
    the nominal case's result. ``nominal_ev``: the nominal case's evaluation when it ran here
    (else it runs again here for its trace: the nominal baseline of every case)."""
    from sfdia.provenance import versions

    model, scenario, spec, data = plan.ctx.model, plan.scenario, plan.spec, plan.ctx.data
    names = model.config.names
    if nominal is not None:
        base = nominal.pop(NOMINAL_BASELINE, None)  # brought back by its task
        if nominal_ev is not None:
            base = (nominal_ev.trace.t, np.asarray(nominal_ev.trace.A), nominal_ev.truth)
        elif base is None:
            ev = plan.nominal_evaluation()
            base = (ev.trace.t, np.asarray(ev.trace.A), ev.truth)
        add_nominal_baseline(results, *base, names, list(model.monitored))
    wall = time.perf_counter() - plan.t_start
    summary = summarize(results + ([nominal] if nominal is not None else []),
                        max_delay_s=plan.bound)
    first = nominal if nominal is not None else results[0]
    mon = list(model.monitored)
    t_slow, rng = _unit_sizes(model, mon)
    units = {s.name: s.unit for s in model.config.sensors}
    model_path = plan.ctx.model_path
    info = {
        "head": {
            "name": getattr(scenario, "name", ""),
            "description": getattr(scenario, "description", ""),
            "data": {**scenario.to_dict()["data"], "samples": len(data.t),
                     "duration_s": round(float(len(data.t) * np.median(np.diff(data.t))), 6)
                     if len(data.t) > 1 else 0.0},
            "unit": spec.unit,
            "onsets_s": spec.onset_times(data.span),
            "sensors": list(names), "monitored": mon,
            "units": {s: units.get(s, "") for s in mon},
            "T_slow": t_slow, "ranges": rng,
            "accommodation": bool(getattr(scenario, "accommodation", True)),
        },
        "timing": {"wall_s": wall, "cases": plan.total, "workers": workers, "mode": mode},
        "provenance": {
            "versions": versions(),
            "configuration": first["provenance"]["configuration"],
            "seed": getattr(scenario, "seed", None),
            "scenario": scenario.to_dict() if hasattr(scenario, "to_dict") else None,
            "model": str(model_path) if model_path is not None else None,
        },
    }
    return SweepResult(spec, scenario, plan.cases, results, nominal, summary, info)


def run_sweep(
    model: Model,
    scenario: Scenario,
    *,
    spec: SweepSpec | None = None,
    settings: SchemeSettings | None = None,
    model_path: str | Path | None = None,
    max_delay_s: float | None = None,
    workers: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    executor: Executor | None = None,
) -> SweepResult:
    """Run every case of a sweep on ``scenario``'s data and summarise them.

    ``scenario``: a :class:`~sfdia.evaluation.scenario.Scenario` (its ``[data]`` and
    ``[scheme]``; its ``sweep`` unless ``spec`` is given; it must have no faults of its own).
    ``settings``: scheme settings overriding the model's (as :func:`evaluate`); ``max_delay_s``
    overrides the spec's delay bound; ``workers``: threads for batch replays (None: see
    :func:`default_workers`; a closed loop always runs one case at a time); ``progress(done,
    total, label)`` is called after each case. Every check (sensors, amplitudes, onsets against
    the data) is made before the first case runs.

    ``executor``: an execution layer of :mod:`sfdia.fleet` (``sfdia.fleet.executor(...)``);
    on a cluster (local or by address) every case, closed loops included, is a task of it,
    the data read or simulated once here and sent to each worker once (with the model); the
    results are those of the run in this process, case for case. An in-process executor (or
    None) runs the cases on threads as above. A case that fails stops the sweep with its
    error, as in this process.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError(f"workers: expected a number of threads >= 1, got {workers!r}")
    on_cluster = executor is not None and executor.kind != "in-process"
    if on_cluster and workers is not None:
        raise ConfigError("workers: threads of this process; with an executor the cases run on "
                          "its workers instead: give one of them")
    plan = plan_sweep(model, scenario, spec=spec, settings=settings, model_path=model_path,
                      max_delay_s=max_delay_s)
    cases, closed, ctx = plan.cases, plan.closed, plan.ctx
    n_workers = 1 if closed else (workers or default_workers(closed))
    total = plan.total
    lock = threading.Lock()
    done = [0]

    def tick(label: str) -> None:
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0], total, label)

    if progress is not None:
        progress(0, total, "")
    results: list[dict[str, Any]]
    nominal: dict[str, Any] | None
    nominal_ev = None
    if on_cluster:
        assert executor is not None
        nominal, results = _run_on(executor, ctx, cases, plan.spec.nominal, tick)
        n_workers = executor.workers
    else:
        nominal, nominal_ev, results = _run_here(plan, n_workers, tick)
    return finish_sweep(plan, nominal, results, workers=n_workers,
                        mode=_mode(closed, executor if on_cluster else None),
                        nominal_ev=nominal_ev)


def _run_here(plan: SweepPlan, n_workers: int, tick: Callable[[str], None]
              ) -> tuple[dict[str, Any] | None, Any, list[dict[str, Any]]]:
    """The sweep's cases in this process, on ``n_workers`` threads: the nominal case first and
    alone (it also loads the compiled kernels before any thread), then the others; returns the
    nominal result and evaluation (None without one) and the cases' results in their order.
    ``tick(label)`` after each case."""
    ctx, cases = plan.ctx, plan.cases

    def run_case(case: SweepCase) -> dict[str, Any]:
        res = run_case_in(ctx, case)
        tick(case.label)
        return res

    nominal, nominal_ev = None, None
    if plan.spec.nominal:
        nominal_ev = plan.nominal_evaluation()
        nominal = nominal_ev.result
        nominal["sweep_case"] = SweepCase(None).to_dict()
        tick(SweepCase(None).label)
    if n_workers <= 1 or len(cases) <= 1:
        return nominal, nominal_ev, [run_case(c) for c in cases]
    with cf.ThreadPoolExecutor(max_workers=n_workers) as pool:
        futs = [pool.submit(run_case, c) for c in cases]
        try:
            return nominal, nominal_ev, [f.result() for f in futs]
        except BaseException:
            for f in futs:
                f.cancel()
            raise


# --- files --------------------------------------------------------------------------------------
def csv_path(json_path: str | Path) -> Path | str:
    """Where the cell table goes beside the sweep file: ``OUT.json`` → ``OUT.csv`` (a URL's
    too)."""
    if remote.is_url(json_path):
        url, suf = str(json_path), remote.suffix(json_path)
        return url[: len(url) - len(suf)] + ".csv" if suf.lower() != ".csv" \
            else url + ".cells.csv"
    p = Path(json_path)
    c = p.with_suffix(".csv")
    return c if c != p else p.with_name(p.name + ".cells.csv")


def cells_csv(cells: Sequence[Mapping[str, Any]]) -> str:
    """The cell table as CSV text (``CELL_FIELDS``; empty where a value does not apply)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CELL_FIELDS)
    for c in cells:
        row = []
        for k in CELL_FIELDS:
            v = c.get(k)
            row.append("" if v is None else (repr(v) if isinstance(v, float) else v))
        w.writerow(row)
    return buf.getvalue()


def write_sweep(path: str | Path, result: SweepResult | Mapping[str, Any], *,
                cases_dir: str | Path | None = None) -> dict[str, Any]:
    """Write the sweep document to ``path`` (JSON) and its cell table beside it (:func:`csv_path`),
    each atomically; with ``cases_dir``, each case's result also as its own
    ``sfdia-evaluation/1`` file (``case-0000.json``..., ``nominal.json``). Returns the paths
    written: ``{"json": ..., "csv": ..., "cases": [...]}``."""
    from sfdia.evaluation.results import dumps, write_result
    from sfdia.io.atomic import write_text_atomic

    doc = result.document() if isinstance(result, SweepResult) else dict(result)
    path = remote.location(path)
    written: dict[str, Any] = {"json": path, "csv": csv_path(path), "cases": []}
    if cases_dir is not None:
        d = remote.location(cases_dir)
        for r in doc.get("cases", []):
            written["cases"].append(write_result(
                remote.join(d, f"case-{r['sweep_case']['index']:04d}.json"), r))
        if doc.get("nominal_case") is not None:
            written["cases"].append(write_result(remote.join(d, "nominal.json"),
                                                 doc["nominal_case"]))
    try:
        write_text_atomic(written["csv"], cells_csv(doc["cells"]))
        write_text_atomic(path, dumps(doc))
    except OSError as exc:
        raise DataError(f"{path}: cannot write the sweep there ({exc.strerror or exc})") from None
    return written


def read_sweep(path: str | Path) -> dict[str, Any]:
    """Read a sweep document back (checks the format)."""
    from sfdia.evaluation.results import read_document

    return read_document(path, FORMAT, "sweep")


__all__ = [
    "CELL_FIELDS", "FORMAT", "SWEEP_KEYS", "SweepCase", "SweepContext", "SweepPlan", "SweepResult",
    "SweepSpec", "build_cases", "cell_table", "cells_csv", "chunk_size", "csv_path",
    "default_workers", "finish_sweep", "min_detectable", "plan_sweep", "read_sweep", "run_case_in",
    "run_cases_in", "run_sweep", "summarize", "warm_up", "write_sweep",
]
