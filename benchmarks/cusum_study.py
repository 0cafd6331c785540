"""Would an accumulating detector (Page's CUSUM) beside the slow filter catch faults sooner?

Measured for the detection issue, not built (docs/benchmarks.md, "Sensitivity sweeps", eighth
session). For each monitored sensor the raw residual R = S − G of the residual bank, in units of
its validation standard deviation σ, feeds a two-sided CUSUM, S⁺ = max(0, S⁺ + R/σ − k) and
S⁻ = max(0, S⁻ − R/σ − k); an alarm when max(S⁺, S⁻) > h. h is calibrated on the validation data
with the scheme's own rule for T_slow (1.25 × the peak, at least the 10-hour Gumbel level of
60-s block maxima), each recording from zero after its warm-up. Then, on hot WHTCs of the given
cycle seeds (open loop, the model's rate): the nominal CUSUM peak against h (above: a false
alarm the scheme does not have), and the delay of the first accommodation with the scheme alone
and with the CUSUM added (the earlier of the scheme's accommodation and the CUSUM alarm on the
same run's residual; before either, the two runs are the same) for steps of 1.5 × T_slow and
10 % of H and ramps at the seed's slope, both signs, at 8 onsets.

Run: ``python benchmarks/cusum_study.py --model MODEL --val VALIDATION.parquet --seeds 400,401
[--k 1.0,1.5,2.0]`` (≈ 15 s a seed).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from numba import njit

from sfdia.io.formats import read_table
from sfdia.plant import EngineSimulator
from sfdia.scheme import Scheme
from sfdia.training import load_model
from sfdia.training.nominal import gumbel_level
from sfdia.training.tune import _nominal_residuals


@njit(cache=True)
def cusum(z: np.ndarray, k: float, start: np.ndarray) -> np.ndarray:
    """max(S⁺, S⁻) of the two-sided CUSUM of ``z`` with reference ``k``; restarts where
    ``start``; NaN samples leave it as it is."""
    out = np.empty(z.shape[0])
    sp = 0.0
    sn = 0.0
    for i in range(z.shape[0]):
        if start[i]:
            sp = 0.0
            sn = 0.0
        v = z[i]
        if v == v:
            sp = max(0.0, sp + v - k)
            sn = max(0.0, sn - v - k)
        out[i] = max(sp, sn)
    return out


def calibrate(model, val, ks: list[float]) -> dict[tuple[str, float], tuple[float, float]]:
    """σ and h per (sensor, k) on the validation data, with the T_slow rule of ``ours``."""
    nom = _nominal_residuals(model, val, model.settings, False)
    names = model.config.names
    out = {}
    start = np.zeros(len(nom.use), dtype=np.bool_)
    for a, _b in nom.recs:
        start[a] = True
    for i, name in enumerate(model.monitored):
        r = nom.S[:, names.index(name)] - nom.G[:, i]
        ok = nom.use & np.isfinite(r)
        sig = float(np.std(r[ok]))
        zz = r[ok] - r[ok].mean()
        ac1 = float(np.dot(zz[:-1], zz[1:]) / np.dot(zz, zz))
        for k in ks:
            c = cusum(np.where(ok, r / sig, np.nan), k, start)[ok]
            g = gumbel_level(c, round(60 * model.rate_hz), 10 * 3600 / 60)
            h = max(1.25 * float(c.max()), g)
            out[(name, k)] = (sig, h)
            print(f"{name}: σ {sig:.3g}, lag-1 autocorrelation {ac1:.2f}; k {k}: validation "
                  f"peak {c.max():.1f}, h {h:.1f}")
    return out


def _fmt(v: list[float | None]) -> str:
    got = [x for x in v if x is not None]
    if not got:
        return "all missed"
    miss = len(v) - len(got)
    return f"{np.median(got):5.1f} / {max(got):5.1f}" + (f" (missed {miss})" if miss else "")


def study(model, cal, ks: list[float], seed: int) -> None:
    names = model.config.names
    mon = model.monitored
    rows = {r["sensor"]: r for r in model.thresholds.details["rows"]}
    tab = EngineSimulator("whtc", rate_hz=model.rate_hz, seed=seed).run()
    S0, t = tab.array(names), tab.t
    warm = t - t[0] >= model.settings.warmup_s
    none = np.zeros(len(t), dtype=np.bool_)
    tr = Scheme(model).run(S0, t)
    print(f"\nhot WHTC seed {seed}: nominal accommodations "
          f"{ {n: int(tr.AE[:, i].any()) for i, n in enumerate(mon)} }")
    for i, n in enumerate(mon):
        r = np.where(warm, np.nan_to_num(tr.R[:, i]), 0.0)
        peaks = []
        for k in ks:
            sig, h = cal[(n, k)]
            peaks.append(f"k {k}: nominal peak {cusum(r / sig, k, none).max():.1f} "
                         f"(h {h:.1f})")
        print(f"  {n}: " + "; ".join(peaks))
    onsets = np.linspace(200.0, 1500.0, 8)
    print("  delay of the first accommodation, median / max s: scheme | with the CUSUM per k")
    for i, n in enumerate(mon):
        j = names.index(n)
        H = rows[n]["H"]
        for mode, amp in (("ramp", H), ("step", 1.5 * model.thresholds.T_slow[i]),
                          ("step", 0.1 * H)):
            for sign in (1, -1):
                old: list[float | None] = []
                new: dict[float, list[float | None]] = {k: [] for k in ks}
                for t0 in onsets:
                    S = S0.copy()
                    after = t >= t0
                    f = (np.minimum((t - t0) / 100.0, 1.0) if mode == "ramp"
                         else np.ones(len(t))) * amp * sign
                    S[after, j] += f[after]
                    run = Scheme(model).run(S, t)
                    ae = np.nonzero(run.AE[:, i] & after)[0]
                    d_old = float(t[ae[0]] - t0) if len(ae) else None
                    old.append(d_old)
                    r = np.where(warm, np.nan_to_num(run.R[:, i]), 0.0)
                    for k in ks:
                        sig, h = cal[(n, k)]
                        hit = np.nonzero((cusum(r / sig, k, none) > h) & after)[0]
                        d_new = float(t[hit[0]] - t0) if len(hit) else None
                        both = [x for x in (d_old, d_new) if x is not None]
                        new[k].append(min(both) if both else None)
                print(f"  {n} {mode} {sign * amp:+.3g}: {_fmt(old)} | "
                      + " | ".join(f"k {k}: {_fmt(new[k])}" for k in ks))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a model directory (three-sensor scheme)")
    ap.add_argument("--val", required=True, help="the validation data the model was tuned on")
    ap.add_argument("--seeds", default="400,401", help="hot WHTC cycle seeds (comma-separated)")
    ap.add_argument("--k", default="1.0,1.5,2.0", help="CUSUM references k, in σ")
    a = ap.parse_args(argv)
    model = load_model(a.model)
    ks = [float(x) for x in a.k.split(",")]
    cal = calibrate(model, read_table(a.val), ks)
    for seed in (int(x) for x in a.seeds.split(",")):
        study(model, cal, ks, seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
