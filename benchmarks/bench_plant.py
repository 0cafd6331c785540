"""Benchmarks of the engine plant (issue 3 targets printed next to the measured figures).

    python benchmarks/bench_plant.py

* compile time of the integration loop (first call in a fresh process with an empty numba cache is
  the worst case; with the cache on disk it is a load);
* 1800 s WHTC at 10 Hz open loop (target ≤ 3 s on one core);
* the 3.6 h training cycle at 5 Hz and 10 Hz (target ≤ 30 s);
* a Python closed loop ``measure()`` → identity → ``advance()`` over the WHTC at 10 Hz (the
  per-sample overhead a scheme in the loop adds on top).
"""

from __future__ import annotations

import time


def main() -> None:
    t0 = time.perf_counter()
    from sfdia.plant import EngineSimulator, make_cycle, summarize

    EngineSimulator("whtc", duration_s=1.0).run()
    t_compile = time.perf_counter() - t0
    print(f"import + compile/load of the compiled loop: {t_compile:.2f} s (one-off per process)")

    cyc = make_cycle("whtc")
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        tab = EngineSimulator(cyc, rate_hz=10.0).run()
        best = min(best, time.perf_counter() - t)
    s = summarize(tab)
    print(f"WHTC 1800 s @ 10 Hz open loop: {best:.2f} s   (target <= 3 s)   "
          f"[{1800 / best:.0f}x real time; BSFC {s['bsfc_g_kwh']:.0f} g/kWh, work "
          f"{s['work_kwh']:.2f} kWh, torque RMS {s['torque_rms_err_pct']:.1f} %]")

    sim = EngineSimulator(cyc, rate_hz=10.0)
    t = time.perf_counter()
    while not sim.done:
        sim.advance(sim.measure())
    t_cl = time.perf_counter() - t
    per = (t_cl - best) / sim.n_samples * 1e6
    print(f"WHTC closed loop in Python (measure -> identity -> advance): {t_cl:.2f} s "
          f"({t_cl / best:.2f}x open loop; overhead {per:.0f} us/sample)")

    t = time.perf_counter()
    tr = make_cycle("training", seed=0)
    t_gen = time.perf_counter() - t
    for rate in (5.0, 10.0):
        t = time.perf_counter()
        tab = EngineSimulator(tr, rate_hz=rate).run()
        el = time.perf_counter() - t
        print(f"training set 3.6 h @ {rate:g} Hz: {el:.2f} s + {t_gen:.2f} s cycle generation "
              f"(target <= 30 s; {len(tab)} samples)")


if __name__ == "__main__":
    main()
