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


def build_model(n_neurons: int = 150, seed: int = 0, synthetic: bool = False,
                E1: float = 0.01, E2: float = 0.05) -> Model:
    """Six networks of about ``n_neurons`` neurons: trained by EMRAN on an hour of the built-in
    engine (so centres and widths are those of a real model), or, with ``synthetic``, grown on
    random 8-input data."""
    cfg = load_config("hdde9")
    feats = [Feature("RPM", 30.0), Feature("VTS", 30.0)]
    k = len(cfg.monitored)
    if not synthetic:
        from sfdia.plant import EngineSimulator
        from sfdia.training import SearchGrid, train

        tr = EngineSimulator("training", rate_hz=5.0, seed=1, duration_s=3600.0,
                             ambient_kpa=101.3).run()
        va = EngineSimulator("validation", rate_hz=5.0, seed=2, duration_s=1200.0,
                             ambient_kpa=101.3).run()
        res = train(tr, va, cfg, features=feats, grid=SearchGrid((E1,), (E2,), (0.6,)),
                    base=EmranConfig(E3=0.0, n_max=n_neurons, eta_w=1e-6, eta_sigma=1e-6,
                                     eta_c=1e-6))
        model = res.model
        model.thresholds = Thresholds(np.full(k, 1e9), np.full(k, 1e9))
        return model
    rng = np.random.default_rng(seed)
    m = len(cfg.names) + len(feats)
    res_in = [cfg.trusted + [f.name for f in feats] for _ in cfg.monitored]  # 6 + 2 = 8 inputs
    app_in = [[n for n in cfg.names if n != s] for s in cfg.monitored]  # 8 inputs

    def net(n_in: int) -> HybridEstimator:
        X = rng.random((20_000, n_in))
        y = np.sin(3 * X[:, 0]) * X[:, 1] + 0.3 * X[:, 2] ** 2 + 0.2 * np.cos(5 * X[:, 3])
        return HybridEstimator(n_in, EmranConfig(n_max=n_neurons, E1=0.02, E2=0.2, lam=0.5)).fit(X, y)

    return Model(cfg, 10.0, feats, np.zeros(m), np.full(m, 1000.0),
                 [net(8) for _ in range(k)], res_in, [net(8) for _ in range(k)], app_in,
                 thresholds=Thresholds(np.full(k, 1e9), np.full(k, 1e9)))


def replay(model: Model, S: np.ndarray, t: np.ndarray, learn: bool,
           adaptation: str = "seed") -> float:
    """Best of three batch replays, samples per second of CPU time (robust to a busy machine).
    ``adaptation`` ``seed``: every network takes an EMRAN step on every sample (the costliest
    learning); ``protected``: the confirmation ring and the correction's least squares."""
    # domain check off: the random-data networks' scaling does not cover these inputs, and the
    # benchmark wants every sample learned
    sch = Scheme(model, SchemeSettings(eta_online=1e-4, online_learning=learn, warmup_s=0.0,
                                       domain_margin=0.0, adaptation=adaptation), rate_hz=10.0)
    sch.run(S[:100], t[:100])
    best = np.inf
    for _ in range(3):
        a = time.process_time()
        tr = sch.run(S, t)
        best = min(best, time.process_time() - a)
    if learn:
        assert tr.learning.mean() > 0.99
    return len(t) / best


def step_latency(sch: Scheme, S: np.ndarray, t: np.ndarray, n: int = 20_000) -> np.ndarray:
    """Microseconds of each of ``n`` streaming ``Scheme.step`` calls, after 200 to warm up."""
    for r in range(200):
        sch.step(S[r], t[r])
    lat = np.empty(n)
    for r in range(n):
        a = time.perf_counter_ns()
        sch.step(S[r], t[r])
        lat[r] = (time.perf_counter_ns() - a) / 1e3
    return lat


def trained(path: str) -> Model:
    """A trained model (e.g. the demo's, whose networks chose their families), its thresholds
    lifted so that every sample is learned."""
    from sfdia.training import load_model

    model = load_model(path)
    k = len(model.monitored)
    model.thresholds = Thresholds(np.full(k, 1e9), np.full(k, 1e9))
    return model


