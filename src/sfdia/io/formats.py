"""Read and write time-series tables by file suffix: CSV, Parquet, MDF4.

One registry maps a suffix to a reader and (where supported) a writer, in the manner of python-can's
``can.io``: :func:`read_table` and :func:`write_table` pick the format from the suffix.

================  ======  ======  ===============================================================
suffix            read    write   units kept in
================  ======  ======  ===============================================================
``.csv``          yes     yes     the header: ``name [unit]``; notes/meta in ``OUT.csv.meta.json``
``.parquet/.pq``  yes     yes     field metadata ``unit`` + schema metadata ``sfdia`` (JSON)
``.mf4``          yes     yes     the MDF4 channel unit and comment; notes/meta in the header
``.mdf``          yes     no      the MDF channel unit
================  ======  ======  ===============================================================

Every file written opens with its format's standard reader and no options: a CSV is one header
line and the rows (``pandas.read_csv``, ``polars.read_csv``); what does not fit in it (notes,
metadata, the channels' descriptions) goes to the **sidecar** ``OUT.csv.meta.json``
(:func:`csv_sidecar_path`), which names the CSV's SHA-256 so that a sidecar left from another
version of the file is recognised and not used. CSVs written by earlier versions of sfdia
(leading ``# note:`` / ``# meta.KEY:`` lines) are still read. An MF4 carries the recording's
start time in its header (:func:`sfdia.io.describe.recording_start`; 1970-01-01 UTC where the
recording has no absolute time), a comment and a source per channel (description, unit, SPN,
source; :func:`sfdia.io.describe.channel_info`) and invalidation bits for missing samples.

Every writer writes through :func:`sfdia.io.atomic.atomic_path`: a crash never leaves a half-written
file. :func:`read_table` always returns a :class:`~sfdia.io.table.Table` (``time_s`` + float64
channels, units, notes, meta); with a :class:`~sfdia.signals.SensorConfig` it returns exactly the
configuration's channels in its order, and a channel the configuration needs but the file lacks is
one :class:`~sfdia.errors.DataError` naming the file and the missing channels.

The CSV unit convention: a header cell ``BP [kPa]`` is channel ``BP`` in ``kPa``; a bare ``BP`` has
no unit (a unitless name that itself ends in a bracket is written ``name []``); ``BP (kPa)`` is also
understood on reading (OBD loggers write ``NAME ()``). The time column is written as
``time_s [s]``, each time with the fewest decimals that keep it within 1 µs (and 10⁻⁴ of the
smallest time step) of its value (:func:`csv_times`: ``0.1``, not ``0.09999990463256836`` left by
subtracting a CAN log's absolute start). Missing values are empty cells. Other numbers are written
in the shortest form that reads back to the same float64.
"""

from __future__ import annotations

import hashlib
import html
import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io.atomic import atomic_path, write_text_atomic
from sfdia.io.describe import channel_info, describe_columns, recording_start
from sfdia.io.obd import TIME_NAMES, read_wide_csv
from sfdia.io.remote import Location, location, sidecar_of
from sfdia.io.remote import name as location_name
from sfdia.io.remote import suffix as location_suffix
from sfdia.io.suffixes import table_suffixes
from sfdia.io.table import TIME, Table, first_non_increasing
from sfdia.provenance import jsonable
from sfdia.signals import SensorConfig

TABLE_FORMAT = "sfdia-table/1"

Reader = Callable[..., Table]
Writer = Callable[[Table, Path], None]
#: ``finish(table, tmp, target)``: files beside the target, written before it is renamed
Finisher = Callable[[Table, Path, Location], None]

_READERS: dict[str, Reader] = {}
_WRITERS: dict[str, Writer] = {}
_FINISHERS: dict[str, Finisher] = {}


def register_reader(suffixes: tuple[str, ...], reader: Reader) -> None:
    """Register ``reader(path, *, time_column, rate_hz) -> Table`` for file suffixes (``".csv"``)."""
    for s in suffixes:
        _READERS[s.lower()] = reader


