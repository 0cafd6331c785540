"""Threshold calibration on fault-free validation data (seed §5.2, Table 35).

The scheme runs over nominal validation data with learning and accommodation off and records the
filtered residuals. Then, per monitored sensor i:

* ``seed``: T_fast,i = 1.1 · max|fast_i| and T_slow,i = k_i · max|fast_i| (seed: k = 1.2 for BP,
  1.15 for CT and FP) — the slow threshold sits *above* the largest fast residual;
* ``ours``: each threshold is scaled from its *own* filter's nominal peak, T_fast,i = m_fast ·
  max|fast_i| and T_slow,i = m_slow · max(max|slow_i|, 0.75·max|fast_i|), and raised where needed to the level a Gumbel fit
  of the per-block maxima (``block_s``) predicts is exceeded once in ``target_hours`` of nominal
  operation (optional: ``target_hours``). Scaling T_slow from the slow residual puts it much closer to what nominal data really
  reaches (so it accommodates sooner than the seed's rule); the extreme-value floor guards against
  a validation set too short to have seen the residual's tail.

Both report the trade-off the seed asks for (rec. c): for a range of factors, the threshold and the
predicted accommodation delay of a step of amplitude H = 50 % of the validation range, from the slow
filter's step response t = −ln(1 − T_slow / H) / ω_slow.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.scheme.kernel import fit_affine
from sfdia.scheme.model import JUMP_FILTERS, Model, Thresholds
from sfdia.scheme.runtime import Scheme, trusted_feature_index
from sfdia.scheme.settings import SchemeSettings
from sfdia.training.nominal import (  # noqa: F401 - MIN_VALID: this module's API too
    MIN_VALID,
    calibration_warmup,
    gumbel_level,
    nominal_run,
    per_recording,
    recording_ranges,
    start_counts,
    stuck_levels,
    valid_samples,
)
from sfdia.training.robust import _lowpass_hold, tune_robust

METHODS = ("seed", "ours", "robust")  # robust: sfdia.training.robust (real logs)
SLOW_FLOOR = 0.75  # ours: T_slow ≥ factor · 0.75 · max|fast|


@dataclass
class TuneResult:
    thresholds: Thresholds
    rows: list[dict[str, Any]]
    tradeoff: list[dict[str, Any]]
    #: ``adapted``: per monitored sensor the guard g of guarded tracking (``track_guard``)
    guards: dict[str, float] = field(default_factory=dict)

    def guarded_settings(self, settings: SchemeSettings) -> SchemeSettings:
        """``settings`` with every sensor's ``track_guard`` set to the calibrated guard."""
        sensors = {n: dict(v) for n, v in settings.sensors.items()}
        for name, g in self.guards.items():
            sensors.setdefault(name, {})["track_guard"] = float(g)
        return settings.with_(sensors=sensors)


def affine_corrected(S: np.ndarray, G: np.ndarray, use: np.ndarray, lo_span: float
                     ) -> tuple[np.ndarray, float, float]:
    """S − (a + b·G) with a, b the least-squares fit of S on G over ``use`` (the fit the scheme's
    commissioning makes, :func:`sfdia.scheme.kernel.fit_affine`, with its fall-backs to an
    offset only); returns the corrected residual over every sample and (a, b)."""
    ok = use & np.isfinite(S) & np.isfinite(G)
    x, y = G[ok], S[ok]
    a, b = fit_affine(float(ok.sum()), float(x.sum()), float((x * x).sum()),
                      float((x * y).sum()), float(y.sum()), float(lo_span))
    return S - (a + b * G), float(a), float(b)


def tracked_corrected(S: np.ndarray, G: np.ndarray, z: np.ndarray, use: np.ndarray
                      ) -> np.ndarray:
    """S − (a + b·G + c·z) with a, b, c the least-squares fit over ``use``: what a correction
    with a tracking input z (``track_input``) converges to on one engine (an offset only where
    the samples are too few to fit three terms)."""
    ok = use & np.isfinite(S) & np.isfinite(G) & np.isfinite(z)
    if ok.sum() < 10:
        return S - (float(np.nanmean(S[ok] - G[ok])) if ok.any() else 0.0) - G
    X = np.column_stack([np.ones(int(ok.sum())), G[ok], z[ok]])
    th, *_ = np.linalg.lstsq(X, S[ok], rcond=None)
    return S - (th[0] + th[1] * G + th[2] * z)


