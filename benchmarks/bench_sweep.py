"""Sweeps and the training search in process vs on a local Dask cluster (``--workers N``): wall
times, what shipping the sweep's data costs against rebuilding it on each worker, and a check
that the results are identical.

    PYTHONPATH=src python benchmarks/bench_sweep.py --workers 2            # a 1 000-case sweep
    PYTHONPATH=src python benchmarks/bench_sweep.py --workers 2 --train    # and the search

The sweep: a small model trained on the synthetic plant and a recording of ``--minutes`` at
5 Hz it has not seen; PRES, TEMP, FUELP × step and ramp × 11 amplitudes (% of range) × both
signs × 8 onsets, plus stuck at each onset and the nominal case (1 081 cases). Timed: in
process on one thread (``--workers 1``: the reference of the target, one core's work), in
process on the default threads, and on the cluster (its start timed on its own: paid once per
run, not per case). The documents are compared with their timing and provenance blocks left
out (SHA-256 of the rest).

Shipping the data: the sweep's data and model (a :class:`~sfdia.evaluation.sweep.SweepContext`)
are read or simulated once in this process and scattered to every worker once; the other way
would be each worker reading the model and the recording again (or simulating the plant again)
from the scenario. Printed: the context's pickled size, the time to scatter it to the workers,
and the time to rebuild it (load the model, read the recording) in one process.

``--train``: the search of ``sfdia train --grid full --family emran,ridge,poly2`` on the
synthetic plant at 5 Hz (5 h: 90 000 samples), in process (threads) vs on the cluster; the networks compared bit for
bit.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import pickle
import statistics
import tempfile
import time
from pathlib import Path


def digest(doc) -> str:
    from sfdia.provenance import without_run_details

    text = json.dumps(without_run_details(doc), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2,
                    help="workers of the local cluster (at least 2; the in-process figures are "
                         "measured in every run)")
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the recording")
    ap.add_argument("--onsets", type=int, default=8)
    ap.add_argument("--train", action="store_true", help="also time the training search")
    ap.add_argument("--no-sweep", action="store_true", help="only the training search")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time the sweep's three set-ups in turn this many times; medians are "
                         "printed (and every run's figures)")
    a = ap.parse_args()
    if a.repeat < 1:
        ap.error(f"--repeat: expected a number of runs >= 1, got {a.repeat}")
    if a.workers < 2:
        ap.error(f"--workers: the cluster part needs at least 2 workers, got {a.workers} (the "
                 "in-process figures, one thread and threads, are measured in every run)")

    from sfdia.cli import main as cli
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.io.formats import write_table
    from sfdia.signals import config_to_toml
    from sfdia.synthetic import synthetic_config, synthetic_table
    from sfdia.training import load_model

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
        write_table(synthetic_table(1800, 5.0, seed=21), d / "train.parquet")
        write_table(synthetic_table(600, 5.0, seed=22), d / "val.csv")
        assert cli(["train", str(d / "train.parquet"), "--val", str(d / "val.csv"), "--config",
                    str(d / "cfg.toml"), "--out", str(d / "model"), "--grid", "quick"]) == 0
        assert cli(["tune", "--model", str(d / "model"), "--val", str(d / "val.csv")]) == 0
        duration = a.minutes * 60.0  # synthetic_table takes seconds
        write_table(synthetic_table(duration, 5.0, seed=23), d / "rec.parquet")
        span = duration - 0.2
        onsets = [round(60.0 + k * (span - 180.0) / max(1, a.onsets - 1), 1)
                  for k in range(a.onsets)]
        amps = [0.5, 1, 2, 3, 5, 7.5, 10, 15, 20, 30, 50]
        (d / "sweep.toml").write_text(
            f'[data]\nfile = "{d / "rec.parquet"}"\nrate_hz = 5.0\n\n[sweep]\n'
            'sensors = ["PRES", "TEMP", "FUELP"]\nmodes = ["step", "ramp", "stuck"]\n'
            f"amplitudes_pct_range = {amps}\nonsets_s = {onsets}\nwindow_s = 120.0\n")
        model = load_model(d / "model")
        scn = load_scenario(d / "sweep.toml", names=model.config.names, ranges=model.ranges())
        if not a.no_sweep:
            sweep_bench(a, d, model, scn, len(onsets))
        if a.train:
            train_bench(d, a.workers)


def sweep_bench(a: argparse.Namespace, d: Path, model, scn, n_onsets: int) -> None:
    """The sweep in process on one thread, on the default threads and on a local cluster of
    ``a.workers``, in turn, ``a.repeat`` times: medians (and each run) of the wall times and CPU
    times; the cluster's start, the shipping of the data and the documents' digests."""
    from sfdia.evaluation.pipeline import scenario_data
    from sfdia.evaluation.sweep import SweepContext, run_sweep, warm_up
    from sfdia.fleet import executor
    from sfdia.training import load_model

    warm_up(model)
    # shipping the data: scatter once vs each worker rebuilding it
    t0 = time.perf_counter()
    data = scenario_data(load_model(d / "model"), scn)
    t_rebuild = time.perf_counter() - t0
    ctx = SweepContext(model, scn, data, None, d / "model")
    size = len(pickle.dumps(ctx))
    keys = ("in process, 1 thread", "in process, threads", f"--workers {a.workers} --processes")
    wall: dict[str, list[float]] = {k: [] for k in keys}
    cpu: dict[str, list[float]] = {"in process": [], "workers": [], "command": [], "start": [],
                                   "scatter": []}
    digests: set[str] = set()
    n_threads = cases = 0
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        c1 = time.process_time()
        one = run_sweep(model, scn, workers=1)
        wall[keys[0]].append(time.perf_counter() - t0)
        cpu["in process"].append(time.process_time() - c1)
        t0 = time.perf_counter()
        thr = run_sweep(model, scn)
        wall[keys[1]].append(time.perf_counter() - t0)
        n_threads = thr.info["timing"]["workers"]
        t0 = time.perf_counter()
        with executor(workers=a.workers, warmup=functools.partial(warm_up, model)) as ex:
            cpu["start"].append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            h = ex.client.scatter(ctx, broadcast=True, hash=False)
            h.result()
            cpu["scatter"].append(time.perf_counter() - t1)
            h.release()
            cpu0 = sum(ex.client.run(time.process_time).values())
            c0 = time.process_time()
            t1 = time.perf_counter()
            dsk = run_sweep(model, scn, executor=ex)
            wall[keys[2]].append(time.perf_counter() - t1)
            cpu["workers"].append(sum(ex.client.run(time.process_time).values()) - cpu0)
            cpu["command"].append(time.process_time() - c0)
        cases = one.info["timing"]["cases"]
        digests |= {digest(r.document()) for r in (one, thr, dsk)}
    med = {k: statistics.median(v) for k, v in (wall | cpu).items()}
    ref, t_d = med[keys[0]], med[keys[2]]
    print(f"sweep: {cases} cases on {a.minutes:g} min at 5 Hz ({n_onsets} onsets, window 120 s); "
          f"medians of {a.repeat} run(s) in turn")
    for k in keys:
        label = k.replace("threads", f"{n_threads} threads") if k == keys[1] else k
        runs = ", ".join(f"{x:.2f}" for x in wall[k]) if a.repeat > 1 else ""
        print(f"  {label:<24}: {med[k]:7.2f} s  ({cases / med[k]:6.1f} cases/s)"
              + (f"  (runs: {runs})" if runs else ""))
    print(f"  cluster start           : {med['start']:7.2f} s (once per run)")
    print(f"  CPU time                : in process {med['in process']:.2f} s; on the cluster "
          f"{med['workers']:.2f} s in the workers + {med['command']:.2f} s in this process (with "
          f"the scheduler's thread)")
    print(f"  target                  : {t_d:.2f} s <= 1.1 x {ref:.2f} / {a.workers} = "
          f"{1.1 * ref / a.workers:.2f} s: {t_d <= 1.1 * ref / a.workers}")
    if a.repeat > 1:
        ratios = ", ".join(f"{c / (o / a.workers):.2f}" for c, o in zip(wall[keys[2]], wall[keys[0]],
                                                                          strict=True))
        print(f"  run by run              : cluster / (1 thread / {a.workers}) = {ratios}")
    print(f"  shared data             : {size / 1e6:.2f} MB pickled; scatter to "
          f"{a.workers} workers {med['scatter'] * 1e3:.0f} ms; rebuild (model + recording) "
          f"{t_rebuild * 1e3:.0f} ms per worker")
    print(f"  documents identical     : {len(digests) == 1} ({next(iter(digests))[:16]})")


def train_bench(d: Path, workers: int) -> None:
    from sfdia.fleet import executor
    from sfdia.io.formats import write_table
    from sfdia.io.load import load_many
    from sfdia.scheme.model import Feature
    from sfdia.signals import load_config
    from sfdia.synthetic import synthetic_table
    from sfdia.training import SearchGrid, train

    write_table(synthetic_table(18000, 5.0, seed=41), d / "tr.parquet")
    write_table(synthetic_table(6000, 5.0, seed=42), d / "va.parquet")
    cfg = load_config(str(d / "cfg.toml"))
    tr = load_many([str(d / "tr.parquet")], cfg, 5.0)
    va = load_many([str(d / "va.parquet")], cfg, 5.0)
    kw = {"features": [Feature("LOAD", 60.0)], "grid": SearchGrid(),
          "families": ("emran", "ridge", "poly2")}
    t0 = time.perf_counter()
    a = train(tr, va, cfg, **kw)
    t_in = time.perf_counter() - t0
    t0 = time.perf_counter()
    with executor(workers=workers) as ex:
        t_start = time.perf_counter() - t0
        t1 = time.perf_counter()
        b = train(tr, va, cfg, executor=ex, **kw)
        t_d = time.perf_counter() - t1
    same = all(x.tobytes() == y.tobytes() for ea, eb in zip(
        a.model.residual + a.model.approximation, b.model.residual + b.model.approximation,
        strict=True) for x, y in zip(ea.state().values(), eb.state().values(), strict=True))
    fits = len(a.reports) * len(a.reports[0].grid)
    print(f"training search: {fits} candidate fits, {len(tr)} training samples at 5 Hz")
    print(f"  in process (threads)    : {t_in:7.2f} s")
    print(f"  --workers {workers}              : {t_d:7.2f} s (+ {t_start:.1f} s to start the "
          f"cluster); speed-up {t_in / t_d:.2f} x")
    print(f"  networks identical      : {same}")


if __name__ == "__main__":  # the workers are spawned: this module is imported again in each
    main()
