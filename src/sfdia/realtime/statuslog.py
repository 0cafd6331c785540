"""The status log of ``sfdia run`` streamed to disk in chunks, never half-written.

:class:`StatusLogWriter` receives blocks of rows (``time_s`` then the recorder's columns, float64,
NaN for missing) and appends each block to a temporary file beside the target
(:func:`sfdia.io.atomic.atomic_path`), renamed onto the target by :meth:`StatusLogWriter.close` at
the clean end of the run (duration, Ctrl-C, SIGTERM). A run that dies (or raises:
:meth:`StatusLogWriter.abort`) leaves no file under the final name. Memory holds one block
(:class:`~sfdia.realtime.monitor.StatusRecorder` fills it, ``chunk_rows`` rows), whatever the
length of the run. The file read back is the same table as :func:`sfdia.io.formats.write_table`
of the whole run would write (the summary in its metadata, written at the end):

* ``.parquet``: one row group per block (``pyarrow.parquet.ParquetWriter``); the Arrow schema
  with its ``sfdia`` metadata (units, notes, meta) is added to the footer at the end;
* ``.csv``: the blocks are appended to a body file beside the target; at the end the header
  line (the column names) is written and the body copied after it (a copy in bounded memory),
  the body removed, and the sidecar ``FILE.csv.meta.json`` (notes, meta, the columns'
  descriptions) written beside it before the rename: a plain CSV, as
  :func:`sfdia.io.formats.write_table` writes it;
* ``.mf4``: the first block creates the channel group (asammdf; every channel with invalidation
  bits, set where a value is missing), the next ones extend it; at the end the header gets the
  run's start time (the bus time of its first step, ``meta["t0_bus"]``) and comment; asammdf
  keeps the data blocks in its own temporary file (the system temporary directory) and writes
  the file at the end, so memory stays bounded but the end of the run costs a copy.
"""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.io.atomic import atomic_path
from sfdia.io.suffixes import STATUS_LOG_SUFFIXES
from sfdia.io.table import TIME, Table
from sfdia.provenance import jsonable

#: the status log's file types (io.suffixes' list: ``sfdia run``, ``sfdia run --obd`` check it)
SUFFIXES = STATUS_LOG_SUFFIXES


def check_status_log(path: str | Path, param: str = "status_log") -> Path:
    """``path`` as a :class:`~pathlib.Path` if its suffix is a status log's; else a
    :class:`~sfdia.errors.ConfigError` naming ``param`` and the file types allowed."""
    p = Path(path)
    suf = p.suffix.lower()
    if suf not in SUFFIXES:
        raise ConfigError(f"unsupported file type {suf or '(none)'!r}; allowed: "
                          f"{', '.join(SUFFIXES)}", param=param, value=p)
    return p