def _filtered(r: np.ndarray, a: float) -> np.ndarray:
    """The scheme's first-order residual filter from zero, holding over invalid samples."""
    out = np.empty_like(r)
    z = 0.0
    for n, v in enumerate(r):
        if np.isfinite(v):
            z = a * z + (1.0 - a) * v
        out[n] = z
    return out


def jump_statistic(r: np.ndarray, a: float) -> np.ndarray:
    """J − B of the compiled step's jump test on one recording's nominal filtered residual J:
    B its first value, then B ← a·B + (1 − a)·J (no episode on nominal data)."""
    out = np.empty_like(r)
    b = float(r[0]) if r.size else 0.0
    for n, v in enumerate(r):
        if n:
            b = a * b + (1.0 - a) * v
        out[n] = v - b
    return out


def jump_spec(name: str, spec: Any) -> tuple[str, float]:
    """(filter, τ_J) of a jump test's specification: a time constant in seconds (the fast
    residual) or ``(filter, seconds)``; one ConfigError naming ``name`` else."""
    filt, tau = ("fast", spec) if not isinstance(spec, tuple | list) or len(spec) != 2 else spec
    if filt not in JUMP_FILTERS or isinstance(tau, bool) or not isinstance(tau, int | float) \
            or not (math.isfinite(tau) and tau > 0):
        raise ConfigError(f"jump test of {name}: expected a filter ({', '.join(JUMP_FILTERS)}) "
                          f"and a time constant > 0 s, got {spec!r}")
    return str(filt), float(tau)


def _jump_tests(model: Model, nom: _Nominal, use: np.ndarray, rule: _Rule,
                jump: Mapping[str, Any], rows: list[dict[str, Any]],
                factor: float | None = None) -> dict[str, tuple[str, float, float]]:
    """T_jump per sensor of ``jump`` (name → :func:`jump_spec`): the ``ours`` rule (``factor``,
    default the slow factor, on the peak; the Gumbel floor) on |J − B| over the validation data after the warm-up, of
    the uncorrected residuals and, when adapted, of the corrected ones too (the larger: the jump
    test is not widened by the guard). Reported in each row's ``jump``."""
    bad = sorted(set(jump) - set(model.monitored))
    if bad:
        raise ConfigError(f"jump test for {bad[0]}: not a monitored sensor; monitored: "
                          f"{', '.join(model.monitored)}")
    out: dict[str, tuple[str, float, float]] = {}
    for name, spec in jump.items():
        filt, tau = jump_spec(name, spec)
        i = model.monitored.index(name)
        a = math.exp(-1.0 / (tau * model.rate_hz))
        raw, adapted = (nom.raw_fast, nom.R_fast) if filt == "fast" else (nom.raw_slow, nom.R_slow)
        level = peak = 0.0
        for r in [raw] + ([adapted] if adapted is not raw else []):
            j = np.concatenate([jump_statistic(r[p:q, i], a)[use[p:q]] for p, q in nom.recs])
            _, tj, _, pk, _, _ = rule.levels(j, j, factor or rule.slow_factor_of(name))
            level, peak = max(level, tj), max(peak, pk)
        out[name] = (filt, tau, level)
        row = next(r for r in rows if r["sensor"] == name)
        row["jump"] = {"filter": filt, "tau_s": tau, "max": peak, "T_jump": level}
    return out


def _step_delay(T: float, H: float, omega: float) -> float:
    if H <= T:
        return math.inf
    return -math.log(1.0 - T / H) / omega


