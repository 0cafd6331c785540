"""Models on a fleet of engines they never saw (issue "one model, many engines"): the table of
docs/benchmarks.md, "A fleet of engines the models never saw".

The fleet (:func:`sfdia.evaluation.fleet.evaluation_fleet`: spread seeds from 100, which no
training population uses): ``--engines`` engines of the production spread, every third new, half
aged or aged (the ``aged`` preset at 0, 0.5 and 1), each on a hot WHTC at 10 Hz of its own seed
at a point of the ambient grid −10 / 5 / 25 / 40 °C × 70 / 85 / 101.3 kPa from a hot or a cold
start, visited so that every point is used before any again. Every engine runs closed loop three
times: fault-free, the seed's FM1 (BP, CT and FP steps of the seed's H at 200 / 300 / 400 s) and
FM2 (ramps at 0.01·H/s from 400 / 400 / 600 s; ``--faults`` adds FM2/10, the same drift at a
tenth of the slope), each model with its own settings (``--set``
overrides them, e.g. ``commission_s=300``). ``--history-s S`` (repeatable): the engine *in
service*, the scheme having driven it fault-free for S seconds before each run
(``Scheme.restart()`` between); 0 (default): its first trip.

Printed per model: false accommodations on the fault-free runs and on the fault runs (another
sensor accommodated, or an episode outside the fault's window), engines with any, the share of
samples inside the training range, and per fault set and sensor the median / max accommodation
delay and the misses; ``--json OUT`` writes every run (``sfdia-fleet/1`` documents).

Run: ``python benchmarks/fleet_study.py --model DIR [--model DIR ...] [--engines 24]`` (about
1 s a run on 2 cores: 72 runs a model at 24 engines). ``--workers N`` (a local Dask cluster of N
worker processes) or ``--scheduler ADDR`` (a running one; ``docs/fleet.md``): each engine's runs
(fault-free and every fault set, with its history) are one task of the execution layer
(:mod:`sfdia.fleet`), the model and the fault sets sent to each worker once; the figures are
those of the run in this process.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import study_fleet
from sfdia.demo.experiment import seed_mode_faults
from sfdia.evaluation.fleet import (
    EVAL_FLEET_AMBIENT_C,
    EVAL_FLEET_AMBIENT_KPA,
    EVAL_FLEET_SPREAD_BASE,
    FleetResult,
    evaluate_fleet,
    evaluation_fleet,
)
from sfdia.scheme import SchemeSettings
from sfdia.training import load_model


def fault_set(name: str) -> list:
    """FM1, FM2 (the seed's, at its onsets and H) or FM2/10: the seed's drift at a tenth of its
    slope (the ramp to H over 1000 s instead of 100 s)."""
    import dataclasses

    if name in ("FM1", "FM2"):
        return seed_mode_faults(name)
    if name == "FM2/10":
        return [dataclasses.replace(f, ramp_s=10.0 * f.ramp_s) for f in seed_mode_faults("FM2")]
    raise SystemExit(f"--faults: unknown fault set {name!r}; allowed: FM1, FM2, FM2/10")


class _OneRun:
    """A population of one run, for :func:`evaluate_fleet` (which reads only ``runs()``)."""

    def __init__(self, run) -> None:
        self.run = run

    def runs(self) -> list:
        return [self.run]


def _run_cases(shared: tuple, run) -> list:
    """One task on the cluster: the cases of one run of the population (every mode)."""
    model, st, sets, hist = shared
    return evaluate_fleet(model, st, _OneRun(run), sets, history_s=hist).cases


def fleet_on(ex, model, st, pop, sets, hist: float) -> FleetResult:
    """:func:`evaluate_fleet` with each run a task of ``ex``; the cases in the order of the
    population's runs, as in process (a run's cases depend on that run only)."""
    t0 = time.perf_counter()
    runs = pop.runs()
    got = study_fleet.run_tasks(ex, _run_cases, runs, shared=(model, st, sets, hist),
                                name=lambda run: f"run {run.label()}")
    res = FleetResult(pop, st, cases=[c for cs in got for c in cs],
                      fault_sets={k: list(v) for k, v in sets.items()}, history_s=float(hist))
    res.seconds = time.perf_counter() - t0
    return res


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def print_result(name: str, res: FleetResult) -> None:
    s = res.summary()
    print(f"\n## {name}: {s['engines']} engines, {s['runs']} runs, {s['hours']:.1f} h "
          f"({s['nominal_hours']:.1f} h fault-free), {res.seconds:.0f} s")
    print(f"false accommodations: fault-free runs {s['false_accommodations_nominal']}, fault runs "
          f"{s['false_accommodations_fault_runs']}; engines with any: "
          f"{s['engines_with_false_accommodations']}; least in-domain share "
          f"{s['in_domain_min']:.2f}")
    print("| fault | sensor | median s | max s | missed | wrongly isolated |")
    print("|---|---|---|---|---|---|")
    for mode, per in s["delays"].items():
        for sensor, d in per.items():
            med = "—" if d["median_s"] is None else f"{d['median_s']:.1f}"
            mx = "—" if d["max_s"] is None else f"{d['max_s']:.1f}"
            print(f"| {mode} | {sensor} | {med} | {mx} | {d['missed']} of {d['cases']} | "
                  f"{d['wrongly_isolated']} |")
    print("\nper run (fault-free) with false accommodations:")
    for r in res.rows():
        if r["mode"] == "nominal" and r["false_accommodations"]:
            print(f"  {r['variant']}, {r['ambient_c']:g} °C, {r['ambient_kpa']:g} kPa, "
                  f"{r['start']}: {r['false_accommodations']} ({', '.join(r['false_sensors'])}), "
                  f"in domain {r['in_domain']:.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", action="append", required=True, help="model directory (repeatable)")
    ap.add_argument("--engines", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7, help="the fleet's cycle and design seed")
    ap.add_argument("--spread-base", type=int, default=EVAL_FLEET_SPREAD_BASE,
                    help="the engines' spread seeds start here (the demo's held-out fleet: 500, "
                         "with --seed 300)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="scheme setting override for every model (repeatable)")
    ap.add_argument("--no-faults", action="store_true", help="fault-free runs only")
    ap.add_argument("--faults", default="FM1,FM2",
                    help="fault sets, comma-separated: FM1, FM2, FM2/10 (a tenth of the slope)")
    ap.add_argument("--ambient-c", type=_floats, default=EVAL_FLEET_AMBIENT_C,
                    help="ambient temperatures of the grid, comma-separated [degC]")
    ap.add_argument("--ambient-kpa", type=_floats, default=EVAL_FLEET_AMBIENT_KPA,
                    help="ambient pressures of the grid, comma-separated [kPa]")
    ap.add_argument("--starts", default="hot,cold", help="hot, cold or hot,cold")
    ap.add_argument("--stops-s", type=_floats, default=(),
                    help="warm restarts beside --starts: stops of the hot engine, comma-separated "
                         "[s] (docs/plant.md, \"Starts\"; default none)")
    ap.add_argument("--history-s", type=float, action="append", default=None,
                    help="seconds of fault-free service before each run (repeatable: one study "
                         "each; default 0, the engine's first trip)")
    ap.add_argument("--json", type=Path, default=None)
    study_fleet.add_options(ap, "each engine's runs")
    args = ap.parse_args(argv)
    from sfdia.errors import SfdiaError

    try:
        with study_fleet.layer(args, "each engine's runs") as ex:
            return _main(args, ex)
    except SfdiaError as exc:
        print(f"fleet_study: error: {exc}", file=sys.stderr)
        return 2


def _main(args, ex) -> int:
    from sfdia.cli.train import parse_settings

    pop = evaluation_fleet(args.engines, args.seed, args.ambient_c, args.ambient_kpa,
                           tuple(args.starts.split(",")), spread_base=args.spread_base,
                           stops_s=args.stops_s)
    sets = {} if args.no_faults else {k: fault_set(k) for k in args.faults.split(",")}
    docs = {}
    t0 = time.perf_counter()
    for path in args.model:
        model = load_model(path)
        st = model.settings
        if args.sets:
            st = SchemeSettings.from_dict({**st.to_dict(), **parse_settings(tuple(args.sets))})
        for hist in args.history_s or [0.0]:
            res = (evaluate_fleet(model, st, pop, sets, history_s=hist)
                   if ex.kind == "in-process" else fleet_on(ex, model, st, pop, sets, hist))
            label = Path(path).name + (f", after {hist:g} s in service" if hist else
                                       ", first trip")
            print_result(label, res)
            docs[f"{path}@{hist:g}"] = res.document(str(path))
    where = ("in process" if ex.kind == "in-process"
             else f"on {ex.workers} Dask worker(s) ({ex.kind})")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s {where}")
    if args.json is not None:
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(docs, indent=1, default=str), encoding="utf-8")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
