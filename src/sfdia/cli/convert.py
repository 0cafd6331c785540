"""``sfdia convert LOG --out TABLE``: a CAN log to a table of the sensor configuration's channels.

The log (candump log or pretty text, .asc, .blf, .trc, .mf4) is decoded by PGN from any source
address with sfdia's own J1939 database, converted to the configuration's names and units
(boost gauge -> absolute, turbo rpm -> rev/s for ``hdde9``) and resampled by zero-order hold with
a staleness limit (:func:`sfdia.j1939.logtable.can_log_to_table`). ``--channel`` keeps one bus channel
of a log that recorded several; without it, a log whose sensor parameters occur on several
channels is refused with the list of channels (one channel carrying them is used, noted). The
table is written atomically as Parquet, CSV or MF4 by the suffix of ``--out``; its notes (garbage lines, not-available
counts, the barometric pressure used) are printed and stored with the table. A data file that
is already a table (CSV, Parquet, MDF, or an MF4 without bus frames) is read with
:func:`sfdia.io.load.load_data` and written with the configuration's channels at the chosen rate.

``--all-spns`` decodes every parameter of the database that has a valid value in the log, named
by its short name in the DBC's units (the configuration ``sfdia config --from-log`` would build
with every such parameter in it: boost absolute, as there). ``--start-s`` / ``--end-s`` keep a
stretch of the recording (seconds from its first frame), to train on one part of a log and
validate another.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import click

from sfdia.cli.common import check_not_input, check_output, parse_address
from sfdia.errors import ConfigError, DataError
from sfdia.io.suffixes import TABLE_ONLY_SUFFIXES, WRITABLE_SUFFIXES
from sfdia.rates import DATA_RATE, check_rate

OUT_SUFFIXES = WRITABLE_SUFFIXES
DATA_SUFFIXES = TABLE_ONLY_SUFFIXES  # inputs that are tables, not CAN logs


def write_table(table, path: Path) -> None:
    """Write the table atomically in the format of the suffix (:mod:`sfdia.io.formats`)."""
    from sfdia.io.formats import write_table as generic

    generic(table, path)


@click.command("convert")
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "-o", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output table: .parquet, .csv or .mf4.")
@click.option("--config", "config", default=None,
              help="Sensor configuration: built-in name or TOML path (names, units, SPNs); "
                   "default hdde9. `sfdia config --from-log LOG` builds one of what a log "
                   "carries.")
@click.option("--rate-hz", type=float, default=10.0, show_default=True,
              help="Sample rate of the output grid.")
@click.option("--stale-s", type=float, default=None,
              help="Staleness limit in seconds (default: 3 periods of each channel's message).")
@click.option("--format", "fmt", default="auto", show_default=True,
              type=click.Choice(["auto", "candump-log", "candump", "asc", "blf", "trc", "mf4"]),
              help="Log format (auto: by suffix, candump text by content).")
@click.option("--dbc", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="J1939 DBC to use instead of sfdia's own (signals need an SPN attribute).")
@click.option("--channel", default=None,
              help="Keep only this bus channel of a multi-channel log: the interface name for "
                   "candump (can1), the channel number as in the file for .asc/.blf/.trc (1, 2). "
                   "Without it, a log whose sensor parameters are on several channels is refused.")
@click.option("--source-address", "source_address", default=None, metavar="SA",
              help="Keep the sensors' parameter groups of this sender only (e.g. 0 or 0x00, the "
                   "engine). Without it, a group sent from several source addresses is refused.")
@click.option("--all-spns", "all_spns", is_flag=True,
              help="Decode every J1939 parameter of the database with a valid value in the log "
                   "(short names, DBC units) instead of a configuration's sensors.")
@click.option("--start-s", type=float, default=None,
              help="Keep the recording from this time (s from its first frame).")
@click.option("--end-s", type=float, default=None,
              help="Keep the recording up to this time (s from its first frame, exclusive).")
@click.option("--quiet", "-q", is_flag=True, help="Print only errors.")
def command(log: Path, out: Path, config: str | None, rate_hz: float, stale_s: float | None,
            fmt: str, dbc: Path | None, channel: str | None, source_address: str | None,
            all_spns: bool, start_s: float | None, end_s: float | None, quiet: bool) -> None:
    """Convert a CAN log (J1939) or a data file into a table of sensor channels at a uniform
    rate.

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each checked
    and turned into the library's arguments here."""
    from rich.console import Console

    from sfdia.io.canlog import read_can_log
    from sfdia.j1939.channels import SensorMap
    from sfdia.j1939.codec import J1939Codec, default_codec
    from sfdia.j1939.logtable import can_log_to_table
    from sfdia.signals import load_config

    # arguments first, so a mistake is reported before a long read
    if out.suffix.lower() not in OUT_SUFFIXES:
        raise ConfigError(f"--out {out}: unsupported suffix; allowed: {', '.join(OUT_SUFFIXES)}")
    check_rate(rate_hz, limit=DATA_RATE)
    if stale_s is not None and not (math.isfinite(stale_s) and stale_s > 0):
        raise ConfigError(f"--stale-s {stale_s}: expected a positive number of seconds")
    sa = parse_address(source_address)
    if all_spns and config is not None:
        raise ConfigError("--all-spns decodes every parameter of the log; it takes no --config")
    for opt, v in (("--start-s", start_s), ("--end-s", end_s)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{opt} {v}: expected a time in seconds >= 0")
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise ConfigError(f"--end-s {end_s} must be after --start-s {start_s}")
    cfg = load_config(config or "hdde9")
    if not log.is_file():
        raise DataError(f"{log}: no such file")
    check_output(out, "--out")
    check_not_input(out, [log, dbc], "--out")
    is_table = fmt == "auto" and log.suffix.lower() in DATA_SUFFIXES
    maybe_table = is_table or (fmt == "auto" and log.suffix.lower() == ".mf4")
    if all_spns and is_table:
        raise ConfigError(f"{log}: --all-spns decodes a CAN log; this is a table already")
    if not maybe_table and not all_spns:  # a CAN log needs the configuration's SPNs
        SensorMap.from_config(cfg, default_codec() if dbc is None else J1939Codec(dbc))
    quiet = quiet or bool(os.environ.get("SFDIA_QUIET"))
    console = Console(stderr=True, quiet=quiet)
    if is_table:
        # a table already (CSV, Parquet, MDF): the configuration's channels at the rate
        from sfdia.io.load import load_data

        with console.status(f"reading {log.name} ..."):
            table = _window(load_data(log, cfg, rate_hz), start_s, end_s)
        with console.status(f"writing {out} ..."):
            write_table(table, out)
        console.print(f"{log} -> {out}: {len(table)} samples of {', '.join(table.channels)}")
        return
    with console.status(f"reading {log.name} ..."):
        frames = read_can_log(log, None if fmt == "auto" else fmt, channel=channel)
    if len(frames) == 0 and fmt == "auto" and log.suffix.lower() == ".mf4":
        from sfdia.io.load import load_data  # an MF4 of channels rather than of bus frames

        if all_spns:
            raise ConfigError(f"{log}: an MF4 of channels, not of CAN frames: nothing to decode "
                              "with --all-spns")
        table = _window(load_data(log, cfg, rate_hz), start_s, end_s)
        write_table(table, out)
        console.print(f"{log} (channels, no CAN frames) -> {out}: {len(table)} samples")
        return
    if all_spns:
        from sfdia.j1939.logconfig import config_from_log

        cfg, _ = config_from_log(frames, codec=None if dbc is None else J1939Codec(dbc),
                                 everything=True)
    with console.status(f"decoding {len(frames)} frames ..."):
        table = _window(can_log_to_table(frames, cfg, rate_hz=rate_hz, stale_s=stale_s, dbc=dbc,
                                         source_address=sa), start_s, end_s)
    from sfdia.io.describe import describe_columns

    # the channels' descriptions and SPNs for the MF4 comments / the CSV sidecar
    table.meta.setdefault("channel_info", describe_columns(table.channels, cfg, plain="measured",
                                                           source=str(log)))
    with console.status(f"writing {out} ..."):
        write_table(table, out)
    if quiet:
        return
    _summary(console, frames, table, out)


def _window(table, start_s: float | None, end_s: float | None):
    """The samples of ``table`` with ``start_s <= time_s - time_s[0] < end_s`` (None: open)."""
    if start_s is None and end_s is None:
        return table
    import numpy as np

    from sfdia.io.table import Table

    t = table.t - (table.t[0] if len(table) else 0.0)
    keep = np.ones(t.shape, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s - 1e-9
    if end_s is not None:
        keep &= t < end_s - 1e-9
    if not keep.any():
        raise DataError(f"no sample between --start-s {start_s} and --end-s {end_s}: the "
                        f"recording lasts {float(t[-1]) if t.size else 0.0:g} s")
    a = int(np.argmax(keep))
    b = a + int(keep.sum())
    notes = [*table.notes, f"kept {float(t[a]):g} s to {float(t[b - 1]):g} s of the recording "
                           f"(--start-s {start_s}, --end-s {end_s})"]
    meta = dict(table.meta)
    meta["window_s"] = [start_s, end_s]
    return Table(table.frame.slice(a, b - a), dict(table.units), notes, meta)


def _summary(console, frames, table, out: Path) -> None:
    import numpy as np
    from rich.table import Table as RichTable

    rt = RichTable(title=f"{frames.source} ({frames.format}, {len(frames)} frames) -> {out}")
    for col in ("channel", "unit", "valid %", "min", "max"):
        rt.add_column(col, justify="right" if col not in ("channel", "unit") else "left")
    for ch in table.channels:
        v = table.frame[ch].to_numpy()
        ok = np.isfinite(v)
        rt.add_row(
            ch, table.units.get(ch, ""), f"{100.0 * ok.mean():.1f}" if v.size else "-",
            f"{np.nanmin(v):.4g}" if ok.any() else "-", f"{np.nanmax(v):.4g}" if ok.any() else "-",
        )
    console.print(rt)
    console.print(f"{len(table)} samples at {table.meta['rate_hz']:g} Hz, "
                  f"{frames.garbage} garbage line(s)")
    for n in table.notes:
        console.print(f"  note: {n}", highlight=False)