@dataclass(frozen=True)
class _Rule:
    """The threshold rule of the ``seed`` / ``ours`` methods: the factors on the fast and slow
    peaks (``slow_factor`` one number or per sensor) and, for ``ours`` with ``target_hours``, the
    Gumbel floor over blocks of ``block_s`` at ``rate_hz``."""

    method: str
    fast_factor: float
    slow_factor: float | Mapping[str, float]
    target_hours: float | None
    block_s: float
    rate_hz: float

    def slow_factor_of(self, name: str) -> float:
        """The slow factor of sensor ``name`` (the method's default where a mapping lacks it)."""
        default = 1.15 if self.method == "seed" else 1.25
        if isinstance(self.slow_factor, Mapping):
            return float(self.slow_factor.get(name, default))
        return float(self.slow_factor)

    def levels(self, rf: np.ndarray, rs: np.ndarray, ks: float) -> tuple[float, float, float,
                                                                         float, float, float]:
        """(T_fast, T_slow, fmax, smax, Gumbel fast, Gumbel slow) of |rf|, |rs| by the rule."""
        fmax = float(np.max(np.abs(rf)))
        smax = float(np.max(np.abs(rs)))
        tf = self.fast_factor * fmax
        # ours: the slow filter's own peak, but never below SLOW_FLOOR of the fast peak — a
        # residual with fast transients (fuel pressure) shows a small slow peak on the
        # calibration data that longer transients elsewhere exceed
        ts = ks * (fmax if self.method == "seed" else max(smax, SLOW_FLOOR * fmax))
        g_fast = g_slow = float("nan")
        if self.method == "ours" and self.target_hours is not None:
            block = max(1, round(self.block_s * self.rate_hz))
            nblocks = self.target_hours * 3600.0 / self.block_s
            g_fast = gumbel_level(np.abs(rf), block, nblocks)
            g_slow = gumbel_level(np.abs(rs), block, nblocks)
            if np.isfinite(g_fast):
                tf = max(tf, g_fast)
            if np.isfinite(g_slow):
                ts = max(ts, g_slow)
        return tf, ts, fmax, smax, g_fast, g_slow


class _Nominal(NamedTuple):
    """The validation data's nominal residuals: ``S`` the readings, ``G`` the residual bank's
    estimates, ``R_fast``/``R_slow`` the filtered residuals calibrated on (the affine-corrected
    ones when adapted), ``raw_fast``/``raw_slow`` the uncorrected ones, ``use`` the samples past
    each recording's warm-up (``warm`` s), ``recs`` the recordings' [a, b) ranges."""

    S: np.ndarray
    G: np.ndarray
    R_fast: np.ndarray
    R_slow: np.ndarray
    raw_fast: np.ndarray
    raw_slow: np.ndarray
    use: np.ndarray
    warm: float
    recs: list[tuple[int, int]]


