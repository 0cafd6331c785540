"""The demo's report: ``report.md`` (figures as PNG files beside it) and a self-contained
``report.html`` (figures embedded), every number computed in the run, the seed's quoted beside it
and labelled as such."""

from __future__ import annotations

import base64
import html
import math
import platform
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from sfdia import __version__
from sfdia.demo import seed_reference as SEED
from sfdia.demo.allmon import report_section
from sfdia.demo.experiment import (
    ELECTRICAL_RUN_S,
    FLEET_TARGET_DELAY_S,
    REPEAT_ALPHA,
    REPEAT_QUANTITIES,
    VARIANTS,
    DemoResult,
    demo_checks,
    fleet_targets,
    repeat_statistics,
    summary_rows,
)
from sfdia.io.atomic import write_text_atomic
from sfdia.plant.population import Population


def _f(v: Any, nd: int = 2) -> str:
    if v is None:
        return "—"
    if isinstance(v, list | tuple):
        return ", ".join(_f(x, nd) for x in v) if v else "—"
    if isinstance(v, float):
        if math.isinf(v):
            return "∞"
        if math.isnan(v):
            return "—"
        return f"{v:.{nd}f}"
    return str(v)


def _table(head: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(_f(c) if not isinstance(c, str) else c for c in r) + " |" for r in rows]
    return "\n".join(out)


