"""Readers and writers by suffix: round trips (units, notes, missing values), atomic writes, errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sfdia.errors import DataError
from sfdia.io import formats
from sfdia.io.formats import read_table, write_table
from sfdia.io.obd import TIME_NAMES
from sfdia.io.table import Table
from sfdia.signals import config_from_dict


def _table() -> Table:
    t = np.arange(8) * 0.2
    bp = np.array([100.0, 101.5, np.nan, 1 / 3, 1e-300, -2.5e17, 0.1 + 0.2, 5e-324])
    return Table.from_arrays(
        t, {"BP": bp, "CT": np.linspace(80, 90, 8), "flag (x)": np.ones(8)},
        {"BP": "kPa", "CT": "degC"}, notes=["one repair", "another"], meta={"k": [1, 2], "s": "v"},
    )


def _same(a: Table, b: Table, csv: bool = False) -> None:
    """Same channels, values (bit for bit), units; times bit for bit too, except that a CSV
    prints them as the rate implies (within 1 µs)."""
    assert a.channels == b.channels
    assert np.array_equal(formats.csv_times(a.t) if csv else a.t, b.t)
    assert np.all(np.abs(a.t - b.t) <= 1e-6)
    for c in a.channels:
        assert np.array_equal(a.array([c]), b.array([c]), equal_nan=True), c
        assert a.units.get(c, "") == b.units.get(c, ""), c


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".mf4"])
def test_round_trip_keeps_values_units_notes_meta(tmp_path: Path, suffix: str) -> None:
    tab = _table()
    p = write_table(tab, tmp_path / f"x{suffix}")
    back = read_table(p)
    _same(tab, back, csv=suffix == ".csv")
    assert back.notes == tab.notes
    assert back.meta["k"] == [1, 2] and back.meta["s"] == "v"
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temp file left


def test_csv_header_convention(tmp_path: Path) -> None:
    import json

    p = write_table(_table(), tmp_path / "x.csv")
    lines = p.read_text().splitlines()
    # a plain CSV: the header first, no comment lines; unit in brackets; a unitless name that
    # ends in a bracket gets an explicit empty unit
    assert lines[0] == "time_s [s],BP [kPa],CT [degC],flag (x) []"
    assert not [ln for ln in lines if ln.startswith("#")] and len(lines) == 9
    # times as the rate implies: 3 * 0.2 is 0.6000000000000001 in float64, printed 0.6
    assert [ln.split(",")[0] for ln in lines[1:]] == ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0",
                                                       "1.2", "1.4"]
    side = json.loads((tmp_path / "x.csv.meta.json").read_text())
    assert side["notes"] == ["one repair", "another"] and side["meta"] == {"k": [1, 2], "s": "v"}
    assert side["csv"] == "x.csv" and side["rows"] == 8
    assert [c["header"] for c in side["columns"]] == lines[0].split(",")


def test_parquet_units_in_field_metadata(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    p = write_table(_table(), tmp_path / "x.parquet")
    schema = pq.read_schema(p)
    assert schema.field("BP").metadata[b"unit"] == b"kPa"
    assert schema.field("time_s").metadata[b"unit"] == b"s"


def test_foreign_parquet_with_timestamps_and_strings(tmp_path: Path) -> None:
    from datetime import datetime, timedelta

    base = datetime(2024, 1, 1, 12)
    df = pl.DataFrame({
        "timestamp": [base + timedelta(milliseconds=100 * i) for i in range(5)],
        "rpm": [800, 900, 1000, 1100, 1200],
        "gear": ["N", "1", "1", "2", "2"],
    })
    p = tmp_path / "foreign.parquet"
    df.write_parquet(p)
    tab = read_table(p)
    assert tab.channels == ["rpm"]
    assert np.allclose(tab.t, np.arange(5) * 0.1)
    assert any("gear" in n for n in tab.notes)


def test_mf4_groups_on_different_time_bases(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t1 = np.arange(0, 10.01, 0.1)
    t2 = np.arange(0, 10.01, 1.0)
    mdf.append([Signal(2 * t1, t1, name="fast", unit="kPa")])
    mdf.append([Signal(3 * t2 + 1, t2, name="slow", unit="degC")])
    p = tmp_path / "two.mf4"
    mdf.save(p, overwrite=True)
    mdf.close()
    tab = read_table(p)
    assert tab.units == {"fast": "kPa", "slow": "degC"}
    assert len(tab) == t1.size
    # the slow channel, linear in time, is interpolated exactly onto the fast time base
    assert np.allclose(tab.array(["slow"])[:, 0], 3 * tab.t + 1)
    assert any("different time bases" in n for n in tab.notes)
    tab2 = read_table(p, rate_hz=2.0)
    assert np.allclose(np.diff(tab2.t), 0.5)


def test_config_selects_orders_and_checks(tmp_path: Path) -> None:
    cfg = config_from_dict({
        "config": {"name": "two"},
        "sensors": {"CT": {"unit": "degC", "range": [0, 130], "role": "monitored"},
                    "BP": {"unit": "kPa", "range": [0, 300]}},
    })
    p = write_table(_table(), tmp_path / "x.parquet")
    tab = read_table(p, config=cfg)
    assert tab.channels == ["CT", "BP"]
    assert any("not used: flag (x)" in n for n in tab.notes)
    cfg_missing = config_from_dict({
        "config": {"name": "three"},
        "sensors": {"CT": {"unit": "degC", "range": [0, 130], "role": "monitored"},
                    "OP": {"unit": "kPa", "range": [0, 1000]}},
    })
    with pytest.raises(DataError, match=r"x\.parquet.*needs channel\(s\) OP that the file lacks"):
        read_table(p, config=cfg_missing)
    cfg_unit = config_from_dict({
        "config": {"name": "u"},
        "sensors": {"CT": {"unit": "K", "range": [0, 500], "role": "monitored"},
                    "BP": {"unit": "kPa", "range": [0, 300]}},
    })
    with pytest.raises(DataError, match=r"'CT' is in 'degC' but configuration 'u' expects 'K'"):
        read_table(p, config=cfg_unit)


def test_atomic_write_keeps_old_file_on_failure(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "x.csv"
    target.write_text("old")

    def broken(table: Table, tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk full")

    monkeypatch.setitem(formats._WRITERS, ".csv", broken)
    with pytest.raises(RuntimeError):
        write_table(_table(), target)
    assert target.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["x.csv"]


# --- errors ------------------------------------------------------------------------------
def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"nope\.csv: no such file"):
        read_table(tmp_path / "nope.csv")


def test_unknown_suffix(tmp_path: Path) -> None:
    (tmp_path / "x.xlsx").write_text("a")
    with pytest.raises(DataError, match=r"unknown file type '\.xlsx'; readable: \.csv"):
        read_table(tmp_path / "x.xlsx")
    with pytest.raises(DataError, match=r"cannot write file type '\.txt'; writable"):
        write_table(_table(), tmp_path / "x.txt")


@pytest.mark.parametrize("content", ["", "# only a comment\n", "a,b\n"])
def test_empty_files(tmp_path: Path, content: str) -> None:
    p = tmp_path / "e.csv"
    p.write_text(content)
    with pytest.raises(DataError, match=r"e\.csv: (empty file|no data rows)"):
        read_table(p)


def test_not_parquet_not_mdf(tmp_path: Path) -> None:
    for name in ("bad.parquet", "bad.mf4"):
        (tmp_path / name).write_text("this is text")
        with pytest.raises(DataError, match=name.replace(".", r"\.") + ": not a readable"):
            read_table(tmp_path / name)


def test_non_numeric_cell_names_line_and_column(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("time_s,BP,CT\n0,1,2\n1,1,hot\n2,1,2\n")
    with pytest.raises(DataError, match=r"x\.csv: line 3, column 'CT': 'hot' is not a number"):
        read_table(p)


def test_malformed_middle_row(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("time_s,BP,CT\n0,1,2\n1,1\n2,1,2\n3,1,2\n")
    with pytest.raises(DataError, match=r"x\.csv: line 3: 2 values, expected 3"):
        read_table(p)


@pytest.mark.parametrize("times, what", [("0,1,1,2", "repeats"), ("0,2,1,3", "goes backwards")])
def test_non_monotonic_time(tmp_path: Path, times: str, what: str) -> None:
    p = tmp_path / "x.csv"
    p.write_text("time,BP\n" + "".join(f"{t},5\n" for t in times.split(",")))
    with pytest.raises(DataError, match=rf"x\.csv: line 4, time column 'time': time {what}"):
        read_table(p)


def test_non_monotonic_time_parquet(tmp_path: Path) -> None:
    p = tmp_path / "x.parquet"
    pl.DataFrame({"time_s": [0.0, 1.0, 0.5], "BP": [1.0, 2.0, 3.0]}).write_parquet(p)
    with pytest.raises(DataError, match=r"time goes backwards at sample 2"):
        read_table(p)


def test_time_column_units_iso_and_named(tmp_path: Path) -> None:
    p = tmp_path / "ms.csv"
    p.write_text("t [ms],BP [kPa]\n0,1\n100,2\n200,3\n")
    assert np.allclose(read_table(p).t, [0, 0.1, 0.2])
    p = tmp_path / "iso.csv"
    p.write_text("timestamp,BP\n2024-01-01T00:00:00,1\n2024-01-01T00:00:00.5,2\n")
    tab = read_table(p)
    assert np.allclose(tab.t, [0, 0.5]) and tab.meta["start_time"].startswith("2024-01-01")
    p = tmp_path / "named.csv"
    p.write_text("clock,BP\n0,1\n2,2\n")
    assert np.allclose(read_table(p, time_column="clock").t, [0, 2])
    with pytest.raises(DataError, match=r"no time column 'zeit'; columns: clock, BP"):
        read_table(p, time_column="zeit")


def test_semicolon_decimal_comma(tmp_path: Path) -> None:
    p = tmp_path / "eu.csv"
    p.write_text("time_s;BP [kPa]\n0;101,5\n0,5;99,25\n")
    tab = read_table(p)
    assert np.allclose(tab.t, [0, 0.5]) and np.allclose(tab.array(["BP"])[:, 0], [101.5, 99.25])


# --- property: CSV round trip ----------------------------------------------------------------
_names = st.text(
    alphabet=st.characters(codec="ascii", categories=["L", "N"], include_characters="_ -()[]"),
    min_size=1, max_size=12,
).map(str.strip).filter(lambda s: s and s.lower() not in TIME_NAMES)
_units = st.sampled_from(["", "kPa", "degC", "%", "rpm", "km/h"])
_values = st.floats(allow_nan=True, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    names=st.lists(_names, min_size=1, max_size=4, unique=True),
    data=st.data(),
)
def test_csv_round_trip_property(tmp_path: Path, names: list[str], data) -> None:
    n = data.draw(st.integers(1, 12))
    # strictly increasing times from positive steps
    steps = data.draw(st.lists(st.floats(1e-3, 1e3), min_size=n, max_size=n))
    t = np.cumsum(steps) - steps[0]
    cols = {nm: np.array(data.draw(st.lists(_values, min_size=n, max_size=n))) for nm in names}
    units = {nm: data.draw(_units) for nm in names}
    tab = Table.from_arrays(t, cols, units)
    back = read_table(write_table(tab, tmp_path / "p.csv"))
    # a name ending in a bracketed unit-like text stays a name: the writer adds "[]"
    _same(tab, back, csv=True)
    assert all(math.isfinite(x) or math.isnan(x) for x in back.array(back.channels).ravel())


def test_the_registry_reads_and_writes_exactly_the_owners_suffixes():
    """io.suffixes owns every file-type list; the table registry and the CAN-log readers agree
    with it, and the commands check against it."""
    from sfdia.cli import convert, simulate, validate
    from sfdia.evaluation import apply
    from sfdia.io import canlog, suffixes
    from sfdia.io.formats import readable_suffixes, writable_suffixes
    from sfdia.realtime import statuslog

    assert readable_suffixes() == sorted(suffixes.TABLE_FORMATS)
    assert writable_suffixes() == sorted(suffixes.WRITABLE_SUFFIXES)
    assert set(suffixes.FORMAT_SUFFIX.values()) <= set(suffixes.WRITABLE_SUFFIXES)
    assert canlog.PYTHON_CAN_SUFFIXES is suffixes.PYTHON_CAN_LOGS
    assert suffixes.LOG_SUFFIXES == (".csv", ".parquet", ".pq", ".mdf", ".mf4", ".log", ".asc",
                                     ".blf", ".trc")
    assert apply.LOG_SUFFIXES is suffixes.LOG_SUFFIXES
    assert statuslog.SUFFIXES is suffixes.STATUS_LOG_SUFFIXES
    assert simulate.OUT_SUFFIXES is convert.OUT_SUFFIXES is suffixes.WRITABLE_SUFFIXES
    assert validate.OUT_FORMATS == {"parquet": ".parquet", "csv": ".csv", "mf4": ".mf4"}


def test_status_log_columns_have_one_owner():
    from sfdia.io.describe import MONITORED_SUFFIXES, SUFFIXES, status_log_columns
    from sfdia.signals import load_config

    cfg = load_config("hdde9")
    cols = status_log_columns(cfg)
    mon = cfg.monitored[0]
    i = [c for c, _ in cols].index(f"{mon}_est")
    assert [c for c, _ in cols[i:i + 7]] == [f"{mon}_{x}" for x in MONITORED_SUFFIXES]
    assert dict(cols)[f"{mon}_accommodated"] == "-" and dict(cols)[f"{mon}_res"] == cfg[mon].unit
    assert set(MONITORED_SUFFIXES) <= set(SUFFIXES)  # each one described
    assert cols[-2:] == [("learning", "-"), ("compute_ms", "ms")]
    assert len(cols) == 3 * len(cfg.sensors) + 7 * len(cfg.monitored) + len(cfg.sensors) + 2
