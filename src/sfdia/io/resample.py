"""Resampling to a fixed rate, and which samples are usable for training.

The scheme runs at a fixed sample time T (the seed's 0.2 s; any rate here). :func:`resample` puts a
:class:`~sfdia.io.table.Table` on the grid ``t_k = t_0 + k / rate`` (``t_0`` = the first sample) by
one of these methods:

* ``"cell"``: the mean over the output cell ``[t_k - T/2, t_k + T/2]`` of the source's linear
  interpolation: the anti-alias step of decimation (a moving average of one output period, so a
  component at the output rate and its multiples, which would alias onto zero frequency, is
  removed, and one above the new Nyquist frequency is attenuated: by 10 → 5 Hz, 0.5 at 2.5 Hz,
  0.1 at 4 Hz). It is centred on ``t_k`` (no delay), keeps a constant exactly and a linear signal
  exactly, and the integral (so a step's mean over the record); for an integer ratio M with
  regular samples it is the mean of the M + 1 samples of the cell, the two on its edges counted
  half (10 → 5 Hz: weights 1/4, 1/2, 1/4), for a non-integer ratio or irregular samples the
  same integral. At a time gap, a missing value or the ends of the record the cell shrinks
  symmetrically about ``t_k`` (nothing from across a gap, still no delay).
* ``"linear"``: linear interpolation (upsampling, or re-gridding at the same rate);
* ``"previous"``: zero-order hold (the latest sample at or before ``t_k``);
* ``"mean"``: the plain average of the source samples in ``[t_k - T/2, t_k + T/2)`` (downsampling
  only; NaN when one of them is missing);
* ``"auto"`` (the default): ``"cell"`` when the rate is below the source's (median interval),
  ``"linear"`` otherwise.

Gap and NaN policy (the same for every method):

* A **time gap** is a source interval longer than ``gap_s`` (default 1.5 × the median source
  interval). No grid sample is produced inside a time gap: the output time jumps over it, and the
  jump splits the data into **segments**. Nothing is invented across it.
* A **missing value** (null/NaN) in a channel stays missing: every grid sample whose interpolation
  would need it is missing too (NaN), for that channel only.
* **Bridging** only where the caller asks: ``bridge_s > 0`` lets a gap (a time gap, or a run of
  missing values of one channel) whose valid neighbours are at most ``bridge_s`` seconds apart be
  interpolated across. Every bridged sample is reported (``Table.notes``) and recorded in
  ``meta["bridged"]`` (``{channel: [[t_start, t_end], ...]}``) so that :func:`usability` can keep it
  out of training data unless ``allow_bridged=True``.

:func:`usability` says, per sample, whether it may be used for training and, if not, why (a bit
mask of :data:`REASONS`: missing value, bridged value, short segment, and the real-data hygiene
reasons of :mod:`sfdia.io.hygiene`); :func:`segments` lists the runs of contiguous usable samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numba import njit

from sfdia.errors import DataError
from sfdia.io.table import Table
from sfdia.rates import check_rate

Method = Literal["auto", "cell", "linear", "previous", "mean"]
METHODS = ("auto", "cell", "linear", "previous", "mean")

# --- reasons a sample is not usable (bit flags, OR-ed) ---------------------------------------
MISSING = 1 << 0
BRIDGED = 1 << 1
SHORT = 1 << 2
ENGINE_OFF = 1 << 3
ENGINE_START = 1 << 4
STALE = 1 << 5
RESET = 1 << 6
GAP = 1 << 7
OUT_OF_RANGE = 1 << 8
GLITCH = 1 << 9
FROZEN = 1 << 10

#: bit -> (short name, explanation)
REASONS: dict[int, tuple[str, str]] = {
    MISSING: ("missing", "a required channel has no value"),
    BRIDGED: ("bridged", "a value was interpolated across a gap"),
    SHORT: ("short", "part of a segment shorter than the minimum length"),
    ENGINE_OFF: ("engine_off", "engine not running"),
    ENGINE_START: ("engine_start", "within the settling time after an engine start"),
    STALE: ("stale", "every channel repeats the previous sample: the logger stopped updating"),
    RESET: ("reset", "a counter or channel reset"),
    GAP: ("gap", "next to a gap in the record"),
    OUT_OF_RANGE: ("out_of_range", "a value outside the sensor's valid range"),
    GLITCH: ("glitch", "an isolated implausible value"),
    FROZEN: ("frozen", "a channel frozen longer than allowed"),
}


def reason_names(bits: int) -> list[str]:
    """The short names of the reasons set in ``bits``."""
    return [name for b, (name, _) in REASONS.items() if bits & b]


# --- kernels -----------------------------------------------------------------------------------
@njit(cache=True)
def _valid_neighbours(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = x.size
    prev = np.empty(n, np.int64)
    nxt = np.empty(n, np.int64)
    last = -1
    for i in range(n):
        if np.isfinite(x[i]):
            last = i
        prev[i] = last
    last = -1
    for i in range(n - 1, -1, -1):
        if np.isfinite(x[i]):
            last = i
        nxt[i] = last
    return prev, nxt


@njit(cache=True)
def _bracket(ts: np.ndarray, grid: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """For each grid time: index j with ts[j] <= t < ts[j+1], and whether t is on ts[j] (or ts[j+1])."""
    n, m = ts.size, grid.size
    idx = np.empty(m, np.int64)
    on = np.zeros(m, np.bool_)
    j = 0
    for k in range(m):
        tk = grid[k]
        while j + 1 < n and ts[j + 1] <= tk + eps:
            j += 1
        idx[k] = j
        on[k] = abs(ts[j] - tk) <= eps
    return idx, on


@njit(cache=True)
def _keep_rows(ts: np.ndarray, idx: np.ndarray, on: np.ndarray, gap_s: float, bridge_s: float
               ) -> np.ndarray:
    m = idx.size
    keep = np.ones(m, np.bool_)
    n = ts.size
    for k in range(m):
        if on[k]:
            continue
        j = idx[k]
        if j + 1 >= n:
            keep[k] = False
            continue
        d = ts[j + 1] - ts[j]
        if d > gap_s and d > bridge_s:
            keep[k] = False
    return keep


@njit(cache=True)
def _interp_channel(ts: np.ndarray, x: np.ndarray, grid: np.ndarray, idx: np.ndarray,
                    on: np.ndarray, gap_s: float, bridge_s: float, hold: bool,
                    out: np.ndarray, bridged: np.ndarray) -> None:
    n = ts.size
    prev, nxt = _valid_neighbours(x)
    for k in range(grid.size):
        j = idx[k]
        if on[k] and np.isfinite(x[j]):
            out[k] = x[j]
            continue
        lo = prev[j]
        hi = nxt[j + 1] if j + 1 < n else -1
        if lo < 0 or hi < 0:
            out[k] = np.nan
            continue
        span = ts[hi] - ts[lo]
        normal = hi == lo + 1 and span <= gap_s
        if not normal and span > bridge_s:
            out[k] = np.nan
            continue
        if hold:
            out[k] = x[lo]
        else:
            w = (grid[k] - ts[lo]) / span
            out[k] = x[lo] + w * (x[hi] - x[lo])
        if not normal:
            bridged[k] = True


@njit(cache=True)
def _mean_channel(ts: np.ndarray, x: np.ndarray, grid: np.ndarray, dt: float,
                  out: np.ndarray) -> None:
    """Mean of the source samples in [t_k - dt/2, t_k + dt/2); NaN if any is missing or none."""
    n = ts.size
    a = 0
    for k in range(grid.size):
        lo_t = grid[k] - 0.5 * dt
        hi_t = grid[k] + 0.5 * dt
        while a < n and ts[a] < lo_t:
            a += 1
        b = a
        s = 0.0
        cnt = 0
        bad = False
        while b < n and ts[b] < hi_t:
            if np.isfinite(x[b]):
                s += x[b]
                cnt += 1
            else:
                bad = True
            b += 1
        out[k] = s / cnt if (cnt > 0 and not bad) else np.nan


@njit(cache=True)
def _cell_channel(ts: np.ndarray, x: np.ndarray, grid: np.ndarray, dt: float, gap_s: float,
                  bridge_s: float, eps: float, out: np.ndarray, bridged: np.ndarray) -> None:
    """Mean over each output cell [t_k - dt/2, t_k + dt/2] of the linear interpolation of the
    valid samples (see :func:`resample`, method ``"cell"``); the cell shrinks symmetrically at a
    time gap or missing value, NaN where linear interpolation would give none."""
    v = np.flatnonzero(np.isfinite(x))
    nv = v.size
    if nv == 0:
        out[:] = np.nan
        return
    tv = ts[v]
    xv = x[v]
    # segment p joins valid samples p and p + 1: usable (normal or bridged) or a break
    ok = np.zeros(max(nv - 1, 0), np.bool_)
    br = np.zeros(max(nv - 1, 0), np.bool_)
    for p in range(nv - 1):
        span = tv[p + 1] - tv[p]
        normal = v[p + 1] == v[p] + 1 and span <= gap_s
        ok[p] = normal or span <= bridge_s
        br[p] = ok[p] and not normal
    # the run of usable segments each valid sample belongs to: [tv[lo[p]], tv[hi[p]]]
    lo = np.empty(nv, np.int64)
    hi = np.empty(nv, np.int64)
    lo[0] = 0
    for p in range(1, nv):
        lo[p] = lo[p - 1] if ok[p - 1] else p
    hi[nv - 1] = nv - 1
    for p in range(nv - 2, -1, -1):
        hi[p] = hi[p + 1] if ok[p] else p
    j = 0
    for k in range(grid.size):
        tk = grid[k]
        while j + 1 < nv and tv[j + 1] <= tk + eps:
            j += 1
        if abs(tv[j] - tk) <= eps:
            c = j  # on a valid sample
        elif j + 1 < nv and abs(tv[j + 1] - tk) <= eps:
            c = j + 1
        elif tv[j] < tk and j + 1 < nv and ok[j]:
            c = -1  # inside usable segment j
        else:
            out[k] = np.nan  # before the first, after the last, or in a break
            continue
        p0 = c if c >= 0 else j
        rs, re = tv[lo[p0]], tv[hi[p0]]
        h = min(0.5 * dt, tk - rs, re - tk)
        if c >= 0 and h <= eps:
            out[k] = xv[c]
            continue
        ref = xv[c] if c >= 0 else xv[j]
        a, b = tk - h, tk + h
        # the first segment reaching into [a, b]
        q = p0
        while q > lo[p0] and tv[q] > a:
            q -= 1
        num = 0.0
        den = 0.0
        flag = False
        while q < hi[p0] and tv[q] < b:
            s0 = max(a, tv[q])
            s1 = min(b, tv[q + 1])
            if s1 > s0:
                w = s1 - s0
                mid = 0.5 * (s0 + s1)
                val = xv[q] + (xv[q + 1] - xv[q]) * (mid - tv[q]) / (tv[q + 1] - tv[q])
                num += w * (val - ref)
                den += w
                if br[q]:
                    flag = True
            q += 1
        if den > 0.0:
            out[k] = ref + num / den
        else:
            out[k] = ref
        bridged[k] = flag


# --- resampling ----------------------------------------------------------------------------------
def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is True."""
    if mask.size == 0:
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def median_interval(t: np.ndarray) -> float:
    """Median sample interval of a time vector (seconds); NaN with fewer than two samples."""
    return float(np.median(np.diff(t))) if t.size > 1 else math.nan