# --- figures -----------------------------------------------------------------------------------
def _engine_figure(res: DemoResult, path: Path) -> Path | None:
    """Torque, power and NOx proxy: baseline vs. BP step without and with accommodation
    (the seed's figures 50–52)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sfdia.io.atomic import atomic_path

    runs = {r.mode: r for r in res.runs if r.mode in ("BP-step", "BP-step-noacc")}
    if len(runs) < 2:
        return None
    base = res.baseline
    fig = Figure(figsize=(11, 8.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    t0 = SEED.ONSET["FM1"]["BP"]
    series = [("BP", "BP read by the EMS [kPa]"), ("torque_nm", "torque [N·m]"),
              ("power_kw", "power [kW]"), ("nox_gps", "NOx proxy [g/s]")]
    t = base.t
    a, b = engine_window(t, base.array(["power_kw"])[:, 0], t0)
    sel = (t >= a) & (t <= b)
    # the baseline is drawn last, dashed and black, so the accommodated run (which follows it
    # closely) cannot hide it
    for ax, (col, label) in zip(axes, series, strict=True):
        if col == "BP":
            na = runs["BP-step-noacc"]
            ax.plot(na.trace.t[sel], na.trace.V[sel, 1], color="#d62728", lw=1.0,
                    label="BP step, no accommodation")
            ac = runs["BP-step"]
            ax.plot(ac.trace.t[sel], ac.trace.V[sel, 1], color="#2ca02c", lw=1.6,
                    label="BP step, accommodated (ours)")
            ax.plot(t[sel], base.array(["BP"])[sel, 0], color="k", lw=1.0, ls="--", zorder=5,
                    label="baseline (no failure)")
        else:
            for mode, colr, lab in (("BP-step-noacc", "#d62728", "no accommodation"),
                                    ("BP-step", "#2ca02c", "accommodated")):
                tab = runs[mode].table
                ax.plot(tab.t[sel], tab.array([col])[sel, 0], color=colr,
                        lw=1.6 if mode == "BP-step" else 0.9, label=lab)
            ax.plot(t[sel], base.array([col])[sel, 0], color="k", lw=1.0, ls="--", zorder=5,
                    label="baseline")
        if a <= t0 <= b:
            ax.axvline(t0, color="k", ls=":", lw=1)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel(f"time [s] (hot WHTC; BP step of H = 107.085 kPa from {t0:g} s to the end "
                        f"of the cycle)\nshown: the {b - a:g} s window with the highest mean "
                        "baseline power from 30 s before the step on")
    fig.suptitle("Engine with a failed boost-pressure sensor: without and with accommodation")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


#: length of the engine figure's window (s)
ENGINE_WINDOW_S = 180.0


def engine_window(t: np.ndarray, power: np.ndarray, onset: float,
                  length: float = ENGINE_WINDOW_S) -> tuple[float, float]:
    """The window [a, a + length] of the engine figure: from 30 s before the onset on, the one
    with the highest mean baseline power (a window with load, where the failure matters; an
    idle stretch would show three identical lines). The whole run when it is shorter."""
    t = np.asarray(t, dtype=float)
    p = np.nan_to_num(np.asarray(power, dtype=float))
    lo = max(float(t[0]), onset - 30.0)
    if float(t[-1]) - lo <= length:
        return lo, float(t[-1])
    dt = float(np.median(np.diff(t)))
    w = max(1, round(length / dt))
    c = np.concatenate(([0.0], np.cumsum(p)))
    starts = np.flatnonzero((t >= lo - 1e-9) & (t + length <= t[-1] + 1e-9))
    starts = starts[starts + w <= len(p)]
    means = (c[starts + w] - c[starts]) / w
    k = int(starts[int(np.argmax(means))])
    return float(t[k]), float(t[k]) + length


def _figures(res: DemoResult, fig_dir: Path) -> list[tuple[str, Path]]:
    from sfdia.evaluation.plots import fault_zoom as zoom
    from sfdia.evaluation.plots import plot_sensor

    fig_dir.mkdir(parents=True, exist_ok=True)
    out: list[tuple[str, Path]] = []
    p = _engine_figure(res, fig_dir / "engine_bp_step.png")
    if p:
        out.append(("Engine effect of a BP step (seed figs. 50–52)", p))
    units = {s.name: s.unit for s in res.models["ours"].config.sensors}
    for r in res.runs:
        if r.mode not in ("FM1", "FM2", "FM3") or r.trace is None:
            continue
        if r.variant == "seed" and r.mode != "FM1":
            continue
        end = float(r.trace.t[-1])
        for f in r.faults:
            path = fig_dir / f"{r.variant}_{r.mode}_{f.sensor}.png"
            plot_sensor(r.trace, f.sensor, path, true_values=r.truth, faults=[f],
                        unit=units.get(f.sensor, ""), xlim=zoom(f, end))
            out.append((f"{r.mode} on {f.sensor}, {r.variant} settings", path))
    return out


# --- text --------------------------------------------------------------------------------------
def _models_section(res: DemoResult) -> str:
    rows = []
    for bank in ("approximation", "residual"):
        for s in SEED.MONITORED:
            n, e1, e2, lam = SEED.NETWORKS[bank][s]
            row = [bank, s, SEED.RMS_PCT[bank][s], n, f"{e1:g}/{e2:g}/{lam:g}"]
            for variant in ("seed", "ours"):
                m = res.models[variant]
                ests = m.approximation if bank == "approximation" else m.residual
                est = ests[m.monitored.index(s)]
                tr = res.training.get(variant)
                rms = None
                if tr is not None:
                    rep = next(x for x in tr.reports if x.bank == bank and x.sensor == s)
                    rms = rep.rms_pct_val
                else:
                    rms = m.training.get("rms_pct_val", {}).get(f"{bank}.{s}")
                c = est.config
                hyper = (f"{c.E1:g}/{c.E2:g}/{c.lam:g}" if est.rbf_fit == "emran"
                         else f"λ {c.lam:g}, α {est.ridge:g}" if est.rbf_fit == "ls"
                         else f"α {est.ridge:g}")
                row += ([rms, est.neurons, hyper] if variant == "seed"
                        else [est.family, rms, est.neurons, hyper])
            rows.append(row)
    head = ["bank", "sensor", "RMS % (seed paper)", "neurons (seed paper)", "E1/E2/λ (seed paper)",
            "RMS % (our seed-style)", "neurons", "E1/E2/λ", "family (ours)", "RMS % (ours)",
            "neurons", "E1/E2/λ or ridge α"]
    return ("## Estimators (seed Tables 4, 6, 33, 34)\n\nValidation RMS % of range (seed eq. 26). "
            "*seed-style*: the seed's static inputs and its ADALINE + EMRAN network; *ours*: each "
            f"network with or without the history inputs ({', '.join(res.config.features)}) and "
            "in the estimator family (emran: the seed's network; ridge, poly2: linear and "
            "quadratic ridge regression; poly2+emran: quadratic ridge with an EMRAN network on "
            "what it leaves; poly2+rbf: quadratic + an RBF network fitted in one batch) that "
            "does its job best on the validation data — the residual bank "
            "by its nominal detection peak (what T_slow is scaled from), the approximation bank "
            "by RMS. The choice is made on the validation data the thresholds are calibrated on; "
            "the test runs below are on cycles that played no part in it.\n\n"
            + _table(head, rows))


def _tuning_section(res: DemoResult) -> str:
    rows = []
    for s in SEED.MONITORED:
        p = SEED.TUNING[s]
        row = [s, p["unit"], f"{p['val_min']:g}–{p['val_max']:g}", p["H"], p["max_fast"],
               p["T_fast"], p["T_slow"]]
        for variant in VARIANTS:
            r = next((x for x in res.tuning[variant] if x["sensor"] == s), None)
            if r is None:
                row += [None] * 4
            else:
                row += [f"{r['val_min']:.1f}–{r['val_max']:.1f}", r["max_fast"], r["T_fast"],
                        r["T_slow"]]
        rows.append(row)
    head = ["sensor", "unit", "val. range (seed paper)", "H (seed paper)", "max fast (seed paper)",
            "T_fast (seed paper)", "T_slow (seed paper)", "val. range (seed-style)", "max fast",
            "T_fast", "T_slow", "val. range (ours)", "max fast", "T_fast", "T_slow",
            "val. range (peer)", "max fast", "T_fast", "T_slow"]
    st = res.models["ours"].settings
    return ("## Settings and thresholds (seed Tables 8, 35)\n\nFilters ω_fast = "
            f"{st.omega_fast:g} rad/s, ω_slow = {st.omega_slow:g} rad/s (seed: 1 and 0.3). "
            "Seed-style thresholds: T_fast = 1.1·max|fast|, T_slow = 1.2 (BP) / 1.15 (CT, FP) · "
            "max|fast|. Ours: 1.25·max|fast| and 1.25·max(max|slow|, 0.75·max|fast|) (each "
            "filter's own nominal peak), "
            "raised where a Gumbel fit of 60 s block maxima expects more than one exceedance in "
            "10 nominal hours. "
            "Failure amplitudes H are the seed's own "
            f"(not 50 % of our ranges). Ours: logic *{st.logic}*, latch after {st.n_latch} "
            f"episodes or {st.t_persist_s:g} s, release on the {st.release_on} residual at "
            f"{st.release_ratio:g}·T, warm-up {st.warmup_s:g} s.\n\n" + _table(head, rows))


def _accommodation_section(res: DemoResult) -> str:
    rows = []
    for r in summary_rows(res):
        rows.append([r["mode"], r["sensor"], r["seed_paper_offline_s"], r["seed_paper_s"],
                     r.get("seed_s"), r.get("ours_s"), r.get("peer_s"),
                     r.get("seed_learning_stop_s"), r.get("ours_learning_stop_s"),
                     r.get("seed_latched_s"), r.get("ours_latched_s")])
    head = ["mode", "sensor", "seed paper, offline (s)", "seed paper, real time (s)",
            "our seed-style (s)", "ours (s)", "peer: quadratic ridge (s)",
            "learning stop, seed-style (s)", "learning stop, ours (s)", "latched, seed-style (s)",
            "latched, ours (s)"]
    return ("## Time to accommodate (seed Tables 10–13, 18, 20, 22) and to stop learning "
            "(seed Table 12)\n\nSeconds from failure onset; FM3 lists each pulse. Closed loop "
            f"on a hot WHTC at {res.config.run_rate_hz:g} Hz with the scheme between sensors and "
            "EMS, all three sensors failing in one run per mode as in the seed's real-time test. "
            f"Seed paper: learning stopped {SEED.LEARNING_STOP['FM1']} s after an FM1 onset, "
            f"{SEED.LEARNING_STOP['FM2']} s (offline / real time) for FM2.\n\n" + _table(head, rows))


def _rms_section(res: DemoResult) -> str:
    rows = []
    for r in summary_rows(res):
        rows.append([r["mode"], r["sensor"], r["seed_paper_rms"], r.get("seed_rms"),
                     r.get("ours_rms"), r.get("peer_rms"), r.get("seed_release"),
                     r.get("ours_release")])
    head = ["mode", "sensor", "seed paper RMS %", "our seed-style RMS %", "ours RMS %",
            "peer RMS %", "release delay, seed-style (s)", "release delay, ours (s)"]
    return ("## RMS % of the validated signal during accommodation (seed Tables 19, 21, 23)\n\n"
            "Seed eq. 26 over the accommodated samples against the true (fault-free) value, "
            "range over the whole run. Release delay: episode end − pulse end (intermittent).\n\n"
            + _table(head, rows))


def _engine_section(res: DemoResult) -> str:
    by = {r.mode: r for r in res.runs if r.variant == "ours"}
    na, ac = by.get("BP-step-noacc"), by.get("BP-step")
    parts = ["## The engine without and with accommodation (seed Tables 17, 24, 26)"]
    if na and ac:
        keys = [("work_kwh", "cycle work", "work"), ("nox_g_kwh", "NOx proxy", "nox"),
                ("co_g_kwh", "CO proxy", "co"), ("hc_g_kwh", "HC proxy", "hc"),
                ("co2_g_kwh", "CO2", "co2"), ("bsfc_g_kwh", "fuel (BSFC)", "fuel")]
        rows = []
        for k, lab, sk in keys:
            e_na, e_ac = na.result["engine"], ac.result["engine"]
            rows.append([lab, e_na[f"baseline_{k}"], e_na[k], e_na[f"{k}_diff_pct"], e_ac[k],
                         e_ac[f"{k}_diff_pct"], SEED.NO_ACCOMMODATION[sk]])
        parts.append("BP step of H = 107.085 kPa at 200 s, the rest of the cycle (seed Table 17: "
                     "FTP cycle, their engine). Brake-specific values in g/kWh, work in kWh.\n\n"
                     + _table(["", "baseline", "no accommodation", "diff %", "accommodated (ours)",
                               "diff %", "seed paper, no accommodation, diff %"], rows))
        rr = []
        for key in ("power", "nox", "co", "hc", "co2"):
            rr.append([key, na.result["engine"][f"{key}_rms_pct"], ac.result["engine"][f"{key}_rms_pct"]])
        parts.append("RMS % against the baseline over the accommodation phase (BP step alone):\n\n"
                     + _table(["signal", "no accommodation", "accommodated (ours)"], rr))
    rows = []
    for key in ("power", "nox", "co", "hc", "co2"):
        row = [key]
        for mode in ("FM1", "FM2", "FM3"):
            row.append(SEED.ENGINE_RMS[key][mode])
            for variant in ("seed", "ours"):
                r = next((x for x in res.runs if x.variant == variant and x.mode == mode), None)
                row.append(r.result["engine"][f"{key}_rms_pct"] if r else None)
        rows.append(row)
    head = ["signal"] + [f"{m} {w}" for m in ("FM1", "FM2", "FM3")
                         for w in ("seed paper", "seed-style", "ours")]
    parts.append("RMS % against the baseline during accommodation, one run per mode with BP, CT "
                 "and FP failing (seed Table 26):\n\n" + _table(head, rows))
    return "\n\n".join(parts)


def _sweep_figures(res: DemoResult, fig_dir: Path) -> dict[tuple[str, str], list[Path]]:
    from sfdia.evaluation.plots import write_sweep_plots

    out = {}
    for variant, by_name in res.sweeps.items():
        for k, (name, sw) in enumerate(by_name.items()):
            d = fig_dir / f"sweep_{variant}_{k}"
            out[(variant, name)] = [Path(p) for p in write_sweep_plots(sw, d)]
    return out


def _sensitivity_section(res: DemoResult, figs: dict[tuple[str, str], list[Path]],
                         base: Path) -> str:
    if not res.sweeps:
        return ""
    from sfdia.demo.experiment import SWEEP_SEED_OFFSET, sweep_specs

    parts = ["## Sensitivity: how small a fault each model catches, and how fast",
             "Open-loop sweeps (docs/evaluation.md, *Sweeps*) on a hot WHTC of seed "
             f"{res.config.seed + SWEEP_SEED_OFFSET}, a cycle that played no part in training, "
             "calibration or the runs above: one fault per case, each amplitude of either sign "
             "at several onsets, each case scored over 300 s from its onset; the nominal run of "
             "the same cycle counts false accommodations. *peer*: a quadratic ridge regression "
             "with the same inputs and the same calibration rule as ours, static. The minimum "
             "detectable fault is the smallest amplitude from which every case, at every larger "
             "amplitude too, was accommodated."]
    names = list(sweep_specs(res.config.quick))
    for name in names:
        variants = [v for v in res.sweeps if name in res.sweeps[v]]
        rows = []
        for v in variants:
            sw = res.sweeps[v][name]
            for md in sw["min_detectable"]:
                rows.append([v, md["sensor"], md["mode"], _md_amp(md)])
            nom = sw.get("nominal_case")
            rows.append([v, "nominal run", "", f"{len(nom['false_accommodations'])} false "
                         "accommodation(s)" if nom is not None else "—"])
        parts.append(f"### {name}\n\nMinimum detectable fault per model:\n\n"
                     + _table(["model", "sensor", "mode", "minimum detectable"], rows))
        crow = []
        for v in variants:
            for c in res.sweeps[v][name]["cells"]:
                crow.append([v, c["sensor"], c["mode"], _cell_amp(c), _sign(c.get("sign")),
                             f"{c['detected']}/{c['cases']}", c.get("delay_median_s"),
                             c.get("delay_max_s"), f"{c['isolated_correctly']}/{c['cases']}",
                             c.get("rms_pct_median"), c.get("rms_ratio_median")])
        parts.append("Per cell: detection share, delays (s), isolated to the right sensor "
                     "alone, median RMS % of the validated signal while accommodated (seed "
                     "eq. 26, normalised by the run's range of the true signal), and its median "
                     "ratio to the RMS % of the same estimate on the same samples of the nominal "
                     "run (× nominal: 1 when the failure does not spoil the replacement):\n\n"
                     + _table(["model", "sensor", "mode", "amplitude", "sign", "detected",
                               "median delay", "max delay", "isolated right", "RMS %",
                               "× nominal"], crow))
        for v in variants:
            for p in figs.get((v, name), []):
                parts.append(f"![{name}, {v}: {p.stem}]({p.relative_to(base).as_posix()})")
    return "\n\n".join(parts)


def _md_amp(md: dict) -> str:
    """The minimum detectable fault of a sweep's verdict, in sensor units, % of range and
    multiples of T_slow, with the cases behind it."""
    behind = f" ({md['detected']}/{md['cases']} cases)"
    if md.get("largest_swept") is None:  # a mode without amplitude (stuck-at)
        return ("every case detected" if md.get("all_detected") else "not every case detected") \
            + behind
    if md.get("amplitude_units") is None:
        return f"none up to the largest swept{behind}"
    return (f"{md['amplitude_units']:.4g} ({md['amplitude_pct_range']:.1f} % of range, "
            f"{md['amplitude_T_slow']:.2f} × T_slow){behind}")


def _cell_amp(c: dict) -> str:
    if c.get("amplitude_units") is None:
        return "—"
    return (f"{c['amplitude_units']:.4g} ({c['amplitude_pct_range']:.0f} %, "
            f"{c['amplitude_T_slow']:.2f} T_slow)")


def _sign(v: Any) -> str:
    return {1: "+", -1: "−"}.get(v, "")


def _nominal_section(res: DemoResult) -> str:
    rows = []
    for r in res.runs:
        rows.append([r.name, len(r.result["false_accommodations"]), r.result["false_learning_stops"],
                     round(r.result["nominal_hours"], 3)])
    return ("## False alarms\n\nAccommodation episodes outside a fault's window (including the "
            "wrong sensor) and learning stops outside any fault window, per run.\n\n"
            + _table(["run", "false accommodations", "false learning stops", "nominal hours"], rows))


def _aged_section(res: DemoResult) -> str:
    """The models on an engine they never saw, deciding at once and after commissioning."""
    runs = [r for r in res.runs if r.mode in ("aged", "aged-commissioned")]
    if not runs:
        return ""
    rows = []
    for r in runs:
        fa = r.result["false_accommodations"]
        where = ", ".join(f"{d['sensor']} at {d['start_s']:.0f} s" for d in fa[:6])
        com = r.result.get("commissioning")
        corr = ("" if not com else "; ".join(
            f"{n}: G ← {_f(v['residual_bank']['a'], 3)} + {_f(v['residual_bank']['b'], 3)}·G"
            + (f", outside the stretch's range {100 * v['outside_share']:.0f} % of the time since"
               if v.get("outside_share") else "")
            for n, v in com["sensors"].items()))
        rows.append([r.name, len(fa), where + (" …" if len(fa) > 6 else ""), corr or "—"])
    warn = [w for r in runs for w in (r.result.get("commissioning") or {}).get("warnings", [])]
    notes = "".join(f"\n\nWarning of the commissioned run: {w}." for w in warn)
    return ("## An engine the models never saw\n\nThe same WHTC on the built-in engine's *aged* "
            "variant (turbocharger efficiencies −6 %, EGR cooler fouled, oil and fuel pumps "
            "worn), closed loop, no fault: deciding from the end of the warm-up, and with "
            "commissioning (the first seconds after the warm-up declared healthy, then each "
            "estimate re-calibrated to this engine; docs/scheme.md). Check: commissioning never "
            "gives more false accommodations than deciding at once. The correction G ← a + b·G "
            "re-maps the residual bank's estimate G with the offset a and gain b fitted over "
            "the stretch (the approximation bank's A gets its own a, b).\n\n"
            + _table(["run", "false accommodations", "where", "commissioning correction"], rows)
            + notes)


#: the repeat quantities' labels and display decimals in the cycle-statistics tables
_REPEAT_LABELS = {"work": ("total work (kWh)", 3), "hc": ("HC proxy (g/kWh)", 4),
                  "nox": ("NOx proxy (g/kWh)", 4), "co": ("CO proxy (g/kWh)", 4),
                  "co2": ("CO2 (g/kWh)", 2), "fuel": ("fuel, BSFC (g/kWh)", 2)}
_SIGNAL_UNITS = {"speed": "rpm", "torque": "N·m", "power": "kW"}
_STAT_LABELS = {"slope": "slope a1", "intercept": "intercept a0", "see": "SEE", "r2": "r²"}


def _num(v: float | None, nd: int) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def _repeat_table(runs: list[dict[str, Any]], stats: dict[str, Any], with_sfdia: bool,
                  inside: dict[str, list[bool]] | None = None) -> str:
    """One of the seed's Tables 14–16: the runs, average, SD, COV, E178 limits and test."""
    qs = list(REPEAT_QUANTITIES)
    head = [""] + [_REPEAT_LABELS[q][0] for q in qs]
    rows = []
    for k, r in enumerate(runs, start=1):
        lab = f"run {k} (noise seed {r['noise_seed']})"
        if with_sfdia:
            lab += f", accommodated {r.get('accommodated_s', 0.0):g} s"
        rows.append([lab] + [_num(r[REPEAT_QUANTITIES[q]], _REPEAT_LABELS[q][1]) for q in qs])

    def row(label: str, f: Any) -> list[str]:
        return [label] + [f(q, stats[q]) for q in qs]

    rows.append(row("average", lambda q, o: _num(o.mean, _REPEAT_LABELS[q][1])))
    rows.append(row("standard deviation", lambda q, o: f"{o.sd:.3g}"))
    rows.append(row("COV %", lambda q, o: _num(o.cov_pct, 3)))
    rows.append(row(f"E178 outlier limit, maximum ({100 * REPEAT_ALPHA:g} %)",
                    lambda q, o: _num(o.upper, _REPEAT_LABELS[q][1])))
    rows.append(row(f"E178 outlier limit, minimum ({100 * REPEAT_ALPHA:g} %)",
                    lambda q, o: _num(o.lower, _REPEAT_LABELS[q][1])))
    rows.append(row("Grubbs T (critical)", lambda q, o: f"{o.statistic:.3f} ({o.critical:.3f})"))
    rows.append(row("outlier", lambda q, o: "yes" if o.outlier else "no"))
    if inside is not None:
        rows.append(row("inside the runs without sfdia's limits",
                        lambda q, o: ", ".join("yes" if x else "**no**" for x in inside[q])))
    return _table(head, rows)


