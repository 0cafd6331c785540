"""Scheme throughput and latency (issue targets in brackets).

* full scheme, 3 monitored sensors, 6 networks of 150 neurons with 8 inputs, learning on:
  batch replay samples/s on one core [≥ 100 000] and streaming ``step`` latency p50/p99 [p99 ≤ 50 µs];
* one EMRAN training pass over 65 000 samples (the seed's 3.6 h at 5 Hz) [≤ 2 s];
* memory per model and per running scheme.

Run: ``python benchmarks/bench_scheme.py``. Figures go to docs/benchmarks.md.
"""

from __future__ import annotations

import os
import platform
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme import Feature, Model, Scheme, SchemeSettings, Thresholds
from sfdia.signals import load_config


def build_model(n_neurons: int = 150, seed: int = 0) -> Model:
    cfg = load_config("hdde9")
    rng = np.random.default_rng(seed)
    feats = [Feature("RPM", 30.0), Feature("VTS", 30.0)]
    m = len(cfg.names) + len(feats)
    res_in = [cfg.trusted + [f.name for f in feats] for _ in cfg.monitored]  # 6 + 2 = 8 inputs
    app_in = [[n for n in cfg.names if n != s] for s in cfg.monitored]  # 8 inputs

    def net(n_in: int) -> HybridEstimator:
        # a network grown by EMRAN itself, so centres and widths are like a trained model's
        X = rng.random((20_000, n_in))
        y = np.sin(3 * X[:, 0]) * X[:, 1] + 0.3 * X[:, 2] ** 2 + 0.2 * np.cos(5 * X[:, 3])
        e = HybridEstimator(n_in, EmranConfig(n_max=n_neurons, E1=0.02, E2=0.2, lam=0.5)).fit(X, y)
        return e

    k = len(cfg.monitored)
    return Model(cfg, 10.0, feats, np.zeros(m), np.full(m, 1000.0),
                 [net(8) for _ in range(k)], res_in, [net(8) for _ in range(k)], app_in,
                 thresholds=Thresholds(np.full(k, 1e9), np.full(k, 1e9)))


def main() -> None:
    print(f"# bench_scheme  {time.strftime('%Y-%m-%d')}  {platform.processor() or platform.machine()}  "
          f"python {platform.python_version()}  cores={os.cpu_count()}")
    model = build_model()
    print("neurons per network:", [e.neurons for e in model.residual + model.approximation])
    rng = np.random.default_rng(1)
    n = 200_000
    lo = np.array([s.lo for s in model.config.sensors])
    hi = np.array([s.hi for s in model.config.sensors])
    S = lo + (hi - lo) * (0.3 + 0.4 * rng.random((n, 9)))
    t = np.arange(n) / 10.0
    st = SchemeSettings(eta_online=1e-4)
    sch = Scheme(model, st)
    sch.run(S[:100], t[:100])  # compile / load cache
    t0 = time.perf_counter()
    tr = sch.run(S, t)
    dt = time.perf_counter() - t0
    print(f"batch replay, learning on ({tr.learning.mean() * 100:.0f} % of samples learned): "
          f"{n / dt:,.0f} samples/s  [target ≥ 100,000]")
    st_off = SchemeSettings(online_learning=False)
    sch_off = Scheme(model, st_off)
    sch_off.run(S[:100], t[:100])
    t0 = time.perf_counter()
    sch_off.run(S, t)
    print(f"batch replay, learning off: {n / (time.perf_counter() - t0):,.0f} samples/s")
    # streaming
    sch2 = Scheme(model, st)
    for r in range(200):
        sch2.step(S[r], t[r])
    lat = np.empty(20_000)
    for r in range(lat.size):
        a = time.perf_counter_ns()
        sch2.step(S[r], t[r])
        lat[r] = (time.perf_counter_ns() - a) / 1e3
    print(f"streaming step latency: p50 {np.percentile(lat, 50):.1f} µs, p99 {np.percentile(lat, 99):.1f} µs, "
          f"max {lat.max():.1f} µs  [target p99 ≤ 50 µs]")
    # one EMRAN training pass, 65 000 samples, 8 inputs
    X = rng.random((65_000, 8))
    y = np.sin(3 * X[:, 0]) * X[:, 1] + 0.3 * X[:, 2] ** 2
    HybridEstimator(8, EmranConfig(E1=0.05, E2=0.2, n_max=150)).fit(X[:100], y[:100])
    est = HybridEstimator(8, EmranConfig(E1=0.05, E2=0.2, n_max=150))
    t0 = time.perf_counter()
    est.fit(X, y)
    print(f"EMRAN training pass (ADALINE + 1 pass), 65,000 samples × 8 inputs: "
          f"{time.perf_counter() - t0:.3f} s ({est.neurons} neurons)  [target ≤ 2 s]")
    print(f"memory: model networks {model.memory_bytes() / 1024:.0f} KiB; running scheme "
          f"{sch.memory_bytes() / 1024:.0f} KiB (6 networks × 150 neurons × 8 inputs)")


if __name__ == "__main__":
    main()
