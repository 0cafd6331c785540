"""Leave-trips-out cross-validation of the real-data recipe over all 26 OBD-II trips (issue 12).

The fixed split of ``real_data_study.py`` evaluates on 7 trips whose results were in view while
the recipe was designed. Here the 26 Toyota Etios trips in ``../shared/data/obd_toyota_etios`` are
dealt into ``--folds`` folds (default 6; seeded, each kind of trip — drive, idle, live, long, ufpe —
dealt round-robin, so every fold holds a mix). For each fold the model is trained and calibrated
on the *other* trips only, with the study's documented "ours" recipe (the same ``train`` and
``tune`` calls as ``sfdia train``/``sfdia tune``): the training trips are split again, by kind and
seeded, into trips the networks are fitted on and calibration trips (model selection and
thresholds). Then every held-out trip is run

* fault-free: false accommodations (sensor, start row, released or not) and learning stops
  (falling edges of the learning flag; a nominal run should have none that matter);
* with an upward step of 25 % of the model's validation range on CT, IAT and MAP at ``--onsets``
  onsets spread over the trip's usable rows (hygiene-kept, after row 150 and at least 40 rows
  before the end; the first one is row 150, as in the study): the delay in rows to the first
  accommodated row, and whether it is within 10 and within 30 rows.

The final fold (``FINAL_FOLD``) is kept out of development: ``--dev`` runs the other folds with the
final fold's trips removed from every training set as well, so that nothing is chosen with those
trips in view; without ``--dev`` all folds run on all 26 trips (the acceptance run).

The recipe (``--recipe``) is ``ours``: the study's documented "ours" with what this
cross-validation chose (:data:`CHOSEN`); ``study`` is the study's recipe unchanged (the baseline).
Decision settings and calibration options can be
varied with ``--set KEY=VALUE`` (scheme settings; ``KEY@SENSOR=VALUE`` per sensor) and
``--calibrate`` (which trips the thresholds are calibrated on: ``cal``, the calibration trips, as in
the study; ``all``, every training trip of the fold; ``crossfit``, every training trip out of
fold — the trips dealt into ``--cross-fit-k`` groups, each replayed by an inner model trained and
selected without its group, :mod:`sfdia.training.crossfit`). Trained networks do not depend on either, so
they are cached per fold (``--cache``, default ``~/.cache/sfdia/loto``).

Run: ``python benchmarks/real_data_loto.py [--quick] [--dev] [--json OUT] [--workers N |
--scheduler ADDRESS]`` (about 5 minutes on 2 cores with the networks cached, 6 without;
``--quick``: the linear estimators, which the study found equal to ours on these logs, 3 onsets
per trip). Rows are samples (one per second of the logs' implicit time base; docs/real-data.md).
``--workers`` / ``--scheduler`` (``docs/fleet.md``): each fold (training or reading the cache,
calibration, the held-out trips) is a task of the execution layer of ``sfdia.fleet``; the cache
entries are written by the workers, each renamed into place whole; the figures are those of the
run in this process (the JSON minus its ``timing`` and ``provenance`` blocks).
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import real_data_study as study
import study_fleet
from sfdia.errors import SfdiaError
from sfdia.evaluation.results import build_result
from sfdia.faults import Fault, inject
from sfdia.io.atomic import write_text_atomic
from sfdia.io.hygiene import check
from sfdia.io.load import load_data, load_many
from sfdia.nets import EmranConfig
from sfdia.scheme import Model, Scheme, SchemeSettings
from sfdia.signals import load_config
from sfdia.training import SearchGrid, train, tune
from sfdia.training.bundle import load_model, save_model
from sfdia.training.crossfit import cross_fit, models_by_recording
from sfdia.training.robust import hygiene_mask

DATA = study.DATA
TRIPS = sorted(p.stem for p in DATA.glob("*.csv")) if DATA.is_dir() else []
SEED = 2026
N_FOLDS = 6
FINAL_FOLD = N_FOLDS - 1  # kept untouched during development (--dev)
CAL_SHARE = 0.3  # share of each kind of training trip kept for calibration
RATE_HZ = study.RATE_HZ
FIRST_ONSET = 150  # rows (after the 30-row warm-up and the engine start), as in the study
TAIL = 40  # rows the trip must run on after an onset
AMPLITUDE = 25.0  # % of the model's validation range
HORIZON = 60  # rows of a step run after its onset (a delay beyond: not caught)
MAP, CT, IAT = "INTAKE_MANIFOLD_PRESSURE", "COOLANT_TEMPERATURE", "INTAKE_AIR_TEMP"
SHORT = {MAP: "MAP", CT: "CT", IAT: "IAT"}
STEP_SENSORS = (CT, IAT, MAP)


def kind(trip: str) -> str:
    return trip.rstrip("0123456789")


def deal(trips: list[str], k: int, seed: int) -> list[list[str]]:
    """``trips`` dealt into ``k`` groups: each kind shuffled (seeded), then dealt round-robin with
    one running counter, so groups differ in size by at most one and each holds a mix of kinds."""
    rng = np.random.default_rng(seed)
    out: list[list[str]] = [[] for _ in range(k)]
    j = 0
    for kd in sorted({kind(t) for t in trips}):
        members = sorted(t for t in trips if kind(t) == kd)
        for t in rng.permutation(members):
            out[j % k].append(str(t))
            j += 1
    return [sorted(g) for g in out]


def folds(seed: int = SEED, k: int = N_FOLDS) -> list[list[str]]:
    return deal(TRIPS, k, seed)


def inner_split(trips: list[str], seed: int) -> tuple[list[str], list[str]]:
    """(fit, calibration) trips: per kind, ``CAL_SHARE`` of the trips (at least one when the kind
    has two or more) for calibration, seeded."""
    rng = np.random.default_rng(seed)
    fit_, cal = [], []
    for kd in sorted({kind(t) for t in trips}):
        members = [str(t) for t in rng.permutation(sorted(t for t in trips if kind(t) == kd))]
        n_cal = max(1, round(CAL_SHARE * len(members))) if len(members) >= 2 else 0
        cal += members[:n_cal]
        fit_ += members[n_cal:]
    return sorted(fit_), sorted(cal)


# --- the recipe ------------------------------------------------------------------------------


@dataclass
class Recipe:
    name: str
    grid: SearchGrid
    settings: dict[str, Any]
    schedule: dict[str, int]
    target_hours: float | None
    scale_on: str = "train"


#: what the leave-trips-out cross-validation chose on top of the study's recipe (docs/real-data.md,
#: "Leave-trips-out"): the training domain over the fit and calibration trips, and a domain
#: margin of 15 % of each input's span (5 %: onsets where a trip's long-term fuel trim or speed
#: leaves the fit trips' range are never decided; 10 %: 3 CT/IAT steps missed; 20 %: 2 false MAP
#: accommodations)
CHOSEN: dict[str, Any] = {"scale_on": "train+val", "domain_margin": 0.15}
RECIPES = ("ours", "study", "linear")


def recipe(name: str) -> Recipe:
    """``study``: the fixed-split study's documented "ours" (the full grid plus E1 = 10, its
    settings and calibration); ``ours``: that with :data:`CHOSEN`; ``linear``: ours with ADALINE
    only (E1 above any scaled residual: no neuron)."""
    settings = copy.deepcopy(study.OURS_SETTINGS)
    g = SearchGrid()
    grid = SearchGrid((*g.E1, 10.0), g.E2, g.lam)
    scale_on = "train"
    if name in ("ours", "linear"):
        settings["domain_margin"] = CHOSEN["domain_margin"]
        scale_on = CHOSEN["scale_on"]
    if name == "linear":
        grid = SearchGrid.single(10.0, 0.5, 0.8)
    if name not in RECIPES:
        raise SystemExit(f"unknown recipe {name!r}; allowed: {', '.join(RECIPES)}")
    return Recipe(name, grid, settings, dict(study.SCHEDULE), study.TARGET_HOURS, scale_on)


def parse_set(items: list[str], base: dict[str, Any]) -> dict[str, Any]:
    """``KEY=VALUE`` / ``KEY@SENSOR=VALUE`` (values as JSON, else strings) on top of ``base``."""
    out = copy.deepcopy(base)
    for it in items:
        key, _, raw = it.partition("=")
        try:
            val: Any = json.loads(raw)
        except json.JSONDecodeError:
            val = raw
        if "@" in key:
            k, s = key.split("@", 1)
            out.setdefault("sensors", {}).setdefault(s, {})[k] = val
        else:
            out[key] = val
    return out


def paths(names: list[str]) -> list[Path]:
    return [DATA / f"{n}.csv" for n in names]


def fit_model(rec: Recipe, fit_trips: list[str], cal_trips: list[str], cfg, cache: Path | None,
              n_jobs: int = 2) -> Model:
    """The networks of ``rec`` fitted on ``fit_trips``, selected on ``cal_trips`` (as ``sfdia
    train --hygiene --own-history residual``); cached by trips and recipe. ``n_jobs``: threads
    of the candidate fits (the same networks whatever their number).

    The cache is safe to share between processes (the folds on a cluster, two runs at once): a
    model directory is written beside its place and renamed into it (``save_model``), so a
    reader sees a whole model or none; should another process have put the same entry there
    first, theirs is kept (the same trips and recipe: the same networks); an entry that cannot
    be read (being replaced that instant, damaged) is trained again."""
    st = SchemeSettings.preset("unified", **rec.settings)
    key = hashlib.sha256(json.dumps([rec.name, fit_trips, cal_trips, rec.grid.points(),
                                     [str(f) for f in study.ours_features()], rec.scale_on,
                                     cfg.names]
                                    ).encode()
                         ).hexdigest()[:16]
    where = cache / key if cache else None
    if where is not None and (where / "manifest.json").is_file():
        try:
            return load_model(where)
        except SfdiaError:
            pass  # trained again below
    tr = load_many(paths(fit_trips), cfg, RATE_HZ)
    va = load_many(paths(cal_trips), cfg, RATE_HZ)
    res = train(tr, va, cfg, rate_hz=RATE_HZ, features=study.ours_features(), grid=rec.grid,
                base=EmranConfig(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6, n_max=200),
                settings=st, train_mask=hygiene_mask(paths(fit_trips), cfg, RATE_HZ),
                val_mask=hygiene_mask(paths(cal_trips), cfg, RATE_HZ), own_history="residual",
                n_jobs=n_jobs, scale_on=rec.scale_on)
    if where is not None:
        try:
            save_model(res.model, where)
        except SfdiaError:
            # two writers of one entry at once: the one renamed in first stands
            if not (where / "manifest.json").is_file():
                raise
    return res.model


def calibrate(model: Model, rec: Recipe, st: SchemeSettings, trips: list[str], cfg,
              method: str = "robust", recording_models: list[Model] | None = None) -> Model:
    """A copy of ``model`` with thresholds calibrated (``sfdia tune --method robust
    --target-hours 10 --schedule-bins ...``) on ``trips``; ``recording_models``: the model
    replaying each trip (cross-fitting, one per trip), else ``model``."""
    va = load_many(paths(trips), cfg, RATE_HZ)
    per_rec = None if recording_models is None else models_by_recording(va, recording_models)
    th = tune(model, va, method=method, mask=hygiene_mask(paths(trips), cfg, RATE_HZ),
              target_hours=rec.target_hours, settings=st, schedule_bins=rec.schedule,
              recording_models=per_rec).thresholds
    m = copy.copy(model)
    m.thresholds = th
    m.settings = st
    return m


# --- evaluation ------------------------------------------------------------------------------


def onsets_for(tab, mask: np.ndarray, n: int) -> list[int]:
    """``n`` onset rows: row 150 (or the first usable row after it), then evenly spread over the
    usable rows (hygiene-kept) up to ``TAIL`` rows before the end."""
    cand = np.flatnonzero(mask[:len(tab) - TAIL])
    cand = cand[cand >= FIRST_ONSET]
    if cand.size == 0:
        return []
    idx = np.unique(np.round(np.linspace(0, cand.size - 1, n)).astype(int))
    return [int(cand[i]) for i in idx]


def step_delay(model: Model, st: SchemeSettings, S: np.ndarray, t: np.ndarray, names: list[str],
               sensor: str, onset: int) -> float | None:
    """Rows from ``onset`` to the first accommodated row of an upward 25 % step of ``sensor``
    (None: not within ``HORIZON`` rows). The run stops ``HORIZON`` rows after the onset (the
    scheme is causal: the rows before are exactly those of the whole trip's run)."""
    b = min(len(t), onset + HORIZON + 1)
    f = Fault(sensor=sensor, mode="step", start_s=float(t[onset]), amplitude_pct_range=AMPLITUDE)
    Sf = inject(t[:b], S[:b], names, [f], ranges=model.ranges(), seed=0)
    ae = Scheme(model, st, rate_hz=RATE_HZ).run(Sf, t[:b]).AE[onset:, model.monitored.index(sensor)]
    hit = np.flatnonzero(ae)
    return float(hit[0]) if hit.size else None


def evaluate_trip(model: Model, st: SchemeSettings, trip: str, cfg, n_onsets: int
                  ) -> dict[str, Any]:
    tab = load_data(DATA / f"{trip}.csv", cfg, RATE_HZ)
    names = model.config.names
    S = tab.array(names)
    trace = Scheme(model, st, rate_hz=RATE_HZ).run(S, tab.t)
    r = build_result(trace, [], S, ranges=model.ranges(), accommodation=st.accommodation)
    # learning stops: falling edges of each sensor's learning enable LE_i (|fast| > T_fast) after
    # the warm-up (the "learning stop" of a fault's metrics), and of the global learning flag
    le = np.asarray(trace.LE, dtype=bool)
    after = tab.t - tab.t[0] >= st.warmup_s
    le_falls = {SHORT[s]: int(np.sum(le[:-1, i] & ~le[1:, i] & after[1:]))
                for i, s in enumerate(model.monitored)}
    fa = [{"sensor": SHORT[d["sensor"]], "start_row": d["start_s"], "end_row": d["end_s"],
           "released": d["end_s"] is not None} for d in r["false_accommodations"]]
    mask = check(tab, cfg).mask
    ons = onsets_for(tab, mask, n_onsets)
    steps = {SHORT[s]: [{"onset": o, "delay": step_delay(model, st, S, tab.t, names, s, o)}
                        for o in ons] for s in STEP_SENSORS}
    return {"trip": trip, "rows": len(tab), "false_accommodations": fa,
            "learning_stops": sum(le_falls.values()), "learning_stops_by_sensor": le_falls,
            "learning_flag_falls": r["false_learning_stops"], "steps": steps}


def within(d: float | None, n: float) -> bool:
    return d is not None and d <= n


def summarise(trips: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "trips": len(trips), "rows": sum(t["rows"] for t in trips),
        "false_accommodations": sum(len(t["false_accommodations"]) for t in trips),
        "false_accommodations_unreleased": sum(not f["released"] for t in trips
                                               for f in t["false_accommodations"]),
        "false_by_sensor": {}, "learning_stops": sum(t["learning_stops"] for t in trips),
        "learning_stops_by_sensor": {s: sum(t["learning_stops_by_sensor"][s] for t in trips)
                                     for s in SHORT.values()},
        "learning_flag_falls": sum(t["learning_flag_falls"] for t in trips),
        "steps": {}}
    for t in trips:
        for f in t["false_accommodations"]:
            out["false_by_sensor"][f["sensor"]] = out["false_by_sensor"].get(f["sensor"], 0) + 1
    for s in SHORT.values():
        per = [t["steps"][s] for t in trips if t["steps"][s]]
        ds = [x["delay"] for p in per for x in p]
        caught = [d for d in ds if d is not None]
        out["steps"][s] = {
            "onsets": len(ds),
            "onsets_within_10": sum(within(d, 10) for d in ds),
            "onsets_within_30": sum(within(d, 30) for d in ds),
            "trips_all_within_10": sum(all(within(x["delay"], 10) for x in p) for p in per),
            "trips_all_within_30": sum(all(within(x["delay"], 30) for x in p) for p in per),
            "trips_first_within_10": sum(within(p[0]["delay"], 10) for p in per),
            "trips_first_within_30": sum(within(p[0]["delay"], 30) for p in per),
            "trips_with_onsets": len(per),
            "delay_median": float(np.median(caught)) if caught else None,
            "delay_max": float(np.max(caught)) if caught else None,
            "missed": sum(d is None for d in ds)}
    return out


def targets(sm: dict[str, Any]) -> list[tuple[str, bool, str]]:
    st = sm["steps"]
    n = st["CT"]["trips_with_onsets"]
    rows = [("0 false accommodations", sm["false_accommodations"] == 0,
             f"{sm['false_accommodations']} ({sm['false_by_sensor'] or 'none'}; "
             f"{sm['false_accommodations_unreleased']} never released)")]
    for s in ("CT", "IAT"):
        x = st[s]
        rows.append((f"{s} 25 % within 10 rows on every trip (every onset)",
                     x["trips_all_within_10"] == x["trips_with_onsets"],
                     f"{x['trips_all_within_10']}/{x['trips_with_onsets']} trips, "
                     f"{x['onsets_within_10']}/{x['onsets']} onsets"))
    x = st["MAP"]
    rows.append(("MAP 25 % within 10 rows on >= 60 % of trips (share of trip x onset cases)",
                 x["onsets_within_10"] >= 0.6 * x["onsets"],
                 f"{x['onsets_within_10']}/{x['onsets']} onsets "
                 f"({100 * x['onsets_within_10'] / max(x['onsets'], 1):.0f} %); row-150 onset "
                 f"{x['trips_first_within_10']}/{n} trips; every onset "
                 f"{x['trips_all_within_10']}/{x['trips_with_onsets']} trips"))
    rows.append(("MAP 25 % within 30 rows on every trip (every onset)",
                 x["trips_all_within_30"] == x["trips_with_onsets"],
                 f"{x['trips_all_within_30']}/{x['trips_with_onsets']} trips "
                 f"(row-150 onset: {x['trips_first_within_30']}/{n}), "
                 f"{x['onsets_within_30']}/{x['onsets']} onsets"))
    return rows


def fmt(v: Any, spec: str = "{:g}") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def print_tables(res: dict[str, Any]) -> None:
    print("\n## Folds")
    print("| fold | held out | fit trips | calibration trips | MAP T_slow (calm bin) | CT T_slow | "
          "IAT T_slow |")
    print("|---|---|---|---|---|---|---|")
    for f in res["folds"]:
        ts = f["thresholds"]["T_slow"]
        print(f"| {f['fold']} | {' '.join(f['held_out'])} | {len(f['fit'])} | "
              f"{' '.join(f['calibration'])} | {ts[MAP]:.1f} | {ts[CT]:.2f} | {ts[IAT]:.2f} |")
    print("\n## Held-out trips (25 % steps: delays in rows at each onset, — not within "
          f"{HORIZON})")
    print("| trip | fold | rows | false accommodations | learning stops | CT | IAT | MAP |")
    print("|---|---|---|---|---|---|---|---|")
    for f in res["folds"]:
        for t in f["trips"]:
            fa = "; ".join(f"{x['sensor']} row {x['start_row']:g}"
                           + ("" if x["released"] else " (never released)")
                           for x in t["false_accommodations"]) or "0"
            cells = [" ".join(fmt(x["delay"]) for x in t["steps"][s]) for s in ("CT", "IAT", "MAP")]
            print(f"| {t['trip']} | {f['fold']} | {t['rows']} | {fa} | {t['learning_stops']} | "
                  + " | ".join(cells) + " |")
    sm = res["summary"]
    print(f"\n## Totals: {sm['trips']} held-out trips, {sm['rows']} rows "
          f"({sm['rows'] / 3600:.2f} h at one row per sample)")
    print(f"false accommodations {sm['false_accommodations']} {sm['false_by_sensor']}, "
          f"never released {sm['false_accommodations_unreleased']}; "
          f"learning stops (LE falls) on the nominal runs {sm['learning_stops']} "
          f"{sm['learning_stops_by_sensor']}, learning-flag falls {sm['learning_flag_falls']}")
    print("| sensor | onsets | within 10 | within 30 | trips all within 10 | trips all within 30 | "
          "row 150 within 10 | delay median / max | missed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s, x in sm["steps"].items():
        n = x["trips_with_onsets"]
        print(f"| {s} | {x['onsets']} | {x['onsets_within_10']} | {x['onsets_within_30']} | "
              f"{x['trips_all_within_10']}/{n} | {x['trips_all_within_30']}/{n} | "
              f"{x['trips_first_within_10']}/{n} | {fmt(x['delay_median'])} / "
              f"{fmt(x['delay_max'])} | {x['missed']} |")
    print("\n## Targets")
    print("| target | met | figures |")
    print("|---|---|---|")
    for name, ok, fig in targets(sm):
        print(f"| {name} | {'**met**' if ok else '**not met**'} | {fig} |")


def versions() -> dict[str, str]:
    import numba

    import sfdia
    out = {"python": platform.python_version(), "numpy": np.__version__,
           "numba": numba.__version__, "sfdia": getattr(sfdia, "__version__", "?"),
           "platform": platform.platform(), "processor": platform.processor()}
    try:
        import subprocess
        out["git"] = subprocess.run(["git", "-C", str(study.REPO), "rev-parse", "HEAD"],
                                    capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        pass
    return out


@dataclass
class FoldJob:
    """What every fold shares (sent to each worker once on a cluster)."""

    rec: Recipe
    st: SchemeSettings
    folds: list[list[str]]
    final: list[str]  # the final fold's trips, left out of everything (--dev)
    cfg: Any
    cache: Path | None
    calibrate_on: str  # cal | all | crossfit
    n_onsets: int
    seed: int
    n_jobs: int = 2
    cross_k: int = 3


def fold_task(job: FoldJob, i: int) -> dict[str, Any]:
    """One fold (a task of the execution layer): the networks trained (or read from the cache)
    and calibrated on the other trips, then every held-out trip run; the fold's seed is
    ``job.seed + 1 + i`` wherever it runs."""
    t0 = time.perf_counter()
    held = job.folds[i]
    rest = sorted(t for t in TRIPS if t not in held and t not in job.final)
    fit_trips, cal_trips = inner_split(rest, job.seed + 1 + i)
    model = fit_model(job.rec, fit_trips, cal_trips, job.cfg, job.cache, job.n_jobs)
    if job.calibrate_on == "crossfit":
        # every training trip scored by an inner model fitted (and selected) without it
        def inner(others: list[str], _group: list[str]) -> Model:
            f, c = inner_split(others, job.seed + 101 + i)
            return fit_model(job.rec, f, c, job.cfg, job.cache, job.n_jobs)
        cf = cross_fit(rest, job.cross_k, inner, seed=job.seed + 1 + i, kind=kind)
        cal_on = cf.order
        m = calibrate(model, job.rec, job.st, cal_on, job.cfg,
                      recording_models=cf.recording_models)
    else:
        cal_on = cal_trips if job.calibrate_on == "cal" else rest
        m = calibrate(model, job.rec, job.st, cal_on, job.cfg)
    trips = [evaluate_trip(m, job.st, t, job.cfg, job.n_onsets) for t in held]
    th = m.thresholds.to_dict(m.monitored)
    return {"fold": i, "held_out": held, "fit": fit_trips, "calibration": cal_on,
            "thresholds": th, "ranges": {s: m.ranges()[s] for s in m.monitored},
            "trips": trips, "timing": {"seconds": time.perf_counter() - t0}}


def _fold_done(_i: int, f: dict[str, Any]) -> None:
    print(f"fold {f['fold']}: held out {' '.join(f['held_out'])}: {f['timing']['seconds']:.0f} s; "
          f"false acc. {sum(len(t['false_accommodations']) for t in f['trips'])}",
          file=sys.stderr, flush=True)


def run(a: argparse.Namespace) -> dict[str, Any]:
    cfg = load_config(study.CONFIG)
    if a.drop:
        cfg = cfg.subset([n for n in cfg.names if n not in a.drop.split(",")])
    rec = recipe("linear" if a.quick and a.recipe == "ours" else a.recipe)
    rec.settings = parse_set(a.set, rec.settings)
    if a.schedule is not None:
        rec.schedule = json.loads(a.schedule)
    if a.scale_on:
        rec.scale_on = a.scale_on
    if a.target_hours is not None:
        rec.target_hours = a.target_hours or None
    st = SchemeSettings.preset("unified", **rec.settings)
    fl = folds(a.seed, a.folds)
    final = set(fl[FINAL_FOLD]) if a.dev else set()
    run_folds = [i for i in range(a.folds) if not (a.dev and i == FINAL_FOLD)]
    if a.only_folds:
        run_folds = [i for i in run_folds if i in {int(x) for x in a.only_folds.split(",")}]
    cache = None if a.no_cache else Path(a.cache).expanduser()
    n_onsets = a.onsets if a.onsets else (3 if a.quick else 6)
    out: dict[str, Any] = {
        "provenance": {"date": time.strftime("%Y-%m-%d"), "versions": versions()}, "seed": a.seed,
        "n_folds": a.folds, "final_fold": FINAL_FOLD, "dev": a.dev, "folds_trips": fl,
        "recipe": {"name": rec.name, "grid": rec.grid.points(), "settings": rec.settings,
                   "schedule_bins": rec.schedule, "target_hours": rec.target_hours,
                   "features": [str(f) for f in study.ours_features()],
                   "calibrate": a.calibrate, "scale_on": rec.scale_on,
                   "sensors": cfg.names},
        "amplitude_pct": AMPLITUDE, "onsets_per_trip": n_onsets, "horizon_rows": HORIZON,
        "folds": []}
    job = FoldJob(rec, st, fl, sorted(final), cfg, cache, a.calibrate, n_onsets, a.seed,
                  cross_k=a.cross_fit_k)
    with study_fleet.layer(a, "the folds") as ex:
        if study_fleet.on_cluster(ex):
            job.n_jobs = 1  # a worker process has one core: its candidate fits on one thread
        out["folds"] = study_fleet.run_tasks(ex, fold_task, run_folds, shared=job,
                                             name=lambda i: f"fold {i}", done=_fold_done)
        out["provenance"]["execution"] = study_fleet.execution(ex)
    out["summary"] = summarise([t for f in out["folds"] for t in f["trips"]])
    out["targets"] = [{"target": n, "met": ok, "figures": fig} for n, ok, fig in
                      targets(out["summary"])]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="linear estimators (one grid point) and 3 onsets per trip")
    ap.add_argument("--dev", action="store_true",
                    help="development: leave the final fold out of everything")
    ap.add_argument("--recipe", default="ours", choices=RECIPES,
                    help="ours (the chosen recipe), study (the fixed-split study's), linear")
    ap.add_argument("--folds", type=int, default=N_FOLDS)
    ap.add_argument("--only-folds", default=None, help="comma-separated fold numbers")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--onsets", type=int, default=0, help="onsets per trip (default 6, quick 3)")
    ap.add_argument("--set", action="append", default=[],
                    help="scheme setting KEY=VALUE or KEY@SENSOR=VALUE on top of the recipe's")
    ap.add_argument("--schedule", default=None, help='schedule bins as JSON, e.g. \'{"X": 8}\'')
    ap.add_argument("--target-hours", type=float, default=None, help="extreme-value floor (0: none)")
    ap.add_argument("--scale-on", default=None, choices=("train", "train+val"),
                    help="input scaling and training domain over the fit trips (train) or the "
                         "fit and calibration trips (train+val)")
    ap.add_argument("--drop", default=None,
                    help="comma-separated trusted sensors left out of the configuration")
    ap.add_argument("--calibrate", default="cal", choices=("cal", "all", "crossfit"),
                    help="thresholds on the calibration trips (cal), every training trip (all, "
                         "in-sample for the fitted ones) or every training trip out of fold "
                         "(crossfit: each replayed by an inner model trained without it)")
    ap.add_argument("--cross-fit-k", type=int, default=3,
                    help="groups (inner models) of --calibrate crossfit")
    ap.add_argument("--cache", default=os.environ.get("SFDIA_LOTO_CACHE", "~/.cache/sfdia/loto"))
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--json", default=None, help="write everything as JSON here")
    study_fleet.add_options(ap, "the folds")
    a = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"data folder {DATA} is absent", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        res = run(a)
    except SfdiaError as exc:
        print(f"real_data_loto: error: {exc}", file=sys.stderr)
        return 2
    res["timing"] = {"seconds": time.perf_counter() - t0}
    print_tables(res)
    if a.json:
        # a temporary file renamed: an interrupted run leaves no half-written JSON
        write_text_atomic(a.json, json.dumps(res, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    import real_data_loto  # the tasks travel to the workers by this name, not as __main__'s

    raise SystemExit(real_data_loto.main())