class _Grid(NamedTuple):
    """The source times ``ts`` and the output grid kept (``grid``; per grid sample ``idx`` the
    source sample bracketing it and ``on`` whether it coincides with one), the output step
    ``dt``, the gap and bridge limits and the time tolerance ``eps``."""

    ts: np.ndarray
    grid: np.ndarray
    idx: np.ndarray
    on: np.ndarray
    dt: float
    gap_s: float
    bridge_s: float
    eps: float


def resample(
    table: Table,
    rate_hz: float,
    *,
    method: Method = "auto",
    gap_s: float | None = None,
    bridge_s: float = 0.0,
) -> Table:
    """Put ``table`` on a fixed-rate grid; the methods and the gap/NaN policy are in the module
    docstring (``"auto"``: the anti-aliased ``"cell"`` mean when downsampling, else linear).

    ``gap_s``: a source interval longer than this is a time gap (default 1.5 × the median source
    interval). ``bridge_s``: the longest gap (seconds between the valid samples either side) that
    may be interpolated across; 0 (default) never bridges. Returns a new Table whose notes say what
    was done, with ``meta["rate_hz"]``, ``meta["resample"]`` and, if any, ``meta["bridged"]``.
    """
    check_rate(rate_hz, error=DataError)
    if method not in METHODS:
        raise DataError(f"unknown resampling method {method!r}; allowed: {', '.join(METHODS)}")
    if not (math.isfinite(bridge_s) and bridge_s >= 0):
        raise DataError(f"bridge_s must be >= 0 seconds, got {bridge_s!r}")
    ts = np.ascontiguousarray(table.t, dtype=np.float64)
    if ts.size == 0:
        raise DataError("cannot resample an empty table")
    if ts.size > 1 and not np.all(np.diff(ts) > 0):
        raise DataError("cannot resample: time does not strictly increase")
    dt = 1.0 / float(rate_hz)
    src_dt = median_interval(ts)
    if gap_s is None:
        gap_s = 1.5 * src_dt if math.isfinite(src_dt) else math.inf
    elif not (gap_s > 0):
        raise DataError(f"gap_s must be a positive number of seconds, got {gap_s!r}")
    if method == "auto":
        # downsampling needs the anti-alias step; up (or same-rate re-gridding) interpolates
        method = "cell" if math.isfinite(src_dt) and dt > src_dt * 1.001 else "linear"
    if method == "mean" and math.isfinite(src_dt) and dt < src_dt * 0.999:
        raise DataError(
            f"method 'mean' only downsamples: {rate_hz:g} Hz is faster than the data "
            f"({1 / src_dt:g} Hz); use 'linear' or 'previous'"
        )
    eps = 1e-6 * min(dt, src_dt if math.isfinite(src_dt) else dt)
    m = math.floor((ts[-1] - ts[0]) * rate_hz + 1e-9) + 1  # never beyond the last sample
    grid = ts[0] + np.arange(m, dtype=np.float64) / float(rate_hz)  # t_0 + k / rate, exactly
    idx, on = _bracket(ts, grid, eps)
    keep = _keep_rows(ts, idx, on, gap_s, bridge_s)
    g = _Grid(ts, grid[keep], idx[keep], on[keep], dt, gap_s, bridge_s, eps)
    columns, bridged_iv, missing_in = _resample_channels(table, g, method)

    # What happened, in words.
    d = np.diff(ts)
    gaps = np.flatnonzero((d > gap_s) & (d > bridge_s))
    notes = list(table.notes)
    notes.extend(_resample_notes(g, method, rate_hz, src_dt, gaps, int((~keep).sum()),
                                 missing_in, bridged_iv))
    meta = dict(table.meta)
    meta.pop("implicit_time", None)
    meta["rate_hz"] = float(rate_hz)
    meta["resample"] = {
        "rate_hz": float(rate_hz), "method": method, "gap_s": float(gap_s),
        "bridge_s": float(bridge_s),
        "time_gaps": [[float(ts[i]), float(ts[i + 1])] for i in gaps],
    }
    if bridged_iv:
        prev = dict(meta.get("bridged", {}))
        for k, v in bridged_iv.items():
            prev[k] = list(prev.get(k, [])) + v
        meta["bridged"] = prev
    return Table.from_arrays(g.grid, columns, dict(table.units), notes, meta)