def _cyclestats_section(res: DemoResult) -> str:
    """The seed's Tables 14–16 (repeatability, COV, ASTM E178) and 37 (40 CFR 1065.514)."""
    stats = repeat_statistics(res)
    if not stats and not res.cycle_validation:
        return ""
    parts = ["## Cycle statistics: repeatability and cycle validation (seed Tables 14–16, 37)"]
    if stats:
        base, loop = res.repeats.get("baseline", []), res.repeats.get("sfdia", [])
        n = len(base)
        parts.append(
            f"The seed checked that its hardware did not change the engine: {n} repeat runs "
            "each without and with it, the coefficient of variation (seed eq. 27, COV = 100 · "
            "s / x̄, s with N − 1) and the ASTM E178 outlier limits x̄ ± T_crit · s at 1 % "
            "significance. Here: the same hot WHTC with other sensor-noise seeds (the first "
            "run of each set is the demo's own baseline and *ours nominal*), without sfdia "
            "(the EMS on the raw sensors) and with *ours* in the loop, paired by noise seed. "
            f"T_crit from E178's formula (Student's t), two-sided at {100 * REPEAT_ALPHA:g} %: "
            f"{stats['baseline']['work'].critical:.4f} for {n} runs — with three runs Grubbs' "
            "statistic cannot exceed 2/√3 = 1.1547, so three runs never show an outlier at "
            "1 %; the limits still bound a further run. Cycle work and brake-specific values "
            "of the built-in engine (kWh, g/kWh; emission proxies, not certification values); "
            "the seed's are bhp-hr and g/bhp-hr on the FTP, so compare COVs, not levels.")
        parts.append("### Without sfdia (the EMS on the raw sensors; seed Tables 14 and 16)\n\n"
                     + _repeat_table(base, stats["baseline"], False))
        if "sfdia" in stats:
            inside = {q: [stats["baseline"][q].within(r[REPEAT_QUANTITIES[q]]) for r in loop]
                      for q in REPEAT_QUANTITIES}
            parts.append("### With sfdia in the loop, no failure (*ours*; seed Table 15)\n\n"
                         + _repeat_table(loop, stats["sfdia"], True, inside))
            same = all(a[c] == b[c] for a, b in zip(loop, base, strict=False)
                       for c in REPEAT_QUANTITIES.values())
            if same:
                parts.append("Identical to the runs without sfdia, number for number: with "
                             "nothing accommodated the scheme hands every reading to the EMS "
                             "unchanged, so the engine runs exactly as without it.")
            rows = []
            for q, col in REPEAT_QUANTITIES.items():
                diff = max(abs(a[col] - b[col]) / abs(b[col]) * 100
                           for a, b in zip(loop, base, strict=False))
                seed_cov = [SEED.REPEATS[t]["cov_pct"][SEED.REPEAT_QUANTITIES.index(q)]
                            if q in SEED.REPEAT_QUANTITIES else None for t in ("14", "15", "16")]
                rows.append([_REPEAT_LABELS[q][0].split(" (")[0],
                             _num(stats["baseline"][q].cov_pct, 3),
                             _num(stats["sfdia"][q].cov_pct, 3), f"{diff:.2g}",
                             *(_num(c, 2) for c in seed_cov)])
            parts.append("COV % side by side, and the largest difference between the paired "
                         "runs with and without sfdia (same noise seed):\n\n" + _table(
                             ["quantity", "ours, without sfdia", "ours, with sfdia",
                              "paired difference, max %", "seed paper Table 14 (without panels)",
                              "seed paper Table 15 (with panels)",
                              "seed paper Table 16 (baseline, later)"], rows))
    if res.cycle_validation:
        parts.append(_regression_part(res))
    return "\n\n".join(parts)


