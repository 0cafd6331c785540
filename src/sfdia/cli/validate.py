"""``sfdia validate``: apply a trained model to recorded logs and write the validated signals.

Each LOG (CSV, Parquet, MDF4, or a CAN log: candump ``.log``, ``.asc``, ``.blf``, ``.trc``, bus
``.mf4``) is read as ``sfdia convert`` / ``sfdia evaluate`` read it, put on the model's rate and
run through a fresh scheme (:func:`sfdia.evaluation.apply.validate_table`). Per file one table is
written atomically — ``--out`` itself for one log, ``OUT/<stem>.validated.<ext>`` for several —
with the validated value V of every sensor, the raw reading, the estimates, residuals, decisions
and thresholds (the live status log's column names), and the provenance in its metadata. A table
per file is printed (episodes, accommodated share, latches, invalid samples, fault codes);
``--summary`` writes them all as JSON (``sfdia-validate/1``) or CSV (one row per episode).

Exit status: 0; 1 with ``--fail-on-accommodation`` when any sensor of any file was accommodated;
2 for a user mistake (one line naming it; nothing is written for the file concerned).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click
from rich.table import Table as RichTable

from sfdia.cli.common import (
    check_output,
    commissioning_lines,
    console,
    err_console,
    parse_address,
    quiet,
)
from sfdia.errors import ConfigError, ModelError, SfdiaError

OUT_FORMATS = {"parquet": ".parquet", "csv": ".csv", "mf4": ".mf4"}
_OUT_SUFFIXES = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv", ".mf4": "mf4"}


def output_paths(logs: list[Path], out: Path, fmt: str | None) -> tuple[list[Path], bool]:
    """Where each log's validated table goes, and whether ``out`` is a directory.

    One log and ``out`` with a table suffix: ``out`` itself. Otherwise ``out`` is a directory and
    each log gives ``<stem>.validated.<ext>`` (``ext`` from ``fmt``, default Parquet)."""
    suf = out.suffix.lower()
    as_file = len(logs) == 1 and suf in _OUT_SUFFIXES and not out.is_dir()
    if as_file:
        if fmt is not None and _OUT_SUFFIXES[suf] != fmt:
            raise ConfigError(f"--out {out} is a .{_OUT_SUFFIXES[suf]} file but --format is {fmt}")
        paths = [out]
    else:
        if len(logs) > 1 and suf in _OUT_SUFFIXES and not out.is_dir():
            raise ConfigError(f"--out {out}: {len(logs)} logs give one table each; --out must be "
                              "a directory")
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a directory")
        ext = OUT_FORMATS[fmt or "parquet"]
        paths = [out / f"{p.stem}.validated{ext}" for p in logs]
    seen: dict[Path, Path] = {}
    inputs = {p.resolve(): p for p in logs}
    for log, dst in zip(logs, paths, strict=True):
        r = dst.resolve()
        if r in inputs:
            raise ConfigError(f"--out {dst} would overwrite the input {inputs[r]}")
        if r in seen:
            raise ConfigError(f"{seen[r]} and {log} would both be written to {dst}; validate them "
                              "into different --out directories")
        seen[r] = log
    return paths, not as_file


def _check_logs(logs: list[Path]) -> None:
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
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--model", "model_dir", required=True, type=click.Path(path_type=Path),
              help="Model directory (from sfdia train / sfdia tune).")
@click.option("--out", "-o", "out", required=True, type=click.Path(path_type=Path),
              help="Output table for one log (.parquet, .csv, .mf4), or a directory: "
                   "OUT/<stem>.validated.<ext> per log.")
@click.option("--format", "fmt", type=click.Choice(sorted(OUT_FORMATS)), default=None,
              help="Format of the tables in an --out directory (default parquet).")
@click.option("--summary", "summary_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Summary over all files: .json (sfdia-validate/1) or .csv "
                                 "(one row per episode).")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Directory for the per-sensor plots (per log in DIR/<stem>/ "
                                 "when several logs are given).")
@click.option("--rate-hz", type=float, default=None, metavar="HZ",
              help="The scheme's rate (default: the model's); logs are resampled to it.")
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
@click.option("--quiet", "-q", "be_quiet", is_flag=True, help="Print only errors.")
def command(logs: tuple[Path, ...], model_dir: Path, out: Path, fmt: str | None,
            summary_path: Path | None, plots_dir: Path | None, rate_hz: float | None,
            hygiene: bool, fail_on_accommodation: bool, config_name: str | None,
            channel: str | None, source_address: str | None, commission_s: float,
            keep_going: bool,
            be_quiet: bool) -> None:
    """Apply MODEL to recorded LOGs: validated signals, accommodation episodes, fault codes.

    LOGs: .csv, .parquet, .mf4, .mdf tables or CAN logs (.log candump, .asc, .blf, .trc, bus
    .mf4). Exit status 0; 1 with --fail-on-accommodation when a sensor was accommodated; 2 for
    bad input (one line naming it).
    """
    from sfdia.evaluation.apply import (
        FileJob,
        build_summary,
        model_identity,
        validate_file,
        write_summary,
    )
    from sfdia.training import load_model

    log_list = list(logs)
    # every argument is checked before anything is read or written
    if rate_hz is not None and not (math.isfinite(rate_hz) and 0 < rate_hz <= 10000):
        raise ConfigError(f"--rate-hz {rate_hz}: expected a rate in Hz in (0, 10000]")
    if summary_path is not None and summary_path.suffix.lower() not in (".json", ".csv"):
        raise ConfigError(f"--summary {summary_path}: unsupported file type "
                          f"{summary_path.suffix or '(none)'!r}; allowed: .json, .csv")
    _check_logs(log_list)
    outs, out_is_dir = output_paths(log_list, out, fmt)
    check_output(out, "--out", directory=out_is_dir)
    if summary_path is not None:
        check_output(summary_path, "--summary")
        r = summary_path.resolve()
        clash = [p for p in [*log_list, *outs] if p.resolve() == r]
        if clash:
            raise ConfigError(f"--summary {summary_path} would overwrite {clash[0]}")
    if plots_dir is not None:
        check_output(plots_dir, "--plots", directory=True)
    sa = parse_address(source_address)
    model = load_model(model_dir)
    settings = model.settings.with_(commission_s=commission_s) if commission_s else None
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
    from sfdia.evaluation.apply import CAN_SUFFIXES

    can_logs = [p for p in log_list if p.suffix.lower() in CAN_SUFFIXES]
    if can_logs and not any(x.spn is not None for x in cfg.sensors):
        raise ConfigError(f"{can_logs[0]}: a CAN log, but configuration {cfg.name!r} has no J1939 "
                          "SPNs to decode it with; give one that has (--config FILE.toml)")
    info = model_identity(model_dir)
    rate = float(rate_hz or model.rate_hz)
    show = not (be_quiet or quiet())
    status = err_console if show else None

    summaries: list[dict[str, Any]] = []
    failed: list[dict[str, str]] = []
    for log, dst in zip(log_list, outs, strict=True):
        job = FileJob(log, dst, None if plots_dir is None else
                      (plots_dir / log.stem if len(log_list) > 1 else plots_dir))
        try:
            with _status(status, f"validating {log.name} ..."):
                res = validate_file(model, job, config=cfg, rate_hz=rate, settings=settings,
                                    channel=channel, source_address=sa, hygiene=hygiene,
                                    model_info=info)
        except SfdiaError as exc:
            if not keep_going:
                raise
            failed.append({"file": str(log), "error": str(exc)})
            err_console.print(f"sfdia: {log}: skipped: {exc}", markup=False, highlight=False,
                              soft_wrap=True)
            continue
        s = res
        summaries.append(s)
        if show:
            for tab in file_tables(s):
                console.print(tab)
            for n in s["notes"]:
                console.print(f"  note: {n}", markup=False, highlight=False)
            com = s.get("commissioning")
            if com:
                for line in commissioning_lines(com):
                    console.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
            if hygiene:
                console.print(f"  hygiene: {s['hygiene']['notes'][0].removeprefix('hygiene: ')}",
                              markup=False, highlight=False)
    doc = build_summary(summaries, model_info=info, settings=settings or model.settings,
                        rate_hz=rate,
                        extra={"outputs": "directory" if out_is_dir else "file"}, failed=failed)
    if summary_path is not None:
        write_summary(summary_path, doc)
    if show:
        n_acc = sum(1 for s in summaries if s["accommodated"])
        console.print(f"{len(summaries)} log(s) validated, {doc['episodes']} accommodation "
                      f"episode(s), {n_acc} log(s) with an accommodated sensor"
                      + (f"; summary written to {summary_path}" if summary_path else ""))
    if failed:
        if show:
            console.print(f"{len(failed)} log(s) could not be validated: "
                          + ", ".join(Path(f["file"]).name for f in failed))
        raise click.exceptions.Exit(2)
    if fail_on_accommodation and doc["accommodated"]:
        raise click.exceptions.Exit(1)  # screening scripts rely on this status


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