def _resample_channels(table: Table, g: _Grid, method: str
                       ) -> tuple[dict[str, np.ndarray], dict[str, list[list[float]]],
                                  dict[str, int]]:
    """Every channel of ``table`` on the grid by ``method``; with the bridged intervals and the
    count of missing source values of each channel that has any."""
    columns: dict[str, np.ndarray] = {}
    bridged_iv: dict[str, list[list[float]]] = {}
    missing_in: dict[str, int] = {}
    x_all = table.array(table.channels)
    n = g.grid.size
    for c, name in enumerate(table.channels):
        x = np.ascontiguousarray(x_all[:, c])
        out = np.empty(n, np.float64)
        br = np.zeros(n, np.bool_)
        if method == "mean":
            _mean_channel(g.ts, x, g.grid, g.dt, out)
        elif method == "cell":
            _cell_channel(g.ts, x, g.grid, g.dt, g.gap_s, g.bridge_s, g.eps, out, br)
        else:
            _interp_channel(g.ts, x, g.grid, g.idx, g.on, g.gap_s, g.bridge_s,
                            method == "previous", out, br)
        columns[name] = out
        nmiss = int(np.count_nonzero(~np.isfinite(x)))
        if nmiss:
            missing_in[name] = nmiss
        if br.any():
            bridged_iv[name] = [[float(g.grid[a]), float(g.grid[b - 1])] for a, b in runs(br)]
    return columns, bridged_iv, missing_in


