"""Threshold calibration robust to heavy-tailed nominal residuals (``tune(method="robust")``).

Real logs (docs/real-data.md) differ from the seed's simulated validation data in three ways that
the seed's rule T = factor · max|fast| (seed §5.2, Table 35) does not survive:

* the validation data are several recordings; joined into one table, the residual filters of one
  recording would run on into the next, and every recording's engine start is a transient the
  scheme never decides on (``SchemeSettings.warmup_s``). Here the scheme restarts at every
  recording (``meta["parts"]`` of :func:`sfdia.io.load.load_many`) and the first
  max(``warmup_s``, 10 s) of each are left out (:func:`sfdia.training.nominal.calibration_warmup`),
  exactly as a run of the scheme on each recording would see them. An engine restart after a
  soak inside one table (``meta["soak_s"]`` of the built-in engine's tables) is a recording of
  its own: a logger would have stopped while the engine stood;
* samples the hygiene check excludes (``mask``: engine off, stale rows, glitches) are left out of
  the statistics (the scheme still runs through them, so the filters see what they would see);
* the tails are heavy: the largest nominal residual of a few hours is not the largest of a
  thousand. Each threshold is ``margin`` times the largest filtered residual seen, and at least
  the level a Gumbel fit of per-block maxima (``block_s``) predicts is exceeded once in
  ``target_hours`` of operation (:func:`sfdia.training.nominal.gumbel_level`; None: no floor), and
  never below ``resolution_steps`` quantisation steps of the sensor.

T_fast (learning enable, and the release level ``release_ratio`` · T_fast) is calibrated on the fast
filter, T_slow (accommodation) on the slow filter, each on its own peak. With
``SchemeSettings.persist_s`` > 0 the slow residual must stay above T_slow that long before an
episode starts; the calibration then uses the *persistent* excursions only: the level the slow
residual exceeds for ``persist_s`` without a break (the running minimum of |slow| over the
persistence window), which is what the episode logic compares with T_slow.

Per-sensor settings (``SchemeSettings.sensors``) are honoured: each sensor's filters, persistence
window and transient allowance are its own. With a transient allowance β > 0 (``activity_gain``)
the episode logic compares |slow| − β·act with T_slow, so T_slow is calibrated on that excess.

Operating-condition-dependent thresholds (``schedule_bins`` = N ≥ 2 for a sensor): T_slow becomes
a step function of act, the movement of the sensor's residual-bank estimate (computed from the
trusted signals, so a failure of the sensor hardly moves it). Nominal residuals of real logs are
small in calm operation and large in transients (the polling stagger of OBD-II, delays between
sensors); one threshold must cover the transients and is then far above what calm operation
needs. The N bins have edges at the 1/N, …, (N−1)/N quantiles of act over the calibration samples.
A persistence window can only open an episode if *every* sample in it exceeds its own threshold,
so it is harmless if its least excess (the persistent level) stays below the threshold of the bin
of the sample where that least excess occurred; each bin's T_slow is therefore ``margin`` times the
largest persistent level whose minimum falls in that bin, with the extreme-value floor fitted to
those levels (the target scaled by the bin's share of operation) and the resolution floor; then
made non-decreasing across bins (more movement never lowers the threshold).

Warm-ups (cold starts, docs/scheme.md "Cold starts"): :func:`find_warmups` finds, per recording,
the temperatures that rise by a large part of their range early on and stay up;
:func:`warmup_features` gives those sensors short history inputs (``sfdia train
--warmup-inputs``) so that a warm-up becomes predictable; :func:`warmup_peaks` reports whether a
sensor's nominal residual peaks in the warm-ups or on the warm engine.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.scheme.model import Feature, Model, Thresholds
from sfdia.scheme.runtime import Scheme
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import SensorConfig
from sfdia.training.nominal import (  # noqa: F401 - engine_starts: this module's API too
    calibration_warmup,
    engine_starts,
    gumbel_level,
    nominal_run,
    per_recording,
    recording_ranges,
    valid_samples,
)


def hygiene_mask(paths: Sequence[str | Path], config: SensorConfig, rate_hz: float) -> np.ndarray:
    """The hygiene check's usable-sample mask (:func:`sfdia.io.hygiene.check`) of each file, joined
    like :func:`sfdia.io.load.load_many` joins the files (the sample between two files: False)."""
    from sfdia.io.hygiene import check
    from sfdia.io.load import load_data

    masks: list[np.ndarray] = []
    for p in paths:
        if masks:
            masks.append(np.zeros(1, dtype=bool))
        masks.append(check(load_data(p, config, rate_hz), config).mask)
    return np.concatenate(masks) if masks else np.zeros(0, dtype=bool)


def resolution(x: np.ndarray) -> float:
    """The smallest positive change between consecutive finite values (NaN if it never moves)."""
    x = x[np.isfinite(x)]
    d = np.abs(np.diff(x))
    d = d[d > 1e-9]
    return float(d.min()) if d.size else math.nan


def persistent_level(x: np.ndarray, window: int) -> np.ndarray:
    """Running minimum of ``x`` over the last ``window`` samples (the level held that long)."""
    if window <= 1:
        return x
    from numpy.lib.stride_tricks import sliding_window_view

    pad = np.concatenate([np.full(window - 1, np.inf), x])
    return sliding_window_view(pad, window).min(axis=1)


def activity(G: np.ndarray, a: float) -> np.ndarray:
    """act of the compiled step for one recording: act_0 = 0, act_r = a·act_{r−1} +
    (1 − a)·|G_r − G_{r−1}| (``G`` the residual-bank estimates, (n,) or (n, k))."""
    G = np.asarray(G, dtype=np.float64)
    act = np.zeros_like(G)
    for r in range(1, len(G)):
        act[r] = a * act[r - 1] + (1.0 - a) * np.abs(G[r] - G[r - 1])
    return act


def persistent_argmin(x: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`persistent_level` and, per sample, the index of the sample where the running
    minimum over the last ``window`` samples occurs."""
    from numpy.lib.stride_tricks import sliding_window_view

    n = len(x)
    if window <= 1 or n == 0:
        return np.asarray(x, dtype=np.float64), np.arange(n)
    pad = np.concatenate([np.full(window - 1, np.inf), x])
    win = sliding_window_view(pad, window)
    j = win.argmin(axis=1)
    return win[np.arange(n), j], np.maximum(np.arange(n) - (window - 1) + j, 0)