class StatusLogWriter:
    """Blocks of status rows appended to ``path`` (see the module docstring).

    ``open(columns, info)`` (``[(name, unit)]``, after ``time_s``; ``info``: the columns'
    descriptions, :func:`sfdia.io.describe.describe_columns`) starts the file; ``write(block)``
    a ``(n, 1 + len(columns))`` array; ``close(notes, meta)`` finishes and renames it;
    ``abort()`` removes the temporary file. Also a context manager (``abort`` on an
    exception)."""

    def __init__(self, path: str | Path) -> None:
        self.path = check_status_log(path)
        self.suffix = self.path.suffix.lower()
        self.columns: list[tuple[str, str]] = []
        self.info: dict[str, dict[str, Any]] = {}
        self.rows = 0  # rows written so far
        self.blocks = 0
        self.max_block = 0  # the largest block handed over (the memory bound)
        self._cm: Any = None
        self.tmp: Path | None = None
        self._pq = None
        self._schema = None
        self._body = None
        self._body_path: Path | None = None
        self._mdf = None
        self.closed = False

    # --- life cycle -----------------------------------------------------------------------------
    def open(self, columns: list[tuple[str, str]],
             info: dict[str, dict[str, Any]] | None = None) -> None:
        """Start the temporary file beside the target (raises a ConfigError if it cannot)."""
        self.columns = list(columns)
        self.info = dict(info or {})
        self._cm = atomic_path(self.path)
        try:
            self.tmp = self._cm.__enter__()
        except DataError as exc:  # atomic_path: the folder cannot be made or written in
            self._cm = None
            raise ConfigError(str(exc), param="status_log") from None
        if self.suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            fields = [pa.field(TIME, pa.float64(), metadata={"unit": "s"})]
            fields += [pa.field(n, pa.float64(), metadata={"unit": u} if u else None)
                       for n, u in self.columns]
            self._schema = pa.schema(fields)
            # the Arrow schema (with the ``sfdia`` metadata known only at the end) is stored in
            # the footer by close(), not at the start
            self._pq = pq.ParquetWriter(self.tmp, self._schema, compression="zstd",
                                        store_schema=False)
        elif self.suffix == ".csv":
            self._body_path = self.tmp.with_name(self.tmp.name + ".body")
            self._body = open(self._body_path, "w", encoding="utf-8", newline="")

    def write(self, block: np.ndarray) -> None:
        """Append rows (``time_s`` first); written at once, nothing kept."""
        n = int(block.shape[0])
        if n == 0:
            return
        if self.tmp is None or self.closed:
            raise RuntimeError("status log not open")
        self.max_block = max(self.max_block, n)
        if self.suffix == ".parquet":
            import pyarrow as pa

            # NaN -> null, as Table.from_arrays does for the whole-run writer
            arrays = [pa.array(block[:, j], mask=np.isnan(block[:, j]) if j else None)
                      for j in range(block.shape[1])]
            self._pq.write_table(pa.Table.from_arrays(arrays, schema=self._schema))
        elif self.suffix == ".csv":
            from sfdia.io.formats import csv_frame

            csv_frame(self._table(block)).write_csv(self._body, include_header=False,
                                                    null_value="")
        else:
            self._write_mf4(block)
        self.rows += n
        self.blocks += 1

    def _table(self, block: np.ndarray, notes=(), meta=None) -> Table:
        cols = {name: block[:, 1 + i] for i, (name, _) in enumerate(self.columns)}
        m = dict(meta or {})
        if self.info:
            m.setdefault("channel_info", self.info)
        return Table.from_arrays(block[:, 0], cols, dict(self.columns), list(notes), m)

    def _write_mf4(self, block: np.ndarray) -> None:
        from asammdf import MDF

        from sfdia.io.formats import mf4_signals

        if self._mdf is None:
            self._mdf = MDF(version="4.10")
            # invalidation bits on every channel: a later block may miss values
            self._mdf.append(mf4_signals(self._table(block), mask_always=True),
                             comment="sfdia table")
        else:
            cols = [np.ascontiguousarray(block[:, 1 + i]) for i in range(len(self.columns))]
            self._mdf.extend(0, [(np.ascontiguousarray(block[:, 0]), None)]
                             + [(x, np.isnan(x)) for x in cols])

    def _header_doc(self, notes: list[str], meta: dict[str, Any]) -> dict[str, Any]:
        from sfdia.io.formats import TABLE_FORMAT

        m = dict(meta)
        if self.info:
            m.setdefault("channel_info", self.info)
        return {"format": TABLE_FORMAT, "units": dict(self.columns), "notes": list(notes),
                "meta": jsonable(m, strict=False)}

    def close(self, notes: list[str] | None = None, meta: dict[str, Any] | None = None) -> Path:
        """Finish the file (metadata, notes) and rename it onto the target; returns the path."""
        if self.closed:
            return self.path
        notes, meta = list(notes or []), dict(meta or {})
        try:
            if self.suffix == ".parquet":
                doc = json.dumps(self._header_doc(notes, meta))
                schema = self._schema.with_metadata({"sfdia": doc})
                self._pq.add_key_value_metadata({
                    "ARROW:schema": base64.b64encode(schema.serialize().to_pybytes()).decode(),
                    "sfdia": doc})
                self._pq.close()
                self._pq = None
            elif self.suffix == ".csv":
                self._finish_csv(notes, meta)
            else:
                self._finish_mf4(notes, meta)
        except BaseException as exc:
            self.abort(exc)
            raise
        self.closed = True
        self._cm.__exit__(None, None, None)  # the rename
        return self.path

    def _finish_csv(self, notes: list[str], meta: dict[str, Any]) -> None:
        from sfdia.io.formats import csv_sidecar_doc, write_csv_body, write_csv_sidecar

        self._body.close()
        self._body = None
        # the header exactly as the whole-table writer makes it: an empty table, then the body
        empty = self._table(np.empty((0, 1 + len(self.columns))), notes, meta)
        write_csv_body(empty, self.tmp)
        with open(self.tmp, "a", encoding="utf-8", newline="") as out, \
                open(self._body_path, encoding="utf-8", newline="") as body:
            shutil.copyfileobj(body, out, 1 << 20)
        self._body_path.unlink()
        write_csv_sidecar(csv_sidecar_doc(empty, rows=self.rows), self.tmp, self.path)

    def _finish_mf4(self, notes: list[str], meta: dict[str, Any]) -> None:
        from asammdf import MDF

        from sfdia.io.formats import mf4_save, mf4_set_header

        mdf = self._mdf if self._mdf is not None else MDF(version="4.10")
        self._mdf = None
        mf4_set_header(mdf, self._header_doc(notes, meta), meta)
        mf4_save(mdf, self.tmp)

    def abort(self, exc: BaseException | None = None) -> None:
        """Drop the temporary file(s): nothing appears under the final name."""
        if self.closed or self._cm is None:
            return
        self.closed = True
        with contextlib.suppress(Exception):
            if self._pq is not None:
                self._pq.close()
        with contextlib.suppress(Exception):
            if self._body is not None:
                self._body.close()
        with contextlib.suppress(Exception):
            if self._mdf is not None:
                self._mdf.close()
        if self._body_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self._body_path.unlink()
        err = exc if exc is not None else RuntimeError("status log aborted")
        with contextlib.suppress(BaseException):
            self._cm.__exit__(type(err), err, None)  # removes the temporary file

    def __enter__(self) -> StatusLogWriter:
        return self

    def __exit__(self, et, ev, tb) -> None:
        if et is not None:
            self.abort(ev)


__all__ = ["SUFFIXES", "StatusLogWriter", "check_status_log"]