def tune(
    model: Model,
    val_data: Table,
    *,
    method: str = "ours",
    fast_factor: float | None = None,
    slow_factor: float | Mapping[str, float] | None = None,
    target_hours: float | None = None,
    block_s: float = 60.0,
    settings: SchemeSettings | None = None,
    h_pct: float = 50.0,
    mask: np.ndarray | None = None,
    schedule_bins: int | Mapping[str, int] = 0,
    adapted: bool = False,
    stuck: bool = True,
    recording_models: Sequence[Model] | None = None,
    regime: tuple[str, float] | None = None,
    regime_dwell_s: float = 0.0,
    jump: Mapping[str, Any] | None = None,
    jump_factor: float | None = None,
) -> TuneResult:
    """Calibrate T_fast / T_slow for every monitored sensor; returns thresholds and a report.

    Long on purpose: one keyword per calibration option, the signature of ``sfdia tune``, the
    training pipeline, the demo and the tests alike.

    ``slow_factor`` may be one number or a per-sensor mapping (seed: ``{"BP": 1.2}``, 1.15 otherwise).
    Defaults: seed 1.1 / 1.15; ours 1.25 / 1.25, with a Gumbel floor when ``target_hours`` is given.
    ``robust`` (:mod:`sfdia.training.robust`, for real logs): the factors are margins on each
    recording's peaks after its warm-up, persistence-aware, with the same optional floor.
    ``mask`` excludes samples (e.g. gaps). ``schedule_bins`` (robust only): T_slow per bin of
    the estimate's activity, operating-condition-dependent thresholds (:mod:`sfdia.training.robust`).
    ``adapted`` (``ours`` only; validation data of many engines, each a recording of its own):
    the thresholds are calibrated for a scheme that has adapted to the engine it runs on — on
    each recording's residual after the affine correction fitted to that recording
    (:func:`affine_corrected`, what guarded tracking converges to) — and each sensor's guard
    (``guards``, :meth:`TuneResult.guarded_settings`) is the ratio of the thresholds the
    uncorrected residuals would need to these (at least 1).
    ``stuck`` (``ours`` and ``robust``): also calibrate each sensor's stuck-at check on the
    validation data's flat stretches (:func:`sfdia.training.nominal.stuck_levels`); the seed's
    rule has none.
    ``recording_models`` (``ours`` and ``robust``): one model per recording of ``val_data`` that
    replays it instead of ``model`` — cross-fitting (:mod:`sfdia.training.crossfit`): every
    recording's residuals come from a model that never saw it, so the thresholds hold on the
    next engine or trip as they held on these; ``model``'s thresholds are calibrated on them.
    ``regime`` (``ours`` only): ``(FEATURE, EDGE)``, a trusted feature of the model and a level
    of it (e.g. ``("OT@lp60s", 75.0)``: the oil warm above 75 °C). Each sensor's T_slow is
    calibrated on the samples at or above the edge (the warm engine, the regime it runs in
    most); below the edge (a warm-up) it keeps the threshold of the whole validation data (at
    least what those samples need). A sensor whose warm regime needs no lower threshold (5 %)
    keeps one constant T_slow; the others get a regime schedule (:class:`Thresholds`,
    ``schedule_on``), reported per regime in each row's ``regime``. ``regime_dwell_s``: the
    warm regime counts only once the feature has stayed at or above the edge that long since it
    got there or its recording started (:func:`regime_top`, the compiled step's rule): a warm
    restart whose oil is hot at once while the coolant still settles is calibrated with the
    warm-up, not the warm engine.
    ``jump`` (``ours`` only): ``{sensor: τ_J or (filter, τ_J)}``, a jump test for those sensors
    (:class:`Thresholds`, ``jump``) calibrated on the same residuals by :func:`_jump_tests`, with
    ``jump_factor`` on the peak (default: the slow factor).
    """
    if fast_factor is None:
        fast_factor = 1.1 if method == "seed" else 1.25
    if slow_factor is None:
        slow_factor = 1.15 if method == "seed" else 1.25
    if method not in METHODS:
        raise ConfigError(f"tuning method {method!r}; allowed: {', '.join(METHODS)}")
    settings = settings or model.settings
    # (before the robust method's own path: it has no jump test, and must not ignore one)
    if jump and method != "ours":
        raise ConfigError("a jump test (jump) needs the ours tuning method")
    if jump_factor is not None and not (isinstance(jump_factor, int | float)
                                        and math.isfinite(jump_factor) and jump_factor > 0):
        raise ConfigError(f"jump_factor: expected a factor > 0, got {jump_factor!r}")
    if method == "robust":
        # per recording, warm-up and persistence aware, heavy-tail floor: see training/robust.py
        th, rrows = tune_robust(model, val_data, settings=settings, margin_fast=fast_factor,
                                margin_slow=slow_factor, target_hours=target_hours,
                                block_s=block_s, mask=mask, schedule_bins=schedule_bins,
                                recording_models=recording_models)
        if stuck:
            th.stuck = _stuck_check(model, val_data, th.T_slow, settings, th.details)
        return TuneResult(th, _robust_rows(model, th, rrows, settings, h_pct), [])
    if schedule_bins:
        raise ConfigError("threshold schedules (schedule_bins) need the robust tuning method")
    if adapted and method != "ours":
        raise ConfigError("adapted calibration (guarded tracking) needs the ours tuning method")
    if regime is not None and method != "ours":
        raise ConfigError("regime thresholds (regime) need the ours tuning method")
    if not (math.isfinite(regime_dwell_s) and regime_dwell_s >= 0):
        raise ConfigError(f"regime dwell: expected a number of seconds >= 0, got "
                          f"{regime_dwell_s!r}")
    if regime_dwell_s > 0 and regime is None:
        raise ConfigError("a regime dwell (regime_dwell_s) needs a regime (regime)")
    if recording_models is not None and method != "ours":
        raise ConfigError("cross-fitted calibration (recording_models) needs the ours or robust "
                          "tuning method")
    nom = _nominal_residuals(model, val_data, settings, adapted, recording_models)
    use = nom.use
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    use &= np.all(np.isfinite(nom.R_fast), axis=1)
    if use.sum() < 10:
        raise ConfigError("too few usable validation samples to calibrate thresholds")
    for name in model.monitored:
        valid_samples(model, nom.S, name, use)
    rule = _Rule(method, fast_factor, slow_factor, target_hours, block_s, model.rate_hz)
    Tf, Ts, rows, trade, guards = _calibrate(model, nom, rule, settings, h_pct, adapted)
    schedule: dict[str, tuple[list[float], list[float]]] = {}
    if regime is not None:
        v = trusted_feature_values(model, nom.S, nom.recs, regime[0], "regime variable")
        top = regime_top(v, val_data.t, nom.recs, float(regime[1]), regime_dwell_s)
        schedule = _regime_schedule(model, nom, rule, top, float(regime[1]), Ts, rows, guards,
                                    {n: settings.for_sensor(n).omega_slow
                                     for n in model.monitored})
    jump_th = _jump_tests(model, nom, use, rule, jump, rows, jump_factor) if jump else {}
    stuck_th: dict[str, tuple[float, float]] = {}
    stuck_report: dict[str, Any] = {}
    if stuck and method == "ours":
        # (with a regime schedule on the warm regime's T_slow: what the stuck-at check is for)
        stuck_th = _stuck_check(model, val_data, Ts, settings, stuck_report, nom.G, nom.recs)
        for row in rows:
            row.update(stuck_s=stuck_th[row["sensor"]][0], stuck_move=stuck_th[row["sensor"]][1])
    details = {"fast_factor": fast_factor, "target_hours": target_hours, "block_s": block_s,
               "slow_factor": dict(slow_factor) if isinstance(slow_factor, Mapping) else slow_factor,
               "rows": rows, "val_samples": int(use.sum()), "warmup_s": nom.warm,
               "recordings": len(nom.recs),
               **({"starts": starts} if (starts := start_counts(val_data)) else {}),
               **({"adapted": True, "guards": guards} if adapted else {}),
               **({"cross_fitted": len({id(m) for m in recording_models})}
                  if recording_models else {})}
    if stuck_th:
        details["stuck"] = stuck_report["stuck"]
    if regime is not None:
        details["regime"] = {"feature": regime[0], "edge": float(regime[1]),
                             "scheduled": sorted(schedule),
                             **({"dwell_s": float(regime_dwell_s)} if regime_dwell_s else {})}
    return TuneResult(Thresholds(Tf, Ts, method, details, schedule, stuck_th,
                                 dict.fromkeys(schedule, regime[0]) if regime else {},
                                 dict.fromkeys(schedule, float(regime_dwell_s))
                                 if regime_dwell_s else {}, jump_th),
                      rows, trade, guards)


