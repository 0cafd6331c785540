"""Choosing MAP's decision settings without the evaluation trips: leave-one-trip-out on the
tuning trips of the real-data study (docs/real-data.md, "How the MAP settings were chosen").

For each candidate (persistence, threshold-schedule bins, transient allowance β and act time
constant τ) and each of the 6 tuning trips in turn: the thresholds are calibrated
(``tune(method="robust")``, 10 h floor) on the *other* 5 trips, then the held-out trip is run
fault-free (false accommodations) and with an upward MAP step of 25 % of range at an onset every
``STRIDE`` rows (each in a window from 120 rows before the onset, the scheme restarted there:
30 rows of warm-up, then 90 of nominal running). The score is the share of those steps
accommodated within 10 rows, with the false accommodations beside it. The model is the study's
"linear" variant (its estimators do not depend on the decision settings); the evaluation trips are
never read.

The false accommodations counted are MAP's (the other sensors' settings are not candidates here;
theirs are printed beside). Run: ``python benchmarks/real_data_cv.py [--quick] [--evaluate]
[--json OUT] [--workers N | --scheduler ADDRESS]`` (about 1.5 minutes on 2 cores). ``--json``:
the candidates' figures and the best one. ``--workers`` / ``--scheduler`` (``docs/fleet.md``):
each candidate on each held-out tuning trip is a task of the execution layer of ``sfdia.fleet``
(with ``--evaluate``, each evaluated configuration too); the model is fitted once, here; the
figures are those of the run in this process.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from itertools import product
from typing import Any

import numpy as np

import real_data_study as study
import study_fleet
from sfdia.errors import SfdiaError
from sfdia.faults import Fault, inject
from sfdia.io.atomic import write_text_atomic
from sfdia.io.hygiene import check
from sfdia.io.load import load_data, load_many
from sfdia.scheme import Scheme, SchemeSettings
from sfdia.signals import load_config
from sfdia.training import tune
from sfdia.training.robust import hygiene_mask

MAP = "INTAKE_MANIFOLD_PRESSURE"
STRIDE = 11  # rows between onsets
#: which candidates: every one of the grid, or (``--quick``) those of the chosen row's neighbourhood
#: (a tuple: a generator would be empty the second time main() runs in one process)
QUICK = tuple({"persist_s": 8.0, "bins": b, "activity_gain": g, "activity_tau_s": 4.0}
              for b in (0, 4, 8) for g in (0.0, 1.0))
LEAD = 120  # rows of the window before the onset
AMPLITUDE = 25.0  # % of the validation range


#: evaluated on the evaluation trips with --evaluate: the settings before the schedule, the
#: study's choice (8 bins with the allowance) and the best candidate without an allowance
EVALUATED = [{"persist_s": 8.0, "bins": 0, "activity_gain": 1.0, "activity_tau_s": 4.0},
             {"persist_s": 8.0, "bins": 8, "activity_gain": 1.0, "activity_tau_s": 4.0},
             {"persist_s": 8.0, "bins": 8, "activity_gain": 0.0, "activity_tau_s": 4.0}]


def candidates() -> list[dict]:
    out = []
    for persist, bins, (beta, tau) in product((6.0, 8.0), (0, 4, 8),
                                              ((0.0, 4.0), (1.0, 2.0), (1.0, 4.0))):
        out.append({"persist_s": persist, "bins": bins, "activity_gain": beta,
                    "activity_tau_s": tau})
    return out


def settings_for(c: dict) -> SchemeSettings:
    sens = dict(study.OURS_SETTINGS["sensors"])
    sens[MAP] = {"persist_s": c["persist_s"], "activity_gain": c["activity_gain"],
                 "activity_tau_s": c["activity_tau_s"]}
    return SchemeSettings.preset("unified", **{**study.OURS_SETTINGS, "sensors": sens})


def step_share(model, st: SchemeSettings, tab, mask: np.ndarray) -> tuple[int, int]:
    """(caught within 10 rows, onsets) of 25 % MAP steps at every ``STRIDE``-th usable row of
    ``tab``, each run in its own window from ``LEAD`` rows before the onset."""
    names = model.config.names
    S = tab.array(names)
    rng = model.ranges()
    sch = Scheme(model, st)
    i = model.monitored.index(MAP)
    caught = total = 0
    for t0 in range(LEAD, len(tab) - 12, STRIDE):
        if not mask[t0]:
            continue
        a0 = t0 - LEAD
        t = tab.t[a0:t0 + 12]
        f = Fault(sensor=MAP, mode="step", start_s=float(tab.t[t0]),
                  amplitude_pct_range=AMPLITUDE)
        hit = np.flatnonzero(sch.run(inject(t, S[a0:t0 + 12], names, [f], ranges=rng, seed=0),
                                     t).AE[LEAD:, i])
        caught += bool(hit.size and hit[0] <= 10)
        total += 1
    return caught, total


def fold_task(shared: tuple[Any, Any, dict[str, Any], dict[str, np.ndarray]],
              item: tuple[dict, str]) -> tuple[int, int, int, int]:
    """One candidate on one held-out tuning trip (a task of the execution layer): thresholds
    calibrated on the other tuning trips, the held-out trip run fault-free and with the MAP
    steps. (MAP false accommodations, the other sensors' false accommodations, steps caught
    within 10 rows, steps.)"""
    model, cfg, trips, masks = shared
    c, held = item
    st = settings_for(c)
    rest = [n for n in study.TUNE if n != held]
    va = load_many(study.paths(rest), cfg, study.RATE_HZ)
    mask = hygiene_mask(study.paths(rest), cfg, study.RATE_HZ)
    th = tune(model, va, method="robust", mask=mask, target_hours=study.TARGET_HOURS,
              settings=st, schedule_bins={MAP: c["bins"]}).thresholds
    tab = trips[held]
    m_h = copy.copy(model)  # the same networks, these thresholds
    m_h.thresholds = th
    fas = study.run_one(m_h, st, tab, [])["false_accommodations"]
    k, n = step_share(m_h, st, tab, masks[held])
    return (sum(d["sensor"] == MAP for d in fas), sum(d["sensor"] != MAP for d in fas), k, n)


def evaluated_task(shared: tuple[Any, Any], c: dict) -> dict[str, Any]:
    """One configuration on the evaluation trips, thresholds from all 6 tuning trips (a task of
    the execution layer)."""
    model, cfg = shared
    va = load_many(study.paths(study.TUNE), cfg, study.RATE_HZ)
    mask = hygiene_mask(study.paths(study.TUNE), cfg, study.RATE_HZ)
    st = settings_for(c)
    m = copy.copy(model)
    m.thresholds = tune(model, va, method="robust", mask=mask,
                        target_hours=study.TARGET_HOURS, settings=st,
                        schedule_bins={MAP: c["bins"]}).thresholds
    fa = caught = total = 0
    for n in study.EVAL:
        tab = load_data(study.DATA / f"{n}.csv", cfg, study.RATE_HZ)
        fas = study.run_one(m, st, tab, [])["false_accommodations"]
        fa += sum(d["sensor"] == MAP for d in fas)
        k, n_on = step_share(m, st, tab, check(tab, cfg).mask)
        caught += k
        total += n_on
    return {**c, "false_accommodations": fa, "caught_within_10": caught, "onsets": total}


def evaluate(model, cfg, configs: list[dict], ex: Any = None) -> list[dict[str, Any]]:
    """The same measures on the evaluation trips, thresholds from all 6 tuning trips (one task
    per configuration on ``ex``)."""
    print("\n| persistence | bins | β | τ | MAP false acc. (evaluation trips) | "
          "25 % within 10 rows, every onset |")
    print("|---|---|---|---|---|---|")
    out = study_fleet.run_tasks(ex, evaluated_task, configs, shared=(model, cfg),
                                name=lambda c: f"evaluation of {c}")
    for r in out:
        print(f"| {r['persist_s']:g} | {r['bins']} | {r['activity_gain']:g} | "
              f"{r['activity_tau_s']:g} | {r['false_accommodations']} | "
              f"{100 * r['caught_within_10'] / r['onsets']:.1f} % of {r['onsets']} |",
              flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="linear", choices=("linear", "ours"))
    ap.add_argument("--quick", action="store_true", help="6 candidates instead of 18")
    ap.add_argument("--evaluate", action="store_true",
                    help="also the chosen, the previous and the unbounded candidate on the "
                         "evaluation trips (after the choice)")
    ap.add_argument("--json", default=None, help="write the candidates' figures as JSON here")
    study_fleet.add_options(ap, "the candidates × held-out trips")
    # for the tests: the first K candidates, the first N tuning trips held out in turn
    ap.add_argument("--candidates", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--held", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not study.DATA.is_dir():
        print(f"data folder {study.DATA} is absent", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    cfg = load_config(study.CONFIG)
    trips = {n: load_data(study.DATA / f"{n}.csv", cfg, study.RATE_HZ) for n in study.TUNE}
    masks = {n: check(t, cfg).mask for n, t in trips.items()}
    cands = [dict(c) for c in (QUICK if a.quick else candidates())][:a.candidates]
    held_out = study.TUNE[:a.held]
    items = [(c, held) for c in cands for held in held_out]
    finished = [0] * len(cands)
    sums: list[list[int]] = [[0, 0, 0, 0] for _ in cands]

    def line(k: int) -> None:
        c = cands[k]
        fa, fa_other, caught, total = sums[k]
        share = caught / total if total else float("nan")
        print(f"persist {c['persist_s']:g} bins {c['bins']} beta {c['activity_gain']:g} "
              f"tau {c['activity_tau_s']:g}: false acc. MAP {fa} (other sensors {fa_other}), "
              f"25 % steps within 10 rows {100 * share:.1f} % of {total}", flush=True)

    def done(item: tuple[dict, str], val: tuple[int, ...]) -> None:
        k = next(i for i, c in enumerate(cands) if c is item[0])
        sums[k] = [x + y for x, y in zip(sums[k], val, strict=True)]
        finished[k] += 1
        if finished[k] == len(held_out):
            line(k)

    try:
        # the layer first: a bad --workers or an unreachable scheduler stops before the work
        with study_fleet.layer(a, "the candidates × held-out trips") as ex:
            v = next(x for x in study.variants(False) if x.name == a.variant)
            study.fit(v, cfg)  # the one model: here
            model = v.model
            study_fleet.run_tasks(ex, fold_task, items, shared=(model, cfg, trips, masks),
                                  name=lambda it: f"candidate {it[0]}, held out {it[1]}",
                                  done=done)
            rows = []
            for c, (fa, fa_other, caught, total) in zip(cands, sums, strict=True):
                share = caught / total if total else float("nan")
                rows.append({**c, "false_accommodations": fa,
                             "other_false_accommodations": fa_other,
                             "share_within_10": share, "onsets": total})
            ok = [r for r in rows if r["false_accommodations"] == 0]
            best = max(ok, key=lambda r: r["share_within_10"]) if ok else None
            print("\n| persistence | bins | β | τ | MAP false acc. | 25 % within 10 rows |")
            print("|---|---|---|---|---|---|")
            for r in rows:
                mark = " **(best here)**" if r is best else ""
                print(f"| {r['persist_s']:g} | {r['bins']} | {r['activity_gain']:g} | "
                      f"{r['activity_tau_s']:g} | {r['false_accommodations']} | "
                      f"{100 * r['share_within_10']:.1f} %{mark} |")
            evaluated = evaluate(model, cfg, EVALUATED, ex) if a.evaluate else None
            execution = study_fleet.execution(ex)
    except SfdiaError as exc:
        print(f"real_data_cv: error: {exc}", file=sys.stderr)
        return 2
    if a.json:
        doc = {"variant": a.variant, "held_out": held_out, "candidates": rows,
               "best": None if best is None else rows.index(best), "evaluated": evaluated,
               "provenance": {"execution": execution},
               "timing": {"seconds": time.perf_counter() - t_start}}
        write_text_atomic(a.json, json.dumps(doc, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    import real_data_cv  # the tasks travel to the workers by this name, not as __main__'s

    raise SystemExit(real_data_cv.main())
