"""Wide CSV files and OBD-II logs: one tolerant, explicit reader.

A *wide* CSV has one header line of channel names and one row per sample. This module reads such
files whether or not they carry a time column, and copes with what real OBD-II loggers write, saying
in :attr:`Table.notes` exactly what it repaired:

* a header name ending in ``[unit]`` or ``(unit)`` gives the channel's unit (``NAME ()``, as OBD
  loggers write, means "no unit"); channels without a unit get the SAE J1979 unit of a known OBD-II
  parameter name (:data:`PID_UNITS`);
* known misspelt header names are corrected (:data:`HEADER_FIXES`, e.g. ``ENGINE_RUN_TINE``);
* a trailing delimiter on the header or the rows (an empty last field) is dropped;
* a truncated last line (fewer values than the other rows) is dropped;
* when every row carries the same number of values but fewer than the header names, the values are
  given to the first header names and the unfilled names are dropped;
* number formatting may differ between files (``0.000000`` or ``0``, spaces after the delimiter,
  ``;`` as delimiter with a decimal comma);
* empty cells and ``NaN``/``NA``/``NO DATA`` cells are missing values (nulls), counted per channel;
* without a time column the rows are samples at an implicit rate (``rate_hz``, 1 Hz unless given):
  row ``i`` is at ``i / rate_hz`` seconds.

What it does not guess: a row of the wrong length in the middle of a file, a cell that is not a
number, a time column that is missing values or does not strictly increase. These raise one
:class:`~sfdia.errors.DataError` naming the file, the line and the column (``bad_rows="blank"``
turns wrong-length rows into missing samples instead, reported).

For OBD-II logs that carry the engine run-time counter (``ENGINE_RUN_TIME``/``RUN_TIME``, SAE J1979
PID 0x1F) the reader also compares that clock with the implicit time base: it records how many rows
the logger wrote per engine-run second (``meta["clock_rows_per_s"]``) and where the counter jumped
forward by more than ``clock_jump_s`` between two rows, i.e. where the logger missed data
(``meta["clock_jumps"]``: ``[time_s, jump_s]`` pairs, used by :mod:`sfdia.io.hygiene` as gaps).
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections import Counter
from datetime import datetime
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io.table import Table, first_non_increasing

#: Header names that loggers are known to misspell, and their correction.
HEADER_FIXES: dict[str, str] = {
    "ENGINE_RUN_TINE": "ENGINE_RUN_TIME",
}

#: SAE J1979 units of common OBD-II parameter names (the carOBD/Torque-style upper-case names and
#: the python-OBD names). Used only where the file does not state a unit.
PID_UNITS: dict[str, str] = {
    # carOBD / Torque style
    "ENGINE_RUN_TIME": "s",
    "ENGINE_RPM": "rpm",
    "VEHICLE_SPEED": "km/h",
    "THROTTLE": "%",
    "ENGINE_LOAD": "%",
    "COOLANT_TEMPERATURE": "degC",
    "LONG_TERM_FUEL_TRIM_BANK_1": "%",
    "SHORT_TERM_FUEL_TRIM_BANK_1": "%",
    "INTAKE_MANIFOLD_PRESSURE": "kPa",
    "FUEL_TANK": "%",
    "ABSOLUTE_THROTTLE_B": "%",
    "PEDAL_D": "%",
    "PEDAL_E": "%",
    "COMMANDED_THROTTLE_ACTUATOR": "%",
    "FUEL_AIR_COMMANDED_EQUIV_RATIO": "1",
    "ABSOLUTE_BAROMETRIC_PRESSURE": "kPa",
    "RELATIVE_THROTTLE_POSITION": "%",
    "INTAKE_AIR_TEMP": "degC",
    "TIMING_ADVANCE": "deg",
    "CATALYST_TEMPERATURE_BANK1_SENSOR1": "degC",
    "CATALYST_TEMPERATURE_BANK1_SENSOR2": "degC",
    "CONTROL_MODULE_VOLTAGE": "V",
    "COMMANDED_EVAPORATIVE_PURGE": "%",
    "TIME_RUN_WITH_MIL_ON": "min",
    "TIME_SINCE_TROUBLE_CODES_CLEARED": "min",
    "DISTANCE_TRAVELED_WITH_MIL_ON": "km",
    "WARM_UPS_SINCE_CODES_CLEARED": "count",
    "MAF": "g/s",
    # python-OBD style
    "RUN_TIME": "s",
    "RPM": "rpm",
    "SPEED": "km/h",
    "THROTTLE_POS": "%",
    "COOLANT_TEMP": "degC",
    "INTAKE_PRESSURE": "kPa",
    "INTAKE_TEMP": "degC",
    "SHORT_FUEL_TRIM_1": "%",
    "LONG_FUEL_TRIM_1": "%",
    "BAROMETRIC_PRESSURE": "kPa",
    "FUEL_LEVEL": "%",
    "AMBIANT_AIR_TEMP": "degC",
    "AMBIENT_AIR_TEMP": "degC",
    "OIL_TEMP": "degC",
}

#: Run-time counters (seconds since engine start) that serve as a second clock.
CLOCK_CHANNELS = ("ENGINE_RUN_TIME", "RUN_TIME")

#: Column names taken as the time column when ``time_column`` is not given (case-insensitive).
TIME_NAMES = ("time_s", "time", "timestamp", "t", "seconds", "elapsed_s")

#: Cell texts read as a missing value (case-insensitive, after stripping blanks).
MISSING_TOKENS = frozenset({"", "nan", "na", "n/a", "null", "none", "no data", "nodata", "-", "?"})

_TIME_SCALE = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9, "min": 60.0,
               "h": 3600.0}
_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*(?:\[(?P<u1>[^\[\]]*)\]|\((?P<u2>[^()]*)\))\s*$")

BadRows = Literal["error", "blank"]


def split_header_name(text: str) -> tuple[str, str]:
    """``"BP [kPa]"`` -> ``("BP", "kPa")``; ``"RPM ()"`` -> ``("RPM", "")``; ``"x"`` -> ``("x", "")``."""
    s = text.strip().strip('"').strip()
    m = _UNIT_RE.match(s)
    if m and m.group("name"):
        unit = m.group("u1") if m.group("u1") is not None else m.group("u2")
        return m.group("name").strip(), (unit or "").strip()
    return s, ""


def _decode(path: Path, raw: bytes) -> tuple[str, list[str]]:
    try:
        return raw.decode("utf-8-sig"), []
    except UnicodeDecodeError:
        return raw.decode("latin-1"), ["file is not UTF-8: read as Latin-1"]


def _sniff_delimiter(header: str) -> str:
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] > 0 else ","


def _to_float_column(
    cells: list[str], lines: list[int], path: Path, column: str, decimal_comma: bool
) -> tuple[np.ndarray, int]:
    """Convert one column of cell texts; returns (values, number of missing cells)."""
    if isinstance(cells, pl.Series):
        text = cells.str.strip_chars()
        vals = text.cast(pl.Float64, strict=False)
        miss = (text.is_null() | text.str.to_lowercase().is_in(list(MISSING_TOKENS))).to_numpy()
        bad = vals.is_null().to_numpy() & ~miss
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"{path}: line {lines[i]}, column {column!r}: {text[i]!r} is not a "
                f"number (missing values may be empty or NaN)"
            )
        out = vals.fill_null(np.nan).to_numpy().astype(np.float64, copy=True)
        out[miss] = np.nan
        missing = int(miss.sum())
        nonfinite = ~np.isfinite(out) & ~miss
        out[nonfinite] = np.nan
        return out, missing + int(nonfinite.sum())
    if decimal_comma:
        cells = [c.replace(",", ".") for c in cells]
    try:
        # Fast path: numpy parses the common case (plain numbers, any formatting) in C.
        out = np.asarray(cells, dtype=np.float64)
        missing = 0
    except ValueError:
        text = np.char.strip(np.asarray(cells, dtype=str))
        miss = np.isin(np.char.lower(text), list(MISSING_TOKENS))
        missing = int(miss.sum())
        out = np.full(len(cells), np.nan)
        try:
            out[~miss] = np.asarray(text[~miss], dtype=np.float64)
        except ValueError:
            for i in np.flatnonzero(~miss):  # find the first offending cell, for the message
                try:
                    float(text[i])
                except ValueError:
                    raise DataError(
                        f"{path}: line {lines[i]}, column {column!r}: {str(text[i])!r} is not a "
                        f"number (missing values may be empty or NaN)"
                    ) from None
            raise
    bad = ~np.isfinite(out)
    n_nonfinite = int(bad.sum()) - missing
    if bad.any():
        out[bad] = np.nan
    return out, missing + max(n_nonfinite, 0)


def _parse_time(
    cells: list[str], lines: list[int], path: Path, column: str, unit: str, decimal_comma: bool
) -> tuple[np.ndarray, dict[str, Any]]:
    meta: dict[str, Any] = {}
    try:
        t, missing = _to_float_column(cells, lines, path, column, decimal_comma)
        if missing:
            i = int(np.flatnonzero(np.isnan(t))[0])
            raise DataError(f"{path}: line {lines[i]}, time column {column!r}: missing time "
                            f"value {str(cells[i] or '').strip()!r} (empty, NaN or infinite)")
        scale = _TIME_SCALE.get(unit.lower(), None) if unit else 1.0
        if scale is None:
            raise DataError(
                f"{path}: time column {column!r} has unit {unit!r}; allowed: "
                f"{', '.join(sorted(_TIME_SCALE))} or ISO 8601 date-times"
            )
        t = t * scale
    except DataError as exc:
        # Not numbers: perhaps ISO 8601 date-times (seconds relative to the first one).
        try:
            stamps = [datetime.fromisoformat(str(c).strip()) for c in cells]
        except ValueError:
            raise exc from None
        t0 = stamps[0]
        t = np.array([(s - t0).total_seconds() for s in stamps], dtype=np.float64)
        meta["start_time"] = t0.isoformat()
    bad = first_non_increasing(t)
    if bad is not None:
        i, what = bad
        raise DataError(
            f"{path}: line {lines[i]}, time column {column!r}: time {what} "
            f"({t[i]:g} s after {t[i - 1]:g} s); time must strictly increase"
        )
    return t, meta


class _Cells(NamedTuple):
    """The parsed body of a wide CSV: the column names and header units, the columns of cell
    texts, the file line of each row, and whether the cells use a decimal comma."""

    names: list[str]
    units: list[str]
    cols: list[Any]
    line_nos: list[int]
    decimal_comma: bool


class _TimeBase(NamedTuple):
    """Where a wide CSV's times come from (the options of :func:`read_wide_csv` of that name)."""

    time_column: str | None
    rate_hz: float | None
    clock_jump_s: float