def _regression_part(res: DemoResult) -> str:
    """Seed Table 37 side by side with ours, and every failed run's regressions."""
    vals = res.cycle_validation
    first = next(iter(vals.values()))
    lim = first.limits
    out = [f"### 40 CFR 1065.514 cycle validation (seed Table 37)\n\n"
           "Least-squares regressions of the feedback (the dynamometer's engine speed, the brake "
           "torque, their power) on the reference cycle at its 1 Hz points (1065.602), no time "
           "shift, the points 1065.514 Table 1 allows to omit left out (motoring; idle within "
           "2 % of T_max; feedback above the reference at minimum demand, below it at maximum — "
           "the EMS limiting fuel); slope and r² rounded to three decimals before the "
           "comparison. Table 2 limits for the built-in engine: warm idle "
           f"{lim.warm_idle_rpm:g} rpm, maximum test speed {lim.max_test_speed_rpm:.0f} rpm "
           f"(1065.610(a)), maximum mapped torque {lim.max_torque_nm:.1f} N·m and power "
           f"{lim.max_power_kw:.1f} kW. The seed's limit for power r² (0.850) is torque's; "
           "today's Table 2 asks 0.910, used here. Work: feedback against the reference "
           "cycle's positive work; the seed's table shows a ±5 % band around it (not a "
           "criterion of today's 1065.514)."]
    noacc = next((name for name in vals
                  if any(r.name == name and r.mode == "BP-step-noacc" for r in res.runs)), None)
    if noacc is not None:
        v = vals[noacc]
        rows = []
        for sig in ("speed", "torque", "power"):
            sv = v.signals[sig]
            for stat in ("intercept", "slope", "r2", "see"):
                lo, hi = sv.limits[stat]
                nd = 3 if stat in ("slope", "r2") else 2
                slo, sval, shi = SEED.CYCLE_REGRESSION[sig][stat]
                u = f" ({_SIGNAL_UNITS[sig]} / {SEED.CYCLE_UNITS[sig]})" if stat in (
                    "intercept", "see") else ""
                rows.append([f"{sig} {_STAT_LABELS[stat]}{u}", _num(lo, nd),
                             _num(getattr(sv.regression, stat), nd),
                             _num(hi, nd) if hi is not None else "—",
                             "yes" if sv.passed[stat] else "**no**",
                             f"{slo:.3f}", f"{sval:.3f}", f"{shi:.3f}"])
        wl, wv, wh = SEED.CYCLE_WORK["actual"]
        if v.work_kwh is not None and v.reference_work_kwh:
            rows.append(["work, actual (kWh / bhp-hr)", _num(0.95 * v.reference_work_kwh, 3),
                         _num(v.work_kwh, 3), _num(1.05 * v.reference_work_kwh, 3),
                         "yes" if abs(v.work_ratio - 1.0) <= 0.05 else "**no**",
                         f"{wl:.3f}", f"{wv:.3f}", f"{wh:.3f}"])
            rows.append(["work, reference (kWh / bhp-hr)", "", _num(v.reference_work_kwh, 3), "",
                         "", "", f"{SEED.CYCLE_WORK['reference']:.3f}", ""])
        out.append(f"*{noacc}* (BP step of H = {SEED.TUNING['BP']['H']:g} kPa at "
                   f"{SEED.ONSET['FM1']['BP']:g} s), side by side with the seed's Table 37 (its "
                   "BP failure at 200 s on the FTP, no accommodation):\n\n" + _table(
                       ["parameter", "minimum", "cycle value", "maximum", "within",
                        "seed paper minimum", "seed paper cycle value", "seed paper maximum"],
                       rows))
    rows = []
    for name, v in vals.items():
        row = [name]
        for sig in ("speed", "torque", "power"):
            r = v.signals[sig].regression
            row += [f"{r.slope:.3f}", f"{r.intercept:.2f}", f"{r.see:.2f}", f"{r.r2:.3f}"]
        ratio = v.work_ratio
        row.append(_num(None if ratio is None else 100.0 * ratio, 1))
        row.append("all met" if v.passed else "**outside: " + ", ".join(v.failures) + "**")
        rows.append(row)
    head = ["run"] + [f"{sig} {k}" for sig in ("speed", "torque", "power")
                      for k in ("a1", f"a0 ({_SIGNAL_UNITS[sig]})",
                                f"SEE ({_SIGNAL_UNITS[sig]})", "r²")]
    out.append("Every failed run (and the fault-free baseline), the same regressions; work as % "
               "of the reference's. Check: every run of *ours* with a failure meets every "
               "Table 2 criterion.\n\n" + _table([*head, "work % of reference", "1065.514"],
                                                     rows))
    return "\n\n".join(out)


