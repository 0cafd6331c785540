"""The OBD-II / wide-CSV reader: every quirk of the carOBD logs, on small synthetic files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sfdia.errors import DataError
from sfdia.io.formats import read_table
from sfdia.io.obd import read_obd_csv, read_wide_csv, split_header_name

HEADER = "ENGINE_RUN_TINE (),ENGINE_RPM (),COOLANT_TEMPERATURE (),INTAKE_MANIFOLD_PRESSURE ()"


def _write(tmp_path: Path, text: str, name: str = "obd.csv") -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode())
    return p


def _rows(n: int, fmt: str = "{:.6f}", sep: str = ", ", trailing: str = ",") -> str:
    out = []
    for i in range(n):
        vals = [i // 2, 800 + i, 80 + i % 3, 30 + i % 5]
        out.append(sep.join(fmt.format(v) for v in vals) + trailing)
    return "\r\n".join(out) + "\r\n"


@pytest.mark.parametrize("name, unit", [
    ("BP [kPa]", ("BP", "kPa")), ("RPM ()", ("RPM", "")), ("CT (degC)", ("CT", "degC")),
    ("plain", ("plain", "")), (' "q [x]" ', ("q", "x")), ("a [b] []", ("a [b]", "")),
])
def test_split_header_name(name: str, unit: tuple[str, str]) -> None:
    assert split_header_name(name) == unit


def test_carobd_quirks_are_repaired_and_reported(tmp_path: Path) -> None:
    # trailing comma on every row, CRLF, misspelt header, truncated last line
    text = HEADER + "\r\n" + _rows(10) + "4.000000, 810.0"
    tab = read_obd_csv(_write(tmp_path, text))
    assert tab.channels == ["ENGINE_RUN_TIME", "ENGINE_RPM", "COOLANT_TEMPERATURE",
                            "INTAKE_MANIFOLD_PRESSURE"]
    assert len(tab) == 10
    assert np.array_equal(tab.t, np.arange(10.0))  # implicit 1 Hz
    assert tab.units["ENGINE_RPM"] == "rpm" and tab.units["INTAKE_MANIFOLD_PRESSURE"] == "kPa"
    notes = " | ".join(tab.notes)
    assert "misspelt 'ENGINE_RUN_TINE' renamed to 'ENGINE_RUN_TIME'" in notes
    assert "trailing delimiter" in notes
    assert "line 12: truncated last line (2 of 4 values) dropped" in notes
    assert "implicit time base at 1 Hz" in notes
    assert "units of 4 channel(s) taken from the OBD-II" in notes
    assert np.array_equal(tab.array(["ENGINE_RPM"])[:, 0], 800 + np.arange(10.0))


def test_other_number_formatting_without_trailing_comma(tmp_path: Path) -> None:
    text = HEADER + "\n" + _rows(6, fmt="{:g}", sep=",", trailing="").replace("\r\n", "\n")
    tab = read_obd_csv(_write(tmp_path, text))
    assert len(tab) == 6 and not any("trailing" in n for n in tab.notes)
    assert np.array_equal(tab.array(["COOLANT_TEMPERATURE"])[:, 0], [80, 81, 82, 80, 81, 82])


def test_fewer_values_than_header_names(tmp_path: Path) -> None:
    text = HEADER + ",EXTRA ()\n" + _rows(5, trailing=",").replace("\r\n", "\n")
    tab = read_obd_csv(_write(tmp_path, text))
    assert "EXTRA" not in tab.channels and len(tab.channels) == 4
    assert any("rows carry 4 values but the header names 5" in n and "EXTRA" in n for n in tab.notes)


def test_rate_and_engine_clock(tmp_path: Path) -> None:
    # run-time counter advancing 1 s every 2 rows, with one 10 s jump: rows at ~2 per second
    rt = [0, 0] + [1 + i // 2 for i in range(40)]
    rt[30:] = [r + 10 for r in rt[30:]]
    lines = [f"{r},{800 + i},85,30" for i, r in enumerate(rt)]
    p = _write(tmp_path, HEADER + "\n" + "\n".join(lines) + "\n")
    tab = read_obd_csv(p)
    assert tab.meta["clock_channel"] == "ENGINE_RUN_TIME"
    assert 1.0 < tab.meta["clock_rows_per_s"] < 2.0
    assert any("rows per engine-run second" in n for n in tab.notes)
    assert tab.meta["clock_jumps"] == [[30.0, 11.0]]
    tab2 = read_obd_csv(p, rate_hz=2.0)
    assert np.allclose(np.diff(tab2.t), 0.5) and "implicit time base at 2 Hz" in tab2.notes[-3]


def test_bad_rows_error_or_blank(tmp_path: Path) -> None:
    text = HEADER + "\n1,800,85,30\n2,800\n3,800,85,30\n4,800,85,30\n"
    p = _write(tmp_path, text)
    with pytest.raises(DataError, match=r"obd\.csv: line 3: 2 values, expected 4"):
        read_obd_csv(p)
    tab = read_obd_csv(p, bad_rows="blank")
    assert len(tab) == 4 and np.isnan(tab.array(["ENGINE_RPM"])[1, 0])
    assert any("wrong length made missing samples: 1 (lines 3)" in n for n in tab.notes)


def test_missing_cells_are_nulls_and_counted(tmp_path: Path) -> None:
    text = "time_s,A,B\n0,1,NaN\n1,,2\n2,3,NO DATA\n"
    tab = read_wide_csv(_write(tmp_path, text, "w.csv"))
    a, b = tab.array(["A"])[:, 0], tab.array(["B"])[:, 0]
    assert np.isnan(a[1]) and np.isnan(b[0]) and np.isnan(b[2]) and a[2] == 3
    assert tab.frame["A"].null_count() == 1
    assert any("missing values (kept missing): A 1, B 2" in n for n in tab.notes)


def test_wide_csv_with_time_column_and_rate_hz(tmp_path: Path) -> None:
    text = "Time [s],RPM,SPEED\n0.0,800,0\n0.5,900,1\n1.0,1000,2\n"
    tab = read_table(_write(tmp_path, text, "user.csv"), rate_hz=10.0)
    assert np.allclose(tab.t, [0, 0.5, 1.0])
    assert tab.units == {"RPM": "rpm", "SPEED": "km/h"}  # python-OBD names
    assert any("rate_hz=10 not used" in n for n in tab.notes)


def test_header_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"duplicate column name\(s\) A"):
        read_wide_csv(_write(tmp_path, "A,A\n1,2\n", "d.csv"))
    with pytest.raises(DataError, match=r"line 2: 3 values but the header names only 2"):
        read_wide_csv(_write(tmp_path, "A,B\n1,2,3\n1,2,3\n", "w.csv"))
    with pytest.raises(DataError, match=r"time column 'time' has unit 'fortnights'"):
        read_wide_csv(_write(tmp_path, "time [fortnights],B\n1,2\n2,3\n", "u.csv"))
    with pytest.raises(DataError, match=r"line 3, time column 'time_s': missing time value"):
        read_wide_csv(_write(tmp_path, "time_s,B\n1,2\n,3\n", "m.csv"))
    with pytest.raises(DataError, match=r"no data channels besides the time column"):
        read_wide_csv(_write(tmp_path, "time_s\n1\n2\n", "o.csv"))


def test_latin1_file(tmp_path: Path) -> None:
    p = tmp_path / "l.csv"
    p.write_bytes("temp [\xb0C],B\n1,2\n".encode("latin-1"))
    tab = read_wide_csv(p)
    assert tab.units["temp"] == "°C" and any("Latin-1" in n for n in tab.notes)


def test_fast_and_tolerant_paths_agree(tmp_path: Path) -> None:
    body = _rows(50)
    clean = read_obd_csv(_write(tmp_path, HEADER + "\r\n" + body, "clean.csv"))
    # a blank line and quoted cells send the file through the tolerant (csv module) path
    lines = body.split("\r\n")
    lines.insert(20, "")
    lines[5] = ",".join(f'"{c.strip()}"' for c in lines[5].split(",")[:-1]) + ","
    odd = read_obd_csv(_write(tmp_path, HEADER + "\r\n" + "\r\n".join(lines), "odd.csv"))
    assert any("1 blank line(s) skipped" in n for n in odd.notes)
    assert clean.channels == odd.channels and clean.units == odd.units
    assert np.array_equal(clean.array(clean.channels), odd.array(odd.channels))


_FORMATS = st.sampled_from(["{:.6f}", "{:g}", "{!r}", "{:.3e}", " {:.6f}", "{:.2f} "])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    values=st.lists(st.lists(st.floats(-1e5, 1e5), min_size=3, max_size=3), min_size=2, max_size=8),
    fmt=_FORMATS, trailing=st.booleans(), crlf=st.booleans(),
)
def test_number_formatting_property(tmp_path: Path, values, fmt: str, trailing: bool,
                                    crlf: bool) -> None:
    """Whatever the logger's number format and line ends, each cell reads as float(cell text)."""
    nl = "\r\n" if crlf else "\n"
    cells = [[fmt.format(v) for v in row] for row in values]
    text = "A (),B (),C ()" + nl + nl.join(
        ",".join(r) + ("," if trailing else "") for r in cells) + nl
    tab = read_wide_csv(_write(tmp_path, text, "f.csv"))
    expect = np.array([[float(c) for c in r] for r in cells])
    assert np.array_equal(tab.array(["A", "B", "C"]), expect)
    assert np.array_equal(tab.t, np.arange(len(values), dtype=float))