class _Head(NamedTuple):
    """What the leading ``#`` lines said: ``own`` (the file is sfdia's), its notes and metadata;
    ``k`` the index of the header line."""

    k: int
    own: bool
    notes: list[str]
    meta: dict[str, str]


def read_wide_csv(
    path: str | Path,
    *,
    time_column: str | None = None,
    rate_hz: float | None = None,
    bad_rows: BadRows = "error",
    clock_jump_s: float = 3.0,
    own: bool = False,
) -> Table:
    """Read a wide CSV (one column per channel, with or without a time column) into a Table.

    ``time_column``: the name of the time column (without its ``[unit]``); by default the first
    column named one of :data:`TIME_NAMES`; without one the rows are at ``rate_hz`` (default 1 Hz).
    A time column in ``s``, ``ms``, ``us``, ``min`` or ``h`` (from its header unit) or of ISO 8601
    date-times is converted to seconds. ``bad_rows``: what to do with a row of the wrong length
    that is not the last line: ``"error"`` (default) or ``"blank"`` (a missing sample, reported).
    ``own``: the file is one sfdia wrote (its sidecar says so, :mod:`sfdia.io.formats`): its
    units are complete and an empty last cell is a missing value, not a trailing delimiter.
    """
    path = Path(path)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise DataError(f"{path}: rate_hz must be a positive number, got {rate_hz!r}")
    if bad_rows not in ("error", "blank"):
        raise DataError(f"bad_rows must be 'error' or 'blank', got {bad_rows!r}")
    text, notes = _decode(path, _read_bytes(path))
    all_lines = text.splitlines()
    head = _file_head(path, all_lines, own)
    own, k = head.own, head.k
    header_line_no = k + 1
    delim, names, units = _header(path, all_lines[k], header_line_no, notes)
    timing = _TimeBase(time_column, rate_hz, clock_jump_s)

    fast = None if delim == ";" else _fast_columns(all_lines[k + 1 :], delim, len(names), own)
    if fast is not None:
        cols, n_rows, trailing_all = fast
        if trailing_all:
            notes.append("rows: trailing delimiter (empty last field) dropped")
        line_nos = list(range(header_line_no + 1, header_line_no + 1 + n_rows))
        cells = _Cells(names, units, cols, line_nos, False)
    else:
        cells = _tolerant_rows(path, all_lines[k + 1 :], header_line_no, delim, names, units,
                               own=own, bad_rows=bad_rows, notes=notes)
    return _finish(path, cells, timing, own, notes, head.notes, head.meta)