FLEET_HEADING = "## A fleet of engines the model never saw"


def _fleet_figure(res: DemoResult, path: Path) -> Path | None:
    """False accommodations on each engine's fault-free run, one bar per study."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sfdia.io.atomic import atomic_path

    if not res.fleet:
        return None
    fig = Figure(figsize=(11, 3.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    n = len(res.fleet)
    width = 0.8 / n
    for k, st in enumerate(res.fleet):
        rows = [r for r in st.result.rows() if r["mode"] == "nominal"]
        x = np.array([r["engine"] for r in rows], dtype=float)
        ax.bar(x + (k - (n - 1) / 2) * width, [r["false_accommodations"] for r in rows], width,
               label=st.label)
    engines = sorted({r["engine"] for st in res.fleet for r in st.result.rows()})
    ax.set_xticks(engines)
    ax.set_xlabel("engine of the evaluation fleet")
    ax.set_ylabel("false accommodations\n(fault-free run)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _fleet_section(res: DemoResult, fig_dir: Path, base: Path) -> str:
    """The opt-in fleet stage (``sfdia demo --fleet``): totals and delays per study, what the
    issue's targets say, and engine by engine the fleet model in service."""
    if not res.fleet:
        return ""
    parts = [FLEET_HEADING, *_fleet_intro(res)]
    parts.extend(_fleet_tables(res))
    served = next((st for st in res.fleet if st.model == "fleet" and st.result.history_s > 0),
                  None)
    if served is not None:
        parts.append(f"Engine by engine, *{served.label}*:\n\n"
                     + _table(["engine", "variant", "ambient", "start", "in-domain share",
                               "false acc., fault-free", "false acc., FM1 / FM2 runs",
                               "FM1 BP s", "FM1 CT s", "FM1 FP s", "FM2 BP s", "FM2 CT s",
                               "FM2 FP s"], fleet_engine_rows(served.result)))
    p = _fleet_figure(res, fig_dir / "fleet_false_accommodations.png")
    if p is not None:
        parts.append(f"![False accommodations per engine, fault-free runs]"
                     f"({p.relative_to(base).as_posix()})")
    parts.append("Every run of every study, as `sfdia-fleet/1` documents: `fleet.json` beside "
                 "this report.")
    return "\n\n".join(parts)


def _unlatch_text(res: DemoResult) -> str:
    """The fleet model's latch release, as a clause (empty without one)."""
    m = res.fleet_model
    if m is None or not math.isfinite(m.settings.unlatch_s):
        return ""
    return (f", and a latch released once the reading has agreed with its estimate for "
            f"{m.settings.unlatch_s:g} s (`unlatch_s`: a transient, not a failure)")


def _stops_text(pop: Population) -> str:
    """", or a warm restart after a stop of 30 or 90 min" for a population with warm restarts."""
    if not pop.stops_s:
        return ""
    mins = " or ".join(f"{s / 60:g}" for s in pop.stops_s)
    return f", or a warm restart after a stop of {mins} min (the hot engine cooled part of the way)"


