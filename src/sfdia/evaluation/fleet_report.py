"""The HTML fleet report of ``sfdia validate`` (``--summary FILE.html``): one self-contained page
over a summary document (``sfdia-validate/1``).

- *Vehicles*: per vehicle (``--by-vehicle``; otherwise each log is its own row) the logs, hours,
  accommodation episodes, logs with an accommodated sensor, latched sensors and the J1939 DTCs
  (``SPN/FMI``) the episodes raised; the vehicles with most episodes first.
- *The worst sensors*: per monitored sensor the episodes, the logs and vehicles with one, the
  share of time accommodated and the largest slow residual over its threshold (|R_slow|/T_slow:
  above 1 a sensor was accommodated, close to 1 a near miss); the sensors with most episodes first.
- *Plots* (PNG, embedded): episodes per vehicle and sensor; the largest |R_slow|/T_slow of each
  log per sensor, so a sensor drifting towards its threshold across the fleet shows before it
  raises episodes.
- The logs that failed, with their error; the model, settings and versions of the run.

Built from :func:`sfdia.evaluation.apply.summary_rows` (the same fleet table as the Parquet
summary), so the page and the table cannot disagree.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sfdia.evaluation.apply import summary_rows, write_summary
from sfdia.io.atomic import write_text_atomic
from sfdia.io.remote import Location, location, suffix
from sfdia.io.suffixes import SUMMARY_SUFFIXES

#: Vehicles drawn in the episodes plot (the ones with most episodes); the tables list them all.
PLOT_VEHICLES = 40


def _monitored(doc: Mapping[str, Any]) -> list[str]:
    mon: list[str] = []
    for f in doc.get("files", []):
        mon.extend(m for m in f["monitored"] if m not in mon)
    return mon


def _vehicle(row: Mapping[str, Any]) -> str:
    return row.get("vehicle") or row["file"]


def vehicle_table(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per vehicle (or per log without vehicles): logs, hours, episodes, logs accommodated,
    latched logs, DTCs, failed logs; most episodes first, then by name."""
    out: dict[str, dict[str, Any]] = {}
    for r in summary_rows(doc):
        v = out.setdefault(_vehicle(r), {"vehicle": _vehicle(r), "logs": 0, "hours": 0.0,
                                         "episodes": 0, "accommodated_logs": 0,
                                         "latched_logs": 0, "dtcs": set(), "failed": 0})
        if r["status"] == "failed":
            v["failed"] += 1
            continue
        v["logs"] += 1
        v["hours"] += float(r["duration_s"] or 0.0) / 3600.0
        v["episodes"] += int(r["episodes"])
        v["accommodated_logs"] += bool(r["accommodated"])
        v["latched_logs"] += bool(r["latched"])
        v["dtcs"] |= set((r["dtcs"] or "").split())
    rows = sorted(out.values(), key=lambda v: (-v["episodes"], v["vehicle"]))
    for v in rows:
        v["dtcs"] = " ".join(sorted(v["dtcs"]))
    return rows


