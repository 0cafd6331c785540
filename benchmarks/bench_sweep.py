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
    a = ap.parse_args()
    if a.workers < 2:
        ap.error(f"--workers: the cluster part needs at least 2 workers, got {a.workers} (the "
                 "in-process figures, one thread and threads, are measured in every run)")

    from sfdia.cli import main as cli
    from sfdia.evaluation.pipeline import scenario_data
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.evaluation.sweep import SweepContext, run_sweep, warm_up
    from sfdia.fleet import executor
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
        out = {}
        if not a.no_sweep:
            warm_up(model)
            t0 = time.perf_counter()
            c1 = time.process_time()
            one = run_sweep(model, scn, workers=1)
            cpu_one = time.process_time() - c1
            out["in process, 1 thread"] = (time.perf_counter() - t0, one)
            t0 = time.perf_counter()
            thr = run_sweep(model, scn)
            out[f"in process, {thr.info['timing']['workers']} threads"] = (
                time.perf_counter() - t0, thr)

            # shipping the data: scatter once vs each worker rebuilding it
            t0 = time.perf_counter()
            m2 = load_model(d / "model")
            data = scenario_data(m2, scn)
            t_rebuild = time.perf_counter() - t0
            ctx = SweepContext(model, scn, data, None, d / "model")
            size = len(pickle.dumps(ctx))

            t0 = time.perf_counter()
            with executor(workers=a.workers, warmup=functools.partial(warm_up, model)) as ex:
                t_start = time.perf_counter() - t0
                t1 = time.perf_counter()
                h = ex.client.scatter(ctx, broadcast=True, hash=False)
                h.result()
                t_scatter = time.perf_counter() - t1
                h.release()
                cpu0 = sum(ex.client.run(time.process_time).values())
                c0 = time.process_time()
                t1 = time.perf_counter()
                dsk = run_sweep(model, scn, executor=ex)
                out[f"--workers {a.workers} --processes"] = (time.perf_counter() - t1, dsk)
                cpu_w = sum(ex.client.run(time.process_time).values()) - cpu0
                cpu_c = time.process_time() - c0
            cases = one.info["timing"]["cases"]
            ref = out["in process, 1 thread"][0]
            print(f"sweep: {cases} cases on {a.minutes:g} min at 5 Hz "
                  f"({len(onsets)} onsets, window 120 s)")
            for k, (t, r) in out.items():
                print(f"  {k:<24}: {t:7.2f} s  ({cases / t:6.1f} cases/s)  {digest(r.document())[:16]}")
            t_d = out[f"--workers {a.workers} --processes"][0]
            print(f"  cluster start           : {t_start:7.2f} s (once per run)")
            print(f"  CPU time                : in process {cpu_one:.2f} s; on the cluster "
                  f"{cpu_w:.2f} s in the workers + {cpu_c:.2f} s in this process (with the "
                  f"scheduler's thread)")
            print(f"  target                  : {t_d:.2f} s <= 1.1 x {ref:.2f} / {a.workers} = "
                  f"{1.1 * ref / a.workers:.2f} s: {t_d <= 1.1 * ref / a.workers}")
            print(f"  shared data             : {size / 1e6:.2f} MB pickled; scatter to "
                  f"{a.workers} workers {t_scatter * 1e3:.0f} ms; rebuild (model + recording) "
                  f"{t_rebuild * 1e3:.0f} ms per worker")
            print(f"  documents identical     : "
                  f"{len({digest(r.document()) for _, r in out.values()}) == 1}")
        if a.train:
            train_bench(d, a.workers)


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
