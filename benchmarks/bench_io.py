"""Data input/output figures: CSV/Parquet/MF4 write and read, OBD log parsing, resampling, hygiene.

Run: ``python benchmarks/bench_io.py``. No targets are set for these blocks in the issues; the
figures show the scale (an hour of 10 channels at 100 Hz is 360 000 rows).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sfdia.io.formats import read_table, write_table
from sfdia.io.hygiene import check
from sfdia.io.obd import read_obd_csv
from sfdia.io.resample import resample
from sfdia.io.table import Table


def _timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    rng = np.random.default_rng(0)
    n, k = 360_000, 10
    t = np.arange(n) / 100.0
    cols = {f"ch{i}": rng.normal(size=n).cumsum() for i in range(k)}
    cols["ch0"][rng.integers(0, n, 500)] = np.nan
    tab = Table.from_arrays(t, cols, {c: "u" for c in cols})
    print(f"table: {n} rows x {k} channels (1 h at 100 Hz)")
    with tempfile.TemporaryDirectory() as d:
        for suf in (".csv", ".parquet", ".mf4"):
            p = Path(d) / f"x{suf}"
            tw, _ = _timed(lambda p=p: write_table(tab, p), 1)
            tr, _ = _timed(lambda p=p: read_table(p), 1)
            size = p.stat().st_size / 1e6
            print(f"  {suf:9s} write {tw:6.2f} s ({n / tw / 1e6:5.2f} M rows/s)   "
                  f"read {tr:6.2f} s ({n / tr / 1e6:5.2f} M rows/s)   {size:6.1f} MB")
    tr, _ = _timed(lambda: resample(tab, 10.0), 3)
    print(f"  resample 100 Hz -> 10 Hz linear: {tr * 1e3:7.1f} ms ({n * k / tr / 1e6:.1f} M values/s)")
    tr, _ = _timed(lambda: resample(tab, 10.0, method="mean"), 3)
    print(f"  resample 100 Hz -> 10 Hz mean:   {tr * 1e3:7.1f} ms")
    tr, _ = _timed(lambda: resample(tab, 200.0), 3)
    print(f"  resample 100 Hz -> 200 Hz linear: {tr * 1e3:6.1f} ms")
    th, _ = _timed(lambda: check(tab), 1)
    print(f"  hygiene check (no config): {th:.2f} s")

    shared = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "obd_toyota_etios"
    files = sorted(shared.glob("*.csv"))
    if files:
        tr, tabs = _timed(lambda: [read_obd_csv(f) for f in files], 3)
        rows = sum(len(x) for x in tabs)
        print(f"OBD logs: {len(files)} files, {rows} rows x 27: {tr:.2f} s "
              f"({rows / tr / 1e3:.0f} k rows/s)")
    else:
        print("OBD logs: ../shared/data/obd_toyota_etios absent, skipped")


if __name__ == "__main__":
    main()
