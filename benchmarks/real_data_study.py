"""The scheme on real OBD-II logs (Toyota Etios, issue 6): the table of docs/real-data.md.

Trains, tunes and evaluates three variants on a fixed split of the 26 trips in
``../shared/data/obd_toyota_etios`` (train on some, tune thresholds on others, evaluate on the rest):

* ``seed``   — the seed's configuration: no history inputs, E1/E2/λ grid, ``tune(method="seed")``
  (T = 1.1/1.15 · max|fast|), ``seed-latch`` logic, ω_fast = 1, ω_slow = 0.3 rad/s;
* ``ours``   — history inputs (low-pass copies of the trusted throttle/speed signals at the
  polling period and of CT's and IAT's own past in their residual banks, ``own_history``),
  training on the hygiene-kept samples, ``tune(method="robust")`` with a 10 h extreme-value
  floor, ``unified`` logic with per-sensor persistence (MAP 8 rows, CT and IAT 2), MAP's T_slow
  scheduled on the movement of its estimate (operating-condition-dependent thresholds, 8 bins),
  and the training-domain check;
* ``linear`` — ``ours`` with E1 so large that EMRAN never grows a neuron (ADALINE only).

Time is counted in *rows* (samples): the logs have no time column, the implicit time base is one
row per second, and every delay below is in rows. The engine run-time counter advances about one
second per 2.03 rows, so 10 rows are about 4.9 s of engine time (docs/real-data.md).

For every variant: false accommodations per hour on the fault-free evaluation trips; step, ramp,
intermittent and stuck failures on every monitored sensor at several amplitudes (percent of the
model's validation range) on every evaluation trip: accommodation delay, learning-stop delay,
misses, RMS % during accommodation; the minimum detectable step (smallest step, in % of range,
accommodated within 10 rows on every evaluation trip).

Run: ``python benchmarks/real_data_study.py [--quick] [--only ours] [--json OUT]
[--workers N | --scheduler ADDRESS]`` (about 3 minutes on 2 cores; ``--quick`` about 1).
``--workers`` / ``--scheduler`` (``docs/fleet.md``): each variant's fit is a task of the
execution layer of ``sfdia.fleet``, then each variant's nominal runs and each of its sensors'
failures (with the minimum detectable step) are one; the figures are those of the run in this
process (the JSON minus its ``timing`` and ``provenance`` blocks).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import study_fleet
from sfdia.errors import SfdiaError
from sfdia.evaluation.results import build_result
from sfdia.faults import Fault, inject
from sfdia.io.atomic import write_text_atomic
from sfdia.io.load import load_data, load_many
from sfdia.nets import EmranConfig
from sfdia.scheme import Feature, Model, Scheme, SchemeSettings
from sfdia.signals import load_config
from sfdia.training import SearchGrid, train, tune
from sfdia.training.robust import hygiene_mask

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "obd_toyota_etios"

#: The split (fixed; docs/real-data.md). Every trip type is in every part.
TRAIN = ["drive1", "drive2", "drive3", "drive4", "long1", "long2", "idle1", "idle2", "ufpe1",
         "ufpe2", "live11", "live12", "live13"]
TUNE = ["drive6", "long3", "idle3", "idle4", "ufpe3", "live14"]
EVAL = ["drive5", "drive7", "long4", "idle5", "idle6", "ufpe4", "live15"]

CONFIG = "obd_toyota_etios"
RATE_HZ = 1.0  # one row per sample (the logs' implicit time base)
FAULT_START_S = 150.0  # rows; after the 30-row warm-up and the engine start
WITHIN = 10.0  # rows: the "within 10 samples"
AMPLITUDES = (10.0, 25.0, 50.0)  # % of the validation range
MDS_GRID = (2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 35, 40, 50, 60, 70, 80, 100, 130)

#: History inputs of "ours" (docs/real-data.md): trusted throttle/speed signals low-passed at
#: about the polling period (each PID refreshes every ~4 rows at its own phase), and each
#: monitored sensor's own past.
TRUSTED_HISTORY = ("ENGINE_RPM", "VEHICLE_SPEED", "THROTTLE", "ABSOLUTE_THROTTLE_B",
                   "COMMANDED_THROTTLE_ACTUATOR", "RELATIVE_THROTTLE_POSITION", "PEDAL_D")
TRUSTED_TAUS = (2.0, 4.0, 10.0)
OWN_TAUS = {"INTAKE_MANIFOLD_PRESSURE": (), "COOLANT_TEMPERATURE": (30.0, 300.0),
            "INTAKE_AIR_TEMP": (30.0, 300.0)}
#: Extreme-value floor of the robust calibration: the level a Gumbel fit of 60-row block maxima
#: expects once in this many hours (the tuning trips are 3.4 h; 0 = no floor). Environment
#: overrides (TARGET_HOURS, OURS='{"persist_s": 6}') are for exploring, not for the table.
TARGET_HOURS = float(os.environ.get("TARGET_HOURS", 10.0)) or None
#: "ours": the slow filter at ω = 1 rad/s with 8 rows of persistence (|slow| > T_slow for 8 rows
#: before an episode) instead of a slower filter; release on the slow residual; no decision in
#: the first 30 rows; no decision where a trusted input leaves its training range by > 5 %.
#: Per sensor: CT and IAT need only 2 rows of persistence (their nominal residuals have no
#: polling spikes). MAP's T_slow is scheduled on the activity of its estimate (8 bins, SCHEDULE;
#: the number chosen by leave-one-trip-out on the tuning trips, benchmarks/real_data_cv.py) and
#: keeps the transient allowance β = 1 s on top (act 4-row low-pass of |ΔG|): above the top bin
#: edge the calibration data give no bound, the allowance keeps the threshold growing there.
OURS_SETTINGS: dict[str, Any] = dict(
    omega_fast=1.0, omega_slow=1.0, warmup_s=30.0, persist_s=8.0, release_on="slow",
    domain_margin=0.05, domain_handback=False,
    sensors={"INTAKE_MANIFOLD_PRESSURE": {"activity_gain": 1.0, "activity_tau_s": 4.0},
             "COOLANT_TEMPERATURE": {"persist_s": 2.0}, "INTAKE_AIR_TEMP": {"persist_s": 2.0}})
#: threshold-schedule bins per sensor for the robust calibration of "ours" and "linear"
SCHEDULE: dict[str, int] = {"INTAKE_MANIFOLD_PRESSURE": 8}
if os.environ.get("SCHEDULE"):
    SCHEDULE = json.loads(os.environ["SCHEDULE"])
if os.environ.get("OURS"):
    OURS_SETTINGS.update(json.loads(os.environ["OURS"]))


def ours_features() -> list[Feature]:
    feats = [Feature(s, t) for s in TRUSTED_HISTORY for t in TRUSTED_TAUS]
    feats += [Feature(s, t) for s, taus in OWN_TAUS.items() for t in taus]
    return feats


@dataclass
class Variant:
    name: str
    features: list[Feature]
    grid: SearchGrid
    settings: SchemeSettings
    tune_method: str
    own_history: str
    hygiene: bool
    model: Model | None = None
    tune_rows: list[dict[str, Any]] = field(default_factory=list)


def variants(quick: bool) -> list[Variant]:
    g = SearchGrid.quick() if quick else SearchGrid()
    ours = SchemeSettings.preset("unified", **OURS_SETTINGS)
    return [
        Variant("seed", [], g, SchemeSettings.preset("seed-latch"), "seed", "none", False),
        # E1 = 10 in the grid: the linear estimator competes on validation RMS too
        Variant("ours", ours_features(), SearchGrid((*g.E1, 10.0), g.E2, g.lam), ours, "robust",
                "residual", True),
        # E1 above any residual of scaled data: no neuron is ever added (ADALINE only)
        Variant("linear", ours_features(), SearchGrid.single(10.0, 0.5, 0.8), ours, "robust",
                "residual", True),
    ]


def paths(names: list[str]) -> list[Path]:
    return [DATA / f"{n}.csv" for n in names]


def fit(v: Variant, cfg, n_jobs: int = 2) -> None:
    """``v`` trained on the training trips and tuned on the tuning trips (``v.model``,
    ``v.tune_rows``); ``n_jobs``: threads of the candidate fits (the same networks whatever
    their number)."""
    tr = load_many(paths(TRAIN), cfg, RATE_HZ)
    va = load_many(paths(TUNE), cfg, RATE_HZ)
    mtr = hygiene_mask(paths(TRAIN), cfg, RATE_HZ) if v.hygiene else None
    mva = hygiene_mask(paths(TUNE), cfg, RATE_HZ) if v.hygiene else None
    res = train(tr, va, cfg, rate_hz=RATE_HZ, features=v.features, grid=v.grid,
                base=EmranConfig(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6, n_max=200),
                settings=v.settings, train_mask=mtr, val_mask=mva, own_history=v.own_history,
                n_jobs=n_jobs)
    model = res.model
    mask = hygiene_mask(paths(TUNE), cfg, RATE_HZ) if v.tune_method == "robust" else None
    robust = v.tune_method == "robust"
    tr_res = tune(model, va, method=v.tune_method, mask=mask,
                  target_hours=TARGET_HOURS if robust else None,
                  schedule_bins=SCHEDULE if robust else 0)
    model.thresholds = tr_res.thresholds
    v.model = model
    v.tune_rows = tr_res.rows


def run_one(model: Model, settings: SchemeSettings, tab, faults: list[Fault]) -> dict[str, Any]:
    """The evaluation pipeline's recorded-data branch (sfdia.evaluation.pipeline.evaluate)."""
    names = model.config.names
    truth = tab.array(names)
    S = inject(tab.t, truth, names, faults, ranges=model.ranges(), seed=0)
    trace = Scheme(model, settings, rate_hz=RATE_HZ).run(S, tab.t)
    return build_result(trace, faults, truth, ranges=model.ranges(),
                        accommodation=settings.accommodation)


