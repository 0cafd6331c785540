"""``sfdia simulate`` end to end on short runs."""

from __future__ import annotations

import polars as pl
import pytest

from sfdia.cli import main


def test_simulate_writes_parquet_and_csv(tmp_path, capsys):
    out = tmp_path / "run.parquet"
    assert main(["simulate", "--cycle", "whtc", "--duration-s", "30", "--out", str(out)]) == 0
    f = pl.read_parquet(out)
    assert f.height == 300 and "BP" in f.columns and "BP_true" in f.columns
    out2 = tmp_path / "run.csv"
    rc = main(["simulate", "--cycle", "validation", "--duration-s", "40", "--rate-hz", "5",
               "--variant", "aged+random:2", "--fault", "BP:step:10:50", "--seed", "1",
               "--out", str(out2)])
    assert rc == 0 and out2.exists()
    assert "work" in capsys.readouterr().out


def test_simulate_bad_options_are_one_clear_error(tmp_path, capsys):
    assert main(["simulate", "--variant", "nope", "--out", str(tmp_path / "a.csv")]) == 2
    assert "unknown engine variant" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path / "a.txt")]) == 2
    assert main(["simulate", "--rate-hz", "0", "--out", str(tmp_path / "a.csv")]) == 2
    assert main(["simulate", "--fault", "QQ:step:1:1", "--out", str(tmp_path / "a.csv")]) == 2
    assert "unknown sensor" in capsys.readouterr().err
    assert not (tmp_path / "a.csv").exists()


def test_simulate_hot_drops_the_soak_events(tmp_path):
    from sfdia.cli import main
    from sfdia.io.formats import read_table

    out = tmp_path / "hot.parquet"
    assert main(["simulate", "--cycle", "validation", "--duration-s", "1500", "--rate-hz", "1",
                 "--hot", "--out", str(out)]) == 0
    ct = read_table(out).array(["CT_true"])[:, 0]
    assert ct.min() > 75.0  # never a cold engine
    assert read_table(out).meta["soak_s"] == []
    assert main(["simulate", "--hot", "--cold-start", "--out", str(tmp_path / "x.csv")]) == 2


def test_simulate_a_warm_restart(tmp_path, capsys):
    from sfdia.io.formats import read_table

    out = tmp_path / "warm.parquet"
    assert main(["simulate", "--cycle", "steady", "--duration-s", "20", "--rate-hz", "1",
                 "--ambient-c", "0", "--stop-s", "5000", "--no-noise", "--out", str(out)]) == 0
    tab = read_table(out)
    assert tab.meta["stop_s"] == 5000.0
    assert tab.array(["CT_true"])[0, 0] == pytest.approx(86.0 / 2.718281828, abs=0.3)
    for bad, msg in ((["--stop-s", "-3"], "--stop-s: expected a number of seconds"),
                     (["--stop-s", "60", "--cold-start"], "exclude each other"),
                     (["--stop-s", "60", "--hot"], "exclude each other"),
                     (["--population", "2", "--stop-s", "60"], "cannot be combined")):
        assert main(["simulate", *bad, "--out", str(tmp_path / "x.csv")]) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_simulate_ems_range_check_reports_the_electrical_fault(tmp_path, capsys):
    out = tmp_path / "e.csv"
    assert main(["simulate", "--duration-s", "40", "--fault", "FP:short_supply:20:end_s=25",
                 "--ems-range-check", "--out", str(out)]) == 0
    # 5 V on FP: above 4.75 V, FMI 3 for exactly the 5 s of the short
    assert "EMS range check: FP FMI 3 20–25 s" in capsys.readouterr().out
    from sfdia.io.formats import read_table

    tab = read_table(out)
    assert tab.array(["ems_fmi_FP"]).sum() == 3 * 50 and tab.array(["ems_fmi_CT"]).sum() == 0
    assert tab.array(["FP"])[220, 0] == 1125.0  # what the software sees at 22 s
    assert main(["simulate", "--population", "2", "--ems-range-check",
                 "--out", str(tmp_path / "p.csv")]) == 2
    assert "--ems-range-check cannot be combined" in capsys.readouterr().err
