"""Training both estimator banks on fault-free data (seed §5.1).

For every monitored sensor i, two hybrid estimators are fitted:

* residual bank g_i: inputs = trusted sensors (and history features of trusted sensors);
* approximation bank f_i: inputs = every other sensor (and history features, except those of i).

Each is ADALINE by least squares, then one sequential EMRAN pass (E3 = 0.01, η = 1e-6, the seed's
training settings) for every point of a grid over E1, E2 and λ (seed Table 2 ranges); the point with
the lowest RMS % error (seed eq. 26) on the validation data wins. Grid points run in parallel threads
(the compiled passes release the GIL).
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.evaluation.metrics import rms_pct
from sfdia.io.table import Table
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.scheme.model import Feature, Model, feature_matrix
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import SensorConfig


def _rms(y: np.ndarray, yhat: np.ndarray) -> float:
    """Seed eq. 26 (:func:`sfdia.evaluation.metrics.rms_pct`), NaN when nothing is comparable."""
    r = rms_pct(y, yhat)
    return float("nan") if r is None else r


@dataclass(frozen=True)
class SearchGrid:
    """Hyper-parameter grid (seed Table 2: E1 0.1–0.3, E2 0.2–0.8, λ 0.1–1)."""

    E1: tuple[float, ...] = (0.1, 0.2, 0.3)
    E2: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8)
    lam: tuple[float, ...] = (0.1, 0.3, 0.5, 1.0)

    @classmethod
    def quick(cls) -> SearchGrid:
        return cls(E1=(0.1, 0.3), E2=(0.2, 0.5), lam=(0.3, 0.8))

    @classmethod
    def single(cls, E1: float, E2: float, lam: float) -> SearchGrid:
        return cls((E1,), (E2,), (lam,))

    def points(self) -> list[tuple[float, float, float]]:
        return list(itertools.product(self.E1, self.E2, self.lam))

    def check(self) -> None:
        for name, lo, hi in (("E1", 0.0, 10.0), ("E2", 0.0, 10.0), ("lam", 0.0, 10.0)):
            vals = getattr(self, name)
            if not vals or any(not (lo < v <= hi) for v in vals):
                raise ConfigError(f"search grid {name}: expected values in ({lo}, {hi}], got {vals}")


@dataclass
class NetReport:
    bank: str
    sensor: str
    inputs: list[str]
    E1: float
    E2: float
    lam: float
    neurons: int
    rms_pct_train: float
    rms_pct_val: float
    rms_pct_val_linear: float
    grid: list[dict[str, float]] = field(default_factory=list)


@dataclass
class TrainResult:
    model: Model
    reports: list[NetReport]
    seconds: float

    def table_rows(self) -> list[dict[str, Any]]:
        return [
            {"bank": r.bank, "sensor": r.sensor, "inputs": len(r.inputs), "E1": r.E1, "E2": r.E2,
             "lambda": r.lam, "neurons": r.neurons, "rms_pct_val": r.rms_pct_val,
             "rms_pct_val_linear": r.rms_pct_val_linear, "rms_pct_train": r.rms_pct_train}
            for r in self.reports
        ]


OWN_HISTORY = ("none", "residual", "both")


def default_inputs(config: SensorConfig, features: Sequence[Feature],
                   own_history: bool | str = "none") -> tuple[list[list[str]], list[list[str]]]:
    """Residual bank: trusted sensors and their features; approximation: all but the sensor itself.

    ``own_history`` (``"none"``, ``"residual"``, ``"both"``; ``True`` = ``"both"``): the residual
    bank (and with ``"both"`` the approximation bank) of sensor i also takes the history features
    of sensor i itself, never its current value. A slow sensor (a temperature) is best predicted
    from its own recent past; a failure enters that past only through the low-pass, and not at all
    once the sensor is accommodated (the compiled step holds an accommodated sensor's history), so
    the residual of a step failure persists. In the approximation bank the held history makes the
    estimate stay near the last healthy value: good for a sensor that barely moves, poor during a
    warm-up, hence ``"residual"``.
    """
    mode = {True: "both", False: "none"}.get(own_history, own_history)  # type: ignore[call-overload]
    if mode not in OWN_HISTORY:
        raise ConfigError(f"own_history {own_history!r}; allowed: {', '.join(OWN_HISTORY)}")
    trusted = set(config.trusted)
    res, app = [], []
    for name in config.monitored:
        own = [f.name for f in features if f.source == name]
        res.append([n for n in config.trusted] + [f.name for f in features if f.source in trusted]
                   + (own if mode != "none" else []))
        app.append([n for n in config.names if n != name]
                   + [f.name for f in features if f.source != name]
                   + (own if mode == "both" else []))
    return res, app


def _usable(X: np.ndarray, mask: np.ndarray | None, config: SensorConfig) -> np.ndarray:
    """Complete rows whose every value lies inside its sensor's valid range: the scheme takes a
    value outside the range as invalid (accommodated, never learnt from), so training must not
    fit it either, and one absurd value would wreck the [0, 1] scaling."""
    lo = np.array([s.lo for s in config.sensors])
    hi = np.array([s.hi for s in config.sensors])
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(X) & (X >= lo) & (X <= hi), axis=1)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    return ok


def out_of_range_counts(X: np.ndarray, config: SensorConfig) -> dict[str, int]:
    """Per sensor, the finite values of ``X`` outside the sensor's valid range (not trained on)."""
    out = {}
    for j, s in enumerate(config.sensors):
        x = X[:, j]
        with np.errstate(invalid="ignore"):
            n = int(np.sum(np.isfinite(x) & ((x < s.lo) | (x > s.hi))))
        if n:
            out[s.name] = n
    return out


def train(
    train_data: Table,
    val_data: Table,
    config: SensorConfig,
    *,
    rate_hz: float | None = None,
    features: Sequence[Feature] = (),
    grid: SearchGrid | None = None,
    base: EmranConfig | None = None,
    settings: SchemeSettings | None = None,
    train_mask: np.ndarray | None = None,
    val_mask: np.ndarray | None = None,
    passes: int = 1,
    feature_search: bool = False,
    n_jobs: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    own_history: bool | str = "none",
) -> TrainResult:
    """Fit both banks with a hyper-parameter search; returns the model (no thresholds yet).

    ``own_history``: see :func:`default_inputs` (monitored sensors' own history features).
    ``feature_search``: every network also tries its inputs *without* the history features, and
    keeps whichever input set validates better (history helps thermal sensors, rarely pressures).
    """
    t_start = time.perf_counter()
    grid = grid or SearchGrid()
    grid.check()
    if settings is not None:
        settings.check_sensors(config.monitored)  # per-sensor settings name monitored sensors
    base = base or EmranConfig(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6)
    names = config.names
    Xtr = train_data.array(names)
    Xva = val_data.array(names)
    if rate_hz is None:
        dt = np.median(np.diff(train_data.t)) if len(train_data) > 1 else 0.0
        if not dt > 0:
            raise DataError("cannot infer the sample rate of the training data; pass rate_hz")
        rate_hz = float(round(1.0 / dt, 6))
    for f in features:
        config.index(f.source)
    ok_tr = _usable(Xtr, train_mask, config)
    ok_va = _usable(Xva, val_mask, config)
    if ok_tr.sum() < 50:
        raise DataError(f"only {int(ok_tr.sum())} usable (complete, fault-free) training samples")
    if ok_va.sum() < 10:
        raise DataError(f"only {int(ok_va.sum())} usable validation samples")
    m = len(names)
    # scaling over the usable training data: features in [0, 1]
    proto = Model(config, rate_hz, list(features), np.zeros(m + len(features)),
                  np.ones(m + len(features)), [], [], [], [])
    Ftr_raw = feature_matrix(proto, np.where(np.isfinite(Xtr), Xtr, np.nan))
    lo = np.nanmin(Ftr_raw[ok_tr], axis=0)
    hi = np.nanmax(Ftr_raw[ok_tr], axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    # a sensor that never moves in the training data cannot be estimated
    flat = [names[j] for j in range(m) if hi[j] - lo[j] <= 1e-12]
    if set(flat) & set(config.monitored):
        raise DataError(f"monitored sensor(s) {sorted(set(flat) & set(config.monitored))} are constant "
                        "in the training data; nothing to learn")
    proto.lo, proto.span = lo, span
    Ftr = feature_matrix(proto, Xtr)
    Fva = feature_matrix(proto, Xva)
    ttr = train_data.t - train_data.t[0]
    res_in, app_in = default_inputs(config, features, own_history)
    res_static, app_static = default_inputs(config, ())
    fnames = proto.feature_names
    jobs = []
    for bank, ins, static in (("residual", res_in, res_static),
                              ("approximation", app_in, app_static)):
        for i, name in enumerate(config.monitored):
            cands = [ins[i]]
            if feature_search and features and static[i] != ins[i]:
                cands.append(static[i])
            jobs.append((bank, name, cands))
    points = grid.points()
    total = sum(len(c) for _, _, c in jobs) * len(points)
    done = [0]

    def fit_one(bank: str, name: str, ins: list[str], pt: tuple[float, float, float]):
        j = config.index(name)
        idx = [fnames.index(n) for n in ins]
        cfg = replace(base, E1=pt[0], E2=pt[1], lam=pt[2])
        est = HybridEstimator(len(idx), cfg)
        est.fit(Ftr[:, idx], Ftr[:, j], t=ttr, passes=passes, mask=ok_tr)
        yv = est.predict(np.where(np.isfinite(Fva[:, idx]), Fva[:, idx], 0.0))
        y_true = Xva[:, j]
        yhat = lo[j] + span[j] * yv
        r = _rms(np.where(ok_va, y_true, np.nan), yhat)
        return est, r

    n_jobs = n_jobs or os.cpu_count() or 1
    reports: list[NetReport] = []
    estimators: dict[tuple[str, str], HybridEstimator] = {}
    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        chosen_inputs: dict[tuple[str, str], list[str]] = {}
        for bank, name, cands in jobs:
            futures = [(pool.submit(fit_one, bank, name, ins, pt), pt, ins)
                       for ins in cands for pt in points]
            results = []
            for fut, pt, ins in futures:
                est, r = fut.result()
                results.append((r if np.isfinite(r) else np.inf, pt, est, ins))
                done[0] += 1
                if progress:
                    progress(done[0], total, f"{bank} {name}")
            best_r, best_pt, best, ins = min(results, key=lambda z: (z[0], z[2].neurons))
            chosen_inputs[(bank, name)] = ins
            results = [z[:3] for z in results if z[3] == ins]
            j = config.index(name)
            idx = [fnames.index(n) for n in ins]
            ytr = lo[j] + span[j] * best.predict(np.where(np.isfinite(Ftr[:, idx]), Ftr[:, idx], 0.0))
            ylin = lo[j] + span[j] * best.predict_linear(np.where(np.isfinite(Fva[:, idx]), Fva[:, idx], 0.0))
            reports.append(NetReport(
                bank, name, ins, best_pt[0], best_pt[1], best_pt[2], best.neurons,
                _rms(np.where(ok_tr, Xtr[:, j], np.nan), ytr),
                float(best_r), _rms(np.where(ok_va, Xva[:, j], np.nan), ylin),
                [{"E1": p[0], "E2": p[1], "lambda": p[2], "rms_pct_val": float(r), "neurons": e.neurons}
                 for r, p, e in results],
            ))
            estimators[(bank, name)] = best
    vrange = {n: (float(np.nanmin(Xva[ok_va, j])), float(np.nanmax(Xva[ok_va, j])))
              for j, n in enumerate(names)}
    model = Model(
        config=config, rate_hz=rate_hz, features=list(features), lo=lo, span=span,
        residual=[estimators[("residual", n)] for n in config.monitored],
        residual_inputs=[chosen_inputs[("residual", n)] for n in config.monitored],
        approximation=[estimators[("approximation", n)] for n in config.monitored],
        approximation_inputs=[chosen_inputs[("approximation", n)] for n in config.monitored],
        settings=settings or SchemeSettings(),
        validation_range=vrange,
        training={
            "train_samples": len(train_data), "train_usable": int(ok_tr.sum()),
            "val_samples": len(val_data), "val_usable": int(ok_va.sum()),
            "train_duration_s": float(ttr[-1]) if len(ttr) else 0.0,
            "train_source": train_data.meta.get("source", ""),
            "val_source": val_data.meta.get("source", ""),
            "grid": {"E1": list(grid.E1), "E2": list(grid.E2), "lambda": list(grid.lam)},
            "feature_search": feature_search,
            "rms_pct_val": {f"{r.bank}.{r.sensor}": r.rms_pct_val for r in reports},
            "base": base.to_dict(), "passes": passes, "own_history": own_history,
            "train_notes": list(train_data.notes), "val_notes": list(val_data.notes),
            "train_out_of_range": out_of_range_counts(Xtr, config),
            "val_out_of_range": out_of_range_counts(Xva, config),
            "train_ranges": {n: [float(lo[j]), float(lo[j] + span[j])] for j, n in enumerate(names)},
        },
        t_trained_s=float(ttr[-1]) * passes if len(ttr) else 0.0,
    )
    return TrainResult(model, reports, time.perf_counter() - t_start)