def _read_bytes(path: Path) -> bytes:
    """The file's bytes, or one DataError saying why they cannot be read."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, not a data file") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror}") from None


def _file_head(path: Path, all_lines: list[str], own: bool) -> _Head:
    """The leading ``#`` and blank lines: free comments; "# note: ..." and "# meta.KEY: ..." are
    what sfdia's CSV writer kept there before its sidecar JSON (still read), "# sfdia-table/1"
    marks a file it wrote (units and notes complete already)."""
    file_notes: list[str] = []
    file_meta: dict[str, str] = {}
    k = 0
    while k < len(all_lines) and (all_lines[k].lstrip().startswith("#") or not all_lines[k].strip()):
        s = all_lines[k].lstrip()[1:].strip()
        if s == "sfdia-table/1":
            own = True
        elif s.startswith("note:"):
            file_notes.append(s[5:].strip())
        elif s.startswith("meta.") and ":" in s:
            key, _, val = s[5:].partition(":")
            file_meta[key.strip()] = val.strip()
        k += 1
    if k >= len(all_lines):
        raise DataError(f"{path}: empty file (no header line)")
    return _Head(k, own, file_notes, file_meta)


def _header(path: Path, header_text: str, header_line_no: int,
            notes: list[str]) -> tuple[str, list[str], list[str]]:
    """The header line's delimiter, column names (misspellings fixed) and units; one DataError
    for an empty header, a column without a name or a duplicate name."""
    delim = _sniff_delimiter(header_text)
    header = next(csv.reader([header_text], delimiter=delim, skipinitialspace=True))
    header = [h.strip() for h in header]
    while header and header[-1] == "":
        header.pop()
        notes.append("header: trailing delimiter dropped")
    if not header:
        raise DataError(f"{path}: line {header_line_no}: empty header line")
    names_units = [split_header_name(h) for h in header]
    names = [n for n, _ in names_units]
    units = [u for _, u in names_units]
    for i, n in enumerate(names):
        if n in HEADER_FIXES:
            notes.append(f"header: misspelt {n!r} renamed to {HEADER_FIXES[n]!r}")
            names[i] = HEADER_FIXES[n]
        if not n:
            raise DataError(f"{path}: line {header_line_no}: header column {i + 1} has no name")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise DataError(f"{path}: line {header_line_no}: duplicate column name(s) {', '.join(dup)}")
    return delim, names, units


def _tolerant_rows(path: Path, lines: list[str], header_line_no: int, delim: str,
                   names: list[str], units: list[str], *, own: bool, bad_rows: BadRows,
                   notes: list[str]) -> _Cells:
    """The tolerant path: blank lines skipped, trailing delimiters and a decimal comma
    recognised, the row width fitted to the header (see :func:`_fit_width`)."""
    # csv.reader over the already split lines: row j is on line header_line_no + 1 + j.
    parsed = list(csv.reader(lines, delimiter=delim, skipinitialspace=True))
    first = header_line_no + 1
    keep = [j for j, r in enumerate(parsed) if r and (len(r) > 1 or r[0].strip())]
    blank_lines = len(parsed) - len(keep)
    rows: list[list[str]] = [parsed[j] for j in keep]
    line_nos: list[int] = [first + j for j in keep]
    del parsed
    if not rows:
        raise DataError(f"{path}: no data rows after the header (line {header_line_no})")
    trailing = _drop_trailing_delimiters(rows, len(names), own)
    # A ';'-delimited file whose cells use a decimal comma ("1,5"): commas inside cells.
    decimal_comma = False
    if delim == ";":
        decimal_comma = any("," in c for c in rows[0])
        if decimal_comma:
            notes.append("numbers use a decimal comma")
    if trailing:
        notes.append(
            f"rows: trailing delimiter dropped on {trailing} of {len(rows)} rows"
            if trailing != len(rows) else "rows: trailing delimiter (empty last field) dropped"
        )
    if blank_lines:
        notes.append(f"rows: {blank_lines} blank line(s) skipped")
    names, units = _fit_width(path, rows, line_nos, names, units, bad_rows, notes)
    cols = [list(c) for c in zip(*rows, strict=True)]
    return _Cells(names, units, cols, line_nos, decimal_comma)


def _drop_trailing_delimiters(rows: list[list[str]], n_names: int, own: bool) -> int:
    """Drop the empty last field of the rows that end in a trailing delimiter (in place); returns
    how many did.

    A trailing delimiter: an empty field beyond the header's names, or a file whose every row
    ends in one (a logger writing fewer values than the header names, plus the delimiter; the
    last name then has no data either way). In a file written by sfdia a row of exactly the
    header's length keeps its empty last cell: that is a missing value."""
    trailing = 0
    all_end_empty = all(len(r) > 1 and r[-1].strip() == "" for r in rows)
    for i, r in enumerate(rows):
        if len(r) > 1 and r[-1].strip() == "" and (
            len(r) == n_names + 1 or (all_end_empty and (len(r) != n_names or not own))
        ):
            rows[i] = r[:-1]
            trailing += 1
    return trailing