def register_writer(suffixes: tuple[str, ...], writer: Writer,
                    finish: Finisher | None = None) -> None:
    """Register ``writer(table, tmp_path)``; it is always called on a temporary path. ``finish``
    (optional) writes what goes beside the file (the CSV sidecar) once the temporary file is
    complete and before it is renamed onto the target."""
    for s in suffixes:
        _WRITERS[s.lower()] = writer
        if finish is not None:
            _FINISHERS[s.lower()] = finish
        else:
            _FINISHERS.pop(s.lower(), None)


def readable_suffixes() -> list[str]:
    return sorted(_READERS)


def writable_suffixes() -> list[str]:
    return sorted(_WRITERS)


def _suffix(path: Location) -> str:
    return location_suffix(path).lower()


# --- units ---------------------------------------------------------------------------------
_UNIT_ALIASES = {
    "°c": "degc", "deg c": "degc", "degc": "degc", "c": "degc", "celsius": "degc",
    "kpa": "kpa", "rpm": "rpm", "1/min": "rpm", "r/min": "rpm", "km/h": "km/h", "kph": "km/h",
    "%": "%", "pct": "%", "percent": "%", "v": "v", "volt": "v", "s": "s", "sec": "s",
    "deg": "deg", "°": "deg",
}


def same_unit(a: str, b: str) -> bool:
    """Whether two unit strings name the same unit (case and common spellings ignored)."""
    na, nb = a.strip().lower(), b.strip().lower()
    return _UNIT_ALIASES.get(na, na) == _UNIT_ALIASES.get(nb, nb)


def _apply_config(table: Table, config: SensorConfig, path: Path) -> Table:
    missing = [n for n in config.names if n not in table.channels]
    if missing:
        raise DataError(
            f"{path}: configuration {config.name!r} needs channel(s) {', '.join(missing)} that the "
            f"file lacks; the file has: {', '.join(table.channels)}"
        )
    units: dict[str, str] = {}
    filled = []
    for spec in config:
        u = table.units.get(spec.name, "")
        if not u:
            filled.append(spec.name)
        elif not same_unit(u, spec.unit):
            raise DataError(
                f"{path}: channel {spec.name!r} is in {u!r} but configuration {config.name!r} "
                f"expects {spec.unit!r}; convert the file or fix the configuration"
            )
        units[spec.name] = spec.unit
    notes = list(table.notes)
    if filled:
        notes.append(f"units of {len(filled)} channel(s) taken from configuration {config.name!r}")
    extra = [c for c in table.channels if c not in config.names]
    if extra:
        notes.append(
            f"kept the {len(config)} channels of configuration {config.name!r}; not used: "
            + ", ".join(extra)
        )
    frame = table.frame.select([TIME, *config.names])
    meta = dict(table.meta)
    meta["config"] = config.name
    if "channel_info" not in meta:  # the configuration's descriptions and SPNs, for writers
        meta["channel_info"] = describe_columns(config.names, config, plain="measured")
    return Table(frame, units, notes, meta)


def read_table(
    path: str | Path,
    *,
    config: SensorConfig | None = None,
    time_column: str | None = None,
    rate_hz: float | None = None,
) -> Table:
    """Read a data file into a :class:`Table`, the format chosen by the suffix.

    ``config``: keep exactly the configuration's channels, in its order, with its units (a unit
    that contradicts the configuration's is an error). ``time_column``: name of the time column
    when it is not one of the usual names (``time_s``, ``time``, ``timestamp``, ``t``).
    ``rate_hz``: the sample rate of files without a time column (CSV; default 1 Hz, reported), and
    the common raster of MDF files whose channel groups have different time bases. Files with
    their own time keep it: use :func:`sfdia.io.resample.resample` to change the rate.
    """
    p = Path(path)
    if rate_hz is not None and not (
        isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0
    ):
        raise DataError(f"{p}: rate_hz must be a positive number of samples per second, got {rate_hz!r}")
    reader = _READERS.get(_suffix(p))
    if reader is None:
        raise DataError(
            f"{p}: unknown file type {p.suffix or '(no suffix)'!r}; readable: "
            f"{', '.join(readable_suffixes())}"
        )
    if not p.exists():
        raise DataError(f"{p}: no such file")
    if p.is_dir():
        raise DataError(f"{p}: is a directory, not a data file")
    if p.stat().st_size == 0:
        raise DataError(f"{p}: empty file")
    table = reader(p, time_column=time_column, rate_hz=rate_hz)
    if len(table) == 0:
        raise DataError(f"{p}: no samples")
    if config is not None:
        table = _apply_config(table, config, p)
    return table