def fault_for(sensor: str, mode: str, pct: float) -> Fault:
    kw: dict[str, Any] = {"sensor": sensor, "mode": mode, "start_s": FAULT_START_S}
    if mode != "stuck":
        kw["amplitude_pct_range"] = pct
    if mode == "ramp":
        kw["ramp_s"] = 100.0
    if mode == "intermittent":
        kw.update(pulse_s=20.0, gap_s=20.0, pulses=3)
    return Fault(**kw)


def nominal_part(model: Model, st: SchemeSettings, tables: dict[str, Any]) -> dict[str, Any]:
    """False accommodations on the held-out fault-free trips."""
    fa, hours, per_trip = 0, 0.0, {}
    for n, tab in tables.items():
        r = run_one(model, st, tab, [])
        per_trip[n] = [(d["sensor"], d["start_s"]) for d in r["false_accommodations"]]
        fa += len(r["false_accommodations"])
        hours += r["nominal_hours"]
    return {"false_accommodations": fa, "hours": hours,
            "per_hour": fa / hours if hours else None, "per_trip": per_trip}


def sensor_part(model: Model, st: SchemeSettings, tables: dict[str, Any], sensor: str
                ) -> tuple[list[dict[str, Any]], int | None]:
    """One monitored sensor's injected failures on every evaluation trip (its rows of the
    table) and its minimum detectable step."""
    rows = []
    for mode in ("step", "ramp", "intermittent", "stuck"):
        for pct in (AMPLITUDES if mode != "stuck" else (None,)):
            acc, ls, rms, miss, fa_f, latched = [], [], [], 0, 0, 0
            for tab in tables.values():
                r = run_one(model, st, tab, [fault_for(sensor, mode, pct or 0.0)])
                f = r["faults"][0]
                fa_f += len(r["false_accommodations"])
                if f["accommodated_s"] is None:
                    miss += 1
                else:
                    acc.append(f["accommodated_s"])
                    if f["rms_pct_accommodated"] is not None:
                        rms.append(f["rms_pct_accommodated"])
                if f["learning_stopped_s"] is not None:
                    ls.append(f["learning_stopped_s"])
                latched += f["latched_s"] is not None
            rows.append({
                "sensor": sensor, "mode": mode, "pct": pct, "runs": len(tables),
                "misses": miss, "latched": latched,
                "accommodated_median": float(np.median(acc)) if acc else None,
                "accommodated_max": float(np.max(acc)) if acc else None,
                "within_10": int(sum(a <= WITHIN for a in acc)),
                "learning_stopped_median": float(np.median(ls)) if ls else None,
                "rms_pct_accommodated": float(np.mean(rms)) if rms else None,
                "false_accommodations": fa_f})
    # minimum detectable step: smallest % of range accommodated within 10 rows on every trip
    found = None
    for pct in MDS_GRID:
        ok = True
        for tab in tables.values():
            f = run_one(model, st, tab, [fault_for(sensor, "step", float(pct))])["faults"][0]
            if f["accommodated_s"] is None or f["accommodated_s"] > WITHIN:
                ok = False
                break
        if ok:
            found = pct
            break
    return rows, found


