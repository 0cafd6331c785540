"""Training and calibrating the generalised scheme (every sensor monitored;
:mod:`sfdia.scheme.generalised`).

For m sensors: set k (k = 1 … m) has one estimator of every other sensor j from the sensors
other than j and k and the history features of those — m·(m − 1) residual estimators — and with
``pairs`` every pair {k, l} a set of its own (one estimator of every j outside the pair, from the
sensors other than j, k and l). Each sensor also gets an accommodation estimator from every other
sensor. Every estimator is linear in its parameters (``ridge`` affine, ``poly2`` quadratic), fitted
by ridge regression (:func:`sfdia.nets.basis.fit_basis`'s penalty, relative to the data's own
scale) over the penalty grid with one Gram matrix per input set; a residual estimator keeps the
penalty (and, with history features, the input set with or without them) of the lowest nominal
detection peak on the validation data (:func:`sfdia.training.fit.detection_peak`), an
accommodation estimator the lowest validation RMS %.

Thresholds per residual by the project's calibration (``ours``, :mod:`sfdia.training.tune`): the
scheme runs over the validation data with nothing decided, and T_fast = f·max|fast|,
T_slow = f·max(max|slow|, 0.75·max|fast|), each after the warm-up of every recording, with the
optional Gumbel floor of ``target_hours``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError, ModelError
from sfdia.io.table import Table
from sfdia.nets.basis import KIND_QUADRATIC, basis_kind, design
from sfdia.scheme.generalised import (
    FAMILIES,
    GeneralisedModel,
    GeneralisedScheme,
    LinearNet,
    Residual,
    ResidualThresholds,
    check_settings,
)
from sfdia.scheme.model import Feature, feature_matrix
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import SensorConfig, config_from_dict
from sfdia.training.fit import (
    RIDGE_GRID,
    _rate_of,
    _rms,
    detection_peak,
    out_of_range_counts,
    usable_pair,
)
from sfdia.training.nominal import calibration_warmup, gumbel_level, recording_ranges
from sfdia.training.tune import SLOW_FLOOR

#: training rows used per estimator at most (evenly spaced): a smooth map of a few inputs is fitted
#: about as well from 8 000 rows spread over the data as from 65 000, at an eighth of the cost
MAX_ROWS = 8000


@dataclass
class GeneralisedTrainResult:
    model: GeneralisedModel
    rows: list[dict[str, Any]]
    seconds: float


def set_inputs(config: SensorConfig, features: Sequence[Feature], excluded: Sequence[str],
               target: str) -> list[str]:
    """The inputs of the estimator of ``target`` in the set excluding ``excluded``: every other
    sensor and every history feature of those (never the target's own)."""
    out = set(excluded) | {target}
    return ([n for n in config.names if n not in out]
            + [f.name for f in features if f.source not in out])


def _ridge_solve(Gm: np.ndarray, b: np.ndarray, ridge: float) -> np.ndarray:
    """:func:`sfdia.nets.basis.fit_basis` from its normal equations."""
    reg = float(ridge) * max(1.0, float(np.trace(Gm)) / Gm.shape[0]) * np.eye(Gm.shape[0])
    reg[0, 0] = 0.0
    return np.linalg.solve(Gm + reg, b)


def train_generalised(
    train_data: Table,
    val_data: Table,
    config: SensorConfig,
    *,
    rate_hz: float | None = None,
    features: Sequence[Feature] = (),
    family: str = "poly2",
    ridge_grid: Sequence[float] = RIDGE_GRID,
    feature_search: bool = False,
    pairs: bool = False,
    settings: SchemeSettings | None = None,
    train_mask: np.ndarray | None = None,
    val_mask: np.ndarray | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> GeneralisedTrainResult:
    """Fit every residual set and the accommodation estimators (module docstring); the model
    has no thresholds yet (:func:`tune_generalised`).

    Long on purpose: one keyword per training option, as :func:`sfdia.training.fit.train` and
    ``sfdia train --every-sensor`` have them.
    """
    t_start = time.perf_counter()
    _check_options(config, family, ridge_grid, pairs)
    names = config.names
    m = len(names)
    settings = settings or SchemeSettings()
    check_settings(settings)
    for f in features:
        config.index(f.source)
    Xtr = train_data.array(names)
    Xva = val_data.array(names)
    if rate_hz is None:
        rate_hz = _rate_of(train_data)
    ok_tr, ok_va = usable_pair(Xtr, Xva, train_mask, val_mask, config)
    proto = _scaled_prototype(config, rate_hz, features, Xtr, ok_tr)
    lo, span = proto.lo, proto.span
    Ftr = feature_matrix(proto, Xtr)  # type: ignore[arg-type]
    Fva = feature_matrix(proto, Xva)  # type: ignore[arg-type]
    # evenly spaced usable training rows (MAX_ROWS at most)
    rows_tr = np.flatnonzero(ok_tr & np.all(np.isfinite(Ftr), axis=1))
    if rows_tr.size > MAX_ROWS:
        rows_tr = rows_tr[np.linspace(0, rows_tr.size - 1, MAX_ROWS).round().astype(np.int64)]
    alphas = sorted(float(a) for a in ridge_grid)
    fit = _Fitting(config, list(features), proto.feature_names, lo, span, Xva,
                   ok_va & np.all(np.isfinite(Fva), axis=1), alphas, rate_hz, settings,
                   feature_search, _Gram(Ftr[rows_tr], Fva, m, basis_kind(FAMILIES[family])))
    jobs = _jobs(names, pairs)
    reports: list[dict[str, Any]] = []
    residuals: list[Residual] = []
    acc: dict[str, tuple[LinearNet, list[str]]] = {}
    for n_done, (bank, ex, target) in enumerate(jobs):
        a_best, ins_best, p_best, rms_best, peak_best = fit.best(bank, ex, target)
        net = LinearNet(family, a_best, np.ascontiguousarray(p_best))
        if bank == "residual":
            residuals.append(Residual(ex, target, list(ins_best), net))
        else:
            acc[target] = (net, list(ins_best))
        reports.append({"bank": bank, "set": "+".join(ex), "sensor": target,
                        "inputs": len(ins_best), "history": len(ins_best) > len(
                            [n for n in ins_best if n in names]),
                        "family": family, "ridge": a_best, "rms_pct_val": rms_best,
                        "peak_val": peak_best if bank == "residual" else float("nan")})
        if progress:
            progress(n_done + 1, len(jobs), f"{bank} {'+'.join(ex) + ':' if ex else ''}{target}")
    vrange = {n: (float(np.nanmin(Xva[ok_va, j])), float(np.nanmax(Xva[ok_va, j])))
              for j, n in enumerate(names)}
    model = GeneralisedModel(
        config, rate_hz, list(features), lo, span, residuals,
        [acc[n][0] for n in names], [acc[n][1] for n in names], settings=settings,
        validation_range=vrange,
        training={
            "structure": "generalised", "pairs": pairs, "family": family,
            "ridge_grid": alphas, "feature_search": feature_search,
            "train_samples": len(train_data), "train_usable": int(ok_tr.sum()),
            "train_rows_fitted": int(rows_tr.size),
            "val_samples": len(val_data), "val_usable": int(ok_va.sum()),
            "train_source": train_data.meta.get("source", ""),
            "val_source": val_data.meta.get("source", ""),
            "train_out_of_range": out_of_range_counts(Xtr, config),
            "val_out_of_range": out_of_range_counts(Xva, config),
            "train_ranges": {n: [float(lo[j]), float(lo[j] + span[j])]
                             for j, n in enumerate(names)},
            "networks": reports,
        })
    model.check()
    return GeneralisedTrainResult(model, reports, time.perf_counter() - t_start)


def _check_options(config: SensorConfig, family: str, ridge_grid: Sequence[float],
                   pairs: bool) -> None:
    """One ConfigError for a family, ridge grid or configuration the generalised scheme cannot
    be trained with."""
    if family not in FAMILIES:
        raise ConfigError(f"estimator family {family!r} for every sensor monitored; allowed: "
                          f"{', '.join(FAMILIES)} (the generalised scheme fits m·(m − 1) "
                          "estimators and evaluates them every sample)")
    if not ridge_grid or any(not (isinstance(a, int | float) and 0 < a < 10) for a in ridge_grid):
        raise ConfigError(f"ridge grid: expected penalties in (0, 10), got {list(ridge_grid)}")
    m = len(config.names)
    if m < 3:
        raise ConfigError(f"{config.source}: every sensor monitored needs at least 3 sensors (a "
                          f"set excluding one sensor must still estimate another from a third); "
                          f"got {m}")
    if pairs and m < 4:
        raise ConfigError("pair sets need at least 4 sensors")


def _scaled_prototype(config: SensorConfig, rate_hz: float, features: Sequence[Feature],
                      Xtr: np.ndarray, ok_tr: np.ndarray) -> GeneralisedModel:
    """A model without networks whose feature scaling (``lo``, ``span``) spans the usable
    training rows; one DataError for a sensor constant there."""
    names = config.names
    m, nq = len(names), len(features)
    proto = GeneralisedModel(config, rate_hz, list(features), np.zeros(m + nq), np.ones(m + nq),
                             [], [], [])
    Fraw = feature_matrix(proto, np.where(np.isfinite(Xtr), Xtr, np.nan))  # type: ignore[arg-type]
    lo = np.nanmin(Fraw[ok_tr], axis=0)
    hi = np.nanmax(Fraw[ok_tr], axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    flat = [names[j] for j in range(m) if hi[j] - lo[j] <= 1e-12]
    if flat:
        raise DataError(f"sensor(s) {flat} are constant in the training data; with every sensor "
                        "monitored each must be estimated from the others")
    proto.lo, proto.span = lo, span
    return proto


def _jobs(names: Sequence[str], pairs: bool) -> list[tuple[str, tuple[str, ...], str]]:
    """The fits, in order: (bank, excluded sensors, target) of the residuals of single (and
    pair) sets, then the accommodation estimators."""
    m = len(names)
    excl_sets: list[tuple[str, ...]] = [(k,) for k in names]
    if pairs:
        excl_sets += [(names[a], names[b]) for a in range(m) for b in range(a + 1, m)]
    jobs: list[tuple[str, tuple[str, ...], str]] = []
    for ex in excl_sets:
        jobs += [("residual", ex, j) for j in names if j not in ex]
    jobs += [("accommodation", (), j) for j in names]
    return jobs


class _Gram:
    """One least-squares design for every job.

    Every estimator's basis is a subset of the columns of the basis over *all* features (1, x_a,
    x_a·x_b), so one Gram matrix ``G`` over all of them, and one right-hand side ``B`` per
    target, serve every job as sub-blocks: m·(m − 1) fits for the price of one design. ``P_va``
    the full basis over the validation rows."""

    def __init__(self, F_rows: np.ndarray, Fva: np.ndarray, m: int, kind: int) -> None:
        self.kind = kind
        P_tr = design(F_rows, kind)
        self.P_va = design(np.nan_to_num(Fva), kind)
        self.G = P_tr.T @ P_tr
        self.B = P_tr.T @ F_rows[:, :m]
        nfeat = F_rows.shape[1]
        self.pair_col = np.full((nfeat, nfeat), -1, dtype=np.int64)
        a_i, b_i = np.triu_indices(nfeat)
        self.pair_col[a_i, b_i] = 1 + nfeat + np.arange(a_i.size)

    def columns(self, idx: list[int]) -> list[int]:
        """The full basis' columns of the basis over features ``idx``, in :func:`design`'s order."""
        cols = [0] + [1 + i for i in idx]
        if self.kind == KIND_QUADRATIC:  # every product x_a·x_b, a ≤ b in idx's order
            cols += [int(self.pair_col[min(x, y), max(x, y)])
                     for q, x in enumerate(idx) for y in idx[q:]]
        return cols


@dataclass
class _Fitting:
    """What every job's fit shares: the configuration and features, the feature names and
    scaling, the validation readings and their usable rows, the ridge penalties, the rate and
    settings of the detection-peak score, whether the inputs without history are tried too, and
    the design."""

    config: SensorConfig
    features: list[Feature]
    fnames: list[str]
    lo: np.ndarray
    span: np.ndarray
    Xva: np.ndarray
    va_ok: np.ndarray
    alphas: list[float]
    rate_hz: float
    settings: SchemeSettings
    feature_search: bool
    gram: _Gram

    def best(self, bank: str, ex: tuple[str, ...],
             target: str) -> tuple[float, list[str], np.ndarray, float, float]:
        """The best (ridge, inputs, parameters, validation RMS, detection peak) of one job: the
        lowest detection peak for a residual, the lowest RMS for an accommodation estimator."""
        names = self.config.names
        j = names.index(target)
        full = (set_inputs(self.config, self.features, ex, target) if bank == "residual"
                else set_inputs(self.config, self.features, (), target))
        cands = [full]
        static = [n for n in full if n in names]
        if self.feature_search and self.features and static != full:
            cands.append(static)
        y_va = self.Xva[:, j]
        best: tuple[float, float, list[str], np.ndarray, float, float] | None = None
        for ins in cands:
            cols = self.gram.columns([self.fnames.index(n) for n in ins])
            Gm = self.gram.G[np.ix_(cols, cols)]
            b = self.gram.B[cols, j]
            Pv = self.gram.P_va[:, cols]
            for a in self.alphas:
                p = _ridge_solve(Gm, b, a)
                yhat = self.lo[j] + self.span[j] * (Pv @ p)
                rms = _rms(np.where(self.va_ok, y_va, np.nan), yhat)
                peak = (detection_peak(y_va, yhat, self.va_ok, self.rate_hz,
                                       self.settings.omega_fast, self.settings.omega_slow)
                        if bank == "residual" else rms)
                score = peak if np.isfinite(peak) else np.inf
                if best is None or score < best[0]:
                    best = (score, a, ins, p, rms, peak)
        assert best is not None
        return best[1:]


def tune_generalised(model: GeneralisedModel, val_data: Table, *, fast_factor: float = 1.25,
                     slow_factor: float = 1.25, target_hours: float | None = None,
                     block_s: float = 60.0, h_pct: float = 50.0,
                     mask: np.ndarray | None = None) -> tuple[ResidualThresholds,
                                                              list[dict[str, Any]]]:
    """Per-residual thresholds by the ``ours`` rule (module docstring); returns them and one row
    per sensor: its validation range, H, and the largest T_slow of its own residuals over the
    sets (the smallest step of the sensor every set must see)."""
    for label, f in (("fast", fast_factor), ("slow", slow_factor)):
        if not (math.isfinite(f) and f > 0):
            raise ConfigError(f"{label} factor: expected a number > 0, got {f}")
    if target_hours is not None and not (math.isfinite(target_hours) and target_hours > 0):
        raise ConfigError(f"target_hours: expected a number of hours > 0, got {target_hours}")
    nr = len(model.residuals)
    inf = ResidualThresholds(np.full(nr, np.inf), np.full(nr, np.inf),
                             labels=[r.label for r in model.residuals])
    sch = GeneralisedScheme(model, model.settings, inf)
    S = val_data.array(model.config.names)
    t = val_data.t
    RF = np.full((len(t), nr), np.nan)
    RS = np.full((len(t), nr), np.nan)
    use = np.zeros(len(t), dtype=bool)
    warm = calibration_warmup(model.settings)
    for a, b in recording_ranges(val_data):
        if b - a < 2:
            continue
        tr = sch.run_recording(S[a:b], t[a:b])
        RF[a:b], RS[a:b] = tr.RF_all, tr.RS_all
        use[a:b] = t[a:b] - t[a] >= warm
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    names = model.config.names
    spec_lo = np.array([s.lo for s in model.config.sensors])
    spec_hi = np.array([s.hi for s in model.config.sensors])
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(S) & (S >= spec_lo) & (S <= spec_hi)
    Tf, Ts = np.empty(nr), np.empty(nr)
    per_res = []
    for r, res in enumerate(model.residuals):
        ok = use & valid[:, names.index(res.target)]
        if ok.sum() < 10:
            raise DataError(f"validation data: too few valid samples of {res.target} after the "
                            "warm-ups to calibrate its residuals")
        rf, rs = np.abs(RF[ok, r]), np.abs(RS[ok, r])
        fmax, smax = float(rf.max()), float(rs.max())
        tf = fast_factor * fmax
        ts = slow_factor * max(smax, SLOW_FLOOR * fmax)
        if target_hours is not None:
            block = max(1, round(block_s * model.rate_hz))
            nb = target_hours * 3600.0 / block_s
            g_f, g_s = gumbel_level(rf, block, nb), gumbel_level(rs, block, nb)
            tf = max(tf, g_f) if np.isfinite(g_f) else tf
            ts = max(ts, g_s) if np.isfinite(g_s) else ts
        Tf[r], Ts[r] = tf, ts
        per_res.append({"residual": res.label, "max_fast": fmax, "max_slow": smax,
                        "T_fast": float(tf), "T_slow": float(ts)})
    rows = []
    for n in names:
        own = [p for p, res in zip(per_res, model.residuals, strict=True) if res.target == n]
        lo_v, hi_v = model.validation_range.get(n, (np.nan, np.nan))
        H = h_pct / 100.0 * (hi_v - lo_v)
        worst = max(own, key=lambda p: p["T_slow"])
        rows.append({"sensor": n, "unit": model.config[n].unit, "val_min": lo_v, "val_max": hi_v,
                     "H": H, "T_slow_max": worst["T_slow"], "worst_set": worst["residual"],
                     "T_slow_median": float(np.median([p["T_slow"] for p in own])),
                     "detectable": bool(worst["T_slow"] < H)})
    details = {"fast_factor": fast_factor, "slow_factor": slow_factor,
               "target_hours": target_hours, "block_s": block_s, "warmup_s": warm,
               "val_samples": int(use.sum()), "residuals": per_res, "rows": rows}
    th = ResidualThresholds(Tf, Ts, "ours", details, [r.label for r in model.residuals])
    return th, rows


# --- model files -------------------------------------------------------------------------------
def generalised_manifest(model: GeneralisedModel) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The manifest entries and arrays of a generalised model (``structure = "generalised"``
    in an ``sfdia-model/1`` directory; :func:`sfdia.training.bundle.save_model` writes them)."""
    arrays: dict[str, np.ndarray] = {"lo": model.lo, "span": model.span}
    nets = []
    for r in model.residuals:
        key = f"residual.{r.label}"
        arrays[f"{key}.p"] = r.net.p
        nets.append({"bank": "residual", "set": "+".join(r.excluded), "sensor": r.target,
                     "key": key, "inputs": r.inputs, "family": r.net.family,
                     "ridge": r.net.ridge})
    for n, net, ins in zip(model.config.names, model.accommodation, model.accommodation_inputs,
                           strict=True):
        key = f"accommodation.{n}"
        arrays[f"{key}.p"] = net.p
        nets.append({"bank": "accommodation", "sensor": n, "key": key, "inputs": ins,
                     "family": net.family, "ridge": net.ridge})
    doc = {
        "structure": model.structure,
        "config": model.config.to_dict(),
        "rate_hz": model.rate_hz,
        "features": [{"source": f.source, "tau_s": f.tau_s} for f in model.features],
        "feature_names": model.feature_names,
        "scaling": {"lo": model.lo.tolist(), "span": model.span.tolist()},
        "networks": nets,
        "sets": model.set_names,
        "isolation_ratio": model.isolation_ratio,
        "isolation_persist_s": model.isolation_persist_s,
        "isolability": model.isolability() if model.thresholds is not None else None,
        "settings": model.settings.to_dict(),
        "thresholds": None if model.thresholds is None else model.thresholds.to_dict(),
        "validation_range": {n: list(v) for n, v in model.validation_range.items()},
        "training": model.training,
        "memory_bytes": model.memory_bytes(),
    }
    return doc, arrays


def generalised_from_manifest(manifest: dict[str, Any], arrays: dict[str, np.ndarray]
                              ) -> GeneralisedModel:
    """A generalised model back from its manifest and arrays; every part checked
    (:meth:`GeneralisedModel.check`), a missing or inconsistent entry one error naming it."""
    cfg = config_from_dict(manifest["config"], "manifest config")
    if not cfg.all_monitored:
        raise ModelError("structure generalised, but the configuration has trusted sensors")
    feats = [Feature(str(f["source"]), float(f["tau_s"])) for f in manifest.get("features", [])]
    for f in feats:
        cfg.index(f.source)

    def arr(key: str) -> np.ndarray:
        if key not in arrays:
            raise ModelError(f"networks.npz: missing array {key!r}")
        return np.asarray(arrays[key], dtype=np.float64)

    residuals, acc, acc_in = [], {}, {}
    for n in manifest["networks"]:
        fam = str(n["family"])
        if fam not in FAMILIES:
            raise ModelError(f"network {n.get('key')}: family {fam!r}; the generalised scheme "
                             f"evaluates {', '.join(FAMILIES)}")
        net = LinearNet(fam, float(n["ridge"]), arr(f"{n['key']}.p"))
        if n["bank"] == "residual":
            residuals.append(Residual(tuple(str(n["set"]).split("+")), str(n["sensor"]),
                                      [str(x) for x in n["inputs"]], net))
        elif n["bank"] == "accommodation":
            acc[str(n["sensor"])] = net
            acc_in[str(n["sensor"])] = [str(x) for x in n["inputs"]]
        else:
            raise ModelError(f"network {n.get('key')}: unknown bank {n['bank']!r}")
    missing = [s for s in cfg.names if s not in acc]
    if missing:
        raise ModelError(f"no accommodation estimator for {', '.join(missing)}")
    model = GeneralisedModel(
        cfg, float(manifest["rate_hz"]), feats, arr("lo"), arr("span"), residuals,
        [acc[s] for s in cfg.names], [acc_in[s] for s in cfg.names],
        settings=SchemeSettings.from_dict(manifest.get("settings") or {}),
        validation_range={k: (float(v[0]), float(v[1]))
                          for k, v in (manifest.get("validation_range") or {}).items()},
        training=dict(manifest.get("training") or {}),
        isolation_ratio=float(manifest.get("isolation_ratio", 0.9)),
        isolation_persist_s=float(manifest.get("isolation_persist_s", 0.5)))
    th = manifest.get("thresholds")
    if th is not None:
        model.thresholds = ResidualThresholds.from_dict(th, [r.label for r in residuals])
    for label, v in (("isolation_ratio", model.isolation_ratio),
                     ("isolation_persist_s", model.isolation_persist_s)):
        if not (math.isfinite(v) and v >= 0):
            raise ModelError(f"{label}: expected a number ≥ 0, got {v}")
    model.check()
    return model
