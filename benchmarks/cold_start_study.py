"""Cold starts on the built-in engine: the table of docs/scheme.md, "Cold starts".

The obvious path — ``sfdia simulate --cycle training`` / ``--cycle validation`` with the default
generators (their runs start cold after a soak now and then), then ``sfdia train`` — calibrates
the coolant temperature's thresholds on data that contain warm-ups. This study trains on such data
(2 h of the training cycle and 40 min of validation, seed 0, 5 Hz, 101.3 kPa; the generators'
ambient schedule, −6…35 °C at the cold starts) and compares

* ``hot``: the workaround, the same cycles without their soak events (``--hot``), static inputs;
* ``static``: the obvious path on the cold-start data, static inputs (the seed's);
* ``load``: the demo's load-history inputs (VTS@lp30s/120s/300s, RPM@lp120s), feature search;
* ``warm-up``: ``--warmup-inputs`` (:func:`sfdia.training.robust.warmup_features`: OT and CT low-
  passed at 10 s and 60 s, CT's residual estimator with its own history), feature search;
* ``warm-up+load``: both sets of history inputs,

each with the calibrations ``ours`` (the default), ``robust``, ``robust`` with a T_slow schedule
on the estimate's activity (4 bins, CT alone or every sensor), and ``robust`` calibrated on the
warm engine only (the warm-ups of :func:`~sfdia.training.robust.find_warmups` masked).

Every model is evaluated, open loop (the scheme replays a fault-free run with the failure added;
online learning and accommodation on, the model's settings), on a WHTC at 10 Hz, 25 °C, seed 3,
(a) starting cold (soaked at 25 °C: CT 26 °C at the start, 39 °C at 300 s, 82 °C from about
900 s) and (b) starting hot. Columns: false accommodations on the fault-free run; accommodation
delay [s] of steps of 25 % of the cold-start validation range (BP 45.5 kPa, CT 23.8 °C, FP 35.7
kPa, the same amplitudes for every row) at 300 s (cold run: during the warm-up) and 1400 s (warm);
a CT step of 6 °C and a CT ramp of 23.8 °C over 300 s on the warm engine. ``—``: not accommodated
by the end of the run. For the ``ours`` calibration of each model the fault-free runs and the CT
step in the warm-up are repeated closed loop (the EMS reads the validated vector).

Run: ``python benchmarks/cold_start_study.py [--only static,load] [--json OUT] [--workers N |
--scheduler ADDRESS]`` (about 80 s on 2 cores; the data are simulated on the fly, about 10 s).
``--workers`` / ``--scheduler`` (``docs/fleet.md``): each set-up's fit is a task of the execution
layer of ``sfdia.fleet``, then each row (a calibration with its runs) and each set-up's notes;
the data are simulated here and sent to every worker once; the figures are those of the run in
this process (the JSON minus its ``timing`` and ``provenance`` blocks).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import study_fleet
from sfdia.errors import SfdiaError
from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.io.atomic import write_text_atomic
from sfdia.io.table import Table
from sfdia.plant import EngineSimulator, make_cycle
from sfdia.scheme import Feature, Model, Scheme
from sfdia.signals import load_config
from sfdia.training import SearchGrid, train, tune
from sfdia.training.robust import (
    activity,
    find_warmups,
    warmup_features,
    warmup_mask,
    warmup_peaks,
)

CFG = load_config("hdde9")
NAMES = CFG.names
DATA_RATE, RUN_RATE = 5.0, 10.0
TRAIN_S, VAL_S = 7200.0, 2400.0
LOAD = ("VTS@lp30s", "VTS@lp120s", "VTS@lp300s", "RPM@lp120s")
#: one EMRAN grid point (as tests/evaluation/test_closed_loop.py): the study compares inputs and
#: calibrations, not the hyper-parameter search
GRID = SearchGrid.single(0.05, 0.2, 0.6)
T_WARMUP, T_WARM = 300.0, 1400.0


def simulate(hot: bool, train_s: float = TRAIN_S, val_s: float = VAL_S) -> tuple[Table, Table]:
    out = []
    for name, dur in (("training", train_s), ("validation", val_s)):
        cyc = make_cycle(name, seed=0, duration_s=dur)
        if hot:
            cyc = dataclasses.replace(cyc, soak_s=())
        out.append(EngineSimulator(cyc, rate_hz=DATA_RATE, seed=0, ambient_kpa=101.3).run())
    return out[0], out[1]


def whtc(cold: bool) -> Table:
    return EngineSimulator("whtc", rate_hz=RUN_RATE, seed=3, cold_start=cold).run()


def fit(tr: Table, va: Table, features: list[Feature], own: str = "none", n_jobs: int = 2
        ) -> Model:
    """``n_jobs``: threads of the candidate fits (the same networks whatever their number)."""
    return train(tr, va, CFG, rate_hz=DATA_RATE, features=features, grid=GRID,
                 feature_search=bool(features), own_history=own, n_jobs=n_jobs).model


def faults(amp: dict[str, float]) -> list[tuple[str, Fault]]:
    out = []
    for s in ("CT", "BP", "FP"):
        for t0 in (T_WARMUP, T_WARM):
            out.append((f"{s}@{t0:g}", Fault(s, "step", t0, amplitude=amp[s])))
    out.append(("CT6@1400", Fault("CT", "step", T_WARM, amplitude=6.0)))
    out.append(("CTramp@1000", Fault("CT", "ramp", 1000.0, amplitude=amp["CT"], ramp_s=300.0)))
    return out


def evaluate(model: Model, runs: dict[str, Table], amp: dict[str, float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for cond, tab in runs.items():
        S0, t = tab.array(NAMES), tab.t
        truth = tab.array([f"{n}_true" for n in NAMES])
        m = run_metrics(Scheme(model, model.settings, rate_hz=RUN_RATE).run(S0, t), [], truth)
        row: dict[str, Any] = {"false": [(d["sensor"], d["start_s"])
                                         for d in m["false_accommodations"]]}
        for key, f in faults(amp):
            S = inject(t, S0, NAMES, [f], seed=0)
            mm = run_metrics(Scheme(model, model.settings, rate_hz=RUN_RATE).run(S, t), [f],
                             truth)
            row[key] = mm["faults"][0]["accommodated_s"]
        out[cond] = row
    return out


def closed_loop(model: Model, amp: float) -> dict[str, Any]:
    """The check in the loop (the EMS reads the validated vector): false accommodations on the
    fault-free WHTC, cold and hot, and the delay of the CT step at 300 s of the cold one."""
    from sfdia.evaluation.pipeline import run_plant

    out: dict[str, Any] = {}
    for cond in ("cold", "hot"):
        plant = {"cycle": "whtc", "seed": 3, "cold_start": cond == "cold"}
        trace, truth, _ = run_plant(model, model.settings, plant, [], rate_hz=RUN_RATE)
        out[f"false {cond}"] = len(run_metrics(trace, [], truth)["false_accommodations"])
    f = Fault("CT", "step", T_WARMUP, amplitude=amp)
    trace, truth, _ = run_plant(model, model.settings, {"cycle": "whtc", "seed": 3,
                                                        "cold_start": True}, [f],
                                rate_hz=RUN_RATE)
    out["CT@300 cold"] = run_metrics(trace, [f], truth)["faults"][0]["accommodated_s"]
    return out


def calibrations(model_key: str) -> list[tuple[str, dict[str, Any]]]:
    cals: list[tuple[str, dict[str, Any]]] = [("ours", {"method": "ours"}),
                                              ("robust", {"method": "robust"})]
    if model_key in ("static", "warm-up", "warm-up+load"):
        cals.append(("robust, CT schedule 4", {"method": "robust", "schedule_bins": {"CT": 4}}))
        cals.append(("robust, schedule 4", {"method": "robust", "schedule_bins": 4}))
    if model_key == "static":
        cals.append(("robust, warm only", {"method": "robust", "warm_only": True}))
    return cals


def _d(x: float | None) -> str:
    return "—" if x is None else f"{x:.1f}"


def print_table(rows: list[dict[str, Any]]) -> None:
    head = ("inputs", "calibration", "CT T_slow", "false cold", "false hot",
            "CT 300 cold", "CT 1400 cold", "CT 300 hot", "BP 300 cold", "BP 1400 cold",
            "FP 300 cold", "FP 1400 cold", "BP 300 hot", "FP 300 hot", "CT 6° hot",
            "CT ramp hot")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        c, h = r["cold"], r["hot"]
        cells = [r["inputs"], r["calibration"], f"{r['T_slow_CT']:.2f}", str(len(c["false"])),
                 str(len(h["false"])), _d(c["CT@300"]), _d(c["CT@1400"]), _d(h["CT@300"]),
                 _d(c["BP@300"]), _d(c["BP@1400"]), _d(c["FP@300"]), _d(c["FP@1400"]),
                 _d(h["BP@300"]), _d(h["FP@300"]), _d(h["CT6@1400"]), _d(h["CTramp@1000"])]
        print("| " + " | ".join(cells) + " |")


@dataclass
class Data:
    """What every set-up uses: the simulated training and validation data (with and without
    their cold starts), the two WHTC runs, the step amplitudes and the warm-ups found."""

    tr: Table
    va: Table
    trh: Table
    vah: Table
    runs: dict[str, Table]
    amp: dict[str, float]
    wu_tr: list[Any]
    wu_va: list[Any]
    simulated_s: float = 0.0

    @property
    def warm_only(self) -> np.ndarray:
        return ~warmup_mask(self.va, self.wu_va)


def prepare(train_s: float = TRAIN_S, val_s: float = VAL_S) -> Data:
    """The study's data (``train_s`` / ``val_s`` of the training / validation cycles)."""
    t0 = time.perf_counter()
    tr, va = simulate(False, train_s, val_s)
    trh, vah = simulate(True, train_s, val_s)
    runs = {"cold": whtc(True), "hot": whtc(False)}
    amp = {n: 0.25 * float(np.nanmax(va.array([n])) - np.nanmin(va.array([n])))
           for n in ("BP", "CT", "FP")}
    return Data(tr, va, trh, vah, runs, amp, find_warmups(tr, CFG), find_warmups(va, CFG),
                time.perf_counter() - t0)


