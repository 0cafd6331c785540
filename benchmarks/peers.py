"""Peers: simple estimators in our residual bank's place, through one calibration and one set of
failure cases, so every claim about our estimators has a peer beside it.

Per monitored sensor, each estimator predicts the sensor from the trusted sensors only (AT, OP,
OT, BT, RPM, VTS; "history": plus the demo's load history VTS@lp30s, VTS@lp120s, VTS@lp300s,
RPM@lp120s), fitted on the fault-free training data (3.6 h, 5 Hz) and with its hyper-parameters
chosen on the validation data (1.17 h, 5 Hz), as our EMRAN search is. Rows:

* peers (``peer_models.py``): ridge, quadratic ridge, gradient-boosted trees, PCA
  reconstruction, MSET; each with the static and with the history inputs;
* ``<model> bank``: our residual-bank estimate G of a trained model (``--model DIR``), from
  ``Scheme(model, learning and accommodation off, thresholds inf)``, through the same pipeline
  as the peers;
* ``<model> scheme``: our full scheme as it runs (the model's settings and thresholds, learning
  on), open loop on the same injected recordings.

Calibration, the same for every estimator: R = S − ĝ on the validation data at 5 Hz, fast and
slow first-order low-passes (ω 1 and 0.3 rad/s, a = exp(−ω/rate), x_k = a·x_{k−1} + (1 − a)·R_k,
from zero), the first 30 s skipped; rule ``seed``: T_fast = 1.1·max|fast|, T_slow = k·max|fast|
(k = 1.2 BP, 1.15 CT and FP); rule ``ours``: T_fast = 1.25·max|fast|, T_slow = 1.25·max(max|slow|,
0.75·max|fast|), each raised to the Gumbel level of 60 s block maxima expected once in 10 h
(``sfdia.training.tune.gumbel_level``).

Cases, on hot WHTC runs of the built-in engine at 10 Hz (the filters re-discretised for 10 Hz),
one failure on one sensor at a time (``sfdia.faults.inject``), at onsets spread over 200–1400 s
and both signs: steps of 0.1, 0.25, 0.5 and 1 × H (H = 50 % of the validation range) and of 1.5
and 2 × the estimator's own T_slow; ramps to H at the seed's slope (0.01·H per s, 100 s) and at
half of it (200 s); stuck at the value of the onset. Decision (peers and banks, open loop,
learning off): accommodated while |slow| > T_slow (with ``--fast-decides`` also while |fast| >
T_fast for the sensors named, the rule of a scheme with ``fast_decides`` for them), from 30 s
after the start of the run. A
residual of a peer or a bank does not depend on the other monitored sensors, so one failure at a
time is exact. Per case: the delay from the onset to the first accommodation within 300 s
(missed otherwise) and the RMS % (seed eq. 26, against the true value, normalised by its range
over the run) of the replacement while accommodated in those 300 s — for peers and banks their
own estimate, for the scheme its validated output (the approximation bank's A). False
accommodations: the number of times the decision switches on in the fault-free runs.

Run: ``python benchmarks/peers.py [--model DIR ...] [--quick] [--seeds 100,103,104,105]
[--holdout 109] [--out PATH] [--workers N | --scheduler ADDRESS]`` (needs scikit-learn:
``pip install -e ".[peers]"``). Writes Markdown to ``--out`` (default
``benchmarks/out/peers.md``) and JSON beside it. ``--workers`` / ``--scheduler``: our scheme's
runs (a recording's fault-free run, or one sensor's cases on a recording, per task) on the
execution layer of ``sfdia.fleet``, with the same results; the peers' fits and the pipeline's
cases stay in this process.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

try:
    import sklearn
except ImportError:  # pragma: no cover - depends on the environment
    print("peers.py needs scikit-learn: pip install -e \".[peers]\" (or pip install "
          "\"scikit-learn>=1.3,<2\")", file=sys.stderr)
    sys.exit(2)

from scipy.signal import lfilter

import peer_models as PM
import study_fleet
from sfdia.demo.experiment import DemoConfig
from sfdia.errors import ConfigError, ModelError
from sfdia.evaluation.metrics import rms_pct
from sfdia.faults import Fault, inject
from sfdia.io.formats import read_table
from sfdia.io.table import Table
from sfdia.provenance import jsonable, versions
from sfdia.scheme import Feature, Model, Scheme, Thresholds
from sfdia.signals import load_config
from sfdia.training import load_model
from sfdia.training.tune import gumbel_level, nominal_run

CFG = load_config("hdde9")
NAMES = CFG.names
MON = CFG.monitored
TRUSTED = [n for n in NAMES if n not in MON]
#: the demo's history inputs (one owner: sfdia.demo.experiment.DemoConfig.features), the inputs
#: of the `ours` model's feature search: every peer gets the same ones
HISTORY = tuple(Feature.parse(f) for f in DemoConfig.features)
DATA_RATE, TEST_RATE = 5.0, 10.0
OMEGA_FAST, OMEGA_SLOW = 1.0, 0.3
WARMUP_S = 30.0
WINDOW_S = 300.0
SEED_SLOW = {"BP": 1.2}  # the seed's k_slow; 1.15 for the others
TARGET_HOURS, BLOCK_S = 10.0, 60.0
RULES = ("seed", "ours")
STEP_H = (0.1, 0.25, 0.5, 1.0)
STEP_T = (1.5, 2.0)
RAMPS = (("0.01H/s", 100.0), ("0.005H/s", 200.0))  # the seed's slope (H over 100 s) and half
CACHE = Path(os.environ.get("SFDIA_CACHE", Path.home() / ".cache" / "sfdia"))
DEFAULT_SEEDS = "100,103,104,105"


# --- data ------------------------------------------------------------------------------------------
@dataclass
class Recording:
    name: str
    seed: int
    holdout: bool
    t: np.ndarray
    S: np.ndarray  # measured sensors (n, m), NAMES order
    Y: np.ndarray  # true values


def whtc(seed: int, holdout: bool) -> Recording:
    """A hot WHTC of the built-in engine at 10 Hz, 25 °C, 101.3 kPa (the demo's test run)."""
    from sfdia.plant import EngineSimulator

    tab = EngineSimulator(cycle="whtc", seed=seed, rate_hz=TEST_RATE, ambient_c=25.0,
                          ambient_kpa=101.3).run()
    return Recording(f"WHTC seed {seed}", seed, holdout, tab.t, tab.array(NAMES),
                     tab.array([f"{n}_true" for n in NAMES]))


def lowpass(x: np.ndarray, a: float) -> np.ndarray:
    """z_k = a·z_{k−1} + (1 − a)·x_k from z_0 = x_0, as the scheme's history features."""
    z = np.empty_like(x)
    z[0] = x[0]
    if len(x) > 1:
        z[1:] = lfilter([1.0 - a], [1.0, -a], x[1:], zi=[a * x[0]])[0]
    return z


def inputs(S: np.ndarray, rate: float, history: bool) -> np.ndarray:
    cols = [S[:, NAMES.index(n)] for n in TRUSTED]
    if history:
        cols += [lowpass(S[:, NAMES.index(f.source)], f.coefficient(rate)) for f in HISTORY]
    return np.column_stack(cols)


def filt(R: np.ndarray, omega: float, rate: float) -> np.ndarray:
    """The scheme's residual filter from zero, along axis 0."""
    a = math.exp(-omega / rate)
    return lfilter([1.0 - a], [1.0, -a], R, axis=0)


def latest(pattern: str) -> Path | None:
    found = sorted((CACHE / "data").glob(pattern), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


# --- estimators ---------------------------------------------------------------------------------------
@dataclass
class Row:
    """One estimator of the tables: its estimates per sensor on validation and test runs."""

    label: str
    kind: str  # peer | bank | scheme
    key: str = ""  # unique: the label with the peer's input set
    inputs: dict[str, str] = field(default_factory=dict)
    chosen: dict[str, dict] = field(default_factory=dict)
    g_val: dict[str, np.ndarray] = field(default_factory=dict)
    g_test: dict[tuple[int, str], np.ndarray] = field(default_factory=dict)
    calib: dict[str, dict[str, Any]] = field(default_factory=dict)
    model: Model | None = None
    fit_s: float = 0.0


def calibrate(R: np.ndarray, t: np.ndarray, sensor: str, rate: float) -> dict[str, Any]:
    """Both threshold rules on a nominal residual (one recording)."""
    use = t - t[0] >= WARMUP_S
    fast = np.abs(filt(R, OMEGA_FAST, rate))[use]
    slow = np.abs(filt(R, OMEGA_SLOW, rate))[use]
    fmax, smax = float(fast.max()), float(slow.max())
    block = max(1, round(BLOCK_S * rate))
    nblocks = TARGET_HOURS * 3600.0 / BLOCK_S
    g_fast = gumbel_level(fast, block, nblocks)
    g_slow = gumbel_level(slow, block, nblocks)
    ours_f, ours_s = 1.25 * fmax, 1.25 * max(smax, 0.75 * fmax)
    return {
        "max_fast": fmax, "max_slow": smax,
        "seed": {"T_fast": 1.1 * fmax, "T_slow": SEED_SLOW.get(sensor, 1.15) * fmax},
        "ours": {"T_fast": max(ours_f, g_fast) if math.isfinite(g_fast) else ours_f,
                 "T_slow": max(ours_s, g_slow) if math.isfinite(g_slow) else ours_s,
                 "gumbel_fast": g_fast, "gumbel_slow": g_slow},
    }


def input_label(names: list[str]) -> str:
    extra = [n for n in names if n not in TRUSTED]
    if not extra:
        return "static"
    if extra == [f.name for f in HISTORY]:
        return "history"
    return "+".join(extra)


def fit_peers(tr: Table, va: Table, recs: list[Recording], quick: bool) -> list[Row]:
    rows = []
    X = {h: (inputs(tr.array(NAMES), DATA_RATE, h), inputs(va.array(NAMES), DATA_RATE, h))
         for h in (False, True)}
    Xt = {(r.seed, h): inputs(r.S, TEST_RATE, h) for r in recs for h in (False, True)}
    for k in range(len(PM.make_peers(quick))):
        for h in (False, True):
            row = None
            for s in MON:
                peer = PM.make_peers(quick)[k]
                if row is None:
                    row = Row(peer.name, "peer", f"{peer.name} ({'history' if h else 'static'})")
                t0 = time.perf_counter()
                peer.fit(X[h][0], tr.array([s])[:, 0], X[h][1], va.array([s])[:, 0])
                row.fit_s += time.perf_counter() - t0
                row.inputs[s] = "history" if h else "static"
                row.chosen[s] = {**peer.chosen, "at grid edge": peer.edge}
                row.g_val[s] = peer.predict(X[h][1])
                for r in recs:
                    row.g_test[(r.seed, s)] = peer.predict(Xt[(r.seed, h)])
            print(f"  {row.label:24s} {'history' if h else 'static':8s} fitted in "
                  f"{row.fit_s:5.1f} s", flush=True)
            rows.append(row)
    return rows


def bank_estimates(model: Model, S: np.ndarray, t: np.ndarray, rate: float) -> np.ndarray:
    """G of a nominal run: learning and accommodation off, thresholds inf (tune.nominal_run)."""
    k = len(model.monitored)
    off = model.settings.with_(online_learning=False, accommodation=False)
    sch = Scheme(model, off, Thresholds(np.full(k, np.inf), np.full(k, np.inf)), rate_hz=rate)
    return nominal_run(sch, S, t)[2]


def our_rows(model: Model, path: Path, va: Table, recs: list[Recording]) -> list[Row]:
    name = path.name
    bank = Row(f"{name} bank", "bank", f"{name} bank", model=model)
    scheme = Row(f"{name} scheme", "scheme", f"{name} scheme", model=model)
    Gv = bank_estimates(model, va.array(NAMES), va.t, model.rate_hz)
    Gt = {r.seed: bank_estimates(model, r.S, r.t, TEST_RATE) for r in recs}
    for i, s in enumerate(MON):
        for row in (bank, scheme):
            row.inputs[s] = input_label(model.residual_inputs[i])
            row.chosen[s] = {"neurons": getattr(model.residual[i], "neurons", "—")}
            row.g_val[s] = Gv[:, i]
            for r in recs:
                row.g_test[(r.seed, s)] = Gt[r.seed][:, i]
    # the validation range the model stored must be the one of these data
    for s in MON:
        lo, hi = model.validation_range.get(s, (math.nan, math.nan))
        y = va.array([s])[:, 0]
        if not (abs(lo - y.min()) < 1e-6 * max(1.0, abs(lo)) and abs(hi - y.max()) < 1e-6 * max(1.0, abs(hi))):
            print(f"  note: {name} was validated on other data ({s} range {lo:.4g}–{hi:.4g}, "
                  f"these data {y.min():.4g}–{y.max():.4g})", flush=True)
    return [bank, scheme]


# --- cases ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    sensor: str
    group: str  # step | ramp | stuck
    label: str  # 0.1H ... 1.5T, 0.01H/s, stuck
    sign: int
    onset: float
    fault: Fault


def common_cases(sensor: str, H: float, onsets: list[float]) -> list[Case]:
    out = []
    for t0 in onsets:
        for sign in (1, -1):
            for f in STEP_H:
                out.append(Case(sensor, "step", f"{f:g}H", sign, t0,
                                Fault(sensor, "step", t0, amplitude=sign * f * H)))
            for lab, ramp_s in RAMPS:
                out.append(Case(sensor, "ramp", lab, sign, t0,
                                Fault(sensor, "ramp", t0, amplitude=sign * H, ramp_s=ramp_s)))
        out.append(Case(sensor, "stuck", "stuck", 0, t0, Fault(sensor, "stuck", t0)))
    return out


def threshold_cases(sensor: str, T: float, onsets: list[float]) -> list[Case]:
    return [Case(sensor, "step", f"{m:g}T", sign, t0,
                 Fault(sensor, "step", t0, amplitude=sign * m * T))
            for t0 in onsets for sign in (1, -1) for m in STEP_T]


def fault_offset(rec: Recording, case: Case) -> np.ndarray:
    j = NAMES.index(case.sensor)
    col = rec.S[:, [j]]
    return inject(rec.t, col, [case.sensor], [case.fault])[:, 0] - col[:, 0]


def judge(rec: Recording, case: Case, acc: np.ndarray, repl: np.ndarray) -> dict[str, Any]:
    """Delay and RMS % of the replacement for one case from the accommodation flags."""
    t = rec.t
    win = (t >= case.onset) & (t <= case.onset + WINDOW_S)
    hit = np.flatnonzero(acc & win)
    y = rec.Y[:, NAMES.index(case.sensor)]
    sel = acc & win
    return {"sensor": case.sensor, "group": case.group, "label": case.label, "sign": case.sign,
            "onset_s": case.onset, "amplitude": case.fault.amplitude, "seed": rec.seed,
            "delay_s": round(float(t[hit[0]] - case.onset), 6) if hit.size else None,
            "rms_pct_replaced": (rms_pct(y[sel], repl[sel], span=float(np.ptp(y)))
                                 if sel.any() else None)}


def rising(acc: np.ndarray) -> int:
    return int(np.sum(acc[1:] & ~acc[:-1]) + (1 if acc.size and acc[0] else 0))


def _accommodated(warm: np.ndarray, slow: np.ndarray, T: float, fast: np.ndarray | None,
                  Tf: float) -> np.ndarray:
    """The pipeline's decision: |slow| > T_slow after the warm-up, or (``--fast-decides``, as
    the scheme's ``fast_decides``) also |fast| > T_fast."""
    w = warm if slow.ndim == 1 else warm[:, None]
    acc = np.abs(slow) > T
    if fast is not None:
        acc |= np.abs(fast) > Tf
    return w & acc


def evaluate_pipeline(rows: list[Row], recs: list[Recording], H: dict[str, float],
                      onsets: list[float], fast_decides: frozenset[str] = frozenset()
                      ) -> dict[tuple[str, str], dict[str, Any]]:
    """Cases for every peer and bank under both rules: {(row key, rule): results};
    ``fast_decides``: the sensors whose fast filter decides too (its own calibrated T_fast)."""
    out: dict[tuple[str, str], dict[str, Any]] = {
        (r.key, rule): {"cases": [], "false_by": dict.fromkeys(MON, 0), "rms_test": {}}
        for r in rows for rule in RULES}
    for rec in recs:
        warm = rec.t - rec.t[0] >= WARMUP_S
        for s in MON:
            j = NAMES.index(s)
            cases = common_cases(s, H[s], onsets)
            off = np.column_stack([fault_offset(rec, c) for c in cases])
            LF = filt(off, OMEGA_SLOW, TEST_RATE)
            fast_s = s in fast_decides
            LFf = filt(off, OMEGA_FAST, TEST_RATE) if fast_s else None
            for row in rows:
                g = row.g_test[(rec.seed, s)]
                slow0 = filt(rec.S[:, j] - g, OMEGA_SLOW, TEST_RATE)
                fast0 = filt(rec.S[:, j] - g, OMEGA_FAST, TEST_RATE) if fast_s else None
                for rule in RULES:
                    T = row.calib[s][rule]["T_slow"]
                    Tf = row.calib[s][rule]["T_fast"]
                    res = out[(row.key, rule)]
                    res["rms_test"].setdefault(s, []).append(rms_pct(rec.S[:, j], g))
                    res["false_by"][s] += rising(_accommodated(warm, slow0, T, fast0, Tf))
                    acc = _accommodated(warm, slow0[:, None] + LF, T,
                                        None if fast0 is None else fast0[:, None] + LFf, Tf)
                    for c, case in enumerate(cases):
                        res["cases"].append({**judge(rec, case, acc[:, c], g),
                                             "holdout": rec.holdout})
                    tcases = threshold_cases(s, T, onsets)
                    toff = np.column_stack([fault_offset(rec, c) for c in tcases])
                    LT = filt(toff, OMEGA_SLOW, TEST_RATE)
                    LTf = filt(toff, OMEGA_FAST, TEST_RATE) if fast_s else None
                    acc = _accommodated(warm, slow0[:, None] + LT, T,
                                        None if fast0 is None else fast0[:, None] + LTf, Tf)
                    for c, case in enumerate(tcases):
                        res["cases"].append({**judge(rec, case, acc[:, c], g),
                                             "holdout": rec.holdout})
    return out


def scheme_nominal(model: Model, rec: Recording) -> dict[str, Any]:
    """Our scheme on a fault-free recording: per sensor the decisions switching on and the
    bank's RMS % on it."""
    tr = Scheme(model, rate_hz=TEST_RATE).run(rec.S, rec.t)
    return {s: {"false": rising(tr.AE[:, i]),
                "rms": rms_pct(rec.S[:, NAMES.index(s)], tr.G[:, i])}
            for i, s in enumerate(MON)}


def scheme_cases(model: Model, rec: Recording, sensor: str, H: dict[str, float],
                 onsets: list[float]) -> list[dict[str, Any]]:
    """Our scheme on every case of one sensor on one recording (each run from a reset scheme)."""
    sch = Scheme(model, rate_hz=TEST_RATE)
    i, j = MON.index(sensor), NAMES.index(sensor)
    cases = common_cases(sensor, H[sensor], onsets) + threshold_cases(
        sensor, float(model.thresholds.T_slow[i]), onsets)
    out = []
    for case in cases:
        # the run is causal: up to the end of the case's window is enough
        n = int(np.searchsorted(rec.t, case.onset + WINDOW_S, side="right"))
        S = inject(rec.t[:n], rec.S[:n], NAMES, [case.fault])
        tr = sch.run(S, rec.t[:n])
        AE = np.zeros(len(rec.t), dtype=bool)
        AE[:n] = tr.AE[:, i]
        V = np.full(len(rec.t), np.nan)
        V[:n] = tr.V[:, j]
        out.append({**judge(rec, case, AE, V), "holdout": rec.holdout})
    return out


def _scheme_task(shared: tuple[Model, list[Recording], dict[str, float], list[float]],
                 item: tuple[int, str | None]) -> Any:
    """A task of the execution layer: the fault-free run (sensor None) or one sensor's cases."""
    model, recs, H, onsets = shared
    r, sensor = item
    if sensor is None:
        return scheme_nominal(model, recs[r])
    return scheme_cases(model, recs[r], sensor, H, onsets)


def evaluate_scheme(row: Row, recs: list[Recording], H: dict[str, float],
                    onsets: list[float], executor: Any = None) -> dict[str, Any]:
    """Our full scheme as it runs (its settings, thresholds, learning on), open loop.

    ``executor`` (``sfdia.fleet``): each recording's fault-free run and each sensor's cases on
    a recording are a task of it; the results are those of the run in this process."""
    model = row.model
    items = [(r, s) for r in range(len(recs)) for s in (None, *MON)]
    got = study_fleet.run_tasks(executor, _scheme_task, items, shared=(model, recs, H, onsets),
                                name=lambda it: f"{row.label}, recording {it[0]}, {it[1]}")
    res: dict[str, Any] = {"cases": [], "false_by": dict.fromkeys(MON, 0), "rms_test": {}}
    for (_r, s), v in zip(items, got, strict=True):  # in this process's order
        if s is None:
            for x in MON:
                res["false_by"][x] += v[x]["false"]
                res["rms_test"].setdefault(x, []).append(v[x]["rms"])
        else:
            res["cases"] += v
    return res


# --- tables -----------------------------------------------------------------------------------------
def _fmt(x: float | None, nd: int = 1) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{nd}f}"


def delay_cell(cases: list[dict]) -> str:
    """median / max delay in s of the detected cases, with the number missed."""
    if not cases:
        return ""
    d = [c["delay_s"] for c in cases if c["delay_s"] is not None]
    miss = len(cases) - len(d)
    if not d:
        return f"— ({miss} miss)"
    cell = f"{np.median(d):.1f} / {max(d):.1f}"
    return cell + (f" ({miss} miss)" if miss else "")


def summary(cases: list[dict], sensor: str, H: float, unit: str) -> dict[str, Any]:
    cs = [c for c in cases if c["sensor"] == sensor]
    by = {}
    for c in cs:
        by.setdefault(c["label"], []).append(c)
    out: dict[str, Any] = {}
    for lab, group in by.items():
        d = [c["delay_s"] for c in group if c["delay_s"] is not None]
        out[lab] = {"n": len(group), "detected": len(d),
                    "median_s": float(np.median(d)) if d else None,
                    "max_s": float(max(d)) if d else None, "cell": delay_cell(group)}
    mds = None
    for f in sorted(STEP_H, reverse=True):
        g = by.get(f"{f:g}H", [])
        if g and all(c["delay_s"] is not None for c in g):
            mds = f
        else:
            break
    out["min_detectable"] = mds
    out["min_detectable_cell"] = (f"{100 * mds:g} % H ({mds * H:.3g} {unit})" if mds
                                  else "> H")
    rr = [c["rms_pct_replaced"] for c in cs if c["rms_pct_replaced"] is not None]
    out["rms_replaced_median"] = float(np.median(rr)) if rr else None
    st = by.get("stuck", [])
    out["stuck_share"] = (sum(c["delay_s"] is not None for c in st) / len(st)) if st else None
    return out


COLS = (["estimator", "inputs", "RMS % val", "RMS % test", "T_slow seed", "T_slow ours"]
        + [f"step {f:g}H" for f in STEP_H] + [f"step {m:g}T" for m in STEP_T]
        + [f"ramp {lab}" for lab, _ in RAMPS]
        + ["stuck detected", "false acc.", "min. detectable step", "RMS % replaced"])


def md_table(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def sensor_table(rows: list[Row], results: dict, rule: str, sensor: str, H: float,
                 holdout: bool) -> tuple[str, list[dict]]:
    unit = CFG[sensor].unit
    body, records = [], []
    for row in rows:
        res = results[(row.key, rule if row.kind != "scheme" else "own")]
        cases = [c for c in res["cases"] if c["holdout"] == holdout]
        sm = summary(cases, sensor, H, unit)
        cal = row.calib[sensor]
        if row.kind == "scheme":
            th = row.model.thresholds
            own = float(th.T_slow[MON.index(sensor)])
            ts = {r: (_fmt(own, 3) + " (own)" if th.method == r else "—") for r in RULES}
            if th.method not in RULES:
                ts["ours"] = _fmt(own, 3) + f" ({th.method})"
        else:
            ts = {r: _fmt(cal[r]["T_slow"], 3) for r in RULES}
        rt = [x for x in res["rms_test_split"][holdout].get(sensor, []) if x is not None]
        cells = [row.label, row.inputs[sensor], _fmt(cal["rms_val"], 2),
                 _fmt(float(np.mean(rt)) if rt else None, 2), ts["seed"], ts["ours"]]
        cells += [sm.get(f"{f:g}H", {}).get("cell", "") for f in STEP_H]
        cells += [sm.get(f"{m:g}T", {}).get("cell", "") for m in STEP_T]
        cells += [sm.get(lab, {}).get("cell", "") for lab, _ in RAMPS]
        cells += [_fmt(100 * sm["stuck_share"], 0) + " %" if sm["stuck_share"] is not None else "",
                  str(res["false_split"][holdout][sensor]), sm["min_detectable_cell"],
                  _fmt(sm["rms_replaced_median"], 2)]
        body.append(cells)
        records.append({"estimator": row.key, "kind": row.kind, "inputs": row.inputs[sensor],
                        "rule": rule if row.kind != "scheme" else row.model.thresholds.method,
                        "sensor": sensor, "holdout": holdout, **{
                            k: v for k, v in sm.items() if k != "min_detectable_cell"},
                        "rms_val": cal["rms_val"],
                        "rms_test": float(np.mean(rt)) if rt else None,
                        "T_slow": {r: cal[r]["T_slow"] for r in RULES},
                        "false_accommodations": res["false_split"][holdout][sensor]})
    return md_table(COLS, body), records


def calibration_table(rows: list[Row], sensor: str) -> str:
    body = []
    for row in rows:
        if row.kind == "scheme":
            continue
        c = row.calib[sensor]
        chosen = dict(row.chosen[sensor])
        edge = chosen.pop("at grid edge", [])
        ch = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                       for k, v in chosen.items())
        if edge:
            ch += f" (at the grid's edge: {', '.join(edge)})"
        body.append([row.label, row.inputs[sensor], ch, _fmt(c["rms_val"], 2),
                     _fmt(c["max_fast"], 3), _fmt(c["max_slow"], 3),
                     _fmt(c["seed"]["T_fast"], 3), _fmt(c["seed"]["T_slow"], 3),
                     _fmt(c["ours"]["T_fast"], 3), _fmt(c["ours"]["T_slow"], 3)])
    return md_table(["estimator", "inputs", "chosen on validation", "RMS % val", "max|fast|",
                     "max|slow|", "seed T_fast", "seed T_slow", "ours T_fast", "ours T_slow"],
                    body)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        mem = next(int(x.split()[1]) for x in Path("/proc/meminfo").read_text().splitlines()
                   if x.startswith("MemTotal"))
        mem_s = f"{mem / 2**20:.0f} GiB"
    except (OSError, StopIteration, ValueError):
        mem_s = "?"
    return f"{os.cpu_count()} cores {cpu}, {mem_s}, Python {platform.python_version()}"


def split_results(results: dict) -> None:
    """Per-recording-set false accommodations and test RMS (evaluation / held-out)."""
    for res in results.values():
        res["false_split"] = {False: dict.fromkeys(MON, 0), True: dict.fromkeys(MON, 0)}
        res["rms_test_split"] = {False: {}, True: {}}
        for (hold, s), v in res.pop("_by_set").items():
            res["false_split"][hold][s] += v["false"]
            res["rms_test_split"][hold].setdefault(s, []).extend(v["rms"])


def run_sets(rows, recs, H, onsets, log, executor=None, fast_decides=frozenset()):
    """Pipeline and scheme results, kept apart per recording set (evaluation, held-out); our
    scheme's runs on ``executor`` when given (``sfdia.fleet``); ``fast_decides``: the
    pipeline's fast filter decides too (:func:`evaluate_pipeline`)."""
    results: dict[tuple[str, str], dict] = {}
    for hold in (False, True):
        sub = [r for r in recs if r.holdout == hold]
        if not sub:
            continue
        t0 = time.perf_counter()
        pipe = evaluate_pipeline([r for r in rows if r.kind != "scheme"], sub, H, onsets,
                                 fast_decides)
        log(f"  pipeline cases ({'held-out' if hold else 'evaluation'}): "
            f"{time.perf_counter() - t0:.1f} s")
        for key, res in pipe.items():
            tgt = results.setdefault(key, {"cases": [], "_by_set": {}})
            tgt["cases"] += res["cases"]
            for s in MON:
                tgt["_by_set"][(hold, s)] = {"false": res["false_by"][s],
                                             "rms": res["rms_test"].get(s, [])}
        for row in rows:
            if row.kind != "scheme":
                continue
            t0 = time.perf_counter()
            res = evaluate_scheme(row, sub, H, onsets, executor)
            log(f"  {row.label} ({'held-out' if hold else 'evaluation'}): "
                f"{len(res['cases'])} runs, {time.perf_counter() - t0:.1f} s")
            tgt = results.setdefault((row.key, "own"), {"cases": [], "_by_set": {}})
            tgt["cases"] += res["cases"]
            for s in MON:
                tgt["_by_set"][(hold, s)] = {"false": res["false_by"][s],
                                             "rms": res["rms_test"].get(s, [])}
    split_results(results)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=None, metavar="DIR",
                    help="one of our trained models (repeatable); default: every model in "
                         f"{CACHE / 'models'}")
    ap.add_argument("--quick", action="store_true",
                    help="one test recording, one onset, one hyper-parameter set per peer")
    ap.add_argument("--seeds", default=DEFAULT_SEEDS, help="WHTC seeds of the evaluation set")
    ap.add_argument("--holdout", type=int, default=None,
                    help="a WHTC seed reported apart (run once, at the end)")
    ap.add_argument("--train", type=Path, default=None, help="training table (default: cache)")
    ap.add_argument("--val", type=Path, default=None, help="validation table (default: cache)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "peers.md")
    ap.add_argument("--fast-decides", default="", metavar="SENSORS",
                    help="comma-separated sensors whose peers and banks decide on the fast "
                         "filter too (|fast| > T_fast), as a scheme with fast_decides for them "
                         "does: the same decision rule for everyone (e.g. BP,FP)")
    study_fleet.add_options(ap, "our scheme's cases")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        print(msg, flush=True)

    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds: at least one seed")
    if args.quick:
        seeds = seeds[:1]
    if args.holdout is not None and args.holdout in seeds:
        ap.error(f"--holdout {args.holdout} is also in --seeds")
    fast = frozenset(x.strip() for x in args.fast_decides.split(",") if x.strip())
    if fast - set(MON):
        ap.error(f"--fast-decides: {', '.join(sorted(fast - set(MON)))}: not a monitored sensor "
                 f"({', '.join(MON)})")
    train_p = args.train or latest("training-*.parquet")
    val_p = args.val or latest("validation-*.parquet")
    if train_p is None or val_p is None:
        ap.error(f"no training / validation data in {CACHE / 'data'}: run `sfdia demo` first "
                 "(it caches them) or give --train and --val")
    model_dirs = [Path(m) for m in args.model] if args.model else sorted(
        p.parent for p in (CACHE / "models").glob("*/manifest.json"))
    if not model_dirs:
        ap.error(f"no model given and none in {CACHE / 'models'}: run `sfdia demo` first")
    models: dict[Path, Model] = {}
    for p in model_dirs:
        try:
            m = load_model(p)
            if m.config.names != NAMES or m.monitored != MON:
                raise ModelError(f"{p}: not a model of the {CFG.name} sensors")
        except (ModelError, ConfigError, OSError) as exc:
            if args.model:
                ap.error(f"--model {p}: {exc}")
            print(f"note: skipping {p}: {str(exc)[:160]}", flush=True)
            continue
        models[p] = m
    if not models:
        ap.error("none of the models could be read")
    model_dirs = list(models)
    onsets = [600.0] if args.quick else [float(x) for x in np.linspace(200, 1400, 6)]

    when = _dt.datetime.now().astimezone()
    vers = {**versions(), "scikit-learn": sklearn.__version__}
    log(f"peers.py, {when:%Y-%m-%d %H:%M %Z}, {machine()}")
    log("versions: " + ", ".join(f"{k} {v}" for k, v in vers.items()))
    log(f"training {train_p}\nvalidation {val_p}")
    tr, va = read_table(train_p), read_table(val_p)
    H = {s: 0.5 * float(np.ptp(va.array([s])[:, 0])) for s in MON}

    t0 = time.perf_counter()
    recs = [whtc(s, False) for s in seeds]
    if args.holdout is not None:
        recs.append(whtc(args.holdout, True))
    log(f"test recordings (WHTC at 10 Hz, seeds {', '.join(str(r.seed) for r in recs)}): "
        f"{time.perf_counter() - t0:.1f} s")

    t0 = time.perf_counter()
    log("peers:")
    rows = fit_peers(tr, va, recs, args.quick)
    for p, m in models.items():
        rows += our_rows(m, p, va, recs)
    log(f"estimators: {time.perf_counter() - t0:.1f} s")
    yv = {s: va.array([s])[:, 0] for s in MON}
    for row in rows:
        for s in MON:
            R = yv[s] - row.g_val[s]
            row.calib[s] = {**calibrate(R, va.t, s, DATA_RATE),
                            "rms_val": rms_pct(yv[s], row.g_val[s])}
    checks = []
    for row in rows:
        if row.kind == "bank" and row.model.thresholds.method in RULES:
            th = row.model.thresholds
            dev = max(abs(row.calib[s][th.method]["T_slow"] / float(th.T_slow[i]) - 1.0)
                      for i, s in enumerate(MON))
            checks.append(f"{row.label}: the `{th.method}` rule here gives T_slow within "
                          f"{100 * dev:.2f} % of the model's stored thresholds")
    for c in checks:
        log("  " + c)

    import functools

    from sfdia.errors import SfdiaError
    from sfdia.evaluation.sweep import warm_up

    try:
        with study_fleet.layer(args, "our scheme's cases", log=log,
                               warmup=functools.partial(warm_up, next(iter(models.values())))
                               ) as ex:
            results = run_sets(rows, recs, H, onsets, log, ex, fast)
            execution = study_fleet.execution(ex)
    except SfdiaError as exc:
        print(f"peers: error: {exc}", file=sys.stderr)
        return 2
    total = time.perf_counter() - t_start

    cmd = "python benchmarks/peers.py " + " ".join(sys.argv[1:] if argv is None else argv)
    md = [f"# Peers ({'quick' if args.quick else 'full'} run)", "",
          f"{when:%Y-%m-%d %H:%M %Z}, {machine()}; total {total:.0f} s.", "",
          "Versions: " + ", ".join(f"{k} {v}" for k, v in vers.items()) + ".", "",
          f"Command: `{cmd.strip()}`", "",
          f"Training data `{train_p.name}`, validation `{val_p.name}`; models "
          + ", ".join(f"`{p}`" for p in model_dirs) + ".", "",
          f"Evaluation recordings: hot WHTC at 10 Hz, seeds {', '.join(map(str, seeds))}"
          + (f"; held-out: seed {args.holdout}" if args.holdout is not None else "") + f". "
          f"Onsets {', '.join(f'{x:g}' for x in onsets)} s, both signs; window {WINDOW_S:g} s. "
          "H = 50 % of the validation range: " + ", ".join(
              f"{s} {H[s]:.3f} {CFG[s].unit}" for s in MON) + ".", "",
          "Step and ramp cells: median / max delay in s of the cases detected within the "
          "window, with the number missed; false acc.: decisions switching on in the fault-free "
          "runs; RMS % replaced: median over the cases of the replacement's RMS % while "
          "accommodated. Scheme rows: our scheme as it runs (own thresholds, settings, learning "
          "on); its T_slow is shown under its own rule.", ""]
    for c in checks:
        md.append(f"- {c}")
    md.append("")
    md.append("## Calibration on the validation data (5 Hz)")
    for s in MON:
        md += ["", f"### {s} ({CFG[s].unit})", "", calibration_table(rows, s)]
    records = []
    for hold in ((False, True) if args.holdout is not None else (False,)):
        for rule in RULES:
            md += ["", f"## {'Held-out recording' if hold else 'Evaluation recordings'}: "
                   f"rule `{rule}`"]
            for s in MON:
                tab, rec = sensor_table(rows, results, rule, s, H[s], hold)
                md += ["", f"### {s} ({CFG[s].unit})", "", tab]
                records += rec
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md) + "\n")
    doc = {"format": "sfdia-peers/1", "date": when.isoformat(), "machine": machine(),
           "versions": vers, "command": cmd.strip(), "total_s": total, "quick": args.quick,
           "execution": execution, "seeds": seeds, "holdout": args.holdout, "onsets_s": onsets, "window_s": WINDOW_S,
           "H": H, "train": str(train_p), "val": str(val_p),
           "models": [str(p) for p in model_dirs], "threshold_checks": checks,
           "estimators": [{"key": r.key, "label": r.label, "kind": r.kind, "inputs": r.inputs,
                           "chosen": r.chosen, "fit_s": r.fit_s,
                           "calibration": r.calib} for r in rows],
           "summary": records,
           "cases": {f"{k[0]} | {k[1]}": v["cases"] for k, v in results.items()}}
    json_p = args.out.with_suffix(".json")
    json_p.write_text(json.dumps(jsonable(doc), indent=1))
    log("\n".join(md))
    log(f"\nwritten {args.out} and {json_p}; total {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