def _fleet_intro(res: DemoResult) -> list[str]:
    """The fleet section's opening paragraphs: the evaluation fleet, the two models, guarded
    tracking."""
    cfg = res.config
    pops = cfg.fleet_populations()
    ev, tr, va = pops["evaluation"], pops["training"], pops["validation"]
    guards = ", ".join(f"{k} {v:.2f}" for k, v in res.fleet_guards.items()) or "—"
    return [f"The evaluation fleet: {ev.engines} engines of the built-in engine's production "
            "spread (spread seeds no training population uses), new, half aged and aged in "
            f"turn, each on a WHTC ({ev.run_s:g} s) of its own seed at {cfg.run_rate_hz:g} Hz, "
            f"closed loop (engines of their own: no design choice of the fleet model looked at "
            f"them), at a point of the ambient grid "
            f"{' / '.join(f'{v:g}' for v in ev.ambient_c)} °C × "
            f"{' / '.join(f'{v:g}' for v in ev.ambient_kpa)} kPa from a hot or a cold start"
            f"{_stops_text(ev)}. "
            "Every engine runs three times: fault-free, the seed's FM1 (BP, CT and FP steps) "
            "and its FM2 (ramps), at the seed's onsets and amplitudes.",
            "Two models. *ours (test cell)*: the model of the sections above, trained and "
            "calibrated on one hot engine at one ambient, with its own settings. *fleet*: the "
            f"same training (families, search) on {tr.engines} runs of "
            f"{tr.run_s:g} s of engines of the production spread, new, half aged and aged, at "
            f"{' / '.join(f'{v:g}' for v in tr.ambient_c)} °C × "
            f"{' / '.join(f'{v:g}' for v in tr.ambient_kpa)} kPa, hot and cold{_stops_text(tr)}, "
            f"on the cycle generators {', '.join(tr.cycles)} (so every start meets every kind of "
            "load), with "
            "the barometric pressure among its inputs (the `hdde10` sensors) and, beside the load "
            "history, low-pass copies of the trusted temperatures that warm up after a cold "
            "start (`--warmup-inputs --own-history none`), and the adapted "
            f"calibration on a population of {va.engines} other engines (production spread, "
            f"aging, {' / '.join(f'{v:g}' for v in va.ambient_kpa)} kPa, the same cycles; "
            f"`tune(..., adapted=True)`), with guarded tracking{_unlatch_text(res)}. *First "
            "trip*: the scheme meets "
            "the engine fresh at the run's start; *in service*: it has first driven this engine "
            f"fault-free for {cfg.fleet_history_s:g} s (another cycle seed, the same ambient) "
            "and starts the run as a new trip, keeping what it learned (`Scheme.restart`).",
            "Guarded tracking (docs/scheme.md, `track_guard`): an engine the model never saw "
            "reads off its estimates everywhere, and thresholds tight enough for the training "
            "engine would reject every sample its correction could learn from. Each sensor's "
            "thresholds are widened by w = 1 + (g − 1)·u, u the correction's standard error "
            "relative to its prior one: g at the start, falling towards 1 as the correction "
            "learns the engine. The thresholds come from each validation engine's residual "
            "after its own affine correction, g from what the uncorrected residuals would need "
            f"(this run's g: {guards}; prior of the correction {_fleet_prior(res)} s of samples). "
            "The price: a failure on a first trip meets wide thresholds; "
            + ("the fast filter of " + ", ".join(fast) + " decides too (`fast_decides`: an "
               "episode also starts when |R_fast| > T_fast·w), so a large step there is not "
               "slowed by the widening much. " if (fast := _fast_deciding(res)) else "")
            + _fleet_calibration_text(res)
            + "docs/fleet-training.md tells the whole story."]


def _fleet_calibration_text(res: DemoResult) -> str:
    """The fleet model's calibration horizon and regime thresholds, from its own thresholds."""
    th = res.fleet_model.thresholds if res.fleet_model is not None else None
    if th is None:
        return ""
    det = th.details or {}
    out = (f"The thresholds are calibrated for {det['target_hours']:g} h of operation "
           "(the extreme-value floor). " if det.get("target_hours") else "")
    reg = det.get("regime")
    if reg:
        parts = [f"{n} {v[0]:.3g} below, {v[-1]:.3g} at or above"
                 for n, (_, v) in th.schedule.items() if n in th.schedule_on]
        held = (f", held {reg['dwell_s']:g} s since it got there or the engine started"
                if reg.get("dwell_s") else "")
        out += (f"Regime thresholds on {reg['feature']} (edge {reg['edge']:g}{held}: the warm "
                "engine gets a T_slow calibrated on its own samples, a warm-up keeps the whole "
                "data's): "
                + ("; ".join(parts) if parts else "no sensor needed one") + ". ")
    if th.jump:
        out += ("Jump tests (an episode also starts when the filtered residual moves by more "
                "than T_jump from its own recent low-pass, whatever the engine's offset): "
                + "; ".join(f"{n} {tj:.3g} on the {f} residual from its {tau:g}-s low-pass"
                            for n, (f, tau, tj) in th.jump.items()) + ". ")
    return out


def _fleet_tables(res: DemoResult) -> list[str]:
    """The fleet's totals and accommodation delays per study, and the targets' verdict."""
    rows, drows = [], []
    for st in res.fleet:
        s = st.result.summary()
        rows.append([st.label, s["engines"], s["runs"], round(s["hours"], 2),
                     s["false_accommodations_nominal"], s["false_accommodations_fault_runs"],
                     s["engines_with_false_accommodations"], s["in_domain_min"]])
        for mode, per in s["delays"].items():
            for sensor, d in per.items():
                limit = FLEET_TARGET_DELAY_S.get(mode, {}).get(sensor)
                ok = (d["missed"] == 0 and d["max_s"] is not None and limit is not None
                      and d["max_s"] <= limit)
                drows.append([st.label, mode, sensor, d["median_s"], d["max_s"],
                              f"{d['missed']} of {d['cases']}", d["wrongly_isolated"],
                              limit, "met" if ok else "not met"])
    verdict = []
    for st in res.fleet:
        met, unmet = fleet_targets(st.result.summary())
        verdict.append(f"- {st.label}: " + ("every target met" if not unmet else
                       "NOT MET: " + "; ".join(unmet))
                       + (f". Met: {'; '.join(met)}" if met and unmet else ""))
    return [
        "Totals per model and condition (false accommodations: an episode outside a "
        "fault's window or on another sensor; in-domain share: samples with every "
        "sensor inside the model's training range, the least of any run):\n\n"
        + _table(["model, condition", "engines", "runs", "hours",
                  "false acc., fault-free runs", "false acc., fault runs",
                  "engines with any", "least in-domain share"], rows),
        "Accommodation delays (s from onset) over the fleet, against the issue's "
        "targets (met: every engine within the target, none missed). A delay of 0 s: "
        "the sensor was already being accommodated at the onset, a false episode "
        "still running; wrongly isolated: another sensor was accommodated in the "
        "fault's window too"
        + (" — quick mode: a tiny fleet and little data, the numbers say little"
           if res.config.quick else "") + ":\n\n"
        + _table(["model, condition", "fault", "sensor", "median s", "max s", "missed",
                  "wrongly isolated", "target s", "target"], drows),
        "The issue's targets (0 false accommodations; FM1 ≤ 1 s on BP and FP, ≤ 5 s "
        "on CT; FM2 ≤ 30 s on BP and FP, ≤ 60 s on CT), said plainly:\n\n"
        + "\n".join(verdict)]


def _fast_deciding(res: DemoResult) -> list[str]:
    """The fleet model's sensors whose fast filter decides too."""
    m = res.fleet_model
    if m is None:
        return []
    return [n for n in m.monitored if m.settings.for_sensor(n).fast_decides]


def _fleet_prior(res: DemoResult) -> str:
    m = res.fleet_model
    return "—" if m is None else f"{m.settings.track_prior_s:g}"


def fleet_engine_rows(result: Any) -> list[list[Any]]:
    """One row per run of a fleet study: the engine, where and how it started, its false
    accommodations and its FM1 / FM2 delays per sensor."""
    by: dict[int, dict[str, dict[str, Any]]] = {}
    for r in result.rows():
        by.setdefault(r["index"], {})[r["mode"]] = r
    out = []
    for _i, modes in sorted(by.items()):
        nom = modes["nominal"]
        fa = nom["false_accommodations"]
        fa_cell = str(fa) + (f" ({', '.join(nom['false_sensors'])})" if fa else "")
        row = [nom["engine"], nom["variant"], f"{nom['ambient_c']:g} °C, {nom['ambient_kpa']:g} kPa",
               (f"warm ({nom['stop_s'] / 60:g} min stop)" if nom.get("stop_s") is not None
                else nom["start"]), nom["in_domain"], fa_cell,
               " / ".join(str(modes[m]["false_accommodations"]) if m in modes else "—"
                          for m in ("FM1", "FM2"))]
        for m in ("FM1", "FM2"):
            for sensor in SEED.MONITORED:
                row.append(modes.get(m, {}).get(f"{sensor}_accommodated_s"))
        out.append(row)
    return out