def setups(d: Data) -> dict[str, tuple[bool, list[Feature], str]]:
    """The models: key → (trained on the data without cold starts, inputs, own history)."""
    wfeat = warmup_features(d.wu_tr, CFG)
    return {
        "hot": (True, [], "none"),
        "static": (False, [], "none"),
        "load": (False, [Feature.parse(f) for f in LOAD], "none"),
        "warm-up": (False, wfeat, "residual"),
        "warm-up+load": (False, [Feature.parse(f) for f in LOAD] + wfeat, "residual"),
    }


def fit_task(shared: tuple[Data, int], item: tuple[str, tuple[bool, list[Feature], str]]
             ) -> Model:
    """A task: one set-up's model trained; ``shared`` = (data, threads of the candidate
    fits)."""
    d, n_jobs = shared
    _key, (hot, feats, own) = item
    return fit(d.trh if hot else d.tr, d.vah if hot else d.va, feats, own, n_jobs)


def row_task(shared: tuple[Data, dict[str, Model]],
             item: tuple[str, bool, str, dict[str, Any]]) -> dict[str, Any]:
    """A task: one row of the table, ``item`` = (set-up, whether it was trained on the data
    without cold starts, calibration, its options): the model's thresholds calibrated so (on
    the validation data it was trained with), then the open-loop runs (and for ``ours`` the
    closed loop)."""
    d, models = shared
    key, hot, cal, kw = item
    kw = dict(kw)
    mask = d.warm_only if kw.pop("warm_only", False) else None
    model = copy.copy(models[key])  # the same networks, these thresholds
    ict = model.monitored.index("CT")
    model.thresholds = tune(model, d.vah if hot else d.va, mask=mask, **kw).thresholds
    r = {"inputs": key, "calibration": cal, "T_slow_CT": float(model.thresholds.T_slow[ict]),
         "T_slow": dict(zip(model.monitored, map(float, model.thresholds.T_slow), strict=True)),
         **evaluate(model, d.runs, d.amp)}
    if cal == "ours":
        r["closed_loop"] = closed_loop(model, d.amp["CT"])
    return r


