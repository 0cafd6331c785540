"""Plots of a scheme run, one PNG per monitored sensor (after the seed's figures 35–46).

Each figure has three panels sharing the time axis:

(a) the sensor value S_i fed to the scheme, the true value, the approximation-bank estimate A_i and
    the validated output V_i, with accommodated stretches (AE_i = 1) shaded and fault onsets marked;
(b) the absolute fast and slow filtered residuals with the thresholds T_fast, T_slow and T_release;
(c) the logic timeline: LE_i, AE_i, latched_i and the global learning flag.

Figures are drawn with matplotlib's object API on an Agg canvas (no display, no global pyplot state)
and written atomically.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sfdia.errors import DataError
from sfdia.evaluation.metrics import episodes
from sfdia.evaluation.trace import SchemeTrace, monitored_index, sensor_index
from sfdia.faults import Fault
from sfdia.io import remote
from sfdia.io.atomic import atomic_path

_C = {"S": "#d62728", "true": "#555555", "A": "#1f77b4", "V": "#2ca02c", "fast": "#ff7f0e",
      "slow": "#9467bd", "shade": "#f4c542"}


#: Above this many samples in view, lines are drawn from a min/max envelope per pixel-sized bucket
#: (a spike or a short episode stays visible; an hour at 200 Hz still plots in a second).
MAX_POINTS = 20_000


def _envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
              ) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``y`` per bucket, in time order, when there are more than ``max_points``."""
    n = t.size
    if n <= max_points:
        return t, y
    b = int(np.ceil(n / (max_points // 2)))
    m = (n // b) * b
    tb = t[:m].reshape(-1, b)
    yb = y[:m].reshape(-1, b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN buckets (a dropout) stay NaN
        lo, hi = np.nanmin(yb, axis=1), np.nanmax(yb, axis=1)
    tt = np.column_stack([tb[:, 0], tb[:, -1]]).ravel()
    yy = np.column_stack([lo, hi]).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def _flags(t: np.ndarray, f: np.ndarray, max_points: int = MAX_POINTS
           ) -> tuple[np.ndarray, np.ndarray]:
    """A flag decimated by "any set in the bucket", so a one-sample event is still drawn."""
    n = t.size
    if n <= max_points:
        return t, f
    b = int(np.ceil(n / max_points))
    m = (n // b) * b
    return (np.concatenate([t[:m:b], t[m:]]),
            np.concatenate([f[:m].reshape(-1, b).any(axis=1), f[m:]]))


def _true_col(trace: SchemeTrace, true_values, sensor: str) -> np.ndarray | None:
    if true_values is None:
        return None
    if isinstance(true_values, Mapping):
        v = true_values.get(sensor)
        return None if v is None else np.asarray(v, dtype=np.float64)
    return np.asarray(true_values, dtype=np.float64)[:, sensor_index(trace, sensor)]


class _Panel(NamedTuple):
    """What the panels of one sensor's figure draw from: the trace, the samples shown (``sel``,
    their times ``ts``), the sensor's column ``c`` and monitored index ``i``, its name and the
    axis-label unit suffix ``u``."""

    trace: SchemeTrace
    sel: slice
    ts: np.ndarray
    c: int
    i: int
    sensor: str
    u: str


def plot_sensor(
    trace: SchemeTrace,
    sensor: str,
    path: str | Path,
    *,
    true_values: np.ndarray | Mapping[str, np.ndarray] | None = None,
    faults: Sequence[Fault] = (),
    unit: str = "",
    xlim: tuple[float, float] | None = None,
    dpi: int = 110,
) -> Path:
    """Draw the three-panel figure of monitored ``sensor`` into the PNG ``path``."""
    t = np.asarray(trace.t, dtype=np.float64)
    c, i = sensor_index(trace, sensor), monitored_index(trace, sensor)
    sel = slice(None)
    if xlim is not None:
        m = (t >= xlim[0]) & (t <= xlim[1])
        idx = np.flatnonzero(m)
        if idx.size:
            sel = slice(max(idx[0] - 1, 0), idx[-1] + 2)
    ts = t[sel]
    AE = np.asarray(trace.AE, dtype=bool)[sel, i]

    fig = Figure(figsize=(11, 8.5), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax_a, ax_b, ax_c = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1.5])
    p = _Panel(trace, sel, ts, c, i, sensor, f" [{unit}]" if unit else "")
    onsets = [f for f in faults if f.sensor == sensor]
    _signals_panel(ax_a, p, _true_col(trace, true_values, sensor), AE)
    for k, f in enumerate(onsets):
        for ax in (ax_a, ax_b):
            ax.axvline(f.start_s, color="k", lw=0.8, ls=":",
                       label=("fault onset" if (k == 0 and ax is ax_a) else None))
    ax_a.set_ylabel(f"{sensor}{p.u}")
    ax_a.set_title(f"{sensor}: sensor, true value, estimate and validated output"
                   + (f" — {', '.join(sorted({f.mode for f in onsets}))} fault" if onsets else ""))
    ax_a.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, borderaxespad=0)
    ax_a.grid(alpha=0.3)
    _residuals_panel(ax_b, p)
    _flags_panel(ax_c, p, onsets, AE, float(t[-1]))
    if xlim is not None:
        ax_c.set_xlim(*xlim)
    else:
        ax_c.set_xlim(float(t[0]), float(t[-1]))

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _signals_panel(ax: Axes, p: _Panel, y: np.ndarray | None, AE: np.ndarray) -> None:
    """(a) the signals: sensor S, estimate A, validated V, the true value where known, and the
    accommodated stretches shaded."""
    tr, sel, ts = p.trace, p.sel, p.ts
    ax.plot(*_envelope(ts, np.asarray(tr.S)[sel, p.c]), color=_C["S"], lw=1.0,
            label=f"sensor S ({p.sensor})")
    ax.plot(*_envelope(ts, np.asarray(tr.A)[sel, p.i]), color=_C["A"], lw=0.9, alpha=0.8,
            label="estimate A")
    ax.plot(*_envelope(ts, np.asarray(tr.V)[sel, p.c]), color=_C["V"], lw=1.2, label="validated V")
    if y is not None:  # drawn last, thin, so it stays visible where V follows it
        ax.plot(*_envelope(ts, y[sel]), color="k", lw=0.8, ls="--", label="true value")
    shaded = False
    for e in episodes(ts, AE):
        end = e.end_s if e.end_s is not None else ts[-1]
        ax.axvspan(e.start_s, end, color=_C["shade"], alpha=0.25, lw=0,
                   label=None if shaded else "accommodated")
        shaded = True


def _residuals_panel(ax: Axes, p: _Panel) -> None:
    """(b) the filtered residuals and the thresholds (the one in force where it varies)."""
    tr, sel, ts, i = p.trace, p.sel, p.ts, p.i
    ax.plot(*_envelope(ts, np.abs(np.asarray(tr.R_fast)[sel, i])), color=_C["fast"], lw=1.0,
            label="|fast residual|")
    ax.plot(*_envelope(ts, np.abs(np.asarray(tr.R_slow)[sel, i])), color=_C["slow"], lw=1.2,
            label="|slow residual|")
    eff = getattr(tr, "T_slow_eff", None)
    eff = None if eff is None else np.asarray(eff)[sel, i]
    varies = eff is not None and eff.size and float(np.ptp(eff)) > 0
    if varies:  # a threshold schedule or transient allowance: the threshold in force
        ax.plot(*_envelope(ts, eff), color=_C["slow"], ls="--", lw=1.0,
                label=f"T_slow in force ({float(eff.min()):.4g}–{float(eff.max()):.4g})")
    for val, ls, lab, col in ((tr.T_fast[i], "--", "T_fast", _C["fast"]),
                              (np.nan if varies else tr.T_slow[i], "--", "T_slow", _C["slow"]),
                              (tr.T_release[i], ":", "T_release", _C["slow"])):
        if np.isfinite(val):
            ax.axhline(float(val), color=col, ls=ls, lw=1.0, label=f"{lab} = {float(val):.4g}")
    ax.set_ylabel(f"residual{p.u}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, borderaxespad=0)
    ax.grid(alpha=0.3)


def _flags_panel(ax: Axes, p: _Panel, onsets: Sequence[Fault], AE: np.ndarray,
                 run_end: float) -> None:
    """(c) the logic timeline, one lane per flag: fault active, LE, AE, latched, learning."""
    tr, sel, ts, i = p.trace, p.sel, p.ts, p.i
    active = np.zeros(ts.shape, dtype=bool)
    for f in onsets:
        for a, b in f.active_intervals(run_end):
            active |= (ts >= a) & (ts < b)
    lanes = [("fault", active), ("LE", np.asarray(tr.LE, dtype=bool)[sel, i]), ("AE", AE),
             ("latched", np.asarray(tr.latched, dtype=bool)[sel, i]),
             ("learning", np.asarray(tr.learning, dtype=bool)[sel])]
    for k, (_, flag) in enumerate(lanes):
        base = (len(lanes) - 1 - k) * 1.5
        col = "0.35" if k == 0 else f"C{k - 1}"
        tf, ff = _flags(ts, flag)
        ax.fill_between(tf, base, base + 0.9 * ff, step="post", color=col, alpha=0.6, lw=0)
        ax.step(tf, base + 0.9 * ff, where="post", color=col, lw=0.8)
    ax.set_yticks([(len(lanes) - 1 - k) * 1.5 + 0.45 for k in range(len(lanes))],
                  [name for name, _ in lanes])
    ax.set_ylim(-0.3, len(lanes) * 1.5 - 0.3)
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3, axis="x")


def write_plots(
    trace: SchemeTrace,
    out_dir: str | Path,
    *,
    true_values: np.ndarray | Mapping[str, np.ndarray] | None = None,
    faults: Sequence[Fault] = (),
    units: Mapping[str, str] | None = None,
    zoom: bool = True,
) -> list[Path]:
    """One ``<sensor>.png`` per monitored sensor over the whole run and, with ``zoom``, one
    ``<sensor>_fault<k>.png`` per fault on it around its window (detection in seconds is invisible
    on an hour-long axis). Returns the paths written. ``out_dir`` may be a URL: the plots are
    drawn into a local folder and each uploaded whole once all are drawn
    (:func:`sfdia.io.remote.staged_folder`)."""
    if remote.is_url(out_dir):
        with remote.staged_folder(str(out_dir)) as folder:
            got = write_plots(trace, folder, true_values=true_values, faults=faults,
                              units=units, zoom=zoom)
        return [remote.join(str(out_dir), p.name) for p in got]  # type: ignore[misc]
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        return _write_plots(trace, out, true_values, faults, units or {}, zoom)
    except OSError as exc:
        raise DataError(f"{out}: cannot write the plots there ({exc.strerror or exc})") from None


def _write_plots(trace: SchemeTrace, out: Path, true_values: np.ndarray | Mapping[str, np.ndarray]
                 | None, faults: Sequence[Fault], units: Mapping[str, str], zoom: bool
                 ) -> list[Path]:
    run_end = float(np.asarray(trace.t)[-1])
    written = []
    for s in trace.monitored:
        written.append(plot_sensor(trace, s, out / f"{s}.png", true_values=true_values,
                                   faults=faults, unit=units.get(s, "")))
        if not zoom:
            continue
        for k, f in enumerate(faults):
            if f.sensor != s:
                continue
            written.append(plot_sensor(trace, s, out / f"{s}_fault{k}.png",
                                       true_values=true_values, faults=faults,
                                       unit=units.get(s, ""), xlim=fault_zoom(f, run_end)))
    return written


def fault_zoom(f: Fault, run_end: float) -> tuple[float, float]:
    """Time span of a fault's close-up: an abrupt fault's first minute (detection takes seconds),
    a ramp's rise, every pulse of an intermittent one; and the hand-back if the fault clears."""
    a, b = f.window(run_end)
    if f.mode == "intermittent":
        span = b - a + 20.0
    elif f.mode == "ramp":
        span = min(1.5 * f.ramp_s, 240.0)
    else:
        span = 60.0
    if f.end_s is not None:
        span = max(span, b - a + 20.0)
    return a - 20.0, min(a + min(span, 600.0), run_end)




# --- sweeps -------------------------------------------------------------------------------------
def plot_sweep_sensor(doc: Mapping, sensor: str, path: str | Path) -> Path:
    """One sensor of a sweep document (``sfdia-sweep/1``): (a) detection share and (b) median
    delay to accommodation against the amplitude, one line per mode and sign; the bottom axis in
    multiples of the sensor's T_slow, the top axis in % of its validation range. Modes without
    an amplitude (stuck, dropout) are drawn as horizontal dashed lines."""
    cells = [c for c in doc["cells"] if c["sensor"] == sensor]
    t_slow = float(doc["T_slow"][sensor])
    rng = float(doc["ranges"][sensor])
    k = 100.0 * t_slow / rng  # % of range per T_slow
    unit = (doc.get("units") or {}).get(sensor, "")
    fig = Figure(figsize=(8.0, 7.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_d, ax_t = fig.subplots(2, 1, sharex=True)
    bound = doc.get("max_delay_s")
    title = f"{sensor}: sensitivity (T_slow = {t_slow:.4g} {unit}, range {rng:.4g} {unit})"
    fig.suptitle(title + (f", detected = within {bound:g} s" if bound else ""))
    lines: dict[tuple, list[Mapping]] = {}
    flat: dict[str, list[Mapping]] = {}
    for c in cells:
        if c.get("amplitude_T_slow") is None:
            flat.setdefault(c["mode"], []).append(c)
        else:
            lines.setdefault((c["mode"], c.get("sign")), []).append(c)
    styles = ["-o", "--s", "-^", "--v", "-D", "--x", "-P", "--*"]
    for n, ((mode, sign), cs) in enumerate(lines.items()):
        cs = sorted(cs, key=lambda c: c["amplitude_T_slow"])
        x = [c["amplitude_T_slow"] for c in cs]
        label = mode + ("" if sign is None else (" +" if sign > 0 else " −"))
        color = f"C{list(dict.fromkeys(m for m, _ in lines)).index(mode)}"
        ax_d.plot(x, [c["detection_share"] for c in cs], styles[n % len(styles)], color=color,
                  label=label, ms=4)
        ax_t.plot(x, [np.nan if c["delay_median_s"] is None else c["delay_median_s"] for c in cs],
                  styles[n % len(styles)], color=color, label=label, ms=4)
    for n, (mode, cs) in enumerate(flat.items()):
        share = sum(c["detected"] for c in cs) / max(1, sum(c["cases"] for c in cs))
        col = f"C{len(lines) + n + 1}"
        ax_d.axhline(share, ls=":", color=col, label=f"{mode} (no amplitude)")
        d = [c["delay_median_s"] for c in cs if c["delay_median_s"] is not None]
        if d:
            ax_t.axhline(float(np.median(d)), ls=":", color=col, label=f"{mode} (no amplitude)")
    ax_d.set_ylabel("detection share")
    ax_d.set_ylim(-0.05, 1.05)
    ax_d.grid(alpha=0.3)
    ax_t.set_ylabel("median delay to accommodation [s]")
    ax_t.set_xlabel(f"amplitude [× T_slow of {sensor}]")
    ax_t.grid(alpha=0.3)
    if lines or flat:
        ax_d.legend(fontsize=8, loc="lower right")
    top = ax_d.secondary_xaxis("top", functions=(lambda a: a * k, lambda p: p / k))
    top.set_xlabel("amplitude [% of the validation range]")
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def write_sweep_plots(doc: Mapping, out_dir: str | Path) -> list[Path]:
    """``sweep_<sensor>.png`` per swept sensor of a sweep document (:func:`plot_sweep_sensor`).
    Returns the paths written; ``out_dir`` may be a URL, as for :func:`write_plots`."""
    if remote.is_url(out_dir):
        with remote.staged_folder(str(out_dir)) as folder:
            got = write_sweep_plots(doc, folder)
        return [remote.join(str(out_dir), p.name) for p in got]  # type: ignore[misc]
    out = Path(out_dir)
    sensors = list(dict.fromkeys(c["sensor"] for c in doc["cells"]))
    try:
        out.mkdir(parents=True, exist_ok=True)
        return [plot_sweep_sensor(doc, s, out / f"sweep_{s}.png") for s in sensors]
    except OSError as exc:
        raise DataError(f"{out}: cannot write the plots there ({exc.strerror or exc})") from None


__all__ = ["fault_zoom", "plot_sensor", "plot_sweep_sensor", "write_plots", "write_sweep_plots"]
