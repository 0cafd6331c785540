"""What a live run shows: the terminal view (rich ``Live``) and the summary printed at exit.

:func:`live_view` renders a :class:`~sfdia.realtime.run.Runner` at one instant: per sensor the value
on the bus (S), the validated value (V), for monitored sensors the filtered residuals as fractions
of their thresholds (|R_fast|/T_fast, |R_slow|/T_slow: above 1 is over), the state (ok,
accommodated, latched, handed back (suspect but passed on: inputs outside the training domain),
held, or why the bus value is missing) and the active DTC (SPN/FMI); then
the run's figures: sample latency p50/p99/max against the deadline, overruns, frames in/out,
decode errors, drops and, in gateway mode, the forwarding latency and fail-open counts.
:func:`summary_lines` gives the same figures as plain lines for the exit summary and logs.
"""

from __future__ import annotations

import math
from typing import Any

from rich.console import Group
from rich.table import Table as RichTable
from rich.text import Text

from sfdia.j1939.codec import Reason


def _num(v: float, nd: int = 1) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def _ms(d: dict[str, Any] | None) -> str:
    if not d or not d.get("count"):
        return "—"
    return (f"p50 {_num(d['p50_ms'], 3)}  p99 {_num(d['p99_ms'], 3)}  max {_num(d['max_ms'], 3)} ms"
            + (f"  (deadline {d['deadline_ms']:g} ms, {d['overruns']} over)"
               if d.get("deadline_ms") is not None else ""))


def sensor_rows(runner) -> list[dict[str, Any]]:
    """One dict per sensor of the latest step (empty before the first step)."""
    core = runner.core
    snap = core.snapshot
    if snap is None:
        return []
    th = core.scheme.thresholds
    rows = []
    dtc = {spn: f for spn, f in snap.dtcs}
    for c, spec in enumerate(core.config.sensors):
        r = Reason(int(snap.sample.reasons[c]))
        row: dict[str, Any] = {"sensor": spec.name, "unit": spec.unit,
                               "bus": float(snap.sample.values[c]), "validated": float(snap.V[c]),
                               "fast": math.nan, "slow": math.nan, "state": "ok", "dtc": ""}
        if spec.monitored:
            i = core.monitored.index(spec.name)
            row["fast"] = abs(float(snap.status.R_fast[i])) / float(th.T_fast[i])
            row["slow"] = abs(float(snap.status.R_slow[i])) / float(th.T_slow[i])
            hb = snap.status.handed_back
            if hb is not None and hb[i]:
                # suspect, but passed on as read: the inputs are outside the training domain
                row["state"] = ("latched, handed back" if snap.status.latched[i]
                                else "handed back")
            elif snap.status.latched[i]:
                row["state"] = "latched"
            elif snap.status.AE[i]:
                row["state"] = "accommodated"
        if r != Reason.OK:
            row["state"] = r.text + ("" if spec.monitored else ", held")
        if spec.spn in dtc:
            row["dtc"] = f"{spec.spn}/{dtc[spec.spn]}"
            why = snap.fmi_detail.get(spec.name)
            if why:
                row["dtc"] += f" {why}"
        rows.append(row)
    return rows


_STYLE = {"ok": "green", "accommodated": "yellow", "latched": "bold red",
          "handed back": "bold magenta", "latched, handed back": "bold magenta"}