def notes_task(shared: tuple[Data, dict[str, Model]], key: str) -> dict[str, Any]:
    """A task: the notes on one set-up's model (its CT inputs, CT's largest slow residual in
    and out of the warm-ups; for ``static`` why an activity schedule cannot single out the
    warm-up). Its own notes under ``key``, the others beside."""
    d, models = shared
    model = models[key]
    ict = model.monitored.index("CT")
    out: dict[str, Any] = {key: {"CT_residual_inputs": model.residual_inputs[ict]}}
    if key != "hot":
        peaks = {p["sensor"]: p for p in warmup_peaks(model, d.va, d.wu_va)}["CT"]
        out[key]["CT_max_slow_warmup"] = peaks["max_slow_warmup"]
        out[key]["CT_max_slow_warm"] = peaks["max_slow_warm"]
    if key == "static":
        # why an activity schedule cannot single out the warm-up: act is the low-passed
        # change of the estimate per sample, which sensor noise dominates
        from sfdia.scheme import Thresholds

        va = d.va
        inf = Thresholds(np.full(3, np.inf), np.full(3, np.inf))
        trc = Scheme(model, model.settings.with_(online_learning=False, accommodation=False),
                     inf).run(va.array(NAMES), va.t)
        act = activity(trc.G[:, ict], math.exp(-1.0 / (model.settings.activity_tau_s
                                                     * DATA_RATE)))
        inside = warmup_mask(va, [w for w in d.wu_va if w.sensor == "CT"])
        out["act_CT_warmup_mean"] = float(act[inside].mean())
        out["act_CT_warm_mean"] = float(act[~inside & (va.t > 30)].mean())
        ct = va.array(["CT"])[:, 0]
        out["CT_rise_per_sample_warmup"] = float(np.nanmean(np.diff(ct[inside])))
    return out