def _resample_notes(g: _Grid, method: str, rate_hz: float, src_dt: float, gaps: np.ndarray,
                    not_produced: int, missing_in: dict[str, int],
                    bridged_iv: dict[str, list[list[float]]]) -> list[str]:
    """What the resampling did, in words: the rates and method, the time gaps left as breaks,
    the missing values kept, the gaps bridged."""
    ts, gap_s, bridge_s = g.ts, g.gap_s, g.bridge_s
    d = np.diff(ts)
    src_rate = f"{1 / src_dt:g} Hz" if math.isfinite(src_dt) and src_dt > 0 else "one sample"
    how = {"cell": "cell mean, anti-aliased", "previous": "zero-order hold"}.get(method, method)
    notes = [f"resampled from {src_rate} to {rate_hz:g} Hz ({how}): {ts.size} -> {g.grid.size} "
             "samples"]
    if gaps.size:
        notes.append(
            f"{gaps.size} time gap(s) longer than {gap_s:g} s (largest {d[gaps].max():g} s) left "
            f"as breaks between segments; {not_produced} grid samples not produced"
        )
    if missing_in:
        notes.append(
            "missing values kept missing (source samples): "
            + ", ".join(f"{k} {v}" for k, v in sorted(missing_in.items()))
        )
    if bridged_iv:
        notes.append(
            f"bridged gaps of at most {bridge_s:g} s by {'hold' if method == 'previous' else 'interpolation'}"
            " (flagged, kept out of training unless allowed): "
            + ", ".join(f"{k} {len(v)} gap(s)" for k, v in sorted(bridged_iv.items()))
        )
    return notes


