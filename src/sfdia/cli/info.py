"""``sfdia info``: what is in a data file, a configuration or a model directory.

* ``sfdia info`` lists the built-in sensor configurations;
* ``sfdia info FILE`` (CSV, Parquet, MF4/MDF) summarises a data file: channels with units, ranges
  and missing values, sample rate, duration, time gaps and the reader's notes (what it repaired);
  with ``--config`` it reads the file through that configuration and adds the real-data hygiene
  report (:mod:`sfdia.io.hygiene`): how much of the file is fit for training and why the rest is not;
* ``sfdia info CONFIG.toml`` shows a configuration; ``sfdia info MODEL_DIR`` the manifest of a model;
* ``sfdia info LOG`` (a CAN log: candump ``.log`` in either text format, ``.asc``, ``.blf``,
  ``.trc``, a bus-logging ``.mf4``) what is on the bus: duration, bus load at ``--bitrate``, the
  parameter groups per source address with names and rates, the source addresses, every J1939
  parameter of sfdia's database (or ``--dbc``) the log carries with its range and its share of
  valid / not-available / error values, and the errors found
  (:func:`sfdia.j1939.loginfo.summarise_frames`).

``--json`` prints the same as one JSON document.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click
import numpy as np

from sfdia.cli.common import storage_option, use_storage_options
from sfdia.errors import DataError, ModelError
from sfdia.io.suffixes import CAN_LOG_SUFFIXES, MDF4


def summarise_table(table: Any) -> dict[str, Any]:
    """Facts about a :class:`~sfdia.io.table.Table`: samples, rate, duration, gaps, channels."""
    from sfdia.io.resample import median_interval

    t = table.t
    n = t.size
    dt = median_interval(t)
    d = np.diff(t) if n > 1 else np.empty(0)
    gaps = np.flatnonzero(d > 1.5 * dt) if math.isfinite(dt) else np.empty(0, int)
    chans = []
    for name in table.channels:
        x = table.array([name])[:, 0]
        fin = np.isfinite(x)
        chans.append({
            "name": name,
            "unit": table.units.get(name, ""),
            "min": float(x[fin].min()) if fin.any() else None,
            "max": float(x[fin].max()) if fin.any() else None,
            "missing": int(n - fin.sum()),
            "constant": bool(fin.any() and np.all(x[fin] == x[fin][0])),
        })
    return {
        "samples": int(n),
        "start_s": float(t[0]) if n else None,
        "duration_s": float(t[-1] - t[0]) if n else 0.0,
        "rate_hz": (1.0 / dt) if math.isfinite(dt) and dt > 0 else None,
        "implicit_time": bool(table.meta.get("implicit_time", False)),
        "gaps": [{"after_s": float(t[i]), "length_s": float(d[i])} for i in gaps],
        "channels": chans,
        "notes": list(table.notes),
        "meta": {k: v for k, v in table.meta.items() if k not in ("clock_jumps",)},
    }


def _list_configs(as_json: bool) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    from sfdia.signals import builtin_configs, load_config

    rows = []
    for name in builtin_configs():
        cfg = load_config(name)
        rows.append({"name": name, "sensors": len(cfg), "monitored": cfg.monitored,
                     "trusted": len(cfg.trusted), "description": cfg.description})
    if as_json:
        click.echo(json.dumps({"configs": rows}, indent=2))
        return
    tab = RichTable(title="built-in sensor configurations", title_justify="left")
    for col in ("name", "sensors", "monitored", "trusted", "description"):
        tab.add_column(col)
    for r in rows:
        tab.add_row(r["name"], str(r["sensors"]), ", ".join(r["monitored"]), str(r["trusted"]),
                    r["description"])
    console = Console()
    console.print(tab)
    console.print("details: sfdia info NAME.toml, or sfdia info --config NAME FILE")


def _show_config(path_or_name: str, as_json: bool) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    from sfdia.signals import load_config

    cfg = load_config(path_or_name)
    if as_json:
        click.echo(json.dumps(cfg.to_dict(), indent=2))
        return
    tab = RichTable(title=f"{cfg.name}: {cfg.description}", title_justify="left")
    for col in ("sensor", "role", "unit", "range", "description"):
        tab.add_column(col)
    for s in cfg:
        tab.add_row(s.name, s.role, s.unit, f"[{s.lo:g}, {s.hi:g}]", s.description)
    Console().print(tab)


def _show_model(path: Path, as_json: bool, source: str | None = None) -> None:
    """The manifest of the model directory ``path`` laid out; ``source``: the URL ``path`` is
    the local copy of (shown and named in errors)."""
    manifest = path / "manifest.json"
    if not manifest.is_file():
        raise ModelError(f"{path}: a directory without manifest.json is not a model directory")
    try:
        doc = json.loads(manifest.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ModelError(f"{manifest}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ModelError(f"{manifest}: expected a JSON object (a model manifest), got "
                         f"{type(doc).__name__}")
    # the full load checks what the listing does not (arrays, shapes, thresholds): a model that
    # cannot be used is shown as it is, with the problem reported on stderr
    from sfdia.training import load_model

    problem: ModelError | None = None
    try:
        load_model(source or path)
    except ModelError as exc:
        problem = exc
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        from rich.console import Console

        console = Console()
        shown = _model_tables(doc, console, source or path)
        rest = {k: v for k, v in doc.items() if k not in shown}
        for key, val in rest.items():  # anything this view does not lay out, as it is
            text = json.dumps(val) if not isinstance(val, str) else val
            console.print(f"  {key}: {text if len(text) <= 100 else text[:97] + '...'}",
                          markup=False, highlight=False)
    if problem is not None:
        click.echo(f"sfdia: warning: this model cannot be used: {problem}", err=True)


def _model_tables(doc: dict[str, Any], console: Any, path: Path | str) -> set[str]:
    """A model manifest laid out for reading: what it monitors, its networks, thresholds (with
    schedules), the settings that differ from the defaults, training facts. Returns the keys
    shown; a key of an unexpected shape is left to the raw listing."""
    from sfdia.scheme.settings import SchemeSettings

    shown: set[str] = set()
    versions = doc.get("versions") if isinstance(doc.get("versions"), dict) else {}
    head = f"model {path}  ({doc.get('format', '?')}"
    if versions.get("sfdia"):
        head += f", written by sfdia {versions['sfdia']}"
    console.print(head + ")", markup=False, highlight=False)
    shown |= {"format", "versions"}
    cfg = (doc.get("config") or {}).get("config") if isinstance(doc.get("config"), dict) else None
    sensors = (doc.get("config") or {}).get("sensors") if isinstance(doc.get("config"), dict) \
        else None
    if isinstance(cfg, dict) and isinstance(sensors, dict):
        mon = [n for n, sp in sensors.items() if isinstance(sp, dict) and sp.get("role") == "monitored"]
        console.print(f"  configuration {cfg.get('name', '?')}: {len(sensors)} sensors, monitored "
                      f"{', '.join(mon)}; rate {doc.get('rate_hz', '?')} Hz", markup=False,
                      highlight=False)
        shown |= {"config", "rate_hz"}
    nets = doc.get("networks")
    if isinstance(nets, list) and all(isinstance(n, dict) for n in nets):
        tab = _networks_table(nets)
        console.print(tab)
        shown |= {"networks", "features", "feature_names", "scaling", "memory_bytes"}
    th = doc.get("thresholds")
    if isinstance(th, dict) and isinstance(th.get("T_slow"), dict):
        sched = th.get("T_slow_schedule") or {}
        tab = _thresholds_table(th, sensors, doc.get("validation_range") or {})
        console.print(tab)
        if sched:
            kinds = {"per regime of a trusted feature" if isinstance(e, dict) and "on" in e
                     else "per bin of act, the estimate's rate of change" for e in sched.values()}
            console.print(f"  schedules: T_slow {' or '.join(sorted(kinds))}; bins and edges "
                          "with --json (thresholds.T_slow_schedule)", markup=False,
                          highlight=False)
        shown |= {"thresholds", "validation_range"}
    elif doc.get("thresholds", 0) is None:
        console.print("  thresholds: none yet (run sfdia tune)", markup=False, highlight=False)
        shown.add("thresholds")
    st = doc.get("settings")
    if isinstance(st, dict):
        try:
            cur = SchemeSettings.from_dict(st).to_dict()
        except Exception:  # an odd manifest: show it raw below
            cur = None
        if cur is not None:
            base = SchemeSettings().to_dict()
            diff = {k: v for k, v in cur.items() if base.get(k) != v}
            console.print("  settings (differing from the defaults): " + (", ".join(
                f"{k} = {json.dumps(v)}" for k, v in diff.items()) or "none"), markup=False,
                highlight=False)
            shown.add("settings")
    tr = doc.get("training")
    if isinstance(tr, dict):
        keys = [k for k in ("train_samples", "train_usable", "val_samples", "val_usable",
                            "own_history") if k in tr]
        text = ", ".join(f"{k} {tr[k]}" for k in keys)
        wu = tr.get("warmups") or {}
        if isinstance(wu, dict) and any(wu.values()):
            text += "; warm-ups " + ", ".join(f"{k} {len(v)}" for k, v in wu.items())
        console.print(f"  training: {text or '(no summary)'}", markup=False, highlight=False)
        shown |= {"training", "t_trained_s"}
    return shown


def _networks_table(nets: list[dict[str, Any]]) -> Any:
    """The manifest's networks: bank, sensor, family, inputs, neurons and hyper-parameters."""
    from rich.table import Table as RichTable

    tab = RichTable(title="networks", title_justify="left")
    for col in ("bank", "sensor", "family", "inputs", "neurons", "E1", "E2", "λ", "ridge"):
        tab.add_column(col, justify="left" if col in ("bank", "sensor", "family") else "right",
                       no_wrap=col == "family", min_width=11 if col == "family" else None)
    for n in nets:
        hyper = n.get("hyper") or {}
        fam = str(n.get("family", "emran"))
        em = "emran" in fam  # E1, E2 belong to a sequentially fitted RBF part, λ to any
        tab.add_row(str(n.get("bank", "")), str(n.get("sensor", "")), fam,
                    str(len(n.get("inputs") or [])), str(n.get("neurons", "")),
                    _g(hyper.get("E1")) if em else "—", _g(hyper.get("E2")) if em else "—",
                    _g(hyper.get("lam")) if em or "rbf" in fam else "—", _g(n.get("ridge")))
    return tab