def write_table(table: Table, path: str | Path) -> Location:
    """Write ``table`` to ``path`` atomically in the format of its suffix; returns the path. A URL
    (``s3://…``) is written locally and uploaded once complete (:mod:`sfdia.io.remote`)."""
    p = location(path)
    writer = _WRITERS.get(_suffix(p))
    if writer is None:
        raise DataError(
            f"{p}: cannot write file type {location_suffix(p) or '(no suffix)'!r}; writable: "
            f"{', '.join(writable_suffixes())}"
        )
    finish = _FINISHERS.get(_suffix(p))
    try:
        with atomic_path(p) as tmp:
            writer(table, tmp)
            if finish is not None:
                finish(table, tmp, p)
    except OSError as exc:  # a folder that cannot be made or written, a full disk
        raise DataError(f"{p}: cannot write there ({exc.strerror or exc})") from None
    return p


# --- shared by the readers ---------------------------------------------------------------------
def _header_doc(table: Table) -> dict[str, Any]:
    return {
        "format": TABLE_FORMAT,
        "units": dict(table.units),
        "notes": list(table.notes),
        "meta": jsonable(table.meta, strict=False),
    }


def _check_time(t: np.ndarray, path: Path, where: str) -> None:
    if t.size and not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise DataError(f"{path}: {where}: time value {i} is missing or not finite")
    bad = first_non_increasing(t)
    if bad is not None:
        i, what = bad
        raise DataError(
            f"{path}: {where}: time {what} at sample {i} ({t[i]:g} s after {t[i - 1]:g} s); "
            f"time must strictly increase"
        )


def _find_time_column(columns: list[str], time_column: str | None, path: Path) -> str | None:
    if time_column is not None:
        if time_column not in columns:
            raise DataError(f"{path}: no time column {time_column!r}; columns: {', '.join(columns)}")
        return time_column
    if TIME in columns:
        return TIME
    lower = {c.lower(): c for c in columns}
    return next((lower[c] for c in TIME_NAMES if c in lower), None)


# --- CSV -----------------------------------------------------------------------------------
SIDECAR_SUFFIX = ".meta.json"


def csv_sidecar_path(path: str | Path) -> Location:
    """The sidecar JSON of a CSV: ``out.csv`` -> ``out.csv.meta.json`` beside it (a URL's
    beside it at the URL)."""
    return sidecar_of(location(path), SIDECAR_SUFFIX)


def csv_times(t: np.ndarray) -> np.ndarray:
    """Times as the sample rate implies, for printing: each rounded to the fewest decimals
    (0..9) that move it by at most ``min(1 µs, 1e-4 × the smallest time step)``, else kept.

    ``0.09999990463256836`` (0.1 s after a CAN log's absolute start of 1.5e9 s, subtracted in
    float64) becomes ``0.1``; a time that needs all its digits keeps them. Nothing moves by more
    than 1e-4 of a step, so the order of the times and a uniform grid's spacing are kept."""
    t = np.asarray(t, dtype=np.float64)
    out = t.copy()
    if t.size == 0:
        return out
    step = float(np.min(np.diff(t))) if t.size > 1 else math.inf
    tol = min(1e-6, 1e-4 * step) if step > 0 else 0.0
    todo = np.flatnonzero(np.isfinite(t))
    for d in range(10):
        if not todo.size or tol <= 0:
            break
        r = np.round(t[todo], d)
        ok = np.abs(r - t[todo]) <= tol
        out[todo[ok]] = r[ok]
        todo = todo[~ok]
    return out