def assemble(v: Variant, nominal: dict[str, Any],
             per_sensor: list[tuple[list[dict[str, Any]], int | None]]) -> dict[str, Any]:
    """A variant's figures from its parts (:func:`nominal_part`, :func:`sensor_part` of each
    monitored sensor in order)."""
    model = v.model
    assert model is not None
    return {"variant": v.name,
            "thresholds": model.thresholds.to_dict(model.monitored),
            "ranges": {s: model.ranges()[s] for s in model.monitored},
            "nominal": nominal,
            "faults": [r for rows, _ in per_sensor for r in rows],
            "min_detectable_step_pct": {s: found for s, (_, found)
                                        in zip(model.monitored, per_sensor, strict=True)}}


def study(v: Variant, tables: dict[str, Any]) -> dict[str, Any]:
    """A fitted variant's figures on the evaluation trips ``tables``."""
    model = v.model
    assert model is not None
    return assemble(v, nominal_part(model, v.settings, tables),
                    [sensor_part(model, v.settings, tables, s) for s in model.monitored])


# --- the units of work as tasks of the execution layer (benchmarks/study_fleet.py) ----------


def fit_task(shared: tuple[Any, int], v: Variant) -> tuple[Variant, float]:
    """A task: ``v`` fitted (:func:`fit`), with its seconds; ``shared`` = (configuration,
    threads of the candidate fits)."""
    cfg, n_jobs = shared
    t0 = time.perf_counter()
    fit(v, cfg, n_jobs)
    return v, time.perf_counter() - t0