def nominal_residuals(
    model: Model, val_data: Table, settings: SchemeSettings, mask: np.ndarray | None = None,
    recording_models: Sequence[Model] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """|fast| and the slow excess |slow| − β·act (n, k) of a nominal replay, restarted per
    recording, the mask of samples to calibrate on (after each recording's warm-up, ``mask``
    applied) and act (n, k). Without a transient allowance (β = 0, the default) the excess is
    |slow|. ``recording_models``: the model that replays each recording (cross-fitting,
    :func:`sfdia.training.crossfit.cross_fit`); None: ``model`` for every one."""
    k = len(model.monitored)
    off = settings.with_(online_learning=False, accommodation=False)
    inf = Thresholds(np.full(k, np.inf), np.full(k, np.inf))
    n = len(val_data)
    S = val_data.array(model.config.names)
    t = val_data.t
    fast = np.full((n, k), np.nan)
    slow = np.full((n, k), np.nan)
    act = np.zeros((n, k))
    use = np.zeros(n, dtype=bool)
    warm = calibration_warmup(settings)  # filters start at zero: never less than 10 s
    rate = model.rate_hz
    per = [settings.for_sensor(n) for n in model.monitored]
    recs = recording_ranges(val_data)
    models = per_recording(model, recording_models, len(recs))
    for (a, b), m in zip(recs, models, strict=True):
        # time gaps inside a recording: the state is carried over them (nominal_run)
        r_fast, r_slow, g = nominal_run(Scheme(m, off, inf), S[a:b], t[a:b])
        fast[a:b] = np.abs(r_fast)
        slow[a:b] = np.abs(r_slow)
        for i, si in enumerate(per):
            act[a:b, i] = activity(g[:, i], math.exp(-1.0 / (si.activity_tau_s * rate)))
            if si.activity_gain > 0:
                slow[a:b, i] -= si.activity_gain * rate * act[a:b, i]
        use[a:b] = t[a:b] - t[a] >= warm
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    use &= np.all(np.isfinite(fast), axis=1)
    return fast, slow, use, act


def _margin_of(margin_slow: float | Mapping[str, float], name: str) -> float:
    """The slow margin of sensor ``name`` (1.25 where a mapping does not name it)."""
    if isinstance(margin_slow, Mapping):
        return float(margin_slow.get(name, 1.25))
    return float(margin_slow)


def _persistent_level(val_data: Table, slow: np.ndarray, window: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The persistent level of one sensor's slow residual ``slow`` (its minimum over ``window``
    samples), per recording of ``val_data`` on the full series, and the sample where each
    window's minimum sits (its act decides the bin of a schedule)."""
    s_all = np.full(len(slow), np.nan)
    at = np.zeros(len(slow), dtype=np.int64)
    for a, b in recording_ranges(val_data):
        s_all[a:b], at[a:b] = persistent_argmin(np.nan_to_num(slow[a:b], nan=0.0), window)
        at[a:b] += a
    return s_all, at


def tune_robust(
    model: Model,
    val_data: Table,
    *,
    settings: SchemeSettings | None = None,
    margin_fast: float = 1.25,
    margin_slow: float | Mapping[str, float] = 1.25,
    target_hours: float | None = None,
    block_s: float = 60.0,
    mask: np.ndarray | None = None,
    resolution_steps: float = 2.0,
    schedule_bins: int | Mapping[str, int] = 0,
    recording_models: Sequence[Model] | None = None,
) -> tuple[Thresholds, list[dict[str, Any]]]:
    """Per-recording, warm-up-aware, persistence-aware thresholds with an extreme-value floor.

    Long on purpose: one keyword per calibration option, as :func:`sfdia.training.tune.tune`.

    ``resolution_steps``: no threshold below this many quantisation steps of the sensor (the
    smallest change between consecutive values in the validation data; OBD-II reports whole
    degrees): a residual of one step is the sensor's resolution, not evidence.
    ``schedule_bins``: N ≥ 2 (one number, or per sensor) calibrates T_slow per activity bin
    (module docstring); 0 or 1: one constant T_slow.
    ``recording_models``: one model per recording of ``val_data`` whose residuals are calibrated
    on (cross-fitting: each recording replayed by a model that never saw it); None: ``model``.
    """
    settings = settings or model.settings
    m_slow = functools.partial(_margin_of, margin_slow)
    if not (margin_fast >= 1.0 and all(m_slow(n) >= 1.0 for n in model.monitored)):
        raise ConfigError(f"robust tuning: margins must be >= 1, got {margin_fast}, {margin_slow}")
    settings.check_sensors(model.monitored)
    bins = _bins_per_sensor(schedule_bins, model.monitored)
    fast, slow, use, act = nominal_residuals(model, val_data, settings, mask, recording_models)
    if use.sum() < 10:
        raise ConfigError("too few usable validation samples to calibrate thresholds")
    rate = model.rate_hz
    block = max(1, round(block_s * rate))
    nblocks = (target_hours or 0.0) * 3600.0 / block_s
    k = len(model.monitored)
    Tf, Ts, rows = np.empty(k), np.empty(k), []
    schedule: dict[str, tuple[list[float], list[float]]] = {}
    S_val = val_data.array(model.config.names)
    for i, name in enumerate(model.monitored):
        window = max(1, round(settings.for_sensor(name).persist_s * rate) + 1)
        # peaks only where the sensor itself is valid (its residuals are held while it is not)
        ok = use & valid_samples(model, S_val, name, use)
        f = fast[ok, i]
        # the persistent level, computed per recording on the full series, then masked; and the
        # sample where each window's minimum sits (its act decides the bin of a schedule)
        s_all, at = _persistent_level(val_data, slow[:, i], window)
        s = s_all[ok]
        g_fast = gumbel_level(f, block, nblocks) if target_hours else math.nan
        g_slow = gumbel_level(s, block, nblocks) if target_hours else math.nan
        q = resolution(val_data.array([name])[:, 0])
        floor = resolution_steps * q if math.isfinite(q) else 0.0
        Tf[i] = max(margin_fast * float(f.max()), g_fast if math.isfinite(g_fast) else 0.0, floor)
        Ts[i] = max(m_slow(name) * float(s.max()), g_slow if math.isfinite(g_slow) else 0.0,
                    floor)
        row: dict[str, Any] = {
            "sensor": name, "unit": model.config[name].unit,
            "max_fast": float(f.max()), "max_slow_persistent": float(s.max()),
            "p999_fast": float(np.quantile(f, 0.999)),
            "p999_slow": float(np.quantile(s, 0.999)),
            "gumbel_fast": g_fast, "gumbel_slow": g_slow, "resolution": q,
            "persist_s": settings.for_sensor(name).persist_s,
            "activity_gain": settings.for_sensor(name).activity_gain}
        if bins[name] >= 2:
            # act per second (|ΔG|/Ts): the stored edges hold at any rate the scheme runs at
            edges, values, brows = _schedule(s, rate * act[at[ok], i], bins[name], m_slow(name),
                                             block, nblocks, floor)
            schedule[name] = (edges, values)
            Ts[i] = values[0]
            row["schedule"] = brows
        row.update({"T_fast": float(Tf[i]), "T_slow": float(Ts[i])})
        rows.append(row)
    return Thresholds(Tf, Ts, "robust", {
        "margin_fast": margin_fast,
        "margin_slow": dict(margin_slow) if isinstance(margin_slow, Mapping) else margin_slow, "target_hours": target_hours,
        "block_s": block_s, "persist_s": settings.persist_s,
        "warmup_s": calibration_warmup(settings),  # what nominal_residuals skipped
        "recordings": len(recording_ranges(val_data)), "val_samples": int(use.sum()), "rows": rows,
        **({"cross_fitted": len({id(m) for m in recording_models})} if recording_models else {}),
        "schedule_bins": {n: b for n, b in bins.items() if b >= 2}}, schedule), rows


def _bins_per_sensor(schedule_bins: int | Mapping[str, int], monitored: list[str]
                     ) -> dict[str, int]:
    if isinstance(schedule_bins, Mapping):
        bad = sorted(set(schedule_bins) - set(monitored))
        if bad:
            raise ConfigError(f"schedule bins for {bad[0]}: not a monitored sensor; monitored: "
                              f"{', '.join(monitored)}")
        out = {n: schedule_bins.get(n, 0) for n in monitored}
    else:
        out = dict.fromkeys(monitored, schedule_bins)
    for n, b in out.items():
        if isinstance(b, bool) or not isinstance(b, int) or not 0 <= b <= 16:
            raise ConfigError(f"schedule bins for {n}: expected a whole number 0-16 (0 or 1: "
                              f"one constant threshold), got {b!r}")
    return out


def _schedule(level: np.ndarray, act: np.ndarray, nbins: int, margin: float, block: int,
              nblocks: float, floor: float) -> tuple[list[float], list[float], list[dict]]:
    """Edges and T_slow per act bin from the persistent levels ``level`` and the act of the
    sample where each level's window has its minimum (module docstring)."""
    q = np.quantile(act, np.arange(1, nbins) / nbins)
    edges = [float(e) for e in np.unique(q) if e > 1e-12]  # ties (act 0 at rest) merge bins
    b = np.searchsorted(np.asarray(edges), act, side="right")
    values: list[float] = []
    rows: list[dict] = []
    for j in range(len(edges) + 1):
        x = level[b == j]
        if x.size:
            share = x.size / level.size
            g = gumbel_level(x, block, nblocks * share) if nblocks else math.nan
            T = max(margin * float(x.max()), g if math.isfinite(g) else 0.0, floor)
        else:
            share, g, T = 0.0, math.nan, 0.0
        T = max([T, *values[-1:]])  # non-decreasing: more movement never lowers it
        values.append(T)
        rows.append({"act_from": edges[j - 1] if j else 0.0,
                     "act_to": edges[j] if j < len(edges) else math.inf, "share": share,
                     "max_slow_persistent": float(x.max()) if x.size else math.nan,
                     "gumbel_slow": g, "T_slow": T})
    first = next((v for v in values if v > 0), floor or 1.0)
    values = [max(v, first) for v in values]  # empty leading bins (not with quantile edges)
    return edges, values, rows


# --- warm-ups (cold starts) ------------------------------------------------------------------
#: units taken as temperatures by :func:`find_warmups` (compared lower-case)
TEMPERATURE_UNITS = ("degc", "°c", "c", "k", "degk", "degf", "°f")
#: time constants [s] of the history inputs :func:`warmup_features` gives a warming sensor
WARMUP_TAUS = (10.0, 60.0)


@dataclass(frozen=True)
class Warmup:
    """One warm-up: ``sensor`` rose from ``from_value`` (at the recording's start, ``start_s``)
    to ``to_value`` (its low-passed peak); ``end_s``: where it had done 90 % of that rise."""

    sensor: str
    recording: int
    start_s: float
    end_s: float
    from_value: float
    to_value: float

    def describe(self, unit: str = "") -> str:
        u = f" {unit}" if unit else ""
        return (f"{self.sensor} {self.from_value:.0f} → {self.to_value:.0f}{u} in "
                f"{self.end_s - self.start_s:.0f} s (recording {self.recording + 1}, from "
                f"{self.start_s:.0f} s)")


def _lowpass_hold(x: np.ndarray, a: float) -> np.ndarray:
    """y_k = a·y_{k−1} + (1 − a)·x_k from the first finite value (y_0 = x_0); a missing value
    repeats the last valid one; NaN before the first finite value."""
    from scipy.signal import lfilter

    y = np.full(len(x), np.nan)
    fin = np.flatnonzero(np.isfinite(x))
    if not fin.size:
        return y
    xs = np.asarray(x[fin[0]:], dtype=np.float64)
    idx = np.where(np.isfinite(xs), np.arange(len(xs)), 0)
    xs = xs[np.maximum.accumulate(idx)]  # hold the last valid value over gaps
    y[fin[0]:] = lfilter([1.0 - a], [1.0, -a], xs, zi=[a * xs[0]])[0]
    return y


def find_warmups(table: Table, config: SensorConfig, *, sensors: Sequence[str] | None = None,
                 rise_pct: float = 20.0, within_s: float = 1200.0, tau_s: float = 300.0
                 ) -> list[Warmup]:
    """The warm-ups in ``table``: per recording (:func:`recording_ranges`: joined files, engine restarts
    after a soak) and per temperature sensor (unit in :data:`TEMPERATURE_UNITS`, or the given
    ``sensors``), a rise within the first ``within_s`` of the recording by more than ``rise_pct``
    % of the sensor's configured range, measured on a low-pass (``tau_s``) so that a temperature
    that follows the load (charge air) or the ambient does not count, and *kept*: after it the
    low-passed value never falls back below half of the rise (a warm engine stays warm).
    ``end_s`` is where a 30 s low-pass first reaches 90 % of the rise. On the built-in engine
    a cold start rises CT and OT by 27–48 % of their ranges, charge air BT by at most 16 %."""
    if not 0.0 < rise_pct < 100.0:
        raise ConfigError(f"warm-up detection: rise_pct must be in (0, 100), got {rise_pct}")
    if sensors is None:
        sensors = [s.name for s in config if s.unit.strip().lower() in TEMPERATURE_UNITS]
    for n in sensors:
        config.index(n)
    t = table.t
    if len(t) < 2:
        return []
    rate = 1.0 / float(np.median(np.diff(t)))
    a_slow = math.exp(-1.0 / (tau_s * rate))
    a_fast = math.exp(-1.0 / (30.0 * rate))
    out: list[Warmup] = []
    for r, (p0, p1) in enumerate(recording_ranges(table)):
        for name in sensors:
            x = table.array([name])[p0:p1, 0]
            lp = _lowpass_hold(x, a_slow)
            fin = np.flatnonzero(np.isfinite(lp))
            if fin.size < 2:
                continue
            v0 = float(lp[fin[0]])
            win = lp[: fin[0] + max(2, round(within_s * rate))]
            k_peak = int(np.nanargmax(win))
            rise = float(win[k_peak]) - v0
            if rise <= rise_pct / 100.0 * config[name].span:
                continue
            if float(np.nanmin(lp[k_peak:])) < v0 + 0.5 * rise:
                continue
            quick = _lowpass_hold(x, a_fast)
            hit = np.flatnonzero(quick >= v0 + 0.9 * rise)
            k90 = int(hit[0]) if hit.size else k_peak
            out.append(Warmup(name, r, float(t[p0 + fin[0]]), float(t[p0 + k90]), v0,
                              float(np.nanmax(quick[: k_peak + 1]))))
    return out


def warmup_mask(table: Table, warmups: Sequence[Warmup]) -> np.ndarray:
    """True on the samples of ``table`` inside any of ``warmups`` (its start to its end)."""
    t = table.t
    m = np.zeros(len(t), dtype=bool)
    for w in warmups:
        m |= (t >= w.start_s) & (t <= w.end_s)
    return m


def warmup_features(warmups: Sequence[Warmup], config: SensorConfig,
                    taus: Sequence[float] = WARMUP_TAUS, *, trusted_only: bool = False
                    ) -> list[Feature]:
    """History inputs that make a warm-up predictable: low-pass copies (``taus``) of every sensor
    that warms up, in the configuration's order. Used with ``own_history="residual"``
    (:func:`sfdia.training.fit.default_inputs`): a warming monitored sensor's residual estimator
    reads its own recent past and that of the trusted temperatures, so it follows the warm-up
    (what changes is the rate, which the trusted temperatures show) instead of mapping a
    temperature the other signals cannot tell from a load. ``trusted_only``: the trusted
    sensors' copies alone (``sfdia train --warmup-inputs --own-history none``): an estimate that
    reads a monitored sensor's own past follows a drift of that sensor too."""
    warming = {w.sensor for w in warmups}
    trusted = set(config.trusted)
    return [Feature(n, float(tau)) for n in config.names
            if n in warming and (n in trusted or not trusted_only) for tau in taus]


def warmup_peaks(model: Model, val_data: Table, warmups: Sequence[Warmup],
                 settings: SchemeSettings | None = None) -> list[dict[str, Any]]:
    """Per monitored sensor: the largest |slow| of a nominal replay (:func:`nominal_residuals`)
    inside the warm-ups and outside them (warm engine), and their ratio — which of the two sets
    the sensor's T_slow."""
    settings = settings or model.settings
    _, slow, use, _ = nominal_residuals(model, val_data, settings)
    inside = warmup_mask(val_data, warmups)
    rows = []
    for i, name in enumerate(model.monitored):
        s = slow[:, i]
        w = s[use & inside]
        h = s[use & ~inside]
        rows.append({"sensor": name,
                     "max_slow_warmup": float(np.nanmax(w)) if w.size else math.nan,
                     "max_slow_warm": float(np.nanmax(h)) if h.size else math.nan,
                     "warmup_share": float(inside[use].mean()) if use.any() else 0.0})
    return rows