def _fit_width(path: Path, rows: list[list[str]], line_nos: list[int], names: list[str],
               units: list[str], bad_rows: BadRows,
               notes: list[str]) -> tuple[list[str], list[str]]:
    """Fit the rows (in place) and the header to each other: the names without data dropped when
    every row is shorter, a truncated last line dropped, other rows of the wrong length an error
    or (``bad_rows="blank"``) missing samples; returns the names and units kept."""
    body = rows[:-1] if len(rows) > 1 else rows
    body_counts = Counter(len(r) for r in body)
    width = body_counts.most_common(1)[0][0]
    n_hdr = len(names)
    if width > n_hdr:
        i = next(i for i, r in enumerate(rows) if len(r) == width)
        raise DataError(
            f"{path}: line {line_nos[i]}: {width} values but the header names only {n_hdr} columns"
        )
    if width < n_hdr:
        if len(body_counts) == 1 and len(rows) > 1:
            dropped = names[width:]
            notes.append(
                f"rows carry {width} values but the header names {n_hdr}: values given to the first "
                f"{width} names; no data for {', '.join(dropped)} (dropped)"
            )
            names, units = names[:width], units[:width]
            n_hdr = width
        else:
            i = next(i for i, r in enumerate(rows) if len(r) != n_hdr)
            raise DataError(
                f"{path}: line {line_nos[i]}: {len(rows[i])} values, expected {n_hdr} "
                f"(one per header name)"
            )
    # A short last line is the logger stopping mid-write.
    if len(rows[-1]) != n_hdr and len(rows) > 1:
        notes.append(
            f"line {line_nos[-1]}: truncated last line ({len(rows[-1])} of {n_hdr} values) dropped"
        )
        rows.pop()
        line_nos.pop()
    blanked: list[int] = []
    for i, r in enumerate(rows):
        if len(r) != n_hdr:
            if bad_rows == "error":
                raise DataError(
                    f"{path}: line {line_nos[i]}: {len(r)} values, expected {n_hdr} "
                    f"(one per header name)"
                )
            blanked.append(line_nos[i])
            rows[i] = [""] * n_hdr
    if blanked:
        shown = ", ".join(str(x) for x in blanked[:5]) + (" ..." if len(blanked) > 5 else "")
        notes.append(f"rows of the wrong length made missing samples: {len(blanked)} (lines {shown})")
    return names, units