def part_task(shared: tuple[dict[str, Any], dict[str, tuple[Model, SchemeSettings]]],
              item: tuple[str, str | None]) -> tuple[Any, float]:
    """A task: one part of a fitted variant's runs, ``item`` = (variant, None for the nominal
    runs or a monitored sensor), with its seconds; ``shared`` = (evaluation tables, the fitted
    variants' models and settings)."""
    tables, models = shared
    name, sensor = item
    model, st = models[name]
    t0 = time.perf_counter()
    val = (nominal_part(model, st, tables) if sensor is None
           else sensor_part(model, st, tables, sensor))
    return val, time.perf_counter() - t0


def fmt(v: Any, spec: str = "{:.1f}") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


SHORT = {"INTAKE_MANIFOLD_PRESSURE": "MAP", "COOLANT_TEMPERATURE": "CT", "INTAKE_AIR_TEMP": "IAT"}


def print_tables(results: list[dict[str, Any]]) -> None:
    print("\n## False accommodations on the fault-free evaluation trips")
    print("| variant | false accommodations | nominal hours (rows/3600) | per hour |")
    print("|---|---|---|---|")
    for r in results:
        n = r["nominal"]
        where = "; ".join(f"{trip}: {SHORT[s]} at {t:g}" for trip, lst in n["per_trip"].items()
                          for s, t in lst)
        print(f"| {r['variant']} | {n['false_accommodations']} | {n['hours']:.2f} | "
              f"{fmt(n['per_hour'], '{:.2f}')} |" + (f" {where}" if where else ""))
    print("\n## Thresholds (sensor units) and validation ranges")
    print("| variant | sensor | range | T_fast | T_slow |")
    print("|---|---|---|---|---|")
    for r in results:
        th = r["thresholds"]
        for s in th["T_fast"]:
            sched = th.get("T_slow_schedule", {}).get(s)
            ts = (f"{th['T_slow'][s]:.2f}" if not sched else
                  " / ".join(f"{v:.1f}" for v in sched["T_slow"])
                  + " (act edges " + ", ".join(f"{e:.2f}" for e in sched["act_edges"]) + ")")
            print(f"| {r['variant']} | {SHORT[s]} | {r['ranges'][s]:.1f} | {th['T_fast'][s]:.2f} | "
                  f"{ts} |")
    print("\n## Minimum detectable step (% of range, accommodated within 10 rows on every trip)")
    print("| variant | " + " | ".join(SHORT.values()) + " |")
    print("|---|---|---|---|")
    for r in results:
        m = r["min_detectable_step_pct"]
        print(f"| {r['variant']} | " + " | ".join(fmt(m[s], "{:g} %") if m[s] else "> 130 %"
                                                   for s in SHORT) + " |")
    print("\n## Injected failures (7 evaluation trips each; delays in rows)")
    print("| variant | sensor | mode | amplitude % | misses | within 10 | accommodation delay "
          "median / max | learning stop median | latched | RMS % accommodated | false acc. |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        for f in r["faults"]:
            print(f"| {r['variant']} | {SHORT[f['sensor']]} | {f['mode']} | {fmt(f['pct'], '{:g}')} "
                  f"| {f['misses']}/{f['runs']} | {f['within_10']}/{f['runs']} | "
                  f"{fmt(f['accommodated_median'], '{:g}')} / {fmt(f['accommodated_max'], '{:g}')} | "
                  f"{fmt(f['learning_stopped_median'], '{:g}')} | {f['latched']}/{f['runs']} | "
                  f"{fmt(f['rms_pct_accommodated'], '{:.2f}')} | {f['false_accommodations']} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="quick E1/E2/λ grid")
    ap.add_argument("--only", default=None, help="comma-separated variants (seed,ours,linear)")
    ap.add_argument("--json", default=None, help="write the figures as JSON here")
    study_fleet.add_options(ap, "the variants' fits and runs")
    a = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"data folder {DATA} is absent", file=sys.stderr)
        return 2
    cfg = load_config(CONFIG)
    tables = {n: load_data(DATA / f"{n}.csv", cfg, RATE_HZ) for n in EVAL}
    rows_eval = sum(len(t) for t in tables.values())
    print(f"split: train {len(TRAIN)} trips, tune {len(TUNE)}, evaluate {len(EVAL)} "
          f"({rows_eval} rows = {rows_eval / 3600:.2f} h at one row per sample)")
    chosen = [v for v in variants(a.quick) if not a.only or v.name in a.only.split(",")]
    try:
        with study_fleet.layer(a, "the variants' fits and runs") as ex:
            # the fits (one task each; on a worker the candidate fits run on its one thread),
            # then every variant's runs in parts: its nominal runs, each sensor's failures
            cluster = study_fleet.on_cluster(ex)
            fitted = study_fleet.run_tasks(ex, fit_task, chosen, shared=(cfg, 1 if cluster else 2),
                                           name=lambda v: f"variant {v.name}: fit")
            items = [(v.name, s) for v, _ in fitted for s in (None, *v.model.monitored)]
            parts = study_fleet.run_tasks(
                ex, part_task, items,
                shared=(tables, {v.name: (v.model, v.settings) for v, _ in fitted}),
                name=lambda it: f"variant {it[0]}: {it[1] or 'nominal runs'}")
            execution = study_fleet.execution(ex)
    except SfdiaError as exc:
        print(f"real_data_study: error: {exc}", file=sys.stderr)
        return 2
    results = []
    for v, fit_s in fitted:
        mine = [p for it, p in zip(items, parts, strict=True) if it[0] == v.name]
        res = assemble(v, mine[0][0], [p for p, _ in mine[1:]])
        res["timing"] = {"seconds": fit_s + sum(t for _, t in mine), "fit_s": fit_s,
                         "runs_s": sum(t for _, t in mine)}
        res["neurons"] = {"residual": [e.neurons for e in v.model.residual],
                          "approximation": [e.neurons for e in v.model.approximation]}
        res["provenance"] = {"execution": execution}
        results.append(res)
        print(f"{v.name}: {res['timing']['seconds']:.0f} s, neurons {res['neurons']}",
              file=sys.stderr)
    print_tables(results)
    if a.json:
        write_text_atomic(a.json, json.dumps(results, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    import real_data_study  # the tasks travel to the workers by this name, not as __main__'s

    raise SystemExit(real_data_study.main())