def _thresholds_table(th: dict[str, Any], sensors: dict[str, Any] | None,
                      vr: dict[str, Any]) -> Any:
    """The manifest's thresholds per sensor, with its schedule and validation range ``vr``."""
    from rich.table import Table as RichTable

    sched = th.get("T_slow_schedule") or {}
    tab = RichTable(title=f"thresholds ({th.get('method', '?')} calibration)",
                    title_justify="left")
    jumps = th.get("jump") or {}
    cols = ("sensor", "unit", "T_fast", "T_slow", "schedule") + (("jump test",) if jumps else ()) \
        + ("validation range",)
    for col in cols:
        tab.add_column(col, justify="left" if col in ("sensor", "unit") else "right")
    for name, ts in th["T_slow"].items():
        unit = ((sensors or {}).get(name) or {}).get("unit", "")
        sc = sched.get(name)
        vals = sc.get("T_slow", []) if isinstance(sc, dict) else []
        sc_text = (f"{len(vals)} bins, {_g(min(vals))}–{_g(max(vals))}" if vals else "—")
        if vals and "on" in sc:  # a regime schedule: T_slow below / at or above each edge
            edges = sc.get("edges", [])
            sc_text = f"on {sc['on']}: " + ", ".join(
                [f"{_g(vals[0])} < {_g(edges[0])}"] + [f"{_g(v)} ≥ {_g(e)}"
                                                       for e, v in zip(edges, vals[1:],
                                                                       strict=False)])
            if sc.get("dwell_s"):
                sc_text += f" (held {_g(sc['dwell_s'])} s)"

        rng = vr.get(name)
        jt = jumps.get(name)
        jump_text = ((f"{_g(jt.get('T_jump'))} ({jt.get('filter')}, {_g(jt.get('tau_s'))} s)"
                      if isinstance(jt, dict) else "—"),) if jumps else ()
        tab.add_row(name, unit, _g((th.get("T_fast") or {}).get(name)), _g(ts), sc_text,
                    *jump_text,
                    f"{_g(rng[0])} … {_g(rng[1])}" if isinstance(rng, list | tuple)
                    and len(rng) == 2 else "")
    return tab