def engine_replay(model: Model, n: int) -> tuple[np.ndarray, np.ndarray]:
    from sfdia.plant import EngineSimulator

    S = EngineSimulator("whtc", rate_hz=10.0, seed=5).run().array(model.config.names)
    return np.tile(S, (n // len(S) + 1, 1))[:n], np.arange(n) / 10.0


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=[],
                    help="also replay a trained model directory (repeatable), e.g. the demo's")
    args = ap.parse_args()
    print(f"# bench_scheme  {time.strftime('%Y-%m-%d')}  {platform.processor() or platform.machine()}  "
          f"python {platform.python_version()}  cores={os.cpu_count()}")
    n = 100_000
    for path in args.model:
        model = trained(path)
        S, t = engine_replay(model, n)
        fams = [e.describe() for e in model.residual + model.approximation]
        print(f"model {path}: {fams}")
        for adaptation in ("protected", "seed"):
            print(f"  batch replay, learning on ({adaptation}): "
                  f"{replay(model, S, t, True, adaptation):>9,.0f} samples/s  [target ≥ 100,000]")
        print(f"  batch replay, learning off: {replay(model, S, t, False):>9,.0f} samples/s")
        sch = Scheme(model, SchemeSettings(warmup_s=0.0, domain_margin=0.0), rate_hz=10.0)
        lat = step_latency(sch, S, t)
        print(f"  streaming step latency (protected): p50 {np.percentile(lat, 50):.1f} µs, p99 "
              f"{np.percentile(lat, 99):.1f} µs  [target p99 ≤ 50 µs]; running scheme "
              f"{sch.memory_bytes() / 1024:.0f} KiB")
    cases = (("random-data networks", True, 0.01, 0.05),
             ("engine-trained networks, E1 = 0.05, E2 = 0.02 (growth online when the error "
              "exceeds 5 % of range)", False, 0.05, 0.02),
             ("engine-trained networks, E1 = 0.01, E2 = 0.05 (growth on most samples)", False,
              0.01, 0.05))
    for label, synthetic, e1, e2 in cases:
        model = build_model(synthetic=synthetic, E1=e1, E2=e2)
        sizes = [(e.neurons, e.n_inputs) for e in model.residual + model.approximation]
        lo = np.array([s.lo for s in model.config.sensors])
        hi = np.array([s.hi for s in model.config.sensors])
        rng = np.random.default_rng(1)
        if synthetic:
            S = lo + (hi - lo) * (0.3 + 0.4 * rng.random((n, 9)))
            t = np.arange(n) / 10.0
        else:  # replay the engine itself: the inputs a deployed model sees
            S, t = engine_replay(model, n)
        print(f"{label}: (neurons, inputs) per network {sizes}")
        print(f"  batch replay, learning on (seed: an EMRAN step per network and sample): "
              f"{replay(model, S, t, True):>9,.0f} samples/s (CPU time, best of 3)  "
              "[target ≥ 100,000]")
        print(f"  batch replay, learning on (protected): "
              f"{replay(model, S, t, True, 'protected'):>9,.0f} samples/s")
        print(f"  batch replay, learning off: {replay(model, S, t, False):>9,.0f} samples/s")
    st = SchemeSettings(eta_online=1e-4, warmup_s=0.0, domain_margin=0.0)
    # streaming
    sch2 = Scheme(model, st, rate_hz=10.0)
    lat = step_latency(sch2, S, t)
    print(f"streaming step latency (engine-trained): p50 {np.percentile(lat, 50):.1f} µs, p99 {np.percentile(lat, 99):.1f} µs, "
          f"max {lat.max():.1f} µs  [target p99 ≤ 50 µs]")
    # closed loop: the engine with the scheme between its sensors and its controller
    from sfdia.evaluation.pipeline import run_plant
    from sfdia.plant import EngineSimulator

    EngineSimulator("whtc", rate_hz=10.0, duration_s=10.0).run()
    a = time.perf_counter()
    EngineSimulator("whtc", rate_hz=10.0).run()
    t_open = time.perf_counter() - a
    a = time.perf_counter()
    run_plant(model, st, {"cycle": "whtc"}, [], rate_hz=10.0, closed_loop=True)
    t_closed = time.perf_counter() - a
    print(f"WHTC 1800 s at 10 Hz: open loop {t_open:.2f} s, closed loop with the scheme "
          f"{t_closed:.2f} s ({t_closed / t_open:.2f} × open loop)  [target ≤ 2 ×]")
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
          f"{sch2.memory_bytes() / 1024:.0f} KiB (the engine-trained networks above)")


if __name__ == "__main__":
    main()