def _verdict(res: DemoResult) -> str:
    lines = ["## Where we stand against the seed"]
    better, worse = [], []
    for r in summary_rows(res):
        ours = r.get("ours_s") or []
        seedp = r["seed_paper_s"]
        seedp = list(seedp) if isinstance(seedp, tuple) else [seedp]
        if not ours or any(v is None for v in ours):
            worse.append(f"{r['mode']} {r['sensor']}: not accommodated on every pulse")
            continue
        d_ours = float(np.mean(ours))
        d_seed = float(np.mean(seedp))
        (better if d_ours <= d_seed else worse).append(
            f"{r['mode']} {r['sensor']}: {d_ours:.2f} s vs. seed paper {d_seed:.2f} s")
        if r.get("ours_rms") is not None:
            (better if r["ours_rms"] <= r["seed_paper_rms"] else worse).append(
                f"{r['mode']} {r['sensor']} RMS during accommodation: {r['ours_rms']:.2f} % vs. seed "
                f"paper {r['seed_paper_rms']:.2f} %")
    lines.append("Matched or beaten:\n\n" + ("\n".join(f"- {b}" for b in better) or "- nothing"))
    lines.append("Not matched (said plainly):\n\n" + ("\n".join(f"- {w}" for w in worse) or "- nothing"))
    lines.append("The seed's numbers come from a real MP7-355E engine on the FTP cycle; ours from "
                 "the built-in engine model on the WHTC. Compare the shape of the results, not the "
                 "last decimal.")
    return "\n\n".join(lines)


def _checks_section(res: DemoResult) -> str:
    """Every check of the run with ✓ / ✗ and the figure it rests on (``sfdia demo`` exits 1 when
    one fails)."""
    checks = demo_checks(res)
    n_bad = sum(not c.passed for c in checks)
    head = (f"{len(checks)} checks, all passed." if not n_bad else
            f"{len(checks)} checks, **{n_bad} FAILED** (`sfdia demo` exits with status 1).")
    rows = [["✓" if c.passed else "✗ FAILED", c.name, c.figure] for c in checks]
    return ("## Checks of this run\n\nWhat every run of the demo must show. " + head + "\n\n"
            + _table(["", "check", "figure"], rows))


#: the symbols and terms of the report, defined once (the sections use them as defined here)
GLOSSARY: tuple[tuple[str, str], ...] = (
    ("BP, CT, FP", "the monitored sensors (`hdde9`): absolute boost pressure, engine coolant "
                   "temperature, fuel delivery pressure; the trusted inputs are AT (inlet air "
                   "temperature), OP and OT (oil pressure and temperature), BT (boost "
                   "temperature), RPM (engine speed) and VTS (turbocharger speed)"),
    ("S", "a raw sensor reading, as the sensor delivers it (faults included)"),
    ("V", "the validated value handed to the engine management system (EMS): S while the "
          "sensor is healthy, its estimate A while it is accommodated"),
    ("G", "the residual bank's estimate of a monitored sensor, from the trusted sensors only "
          "(seed eq. 19)"),
    ("A", "the approximation bank's estimate of a monitored sensor, from the validated values "
          "of the other sensors; what replaces a failed sensor (seed eq. 21)"),
    ("R", "the residual R = S − G; R_fast and R_slow (the filters' *fast* and *slow*) are R "
          "low-pass filtered with bandwidths ω_fast and ω_slow (rad/s)"),
    ("T_fast", "threshold on the magnitude of R_fast: above it online learning stops for that "
               "sensor"),
    ("T_slow", "threshold on the magnitude of R_slow: above it an accommodation episode "
               "starts; the smallest step fault the scheme can ever catch"),
    ("max fast, max slow", "the largest magnitude of R_fast, R_slow on the fault-free "
                           "validation data (what the thresholds are scaled from)"),
    ("H", "the failure amplitude of a step, ramp or pulse (the seed's values, in the sensor's "
          "unit)"),
    ("E1, E2, λ", "the EMRAN network's growth criteria: a neuron is added when the error "
                  "exceeds E1 and the input is farther than E2 from every centre; λ sets the "
                  "new neuron's width (σ = λ·distance)"),
    ("ridge α", "the regularisation weight of the ridge / polynomial estimator families"),
    ("episode, latch", "an accommodation episode replaces the sensor by A until R falls below "
                       "the release threshold; after n_latch episodes or one longer than "
                       "t_persist the sensor is latched (replaced for good)"),
    ("FM1, FM2, FM3", "the seed's failure modes: step, ramp (drift) and intermittent pulses"),
    ("RMS %", "root-mean-square error in % of the sensor's range (seed eq. 26)"),
    ("commissioning a, b", "the affine correction G ← a + b·G (and A the same) fitted by least "
                           "squares over the first healthy minutes on an engine"),
    ("seed paper, seed-style, ours, peer", "numbers quoted from the dissertation; our run of "
     "the seed's own design; our design; a quadratic ridge regression with our inputs and "
     "calibration (a static comparison model)"),
    ("WHTC", "World Harmonized Transient Cycle, the test cycle of the runs"),
    ("NOx, CO, HC proxy; BSFC", "the built-in engine's emission estimates (not certification "
                                "values) and its brake-specific fuel consumption"),
    ("COV, E178, SEE, r²", "coefficient of variation; the ASTM E178 outlier test; standard "
                           "error of estimate and coefficient of determination of a regression"),
)


def _glossary_section() -> str:
    return ("## Symbols and terms\n\n" + _table(["symbol", "meaning"],
                                                [[f"**{k}**", v] for k, v in GLOSSARY]))


def slug(title: str, seen: dict[str, int] | None = None) -> str:
    """The anchor a heading gets (GitHub's rule: lower case, punctuation dropped, spaces to
    hyphens; a repeated one gets -1, -2, …); the HTML version uses the same ids."""
    base = re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")
    if seen is None:
        return base
    k = seen.get(base, 0)
    seen[base] = k + 1
    return base if k == 0 else f"{base}-{k}"


def _toc(md_sections: list[str]) -> str:
    """The table of contents: a link to every ``##`` section."""
    seen: dict[str, int] = {}
    items = []
    for sec in md_sections:
        for ln in sec.splitlines():
            if ln.startswith("## ") or ln.startswith("### "):
                title = ln.lstrip("#").strip()
                anchor = slug(title, seen)
                if ln.startswith("## "):
                    items.append(f"- [{title}](#{anchor})")
    return "## Contents\n\n" + "\n".join(items)


def reproduce_command(res: DemoResult, out_dir: Path | str) -> str:
    """The command line that makes this report again (same seed, mode and stages)."""
    cfg = res.config
    return " ".join(["sfdia", "demo", "--out", str(out_dir), "--seed", str(cfg.seed),
                     *(["--quick"] if cfg.quick else []), *(["--fleet"] if cfg.fleet else [])])


