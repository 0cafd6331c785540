"""The soak test (issue 12): one engine driven closed loop trip after trip for ``--hours`` of
engine time, aging as it goes, with one scheme carried across the trips.

The engine: one production-spread engine (``--engine``, e.g. ``random:777``). Trip k of N runs
variant ``aged@a_k+ENGINE``, a_k rising linearly from 0 to ``--aging-end`` (1: the ``aged``
preset's high mileage at the end of the soak). Trips of 20–60 min (a WHTC is at most its 30 min)
on the plant's seeded cycle generators in a seeded mix; the ambient temperature follows one
season over the soak (coldest at its start and end, warmest half way, a few degrees of day-to-day
scatter), the ambient pressure is the trip's route (uniform in ``--ambient-kpa``), and the engine
starts cold after a stop of ``COLD_AFTER_H`` or more (soaked at the ambient), otherwise warm: the
hot engine cooled toward the ambient over the stop (``stop_s`` of the built-in engine, docs/plant.md,
"Starts"; after two hours a quarter of its excess over ambient is left). ``--hot-restarts``
starts those fully hot instead, whatever the stop (the soaks before 2026-12-18's twelfth session).

The scheme: one :class:`~sfdia.scheme.Scheme` of the model's settings, :meth:`Scheme.restart`
between trips (a vehicle's controller keeps its adaptation over key cycles). Per trip: false
accommodations (every episode of a fault-free trip is one), the learning share, the corrections
and the widening at the trip's end, the process's resident memory and the trip's wall time.

Probes: after the trip at 5 % of the soak (early), at 95 % (late) and at ``--probes`` points
between, copies of the carried scheme (the soak's own scheme is not touched) run a hot WHTC on the
trip's engine at the probe conditions (``--probe-ambient-c`` / ``--probe-ambient-kpa``, the same
for every probe, so only the engine's aging and the scheme's state differ) fault-free and with the
seed's FM1 and FM2 (BP, CT, FP steps / ramps of the seed's H). Per probe and sensor the
accommodation delay; late vs early as a ratio.

Targets (issue 12): ≥ 100 h; 0 false accommodations; late FM1 and FM2 caught within 10 % of the
early delay (late ≤ 1.1 × early, or within one sample: the delay's resolution); memory flat (the
resident memory at the end within ``RSS_FLAT`` of its value after the first 10 % of the soak,
once compilation and caches have settled).

Run: ``python benchmarks/soak.py --model DIR [--hours 100] [--json OUT]``; ``--quick`` for 3 h
(a check that it works). About 1–2 min of compute per 10 h at 5 Hz on a 2-core machine. With
``--workers N`` (a local Dask cluster) or ``--scheduler ADDRESS`` the probes' runs are tasks of
the execution layer (:mod:`sfdia.fleet`) while the trips stay in this process (one scheme is
carried across them, so they cannot be split); the results are the same.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import platform
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import study_fleet
from sfdia.demo.experiment import seed_mode_faults
from sfdia.evaluation.fleet import in_domain
from sfdia.evaluation.pipeline import run_plant
from sfdia.evaluation.results import build_result
from sfdia.faults import Fault
from sfdia.plant.cycles import make_cycle
from sfdia.provenance import versions
from sfdia.scheme import Model, Scheme, SchemeSettings
from sfdia.training import load_model

SCHEMA = "sfdia-soak/1"
#: the cycle mix: every generator the plant has but ``validation`` (models are tuned on it) and
#: ``warmup`` (a forced cold start, which the start schedule decides here)
CYCLE_MIX = ("whtc", "urban", "highway", "steady", "ramps", "training")
TRIP_MIN_S, TRIP_MAX_S = 20 * 60.0, 60 * 60.0
WHTC_S = 1800.0
#: a stop this long or longer leaves the engine soaked at ambient: the next trip starts cold
COLD_AFTER_H = 6.0
#: share of stops that are long (overnight, a weekend); the others are 10 min to 3 h
LONG_STOP_SHARE = 0.3
#: day-to-day scatter of the ambient temperature around the season [°C]
AMBIENT_SCATTER_C = 3.0
#: cycle and noise seeds of the soak start here (training and fleet populations use others)
SEED_BASE = 3_000_000
#: "memory flat": end RSS within this share of the RSS after the first 10 % of the soak
RSS_FLAT = 0.05
#: "caught as fast": late delay ≤ this × early delay (or within one sample)
DELAY_RATIO = 1.1
#: the issue's soak length [engine-hours]
TARGET_HOURS = 100.0
FAULT_MODES = ("FM1", "FM2")


@dataclass(frozen=True)
class Trip:
    """One trip of the soak: what the engine does and where."""

    index: int
    cycle: str
    cycle_seed: int
    duration_s: float
    start_h: float  # engine-hours before this trip
    stop_h: float  # hours the engine stood before this trip
    ambient_c: float
    ambient_kpa: float
    start: str  # "cold", "warm" (cooled over the stop) or "hot" (--hot-restarts)
    aging: float
    variant: str

    def plant(self) -> dict[str, Any]:
        """The plant dict of :func:`run_plant`: the cycle as a :class:`Cycle` without its own
        ambient and soak events, so the trip's ambient and start schedule alone decide them."""
        cyc = make_cycle(self.cycle, seed=self.cycle_seed, duration_s=self.duration_s)
        cyc = dataclasses.replace(cyc, ambient_c=None, ambient_kpa=None, soak_s=())
        return {"cycle": cyc, "seed": self.cycle_seed, "ambient_c": self.ambient_c,
                "ambient_kpa": self.ambient_kpa, "variant": self.variant,
                "cold_start": self.start == "cold",
                **({"stop_s": self.stop_h * 3600.0} if self.start == "warm" else {})}


