"""``sfdia validate``: apply a trained model to recorded logs and write the validated signals.

Each LOG (CSV, Parquet, MDF4, or a CAN log: candump ``.log``, ``.asc``, ``.blf``, ``.trc``, bus
``.mf4``) is read as ``sfdia convert`` / ``sfdia evaluate`` read it, put on the model's rate and
run through a fresh scheme (:func:`sfdia.evaluation.apply.validate_table`). Per file one table is
written atomically — ``--out`` itself for one log, ``OUT/<stem>.validated.<ext>`` for several —
with the validated value V of every sensor, the raw reading, the estimates, residuals, decisions
and thresholds (the live status log's column names), and the provenance in its metadata. A table
per file is printed (episodes, accommodated share, latches, invalid samples, fault codes);
``--summary`` writes them all as JSON (``sfdia-validate/1``) or CSV (one row per episode).

Every LOG, ``--model``, ``--out``, ``--summary`` and ``--plots`` may be an fsspec URL
(``s3://bucket/logs/*.blf``, ``gs://…``, ``file://…``, ``simplecache::s3://…``; a quoted glob
expanded by fsspec): :mod:`sfdia.io.remote`, ``docs/fleet.md``. A local path is used exactly as
before, without fsspec.

Exit status: 0; 1 with ``--fail-on-accommodation`` when any sensor of any file was accommodated;
2 for a user mistake (one line naming it; nothing is written for the file concerned).
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Any

import click
from rich.table import Table as RichTable

from sfdia.cli.common import (
    check_output,
    commissioning_lines,
    console,
    err_console,
    expand_locations,
    fleet_progress,
    parse_address,
    quiet,
)
from sfdia.errors import ConfigError, DataError, ModelError, SfdiaError
from sfdia.io import remote
from sfdia.io.remote import Location, location
from sfdia.io.suffixes import FORMAT_SUFFIX, TABLE_FORMATS, WRITABLE_SUFFIXES
from sfdia.rates import DATA_RATE, check_rate

OUT_FORMATS = FORMAT_SUFFIX
_OUT_SUFFIXES = {s: TABLE_FORMATS[s] for s in WRITABLE_SUFFIXES}


def vehicle_of(log: Location) -> str:
    """The vehicle a log belongs to for ``--by-vehicle``: the name of its folder (a URL's: the
    last part of its prefix, ``s3://b/trucks/A/trip.blf`` -> ``A``)."""
    if remote.is_url(log):
        return remote.name(remote.parent(log)) or "."
    return Path(log).resolve().parent.name or "."


def output_paths(logs: list[Location], out: Location, fmt: str | None,
                 vehicles: list[str] | None = None) -> tuple[list[Location], bool]:
    """Where each log's validated table goes, and whether ``out`` is a directory (local paths
    or URLs alike).

    One log and ``out`` with a table suffix: ``out`` itself. Otherwise ``out`` is a directory and
    each log gives ``<stem>.validated.<ext>`` (``ext`` from ``fmt``, default Parquet), in
    ``<vehicle>/`` below it when ``vehicles`` are given."""
    suf = remote.suffix(out).lower()
    out_is_dir = remote.isdir(out)
    as_file = len(logs) == 1 and suf in _OUT_SUFFIXES and not out_is_dir
    if as_file:
        if fmt is not None and _OUT_SUFFIXES[suf] != fmt:
            raise ConfigError(f"--out {out} is a .{_OUT_SUFFIXES[suf]} file but --format is {fmt}")
        paths = [out]
    else:
        if len(logs) > 1 and suf in _OUT_SUFFIXES and not out_is_dir:
            raise ConfigError(f"--out {out}: {len(logs)} logs give one table each; --out must be "
                              "a directory")
        if not out_is_dir and remote.exists(out):
            raise ConfigError(f"--out {out}: exists and is not a directory")
        ext = OUT_FORMATS[fmt or "parquet"]
        paths = [remote.join(out, *([v] if vehicles else []), f"{remote.stem(p)}.validated{ext}")
                 for p, v in zip(logs, vehicles or logs, strict=True)]
    seen: dict[str, Location] = {}
    inputs = {remote.identity(p): p for p in logs}
    for log, dst in zip(logs, paths, strict=True):
        r = remote.identity(dst)
        if r in inputs:
            raise ConfigError(f"--out {dst} would overwrite the input {inputs[r]}")
        if r in seen:
            raise ConfigError(f"{seen[r]} and {log} would both be written to {dst}; validate them "
                              "into different --out directories")
        seen[r] = log
    return paths, not as_file


def expand_logs(args: tuple[str, ...]) -> list[Location]:
    """The LOG arguments as locations: a local path as given (the shell expanded its globs); a
    URL as given, or the files its glob pattern matches (quoted, so the shell left it alone),
    sorted. A pattern that matches nothing is one error naming it."""
    return expand_locations(args)


def _check_logs(logs: list[Location]) -> None:
    from sfdia.evaluation.apply import check_log_path

    for p in logs:
        check_log_path(p)


def _pct(x: float) -> str:
    return "0" if x == 0 else f"{100 * x:.3g}"


def _num(v: Any, fmt: str = "{:.2f}") -> str:
    return "—" if v is None else fmt.format(v)


def file_tables(s: dict[str, Any]) -> list[RichTable]:
    """The printed summary of one file: per sensor, then per episode."""
    title = (f"{s['file']} -> {s.get('output', '')}: {s['samples']} samples, "
             f"{s['duration_s']:g} s at {s['rate_hz']:g} Hz"
             + (f", {s['time_gaps']} time gap(s)" if s["time_gaps"] else ""))
    tab = RichTable(title=title, title_justify="left")
    for col in ("sensor", "role", "episodes", "accommodated %", "latched at s", "invalid samples",
                "peak |R_slow|/T"):
        tab.add_column(col, justify="left" if col in ("sensor", "role") else "right")
    for name, p in s["per_sensor"].items():
        if p["role"] == "monitored":
            tab.add_row(name, "monitored", str(p["episodes"]), _pct(p["accommodated_share"]),
                        _num(p["latched_s"], "{:g}"), str(p["invalid_samples"]),
                        _num(p["peak_slow_ratio"]))
        else:
            tab.add_row(name, "trusted", "", "", "", str(p["invalid_samples"]), "")
    out = [tab]
    if s["episodes"]:
        et = RichTable(title="accommodation episodes", title_justify="left")
        dtc = any("spn" in e for e in s["episodes"])
        cols = ["sensor", "start s", "end s", "duration s", "latched", "invalid samples"]
        cols += ["DTC SPN/FMI", "nature"] if dtc else []
        for col in cols:
            et.add_column(col, justify="left" if col in ("sensor", "latched", "nature")
                          else "right")
        for e in s["episodes"][:50]:
            row = [e["sensor"], f"{e['start_s']:g}", _num(e["end_s"], "{:g}") if e["end_s"]
                   is not None else "(end)", f"{e['duration_s']:g}",
                   "yes" if e["latched"] else "no", str(e["invalid_samples"])]
            if dtc:
                row += [f"{e['spn']}/{e['fmi']}" if "spn" in e else "",
                        e.get("fmi_nature", "")]
            et.add_row(*row)
        if len(s["episodes"]) > 50:
            et.caption = f"... {len(s['episodes']) - 50} more in the summary file"
        out.append(et)
    return out


@click.command("validate")
@click.argument("logs", nargs=-1, required=True, type=str)
@click.option("--model", "model_dir", required=True, type=str, metavar="DIR|URL",
              help="Model directory (from sfdia train / sfdia tune), or its URL (fetched once "
                   "per process into ~/.cache/sfdia, $SFDIA_CACHE_DIR).")
@click.option("--out", "-o", "out", required=True, type=str, metavar="PATH|URL",
              help="Output table for one log (.parquet, .csv, .mf4), or a directory: "
                   "OUT/<stem>.validated.<ext> per log. A URL too: each table is written "
                   "locally and uploaded whole.")
@click.option("--format", "fmt", type=click.Choice(sorted(OUT_FORMATS)), default=None,
              help="Format of the tables in an --out directory (default parquet).")
@click.option("--summary", "summary_paths", type=str, multiple=True, metavar="FILE|URL", help="Summary over all files: .json (sfdia-validate/1), .csv (one "
                                  "row per episode), .parquet (one row per log) or .html (the "
                                  "fleet report: vehicles, the worst sensors, plots); may be "
                                  "given several times.")
@click.option("--plots", "plots_dir", type=str, default=None, metavar="DIR|URL", help="Directory for the per-sensor plots (per log in DIR/<stem>/ "
                                 "when several logs are given).")
@click.option("--rate-hz", type=float, default=None, metavar="HZ",
              help="The scheme's rate (default: the model's); table logs are resampled to it "
                   "(a faster log decimated with an anti-alias cell mean, a slower one "
                   "interpolated linearly), CAN logs held at it (docs/validate.md).")
@click.option("--hygiene", is_flag=True,
              help="Add the real-data hygiene findings of each log to the summary (reported "
                   "only; the decisions do not change).")
@click.option("--fail-on-accommodation", is_flag=True,
              help="Exit with status 1 if any sensor of any log was accommodated.")
@click.option("--config", "config_name", default=None, metavar="NAME|FILE.toml",
              help="Sensor configuration to read the logs with (units, J1939 SPNs); default: "
                   "the model's own. It must have the model's sensors.")
@click.option("--channel", default=None,
              help="CAN logs: keep only this bus channel (candump interface name, or the "
                   "channel number of .asc/.blf/.trc).")
@click.option("--source-address", "source_address", default=None, metavar="SA",
              help="CAN logs: the sensors' parameter groups of this sender only (e.g. 0, the "
                   "engine); without it a group from several senders is refused.")
@click.option("--commission-s", type=float, default=0.0, show_default=True,
              help="Commissioning at the start of every log: for this many seconds after the "
                   "warm-up the engine is taken as healthy, then each estimate is re-calibrated "
                   "to it (docs/scheme.md). A failure present from a log's start is calibrated "
                   "in: for engines the model never saw, not for screening known ones.")
@click.option("--keep-going", is_flag=True,
              help="A log that cannot be read or validated is reported (in the summary under "
                   "'failed') and the others are validated; the exit status is then 2.")
@click.option("--workers", type=int, default=None, metavar="N",
              help="Validate on a local Dask cluster of N worker processes (N > 1; docs/fleet.md)."
                   " Implies --keep-going.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Validate on a running Dask cluster, e.g. tcp://HOST:8786 (default: "
                   "$DASK_SCHEDULER_ADDRESS when set and --workers is not given). Implies "
                   "--keep-going.")
@click.option("--by-vehicle", is_flag=True,
              help="The logs of one folder are one vehicle's trips: validated in file-name order "
                   "by one scheme, restarted between them as a new trip of the same engine (what "
                   "online learning taught it carries over); outputs in OUT/<folder>/.")
@click.option("--resume", is_flag=True,
              help="Keep each output that exists and was made from the same input content with "
                   "the same model and options (its summary is read back); validate the others.")
@click.option("--storage-option", "storage_items", multiple=True, metavar="KEY=VALUE",
              help="An fsspec storage option for the URLs (e.g. anon=true, endpoint_url=http://"
                   "minio:9000, client_kwargs.region_name=eu-west-1; a JSON value or text); may "
                   "be given several times. Sent to the workers with the tasks: give credentials "
                   "through the environment or fsspec's configuration instead (docs/fleet.md).")
@click.option("--quiet", "-q", "be_quiet", is_flag=True, help="Print only errors.")
def command(logs: tuple[str, ...], model_dir: str, out: str, fmt: str | None,
            summary_paths: tuple[str, ...], plots_dir: str | None, rate_hz: float | None,
            hygiene: bool, fail_on_accommodation: bool, config_name: str | None,
            channel: str | None, source_address: str | None, commission_s: float,
            keep_going: bool, workers: int | None, scheduler: str | None, by_vehicle: bool,
            resume: bool, storage_items: tuple[str, ...], be_quiet: bool) -> None:
    """Apply MODEL to recorded LOGs: validated signals, accommodation episodes, fault codes.

    LOGs: .csv, .parquet, .mf4, .mdf tables or CAN logs (.log candump, .asc, .blf, .trc, bus
    .mf4), local paths or fsspec URLs (s3://bucket/logs/*.blf quoted: the glob is expanded by
    fsspec; gs://, az://, file://, simplecache::s3://; s3fs / gcsfs / adlfs from
    pip install "sfdia[cloud]"). A remote log is fetched to a local temporary file, read and
    deleted; outputs at a URL are written locally and uploaded whole (docs/fleet.md). Exit status 0; 1 with --fail-on-accommodation when a sensor was accommodated; 2 for
    bad input (one line naming it). Hand-backs (a sensor in an episode or latched passed on
    unreplaced because the inputs left the training domain) are printed per log, counted in
    the last line and written to the summary (hand_backs) and the table (<M>_handed_back).

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each checked
    and turned into the library's arguments here.
    """
    from sfdia.evaluation.apply import build_summary, model_identity
    from sfdia.evaluation.fleet_report import write_fleet_summary
    from sfdia.evaluation.fleet_validate import ValidateSpec, remember_model, warmup
    from sfdia.fleet import executor, resolve_scheduler
    from sfdia.training import load_model

    opts = remote.parse_storage_options(storage_items)
    remote.set_storage_options(opts)
    log_list = expand_logs(logs)
    model_dir = location(model_dir)
    out = location(out)
    summary_paths = tuple(location(p) for p in summary_paths)
    plots_dir = None if plots_dir is None else location(plots_dir)
    # every argument is checked before anything is read or written
    if rate_hz is not None:
        check_rate(rate_hz, limit=DATA_RATE)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: expected a number of worker processes >= 1")
    resolve_scheduler(scheduler, workers)
    vehicles = [vehicle_of(p) for p in log_list] if by_vehicle else None
    outs, out_is_dir = _checked_outputs(log_list, out, fmt, summary_paths, plots_dir, vehicles)
    sa = parse_address(source_address)
    model = load_model(model_dir)
    settings = model.settings.with_(commission_s=commission_s) if commission_s else None
    cfg = _config_for(model, model_dir, config_name, log_list)
    info = model_identity(model_dir)
    rate = float(rate_hz or model.rate_hz)
    show = not (be_quiet or quiet())
    spec = ValidateSpec(str(model_dir), info, cfg, rate, settings, channel, sa, hygiene, resume,
                        carry=by_vehicle, storage_options=tuple(opts.items()))
    remember_model(spec, model)

    with executor(workers=workers, scheduler=scheduler,
                  warmup=functools.partial(warmup, spec)) as ex:
        fleet = ex.kind != "in-process"
        tasks = _tasks(log_list, outs, vehicles, plots_dir, ex.workers if fleet else None)
        results = _run_tasks(ex, spec, tasks, log_list, keep=keep_going or fleet, show=show)
        execution = {"kind": ex.kind, "workers": ex.workers, "by_vehicle": by_vehicle}

    summaries = [results[k]["summary"] for k in sorted(results)
                 if results[k]["status"] != "failed"]
    failed = [{"file": str(log_list[k]), "error": results[k]["error"]}
              | ({"vehicle": vehicles[k]} if vehicles else {})
              for k in sorted(results) if results[k]["status"] == "failed"]
    resumed = [str(log_list[k]) for k in sorted(results) if results[k]["status"] == "resumed"]
    extra: dict[str, Any] = {"outputs": "directory" if out_is_dir else "file"}
    if fleet or by_vehicle:
        extra["execution"] = execution
    if resume:
        extra["resumed"] = resumed
    doc = build_summary(summaries, model_info=info, settings=settings or model.settings,
                        rate_hz=rate, extra=extra, failed=failed)
    for summary_path in summary_paths:
        write_fleet_summary(summary_path, doc)
    if show:
        n_acc = sum(1 for s in summaries if s["accommodated"])
        console.print(f"{len(summaries)} log(s) validated"
                      + (f" ({len(resumed)} kept from a previous run)" if resume else "")
                      + f", {doc['episodes']} accommodation "
                      f"episode(s), {n_acc} log(s) with an accommodated sensor"
                      + (f", {doc['hand_backs']} hand-back(s) outside the training domain"
                         if doc.get("hand_backs") else "")
                      + (f"; summary written to {', '.join(map(str, summary_paths))}"
                         if summary_paths else ""))
    if failed:
        if show:
            console.print(f"{len(failed)} log(s) could not be validated: "
                          + ", ".join(remote.name(f["file"]) for f in failed))
        raise click.exceptions.Exit(2)
    if fail_on_accommodation and doc["accommodated"]:
        raise click.exceptions.Exit(1)  # screening scripts rely on this status


def _checked_outputs(log_list: list[Location], out: Location, fmt: str | None,
                     summary_paths: tuple[Location, ...], plots_dir: Location | None,
                     vehicles: list[str] | None) -> tuple[list[Location], bool]:
    """The output table of each log (and whether ``out`` is a folder), every output checked:
    a summary of a supported type, writable, overwriting no log and no other output."""
    from sfdia.evaluation.fleet_report import FLEET_SUMMARY_SUFFIXES

    for summary_path in summary_paths:
        suf = remote.suffix(summary_path)
        if suf.lower() not in FLEET_SUMMARY_SUFFIXES:
            raise ConfigError(f"--summary {summary_path}: unsupported file type "
                              f"{suf or '(none)'!r}; allowed: "
                              f"{', '.join(FLEET_SUMMARY_SUFFIXES)}")
    _check_logs(log_list)
    try:
        outs, out_is_dir = output_paths(log_list, out, fmt, vehicles)
    except DataError as exc:  # a URL --out that cannot be looked up (remote's own error)
        raise ConfigError(f"--out {exc.detail}") from None
    check_output(out, "--out", directory=out_is_dir)
    for summary_path in summary_paths:
        check_output(summary_path, "--summary")
        r = remote.identity(summary_path)
        clash = [p for p in [*log_list, *outs, *summary_paths] if remote.identity(p) == r
                 and p is not summary_path]
        if clash:
            raise ConfigError(f"--summary {summary_path} would overwrite {clash[0]}")
    if plots_dir is not None:
        check_output(plots_dir, "--plots", directory=True)
    return outs, out_is_dir


def _config_for(model, model_dir: Location, config_name: str | None,
                log_list: list[Location]):
    """The configuration of the fault codes: ``--config``'s, which must have the model's
    sensors, or the model's; CAN logs need one with SPNs. The model must have thresholds."""
    from sfdia.evaluation.apply import CAN_SUFFIXES

    if model.thresholds is None:
        raise ModelError(f"{model_dir}: the model has no thresholds yet: run `sfdia tune` on it "
                         "first")
    cfg = model.config
    if config_name is not None:
        from sfdia.signals import load_config

        cfg = load_config(config_name)
        if cfg.names != model.config.names:
            raise ConfigError(f"--config {config_name}: sensors {', '.join(cfg.names)}; the model "
                              f"was trained on {', '.join(model.config.names)}")
    can_logs = [p for p in log_list if remote.suffix(p).lower() in CAN_SUFFIXES]
    if can_logs and not any(x.spn is not None for x in cfg.sensors):
        raise ConfigError(f"{can_logs[0]}: a CAN log, but configuration {cfg.name!r} has no J1939 "
                          "SPNs to decode it with; give one that has (--config FILE.toml)")
    return cfg


def _tasks(log_list: list[Location], outs: list[Location], vehicles: list[str] | None,
           plots_dir: Location | None, workers: int | None = None) -> list[tuple]:
    """The logs as tasks: one per log (on a cluster of ``workers``, a few consecutive logs per
    task: :func:`~sfdia.evaluation.fleet_validate.batched`), or with ``vehicles`` one per
    vehicle, its logs in file-name order; each log with its output and plots folder."""
    from sfdia.evaluation.fleet_validate import LogJob, batched

    def plots_of(k: int) -> Location | None:
        if plots_dir is None:
            return None
        if vehicles:
            return remote.join(plots_dir, vehicles[k], remote.stem(log_list[k]))
        return remote.join(plots_dir, remote.stem(log_list[k])) if len(log_list) > 1 \
            else plots_dir

    jobs = [LogJob(k, log, dst, plots_of(k), vehicles[k] if vehicles else None)
            for k, (log, dst) in enumerate(zip(log_list, outs, strict=True))]
    if not vehicles:
        return batched(jobs, workers) if workers else [(j,) for j in jobs]
    groups: dict[str, list[LogJob]] = {}
    for j in jobs:
        groups.setdefault(j.vehicle or "", []).append(j)
    return [tuple(sorted(g, key=lambda j: (remote.name(j.log), j.index)))
            for g in groups.values()]


def _run_tasks(ex, spec, tasks: list[tuple], log_list: list[Location], *, keep: bool,
               show: bool) -> dict[int, dict[str, Any]]:
    """Every task on the executor ``ex``, each log's result by its index as they come in (a
    failed one stops the run unless ``keep``), with a progress bar on a cluster, a spinner
    here, and each log's lines printed."""
    from sfdia.evaluation.fleet_validate import validate_logs

    results: dict[int, dict[str, Any]] = {}
    fleet = ex.kind != "in-process"
    n_failed = 0
    if fleet and show:
        err_console.print(f"validating {len(log_list)} log(s) in {len(tasks)} task(s) on "
                          f"{ex.workers} worker(s) ({ex.kind}, {ex.address})",
                          markup=False, highlight=False)
    bar = (fleet_progress("validate", len(log_list)) if fleet and show
           else contextlib.nullcontext(lambda done, failed: None))
    spinner = (err_console.status(f"validating {len(log_list)} log(s) ...")
               if show and not fleet else contextlib.nullcontext())
    with bar as update, spinner:
        for outc in ex.map_unordered(functools.partial(validate_logs, spec), tasks):
            if outc.ok:
                rs = outc.value
            else:  # the whole task: a bug in it, or lost on the cluster
                if not keep and outc.exception is not None:
                    raise outc.exception
                what = ("internal error: " if outc.kind == "crash" else "") + str(outc.error)
                rs = [{"index": j.index, "status": "failed", "error": what}
                      for j in outc.item]
            for r in sorted(rs, key=lambda r: r["index"]):
                results[r["index"]] = r
                log = log_list[r["index"]]
                if r["status"] == "failed":
                    if not keep:
                        raise r.get("exception") or SfdiaError(r["error"])
                    n_failed += 1
                    err_console.print(f"sfdia: {log}: skipped: {r['error']}", markup=False,
                                      highlight=False, soft_wrap=True)
                elif show:
                    _print_file(r["summary"], spec.hygiene, resumed=r["status"] == "resumed")
            update(len(results), n_failed)
    return results


def _print_file(s: dict[str, Any], hygiene: bool, resumed: bool = False) -> None:
    """The printed summary of one validated log."""
    for tab in file_tables(s):
        if resumed:
            tab.title = f"{tab.title} (kept from a previous run)"
        console.print(tab)
    for n in s["notes"]:
        console.print(f"  note: {n}", markup=False, highlight=False)
    hb = s.get("hand_backs") or {}
    if hb.get("count"):
        from sfdia.scheme.trace import HandBack, hand_back_lines

        items = [HandBack(h["sensor"], h["t_start_s"], h["t_end_s"], h["samples"], h["latched"],
                          h["max_deviation"]) for h in hb["list"]]
        for line in hand_back_lines(items):
            console.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
    elec = (s.get("electrical") or {}).get("sfdia")
    if elec is not None:
        from sfdia.electrical import range_lines

        for line in range_lines(elec):
            console.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
    com = s.get("commissioning")
    if com:
        for line in commissioning_lines(com):
            console.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
    if hygiene:
        console.print(f"  hygiene: {s['hygiene']['notes'][0].removeprefix('hygiene: ')}",
                      markup=False, highlight=False)


class _status:
    """A rich status spinner on stderr, or nothing (quiet)."""

    def __init__(self, console_: Any, text: str) -> None:
        self._cm = console_.status(text) if console_ is not None else None

    def __enter__(self) -> None:
        if self._cm is not None:
            self._cm.__enter__()

    def __exit__(self, *exc: object) -> None:
        if self._cm is not None:
            self._cm.__exit__(*exc)