def _fast_columns(
    body: list[str], delim: str, n_names: int, own: bool
) -> tuple[list[pl.Series], int, bool] | None:
    """Columns of a clean file (no blank, quoted or ragged lines) parsed by polars, else None
    (then the tolerant path decides)."""
    if not body or any('"' in line for line in body):
        return None
    counts = {line.count(delim) for line in body}
    if len(counts) != 1 or any(not line.strip() for line in body):
        return None
    width = counts.pop() + 1
    ends = all(line.rstrip().endswith(delim) for line in body)
    trailing = width == n_names + 1 and ends
    if (width != n_names and not trailing) or (width == n_names and ends and not own):
        return None  # ambiguous: fewer values than names plus a trailing delimiter
    try:
        df = pl.read_csv(
            io.StringIO("\n".join(body)), has_header=False, separator=delim,
            infer_schema=False, quote_char=None,
        )
    except pl.exceptions.PolarsError:
        return None
    if df.height != len(body):
        return None
    series = [df[:, i] for i in range(n_names)]
    return series, df.height, trailing


def _finish(path: Path, cells: _Cells, timing: _TimeBase, own: bool, notes: list[str],
            file_notes: list[str], file_meta: dict[str, str]) -> Table:
    """Columns of cell texts -> Table: time column or implicit time base, units, notes."""
    names, units, cols, line_nos, decimal_comma = cells
    time_column, rate_hz, clock_jump_s = timing
    n = len(line_nos)
    tname: str | None = None
    if time_column is not None:
        if time_column not in names:
            raise DataError(
                f"{path}: no time column {time_column!r}; columns: {', '.join(names)}"
            )
        tname = time_column
    else:
        lower = {n.lower(): n for n in names}
        tname = next((lower[c] for c in TIME_NAMES if c in lower), None)
    meta: dict[str, Any] = {"source": str(path), "format": "csv"}
    meta.update(file_meta)
    channels: dict[str, np.ndarray] = {}
    unit_map: dict[str, str] = {}
    filled_units = 0
    missing_counts: dict[str, int] = {}
    t: np.ndarray | None = None
    for idx, name in enumerate(names):
        cells = cols[idx]
        if name == tname:
            t, tmeta = _parse_time(cells, line_nos, path, name, units[idx], decimal_comma)
            meta.update(tmeta)
            continue
        values, missing = _to_float_column(cells, line_nos, path, name, decimal_comma)
        if missing:
            missing_counts[name] = missing
        channels[name] = values
        unit = units[idx]
        if not unit and not own and name in PID_UNITS:
            unit = PID_UNITS[name]
            filled_units += 1
        unit_map[name] = unit
    if filled_units:
        notes.append(f"units of {filled_units} channel(s) taken from the OBD-II (SAE J1979) definitions")
    if missing_counts and not own:
        notes.append(
            "missing values (kept missing): "
            + ", ".join(f"{n} {c}" for n, c in sorted(missing_counts.items()))
        )
    if t is None:
        rate = float(rate_hz) if rate_hz is not None else 1.0
        t = np.arange(n, dtype=np.float64) / rate
        notes.append(
            f"no time column: implicit time base at {rate:g} Hz (row i at i/{rate:g} s)"
            + ("" if rate_hz is not None else "; pass rate_hz to change")
        )
        meta["implicit_time"] = True
        meta["rate_hz"] = rate
        _check_clock(channels, t, rate, clock_jump_s, notes, meta)
    elif rate_hz is not None:
        notes.append(f"rate_hz={rate_hz:g} not used: the file has its own time column {tname!r}")
    if not channels:
        raise DataError(f"{path}: no data channels besides the time column")
    table = Table.from_arrays(t, channels, unit_map, notes=file_notes + notes, meta=meta)
    return table