def _header(res: DemoResult, out_dir: Path | str = "sfdia-demo") -> str:
    cfg = res.config
    st = "\n".join(f"| {s.name} | {s.seconds:.1f} | {'cached' if s.cached else ''} | {s.detail} |"
                   for s in res.stages)
    return (f"# sfdia demo: the seed's experiment on the built-in engine\n\n"
            f"Generated {time.strftime('%Y-%m-%d %H:%M:%S %Z')} by sfdia {__version__} on "
            f"{platform.machine()} ({platform.python_version()}), in {res.seconds:.1f} s"
            f"{' — quick mode (smaller data, fewer search points)' if cfg.quick else ''}. "
            f"Seed {cfg.seed}; training {cfg.train_s / 3600:.2f} h and validation "
            f"{cfg.val_s / 3600:.2f} h at {cfg.data_rate_hz:g} Hz; test: "
            f"{cfg.test_cycle.upper()}{'' if cfg.test_s is None else f' (first {cfg.test_s:g} s)'}, hot, "
            f"{cfg.ambient_c:g} °C, {cfg.ambient_kpa:g} kPa.\n\n"
            f"Reproduce it: `{reproduce_command(res, out_dir)}` with sfdia {__version__} (data "
            "and models are cached, `--cache`; the cache saves time, the seed fixes the "
            "numbers). "
            "Every number below is computed in this run; numbers marked *seed paper* are quoted "
            "from the dissertation.\n\n| stage | seconds | | |\n|---|---|---|---|\n" + st)


def _electrical_section(res: DemoResult) -> str:
    """The electrical layer (seed §4.1, §4.3, appendix F; docs/electrical.md): a failure inside
    the EMS's voltage limits and one outside them, with sfdia in the loop and without."""
    if not res.electrical:
        return ""

    def events(evs: list[dict]) -> str:
        if not evs:
            return "none"
        return "; ".join(f"FMI {e['fmi']} {e['start_s']:g}–{e['end_s']:g} s" for e in evs[:3]) + (
            f" (+{len(evs) - 3})" if len(evs) > 3 else "")

    rows = []
    for r in res.electrical:
        el = r.result.get("electrical") or {}
        f = r.result["faults"][0]
        s = f["sensor"]
        ems = (el.get("ems") or {}).get(s, {})
        sub = ems.get("substitute")
        eng = r.result.get("engine") or {}
        acc = f.get("accommodated_s")
        rows.append([r.name, f"{s} {f['mode']} from {f['start_s']:g} s",
                     events(ems.get("events", [])) + (f" (runs on {sub:g})" if ems.get("events")
                                                      and sub is not None else ""),
                     events(el.get("sfdia", {}).get(s, [])),
                     ("after " + f"{acc:.2f} s" if acc is not None else "never") if r.sfdia
                     else "off", eng.get("power_rms_pct")])
    return ("## The electrical layer\n\n"
            "The seed's EMS reads voltages and flags a reading outside its own limits (BP "
            "0.1–4.55 V, CT 0.17–4.92 V, FP 0.3–4.75 V); sfdia converts both ways with each "
            "sensor's transfer function (docs/electrical.md: the figures are typical ones, the "
            "seed gives only plots) and checks the voltages itself, at once and apart from the "
            "analytical redundancy. Closed loop, the test cycle's first "
            f"{ELECTRICAL_RUN_S:g} s, the built-in EMS checking its inputs: the seed's BP step "
            "(inside the limits: about 3.5 V where the true boost reads 2.4 V) and an open "
            "circuit of CT's thermistor at 300–400 s (the pull-up's 5 V, above 4.92 V), each "
            "with sfdia accommodating (*with sfdia*) and with the EMS on the raw readings "
            "(*EMS alone*; sfdia still watches). A failure inside the limits is seen only by "
            "sfdia; one outside them by both, and with sfdia in the loop the EMS is fed the "
            "estimate, so its own check sees nothing and it does not fall back to its "
            "substitute value.\n\n"
            + _table(["run", "failure", "EMS range check (on what it was fed)",
                      "sfdia voltage check (on the reading)", "sfdia accommodation",
                      "power RMS % vs. baseline"], rows))


def _allmon_section(res: DemoResult) -> str:
    """Every sensor monitored (sfdia.demo.allmon)."""
    return report_section(getattr(res, "allmon", None), _table)


def write_report(res: DemoResult, out_dir: Path) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    figs = _figures(res, out_dir / "figures")
    sweep_figs = _sweep_figures(res, out_dir / "figures")
    body = [_glossary_section(), _checks_section(res), _verdict(res), _models_section(res),
            _tuning_section(res),
                _accommodation_section(res), _rms_section(res),
                _sensitivity_section(res, sweep_figs, out_dir), _engine_section(res),
                _cyclestats_section(res), _electrical_section(res), _nominal_section(res),
                _aged_section(res), _allmon_section(res),
                _fleet_section(res, out_dir / "figures", out_dir)]
    fig_md = "## Figures\n\n" + "\n\n".join(
        f"### {title}\n\n![{title}](figures/{p.name})" for title, p in figs)
    body = [x for x in body if x] + [fig_md]
    sections = [_header(res, out_dir), _toc(body), *body]
    md = "\n\n".join(sections) + "\n"
    md_path = out_dir / "report.md"
    write_text_atomic(md_path, md)
    html_path = out_dir / "report.html"
    write_text_atomic(html_path, _to_html(md, out_dir))
    if res.fleet:
        import json

        from sfdia.provenance import jsonable

        write_text_atomic(out_dir / "fleet.json",
                          json.dumps(jsonable(res.fleet_documents()), indent=1, allow_nan=False))
    return md_path, html_path


def _to_html(md: str, base: Path) -> str:
    """A small Markdown → HTML conversion for this report's subset (headings, tables, lists,
    paragraphs, images embedded as base64)."""
    out = []
    lines = md.splitlines()
    i = 0

    def inline(s: str) -> str:
        s = html.escape(s)
        s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
        s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"\*([^*]+)\*", r"<em>\1</em>", s)
        # links within the report (the table of contents)
        s = re.sub(r"\[([^\]]+)\]\((#[^)\s]+)\)", r'<a href="\2">\1</a>', s)
        return s

    seen: dict[str, int] = {}
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("#"):
            level = len(ln) - len(ln.lstrip("#"))
            title = ln[level:].strip()
            # the same ids as the Markdown anchors (h1 not counted, as in _toc)
            ident = f' id="{slug(title, seen)}"' if level > 1 else ""
            out.append(f"<h{level}{ident}>{inline(title)}</h{level}>")
        elif ln.startswith("!["):
            m = re.match(r"!\[(.*)\]\((.*)\)", ln)
            if m:
                data = base64.b64encode((base / m.group(2)).read_bytes()).decode()
                out.append(f'<figure><img alt="{html.escape(m.group(1))}" '
                           f'src="data:image/png;base64,{data}"/></figure>')
        elif ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            i -= 1
            head, body = rows[0], [r for r in rows[2:]]
            out.append("<table><thead><tr>" + "".join(f"<th>{inline(c)}</th>" for c in head)
                       + "</tr></thead><tbody>" + "".join(
                           "<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>"
                           for r in body) + "</tbody></table>")
        elif ln.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{inline(lines[i][2:])}</li>")
                i += 1
            i -= 1
            out.append("<ul>" + "".join(items) + "</ul>")
        elif ln.strip():
            out.append(f"<p>{inline(ln)}</p>")
        i += 1
    style = ("body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;"
             "color:#222}table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
             "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f3f3f3}"
             "td:first-child,th:first-child{text-align:left}img{max-width:100%}"
             "h1{border-bottom:2px solid #444}h2{border-bottom:1px solid #aaa;margin-top:2em}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>sfdia demo report</title>"
            f"<style>{style}</style></head><body>" + "\n".join(out) + "</body></html>\n")