# --- usable samples -----------------------------------------------------------------------------
@dataclass
class Usability:
    """Per sample: usable for training (``mask``) or the reasons it is not (``reasons`` bits)."""

    t: np.ndarray
    reasons: np.ndarray
    segments: list[tuple[int, int]] = field(default_factory=list)

    @property
    def mask(self) -> np.ndarray:
        return self.reasons == 0

    def counts(self) -> dict[str, int]:
        """Samples per reason (a sample may count under several)."""
        return {name: int(np.count_nonzero(self.reasons & b)) for b, (name, _) in REASONS.items()
                if np.any(self.reasons & b)}

    def summary(self) -> str:
        n = self.reasons.size
        k = int(np.count_nonzero(self.mask))
        parts = ", ".join(f"{name} {c}" for name, c in self.counts().items())
        pct = 100.0 * k / n if n else 0.0
        return (f"{k} of {n} samples usable ({pct:.1f} %) in {len(self.segments)} segment(s)"
                + (f"; not usable: {parts}" if parts else ""))


def _in_intervals(t: np.ndarray, intervals: list[list[float]], eps: float) -> np.ndarray:
    m = np.zeros(t.size, np.bool_)
    for a, b in intervals:
        m |= (t >= a - eps) & (t <= b + eps)
    return m


def usability(
    table: Table,
    channels: list[str] | None = None,
    *,
    allow_bridged: bool = False,
    min_segment_s: float = 0.0,
    extra: np.ndarray | None = None,
    break_s: float | None = None,
) -> Usability:
    """Which samples of ``table`` training may use, and why the others may not.

    ``channels``: the channels a sample needs (default: all). ``extra``: more reason bits per sample
    (e.g. from :func:`sfdia.io.hygiene.check`), OR-ed in. A time step longer than ``break_s``
    (default 1.5 × the median interval) splits segments; segments shorter than ``min_segment_s``
    are flagged ``short``.
    """
    names = table.channels if channels is None else list(channels)
    t = table.t
    n = t.size
    reasons = np.zeros(n, np.uint32)
    if names:
        x = table.array(names)
        reasons[~np.all(np.isfinite(x), axis=1)] |= MISSING
    dt = median_interval(t)
    eps = 1e-6 * dt if math.isfinite(dt) else 0.0
    if not allow_bridged:
        for name, iv in dict(table.meta.get("bridged", {})).items():
            if name in names:
                reasons[_in_intervals(t, iv, eps)] |= BRIDGED
    if extra is not None:
        extra = np.asarray(extra)
        if extra.shape != (n,):
            raise DataError(f"extra reasons must have one entry per sample ({n}), got {extra.shape}")
        reasons |= extra.astype(np.uint32)
    if break_s is None:
        break_s = 1.5 * dt if math.isfinite(dt) else math.inf
    breaks = np.zeros(n, np.bool_)
    if n > 1:
        breaks[1:] = np.diff(t) > break_s
    segs: list[tuple[int, int]] = []
    for a, b in runs(reasons == 0):
        cuts = [a, *(int(i) for i in np.flatnonzero(breaks[a + 1 : b]) + a + 1), b]
        segs.extend((cuts[i], cuts[i + 1]) for i in range(len(cuts) - 1))
    kept = []
    for a, b in segs:
        dur = (b - a) * (dt if math.isfinite(dt) else 0.0)
        if dur < min_segment_s:
            reasons[a:b] |= SHORT
        else:
            kept.append((a, b))
    return Usability(t, reasons, kept)


def segments(table: Table, channels: list[str] | None = None, **kwargs) -> list[tuple[int, int]]:
    """The ``[start, stop)`` index runs of contiguous usable samples (see :func:`usability`)."""
    return usability(table, channels, **kwargs).segments
