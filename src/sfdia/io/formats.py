"""Read and write time-series tables by file suffix: CSV, Parquet, MDF4.

One registry maps a suffix to a reader and (where supported) a writer, in the manner of python-can's
``can.io``: :func:`read_table` and :func:`write_table` pick the format from the suffix.

================  ======  ======  ===============================================================
suffix            read    write   units kept in
================  ======  ======  ===============================================================
``.csv``          yes     yes     the header: ``name [unit]`` (notes as leading ``# note:`` lines)
``.parquet/.pq``  yes     yes     field metadata ``unit`` + schema metadata ``sfdia`` (JSON)
``.mf4``          yes     yes     the MDF4 channel unit; notes/meta as JSON in the header comment
``.mdf``          yes     no      the MDF channel unit
================  ======  ======  ===============================================================

Every writer writes through :func:`sfdia.io.atomic.atomic_path`: a crash never leaves a half-written
file. :func:`read_table` always returns a :class:`~sfdia.io.table.Table` (``time_s`` + float64
channels, units, notes, meta); with a :class:`~sfdia.signals.SensorConfig` it returns exactly the
configuration's channels in its order, and a channel the configuration needs but the file lacks is
one :class:`~sfdia.errors.DataError` naming the file and the missing channels.

The CSV unit convention: a header cell ``BP [kPa]`` is channel ``BP`` in ``kPa``; a bare ``BP`` has
no unit (a unitless name that itself ends in a bracket is written ``name []``); ``BP (kPa)`` is also
understood on reading (OBD loggers write ``NAME ()``). The time column
is written as ``time_s [s]``. Missing values are empty cells. Numbers are written in the shortest
form that reads back to the same float64.
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io.atomic import atomic_path
from sfdia.io.obd import TIME_NAMES, read_wide_csv
from sfdia.io.table import TIME, Table, first_non_increasing
from sfdia.provenance import jsonable
from sfdia.signals import SensorConfig

TABLE_FORMAT = "sfdia-table/1"

Reader = Callable[..., Table]
Writer = Callable[[Table, Path], None]

_READERS: dict[str, Reader] = {}
_WRITERS: dict[str, Writer] = {}


def register_reader(suffixes: tuple[str, ...], reader: Reader) -> None:
    """Register ``reader(path, *, time_column, rate_hz) -> Table`` for file suffixes (``".csv"``)."""
    for s in suffixes:
        _READERS[s.lower()] = reader


def register_writer(suffixes: tuple[str, ...], writer: Writer) -> None:
    """Register ``writer(table, tmp_path)``; it is always called on a temporary path."""
    for s in suffixes:
        _WRITERS[s.lower()] = writer


def readable_suffixes() -> list[str]:
    return sorted(_READERS)


def writable_suffixes() -> list[str]:
    return sorted(_WRITERS)


def _suffix(path: Path) -> str:
    return path.suffix.lower()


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


def write_table(table: Table, path: str | Path) -> Path:
    """Write ``table`` to ``path`` atomically in the format of its suffix; returns the path."""
    p = Path(path)
    writer = _WRITERS.get(_suffix(p))
    if writer is None:
        raise DataError(
            f"{p}: cannot write file type {p.suffix or '(no suffix)'!r}; writable: "
            f"{', '.join(writable_suffixes())}"
        )
    try:
        with atomic_path(p) as tmp:
            writer(table, tmp)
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
def _read_csv(path: Path, *, time_column: str | None = None, rate_hz: float | None = None) -> Table:
    table = read_wide_csv(path, time_column=time_column, rate_hz=rate_hz)
    # write_csv stores meta values as JSON text in "# meta.KEY: VALUE" lines.
    for k, v in list(table.meta.items()):
        if isinstance(v, str) and k not in ("source", "format"):
            try:
                table.meta[k] = json.loads(v)
            except ValueError:
                pass
    return table


def _csv_header_name(name: str, unit: str) -> str:
    # A unitless name that itself ends in brackets gets an explicit empty unit, so that reading
    # it back cannot take its last bracket for a unit.
    if unit or name.rstrip().endswith(("]", ")")):
        return f"{name} [{unit}]"
    return name


def _write_csv(table: Table, tmp: Path) -> None:
    frame = table.frame.rename(
        {c: (f"{TIME} [s]" if c == TIME else _csv_header_name(c, table.units.get(c, "")))
         for c in table.frame.columns}
    )
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(f"# {TABLE_FORMAT}\n")
        for note in table.notes:
            f.write("# note: " + note.replace("\n", " ") + "\n")
        for k, v in jsonable(table.meta, strict=False).items():
            if k in ("source", "format"):
                continue
            f.write(f"# meta.{k}: " + json.dumps(v) + "\n")
        # polars writes floats in their shortest round-trip form; nulls as empty cells.
        frame.write_csv(f, null_value="")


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


def _mdf_to_table(mdf: Any, path: Path, rate_hz: float | None) -> Table:
    doc: dict[str, Any] = {}
    comment = getattr(mdf.header, "comment", "") or ""
    m = _TX_RE.search(comment)
    text = html.unescape(m.group(1)) if m else comment
    if text.strip().startswith("{"):
        try:
            doc = json.loads(text)
        except ValueError:
            doc = {}
    notes = list(doc.get("notes", [])) if doc.get("format") == TABLE_FORMAT else []
    meta = dict(doc.get("meta", {})) if doc.get("format") == TABLE_FORMAT else {}
    meta["source"], meta["format"] = str(path), "mdf"
    groups: list[tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]] = []
    seen: set[str] = set()
    skipped: list[str] = []
    for gi, grp in enumerate(mdf.groups):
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
            sig = mdf.get(group=gi, index=ci)
            x = np.asarray(sig.samples)
            if x.ndim != 1 or not (np.issubdtype(x.dtype, np.number) or x.dtype == np.bool_):
                skipped.append(name)
                continue
            if name in seen:
                skipped.append(f"{name} (duplicate in group {gi})")
                continue
            seen.add(name)
            cols[name] = x.astype(np.float64)
            units[name] = str(sig.unit or "")
            t = np.asarray(sig.timestamps, dtype=np.float64)
        if cols and t is not None:
            _check_time(t, path, f"channel group {gi}")
            groups.append((t, cols, units))
    if skipped:
        notes.append("MDF channels not read (not numeric scalars or duplicates): " + ", ".join(skipped))
    if not groups:
        raise DataError(f"{path}: no numeric channels")
    if all(g[0].shape == groups[0][0].shape and np.array_equal(g[0], groups[0][0]) for g in groups):
        t = groups[0][0]
        cols, units = {}, {}
        for _, c, u in groups:
            cols.update(c)
            units.update(u)
        return Table.from_arrays(t, cols, units, notes, meta)
    # Channel groups on different time bases: interpolate onto one raster, each channel only
    # within its own time span (outside it: missing), and say so.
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


def _write_mf4(table: Table, tmp: Path) -> None:
    from asammdf import MDF, Signal

    t = table.t
    mdf = MDF(version="4.10")
    mdf.header.comment = json.dumps(_header_doc(table))
    sigs = [
        Signal(samples=table.frame[c].cast(pl.Float64).fill_null(np.nan).to_numpy(), timestamps=t,
               name=c, unit=table.units.get(c, ""))
        for c in table.channels
    ]
    if sigs:
        mdf.append(sigs, comment="sfdia table")
    out = mdf.save(tmp, overwrite=True)
    mdf.close()
    if Path(out) != tmp:  # asammdf may adjust the name; keep the atomic rename working
        Path(out).replace(tmp)


register_reader((".csv",), _read_csv)
register_reader((".parquet", ".pq"), _read_parquet)
register_reader((".mf4", ".mdf"), _read_mdf)
register_writer((".csv",), _write_csv)
register_writer((".parquet", ".pq"), _write_parquet)
register_writer((".mf4",), _write_mf4)