def _read_csv(path: Path, *, time_column: str | None = None, rate_hz: float | None = None) -> Table:
    doc, why = read_csv_sidecar(path)
    table = read_wide_csv(path, time_column=time_column, rate_hz=rate_hz, own=doc is not None)
    if doc is not None:
        table.notes[:0] = [str(n) for n in doc.get("notes", [])]
        meta = dict(doc.get("meta", {}))
        meta.update({k: table.meta[k] for k in ("source", "format") if k in table.meta})
        table.meta = meta
        table.meta["sidecar"] = str(csv_sidecar_path(path))
        return table
    if why:
        table.notes.append(why)
    # sfdia before the sidecar stored meta values as JSON text in "# meta.KEY: VALUE" lines.
    for k, v in list(table.meta.items()):
        if isinstance(v, str) and k not in ("source", "format"):
            try:
                table.meta[k] = json.loads(v)
            except ValueError:
                pass
    return table


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_csv_sidecar(path: str | Path) -> tuple[dict[str, Any] | None, str | None]:
    """The sidecar document of the CSV ``path`` if it belongs to it, else None and, when a
    sidecar is there but cannot be used, a note saying why."""
    p = Path(path)
    side = csv_sidecar_path(p)
    if not side.is_file():
        return None, None
    try:
        doc = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, f"sidecar {side.name} not used: not readable JSON ({exc})"
    if not isinstance(doc, dict) or doc.get("format") != TABLE_FORMAT:
        return None, f"sidecar {side.name} not used: not an {TABLE_FORMAT} document"
    if doc.get("sha256") != _sha256(p):
        return None, (f"sidecar {side.name} not used: it describes another version of "
                      f"{p.name} (SHA-256 differs; the CSV was edited or rewritten)")
    return doc, None


def csv_header_name(name: str, unit: str) -> str:
    """The header cell of a channel: ``name [unit]``, a bare ``name`` without a unit."""
    # A unitless name that itself ends in brackets gets an explicit empty unit, so that reading
    # it back cannot take its last bracket for a unit.
    if unit or name.rstrip().endswith(("]", ")")):
        return f"{name} [{unit}]"
    return name


def csv_frame(table: Table) -> pl.DataFrame:
    """The frame as written: header names with units, times as the rate implies."""
    frame = table.frame.with_columns(pl.Series(TIME, csv_times(table.t)))
    return frame.rename(
        {c: (f"{TIME} [s]" if c == TIME else csv_header_name(c, table.units.get(c, "")))
         for c in frame.columns}
    )


def csv_sidecar_doc(table: Table, rows: int | None = None) -> dict[str, Any]:
    """The sidecar of ``table`` (without the CSV's name and digest): format, the columns (name,
    header cell, unit, description, SPN, source), the recording's start, units, notes, meta."""
    info = channel_info(table)
    cols: list[dict[str, Any]] = [{"name": TIME, "header": f"{TIME} [s]", "unit": "s",
                                   "description": "time since the recording's start"}]
    for c in table.channels:
        u = table.units.get(c, "")
        cols.append({"name": c, "header": csv_header_name(c, u), "unit": u, **info.get(c, {})})
    start = recording_start(table.meta)
    return {
        "format": TABLE_FORMAT,
        "rows": len(table) if rows is None else int(rows),
        "recording_start": start.isoformat() if start is not None else None,
        "columns": jsonable(cols, strict=False),
        **_header_doc(table),
    }


def write_csv_sidecar(doc: Mapping[str, Any], csv_file: Path, target: Location) -> Location:
    """Write the sidecar of ``target`` (atomically) for the complete CSV ``csv_file`` (the
    temporary file about to be renamed onto ``target``): ``doc`` (its ``format`` first, by
    default :data:`TABLE_FORMAT`) plus the CSV's name, size and SHA-256."""
    full = {"format": doc.get("format", TABLE_FORMAT), "csv": location_name(target),
            "bytes": csv_file.stat().st_size, "sha256": _sha256(csv_file),
            **{k: v for k, v in doc.items() if k != "format"}}
    side = csv_sidecar_path(target)
    write_text_atomic(side, json.dumps(full, indent=1, allow_nan=False) + "\n")
    return side


def write_csv_body(table: Table, tmp: Path) -> None:
    """The CSV itself (header line and rows, no sidecar) of ``table`` to ``tmp``: the writer of
    whole tables and of the streamed status log (which appends its rows after an empty table's
    header) share it, so both write the same header."""
    # polars writes floats in their shortest round-trip form; nulls as empty cells.
    csv_frame(table).write_csv(tmp, null_value="")