def run_study(d: Data, ex: Any = None, only: list[str] | None = None
              ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every set-up (``only``: those) trained, calibrated and run: (rows of the table, notes).
    ``ex`` (:mod:`sfdia.fleet`): the fits, then the rows and notes, as its tasks; the results
    are those of the run in this process."""
    keys = [(k, v) for k, v in setups(d).items() if not only or k in only]
    cluster = study_fleet.on_cluster(ex)
    fitted = study_fleet.run_tasks(ex, fit_task, keys, shared=(d, 1 if cluster else 2),
                                   name=lambda it: f"set-up {it[0]}: fit")
    models = {k: m for (k, _), m in zip(keys, fitted, strict=True)}
    items: list[Any] = []
    for k, (hot, _, _) in keys:
        items += [("row", (k, hot, cal, kw)) for cal, kw in calibrations(k)]
        items.append(("notes", k))
    got = study_fleet.run_tasks(ex, _part, items, shared=(d, models),
                                name=lambda it: f"set-up {it[1][0] if it[0] == 'row' else it[1]}"
                                                f": {it[1][1] if it[0] == 'row' else 'notes'}")
    rows = [v for (kind, _), v in zip(items, got, strict=True) if kind == "row"]
    notes: dict[str, Any] = {}
    for (kind, _), v in zip(items, got, strict=True):
        if kind == "notes":
            notes.update(v)
    return rows, notes


def _part(shared: tuple[Data, dict[str, Model]], item: tuple[str, Any]) -> Any:
    kind, arg = item
    return row_task(shared, arg) if kind == "row" else notes_task(shared, arg)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    ap.add_argument("--only", default=None,
                    help="comma-separated set-ups (hot, static, load, warm-up, warm-up+load)")
    study_fleet.add_options(ap, "the set-ups' fits and rows")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    only = args.only.split(",") if args.only else None
    if only and not set(only) <= {"hot", "static", "load", "warm-up", "warm-up+load"}:
        ap.error(f"--only: unknown set-up in {args.only!r} (hot, static, load, warm-up, "
                 "warm-up+load)")
    try:
        # the layer first: a bad --workers or an unreachable scheduler stops before the work
        with study_fleet.layer(args, "the set-ups' fits and rows") as ex:
            d = prepare()
            print(f"data simulated in {d.simulated_s:.0f} s; warm-ups in the training data: "
                  f"{len(d.wu_tr)}, validation: "
                  + "; ".join(w.describe("degC") for w in d.wu_va))
            print("step amplitudes (25 % of the cold-start validation range): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in d.amp.items()), flush=True)
            rows, notes = run_study(d, ex, only)
            execution = study_fleet.execution(ex)
    except SfdiaError as exc:
        print(f"cold_start_study: error: {exc}", file=sys.stderr)
        return 2
    for r in rows:
        print(f"  {r['inputs']:13s} {r['calibration']:22s} CT T_slow {r['T_slow_CT']:6.2f}  "
              f"false cold/hot {len(r['cold']['false'])}/{len(r['hot']['false'])}", flush=True)
    print()
    print_table(rows)
    print("\nclosed loop (EMS on the validated vector), calibration ours:")
    for r in rows:
        if "closed_loop" in r:
            c = r["closed_loop"]
            print(f"  {r['inputs']:13s} false cold {c['false cold']}, false hot {c['false hot']}, "
                  f"CT step at 300 s of the cold run: {_d(c['CT@300 cold'])} s")
    print()
    for key, n in notes.items():
        print(f"{key}: {n}")
    total = time.perf_counter() - t_start
    print(f"\ntotal {total:.0f} s")
    if args.json:
        write_text_atomic(args.json, json.dumps(
            {"rows": rows, "notes": notes, "amplitudes": d.amp,
             "provenance": {"execution": execution}, "timing": {"seconds": total}}, indent=1))
    return 0


if __name__ == "__main__":
    import cold_start_study  # the tasks travel to the workers by this name, not as __main__'s

    sys.exit(cold_start_study.main())