def live_view(runner) -> Group:
    """A rich renderable of the run right now."""
    s = runner.summary()
    core = runner.core
    head = Text.assemble(
        ("sfdia run ", "bold"), (f"{s.mode}  ", "cyan"),
        f"bus {s.bus_s:.1f} s  wall {s.wall_s:.1f} s  samples {s.steps}"
        f" at {core.scheme.rate_hz:g} Hz  ",
        ("SCHEME FAILED: " + s.scheme_error, "bold red") if s.scheme_error else ("", ""),
    )
    t = RichTable(expand=False, header_style="bold")
    for col, just in (("sensor", "left"), ("unit", "left"), ("bus S", "right"),
                      ("validated V", "right"), ("|R_fast|/T", "right"), ("|R_slow|/T", "right"),
                      ("state", "left"), ("DTC SPN/FMI", "left")):
        t.add_column(col, justify=just)  # type: ignore[arg-type]
    for r in sensor_rows(runner):
        style = _STYLE.get(r["state"], "red")
        t.add_row(r["sensor"], r["unit"], _num(r["bus"], 2), _num(r["validated"], 2),
                  _num(r["fast"], 2), _num(r["slow"], 2), Text(r["state"], style=style),
                  Text(r["dtc"], style="bold red" if r["dtc"] else ""))
    lines = [Text(x) for x in summary_lines(s, short=True)]
    if not t.row_count:
        lines.insert(0, Text("waiting for every sensor on the bus ...", style="yellow"))
    return Group(head, t, *lines)


def summary_lines(s, short: bool = False) -> list[str]:
    """The figures of a :class:`~sfdia.realtime.run.RunSummary` as text lines."""
    c = s.counters
    out = [
        f"sample latency {_ms(s.sample_latency)}",
        f"scheme step {_ms(s.compute)}",
    ]
    if s.forward_latency is not None:
        out.append(f"forward latency {_ms(s.forward_latency)}")
        out.append(f"  frames carrying validated values {_ms(s.forward_validated)}")
    out.append(
        f"frames in {c['frames_in']}  out {c['frames_out']}"
        + (f"  back {c['frames_back']}" if "frames_back" in c else "")
        + f"  decode errors {c['decode_errors']}  non-J1939 {c['non_j1939_frames']}"
        f"  dropped {c['dropped']}  DM1 sent {c['dm1_messages']}"
        + (f"  skipped samples {s.skipped}" if s.skipped else "")
        + (f"  receive errors {c['receive_errors']}" if c.get("receive_errors") else "")
        + (f"  own echoes dropped {c['own_echoes_dropped']}" if c.get("own_echoes_dropped")
           else "")
    )
    if "rewritten" in c:
        out.append(f"rewritten {c['rewritten']}  passed unchanged (fail-open) "
                   f"{c['passthrough_failopen']}  rewrite errors {c['rewrite_errors']}")
    if c.get("hand_back_samples"):
        out.append(f"handed back outside the training domain: {c['hand_back_samples']} "
                   "sample(s) with a suspect sensor passed on unreplaced (status log: "
                   "<M>_handed_back)")
    for t, who, what in getattr(s, "service_events", None) or []:
        out.append(f"service request from {who:#04x} at {t - (s.t0 or 0.0):.1f} s: {what}")
    adr = getattr(s, "address", None)
    if adr is not None:
        where = f" {adr['address']:#04x}" if adr.get("address") is not None else ""
        out.append(f"J1939 address{where}: {adr['state']} (NAME {adr['name']})"
                   + (f"; claimed by others: {', '.join(adr['others'])}"
                      if adr.get("others") else ""))
    act = ", ".join(f"{a}/{b}" for a, b in s.dtcs_active) or "none"
    ever = ", ".join(f"{a}/{b}" for a, b in s.dtcs_ever) or "none"
    out.append(f"DTCs active {act}; during the run {ever}")
    if not short:
        for t, on, spn, fmi, why in s.dtc_events[:50]:
            rel = t - s.t0 if s.t0 is not None else t
            out.append(f"  DTC {on:>3} SPN {spn} FMI {fmi} at {rel:.2f} s: {why}")
        if s.decode_breakdown:
            out.append("missing values on the bus: " + ", ".join(
                f"{k} {v}" for k, v in sorted(s.decode_breakdown.items())))
    for p in s.problems:
        out.append(f"problem: {p}")
    if not short and s.status_log:
        out.append(f"status log {s.status_log}: {s.status_rows} samples")
    return out
