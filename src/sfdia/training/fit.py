"""Training both estimator banks on fault-free data (seed §5.1).

For every monitored sensor i, two hybrid estimators are fitted:

* residual bank g_i: inputs = trusted sensors (and history features of trusted sensors);
* approximation bank f_i: inputs = every other sensor (and history features, except those of i).

Each is ADALINE by least squares, then one sequential EMRAN pass (E3 = 0.01, η = 1e-6, the seed's
training settings) for every point of a grid over E1, E2 and λ (seed Table 2 ranges); the point with
the lowest RMS % error (seed eq. 26) on the validation data wins. E2 is constant (the seed's one
value per model) unless ``base.E2_min`` is set: then each grid E2 is the start of the reference's
decay E2(t) = max(E2·γᵗ, E2_min) over the training time (``sfdia train --E2-min``). Grid points run in parallel threads
(the compiled passes release the GIL).

Beyond the seed, every network may choose among estimator *families*
(:data:`sfdia.nets.estimator.FAMILIES`: ``emran``, ``ridge``, ``poly2``, ``poly2+emran``), each with
its own grid (E1/E2/λ for an RBF part, the ridge penalty α for a ridge family), and by what matters
for its job (``select``):

* ``rms`` — the lowest validation RMS % (the seed's rule);
* ``detection`` (for the residual bank; the approximation bank, whose output replaces a failed
  sensor, keeps ``rms``) — the lowest *detection peak* on the validation data: the residual
  filtered as the scheme filters it (fast ω_fast, slow ω_slow, after a warm-up), peak =
  max(max|slow|, 0.75·max|fast|), which is what the calibration (:mod:`sfdia.training.tune`)
  scales T_slow from. The smallest fault a residual can show is set by that peak, not by the RMS:
  a network with a low RMS and rare large excursions is a poor detector.

The search picks on the validation data the thresholds are then calibrated on; say so where the
figures are used (the held-out test runs are the honest check).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from threading import Lock
from typing import TYPE_CHECKING, Any

import numpy as np

from sfdia.errors import ConfigError, DataError, SfdiaError
from sfdia.io.table import Table
from sfdia.nets import EmranConfig, HybridEstimator, rbfls
from sfdia.nets.accuracy import rms_pct
from sfdia.nets.basis import basis_kind, fit_basis
from sfdia.nets.estimator import FAMILIES, LSQ_RIDGE, check_family
from sfdia.scheme.model import Feature, Model, feature_matrix
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import SensorConfig
from sfdia.training.nominal import recording_ranges
from sfdia.training.tune import SLOW_FLOOR, affine_corrected

if TYPE_CHECKING:
    from sfdia.fleet.executor import Executor


def _rms(y: np.ndarray, yhat: np.ndarray) -> float:
    """Seed eq. 26 (:func:`sfdia.nets.accuracy.rms_pct`), NaN when nothing is comparable."""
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


def check_e2_floor(base: EmranConfig, grid: SearchGrid) -> None:
    """With a decaying E2 (``base.E2_min`` set), every E2 of the grid is where E2(t) =
    max(E2·γᵗ, E2_min) starts: a grid value below the floor is refused, naming both."""
    if base.E2_min is None:
        return
    low = [e for e in grid.E2 if e < base.E2_min]
    if low:
        raise ConfigError(f"E2_min = {base.E2_min:g} is above the search grid's E2 = "
                          f"{', '.join(f'{e:g}' for e in low)}: the decaying distance threshold "
                          "E2(t) = max(E2·γᵗ, E2_min) starts at each grid E2 and falls to "
                          "E2_min; give E2_min ≤ every E2 of the grid")


#: ridge penalties α (relative, :func:`sfdia.nets.basis.fit_basis`) tried for a ridge family
RIDGE_GRID = (1e-8, 1e-6, 1e-4, 1e-3, 1e-2)
#: a batch-fitted RBF part (``poly2+rbf``): width factors λ and penalties α tried
LS_LAMBDAS = (0.5, 1.0, 2.0, 4.0)
LS_RIDGE = (1e-7, 1e-5, 1e-3, 1e-2)
SELECT = ("rms", "detection")
#: seconds at the start of the validation data left out of the detection peak (filters settle)
SELECT_WARMUP_S = 30.0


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
    family: str = "emran"
    ridge: float = LSQ_RIDGE
    #: detection peak on the validation data in sensor units (module docstring); NaN if not used
    peak_val: float = float("nan")


@dataclass
class TrainResult:
    model: Model
    reports: list[NetReport]
    seconds: float

    def table_rows(self) -> list[dict[str, Any]]:
        return [
            {"bank": r.bank, "sensor": r.sensor, "family": r.family, "inputs": len(r.inputs),
             "E1": r.E1, "E2": r.E2, "lambda": r.lam, "ridge": r.ridge, "neurons": r.neurons,
             "rms_pct_val": r.rms_pct_val, "rms_pct_val_linear": r.rms_pct_val_linear,
             "rms_pct_train": r.rms_pct_train, "peak_val": r.peak_val}
            for r in self.reports
        ]


OWN_HISTORY = ("none", "residual", "both")
#: what the input scaling (and the training domain) is taken over (:func:`train`)
SCALE_ON = ("train", "train+val")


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


def usable_pair(Xtr: np.ndarray, Xva: np.ndarray, train_mask: np.ndarray | None,
                val_mask: np.ndarray | None, config: SensorConfig
                ) -> tuple[np.ndarray, np.ndarray]:
    """The usable rows (:func:`_usable`) of the training and the validation data; one DataError
    when fewer than 50 training or 10 validation rows are left."""
    ok_tr = _usable(Xtr, train_mask, config)
    ok_va = _usable(Xva, val_mask, config)
    if ok_tr.sum() < 50:
        raise DataError(f"only {int(ok_tr.sum())} usable (complete, fault-free) training samples")
    if ok_va.sum() < 10:
        raise DataError(f"only {int(ok_va.sum())} usable validation samples")
    return ok_tr, ok_va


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


def detection_peak(y: np.ndarray, yhat: np.ndarray, ok: np.ndarray, rate_hz: float,
                   omega_fast: float, omega_slow: float, warmup_s: float = SELECT_WARMUP_S,
                   *, recs: Sequence[tuple[int, int]] | None = None, adapted: bool = False,
                   lo_span: float = 1.0) -> float:
    """max(max|slow|, 0.75·max|fast|) of the residual y − ŷ filtered as the scheme filters it
    (first-order low-pass, a = exp(−ω/rate), from zero), over the ``ok`` samples after
    ``warmup_s``; samples that are not ``ok`` hold the filters (a residual of the held value).

    ``recs``: the [start, stop) sample ranges of the recordings joined in the data (default:
    one): each is filtered from zero after a warm-up of its own, as the calibration replays it
    (:func:`sfdia.training.tune.tune`); a start's transient the scheme decides nothing on then
    counts for no candidate. ``adapted``: each recording's residual is first corrected by its
    own affine fit on ŷ (:func:`sfdia.training.tune.affine_corrected`, ``lo_span`` the sensor's
    scaling span), what an adapted calibration (``tune(..., adapted=True)``) scales the
    thresholds from: the search then judges a candidate by the residual the fleet's thresholds
    will cover, not by the engine-to-engine offsets that guarded tracking takes out."""
    from scipy.signal import lfilter

    peaks = [0.0, 0.0]
    seen = False
    for a0, b0 in (recs or [(0, len(y))]):
        r = np.where(ok[a0:b0], y[a0:b0] - yhat[a0:b0], np.nan)
        use = ok[a0:b0] & (np.arange(b0 - a0) >= round(warmup_s * rate_hz))
        if not use.any():
            continue
        if adapted:
            r, _, _ = affine_corrected(y[a0:b0], yhat[a0:b0], use, lo_span)
            r = np.where(ok[a0:b0], r, np.nan)
        # hold: an unusable sample repeats the last usable residual (as the scheme holds a
        # filter); before the first usable one the filters rest at zero
        idx = np.where(np.isfinite(r), np.arange(len(r)), 0)
        np.maximum.accumulate(idx, out=idx)
        r = np.nan_to_num(r[idx])
        seen = True
        for k, omega in enumerate((omega_fast, omega_slow)):
            a = math.exp(-omega / rate_hz)
            peaks[k] = max(peaks[k], float(np.max(np.abs(lfilter([1.0 - a], [1.0, -a], r)[use]))))
    if not seen:
        return float("nan")
    return max(peaks[1], SLOW_FLOOR * peaks[0])


@dataclass(eq=False)
class _Search:
    """What every candidate fit of one training search shares: the scaled feature matrices,
    the usable rows, the validation data, the scaling and the settings. On a cluster it is sent
    once to each worker; its cache of what several candidates of a network share (the linear
    part, a batch RBF fit's centres and normal equations) is per process: the first candidate
    that needs an entry computes it, the others (threads of this process) wait for it."""

    config: SensorConfig
    Ftr: np.ndarray
    Fva: np.ndarray
    Xva: np.ndarray
    ok_tr: np.ndarray
    ok_va: np.ndarray
    ttr: np.ndarray
    lo: np.ndarray
    span: np.ndarray
    fnames: list[str]
    base: EmranConfig
    passes: int
    select: str
    settings: SchemeSettings
    rate_hz: float
    #: the BLAS's threads in the process that made the search (None: unknown): a worker fits
    #: with as many, since LAPACK's solves differ in their last bits with the thread count
    blas_threads: int | None = None
    #: the validation data's recordings and the detection peak's adapted correction
    #: (:func:`detection_peak`)
    val_recs: list[tuple[int, int]] = field(default_factory=list)
    adapted: bool = False
    _cache: dict[tuple, tuple[Lock, list]] = field(default_factory=dict, repr=False)
    _lock: Lock = field(default_factory=Lock, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d.pop("_cache"), d.pop("_lock")  # a cache and a lock of this process only
        return d

    def __setstate__(self, d: dict[str, Any]) -> None:
        self.__dict__.update(d, _cache={}, _lock=Lock())

    def shared(self, key: tuple, make: Callable[[], Any]) -> Any:
        with self._lock:
            lock, slot = self._cache.setdefault(key, (Lock(), []))
        with lock:
            if not slot:
                slot.append(make())
            return slot[0]

    def rows(self, j: int, idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        X = self.Ftr[:, idx]
        y = self.Ftr[:, j]
        ok = self.ok_tr & np.isfinite(y) & np.all(np.isfinite(X), axis=1)
        return X[ok], y[ok]

    def linear_for(self, j: int, idx: list[int], fam: str, alpha: float) -> np.ndarray:
        basis = FAMILIES[fam][0]
        return self.shared(("linear", j, tuple(idx), basis, alpha),
                           lambda: fit_basis(*self.rows(j, idx), basis_kind(basis), alpha))

    def ls_for(self, est: HybridEstimator, j: int, idx: list[int]):
        """Centres, widths and normal equations of a batch RBF fit, shared across penalties."""
        C = self.shared(("centres", j, tuple(idx)), lambda: rbfls.choose_centres(
            self.rows(j, idx)[0], int(est.config.n_max), seed=0))
        sig = rbfls.widths(C, est.config.lam)
        G, b = self.shared(("gram", j, tuple(idx), est.config.lam),
                           lambda: rbfls.gram(*self.rows(j, idx), est.kind, C, sig))
        return C, sig, G, b


def _fit_candidate(search: _Search, task: tuple[str, str, list[str], Any]
                   ) -> tuple[HybridEstimator, float, float]:
    """One candidate of one network: (bank, sensor, inputs, (family, ridge α, (E1, E2, λ))) →
    (the fitted estimator, its validation RMS %, its detection peak or NaN). A task of the
    execution layer on a cluster; the thread pool's work in this process."""
    bank, name, ins, (fam, alpha, pt) = task
    sr = search
    j = sr.config.index(name)
    idx = [sr.fnames.index(n) for n in ins]
    cfg = replace(sr.base, E1=pt[0], E2=pt[1], lam=pt[2])
    est = HybridEstimator(len(idx), cfg, family=fam, ridge=alpha)
    if est.rbf_fit == "ls":
        est.fit(sr.Ftr[:, idx], sr.Ftr[:, j], mask=sr.ok_tr, rbf=sr.ls_for(est, j, idx))
    else:
        est.fit(sr.Ftr[:, idx], sr.Ftr[:, j], t=sr.ttr, passes=sr.passes, mask=sr.ok_tr,
                linear=sr.linear_for(j, idx, fam, alpha))
    yv = est.predict(np.where(np.isfinite(sr.Fva[:, idx]), sr.Fva[:, idx], 0.0))
    y_true = sr.Xva[:, j]
    yhat = sr.lo[j] + sr.span[j] * yv
    r = _rms(np.where(sr.ok_va, y_true, np.nan), yhat)
    peak = float("nan")
    if sr.select == "detection" and bank == "residual":
        sj = sr.settings.for_sensor(name)
        peak = detection_peak(y_true, yhat, sr.ok_va & np.isfinite(yhat), sr.rate_hz,
                              sj.omega_fast, sj.omega_slow, recs=sr.val_recs or None,
                              adapted=sr.adapted, lo_span=float(sr.span[j]))
    return est, r, peak


def blas_threads() -> int | None:
    """The threads of this process's BLAS (threadpoolctl; None when it is not installed)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    n = [int(i["num_threads"]) for i in threadpool_info() if i.get("user_api") == "blas"]
    return max(n) if n else None


_BLAS: list[Any] = []  # this process's threadpoolctl controller (its introspection is slow)


def blas_limit(n: int | None) -> contextlib.AbstractContextManager[Any]:
    """BLAS threads = ``n`` while it lasts (nothing when ``n`` is None or threadpoolctl is not
    installed)."""
    if n is None:
        return contextlib.nullcontext()
    if not _BLAS:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _BLAS.append(None)
        else:
            _BLAS.append(ThreadpoolController())
    if _BLAS[0] is None:
        return contextlib.nullcontext()
    return _BLAS[0].limit(limits=n, user_api="blas")


def _fit_group(search: _Search, task: tuple[str, str, list[str], list[Any]]
               ) -> list[tuple[HybridEstimator, float, float]]:
    """A task of the search on a worker: candidates of one network that share what is costly
    (a batch RBF fit's normal equations at one λ), fitted with the BLAS threads of the process
    that made the search (bit for bit its numbers)."""
    bank, name, ins, cands = task
    with blas_limit(search.blas_threads):
        return [_fit_candidate(search, (bank, name, ins, c)) for c in cands]


def _search_on(executor: Executor, search: _Search, jobs: list[tuple[str, str, list]],
               candidates: Callable[[list[list[str]]], list[tuple[list[str], Any]]],
               order_key: Callable[[str, float, float, int], tuple], total: int,
               progress: Callable[[int, int, str], None] | None
               ) -> dict[tuple[str, str], tuple[list[tuple], HybridEstimator, int]]:
    """Every candidate of every network as one task of ``executor`` (``search`` sent to each
    worker once); per network the rows of its candidates in their order and the winner, as the
    thread pool finds them: the smallest ``order_key``, the first of equals. Only the best
    estimator so far of each network is kept while the results come in."""
    # a task: one candidate, or the candidates of a batch RBF fit at one λ (one normal
    # equations for every penalty)
    tasks: list[tuple[str, str, list[str], list[Any]]] = []
    where: list[tuple[tuple[str, str], list[int]]] = []
    rows_of: dict[tuple[str, str], list[tuple | None]] = {}
    for bank, name, cands in jobs:
        cs = candidates(cands)
        rows_of[(bank, name)] = [None] * len(cs)
        groups: dict[tuple, int] = {}
        for q, (ins, cand) in enumerate(cs):
            fam, _, pt = cand
            g = ((fam, tuple(ins), pt) if FAMILIES[fam][1] == "ls" else None)
            if g is not None and g in groups:
                k = groups[g]
                tasks[k][3].append(cand)
                where[k][1].append(q)
                continue
            if g is not None:
                groups[g] = len(tasks)
            tasks.append((bank, name, ins, [cand]))
            where.append(((bank, name), [q]))
    best: dict[tuple[str, str], tuple[tuple, HybridEstimator]] = {}
    done = 0
    for o in executor.map_unordered(_fit_group, tasks, shared=search):
        if not o.ok:
            if o.exception is not None:
                raise o.exception
            raise SfdiaError(f"training search: {o.item[0]} {o.item[1]}: {o.error}")
        net, qs = where[o.index]
        for q, cand, (est, r, peak) in zip(qs, o.item[3], o.value, strict=True):
            row = (r if np.isfinite(r) else np.inf, cand, est.neurons, o.item[2],
                   peak if np.isfinite(peak) else np.inf)
            rows_of[net][q] = row
            key = (*order_key(net[0], row[0], row[4], row[2]), q)
            if net not in best or key < best[net][0]:
                best[net] = (key, est)
            done += 1
            if progress:
                progress(done, total, f"{net[0]} {net[1]}")
    out = {}
    for net, rows in rows_of.items():
        assert all(r is not None for r in rows)  # every candidate exactly once
        key, est = best[net]
        out[net] = (rows, est, key[-1])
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
    families: Sequence[str] = ("emran",),
    select: str = "rms",
    ridge_grid: Sequence[float] = RIDGE_GRID,
    scale_on: str = "train",
    executor: Executor | None = None,
    adapted: bool = False,
) -> TrainResult:
    """Fit both banks with a hyper-parameter search; returns the model (no thresholds yet).

    Long on purpose: one keyword per training option, the names of ``sfdia train``'s options,
    of the pipeline's ``[train]`` settings and of the demo; every caller passes them by name.

    ``base``: the EMRAN settings every grid point shares (E1, E2 and λ are the grid's; default
    the seed's training settings, a constant E2); with ``base.E2_min`` each grid E2 decays to
    that floor over the training time (:class:`sfdia.nets.EmranConfig`), and an E2 of the grid
    below the floor is refused.
    ``own_history``: see :func:`default_inputs` (monitored sensors' own history features).
    ``feature_search``: every network also tries its inputs *without* the history features, and
    keeps whichever input set validates better (history helps thermal sensors, rarely pressures).
    ``families``: the estimator families each network may take (module docstring), each over
    its grid (``grid`` for an RBF part, ``ridge_grid`` for a ridge penalty); ``select``: ``rms``
    or ``detection`` (the residual bank by its detection peak, module docstring).
    ``adapted``: with ``select="detection"``, the detection peak of each validation recording
    after its own affine correction (:func:`detection_peak`): the search for a model whose
    thresholds are calibrated with ``tune(..., adapted=True)`` (guarded tracking).
    ``scale_on``: the data the input scaling — and with it the training domain of the scheme's
    domain check (``SchemeSettings.domain_margin``: a scaled input outside [−margin, 1 + margin])
    — is taken over: ``"train"`` (the usable training samples) or ``"train+val"`` (the usable
    training and validation samples). With ``"train+val"`` the domain is where the model has
    been fitted *or* validated: the validation data are the calibration data, so their residuals
    are what the thresholds cover, and a condition seen only there (a highway stretch, a
    trip's own long-term fuel trim) no longer blocks every decision.
    ``n_jobs``: threads of this process for the candidate fits (default: the cores).
    ``executor``: an execution layer of :mod:`sfdia.fleet`; on a cluster (local or by address)
    every candidate fit is a task of it instead (the data sent to each worker once), and the
    model is the one this process would choose, network for network.
    """
    t_start = time.perf_counter()
    grid = grid or SearchGrid()
    families = _check_train_options(config, grid, families, select=select, scale_on=scale_on,
                                    ridge_grid=ridge_grid, settings=settings)
    base = base or EmranConfig(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6)
    check_e2_floor(base, grid)
    names = config.names
    Xtr = train_data.array(names)
    Xva = val_data.array(names)
    if rate_hz is None:
        rate_hz = _rate_of(train_data)
    for f in features:
        config.index(f.source)
    ok_tr, ok_va = usable_pair(Xtr, Xva, train_mask, val_mask, config)
    proto = _scaled_model(config, rate_hz, features, (Xtr, ok_tr), (Xva, ok_va), scale_on)
    lo, span = proto.lo, proto.span
    Ftr = feature_matrix(proto, Xtr)
    Fva = feature_matrix(proto, Xva)
    ttr = train_data.t - train_data.t[0]
    jobs = _network_jobs(config, features, own_history, feature_search)
    points = _candidate_points(families, grid, ridge_grid)
    search = _Search(config, Ftr, Fva, Xva, ok_tr, ok_va, ttr, lo, span, proto.feature_names,
                     base, passes, select, settings or SchemeSettings(), rate_hz,
                     blas_threads() if executor is not None else None,
                     val_recs=[(a, b) for a, b in recording_ranges(val_data) if b - a >= 2],
                     adapted=bool(adapted))
    by_peak_of = {"residual": select == "detection", "approximation": False}
    found = _run_search(search, jobs, points, by_peak_of, executor=executor, n_jobs=n_jobs,
                        progress=progress)
    reports: list[NetReport] = []
    estimators: dict[tuple[str, str], HybridEstimator] = {}
    chosen_inputs: dict[tuple[str, str], list[str]] = {}
    for bank, name, _cands in jobs:
        report, best = _net_report(search, Xtr, bank, name, found[(bank, name)],
                                   by_peak_of[bank])
        reports.append(report)
        chosen_inputs[(bank, name)] = report.inputs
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
            "families": list(families), "select": select, "select_adapted": bool(adapted) and select == "detection",
            "ridge_grid": list(ridge_grid),
            "rms_pct_val": {f"{r.bank}.{r.sensor}": r.rms_pct_val for r in reports},
            "base": base.to_dict(), "passes": passes, "own_history": own_history,
            "scale_on": scale_on,
            "train_notes": list(train_data.notes), "val_notes": list(val_data.notes),
            "train_out_of_range": out_of_range_counts(Xtr, config),
            "val_out_of_range": out_of_range_counts(Xva, config),
            "train_ranges": {n: [float(lo[j]), float(lo[j] + span[j])] for j, n in enumerate(names)},
        },
        t_trained_s=float(ttr[-1]) * passes if len(ttr) else 0.0,
    )
    return TrainResult(model, reports, time.perf_counter() - t_start)


def _check_train_options(config: SensorConfig, grid: SearchGrid, families: Sequence[str], *,
                         select: str, scale_on: str, ridge_grid: Sequence[float],
                         settings: SchemeSettings | None) -> list[str]:
    """One ConfigError for an option :func:`train` cannot work with; the families checked."""
    if config.all_monitored:
        raise ConfigError(f"{config.source}: every sensor is monitored (no trusted sensor); such a "
                          "configuration is trained by sfdia.training.generalised."
                          "train_generalised (the generalised scheme; `sfdia train` chooses it "
                          "by itself)")
    grid.check()
    checked = [check_family(f) for f in families]
    if not checked or len(set(checked)) != len(checked):
        raise ConfigError(f"estimator families: expected distinct names among "
                          f"{', '.join(FAMILIES)}, got {list(checked)}")
    if select not in SELECT:
        raise ConfigError(f"network selection {select!r}; allowed: {', '.join(SELECT)}")
    if scale_on not in SCALE_ON:
        raise ConfigError(f"scale_on {scale_on!r}; allowed: {', '.join(SCALE_ON)}")
    if not ridge_grid or any(not (isinstance(a, int | float) and 0 < a < 10) for a in ridge_grid):
        raise ConfigError(f"ridge grid: expected penalties in (0, 10), got {list(ridge_grid)}")
    if settings is not None:
        settings.check_sensors(config.monitored)  # per-sensor settings name monitored sensors
    return checked


def _rate_of(train_data: Table) -> float:
    """The training data's sample rate from its median step (one DataError if it has none)."""
    dt = np.median(np.diff(train_data.t)) if len(train_data) > 1 else 0.0
    if not dt > 0:
        raise DataError("cannot infer the sample rate of the training data; pass rate_hz")
    return float(round(1.0 / dt, 6))


def _scaled_model(config: SensorConfig, rate_hz: float, features: Sequence[Feature],
                  train: tuple[np.ndarray, np.ndarray], val: tuple[np.ndarray, np.ndarray],
                  scale_on: str) -> Model:
    """A model without networks whose feature scaling (``lo``, ``span``: features in [0, 1]) is
    taken over the usable training samples (``train``: readings and usable mask), and the usable
    validation samples too with ``scale_on="train+val"``; one DataError for a monitored sensor
    constant there (it cannot be estimated)."""
    (Xtr, ok_tr), (Xva, ok_va) = train, val
    names = config.names
    m = len(names)
    proto = Model(config, rate_hz, list(features), np.zeros(m + len(features)),
                  np.ones(m + len(features)), [], [], [], [])
    Ftr_raw = feature_matrix(proto, np.where(np.isfinite(Xtr), Xtr, np.nan))
    F_dom = Ftr_raw[ok_tr]
    if scale_on == "train+val":
        Fva_raw = feature_matrix(proto, np.where(np.isfinite(Xva), Xva, np.nan))
        F_dom = np.concatenate([F_dom, Fva_raw[ok_va]])
    lo = np.nanmin(F_dom, axis=0)
    hi = np.nanmax(F_dom, axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    # a sensor that never moves in the training data cannot be estimated
    flat = [names[j] for j in range(m) if hi[j] - lo[j] <= 1e-12]
    if set(flat) & set(config.monitored):
        raise DataError(f"monitored sensor(s) {sorted(set(flat) & set(config.monitored))} are constant "
                        "in the training data; nothing to learn")
    proto.lo, proto.span = lo, span
    return proto


def _network_jobs(config: SensorConfig, features: Sequence[Feature], own_history: bool | str,
                  feature_search: bool) -> list[tuple[str, str, list[list[str]]]]:
    """Every network to fit, residual bank then approximation bank: (bank, sensor, its input
    sets: the default one, and without history features when ``feature_search``)."""
    res_in, app_in = default_inputs(config, features, own_history)
    res_static, app_static = default_inputs(config, ())
    jobs = []
    for bank, ins, static in (("residual", res_in, res_static),
                              ("approximation", app_in, app_static)):
        for i, name in enumerate(config.monitored):
            cands = [ins[i]]
            if feature_search and features and static[i] != ins[i]:
                cands.append(static[i])
            jobs.append((bank, name, cands))
    return jobs


def _candidate_points(families: Sequence[str], grid: SearchGrid, ridge_grid: Sequence[float]
                      ) -> list[tuple[str, float, tuple[float, float, float]]]:
    """Every candidate of a network: (family, ridge α, (E1, E2, λ)).

    A family without an RBF part has no E1/E2/λ to search, a family with one keeps the seed's
    least squares for its linear part unless it is polynomial (many more weights:
    ridge-penalised)."""
    points: list[tuple[str, float, tuple[float, float, float]]] = []
    for fam in families:
        basis, rbf = FAMILIES[fam]
        if rbf == "ls":  # a batch RBF fit: over the widths λ and the penalty, not E1 / E2
            points += [(fam, a, (grid.E1[0], grid.E2[0], lam)) for lam in LS_LAMBDAS
                       for a in LS_RIDGE]
            continue
        alphas = [LSQ_RIDGE] if basis == "affine" and rbf else list(ridge_grid)
        if rbf and basis != "affine":
            alphas = [min(ridge_grid)]
        pts = grid.points() if rbf else [grid.points()[0]]
        points += [(fam, a, pt) for a in alphas for pt in pts]
    return points


def _run_search(search: _Search, jobs: list[tuple[str, str, list]],
                points: list[tuple[str, float, tuple[float, float, float]]],
                by_peak_of: dict[str, bool], *, executor: Executor | None, n_jobs: int | None,
                progress: Callable[[int, int, str], None] | None
                ) -> dict[tuple[str, str], tuple[list[tuple], HybridEstimator, int]]:
    """Every candidate (``points``, for each input set) of every network, on a cluster of
    ``executor`` or on ``n_jobs`` threads here; per network its rows and the winner: the
    smallest detection peak then RMS where ``by_peak_of`` its bank, else the smallest RMS, then
    the fewest neurons, the first of equals."""

    def order_key(bank: str, r: float, peak: float, neurons: int) -> tuple:
        """What the network of ``bank`` is chosen by (the smallest wins; the first on a tie)."""
        return ((peak, r) if by_peak_of[bank] else (r,)) + (neurons,)

    # one network's candidates, in the order they are compared: (inputs, candidate)
    def candidates(cands: list[list[str]]) -> list[tuple[list[str], Any]]:
        return [(ins, cand) for ins in cands for cand in points]

    total = sum(len(c) for _, _, c in jobs) * len(points)
    if executor is not None and executor.kind != "in-process":
        return _search_on(executor, search, jobs, candidates, order_key, total, progress)
    return _search_here(search, jobs, candidates, order_key, total, progress,
                        n_jobs or os.cpu_count() or 1)


def _search_here(search: _Search, jobs: list[tuple[str, str, list]],
                 candidates: Callable[[list[list[str]]], list[tuple[list[str], Any]]],
                 order_key: Callable[[str, float, float, int], tuple], total: int,
                 progress: Callable[[int, int, str], None] | None, n_jobs: int
                 ) -> dict[tuple[str, str], tuple[list[tuple], HybridEstimator, int]]:
    """Every candidate of every network on ``n_jobs`` threads of this process; per network the
    rows (rms, candidate, neurons, inputs, peak) of its candidates in their order, the winner
    (the smallest ``order_key``, the first of equals) and its index."""
    found: dict[tuple[str, str], tuple[list[tuple], HybridEstimator, int]] = {}
    done = 0
    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        for bank, name, cands in jobs:
            futures = [(pool.submit(_fit_candidate, search, (bank, name, ins, cand)), cand,
                        ins) for ins, cand in candidates(cands)]
            rows_, ests = [], []
            for fut, cand, ins in futures:
                est, r, peak = fut.result()
                rows_.append((r if np.isfinite(r) else np.inf, cand, est.neurons, ins,
                              peak if np.isfinite(peak) else np.inf))
                ests.append(est)
                done += 1
                if progress:
                    progress(done, total, f"{bank} {name}")
            k = min(range(len(rows_)), key=lambda q: order_key(
                bank, rows_[q][0], rows_[q][4], rows_[q][2]))
            found[(bank, name)] = (rows_, ests[k], k)
    return found


def _net_report(search: _Search, Xtr: np.ndarray, bank: str, name: str,
                found: tuple[list[tuple], HybridEstimator, int],
                by_peak: bool) -> tuple[NetReport, HybridEstimator]:
    """The report of one network's search (its winner's errors on the training readings ``Xtr``
    and the validation data, every candidate of the winning input set) and the winning
    estimator."""
    results, best, k = found
    best_r, best_cand, _, ins, best_peak = results[k]
    best_fam, best_alpha, best_pt = best_cand
    results = [z for z in results if z[3] == ins]
    j = search.config.index(name)
    idx = [search.fnames.index(n) for n in ins]
    lo, span, Ftr, Fva = search.lo, search.span, search.Ftr, search.Fva
    ytr = lo[j] + span[j] * best.predict(np.where(np.isfinite(Ftr[:, idx]), Ftr[:, idx], 0.0))
    ylin = lo[j] + span[j] * best.predict_linear(np.where(np.isfinite(Fva[:, idx]), Fva[:, idx], 0.0))
    report = NetReport(
        bank, name, ins, best_pt[0], best_pt[1], best_pt[2], best.neurons,
        _rms(np.where(search.ok_tr, Xtr[:, j], np.nan), ytr),
        float(best_r), _rms(np.where(search.ok_va, search.Xva[:, j], np.nan), ylin),
        [{"family": c[0], "ridge": c[1], "E1": c[2][0], "E2": c[2][1], "lambda": c[2][2],
          "rms_pct_val": float(r), "neurons": neurons,
          **({"peak_val": float(pk)} if by_peak else {})}
         for r, c, neurons, _, pk in results],
        best_fam, best_alpha, float(best_peak) if by_peak else float("nan"),
    )
    return report, best