def regime_top(v: np.ndarray, t: np.ndarray, recs: Sequence[tuple[int, int]], edge: float,
               dwell_s: float = 0.0) -> np.ndarray:
    """Samples in the top regime of a regime schedule, as the compiled step decides it: the
    variable ``v`` at or above ``edge``, and (``dwell_s`` > 0) for at least ``dwell_s`` since it
    got there or its recording (``recs``, index ranges) started; samples outside ``recs`` False."""
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        at = v >= edge
    if dwell_s <= 0:
        out = np.zeros(len(v), dtype=bool)
        for a, b in recs:
            out[a:b] = at[a:b]
        return out
    out = np.zeros(len(v), dtype=bool)
    for a, b in recs:
        x = at[a:b]
        if not x.any():
            continue
        # the start index of each stretch at or above the edge, carried along it
        k = np.arange(b - a)
        entry = np.where(x & ~np.concatenate(([False], x[:-1])), k, -1)
        entry = np.maximum.accumulate(entry)
        ok = x & (entry >= 0)
        tt = t[a:b]
        out[a:b] = ok & (tt - tt[np.where(ok, entry, 0)] >= dwell_s - 1e-9)
    return out


def trusted_feature_values(model: Model, S: np.ndarray, recs: Sequence[tuple[int, int]],
                           name: str, label: str = "feature") -> np.ndarray:
    """The values of feature ``name`` (a trusted sensor, or a history feature of one: a regime
    variable, a correction's tracking input; a ConfigError starting with ``label`` else) over the
    readings ``S``, recording by recording as the compiled step forms it (a history starts at
    the recording's first value; a missing value repeats the last valid one)."""
    cfg = model.config
    f = trusted_feature_index(model, name, label, ConfigError)
    feat = None if f < len(cfg.names) else model.features[f - len(cfg.names)]
    x = S[:, cfg.index(name if feat is None else feat.source)]
    out = np.full(len(x), np.nan)
    # a raw sensor is a low-pass with coefficient 0 (the last valid value held over gaps)
    c = 0.0 if feat is None else feat.coefficient(model.rate_hz)
    for a, b in recs:
        out[a:b] = _lowpass_hold(np.asarray(x[a:b], dtype=np.float64), c)
    return out