def variant_at(engine: str, aging: float) -> str:
    return f"aged@{aging:.4g}+{engine}" if aging > 0 else engine


def plan_trips(hours: float, *, seed: int, engine: str, aging_end: float,
               ambient_c: tuple[float, float], ambient_kpa: tuple[float, float],
               cycles: tuple[str, ...] = CYCLE_MIX,
               trip_s: tuple[float, float] = (TRIP_MIN_S, TRIP_MAX_S),
               restarts: str = "warm") -> list[Trip]:
    """The soak's trips, seeded (module docstring): enough to reach ``hours`` of engine time.
    ``restarts``: how a trip after a short stop starts, "warm" (cooled over the stop) or "hot"
    (fully warm); the plan is otherwise the same."""
    if restarts not in ("warm", "hot"):
        raise ValueError(f"restarts must be 'warm' or 'hot', got {restarts!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x50A4]))
    drawn: list[tuple[str, float]] = []
    total = 0.0
    while total < hours * 3600.0:
        cyc = cycles[int(rng.integers(len(cycles)))]
        d = float(rng.uniform(*trip_s))
        if cyc == "whtc":
            d = min(d, WHTC_S)
        drawn.append((cyc, round(d)))
        total += round(d)
    n = len(drawn)
    lo_c, hi_c = ambient_c
    lo_p, hi_p = ambient_kpa
    out: list[Trip] = []
    done_s = 0.0
    for k, (cyc, d) in enumerate(drawn):
        long_stop = k == 0 or rng.uniform() < LONG_STOP_SHARE
        stop_h = float(rng.uniform(8.0, 60.0) if long_stop else rng.uniform(1 / 6, 3.0))
        # one season over the soak: the range's low end at its start and end, the high end half
        # way, so the early and late probes see the same season
        season = 0.5 * (lo_c + hi_c) - 0.5 * (hi_c - lo_c) * math.cos(2 * math.pi * done_s
                                                                       / total)
        ta = float(np.clip(season + AMBIENT_SCATTER_C * rng.standard_normal(), lo_c, hi_c))
        # drawn even for a fixed pressure, so the rest of the plan does not depend on the range
        pa = float(rng.uniform(lo_p, hi_p))
        a = aging_end * k / (n - 1) if n > 1 else 0.0
        out.append(Trip(k, cyc, SEED_BASE + k, float(d), done_s / 3600.0, stop_h, round(ta, 2),
                        round(pa, 2), "cold" if stop_h >= COLD_AFTER_H else restarts, round(a, 6),
                        variant_at(engine, round(a, 6))))
        done_s += d
    return out


def rss_mb() -> float:
    """The process's resident memory now [MB] (VmRSS; the peak from ``resource`` elsewhere)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compact_corrections(scheme: Scheme) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """Scheme.corrections() without the bound (constant): offset, slope, samples learned."""
    return {bank: {s: {"offset": round(c["offset"], 6), "theta1": round(c["theta1"], 8),
                       "samples": c["samples"]} for s, c in per.items()}
            for bank, per in scheme.corrections().items()}


def run_trip(model: Model, settings: SchemeSettings, scheme: Scheme, plant: dict[str, Any],
             faults: list[Fault], rate_hz: float, label: str) -> dict[str, Any]:
    """One closed-loop trip with ``scheme`` as it stands; the result's figures, not its trace."""
    t0 = time.perf_counter()
    trace, truth, _ = run_plant(model, settings, plant, faults, rate_hz=rate_hz,
                                closed_loop=True, scheme=scheme)
    res = build_result(trace, faults, truth, ranges=model.ranges(),
                       accommodation=settings.accommodation, scenario={"soak": label}, seed=0)
    onset = {f.sensor: f.start_s for f in faults}

    def before_onset(sensor: str) -> bool:
        # already replaced when the fault began: a delay of 0 that is no catch
        if sensor not in trace.monitored or sensor not in onset:
            return False
        k = int(np.searchsorted(trace.t, onset[sensor])) - 1
        return bool(k >= 0 and trace.AE[k, trace.monitored.index(sensor)])

    return {
        "false_accommodations": len(res["false_accommodations"]),
        # episodes of one sensor within seconds of each other (hand-backs) as one event
        "false_accommodation_events": int(res["false_accommodation_events"]),
        "false_sensors": sorted({f["sensor"] for f in res["false_accommodations"]}),
        # how long a healthy sensor was replaced (an episode still on: to the trip's end)
        "false_accommodated_s": float(sum(
            (trace.t[-1] if f["end_s"] is None else f["end_s"]) - f["start_s"]
            for f in res["false_accommodations"])),
        "learning_share": float(np.mean(trace.learning)) if len(trace.t) else float("nan"),
        "in_domain": in_domain(model, trace.S),
        "faults": [{"sensor": f["sensor"], "mode": f.get("mode"),
                    "accommodated_s": f["accommodated_s"],
                    "isolated_correctly": f.get("isolated_correctly"),
                    "accommodated_before_onset": before_onset(f["sensor"])}
                   for f in res["faults"]],
        "wall_s": time.perf_counter() - t0,
    }


def probe_plant(trip: Trip, ambient_c: float, ambient_kpa: float,
                duration_s: float | None = None) -> dict[str, Any]:
    """The plant of a probe after ``trip``: a hot WHTC on the trip's engine at the probe's
    conditions."""
    return {"cycle": "whtc", "seed": SEED_BASE - 1, "ambient_c": ambient_c,
            "ambient_kpa": ambient_kpa, "variant": trip.variant, "cold_start": False,
            **({"duration_s": duration_s} if duration_s is not None else {})}


def probe_head(trip: Trip, point: str) -> dict[str, Any]:
    return {"point": point, "after_trip": trip.index,
            "hours": trip.start_h + trip.duration_s / 3600.0,
            "variant": trip.variant, "aging": trip.aging, "runs": {}}


PROBE_RUNS = ("nominal", *FAULT_MODES)


def probe_run(model: Model, settings: SchemeSettings, scheme: Scheme, plant: dict[str, Any],
              mode: str, point: str, rate_hz: float) -> dict[str, Any]:
    """One run of a probe (``mode``: nominal, FM1 or FM2) from a copy of ``scheme``, restarted
    as a new trip (``scheme`` itself is left as it is)."""
    s = copy.deepcopy(scheme)
    s.restart()
    faults = [] if mode == "nominal" else seed_mode_faults(mode)
    return run_trip(model, settings, s, plant, faults, rate_hz, f"probe {point}, {mode}")


def probe(model: Model, settings: SchemeSettings, scheme: Scheme, trip: Trip, point: str,
          rate_hz: float, ambient_c: float, ambient_kpa: float, *,
          duration_s: float | None = None) -> dict[str, Any]:
    """Fault-free, FM1 and FM2 on a hot WHTC from copies of the carried scheme (the soak's own
    scheme is left as it is)."""
    plant = probe_plant(trip, ambient_c, ambient_kpa, duration_s)
    out = probe_head(trip, point)
    for mode in PROBE_RUNS:
        out["runs"][mode] = probe_run(model, settings, scheme, plant, mode, point, rate_hz)
    return out


def _probe_task(shared: tuple[Model, SchemeSettings, float],
                item: tuple[Scheme, dict[str, Any], str, str]) -> dict[str, Any]:
    """A probe's run as a task of the execution layer (``--workers`` / ``--scheduler``)."""
    model, settings, rate_hz = shared
    scheme, plant, mode, point = item
    return probe_run(model, settings, scheme, plant, mode, point, rate_hz)


def probe_points(trips: list[Trip], n_between: int) -> dict[int, str]:
    """Trip index → probe name: the trips at which 5 % and 95 % of the soak is done, and
    ``n_between`` evenly between."""
    total = trips[-1].start_h + trips[-1].duration_s / 3600.0
    ends = np.array([t.start_h + t.duration_s / 3600.0 for t in trips])

    def at(frac: float) -> int:
        return int(min(len(trips) - 1, np.searchsorted(ends, frac * total - 1e-9)))

    pts = {at(0.05): "early"}
    for j in range(1, n_between + 1):
        frac = 0.05 + 0.9 * j / (n_between + 1)
        pts.setdefault(at(frac), f"{100 * frac:.0f} %")
    pts[at(0.95)] = "late"  # late wins a tie with an intermediate point on a short soak
    return pts


def fault_of(p: dict[str, Any], mode: str, sensor: str) -> dict[str, Any] | None:
    return next((f for f in p["runs"][mode]["faults"] if f["sensor"] == sensor), None)


def delay_of(p: dict[str, Any], mode: str, sensor: str) -> float | None:
    """The fault's accommodation delay; None when missed, or when the sensor was accommodated
    already before the fault began (no catch: a false accommodation running on)."""
    f = fault_of(p, mode, sensor)
    if f is None or f["accommodated_before_onset"]:
        return None
    return f["accommodated_s"]


def _cell(p: dict[str, Any], mode: str, sensor: str) -> str:
    f = fault_of(p, mode, sensor)
    if f is not None and f["accommodated_before_onset"]:
        return "pre-accommodated"
    return _fmt(delay_of(p, mode, sensor))


def summarise(rows: list[dict[str, Any]], probes: list[dict[str, Any]], rate_hz: float,
              hours: float) -> dict[str, Any]:
    """The figures against the issue's targets, computed from the runs."""
    fa = sum(r["false_accommodations"] for r in rows)
    bins: list[dict[str, Any]] = []
    for b in range(math.ceil(hours / 10.0 - 1e-9)):
        sel = [r for r in rows if b * 10.0 <= r["start_h"] < (b + 1) * 10.0]
        if not sel:
            continue
        bins.append({"from_h": b * 10.0, "trips": len(sel),
                     "hours": sum(r["duration_s"] for r in sel) / 3600.0,
                     "cold_starts": sum(r["start"] == "cold" for r in sel),
                     "false_accommodations": sum(r["false_accommodations"] for r in sel),
                     "false_sensors": sorted({s for r in sel for s in r["false_sensors"]}),
                     "learning_share": float(np.mean([r["learning_share"] for r in sel])),
                     "rss_mb": sel[-1]["rss_mb"], "wall_s": sum(r["wall_s"] for r in sel)})
    # memory: reference after the first 10 % (compilation, caches and arenas settled)
    ref_i = min(len(rows) - 1, max(0, int(0.1 * len(rows))))
    rss_ref, rss_end = rows[ref_i]["rss_mb"], rows[-1]["rss_mb"]
    growth = (rss_end - rss_ref) / rss_ref if rss_ref > 0 else float("nan")
    early = next((p for p in probes if p["point"] == "early"), None)
    late = next((p for p in probes if p["point"] == "late"), None)
    for p in probes:
        p["ratio_to_early"] = {
            mode: {f.sensor: (d / e) if (d is not None and e) else None
                   for f in seed_mode_faults(mode)
                   for d, e in [(delay_of(p, mode, f.sensor),
                                 delay_of(early, mode, f.sensor) if early else None)]}
            for mode in FAULT_MODES}
    ratios: dict[str, dict[str, Any]] = {}
    for mode in FAULT_MODES:
        for f in seed_mode_faults(mode):
            e = delay_of(early, mode, f.sensor) if early else None
            la = delay_of(late, mode, f.sensor) if late else None
            ok = (e is not None and la is not None
                  and (la <= DELAY_RATIO * e or la - e <= 1.0 / rate_hz + 1e-9))
            ratios.setdefault(mode, {})[f.sensor] = {
                "early_s": e, "late_s": la, "early_cell": _cell(early, mode, f.sensor)
                if early else "—", "late_cell": _cell(late, mode, f.sensor) if late else "—",
                "ratio": (la / e) if (e is not None and la is not None and e > 0) else None,
                "met": bool(ok)}
    targets = {
        "hours": {"value": hours, "target": f">= {TARGET_HOURS:g}", "met": hours >= TARGET_HOURS},
        "false_accommodations": {"value": fa, "target": "0", "met": fa == 0},
        "late_as_fast_as_early": {"target": f"late <= {DELAY_RATIO:g} x early (or one sample)",
                                  "per_sensor": ratios,
                                  "met": all(v["met"] for per in ratios.values()
                                             for v in per.values())},
        "memory_flat": {"rss_ref_mb": rss_ref, "rss_end_mb": rss_end, "growth": growth,
                        "target": f"end within {100 * RSS_FLAT:g} % of the RSS at 10 %",
                        "met": bool(abs(growth) <= RSS_FLAT)},
    }
    return {"trips": len(rows), "hours": hours, "false_accommodations": fa,
            "false_accommodation_events": sum(r.get("false_accommodation_events", 0)
                                              for r in rows),
            "trips_with_false_accommodations": sum(r["false_accommodations"] > 0 for r in rows),
            "false_accommodated_s": sum(r.get("false_accommodated_s", 0.0) for r in rows),
            "false_sensors": sorted({s for r in rows for s in r["false_sensors"]}),
            "cold_starts": sum(r["start"] == "cold" for r in rows),
            "rss_start_mb": rows[0]["rss_mb"], "rss_end_mb": rss_end, "peak_rss_mb": peak_rss_mb(),
            "per_10h": bins, "targets": targets}


def _fmt(v: float | None, nd: int = 1) -> str:
    return "missed" if v is None else f"{v:.{nd}f}"


def _sec(cell: str) -> str:
    return f"{cell} s" if cell[:1].isdigit() else cell


def print_report(summary: dict[str, Any], probes: list[dict[str, Any]], wall_s: float) -> None:
    s = summary
    print(f"\n## soak: {s['trips']} trips, {s['hours']:.1f} h ({s['cold_starts']} cold starts), "
          f"{wall_s:.0f} s wall")
    print("\n| from h | trips | hours | cold starts | false accommodations | sensors | "
          "learning share | RSS MB | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for b in s["per_10h"]:
        print(f"| {b['from_h']:g} | {b['trips']} | {b['hours']:.1f} | {b['cold_starts']} | "
              f"{b['false_accommodations']} | {', '.join(b['false_sensors']) or '—'} | "
              f"{b['learning_share']:.2f} | {b['rss_mb']:.0f} | {b['wall_s']:.0f} |")
    sensors = [f.sensor for f in seed_mode_faults("FM1")]
    print("\n| probe | after h | aging | fault-free FA | "
          + " | ".join(f"{m} {x} s" for m in FAULT_MODES for x in sensors)
          + " | FA in fault runs | BP / CT / FP widening |")
    print("|---|---|---|---|" + "---|" * (len(FAULT_MODES) * len(sensors)) + "---|---|")
    for p in probes:
        cells = [_cell(p, m, x) for m in FAULT_MODES for x in sensors]
        fa_f = sum(p["runs"][m]["false_accommodations"] for m in FAULT_MODES)
        w = p.get("widening", {})
        print(f"| {p['point']} | {p['hours']:.1f} | {p['aging']:.2f} | "
              f"{p['runs']['nominal']['false_accommodations']} | " + " | ".join(cells)
              + f" | {fa_f} | " + " / ".join(f"{w.get(x, float('nan')):.2f}" for x in sensors)
              + " |")
    t = s["targets"]
    print("\n| target | figure | met |")
    print("|---|---|---|")
    yes = {True: "met", False: "not met"}
    print(f"| soak >= {TARGET_HOURS:g} h | {t['hours']['value']:.1f} h | "
          f"{yes[t['hours']['met']]} |")
    print(f"| 0 false accommodations | {t['false_accommodations']['value']} "
          f"({s['false_accommodation_events']} events, "
          f"{s['trips_with_false_accommodations']} trips; a healthy sensor replaced "
          f"{s['false_accommodated_s']:.0f} s in all) | "
          f"{yes[t['false_accommodations']['met']]} |")
    for mode, per in t["late_as_fast_as_early"]["per_sensor"].items():
        for sensor, v in per.items():
            r = "—" if v["ratio"] is None else f"{v['ratio']:.2f}"
            print(f"| late {mode} {sensor} within {100 * (DELAY_RATIO - 1):g} % of early | "
                  f"early {_sec(v['early_cell'])}, late {_sec(v['late_cell'])}, ratio {r} | "
                  f"{yes[v['met']]} |")
    m = t["memory_flat"]
    print(f"| memory flat (±{100 * RSS_FLAT:g} %) | RSS {m['rss_ref_mb']:.0f} MB at 10 % → "
          f"{m['rss_end_mb']:.0f} MB at the end ({100 * m['growth']:+.1f} %), start "
          f"{s['rss_start_mb']:.0f} MB, peak {s['peak_rss_mb']:.0f} MB | {yes[m['met']]} |")


def _pair(text: str) -> tuple[float, float]:
    vals = [float(v) for v in text.split(",")]
    if len(vals) == 1:
        vals *= 2
    if len(vals) != 2 or vals[0] > vals[1]:
        raise argparse.ArgumentTypeError(f"expected LO,HI (or one value), got {text!r}")
    return vals[0], vals[1]


def run_soak(model: Model, settings: SchemeSettings, trips: list[Trip], points: dict[int, str],
             *, rate_hz: float, probe_ambient: tuple[float, float] = (25.0, 101.3),
             probe_s: float | None = None,
             progress: Callable[[float, int, int, float, float], None] | None = None,
             executor: Any = None) -> dict[str, Any]:
    """Drive ``trips`` closed loop with one scheme carried across them (restarted between), and
    probe copies of it after the trips of ``points`` (:func:`probe_points`). ``probe_s``
    truncates the probes' WHTC (None: all of it). ``progress(hours, trips done, false
    accommodations, RSS MB, wall s)`` about every 10 h. Returns the trips' rows, the probes, the
    summary and the wall time.

    ``executor``: an execution layer of :mod:`sfdia.fleet` on a cluster: the trips still run
    here, one after the other (one scheme carried across them), but each probe's three runs are
    tasks of it, from a copy of the scheme taken after the probe's trip, all sent when the last
    trip is done; the results are those of the run in this process (only ``wall_s`` and the
    memory figures differ)."""
    t_start = time.perf_counter()
    scheme = Scheme(model, settings, rate_hz=rate_hz)
    rows: list[dict[str, Any]] = []
    probes: list[dict[str, Any]] = []
    on_cluster = executor is not None and executor.kind != "in-process"
    later: list[tuple[Scheme, dict[str, Any], str, str]] = []  # probe runs for the cluster
    next_report = 10.0
    for trip in trips:
        if trip.index:
            scheme.restart()
        r = run_trip(model, settings, scheme, trip.plant(), [], rate_hz, f"trip {trip.index}")
        r.pop("faults")
        row = {**asdict(trip), **r, "widening": scheme.widening(),
               "corrections": compact_corrections(scheme), "rss_mb": rss_mb(),
               "scheme_bytes": scheme.memory_bytes()}
        rows.append(row)
        if trip.index in points and on_cluster:
            p = probe_head(trip, points[trip.index])
            snap = copy.deepcopy(scheme)  # the scheme as it stands after this trip
            plant = probe_plant(trip, *probe_ambient, probe_s)
            later += [(snap, plant, mode, p["point"]) for mode in PROBE_RUNS]
            p["widening"], p["corrections"] = row["widening"], row["corrections"]
            probes.append(p)
        elif trip.index in points:
            p = probe(model, settings, scheme, trip, points[trip.index], rate_hz, *probe_ambient,
                      duration_s=probe_s)
            p["widening"], p["corrections"] = row["widening"], row["corrections"]
            probes.append(p)
        done_h = trip.start_h + trip.duration_s / 3600.0
        if progress is not None and (done_h >= next_report or trip is trips[-1]):
            progress(done_h, trip.index + 1, sum(x["false_accommodations"] for x in rows),
                     row["rss_mb"], time.perf_counter() - t_start)
            next_report = 10.0 * (math.floor(done_h / 10.0) + 1)
    if later:
        got = study_fleet.run_tasks(executor, _probe_task, later,
                                    shared=(model, settings, rate_hz),
                                    name=lambda it: f"probe {it[3]}, {it[2]}")
        for k, (_, _, mode, _) in enumerate(later):  # in order: the runs' keys as in process
            probes[k // len(PROBE_RUNS)]["runs"][mode] = got[k]
    hours = sum(t.duration_s for t in trips) / 3600.0
    summary = summarise(rows, probes, rate_hz, hours)
    return {"trips": rows, "probes": probes, "summary": summary,
            "wall_s": time.perf_counter() - t_start}


def write_json(path: Path, doc: dict[str, Any]) -> None:
    # a temp file renamed: never a half-written result
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=1, default=str), encoding="utf-8")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="model directory")
    ap.add_argument("--hours", type=float, default=TARGET_HOURS, help="engine-hours of soak")
    ap.add_argument("--quick", action="store_true", help="3 h, 3 probes: a check that it works")
    ap.add_argument("--engine", default="random:777", help="the engine's spread variant")
    ap.add_argument("--aging-end", type=float, default=1.0,
                    help="aging at the end of the soak (fraction of the aged preset)")
    ap.add_argument("--seed", type=int, default=12, help="the trip plan's seed")
    ap.add_argument("--ambient-c", type=_pair, default=(-10.0, 35.0),
                    help="season's range of ambient temperature LO,HI [degC]")
    ap.add_argument("--ambient-kpa", type=_pair, default=(85.0, 101.3),
                    help="range of the trips' ambient pressure LO,HI, or one value [kPa]")
    ap.add_argument("--probes", type=int, default=5, help="probe points between early and late")
    ap.add_argument("--probe-ambient-c", type=float, default=25.0)
    ap.add_argument("--probe-ambient-kpa", type=float, default=101.3)
    ap.add_argument("--rate-hz", type=float, default=None, help="default: the model's rate")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="scheme setting override (repeatable)")
    ap.add_argument("--hot-restarts", action="store_true",
                    help="start every trip after a short stop fully hot (the soaks before the "
                         "warm restarts), not cooled over its stop")
    ap.add_argument("--json", type=Path, default=None)
    study_fleet.add_options(ap, "the probes (the trips stay here: one scheme is carried "
                                "across them)")
    args = ap.parse_args(argv)
    if args.quick:
        args.hours, args.probes = min(args.hours, 3.0), min(args.probes, 1)
    if not 0.0 <= args.aging_end <= 2.0:
        ap.error("--aging-end must be in [0, 2]")
    if args.hours <= 0 or args.probes < 0:
        ap.error("--hours must be positive and --probes non-negative")
    from sfdia.cli.train import parse_settings

    model = load_model(args.model)
    st = model.settings
    if args.sets:
        st = SchemeSettings.from_dict({**st.to_dict(), **parse_settings(tuple(args.sets))})
    rate = float(args.rate_hz or model.rate_hz)
    trips = plan_trips(args.hours, seed=args.seed, engine=args.engine,
                       aging_end=args.aging_end, ambient_c=args.ambient_c,
                       ambient_kpa=args.ambient_kpa,
                       restarts="hot" if args.hot_restarts else "warm")
    points = probe_points(trips, args.probes)

    def progress(done_h: float, k: int, fa: int, rss: float, wall_s: float) -> None:
        print(f"  {done_h:6.1f} h, trip {k}/{len(trips)}, false accommodations {fa}, RSS "
              f"{rss:.0f} MB, {wall_s:.0f} s", file=sys.stderr, flush=True)

    print(f"soak: {args.model}, engine {args.engine}, {len(trips)} trips, "
          f"{sum(t.duration_s for t in trips) / 3600.0:.1f} h at {rate:g} Hz, aging 0 → "
          f"{args.aging_end:g}, probes after trips {sorted(points)}", file=sys.stderr, flush=True)
    import functools

    from sfdia.errors import SfdiaError
    from sfdia.evaluation.sweep import warm_up

    try:
        with study_fleet.layer(args, "probes", warmup=functools.partial(warm_up, model)) as ex:
            res = run_soak(model, st, trips, points, rate_hz=rate,
                           probe_ambient=(args.probe_ambient_c, args.probe_ambient_kpa),
                           progress=progress, executor=ex)
            execution = study_fleet.execution(ex)
    except SfdiaError as exc:
        print(f"soak: error: {exc}", file=sys.stderr)
        return 2
    rows, probes, summary, wall = res["trips"], res["probes"], res["summary"], res["wall_s"]
    print_report(summary, probes, wall)
    if args.json is not None:
        write_json(args.json, {
            "schema": SCHEMA, "versions": versions(), "python": platform.python_version(),
            "model": str(args.model), "model_rate_hz": model.rate_hz,
            "configuration": {**{k: (str(v) if isinstance(v, Path) else v)
                                 for k, v in vars(args).items()},
                              "rate_hz": rate, "cycle_mix": list(CYCLE_MIX),
                              "seed_base": SEED_BASE, "cold_after_h": COLD_AFTER_H,
                              "long_stop_share": LONG_STOP_SHARE,
                              "trip_s": [TRIP_MIN_S, TRIP_MAX_S],
                              "probe_points": {str(k): v for k, v in points.items()}},
            "settings": st.to_dict(),
            "fault_sets": {m: [f.to_dict() for f in seed_mode_faults(m)] for m in FAULT_MODES},
            "execution": execution,
            "wall_s": wall, "summary": summary, "probes": probes, "trips": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