def _finish_csv(table: Table, tmp: Path, target: Location) -> None:
    write_csv_sidecar(csv_sidecar_doc(table), tmp, target)


# --- Parquet -------------------------------------------------------------------------------
def _read_parquet(path: Path, *, time_column: str | None = None, rate_hz: float | None = None) -> Table:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        at = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"{path}: not a readable Parquet file: {exc}") from None
    doc: dict[str, Any] = {}
    md = at.schema.metadata or {}
    if b"sfdia" in md:
        try:
            doc = json.loads(md[b"sfdia"].decode("utf-8"))
        except ValueError:
            doc = {}
    units: dict[str, str] = dict(doc.get("units", {}))
    for fld in at.schema:
        fm = fld.metadata or {}
        if b"unit" in fm and fld.name not in units:
            units[fld.name] = fm[b"unit"].decode("utf-8")
    frame = pl.from_arrow(at)
    assert isinstance(frame, pl.DataFrame)
    notes = list(doc.get("notes", []))
    meta = dict(doc.get("meta", {}))
    meta["source"], meta["format"] = str(path), "parquet"
    tname = _find_time_column(frame.columns, time_column, path)
    cols: dict[str, np.ndarray] = {}
    skipped = []
    for c in frame.columns:
        if c == tname:
            continue
        s = frame[c]
        if s.dtype.is_numeric() or s.dtype == pl.Boolean:
            cols[c] = s.cast(pl.Float64).fill_null(np.nan).to_numpy()
        else:
            skipped.append(f"{c} ({s.dtype})")
    if skipped:
        notes.append("non-numeric columns not read: " + ", ".join(skipped))
    if not cols:
        raise DataError(f"{path}: no numeric data columns")
    if tname is None:
        rate = float(rate_hz) if rate_hz is not None else 1.0
        t = np.arange(frame.height, dtype=np.float64) / rate
        notes.append(f"no time column: implicit time base at {rate:g} Hz")
        meta["implicit_time"], meta["rate_hz"] = True, rate
    else:
        ts = frame[tname]
        if ts.dtype.is_temporal():
            t = ts.cast(pl.Datetime("us")).cast(pl.Int64).to_numpy().astype(np.float64) * 1e-6
            meta["start_time"] = str(ts[0])
            t = t - t[0]
        elif ts.dtype.is_numeric():
            t = ts.cast(pl.Float64).to_numpy().astype(np.float64)
            unit = units.get(tname, "s")
            scale = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0, "h": 3600.0}.get(
                unit.lower() if unit else "s")
            if scale is None:
                raise DataError(f"{path}: time column {tname!r} has unit {unit!r}; allowed: s, ms, "
                                f"us, ns, min, h")
            t = t * scale
        else:
            raise DataError(f"{path}: time column {tname!r} is {ts.dtype}, not numbers or times")
        _check_time(t, path, f"time column {tname!r}")
    units = {c: units.get(c, "") for c in cols}
    return Table.from_arrays(t, cols, units, notes, meta)