#: a warm regime's T_slow is scheduled only when at least this much below the constant one
REGIME_GAIN = 0.95


def _regime_schedule(model: Model, nom: _Nominal, rule: _Rule, top: np.ndarray, edge: float,
                     Ts: np.ndarray, rows: list[dict[str, Any]], guards: dict[str, float],
                     omega_slow: Mapping[str, float]
                     ) -> dict[str, tuple[list[float], list[float]]]:
    """The regime schedules of :func:`tune` (``regime``): per sensor T_slow below and at or
    above ``edge`` (``top``: the samples in the top regime, :func:`regime_top`); updates ``Ts``
    (the warm regime's value), the rows and the guards."""
    schedule: dict[str, tuple[list[float], list[float]]] = {}
    block = max(1, round(rule.block_s * rule.rate_hz))
    for i, name in enumerate(model.monitored):
        ok = nom.use & valid_samples(model, nom.S, name)
        below, above = ok & ~top, ok & top
        if below.sum() < 5 * block or above.sum() < 5 * block:
            continue  # one regime hardly seen: nothing to calibrate it on
        ks = rule.slow_factor_of(name)
        share = float(above.sum()) / float(ok.sum())
        # the Gumbel floor for the time the engine spends in the regime over the target horizon
        h = rule.target_hours
        r_a = replace(rule, target_hours=None if h is None else h * share)
        r_b = replace(rule, target_hours=None if h is None else h * (1.0 - share))
        _, ts_a, _, smax_a, _, g_a = r_a.levels(nom.R_fast[above, i], nom.R_slow[above, i], ks)
        _, ts_b, _, smax_b, _, g_b = r_b.levels(nom.R_fast[below, i], nom.R_slow[below, i], ks)
        ts_b = max(ts_b, float(Ts[i]))  # a warm-up is seen less often: never below the constant
        row = rows[i]
        # how many recordings each regime's threshold rests on (a warm-up: the starts)
        n_b, n_a = (sum(bool(m[a:b].any()) for a, b in nom.recs) for m in (below, above))
        row["regime"] = [
            {"below": edge, "share": 1.0 - share, "max_slow": smax_b, "gumbel_slow": g_b,
             "T_slow": ts_b, "recordings": n_b},
            {"from": edge, "share": share, "max_slow": smax_a, "gumbel_slow": g_a,
             "T_slow": ts_a, "recordings": n_a}]
        if ts_a >= REGIME_GAIN * float(Ts[i]):
            continue
        schedule[name] = ([edge], [ts_b, ts_a])
        row["T_slow_constant"] = float(Ts[i])
        Ts[i] = ts_a
        row["T_slow"] = ts_a
        row["predicted_step_delay_s"] = _step_delay(ts_a, row["H"], omega_slow[name])
        if name in guards:
            # the warm regime's own need uncorrected against corrected
            _, ts_raw_a, *_ = r_a.levels(nom.raw_fast[above, i], nom.raw_slow[above, i], ks)
            guards[name] = max(guards[name], ts_raw_a / ts_a)
            row["guard"] = guards[name]
    return schedule


