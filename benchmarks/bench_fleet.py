"""``sfdia validate`` in process vs on a local Dask cluster (``--workers N``): wall time of the
same fleet of logs, and a check that the outputs are identical.

    PYTHONPATH=src python benchmarks/bench_fleet.py --logs 40 --minutes 10 --workers 2

Synthetic plant logs at 5 Hz and a small model trained on the same plant, in a temporary folder.
The cluster's start (worker processes, imports, the compiled kernels loaded by the warm-up) is
timed on its own and left out of the throughput: it is paid once per run, not per log. With
``--workers`` ≥ 2 the fleet also runs on one worker: the layer's own cost per task (one worker
against the loop in process) and the speed-up of N workers over one.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=40)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of each log")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1,
                    help="run the set-ups in turn this many times; medians are printed")
    ap.add_argument("--one-log-per-task", action="store_true",
                    help="on the cluster too, one task per log (sfdia validate batches a few)")
    a = ap.parse_args()
    if a.repeat < 1 or a.logs < 1 or a.workers < 1 or not a.minutes > 0:
        ap.error(f"expected --repeat, --logs, --workers >= 1 and --minutes > 0, got "
                 f"{a.repeat}, {a.logs}, {a.workers}, {a.minutes:g}")

    from sfdia.cli import main as cli
    from sfdia.evaluation.apply import model_identity
    from sfdia.evaluation.fleet_validate import (
        LogJob,
        ValidateSpec,
        batched,
        remember_model,
        validate_logs,
        warmup,
    )
    from sfdia.fleet import executor
    from sfdia.io.formats import read_table, write_table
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
        n = int(a.minutes * 60 * 5)
        logs = []
        for i in range(a.logs):
            p = d / "logs" / f"log{i:04d}.parquet"
            write_table(synthetic_table(n, 5.0, seed=1000 + i), p)
            logs.append(p)
        model = load_model(d / "model")
        spec = ValidateSpec(str(d / "model"), model_identity(d / "model"), model.config,
                            model.rate_hz)
        remember_model(spec, model)
        fn = functools.partial(validate_logs, spec)

        def tasks(out: str, workers: int | None = None):
            """One per log in process; on a cluster batched as ``sfdia validate`` does."""
            jobs = [LogJob(i, p, d / out / f"{p.stem}.validated.parquet")
                    for i, p in enumerate(logs)]
            if workers and not a.one_log_per_task:
                return batched(jobs, workers)
            return [(j,) for j in jobs]

        warmup(spec)

        def in_process() -> float:
            t0 = time.perf_counter()
            with executor() as ex:
                assert all(o.ok for o in ex.map_unordered(fn, tasks("a")))
            return time.perf_counter() - t0

        def on_cluster(workers: int, out: str) -> tuple[float, float]:
            """(start, run) seconds of the fleet on a local cluster of ``workers`` workers."""
            t0 = time.perf_counter()
            with executor(workers=workers, warmup=functools.partial(warmup, spec),
                          cluster=True) as ex:
                t_start = time.perf_counter() - t0
                t1 = time.perf_counter()
                assert all(o.ok for o in ex.map_unordered(fn, tasks(out, workers)))
                return t_start, time.perf_counter() - t1

        # the three set-ups in turn, --repeat times, medians: on a shared machine the speed of
        # a core drifts over minutes, and side by side in turn each set-up sees the same drift
        runs: dict[str, list[float]] = {"in": [], "start1": [], "one": [], "start": [], "run": []}
        for _ in range(a.repeat):
            runs["in"].append(in_process())
            if a.workers > 1:  # one worker: the layer's own cost against the loop in process
                s1, o1 = on_cluster(1, "c")
                runs["start1"].append(s1)
                runs["one"].append(o1)
            s, r = on_cluster(a.workers, "b")
            runs["start"].append(s)
            runs["run"].append(r)
        med = {k: statistics.median(v) if v else float("nan") for k, v in runs.items()}
        t_in, t_start1, t_one, t_start, t_run = (med[k] for k in
                                                 ("in", "start1", "one", "start", "run"))
        same = all(read_table(d / "a" / f"{p.stem}.validated.parquet").frame.equals(
            read_table(d / o / f"{p.stem}.validated.parquet").frame)
            for p in logs for o in (("b", "c") if a.workers > 1 else ("b",)))

    hours = a.logs * a.minutes / 60
    print(f"{a.logs} logs of {a.minutes:g} min at 5 Hz ({hours:g} h of recording); on the cluster "
          f"{len(tasks('x', a.workers))} tasks; medians of {a.repeat} run(s) in turn")
    if a.repeat > 1:
        print("  each run, s: " + "; ".join(f"{k} " + ", ".join(f"{x:.2f}" for x in v)
                                          for k, v in runs.items() if v))
    print(f"in process        : {t_in:7.2f} s  ({a.logs / t_in:6.2f} logs/s, "
          f"{hours * 3600 / t_in:7.0f} x real time)")
    print(f"--workers {a.workers:<2}      : {t_run:7.2f} s  ({a.logs / t_run:6.2f} logs/s, "
          f"{hours * 3600 / t_run:7.0f} x real time) + {t_start:.1f} s to start the cluster")
    if a.workers > 1:
        print(f"--workers 1       : {t_one:7.2f} s  ({a.logs / t_one:6.2f} logs/s) + "
              f"{t_start1:.1f} s to start; the layer's cost per log against in process: "
              f"{100.0 * (t_one - t_in) / t_in:+.1f} % ({1e3 * (t_one - t_in) / a.logs:+.1f} ms)")
        print(f"speed-up {a.workers} / 1 workers: {t_one / t_run:.2f} x")
    print(f"speed-up          : {t_in / t_run:.2f} x (with the start: {t_in / (t_run + t_start):.2f} x)")
    print(f"outputs identical : {same}")


if __name__ == "__main__":  # the workers are spawned: this module is imported again in each
    main()