def _write_parquet(table: Table, tmp: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    at = table.frame.to_arrow()
    fields = []
    for fld in at.schema:
        unit = "s" if fld.name == TIME else table.units.get(fld.name, "")
        fields.append(fld.with_metadata({"unit": unit}) if unit else fld)
    schema = pa.schema(fields, metadata={"sfdia": json.dumps(_header_doc(table))})
    at = pa.Table.from_arrays(at.columns, schema=schema)
    pq.write_table(at, tmp, compression="zstd")


# --- MDF (asammdf) ---------------------------------------------------------------------------
_TX_RE = re.compile(r"<TX>(.*?)</TX>", re.S)
#: The header start time of a recording without absolute time (time 0 of the Unix clock).
NO_START = datetime(1970, 1, 1, tzinfo=UTC)


def _read_mdf(path: Path, *, time_column: str | None = None, rate_hz: float | None = None) -> Table:
    from asammdf import MDF

    try:
        mdf = MDF(path)
    except Exception as exc:  # asammdf raises many types for a file that is not MDF
        raise DataError(f"{path}: not a readable MDF file: {exc}") from None
    try:
        return _mdf_to_table(mdf, path, rate_hz)
    finally:
        mdf.close()


def _xml_root(comment: str) -> ET.Element | None:
    try:
        return ET.fromstring(comment.replace(' xmlns="http://www.asam.net/mdf/v4"', ""))
    except ET.ParseError:
        return None


def _mdf_header_doc(comment: str) -> dict[str, Any]:
    """sfdia's document in an MDF header comment: ``<e name="sfdia">`` among the common
    properties, or (files of earlier versions) the JSON text of ``<TX>``."""
    root = _xml_root(comment) if comment.lstrip().startswith("<") else None
    if root is not None:
        for e in root.iter("e"):
            if e.get("name") == "sfdia" and e.text:
                try:
                    return json.loads(e.text)
                except ValueError:
                    return {}
    m = _TX_RE.search(comment)
    text = html.unescape(m.group(1)) if m else comment
    if text.strip().startswith("{"):
        try:
            return json.loads(text)
        except ValueError:
            return {}
    return {}


def _mdf_channel_info(comment: str) -> dict[str, Any]:
    """Description (``<TX>``) and SPN (a common property) of a foreign MDF channel's comment."""
    if not comment:
        return {}
    root = _xml_root(comment) if comment.lstrip().startswith("<") else None
    if root is None:
        return {"description": comment.strip()} if comment.strip() else {}
    out: dict[str, Any] = {}
    tx = root.find(".//TX")
    if tx is not None and (tx.text or "").strip():
        out["description"] = tx.text.strip()
    for e in root.iter("e"):
        if e.get("name") == "spn" and (e.text or "").strip().isdigit():
            out["spn"] = int(e.text.strip())
    return out


@dataclass
class _MdfRead:
    """What reading the channel groups of one MDF file gathers: ``own`` (a file sfdia wrote),
    the channel names seen, those skipped, the channel comments of a foreign file, the count of
    samples marked invalid."""

    own: bool
    seen: set[str] = field(default_factory=set)
    skipped: list[str] = field(default_factory=list)
    foreign_info: dict[str, dict[str, Any]] = field(default_factory=dict)
    invalid: int = 0


def _mdf_to_table(mdf: Any, path: Path, rate_hz: float | None) -> Table:
    doc = _mdf_header_doc(getattr(mdf.header, "comment", "") or "")
    own = doc.get("format") == TABLE_FORMAT
    notes = list(doc.get("notes", [])) if own else []
    meta = dict(doc.get("meta", {})) if own else {}
    meta["source"], meta["format"] = str(path), "mdf"
    if not own:
        try:
            start = mdf.header.start_time
        except Exception:  # a damaged header time: the data are still readable
            start = None
        if isinstance(start, datetime) and start.replace(tzinfo=UTC) != NO_START:
            meta["start_time"] = start.isoformat()
    read = _MdfRead(own)
    groups: list[tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]] = []
    for gi, grp in enumerate(mdf.groups):
        g = _mdf_group(mdf, gi, grp, path, read)
        if g is not None:
            groups.append(g)
    if read.skipped:
        notes.append("MDF channels not read (not numeric scalars or duplicates): "
                     + ", ".join(read.skipped))
    if read.invalid and not own:
        notes.append(f"{read.invalid} sample(s) marked invalid in the MDF (invalidation bits): "
                     "missing")
    if read.foreign_info:
        meta["channel_info"] = read.foreign_info
    if not groups:
        raise DataError(f"{path}: no numeric channels")
    if all(g[0].shape == groups[0][0].shape and np.array_equal(g[0], groups[0][0]) for g in groups):
        t = groups[0][0]
        cols, units = {}, {}
        for _, c, u in groups:
            cols.update(c)
            units.update(u)
        return Table.from_arrays(t, cols, units, notes, meta)
    return _mdf_on_one_time_base(groups, rate_hz, notes, meta)


