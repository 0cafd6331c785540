"""Warm restarts (issue 12): the same closed-loop runs started hot and after stops of the hot
engine, fault-free, on a grid of cycles × ambient temperatures × engines.

A fleet restarts warm more often than it starts hot or cold: after a stop of ``stop_s`` the
built-in engine has cooled part of the way toward the ambient (docs/plant.md, "Starts"). Each
run is a fresh scheme of the model (a first trip) on a cycle of its own seed; the same run is
repeated for every stop, so the stops alone differ. Per stop: false episodes (rising edges of
any sensor's accommodation), seconds a healthy sensor was replaced, and every run that had any.

Run: ``python benchmarks/warm_restarts.py --model DIR [--stops-s 0,1200,3600,7200] [--json OUT]``
(the grid of docs/fleet-training.md, twelfth session: 4 cycles × 3 ambients × 3 engines × 4
stops = 144 runs of 30 min, about 3 min on 2 cores at 5 Hz).
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import SfdiaError
from sfdia.evaluation.pipeline import run_plant
from sfdia.io.atomic import write_text_atomic
from sfdia.provenance import versions
from sfdia.scheme import Model
from sfdia.training import load_model

SCHEMA = "sfdia-warm-restarts/1"
CYCLES = ("whtc", "highway", "ramps", "urban")
AMBIENT_C = (-10.0, 5.0, 25.0)
ENGINES = ("aged@1+random:131", "random:132", "aged@0.5+random:133")
STOPS_S = (0.0, 1200.0, 3600.0, 7200.0)
#: the runs' cycle seeds start here (no population, soak or fleet uses them)
SEED_BASE = 9100


def study(model: Model, *, cycles=CYCLES, ambient_c=AMBIENT_C, engines=ENGINES, stops_s=STOPS_S,
          run_s: float = 1800.0, ambient_kpa: float = 95.0) -> dict[str, Any]:
    """Every run of the grid for every stop (module docstring); rows and per-stop totals."""
    rows = []
    rate = model.rate_hz
    for ci, (cyc, ta, var) in enumerate(itertools.product(cycles, ambient_c, engines)):
        for stop in stops_s:
            plant = {"cycle": cyc, "seed": SEED_BASE + ci, "ambient_c": ta,
                     "ambient_kpa": ambient_kpa, "variant": var, "duration_s": run_s,
                     **({"stop_s": float(stop)} if stop > 0 else {})}
            trace, _, tab = run_plant(model, model.settings, plant, [], rate_hz=rate,
                                      closed_loop=True)
            ae = np.asarray(trace.AE, bool)
            edges = np.diff(np.vstack([np.zeros((1, ae.shape[1]), int), ae.astype(int)]), axis=0)
            ct = tab.array(["CT_true"])[:, 0] if "CT_true" in tab.channels else None
            rows.append({
                "cycle": cyc, "cycle_seed": SEED_BASE + ci, "ambient_c": ta, "variant": var,
                "stop_s": float(stop), "coolant_start_c": None if ct is None else float(ct[0]),
                "false_episodes": int((edges == 1).sum()),
                "false_sensors": [m for m in trace.monitored
                                  if ae[:, trace.monitored_index(m)].any()],
                "replaced_s": float(ae.sum() / rate),
                "first_s": (float(trace.t[int(np.argmax(ae.any(axis=1)))] - trace.t[0])
                            if ae.any() else None)})
    totals = {f"{s:g}": {"runs": sum(r["stop_s"] == s for r in rows),
                         "false_episodes": sum(r["false_episodes"] for r in rows
                                               if r["stop_s"] == s),
                         "replaced_s": sum(r["replaced_s"] for r in rows if r["stop_s"] == s)}
              for s in stops_s}
    return {"rows": rows, "totals": totals}


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="model directory")
    ap.add_argument("--stops-s", type=_floats, default=STOPS_S,
                    help="stops of the hot engine before each run, comma-separated [s]; 0: hot")
    ap.add_argument("--run-s", type=float, default=1800.0, help="seconds per run")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if any(not (s >= 0) for s in args.stops_s) or not args.run_s > 0:
        ap.error("--stops-s must be ≥ 0 and --run-s positive")
    t0 = time.perf_counter()
    try:
        model = load_model(args.model)
        res = study(model, cycles=CYCLES, ambient_c=AMBIENT_C, engines=ENGINES,
                    stops_s=args.stops_s, run_s=args.run_s)
    except SfdiaError as exc:
        print(f"warm_restarts: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    print(f"\n## warm restarts: {args.model}, {len(res['rows'])} runs of {args.run_s:g} s, "
          f"{wall:.0f} s\n")
    print("| stop s | runs | false episodes | healthy sensor replaced s |")
    print("|---|---|---|---|")
    for s, v in res["totals"].items():
        print(f"| {s} | {v['runs']} | {v['false_episodes']} | {v['replaced_s']:.1f} |")
    bad = [r for r in res["rows"] if r["false_episodes"]]
    if bad:
        print("\nruns with false episodes:")
        for r in bad:
            print(f"  {r['cycle']}, {r['ambient_c']:g} °C, {r['variant']}, stop {r['stop_s']:g} s "
                  f"(coolant {r['coolant_start_c']:.0f} °C at the start): {r['false_episodes']} "
                  f"({', '.join(r['false_sensors'])}), first at {r['first_s']:.0f} s, "
                  f"{r['replaced_s']:.1f} s replaced")
    if args.json is not None:
        doc = {"schema": SCHEMA, "versions": versions(),
                               "python": platform.python_version(), "model": str(args.model),
                               "configuration": {"cycles": list(CYCLES),
                                                 "ambient_c": list(AMBIENT_C),
                                                 "engines": list(ENGINES),
                                                 "stops_s": list(args.stops_s),
                                                 "run_s": args.run_s, "seed_base": SEED_BASE},
               "settings": model.settings.to_dict(),
                               "wall_s": wall, **res}
        write_text_atomic(args.json, json.dumps(doc, indent=1, default=str))  # never half-written
    return 0


if __name__ == "__main__":
    sys.exit(main())