def _nominal_residuals(model: Model, val_data: Table, settings: SchemeSettings,
                       adapted: bool, recording_models: Sequence[Model] | None = None
                       ) -> _Nominal:
    """The validation data through the scheme with learning and accommodation off and infinite
    thresholds, recording by recording (each by its own model when ``recording_models`` is
    given); with ``adapted`` also each recording's residual after its own affine correction,
    filtered anew."""
    mon = model.monitored
    k = len(mon)
    off = settings.with_(online_learning=False, accommodation=False)
    inf = Thresholds(np.full(k, np.inf), np.full(k, np.inf))
    # every recording joined into the validation data runs from a fresh scheme (filters and
    # history features start anew, as at an engine start); each one's warm-up is skipped. An
    # engine restart after a soak inside one table (the built-in engine's cold starts) is a
    # recording of its own too (sfdia.training.nominal.recording_ranges)
    S_all = val_data.array(model.config.names)
    t = val_data.t
    R_fast = np.full((len(t), k), np.nan)
    R_slow = np.full((len(t), k), np.nan)
    warm = calibration_warmup(settings)  # skipped, and recorded as such in the details
    use = np.zeros(len(t), dtype=bool)
    G_all = np.full((len(t), k), np.nan)
    all_recs = recording_ranges(val_data)
    models = per_recording(model, recording_models, len(all_recs))
    schemes = {id(m): Scheme(m, off, inf) for m in models}
    recs = []
    for (a, b), m in zip(all_recs, models, strict=True):
        if b - a < 2:
            continue
        recs.append((a, b))
        R_fast[a:b], R_slow[a:b], G_all[a:b] = nominal_run(schemes[id(m)], S_all[a:b], t[a:b])
        use[a:b] = t[a:b] - t[a] >= warm
    raw_fast, raw_slow = R_fast, R_slow
    if adapted:
        R_fast = np.full_like(raw_fast, np.nan)
        R_slow = np.full_like(raw_slow, np.nan)
        for i, name in enumerate(mon):
            j = model.config.index(name)
            si = settings.for_sensor(name)
            a_f = math.exp(-si.omega_fast / model.rate_hz)
            a_s = math.exp(-si.omega_slow / model.rate_hz)
            zname = si.track_input
            z = (trusted_feature_values(model, S_all, recs, zname, f"track_input of {name}:")
                 if zname else None)
            for a, b in recs:
                if z is None:
                    r, _, _ = affine_corrected(S_all[a:b, j], G_all[a:b, i], use[a:b],
                                               float(model.span[j]))
                else:
                    r = tracked_corrected(S_all[a:b, j], G_all[a:b, i], z[a:b], use[a:b])
                ok_r = valid_samples(model, S_all[a:b], name)
                r = np.where(ok_r, r, np.nan)
                R_fast[a:b, i] = _filtered(r, a_f)
                R_slow[a:b, i] = _filtered(r, a_s)
    return _Nominal(S_all, G_all, R_fast, R_slow, raw_fast, raw_slow, use, warm, recs)


