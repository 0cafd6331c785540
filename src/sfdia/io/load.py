"""Load recorded data for the scheme: read any supported file, keep the configuration's channels,
put it on the scheme's fixed-rate grid. Several files are joined in time with a gap between them,
so no estimator ever sees one recording run into the next."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io import remote
from sfdia.io.table import TIME, Table
from sfdia.signals import SensorConfig


def on_grid(t: np.ndarray, rate_hz: float) -> bool:
    """True if every time step of ``t`` is the sample time 1/``rate_hz`` (to 0.1 %)."""
    if len(t) < 2:
        return True
    dt = np.diff(t)
    ts = 1.0 / rate_hz
    return bool(np.all(np.abs(dt - ts) <= 1e-3 * ts + 1e-9))


def grid_runs(t: np.ndarray, rate_hz: float) -> list[tuple[int, int]]:
    """[a, b) runs of samples on the uniform grid of ``rate_hz`` (steps of 1/``rate_hz`` to
    0.1 %, as :func:`on_grid`), split where the time jumps over a gap (a resampled recording's
    gaps, docs/data.md)."""
    if t.size < 2:
        return [(0, int(t.size))]
    ts = 1.0 / rate_hz
    cut = np.flatnonzero(np.abs(np.diff(t) - ts) > 1e-3 * ts + 1e-9) + 1
    bounds = [0, *cut.tolist(), int(t.size)]
    return [(a, b) for a, b in itertools.pairwise(bounds) if b > a]


def recording_runs(t: np.ndarray, rate_hz: float) -> list[tuple[int, int]]:
    """:func:`grid_runs` of a recording a scheme replays with its state carried over the gaps;
    a DataError for data at another rate (steps shorter than the grid's, or gaps at more than
    half the steps: each sample would run as a stretch of its own, the filters at the wrong
    speed — silently wrong numbers)."""
    t = np.asarray(t, dtype=np.float64)
    if t.size >= 3:
        dt = np.diff(t)
        ts = 1.0 / rate_hz
        off = np.abs(dt - ts) > 1e-3 * ts + 1e-9
        if np.any(dt < ts * (1.0 - 1e-3) - 1e-9) or off.mean() > 0.5:
            raise DataError(
                f"data is not sampled at the scheme's {rate_hz:g} Hz (median time step "
                f"{np.median(dt):.4g} s, {int(off.sum())} of {dt.size} steps off the grid); "
                "resample it onto the scheme's grid first (sfdia.io.load.load_data(..., "
                "rate_hz))")
    return grid_runs(t, rate_hz)


def load_data(path: str | Path, config: SensorConfig, rate_hz: float | None = None) -> Table:
    """One file → a Table with exactly ``config``'s channels, resampled to ``rate_hz`` if given.

    ``path`` may be an fsspec URL (``s3://…``, ``memory://…``): the file is fetched to a local
    copy, read and the copy deleted (kept for the next read within
    :func:`sfdia.io.remote.shared_copies`); the table's ``source``, its notes and its errors
    name the URL (:mod:`sfdia.io.remote`)."""
    if remote.is_url(path):
        with remote.local_copy(path) as local:
            table = load_data(local, config, rate_hz)
        remote.rename_source(table.meta, table.notes, str(local), str(path))
        return table
    return _load_local(Path(path), config, rate_hz)


def _load_local(p: Path, config: SensorConfig, rate_hz: float | None) -> Table:
    """:func:`load_data` of a local file."""
    from sfdia.io.formats import read_table

    table = read_table(p, config=config)
    if rate_hz is not None and table.t.size:
        # float64 carries ~16 digits: at 1e15 s a time step of 0.2 s is not representable, and
        # every grid time would be off by up to a sample (a time unit read wrongly, usually)
        t_max = float(np.max(np.abs(table.t)))
        if np.spacing(t_max) > 0.25e-3 / rate_hz:
            raise DataError(
                f"{p}: time values reach {t_max:.6g} s, where a float64 time resolves only "
                f"{np.spacing(t_max):.3g} s: too coarse for a {rate_hz:g} Hz grid; subtract the "
                "start time, or check the time unit (milliseconds or microseconds read as s?)")
    if rate_hz is not None and not on_grid(table.t, rate_hz):
        from sfdia.io.resample import resample

        table = resample(table, rate_hz)
    table.meta.setdefault("source", str(p))
    return table


def load_many(paths: Sequence[str | Path], config: SensorConfig, rate_hz: float) -> Table:
    """Several files joined in time, each on the ``rate_hz`` grid, one missing sample between them
    (local paths or URLs, :func:`load_data`).

    ``meta["parts"]`` keeps each file's own meta with its time offset in the joined table.
    """
    if not paths:
        raise DataError("no data files given")
    tables = [load_data(p, config, rate_hz) for p in paths]
    if len(tables) == 1:
        return tables[0]
    return join_recordings(tables, [str(p) for p in paths], rate_hz)


def join_recordings(tables: Sequence[Table], sources: Sequence[str], rate_hz: float,
                    meta: dict | None = None) -> Table:
    """Recordings (each on the ``rate_hz`` grid, the same channels) joined in time, one missing
    sample between them, so no estimator's history and no filter runs from one into the next.

    ``meta["parts"]`` keeps each recording's source (``file``), its own meta and its time offset
    in the joined table (:func:`sfdia.training.robust.recording_ranges` splits on them again).
    """
    if not tables:
        raise DataError("no recordings to join")
    dt = 1.0 / rate_hz
    frames, notes, t0 = [], [], 0.0
    parts = []
    for src, tab in zip(sources, tables, strict=True):
        t = tab.t - tab.t[0] + t0
        parts.append({"file": str(src), "offset_s": float(t0 - tab.t[0]), "start_s": float(t[0]),
                      "end_s": float(t[-1]), "meta": tab.meta})
        f = tab.frame.with_columns(pl.Series(TIME, t))
        if frames and f.schema != frames[0].schema:
            raise DataError(f"{src}: its channels {f.columns} differ from the first recording's "
                            f"{frames[0].columns}; only recordings of the same channels join")
        frames.append(f)
        gap = {TIME: [t[-1] + dt]} | {c: [None] for c in tab.channels}
        frames.append(pl.DataFrame(gap, schema=f.schema))
        notes.extend(f"{Path(src).name}: {n}" for n in tab.notes)
        t0 = t[-1] + 2 * dt
    frame = pl.concat(frames[:-1])
    notes.append(f"{len(tables)} recordings joined in time with one missing sample between them")
    units: dict[str, str] = {}
    for tab in tables:
        units.update(tab.units)
    return Table(frame, units, notes,
                 {"source": ", ".join(str(s) for s in sources), "files": [str(s) for s in sources],
                  "rate_hz": rate_hz, "parts": parts, **(meta or {})})