def _mdf_group(mdf: Any, gi: int, grp: Any, path: Path, read: _MdfRead
               ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]] | None:
    """Channel group ``gi``'s numeric scalar channels (time, values, units), samples marked
    invalid missing; None if it has none. One DataError for a group of CAN frames."""
    master = mdf.masters_db.get(gi)
    names = [ch.name for ch in grp.channels]
    if any(n.startswith("CAN_DataFrame") for n in names):
        raise DataError(
            f"{path}: an MDF bus log (CAN frames), not sensor channels; "
            f"decode it with `sfdia convert`"
        )
    cols: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    t = None
    for ci, name in enumerate(names):
        if ci == master:
            continue
        # every record, with the invalidation bits: an invalid sample is a missing value
        sig = mdf.get(group=gi, index=ci, ignore_invalidation_bits=True)
        x = np.asarray(sig.samples)
        if x.ndim != 1 or not (np.issubdtype(x.dtype, np.number) or x.dtype == np.bool_):
            read.skipped.append(name)
            continue
        if name in read.seen:
            read.skipped.append(f"{name} (duplicate in group {gi})")
            continue
        read.seen.add(name)
        x = x.astype(np.float64)
        bits = getattr(sig, "invalidation_bits", None)
        if bits is not None:
            bad = np.asarray(bits, dtype=bool)
            if bad.shape == x.shape and bad.any():
                x[bad] = np.nan
                read.invalid += int(bad.sum())
        cols[name] = x
        units[name] = str(sig.unit or "")
        if not read.own:
            ci_info = _mdf_channel_info(str(getattr(sig, "comment", "") or ""))
            if ci_info:
                read.foreign_info[name] = ci_info
        t = np.asarray(sig.timestamps, dtype=np.float64)
    if cols and t is not None:
        _check_time(t, path, f"channel group {gi}")
        return t, cols, units
    return None


def _mdf_on_one_time_base(groups: list[tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]],
                          rate_hz: float | None, notes: list[str], meta: dict[str, Any]) -> Table:
    """Channel groups on different time bases, interpolated onto one raster (``rate_hz``, else
    the time base of the group with the most samples), each channel only within its own time
    span (outside it: missing); the notes say so."""
    if rate_hz is not None:
        start = max(g[0][0] for g in groups)
        stop = min(g[0][-1] for g in groups)
        t = start + np.arange(math.floor((stop - start) * rate_hz + 1e-9) + 1) / rate_hz
        basis = f"a {rate_hz:g} Hz raster"
    else:
        t = max(groups, key=lambda g: g[0].size)[0]
        basis = "the time base of the group with the most samples"
    cols, units = {}, {}
    for tg, c, u in groups:
        for name, x in c.items():
            if tg is t:
                cols[name] = x
            else:
                y = np.interp(t, tg, x)
                y[(t < tg[0]) | (t > tg[-1])] = np.nan
                cols[name] = y
        units.update(u)
    notes.append(f"MDF channel groups have different time bases: linearly interpolated onto {basis}")
    return Table.from_arrays(t, cols, units, notes, meta)


def mf4_set_header(mdf: Any, doc: Mapping[str, Any], meta: Mapping[str, Any]) -> None:
    """The MDF4 header: the recording's start time (:func:`~sfdia.io.describe.recording_start`;
    :data:`NO_START` where it is not known) and a comment whose text says what the file is
    (and its notes) and whose common property ``sfdia`` holds ``doc`` as JSON."""
    start = recording_start(meta)
    mdf.header.start_time = start if start is not None else NO_START
    when = (f"recording start {start.isoformat()}" if start is not None else
            "recording start unknown (the log has relative times): header time 1970-01-01 UTC")
    text = "\n".join([f"sfdia table ({TABLE_FORMAT}); {when}", *doc.get("notes", [])])
    mdf.header.comment = (
        f"<HDcomment><TX>{escape(text)}</TX><common_properties>"
        f'<e name="sfdia">{escape(json.dumps(doc))}</e>'
        "</common_properties></HDcomment>"
    )


#: ``spn -> (source name, comment)`` of the bus message that carries a parameter, or None
BusSource = Callable[[int], "tuple[str, str] | None"]
_BUS_SOURCES: list[BusSource] = []