def _g(v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return "" if v is None else str(v)
    return f"{v:.4g}"


def _fmt(v: float | None) -> str:
    return "" if v is None else f"{v:.6g}"




def _show_can_log(path: Path | str, frames: Any, bitrate: float, dbc: Path | None,
                  as_json: bool, all_groups: bool) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    from sfdia.j1939.codec import J1939Codec, default_codec
    from sfdia.j1939.loginfo import summarise_frames

    codec = default_codec() if dbc is None else J1939Codec(dbc)
    info = summarise_frames(frames, codec, bitrate)
    if as_json:
        click.echo(json.dumps(info, indent=2, default=str))
        return
    import sys

    # tables of a bus are wide: a terminal keeps its width, a pipe or a file gets 140 columns
    console = Console(width=None if sys.stdout.isatty() else 140)

    def pr(text: str) -> None:
        console.print(text, markup=False, highlight=False)

    console.print(f"[bold]{path}[/bold]  ({info['format']}, {info['frames']} frames"
                  + (f" in {info['lines']} lines" if info["lines"] != info["frames"] else "") + ")")
    when = f", starting {info['start']}" if info["start"] else " (relative timestamps)"
    pr(f"  {info['duration_s']:.3f} s{when}; channels: "
       + ", ".join(f"{k or '(unnamed)'} {v}" for k, v in info["channels"].items()))
    bl = info["bus_load"]
    if bl["mean_pct"] is not None:
        pr(f"  bus load at {info['bitrate'] / 1000:g} kbit/s: {bl['mean_pct']:.1f} % mean "
           f"({bl['mean_worst_stuffing_pct']:.1f} % with worst-case bit stuffing)"
           + (f", busiest second {bl['peak_1s_pct']:.1f} % at {bl['peak_1s_at_s']:g} s"
              if bl["peak_1s_pct"] is not None else ""))
    if info.get("longest_silence_s") is not None:
        pr(f"  longest silence: {info['longest_silence_s']:.3f} s at "
           f"{info['longest_silence_at_s']:.3f} s")
    tab = RichTable(title="source addresses", title_justify="left", show_edge=False)
    for col in ("SA", "preferred use (J1939)", "frames", "groups"):
        tab.add_column(col, justify="right" if col != "preferred use (J1939)" else "left")
    for a in info["source_addresses"]:
        tab.add_row(f"{a['sa']} (0x{a['sa']:02X})", a["name"], str(a["frames"]), str(a["pgns"]))
    console.print(tab)
    console.print(_groups_table(info["groups"]))
    rows = info["parameters"]
    shown = rows if all_groups else [r for r in rows if r["valid"]]
    console.print(_parameters_table(rows, shown))
    hidden = len(rows) - len(shown)
    if hidden:
        pr(f"  {hidden} parameter(s) carried but never valid (not available or error) not "
           "shown: --all to list them")
    e = info["errors"]
    pr("errors and notes:")
    items = _error_items(e)
    for x in items:
        pr(f"  - {x}")
    for note in e["notes"]:
        pr(f"  - {note}")
    pr("next: sfdia config --from-log LOG -o CONFIG.toml builds a sensor configuration of what "
       "this log carries")


def _show_data(path: Path, config_name: str | None, time_column: str | None,
               rate_hz: float | None, as_json: bool, shown: str | None = None) -> None:
    """A data file's channels, rate, gaps and notes (with a configuration: its hygiene);
    ``shown``: the URL ``path`` is the local copy of."""
    from rich.console import Console
    from rich.table import Table as RichTable

    from sfdia.io.formats import read_table
    from sfdia.io.hygiene import check
    from sfdia.signals import load_config

    cfg = load_config(config_name) if config_name else None
    table = read_table(path, config=cfg, time_column=time_column, rate_hz=rate_hz)
    if shown is not None:
        from sfdia.io.remote import rename_source

        rename_source(table.meta, table.notes, str(path), shown)
    info = summarise_table(table)
    info["file"] = shown or str(path)
    report = check(table, cfg) if cfg is not None else None
    if report is not None:
        info["hygiene"] = report.to_dict()
    if as_json:
        click.echo(json.dumps(info, indent=2, default=str))
        return
    console = Console()
    rate = info["rate_hz"]
    console.print(f"[bold]{shown or path}[/bold]  "
                  f"({table.meta.get('format', path.suffix.lstrip('.'))})")
    console.print(
        f"  {info['samples']} samples, {info['duration_s']:g} s"
        + (f", {rate:.4g} Hz" if rate else "")
        + (" (implicit time base)" if info["implicit_time"] else "")
        + f", {len(table.channels)} channels"
    )
    if info["gaps"]:
        longest = max(g["length_s"] for g in info["gaps"])
        console.print(f"  time gaps: {len(info['gaps'])} (longest {longest:g} s)")
    else:
        console.print("  time gaps: none")
    tab = RichTable(show_edge=False, pad_edge=False)
    for col in ("channel", "unit", "min", "max", "missing", ""):
        tab.add_column(col, justify="right" if col in ("min", "max", "missing") else "left")
    for c in info["channels"]:
        flag = "constant" if c["constant"] else ""
        if cfg is not None:
            spec = cfg[c["name"]]
            flag = (spec.role + (", constant" if c["constant"] else ""))
        tab.add_row(c["name"], c["unit"], _fmt(c["min"]), _fmt(c["max"]), str(c["missing"]), flag)
    console.print(tab)
    if table.notes:
        console.print("notes:")
        for n in table.notes:
            console.print(f"  - {n}", markup=False, highlight=False)
    if report is not None:
        console.print("hygiene:")
        console.print(report.summary(), markup=False, highlight=False)


@click.command("info")
@click.argument("target", required=False)
@click.option("--config", "config_name", metavar="NAME|FILE.toml",
              help="Read the data file through this sensor configuration and add the hygiene report.")
@click.option("--time-column", metavar="NAME", help="Name of the time column if not time_s/time/t.")
@click.option("--rate-hz", type=float, metavar="HZ",
              help="Sample rate of a file without a time column (default 1 Hz, reported).")
@click.option("--bitrate", type=float, default=250.0, show_default=True, metavar="KBIT/S",
              help="CAN logs: the bus bit rate in kbit/s the bus load is computed at (J1939: 250 "
                   "or 500).")
@click.option("--channel", default=None,
              help="CAN logs: only this bus channel (candump interface name, or the channel "
                   "number of .asc/.blf/.trc).")
@click.option("--dbc", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="CAN logs: a J1939 DBC to decode with instead of sfdia's own.")
@click.option("--all", "all_rows", is_flag=True,
              help="CAN logs: list also the parameters that are never valid.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
@storage_option
def command(target: str | None, config_name: str | None, time_column: str | None,
            rate_hz: float | None, bitrate: float, channel: str | None, dbc: Path | None,
            all_rows: bool, as_json: bool, storage_items: tuple[str, ...]) -> None:
    """Show built-in configurations, a data file, a CAN log, a configuration or a model directory.

    Without TARGET: the built-in sensor configurations. TARGET may be a data file (.csv, .parquet,
    .mf4, .mdf), a CAN log (.log candump, .asc, .blf, .trc, bus-logging .mf4: groups, source
    addresses, rates, bus load, J1939 parameters and their ranges, errors), a configuration
    (.toml or a built-in name) or a model directory. A model directory, a data file or a CAN
    log may be an fsspec URL (s3://bucket/models/m, gs://…, file://…; docs/fleet.md).
    """
    use_storage_options(storage_items)
    if target is None:
        if config_name:
            _show_config(config_name, as_json)
        else:
            _list_configs(as_json)
        return
    from sfdia.io import remote

    if remote.is_url(target):
        _show_url(target, config_name, time_column, rate_hz, bitrate, channel, dbc, all_rows,
                  as_json)
        return
    p = Path(target)
    if p.is_dir():
        _show_model(p, as_json)
    elif p.suffix.lower() == ".toml" or (not p.suffix and not p.exists()):
        _show_config(target, as_json)
    elif not p.exists():
        raise DataError(f"{p}: no such file")
    else:
        _show_file(p, config_name, time_column, rate_hz, bitrate, channel, dbc, all_rows,
                   as_json)


def _show_url(url: str, config_name: str | None, time_column: str | None,
              rate_hz: float | None, bitrate: float, channel: str | None, dbc: Path | None,
              all_rows: bool, as_json: bool) -> None:
    """``sfdia info URL``: a model directory (a prefix with a ``manifest.json``; fetched into
    the local cache as ``--model URL`` is), else a data file or CAN log (fetched to a
    temporary copy, deleted after); the URL named in what is shown and in every error."""
    from sfdia.io import remote

    if remote.isdir(url) or remote.exists(remote.join(url, "manifest.json")):
        from sfdia.training.bundle import local_model_dir

        _show_model(local_model_dir(url), as_json, source=url)
        return
    with remote.local_copy(url) as local:
        _show_file(local, config_name, time_column, rate_hz, bitrate, channel, dbc, all_rows,
                   as_json, shown=url)


def _show_file(p: Path, config_name: str | None, time_column: str | None,
               rate_hz: float | None, bitrate: float, channel: str | None, dbc: Path | None,
               all_rows: bool, as_json: bool, shown: str | None = None) -> None:
    """``sfdia info FILE``: a CAN log's bus summary, else a data file's (``shown``: the URL
    ``p`` is the local copy of)."""
    if not (math.isfinite(bitrate) and 0 < bitrate <= 10_000):
        raise DataError(f"--bitrate {bitrate}: expected a bit rate in kbit/s, e.g. 250")
    suf = p.suffix.lower()
    if suf in CAN_LOG_SUFFIXES or suf == MDF4:
        from sfdia.io.canlog import read_can_log

        if suf in CAN_LOG_SUFFIXES:
            frames = read_can_log(p, channel=channel)
        else:  # an MF4 is a bus log or a table of channels
            frames = read_can_log(p, "mf4", channel=channel)
            if len(frames) == 0:
                frames = None
        if frames is not None:
            _show_can_log(shown or p, frames, bitrate * 1000.0, dbc, as_json, all_rows)
            return
    _show_data(p, config_name, time_column, rate_hz, as_json, shown)


def _groups_table(groups: list[dict[str, Any]]) -> Any:
    """A log's parameter groups per sender: rate, largest gap (late: over 3 nominal periods),
    whether sfdia's database decodes it."""
    from rich.table import Table as RichTable

    tab = RichTable(title=f"parameter groups ({len({g['pgn'] for g in groups})} PGNs, "
                          f"{len(groups)} with their sender)", title_justify="left",
                    show_edge=False)
    for col in ("PGN", "acronym", "name", "SA", "frames", "Hz", "max gap s", "decoded"):
        tab.add_column(col, justify="left" if col in ("PGN", "acronym", "name", "decoded")
                       else "right", no_wrap=True,
                       overflow="ellipsis", max_width=40 if col == "name" else None)
    for g in groups:
        nom = g["nominal_period_s"]
        late = nom is not None and g["max_gap_s"] is not None and g["max_gap_s"] > 3 * nom
        tab.add_row(f"{g['pgn']} ({g['pgn_hex']})", g["acronym"], g["name"] or "(unknown)",
                    str(g["sa"]), str(g["frames"]),
                    "" if g["rate_hz"] is None else f"{g['rate_hz']:.3g}",
                    "" if g["max_gap_s"] is None else f"{g['max_gap_s']:.3g}" + (" late" if late
                                                                                else ""),
                    "yes" if g["decoded"] else "")
    return tab


def _parameters_table(rows: list[dict[str, Any]], shown: list[dict[str, Any]]) -> Any:
    """The J1939 parameters a log carries (``shown`` of all ``rows``): range and shares of
    valid, not available and error values."""
    from rich.table import Table as RichTable

    tab = RichTable(title=f"J1939 parameters ({len({r['spn'] for r in rows if r['valid']})} SPNs "
                          f"with valid values, {len({r['spn'] for r in rows})} carried)",
                    title_justify="left", show_edge=False)
    for col in ("SPN", "short", "name", "group", "SA", "unit", "min", "max", "valid%", "n/a%",
                "err%", "kind"):
        tab.add_column(col, justify="left" if col in ("short", "name", "group", "unit", "kind")
                       else "right", no_wrap=True, overflow="ellipsis",
                       max_width=32 if col == "name" else None,
                       min_width=8 if col in ("kind", "min", "max") else None)
    for r in shown:
        f = r["frames"]
        tab.add_row(str(r["spn"]), r["short_name"], r["name"], r["message"], str(r["sa"]),
                    r["unit"],
                    _fmt(r["min"]), _fmt(r["max"]), f"{100 * r['valid'] / f:.0f}",
                    f"{100 * r['not_available'] / f:.0f}",
                    f"{100 * (r['error'] + r['reserved'] + r['short_frame']) / f:.0f}", r["kind"])
    return tab


def _error_items(e: dict[str, Any]) -> list[str]:
    """The errors found in a log, one line each: malformed lines (with examples), frames out of
    order, standard frames, groups not decoded, frames skipped, a truncated file."""
    items = [f"{e['garbage']} malformed line(s)/record(s)" + (
        " (" + "; ".join(f"line {x['line']}: {x['text'][:60]!r}" if x["line"] > 0 else
                         repr(x["text"][:80]) for x in e["garbage_examples"]) + ")"
        if e["garbage_examples"] else ""),
        f"{e['out_of_order']} frame(s) out of time order (sorted)",
        f"{e['standard_frames']} standard (11-bit) frame(s), not J1939",
        f"{e['frames_not_decoded']} frame(s) of {e['groups_not_decoded']} group(s) sfdia's "
        "database does not decode (named above where known)"]
    items += [f"{v} {k} skipped" for k, v in e["skipped"].items()]
    if e["truncated"]:
        items.append(f"truncated at {e['truncated']}")
    return items
