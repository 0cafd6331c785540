"""`sfdia convert` end to end through the command line."""

from __future__ import annotations

import can
import numpy as np
import polars as pl
import pytest

from sfdia.cli import main


def _write(tmp_path, messages, suffix):
    p = tmp_path / f"bus{suffix}"
    with can.Logger(str(p)) as lg:
        for m in messages:
            lg.on_message_received(m)
    return p


def test_convert_real_log_to_parquet(shared_data, tmp_path, capsys):
    log = shared_data / "j1939_truck" / "research_truck_drive_normal.log"
    if not log.is_file():
        pytest.skip(f"{log} is absent")
    out = tmp_path / "t.parquet"
    assert main(["convert", str(log), "--out", str(out), "--rate-hz", "20"]) == 0
    df = pl.read_parquet(out)
    assert df.columns[0] == "time_s" and {"RPM", "CT", "BP", "VTS"} <= set(df.columns)
    assert df.height == 600
    assert df["CT"].drop_nulls().min() == 92.0
    err = capsys.readouterr().err
    assert "RPM" in err and "not available" in err
    assert not list(tmp_path.glob(".t.parquet*"))  # no temporary file left


CASES = [(s, ".csv") for s in (".log", ".asc", ".blf", ".trc", ".mf4")] + [
    (".log", ".parquet"), (".log", ".mf4"), (".blf", ".parquet"), (".mf4", ".mf4")]


@pytest.mark.parametrize("suffix,out_suffix", CASES)
def test_convert_synthetic_logs(tmp_path, messages, suffix, out_suffix):
    log = _write(tmp_path, messages, suffix)
    out = tmp_path / f"out{out_suffix}"
    assert main(["convert", str(log), "-o", str(out), "--rate-hz", "10", "-q"]) == 0
    try:  # the project's table reader, when present, reads back every format with units
        from sfdia.io.formats import read_table
    except ImportError:
        read_table = None
    if read_table is not None:
        tb = read_table(out)
        df = tb.frame
        assert tb.units["VTS"] == "rev/s" and tb.units["BP"] == "kPa"
    elif out_suffix == ".csv":
        df = pl.read_csv(out, comment_prefix="#")
    elif out_suffix == ".parquet":
        df = pl.read_parquet(out)
    else:
        from asammdf import MDF

        with MDF(str(out)) as mdf:
            df = pl.DataFrame({"time_s": mdf.get("CT").timestamps,
                               **{n: mdf.get(n).samples for n in ("CT", "VTS", "RPM")}})
    ct = df["CT"].to_numpy().astype(float)
    assert set(np.unique(ct[np.isfinite(ct)])) == {90.0}
    assert np.nanmax(df["VTS"].to_numpy().astype(float)) == 1000.0


def test_convert_errors_are_one_line(tmp_path, capsys):
    assert main(["convert", str(tmp_path / "none.log"), "--out", str(tmp_path / "x.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.log"
    junk.write_text("nothing here\n")
    assert main(["convert", str(junk), "--out", str(tmp_path / "x.csv")]) == 2
    assert "not a recognised CAN log" in capsys.readouterr().err
    assert main(["convert", str(junk), "--out", str(tmp_path / "x.txt")]) == 2
    assert "allowed: .parquet, .csv, .mf4" in capsys.readouterr().err
    assert main(["convert", str(junk), "--out", str(tmp_path / "x.csv"), "--config", "nope"]) == 2
    assert "built-in" in capsys.readouterr().err
    assert main(["convert", str(junk), "--out", str(tmp_path / "x.csv"), "--rate-hz", "0"]) == 2
    assert "--rate-hz" in capsys.readouterr().err
    assert main(["convert", str(junk), "--out", str(tmp_path / "x.csv"), "--stale-s", "-1"]) == 2
    assert "--stale-s" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_convert_a_table_file(tmp_path, messages):
    pytest.importorskip("sfdia.io.load")
    log = _write(tmp_path, messages, ".log")
    first = tmp_path / "a.parquet"
    assert main(["convert", str(log), "-o", str(first), "-q"]) == 0
    second = tmp_path / "b.csv"
    assert main(["convert", str(first), "-o", str(second), "--rate-hz", "5", "-q"]) == 0
    from sfdia.io.formats import read_table

    tb = read_table(second)
    assert len(tb) == 25 and set(tb.frame["CT"].drop_nulls().to_list()) == {90.0}