def register_bus_source(source: BusSource) -> None:
    """Register how a channel decoded from a CAN log (``meta["frames"]``) names its MF4 source:
    ``source(spn)`` gives the name and comment (J1939: ``"J1939 PGN 65270 (IC1)"``), or None
    where it does not know the SPN; the first answer wins. The protocol package registers its
    own when it is imported (:mod:`sfdia.j1939.codec`), so that this module knows no protocol."""
    if source not in _BUS_SOURCES:
        _BUS_SOURCES.append(source)


def _mf4_source(info: Mapping[str, Any], meta: Mapping[str, Any]) -> Any:
    from asammdf.blocks.source_utils import Source

    spn = info.get("spn")
    origin = str(info.get("source") or meta.get("source") or "sfdia")
    if spn and meta.get("frames") is not None:  # decoded from a CAN log by sfdia
        for source in _BUS_SOURCES:
            named = source(int(spn))
            if named is not None:
                return Source(named[0], origin, named[1], Source.SOURCE_BUS, Source.BUS_TYPE_CAN)
    return Source("sfdia", origin, "", Source.SOURCE_TOOL, Source.BUS_TYPE_NONE)


def mf4_channel_comment(name: str, unit: str, info: Mapping[str, Any]) -> str:
    """A channel's MDF4 comment (``CNcomment``): one line of text (description, unit, SPN,
    source) and the same as common properties."""
    desc = str(info.get("description") or name)
    spn, src = info.get("spn"), info.get("source")
    text = f"{name}: {desc}" + (f" [{unit}]" if unit else "")
    if spn:
        text += f"; J1939 SPN {spn}"
    if src:
        text += f"; source: {src}"
    props = [("name", name), ("description", desc), ("unit", unit)]
    props += [("spn", str(spn))] if spn else []
    props += [("source", str(src))] if src else []
    body = "".join(f'<e name="{k}">{escape(v)}</e>' for k, v in props)
    return (f"<CNcomment><TX>{escape(text)}</TX><common_properties>{body}</common_properties>"
            "</CNcomment>")


def mf4_signals(table: Table, *, mask_always: bool = False) -> list[Any]:
    """The table's channels as asammdf Signals: unit, comment, source, and invalidation bits
    where a sample is missing (its stored value is NaN as well, for readers that ignore the
    bits). ``mask_always``: give every channel invalidation bits (a file extended later)."""
    from asammdf import Signal

    t = np.ascontiguousarray(table.t)
    info = channel_info(table)
    out = []
    for c in table.channels:
        x = np.ascontiguousarray(table.frame[c].cast(pl.Float64).fill_null(np.nan).to_numpy())
        bad = np.isnan(x)
        unit = table.units.get(c, "")
        ci = info.get(c, {})
        out.append(Signal(samples=x, timestamps=t, name=c, unit=unit,
                          invalidation_bits=bad if (mask_always or bad.any()) else None,
                          comment=mf4_channel_comment(c, unit, ci),
                          source=_mf4_source(ci, table.meta)))
    return out


def mf4_save(mdf: Any, tmp: Path) -> None:
    out = mdf.save(tmp, overwrite=True)
    mdf.close()
    if Path(out) != tmp:  # asammdf may adjust the name; keep the atomic rename working
        Path(out).replace(tmp)


def _write_mf4(table: Table, tmp: Path) -> None:
    from asammdf import MDF

    mdf = MDF(version="4.10")
    mf4_set_header(mdf, _header_doc(table), table.meta)
    sigs = mf4_signals(table)
    if sigs:
        mdf.append(sigs, comment=_group_comment(table.meta))
    mf4_save(mdf, tmp)


def _group_comment(meta: Mapping[str, Any]) -> str:
    src = meta.get("source")
    return f"sfdia table of {src}" if src else "sfdia table"


# the suffixes are io.suffixes' (the one owner): tests/io check that the two agree
register_reader(table_suffixes("csv"), _read_csv)
register_reader(table_suffixes("parquet"), _read_parquet)
register_reader((*table_suffixes("mf4"), *table_suffixes("mdf")), _read_mdf)
register_writer(table_suffixes("csv"), write_csv_body, _finish_csv)
register_writer(table_suffixes("parquet"), _write_parquet)
register_writer(table_suffixes("mf4"), _write_mf4)