def _check_clock(
    channels: dict[str, np.ndarray], t: np.ndarray, rate: float, jump_s: float,
    notes: list[str], meta: dict[str, Any],
) -> None:
    """Compare an engine run-time counter with the implicit time base (see the module docstring)."""
    name = next((c for c in CLOCK_CHANNELS if c in channels), None)
    if name is None:
        return
    clock = channels[name]
    ok = np.isfinite(clock) & (clock > 0)
    meta["clock_channel"] = name
    if ok.sum() < 10:
        return
    idx = np.flatnonzero(ok)
    span_s = float(clock[idx[-1]] - clock[idx[0]])
    span_rows = int(idx[-1] - idx[0])
    if span_s > 0 and span_rows > 0:
        rows_per_s = span_rows / span_s
        meta["clock_rows_per_s"] = round(rows_per_s, 4)
        if abs(rows_per_s / rate - 1.0) > 0.1:
            notes.append(
                f"{name} advances {span_s:g} s over {span_rows} rows ({rows_per_s:.2f} rows per "
                f"engine-run second) but the time base assumes {rate:g} Hz; "
                f"pass rate_hz={rows_per_s:.2f} to follow the engine's clock"
            )
    # Forward jumps of the counter between consecutive valid rows: the logger missed data there.
    c = clock[idx]
    d = np.diff(c)
    jumps = np.flatnonzero(d > jump_s)
    if jumps.size:
        where = idx[jumps + 1]
        meta["clock_jumps"] = [[float(t[i]), float(d[j])] for i, j in zip(where, jumps, strict=True)]
        notes.append(
            f"{name} jumps forward by more than {jump_s:g} s between rows {jumps.size} time(s) "
            f"(largest {d[jumps].max():g} s): the logger missed data there (reported as gaps)"
        )


def read_obd_csv(
    path: str | Path, *, rate_hz: float | None = None, bad_rows: BadRows = "error",
    clock_jump_s: float = 3.0,
) -> Table:
    """Read an OBD-II log (e.g. the carOBD Toyota Etios trips): a wide CSV without a time column.

    The same reader as :func:`read_wide_csv` with no time column expected: rows are at ``rate_hz``
    (1 Hz by default). Every repair is listed in the returned table's ``notes``.
    """
    table = read_wide_csv(path, rate_hz=rate_hz, bad_rows=bad_rows, clock_jump_s=clock_jump_s)
    table.meta["format"] = "obd-csv"
    return table
