"""The one in-memory shape of time-series data in sfdia.

A :class:`Table` is a polars DataFrame whose first column ``time_s`` (float64, seconds, strictly
increasing) is the time index, followed by one float64 column per channel, plus the channels' units
and a list of notes saying what a reader repaired or how gaps were handled. Missing values are nulls
in the frame (NaN in NumPy views): never silently filled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

from sfdia.errors import DataError

TIME = "time_s"


@dataclass
class Table:
    """Time-indexed channels: ``frame`` (``time_s`` + channels), ``units``, ``notes``, ``meta``."""

    frame: pl.DataFrame
    units: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if TIME not in self.frame.columns:
            raise DataError(f"table has no {TIME!r} column; columns: {', '.join(self.frame.columns)}")

    @property
    def channels(self) -> list[str]:
        return [c for c in self.frame.columns if c != TIME]

    @property
    def t(self) -> np.ndarray:
        return self.frame[TIME].to_numpy().astype(np.float64, copy=False)

    def __len__(self) -> int:
        return self.frame.height

    def array(self, names: list[str]) -> np.ndarray:
        """Columns ``names`` as a C-contiguous float64 array (n, len(names)); nulls become NaN."""
        missing = [n for n in names if n not in self.frame.columns]
        if missing:
            raise DataError(
                f"data has no channel(s) {', '.join(missing)}; it has: {', '.join(self.channels)}"
            )
        cols = [self.frame[n].cast(pl.Float64).fill_null(np.nan).to_numpy() for n in names]
        return np.ascontiguousarray(np.column_stack(cols), dtype=np.float64) if cols else np.empty(
            (len(self), 0)
        )

    @classmethod
    def from_arrays(
        cls,
        t: np.ndarray,
        columns: dict[str, np.ndarray],
        units: dict[str, str] | None = None,
        notes: list[str] | None = None,
        meta: dict[str, Any] | None = None,
    ) -> Table:
        data = {TIME: np.asarray(t, dtype=np.float64)}
        data.update({k: np.asarray(v, dtype=np.float64) for k, v in columns.items()})
        frame = pl.DataFrame(data).fill_nan(None)
        return cls(frame, dict(units or {}), list(notes or []), dict(meta or {}))


def first_non_increasing(t: np.ndarray) -> tuple[int, str] | None:
    """Index of the first time value that does not follow its predecessor strictly, and whether
    it "repeats" or "goes backwards"; None when time strictly increases."""
    d = np.diff(t)
    bad = np.flatnonzero(~(d > 0))
    if not bad.size:
        return None
    return int(bad[0]) + 1, "repeats" if d[bad[0]] == 0 else "goes backwards"