def _calibrate(model: Model, nom: _Nominal, rule: _Rule, settings: SchemeSettings, h_pct: float,
               adapted: bool) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]],
                                       list[dict[str, Any]], dict[str, float]]:
    """T_fast and T_slow of every monitored sensor by ``rule`` over the usable samples, with the
    report rows, the factor / delay trade-off rows and (``adapted``) the guards."""
    k = len(model.monitored)
    Tf, Ts, rows, trade = np.empty(k), np.empty(k), [], []
    guards: dict[str, float] = {}
    for i, name in enumerate(model.monitored):
        # the peaks only where the sensor itself reads a valid value: while it is missing or out
        # of range the scheme holds its residuals, which would calibrate a threshold of zero
        ok = nom.use & valid_samples(model, nom.S, name)
        ks = rule.slow_factor_of(name)
        Tf[i], Ts[i], fmax, smax, g_fast, g_slow = rule.levels(nom.R_fast[ok, i],
                                                              nom.R_slow[ok, i], ks)
        extra: dict[str, float] = {}
        if adapted:
            tf_raw, ts_raw, *_ = rule.levels(nom.raw_fast[ok, i], nom.raw_slow[ok, i], ks)
            guards[name] = max(1.0, tf_raw / Tf[i], ts_raw / Ts[i])
            extra = {"T_fast_unadapted": tf_raw, "T_slow_unadapted": ts_raw,
                     "guard": guards[name]}
        lo, hi = model.validation_range.get(name, (np.nan, np.nan))
        H = h_pct / 100.0 * (hi - lo)
        omega_slow = settings.for_sensor(name).omega_slow
        rows.append({
            "sensor": name, "unit": model.config[name].unit, "val_max": hi, "val_min": lo, "H": H,
            "max_fast": fmax, "max_slow": smax, "p999_fast": float(np.quantile(
                np.abs(nom.R_fast[ok, i]), 0.999)),
            "factor_fast": rule.fast_factor, "factor_slow": ks, "gumbel_fast": g_fast,
            "gumbel_slow": g_slow, "T_fast": float(Tf[i]),
            "T_slow": float(Ts[i]),
            "predicted_step_delay_s": _step_delay(float(Ts[i]), H, omega_slow),
            **extra,
        })
        for f in (1.0, 1.1, 1.2, 1.5, 2.0):
            for base_name, base in (("max_fast", fmax), ("max_slow", smax)):
                T = f * base
                trade.append({"sensor": name, "base": base_name, "factor": f, "T_slow": T,
                              "predicted_step_delay_s": _step_delay(T, H, omega_slow)})
    return Tf, Ts, rows, trade, guards


def _stuck_check(model: Model, val_data: Table, T_slow: np.ndarray, settings: SchemeSettings,
                 details: dict[str, Any] | None, G: np.ndarray | None = None,
                 recs: list[tuple[int, int]] | None = None) -> dict[str, tuple[float, float]]:
    """Per monitored sensor its stuck-at check (:func:`~sfdia.training.nominal.stuck_levels`) on
    the validation data; ``G``: their nominal residual-bank estimates if already run. The
    calibration's figures go into ``details["stuck"]`` when given."""
    S = val_data.array(model.config.names)
    t = val_data.t
    if recs is None:
        recs = [(a, b) for a, b in recording_ranges(val_data) if b - a >= 2]
    if G is None:
        k = len(model.monitored)
        off = settings.with_(online_learning=False, accommodation=False)
        sch = Scheme(model, off, Thresholds(np.full(k, np.inf), np.full(k, np.inf)))
        G = np.full((len(t), k), np.nan)
        for a, b in recs:
            G[a:b] = nominal_run(sch, S[a:b], t[a:b])[2]
    out: dict[str, tuple[float, float]] = {}
    report: dict[str, Any] = {}
    for i, name in enumerate(model.monitored):
        x = np.where(valid_samples(model, S, name), S[:, model.config.index(name)], np.nan)
        out[name], report[name] = stuck_levels(t, x, G[:, i], recs, float(T_slow[i]),
                                               model.rate_hz)
    if details is not None:
        details["stuck"] = report
    return out


def _robust_rows(model: Model, th: Thresholds, rows: list[dict[str, Any]],
                 settings: SchemeSettings, h_pct: float) -> list[dict[str, Any]]:
    """The robust method's report in the columns of the seed's Table 35 (``sfdia tune``)."""
    out = []
    for i, r in enumerate(rows):
        lo, hi = model.validation_range.get(r["sensor"], (np.nan, np.nan))
        H = h_pct / 100.0 * (hi - lo)
        out.append({**r, "val_max": hi, "val_min": lo, "H": H,
                    "max_slow": r["max_slow_persistent"],
                    "factor_fast": th.details["margin_fast"],
                    "factor_slow": (th.details["margin_slow"].get(r["sensor"], 1.25)
                                    if isinstance(th.details["margin_slow"], dict)
                                    else th.details["margin_slow"]),
                    "predicted_step_delay_s": _step_delay(
                        float(th.T_slow[i]), H, settings.for_sensor(r["sensor"]).omega_slow)})
    return out