def sensor_table(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per monitored sensor: episodes, logs and vehicles with one, the share of time
    accommodated (weighted by each log's duration) and the largest |R_slow|/T_slow; most
    episodes first, then the largest ratio."""
    rows = [r for r in summary_rows(doc) if r["status"] != "failed"]
    out = []
    for m in _monitored(doc):
        mine = [r for r in rows if r.get(f"{m}_episodes") is not None]
        dur = sum(float(r["duration_s"] or 0.0) for r in mine)
        acc = sum(float(r[f"{m}_accommodated_share"] or 0.0) * float(r["duration_s"] or 0.0)
                  for r in mine)
        peaks = [r[f"{m}_peak_slow_ratio"] for r in mine if r[f"{m}_peak_slow_ratio"] is not None]
        hit = [r for r in mine if r[f"{m}_episodes"]]
        out.append({"sensor": m, "episodes": sum(int(r[f"{m}_episodes"]) for r in mine),
                    "logs": len(hit), "vehicles": len({_vehicle(r) for r in hit}),
                    "accommodated_share": acc / dur if dur > 0 else 0.0,
                    "peak_slow_ratio": max(peaks) if peaks else None})
    return sorted(out, key=lambda s: (-s["episodes"], -(s["peak_slow_ratio"] or 0.0)))


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _plots(doc: Mapping[str, Any], vehicles: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """(caption, base64 PNG) of the two figures; none without a validated log."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in summary_rows(doc) if r["status"] != "failed"]
    mon = _monitored(doc)
    if not rows or not mon:
        return []
    shown = [v["vehicle"] for v in vehicles if v["logs"]][:PLOT_VEHICLES]
    fig = Figure(figsize=(10, 4.2), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    x = np.arange(len(shown))
    bottom = np.zeros(len(shown))
    for m in mon:
        n = np.array([sum(int(r.get(f"{m}_episodes") or 0) for r in rows if _vehicle(r) == v)
                      for v in shown], dtype=float)
        ax.bar(x, n, bottom=bottom, label=m)
        bottom += n
    ax.set_xticks(x, [v if len(v) <= 18 else "…" + v[-17:] for v in shown], rotation=60,
                  ha="right", fontsize=7)
    ax.set_ylabel("accommodation episodes")
    ax.legend(fontsize=8)
    figs = [(f"Episodes per vehicle and sensor ({len(shown)} of {len(vehicles)} with most "
             "episodes)", _png(fig))]
    fig = Figure(figsize=(10, 3.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for j, m in enumerate(mon):
        y = [r[f"{m}_peak_slow_ratio"] for r in rows if r.get(f"{m}_peak_slow_ratio") is not None]
        ax.plot(j + np.linspace(-0.25, 0.25, len(y)) if len(y) > 1 else [j] * len(y), y, "o",
                ms=3, alpha=0.6)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(np.arange(len(mon)), mon)
    ax.set_ylabel("largest |R_slow| / T_slow per log")
    figs.append(("The largest slow residual of each log over its threshold, per sensor (above "
                 "the dashed line: accommodated)", _png(fig)))
    return figs


def _table(head: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}"
        return html.escape("" if v is None else str(v))

    return ("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>"
                      for r in rows) + "</table>")


def fleet_report_html(doc: Mapping[str, Any]) -> str:
    """The HTML page of a ``sfdia validate`` summary document (module docstring)."""
    vehicles = vehicle_table(doc)
    sensors = sensor_table(doc)
    failed = doc.get("failed", [])
    n_logs = sum(v["logs"] for v in vehicles)
    hours = sum(v["hours"] for v in vehicles)
    prov = doc.get("provenance", {})
    model = prov.get("model") or {}
    per_log = "" if any(r.get("vehicle") for r in doc.get("files", [])) else \
        " (each log its own row)"
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>sfdia fleet report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:2px 8px;font-size:13px}th{background:#eee}</style></head><body>",
        "<h1>Fleet report</h1>",
        f"<p>{n_logs} log(s) validated ({hours:.2f} h), {len(failed)} failed, "
        f"{len(vehicles)} vehicle(s){per_log}; "
        f"{sum(v['episodes'] for v in vehicles)} accommodation episode(s).</p>",
        "<h2>Vehicles</h2>",
        _table(["vehicle", "logs", "hours", "episodes", "logs accommodated", "logs latched",
                "DTCs (SPN/FMI)", "failed logs"],
               [[v["vehicle"], v["logs"], v["hours"], v["episodes"], v["accommodated_logs"],
                 v["latched_logs"], v["dtcs"], v["failed"]] for v in vehicles]),
        "<h2>The worst sensors</h2>",
        _table(["sensor", "episodes", "logs with one", "vehicles with one",
                "time accommodated", "largest |R_slow|/T_slow"],
               [[s["sensor"], s["episodes"], s["logs"], s["vehicles"],
                 f"{100 * s['accommodated_share']:.2f} %", s["peak_slow_ratio"]]
                for s in sensors]),
    ]
    figs = _plots(doc, vehicles)
    if figs:
        parts.append("<h2>Plots</h2>")
        parts += [f"<figure><img alt='{html.escape(c)}' src='data:image/png;base64,{b}'>"
                  f"<figcaption>{html.escape(c)}</figcaption></figure>" for c, b in figs]
    if failed:
        parts += ["<h2>Logs that failed</h2>",
                  _table(["file", "vehicle", "error"],
                         [[f["file"], f.get("vehicle"), f["error"]] for f in failed])]
    parts += ["<h2>Run</h2>",
              _table(["", ""], [["format", doc.get("format")],
                                ["sfdia", (prov.get("versions") or {}).get("sfdia")],
                                ["model", model],
                                ["execution", prov.get("execution")],
                                ["settings", prov.get("settings")]]),
              "</body></html>\n"]
    return "\n".join(parts)


#: Every ``--summary`` type of ``sfdia validate``: the summary files, and this page.
FLEET_SUMMARY_SUFFIXES = (*SUMMARY_SUFFIXES, ".html")


def write_fleet_summary(path: str | Path, doc: Mapping[str, Any]) -> Location:
    """``doc`` to ``path``: the HTML page for ``.html``, else the summary file of its type
    (:func:`sfdia.evaluation.apply.write_summary`); written atomically either way (a URL:
    written locally and uploaded once complete, :mod:`sfdia.io.remote`)."""
    p = location(path)
    if suffix(p).lower() == ".html":
        write_text_atomic(p, fleet_report_html(doc))
        return p
    return write_summary(p, doc)


__all__ = ["FLEET_SUMMARY_SUFFIXES", "PLOT_VEHICLES", "fleet_report_html", "sensor_table",
           "vehicle_table", "write_fleet_summary"]
