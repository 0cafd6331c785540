"""Real-data hygiene: what in a recorded log is fit to train on, and what is not, with reasons.

The scheme's estimators learn the fault-free relations between sensors (the seed trains on
fault-free data only). Real logs contain stretches where those relations do not hold or the data is
not data at all. :func:`check` finds them, reports each (:class:`Finding`) and returns a per-sample
usable mask (:class:`~sfdia.io.resample.Usability`) with the reasons for every excluded sample.

Checks and the training policy (defaults in :class:`HygienePolicy`):

=================  ===========================================================  =============
check              finds                                                        training
=================  ===========================================================  =============
engine off         engine speed below ``engine_off_rpm`` (RPM 0)                excluded
engine start       the first ``start_settle_s`` after every engine start        excluded
stale rows         every channel repeats the previous row for ``stale_s`` or    excluded
                   longer (the logger stopped updating)
frozen channel     one channel unchanged for ``frozen_s`` or longer while the    reported only
                   engine runs (slow, quantised signals such as coolant
                   temperature legitimately hold; ``mask_frozen`` excludes)
constant channel   a channel with one value over the whole record               reported only
value reset        a counter-like channel (at least ``counter_min_frac`` of     the sample
                   its changes are increases) that drops by more than            excluded
                   ``reset_frac`` of its observed span in one step, e.g. a
                   run-time counter after a restart, or an engine computer's
                   modelled temperature re-initialised at engine start
gaps               time steps longer than 1.5 × the median interval, and        the sample
                   forward jumps of an engine run-time counter                   after excluded
                   (``meta["clock_jumps"]``, :mod:`sfdia.io.obd`)               (segment break)
out of range       a value outside the configuration's ``range``                excluded
glitch             an isolated value (a Hampel test: far from the median of a   excluded
                   ``glitch_window`` window and from both neighbours by more
                   than ``glitch_frac`` of the sensor's range)
missing            a configured channel has no value                            excluded
bridged            a value interpolated across a gap (:mod:`sfdia.io.resample`) excluded
short segment      a usable run shorter than ``min_segment_s``                  excluded
=================  ===========================================================  =============

Nothing is repaired or filled here: samples are only kept or excluded, and the report says which.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sfdia.errors import DataError
from sfdia.io.resample import (
    ENGINE_OFF,
    ENGINE_START,
    FROZEN,
    GAP,
    GLITCH,
    OUT_OF_RANGE,
    RESET,
    STALE,
    Usability,
    median_interval,
    runs,
    usability,
)
from sfdia.io.table import Table
from sfdia.signals import SensorConfig, SensorSpec


@dataclass(frozen=True)
class HygienePolicy:
    """Thresholds of the hygiene checks (seconds, unless stated)."""

    engine_off_rpm: float = 1.0
    start_settle_s: float = 10.0
    stale_s: float = 5.0
    frozen_s: float = 120.0
    mask_frozen: bool = False
    glitch_window: int = 5
    glitch_frac: float = 0.25
    counter_min_frac: float = 0.9
    reset_frac: float = 0.5
    min_segment_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("start_settle_s", "stale_s", "frozen_s", "glitch_frac", "min_segment_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise DataError(f"hygiene policy: {name} must be a number >= 0, got {v!r}")
        if self.glitch_window < 3 or self.glitch_window % 2 == 0:
            raise DataError(
                f"hygiene policy: glitch_window must be an odd number >= 3, got {self.glitch_window}"
            )


@dataclass
class Finding:
    """One thing the checks found: ``kind`` (see the module table), where, and how much."""

    kind: str
    channel: str | None
    start_s: float
    end_s: float
    samples: int
    detail: str = ""

    def __str__(self) -> str:
        where = f"{self.channel}: " if self.channel else ""
        span = (f"at {self.start_s:g} s" if self.start_s == self.end_s
                else f"{self.start_s:g}-{self.end_s:g} s")
        return f"{self.kind}: {where}{span} ({self.samples} samples){' ' + self.detail if self.detail else ''}"


@dataclass
class HygieneReport:
    """Findings plus the usable-sample mask and reasons (:class:`~sfdia.io.resample.Usability`)."""

    source: str
    samples: int
    findings: list[Finding]
    usable: Usability
    policy: HygienePolicy
    skipped: list[str] = field(default_factory=list)

    @property
    def mask(self) -> np.ndarray:
        return self.usable.mask

    def by_kind(self, kind: str) -> list[Finding]:
        return [f for f in self.findings if f.kind == kind]

    def notes(self) -> list[str]:
        """One line per kind of finding, for :attr:`Table.notes`."""
        kinds: dict[str, list[Finding]] = {}
        for f in self.findings:
            kinds.setdefault(f.kind, []).append(f)
        out = [f"hygiene: {self.usable.summary()}"]
        for kind, fs in kinds.items():
            chans = sorted({f.channel for f in fs if f.channel})
            out.append(
                f"hygiene: {kind}: {len(fs)} finding(s), {sum(f.samples for f in fs)} samples"
                + (f" ({', '.join(chans)})" if chans else "")
            )
        out.extend(f"hygiene: skipped: {s}" for s in self.skipped)
        return out

    def summary(self, limit: int = 8) -> str:
        lines = [f"{self.source}: {self.usable.summary()}"]
        kinds: dict[str, list[Finding]] = {}
        for f in self.findings:
            kinds.setdefault(f.kind, []).append(f)
        for kind, fs in kinds.items():
            lines.append(f"  {kind} ({len(fs)}):")
            lines.extend(f"    {f}" for f in fs[:limit])
            if len(fs) > limit:
                lines.append(f"    ... {len(fs) - limit} more")
        lines.extend(f"  skipped: {s}" for s in self.skipped)
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "samples": self.samples,
            "usable_samples": int(np.count_nonzero(self.mask)),
            "segments": [[int(a), int(b)] for a, b in self.usable.segments],
            "reasons": self.usable.counts(),
            "findings": [asdict(f) for f in self.findings],
            "skipped": list(self.skipped),
            "policy": asdict(self.policy),
        }


def _rpm_channel(table: Table, config: SensorConfig | None, rpm_channel: str | None) -> str | None:
    if rpm_channel is not None:
        if rpm_channel not in table.channels:
            raise DataError(
                f"engine-speed channel {rpm_channel!r} is not in the data; it has: "
                f"{', '.join(table.channels)}"
            )
        return rpm_channel
    cands = []
    if config is not None:
        cands = [s.name for s in config if s.unit.strip().lower() == "rpm" and s.name in table.channels]
    if not cands:
        cands = [c for c in table.channels if table.units.get(c, "").strip().lower() == "rpm"]
    return cands[0] if cands else None


def _equal_prev(x: np.ndarray) -> np.ndarray:
    """eq[i] = x[i] == x[i-1] (False for i = 0 and where either is missing)."""
    eq = np.zeros(x.shape[0], np.bool_)
    if x.shape[0] > 1:
        eq[1:] = (x[1:] == x[:-1])
    return eq


@dataclass
class _Scan:
    """One table under :func:`check`: its times ``t`` and median step ``dt``, the policy, the
    channels a sample needs (``required``), and what the checks found so far: ``findings``,
    ``reasons`` (per sample, the bit mask of why it is excluded) and the checks ``skipped``."""

    table: Table
    pol: HygienePolicy
    t: np.ndarray
    dt: float
    required: list[str]
    findings: list[Finding] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    reasons: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.reasons = np.zeros(self.n, np.uint32)

    @property
    def n(self) -> int:
        return int(self.t.size)

    def span(self, a: int, b: int) -> tuple[float, float, int]:
        """Start time, end time and length of the samples [a, b)."""
        return float(self.t[a]), float(self.t[b - 1]), b - a


def check(
    table: Table,
    config: SensorConfig | None = None,
    *,
    policy: HygienePolicy | None = None,
    rpm_channel: str | None = None,
) -> HygieneReport:
    """Run every hygiene check on ``table``; see the module docstring for the checks and policy.

    ``config``: ranges for the out-of-range and glitch checks and the channels a sample needs
    (without one, only the channel-independent checks run, over every channel). ``rpm_channel``:
    the engine-speed channel (default: the configured or table channel whose unit is ``rpm``).
    """
    pol = policy or HygienePolicy()
    t = table.t
    dt = median_interval(t)
    if not math.isfinite(dt) or dt <= 0:
        dt = 1.0
    required = config.names if config is not None else table.channels
    if config is not None:
        missing = [s for s in config.names if s not in table.channels]
        if missing:
            raise DataError(
                f"{table.meta.get('source', 'data')}: configuration {config.name!r} needs "
                f"channel(s) {', '.join(missing)} that the data lacks"
            )
    scan = _Scan(table, pol, t, dt, list(required))
    running = _check_engine_off(scan, _rpm_channel(table, config, rpm_channel))
    x_all = table.array(table.channels)
    _check_stale(scan, x_all)
    _check_frozen(scan, x_all, running)
    _check_resets(scan, x_all)
    _check_gaps(scan)
    if config is None:
        scan.skipped.append("out of range/glitch: no sensor configuration (ranges)")
    else:
        for spec in config:
            _check_range_and_glitches(scan, spec, running)
    usable = usability(table, list(required), min_segment_s=pol.min_segment_s,
                       extra=scan.reasons)
    scan.findings.sort(key=lambda f: (f.start_s, f.kind))
    return HygieneReport(str(table.meta.get("source", "data")), scan.n, scan.findings, usable, pol,
                         scan.skipped)


def _check_engine_off(scan: _Scan, rpm_name: str | None) -> np.ndarray:
    """1. Engine off and engine starts (the settling after each); returns where the engine runs
    (everywhere when there is no engine-speed channel)."""
    t, n, pol, reasons = scan.t, scan.n, scan.pol, scan.reasons
    running = np.ones(n, np.bool_)
    if rpm_name is None:
        scan.skipped.append("engine off/start: no engine-speed channel (unit rpm)")
        return running
    rpm = scan.table.array([rpm_name])[:, 0]
    off = np.isfinite(rpm) & (rpm < pol.engine_off_rpm)
    running = ~off
    for a, b in runs(off):
        scan.findings.append(Finding("engine_off", rpm_name, *scan.span(a, b),
                                     f"{rpm_name} < {pol.engine_off_rpm:g}"))
    reasons[off] |= ENGINE_OFF
    starts = [b for a, b in runs(off) if b < n]
    for s in starts:
        settle = (t >= t[s]) & (t < t[s] + pol.start_settle_s)
        reasons[settle] |= ENGINE_START
        idx = np.flatnonzero(settle)
        if idx.size:
            scan.findings.append(Finding("engine_start", rpm_name, float(t[idx[0]]),
                                         float(t[idx[-1]]), int(idx.size),
                                         f"settling {pol.start_settle_s:g} s after the start"))
    return running


def _check_stale(scan: _Scan, x_all: np.ndarray) -> None:
    """2. Stale rows: every channel repeats the previous row for ``stale_s`` or longer."""
    t, n, chans = scan.t, scan.n, scan.table.channels
    if not (n > 1 and chans):
        return
    same = np.ones(n, np.bool_)
    same[0] = False
    fin = np.isfinite(x_all)
    eq = np.zeros_like(fin)
    eq[1:] = (x_all[1:] == x_all[:-1]) | (~fin[1:] & ~fin[:-1])
    same[1:] = np.all(eq[1:], axis=1)
    for a, b in runs(same):
        # run [a, b) repeats row a-1: stale if the frozen stretch lasts stale_s or longer
        if (t[b - 1] - t[a - 1]) >= scan.pol.stale_s:
            scan.reasons[a:b] |= STALE
            scan.findings.append(Finding("stale", None, *scan.span(a, b),
                                         f"all {len(chans)} channels repeat the row at "
                                         f"{t[a - 1]:g} s"))


def _check_frozen(scan: _Scan, x_all: np.ndarray, running: np.ndarray) -> None:
    """3. Empty, constant and frozen channels (frozen: a value held while the engine runs)."""
    t, n, pol = scan.t, scan.n, scan.pol
    for c, name in enumerate(scan.table.channels):
        x = x_all[:, c]
        fin = np.isfinite(x)
        if not fin.any():
            scan.findings.append(Finding("empty", name, float(t[0]), float(t[-1]), n,
                                         "no values at all"))
            continue
        xf = x[fin]
        if np.all(xf == xf[0]):
            scan.findings.append(Finding("constant", name, float(t[0]), float(t[-1]), n,
                                         f"always {xf[0]:g}"))
            continue
        eq = _equal_prev(x) & running
        eq[1:] &= running[:-1]
        for a, b in runs(eq):
            if t[b - 1] - t[a - 1] >= pol.frozen_s:
                scan.findings.append(Finding("frozen", name, float(t[a - 1]), float(t[b - 1]),
                                             b - a + 1,
                                             f"holds {x[a - 1]:g} while the engine runs"))
                if pol.mask_frozen and name in scan.required:
                    scan.reasons[a - 1 : b] |= FROZEN


def _check_resets(scan: _Scan, x_all: np.ndarray) -> None:
    """4. Value resets of counter-like channels (mostly rising, then a large drop)."""
    t, pol, table = scan.t, scan.pol, scan.table
    for c, name in enumerate(table.channels):
        x = x_all[:, c]
        fin = np.flatnonzero(np.isfinite(x))
        if fin.size < 10:
            continue
        d = np.diff(x[fin])
        moves = np.count_nonzero(d)
        if moves < 0.05 * d.size or np.count_nonzero(d > 0) < pol.counter_min_frac * moves:
            continue  # not counter-like: mostly constant, or it goes down as often as up
        drop = pol.reset_frac * float(np.ptp(x[fin]))
        # A reset excludes the sample if the channel is needed, or is the engine's clock.
        masks = name in scan.required or name == table.meta.get("clock_channel")
        for j in np.flatnonzero(d < -drop):
            i = int(fin[j + 1])
            if masks:
                scan.reasons[i] |= RESET
            scan.findings.append(Finding("reset", name, float(t[i]), float(t[i]), 1,
                                         f"counter drops from {x[fin[j]]:g} to {x[i]:g}"))


def _check_gaps(scan: _Scan) -> None:
    """5. Gaps: long time steps, and the clock jumps the reader recorded."""
    t, n, dt, table = scan.t, scan.n, scan.dt, scan.table
    if n > 1:
        d = np.diff(t)
        for j in np.flatnonzero(d > 1.5 * dt):
            scan.reasons[j + 1] |= GAP
            scan.findings.append(Finding("gap", None, float(t[j]), float(t[j + 1]), 0,
                                         f"no samples for {d[j]:g} s"))
    for ts, jump in table.meta.get("clock_jumps", []) or []:
        i = int(np.searchsorted(t, ts - 1e-9 * dt))
        if i < n and abs(t[i] - ts) <= 0.5 * dt:
            scan.reasons[i] |= GAP
            scan.findings.append(Finding("gap", table.meta.get("clock_channel"), float(t[i]),
                                         float(t[i]), 1,
                                         f"engine clock jumps {jump:g} s between two rows"))


def _check_range_and_glitches(scan: _Scan, spec: SensorSpec, running: np.ndarray) -> None:
    """6. Out of range and 7. glitches of one configured sensor ``spec`` (it has a range): a
    single sample off the running median of its window, against both neighbours."""
    t, n, pol, reasons = scan.t, scan.n, scan.pol, scan.reasons
    w = pol.glitch_window
    h = w // 2
    x = scan.table.array([spec.name])[:, 0]
    with np.errstate(invalid="ignore"):
        bad = np.isfinite(x) & ((x < spec.lo) | (x > spec.hi))
    if bad.any():
        reasons[bad] |= OUT_OF_RANGE
        for a, b in runs(bad):
            ext = x[a:b][np.argmax(np.abs(x[a:b] - 0.5 * (spec.lo + spec.hi)))]
            scan.findings.append(Finding("out_of_range", spec.name, *scan.span(a, b),
                                         f"{ext:g} {spec.unit} outside "
                                         f"[{spec.lo:g}, {spec.hi:g}]"))
    if n < w:
        return
    thr = pol.glitch_frac * spec.span
    pad = np.pad(x, h, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows
        med = np.nanmedian(win, axis=1)
    prev = np.r_[x[0], x[:-1]]
    nxt = np.r_[x[1:], x[-1]]
    with np.errstate(invalid="ignore"):
        dev = x - med
        spike = (
            np.isfinite(dev) & (np.abs(dev) > thr)
            & (np.sign(x - prev) == np.sign(dev)) & (np.abs(x - prev) > thr)
            & (np.sign(x - nxt) == np.sign(dev)) & (np.abs(x - nxt) > thr)
        )
    spike &= running
    if spike.any():
        reasons[spike] |= GLITCH
        for i in np.flatnonzero(spike):
            scan.findings.append(Finding("glitch", spec.name, float(t[i]), float(t[i]), 1,
                                         f"{x[i]:g} {spec.unit} against neighbours "
                                         f"{prev[i]:g}, {nxt[i]:g}"))
