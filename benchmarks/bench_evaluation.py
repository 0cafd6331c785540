"""Failure injection and evaluation: how long the pieces around a scheme run take.

Run: python benchmarks/bench_evaluation.py

No target in the issue for these blocks; they must stay small next to the scheme itself
(>= 100 000 samples/s in batch replay, a streaming step <= 50 µs p99). Also ``sfdia validate``'s
core, a model applied to a recording (``sfdia.evaluation.apply.validate_table``).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sfdia.evaluation import build_result, write_result
from sfdia.evaluation.plots import write_plots
from sfdia.evaluation.trace import SchemeTrace
from sfdia.faults import Fault, FaultInjector, inject

NAMES = ["AT", "BP", "OP", "OT", "CT", "FP", "BT", "RPM", "VTS"]
MON = ["BP", "CT", "FP"]
FAULTS = [
    Fault("BP", "step", 200.0, amplitude=107.085),
    Fault("CT", "intermittent", 320.0, amplitude=5.63),
    Fault("FP", "ramp", 600.0, amplitude=87.534),
    Fault("OP", "noise", 100.0, amplitude=5.0, end_s=900.0),
    Fault("BT", "spike", 50.0, amplitude=10.0, period_s=7.0),
    Fault("VTS", "stuck", 700.0, end_s=800.0),
]


def best(fn, repeat: int = 5) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    rng = np.random.default_rng(0)
    n = 65_000  # the seed's 3.6 h of training data at 5 Hz
    t = np.arange(n) / 5.0
    y = rng.standard_normal((n, len(NAMES))) + 100.0
    dt = best(lambda: inject(t, y, NAMES, FAULTS, seed=1))
    print(f"inject, {len(FAULTS)} faults, {n} samples x {len(NAMES)} sensors: {dt * 1e3:.1f} ms "
          f"({n / dt:,.0f} samples/s)")

    inj = FaultInjector(FAULTS, NAMES, seed=1)
    m = 20_000
    lat = np.empty(m)
    for j in range(m):
        t0 = time.perf_counter()
        inj.apply(t[j], y[j])
        lat[j] = time.perf_counter() - t0
    print(f"FaultInjector.apply, {len(FAULTS)} faults: median {np.median(lat) * 1e6:.1f} us, "
          f"p99 {np.percentile(lat, 99) * 1e6:.1f} us")

    # A 30-minute run at 10 Hz, as the contract's example result.
    n = 18_000
    t = np.arange(n) / 10.0
    k = len(MON)
    S = rng.standard_normal((n, len(NAMES))) + 100.0
    AE = np.zeros((n, k), bool)
    AE[2014:, 0] = True
    tr = SchemeTrace(t, NAMES, MON, S, S.copy(), S[:, [1, 4, 5]], S[:, [1, 4, 5]],
                     np.zeros((n, k)), np.zeros((n, k)), np.zeros((n, k)), ~AE, AE, AE.copy(),
                     np.ones(n, bool), np.ones(k), np.ones(k), np.ones(k))
    dt = best(lambda: build_result(tr, FAULTS, S))
    print(f"metrics + result dict, {n} samples, {len(FAULTS)} faults: {dt * 1e3:.1f} ms")
    with tempfile.TemporaryDirectory() as d:
        res = build_result(tr, FAULTS, S)
        dt = best(lambda: write_result(Path(d) / "r.json", res))
        print(f"write result JSON: {dt * 1e3:.2f} ms")
        t0 = time.perf_counter()
        paths = write_plots(tr, Path(d) / "plots", true_values=S, faults=FAULTS)
        dt = time.perf_counter() - t0
        print(f"plots: {len(paths)} PNGs in {dt:.2f} s ({dt / len(paths):.2f} s each)")

    # sfdia validate's core: a model applied to a 2-hour recording at 5 Hz, and its output table
    from sfdia.evaluation.apply import validate_table
    from sfdia.io.formats import write_table
    from sfdia.synthetic import synthetic_config, synthetic_table
    from sfdia.training import SearchGrid, train, tune

    cfg = synthetic_config()
    res = train(synthetic_table(3600, 5.0, seed=21), synthetic_table(900, 5.0, seed=22), cfg,
                grid=SearchGrid.single(0.05, 0.2, 0.6))
    model = res.model
    model.thresholds = tune(model, synthetic_table(900, 5.0, seed=22)).thresholds
    log = synthetic_table(7200, 5.0, seed=23)
    validate_table(model, log)  # compile
    dt = best(lambda: validate_table(model, log), repeat=3)
    print(f"validate_table, {len(log)} samples x {len(cfg.names)} sensors: {dt:.2f} s "
          f"({len(log) / dt:,.0f} samples/s)")
    out = validate_table(model, log).table
    with tempfile.TemporaryDirectory() as d:
        dt = best(lambda: write_table(out, Path(d) / "v.parquet"), repeat=3)
        print(f"write the validated table ({len(out.frame.columns)} columns) as Parquet: "
              f"{dt:.2f} s")

    # sfdia validate over CAN logs, end to end
    fleet(model_hd())


def model_hd():
    """A small model of the built-in engine (hdde9: sensors with J1939 SPNs)."""
    from sfdia.plant import EngineSimulator
    from sfdia.signals import load_config
    from sfdia.training import SearchGrid, train, tune

    tr = EngineSimulator("training", rate_hz=5.0, seed=1, ambient_kpa=101.3,
                         duration_s=1800).run()
    va = EngineSimulator("validation", rate_hz=5.0, seed=2, ambient_kpa=101.3,
                         duration_s=600).run()
    res = train(tr, va, load_config("hdde9"), grid=SearchGrid.single(0.05, 0.2, 0.6))
    res.model.thresholds = tune(res.model, va).thresholds
    return res.model


def _bus_log(path: Path, seed: int, minutes: float, filler_fps: int) -> int:
    """A candump log of the built-in engine's bus with ``filler_fps`` frames/s of other traffic
    (a real J1939 bus carries far more than the engine's six groups); returns its frame count."""
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    class Keep:
        def __init__(self) -> None:
            self.msgs: list = []

        def send(self, msg, timeout=None) -> None:
            self.msgs.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

        def recv(self, timeout=None):
            return None

    k = Keep()
    sim = EngineSimulator("whtc", rate_hz=10.0, seed=seed, ambient_kpa=101.3,
                          duration_s=60.0 * minutes)
    EngineBus(sim, k, speed=None, t0=1_700_000_000.0).run()
    rng = np.random.default_rng(seed)
    n = int(filler_fps * 60.0 * minutes)
    tf = 1_700_000_000.0 + np.sort(rng.random(n)) * 60.0 * minutes
    ids = rng.choice([0x18FEF127, 0x0CF00327, 0x18FEF217, 0x18FECA31], n)
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    msgs = k.msgs + [(float(t), int(i), bytes(d)) for t, i, d in zip(tf, ids, data, strict=True)]
    msgs.sort(key=lambda m: m[0])
    with open(path, "w") as f:
        for t, cid, d in msgs:
            f.write(f"({t:.6f}) can0 {cid:08X}#{d.hex().upper()}\n")
    return len(msgs)


def fleet(model) -> None:
    """sfdia validate's work per CAN log, end to end: read, decode, validate, write."""
    from sfdia.evaluation.apply import FileJob, validate_file
    from sfdia.training import save_model

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        save_model(model, root / "model")
        logs, frames = [], 0
        for k in range(4):
            p = root / f"truck{k}.log"
            frames += _bus_log(p, 10 + k, minutes=10.0, filler_fps=1000)
            logs.append(p)
        validate_file(model, FileJob(logs[0], root / "warm.parquet"), config=model.config,
                      rate_hz=5.0)  # compile
        t0 = time.perf_counter()
        for p in logs:
            validate_file(model, FileJob(p, root / f"{p.stem}.parquet"), config=model.config,
                          rate_hz=5.0)
        wall = time.perf_counter() - t0
        print(f"sfdia validate, {len(logs)} CAN logs of 10 min (candump, about 1 000 frames/s; "
              f"{frames:,} frames in all): {wall:.2f} s wall, {frames / wall:,.0f} frames/s, "
              f"{len(logs) * 600 / wall:,.0f} × real time")


if __name__ == "__main__":
    main()
