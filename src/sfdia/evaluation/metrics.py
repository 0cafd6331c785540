"""Metrics of a scheme run against the injected faults (``docs/evaluation.md``, a stable contract).

Per fault on sensor i with onset t₀ and fault window W = [t₀, fault end + 10 s] (to the run's end
for a fault that never clears):

* ``learning_stopped_s`` — first t in W with LE_i = 0 (fast residual above T_fast,i), minus t₀;
* ``accommodated_s`` — first t in W with AE_i = 1 (sensor replaced by A_i), minus t₀; None = missed;
  ``pre_accommodated`` (beyond the contract): the sensor was already accommodated at the onset
  (its ``accommodated_s`` of 0 is then no catch of this fault);
* ``episodes`` — runs of AE_i = 1 starting in W, absolute ``start_s``/``end_s`` (``end_s`` = the
  first sample handed back to the sensor, None if still accommodated at the end of the run); for a
  fault that clears (an intermittent pulse, or ``end_s``) each episode carries ``release_delay_s``
  = episode end − end of the fault (of its pulse);
* ``latched_s`` — first t in W with sensor i latched, minus t₀; None = never;
* ``learning_off_s`` (beyond the contract) — first t in W with online learning off, minus t₀;
* ``rms_pct_accommodated`` — seed eq. 26 over the accommodated samples in W, validated output V
  against the true fault-free value y, normalised by the range of y over the whole run;
* ``isolation`` (beyond the contract) — for every monitored sensor, the first t in W at which it is
  accommodated, minus t₀ (None: not accommodated in W; 0 for a sensor already accommodated at the
  onset), and ``isolated_correctly``: the faulted sensor was accommodated in W and no other sensor
  was, except inside a window of a fault of its own (None for a fault on a sensor that is not
  monitored: the scheme cannot isolate it).

The searches stop at the end of W: a reaction after the window is not a detection of this fault (it
is counted as a false accommodation instead). For the whole run:

* ``false_accommodations`` — episodes of a sensor starting outside every window of a fault *on that
  sensor* (a healthy sensor accommodated, including isolating the wrong sensor), each with
  ``during_fault_on``: the sensors with a fault whose window the episode overlaps;
* ``false_accommodation_events`` (beyond the contract) — the same episodes of one sensor merged
  when one starts less than :data:`EVENT_GAP_S` after the previous one ended: a sensor handed
  back and re-accommodated within seconds (a residual hovering at its threshold) is one event to
  the driver and one DTC, not many, so this is the count to compare fleets by;
* ``isolation_matrix`` — faulted sensor → monitored sensor → number of faults on the first that saw
  the second accommodated in their window;
* ``false_learning_stops`` — falling edges of the learning flag outside every fault window;
* ``nominal_hours`` — time outside every fault window, and false accommodations per such hour.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sfdia.errors import DataError
from sfdia.evaluation.trace import (
    SchemeTrace,
    monitored_index,
    sample_time,
    sensor_index,
    validate_trace,
)
from sfdia.faults import Fault
from sfdia.nets.accuracy import rms_pct


@dataclass(frozen=True)
class Episode:
    """One accommodation episode: ``start_s`` absolute, ``end_s`` None = still on at the end."""

    start_s: float
    end_s: float | None
    start_idx: int
    end_idx: int | None  # first sample after the episode

    def overlaps(self, a: float, b: float) -> bool:
        return self.start_s <= b and (self.end_s is None or self.end_s > a)


def episodes(t: np.ndarray, flag: np.ndarray) -> list[Episode]:
    """Runs of ``flag`` = True: start at the first flagged sample, end at the first unflagged one.

    The end is the time of the first sample handed back (None if still on at the last sample).
    """
    f = np.asarray(flag, dtype=bool).ravel()
    t = np.asarray(t, dtype=np.float64)
    if f.size == 0:
        return []
    d = np.diff(f.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)  # index of the first sample off, n if on at the end
    n = f.size
    return [
        Episode(_s(t[a]), None if b >= n else _s(t[b]), int(a), None if b >= n else int(b))
        for a, b in zip(starts, ends, strict=True)
    ]


#: Episodes of one sensor closer than this (end of one to start of the next) are one event.
EVENT_GAP_S = 30.0


def merge_events(false_acc: Sequence[Mapping[str, Any]], gap_s: float = EVENT_GAP_S) -> int:
    """Number of events in a list of false-accommodation episodes (``sensor``, ``start_s``,
    ``end_s``): episodes of one sensor merge when the next starts within ``gap_s`` of the end
    of the previous one (an episode still on, ``end_s`` None, swallows every later one)."""
    by: dict[str, list[tuple[float, float]]] = {}
    for e in false_acc:
        end = math.inf if e["end_s"] is None else float(e["end_s"])
        by.setdefault(str(e["sensor"]), []).append((float(e["start_s"]), end))
    n = 0
    for eps in by.values():
        last_end = -math.inf
        for a, b in sorted(eps):
            if a - last_end >= gap_s:
                n += 1
            last_end = max(last_end, b)
    return n


#: Decimals kept for times in seconds: a microsecond, far below any sample time, and no float dust
#: such as 1.4000000000000057 in result files.
_DECIMALS = 6


def _s(x: float) -> float:
    return round(float(x), _DECIMALS)


def _first(t: np.ndarray, cond: np.ndarray, a: float, b: float) -> float | None:
    """First t in [a, b] where ``cond`` holds, minus a."""
    idx = np.flatnonzero(cond & (t >= a) & (t <= b))
    return _s(t[idx[0]] - a) if idx.size else None


def _in_any(x: float, windows: Sequence[tuple[float, float]]) -> bool:
    return any(a <= x <= b for a, b in windows)


def _true_matrix(trace: SchemeTrace, true_values: np.ndarray | Mapping[str, np.ndarray] | None,
                 ) -> np.ndarray | None:
    if true_values is None:
        return None
    if isinstance(true_values, Mapping):
        out = np.full((len(trace.t), len(trace.names)), np.nan)
        for k, name in enumerate(trace.names):
            if name in true_values:
                out[:, k] = np.asarray(true_values[name], dtype=np.float64)
        return out
    y = np.asarray(true_values, dtype=np.float64)
    want = (len(trace.t), len(trace.names))
    if y.shape != want:
        raise DataError(f"true values have shape {y.shape}, expected {want}")
    return y


def _own_window_mask(t: np.ndarray, sensor: str, faults: Sequence[Fault], run_end: float
                     ) -> np.ndarray:
    """Samples inside a window of a fault on ``sensor``."""
    m = np.zeros(t.shape, dtype=bool)
    for f in faults:
        if f.sensor == sensor:
            a, b = f.window(run_end)
            m |= (t >= a) & (t <= b)
    return m


def isolation_metrics(trace: SchemeTrace, fault: Fault, faults: Sequence[Fault] | None = None
                      ) -> dict[str, Any]:
    """Which monitored sensors were accommodated during ``fault``'s window.

    Returns ``{"isolation": {sensor: first accommodation in the window minus the onset, or None},
    "isolated_correctly": bool | None}`` (every monitored sensor a key, in the trace's order).
    ``faults`` are all the faults of the run (default: this one alone): an accommodation of
    another sensor inside a window of a fault of its own does not make this fault's isolation
    wrong. ``isolated_correctly`` is None for a fault on a sensor that is not monitored.
    """
    t = np.asarray(trace.t, dtype=np.float64)
    run_end = float(t[-1])
    t0, t1 = fault.window(run_end)
    faults = list(faults) if faults is not None else [fault]
    AE = np.asarray(trace.AE, dtype=bool)
    win = (t >= t0) & (t <= t1)
    iso: dict[str, float | None] = {}
    wrong = False
    for j, s in enumerate(trace.monitored):
        iso[s] = _first(t, AE[:, j], t0, t1)
        if s != fault.sensor and iso[s] is not None:
            wrong |= bool(np.any(AE[:, j] & win & ~_own_window_mask(t, s, faults, run_end)))
    correct = None
    if fault.sensor in trace.monitored:
        correct = iso[fault.sensor] is not None and not wrong
    return {"isolation": iso, "isolated_correctly": correct}


def isolation_matrix(faults: Sequence[Fault], fault_results: Sequence[Mapping[str, Any]],
                     monitored: Sequence[str]) -> dict[str, dict[str, int]]:
    """Faulted sensor → monitored sensor → number of faults on the first whose ``isolation``
    saw the second accommodated (rows in the order the faulted sensors first appear)."""
    out: dict[str, dict[str, int]] = {}
    for f, r in zip(faults, fault_results, strict=True):
        row = out.setdefault(f.sensor, {s: 0 for s in monitored})
        for s, v in (r.get("isolation") or {}).items():
            if v is not None:
                row[s] = row.get(s, 0) + 1
    return out


def fault_metrics(
    trace: SchemeTrace,
    fault: Fault,
    true_values: np.ndarray | Mapping[str, np.ndarray] | None,
    *,
    ranges: Mapping[str, float] | None = None,
    faults: Sequence[Fault] | None = None,
) -> dict[str, Any]:
    """Every per-fault metric of evaluation.md for one fault, as a JSON-ready dict.

    ``true_values`` are the fault-free values, (n, m) in ``trace.names`` order (or a dict by
    sensor); ``ranges`` resolve an ``amplitude_pct_range``; ``faults`` are all the faults of the
    run, for the isolation (default: this one alone). A fault on a sensor that is not monitored has
    no LE/AE of its own: its scheme metrics are None.
    """
    t = np.asarray(trace.t, dtype=np.float64)
    run_end = float(t[-1])
    amplitude = fault.resolved(ranges).amplitude
    t0, t1 = fault.window(run_end)
    out = _fault_description(fault, amplitude)
    out["window_s"] = [_s(t0), _s(t1)]
    out["monitored"] = fault.sensor in trace.monitored
    # Global learning flag: defined for faults on trusted sensors too (they disturb every residual).
    out["learning_off_s"] = _first(t, ~np.asarray(trace.learning, dtype=bool), t0, t1)
    if not out["monitored"]:
        out.update(learning_stopped_s=None, accommodated_s=None, latched_s=None, episodes=[],
                   rms_pct_accommodated=None, accommodated_samples=0)
        out.update(isolation_metrics(trace, fault, faults))
        return out

    i = monitored_index(trace, fault.sensor)
    LE = np.asarray(trace.LE, dtype=bool)[:, i]
    AE = np.asarray(trace.AE, dtype=bool)[:, i]
    latched = np.asarray(trace.latched, dtype=bool)[:, i]
    out["learning_stopped_s"] = _first(t, ~LE, t0, t1)
    out["accommodated_s"] = _first(t, AE, t0, t1)
    k0 = int(np.searchsorted(t, t0 - 1e-9))
    out["pre_accommodated"] = bool(k0 > 0 and AE[k0 - 1]) if k0 < len(t) else False
    out["latched_s"] = _first(t, latched, t0, t1)
    intervals = fault.active_intervals(run_end)
    out["episodes"] = _fault_episodes(t, AE, fault, (t0, t1), intervals)
    if fault.mode == "intermittent":
        out["pulse_metrics"] = _pulse_metrics(t, AE, intervals, t1)
    sel = AE & (t >= t0) & (t <= t1)
    out["accommodated_samples"] = int(sel.sum())
    out["rms_pct_accommodated"] = _accommodated_rms(trace, fault.sensor, true_values, sel)
    out.update(isolation_metrics(trace, fault, faults))
    return out


def _fault_description(fault: Fault, amplitude: float) -> dict[str, Any]:
    """The fault as the metrics report it: sensor, mode, times, the resolved ``amplitude`` and
    its mode's own parameters."""
    out: dict[str, Any] = {
        "sensor": fault.sensor, "mode": fault.mode, "start_s": fault.start_s, "end_s": fault.end_s,
        "amplitude": amplitude,
    }
    if fault.amplitude_pct_range is not None:
        out["amplitude_pct_range"] = fault.amplitude_pct_range
    if fault.mode == "ramp":
        out["ramp_s"] = fault.ramp_s
    if fault.mode == "intermittent":
        out.update(pulse_s=fault.pulse_s, gap_s=fault.gap_s, pulses=fault.pulses)
    if fault.mode == "spike":
        out["period_s"] = fault.period_s
    return out


def _fault_episodes(t: np.ndarray, AE: np.ndarray, fault: Fault, window: tuple[float, float],
                    intervals: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """Each accommodation episode starting in the fault's ``window``; for faults that clear, the
    hand-back delay after the end of the pulse (of ``intervals``) it belongs to."""
    t0, t1 = window
    clears = fault.mode == "intermittent" or fault.end_s is not None
    eps = []
    for e in episodes(t, AE):
        if not t0 <= e.start_s <= t1:
            continue
        d: dict[str, Any] = {"start_s": e.start_s, "end_s": e.end_s}
        if clears and intervals:
            # The pulse an episode belongs to: the last one started at or before the episode.
            p = max((k for k, (a, _) in enumerate(intervals) if a <= e.start_s), default=0)
            if fault.mode == "intermittent":
                d["pulse"] = p
            d["release_delay_s"] = None if e.end_s is None else _s(e.end_s - intervals[p][1])
        eps.append(d)
    return eps


def _pulse_metrics(t: np.ndarray, AE: np.ndarray, intervals: list[tuple[float, float]],
                   t1: float) -> list[dict[str, Any]]:
    """Per pulse of an intermittent fault: when it was accommodated and the release delay after
    it ended."""
    pulses = []
    for p, (a, b) in enumerate(intervals):
        # A pulse's span runs to the next pulse's start (the last one: to the window's end).
        span_end = intervals[p + 1][0] if p + 1 < len(intervals) else t1
        acc = _first(t, AE, a, span_end)
        rel = None
        if acc is not None:
            off = np.flatnonzero(~AE & (t >= b) & (t <= span_end))
            rel = _s(t[off[0]] - b) if off.size else None
        pulses.append({"start_s": a, "end_s": b, "accommodated_s": acc, "release_delay_s": rel})
    return pulses


def _accommodated_rms(trace: SchemeTrace, sensor: str,
                      true_values: np.ndarray | Mapping[str, np.ndarray] | None,
                      sel: np.ndarray) -> float | None:
    """RMS error (% of the true value's span) of the validated output over the accommodated
    samples ``sel``; None without true values or accommodation."""
    y = _true_matrix(trace, true_values)
    if y is None or not sel.any():
        return None
    c = sensor_index(trace, sensor)
    ytrue = y[:, c]
    fin = ytrue[np.isfinite(ytrue)]
    if not fin.size:
        return None
    return rms_pct(ytrue[sel], np.asarray(trace.V, dtype=np.float64)[sel, c],
                   span=float(fin.max() - fin.min()))


def run_metrics(
    trace: SchemeTrace,
    faults: Sequence[Fault],
    true_values: np.ndarray | Mapping[str, np.ndarray] | None,
    *,
    ranges: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Per-fault and whole-run metrics (the result-file fields computed from a run)."""
    validate_trace(trace)
    t = np.asarray(trace.t, dtype=np.float64)
    n = t.size
    dt = sample_time(trace)
    run_end = float(t[-1])
    windows = [f.window(run_end) for f in faults]

    false_acc = []
    AE = np.asarray(trace.AE, dtype=bool)
    for i, s in enumerate(trace.monitored):
        own = [w for f, w in zip(faults, windows, strict=True) if f.sensor == s]
        for e in episodes(t, AE[:, i]):
            if _in_any(e.start_s, own):
                continue
            # every other sensor's fault the episode overlaps (it may have begun before the
            # window and still be on: the wrong sensor is isolated all the same)
            others = sorted({f.sensor for f, w in zip(faults, windows, strict=True)
                             if f.sensor != s and e.overlaps(w[0], w[1])})
            false_acc.append({"sensor": s, "start_s": e.start_s, "end_s": e.end_s,
                              "during_fault_on": others})
    false_acc.sort(key=lambda d: (d["start_s"], d["sensor"]))

    learning = np.asarray(trace.learning, dtype=bool)
    falls = np.flatnonzero(learning[:-1] & ~learning[1:]) + 1
    stops = [float(t[j]) for j in falls if not _in_any(float(t[j]), windows)]

    in_win = np.zeros(n, dtype=bool)
    for a, b in windows:
        in_win |= (t >= a) & (t <= b)
    nominal_h = _s(float((~in_win).sum()) * dt) / 3600.0

    per_fault = [fault_metrics(trace, f, true_values, ranges=ranges, faults=faults) for f in faults]
    return {
        "duration_s": _s(n * dt),
        "rate_hz": _s(1.0 / dt) if dt > 0 else None,
        "samples": int(n),
        "sensors": list(trace.names),
        "monitored": list(trace.monitored),
        "faults": per_fault,
        "isolation_matrix": isolation_matrix(faults, per_fault, trace.monitored),
        "false_accommodations": false_acc,
        "false_accommodations_per_hour": (len(false_acc) / nominal_h) if nominal_h > 0 else None,
        "false_accommodation_events": merge_events(false_acc),
        "false_learning_stops": len(stops),
        "false_learning_stop_times_s": stops,
        "nominal_hours": nominal_h,
    }


__all__ = ["Episode", "episodes", "fault_metrics", "isolation_matrix", "isolation_metrics",
           "rms_pct", "run_metrics"]
