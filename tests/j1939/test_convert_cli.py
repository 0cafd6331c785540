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
    assert "allowed: .parquet, .pq, .csv, .mf4" in capsys.readouterr().err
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


def test_two_senders_of_the_same_groups_are_refused_or_chosen(tmp_path, capsys):
    """The engine (SA 0) and a second node (SA 0x80, e.g. sfdia's validated groups in the same
    log) send the same parameter groups with other values: J1939 decodes by group, so merging
    would interleave them. Refused with the senders and counts; --source-address chooses."""
    from .synth import synthetic_messages

    eng = synthetic_messages(3.0, sa=0)
    other = synthetic_messages(3.0, sa=0x80)
    for m in other:  # the same groups, different values: CT 10 degC higher
        if (m.arbitration_id >> 8) & 0x3FFFF == 65262:
            m.data = bytearray(m.data)
            m.data[0] += 10
    msgs = sorted(eng + other, key=lambda m: m.timestamp)
    log = _write(tmp_path, msgs, ".log")
    out = tmp_path / "o.parquet"
    assert main(["convert", str(log), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "several source addresses" in err and "PGN 65262 (SA 0: " in err and "SA 128: " in err
    assert "--source-address" in err and not out.exists()
    for sa, ct in (("0", 90.0), ("0x80", 100.0)):
        assert main(["convert", str(log), "-o", str(out), "--source-address", sa, "-q"]) == 0
        from sfdia.io.formats import read_table

        tb = read_table(out)
        v = tb.array(["CT"])[:, 0]
        assert set(np.unique(v[np.isfinite(v)])) == {ct}
        assert any("other source addresses" in n for n in tb.notes)
    assert main(["convert", str(log), "-o", str(out), "--source-address", "7", "-q"]) == 2
    assert "no frame of the sensors' parameter groups from source address 7" in \
        capsys.readouterr().err
    assert main(["convert", str(log), "-o", str(out), "--source-address", "300", "-q"]) == 2
    assert "--source-address: expected 0..253" in capsys.readouterr().err
