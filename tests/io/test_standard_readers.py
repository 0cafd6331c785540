"""Every file sfdia writes opens with the standard reader of its format and no options: CSV with
polars / pandas / the csv module, Parquet with pyarrow / polars / pandas, MF4 with asammdf (start
time, channel comments, units, invalidation bits, values checked)."""

from __future__ import annotations

import csv
import json
from datetime import UTC, datetime
from pathlib import Path

import can
import numpy as np
import polars as pl
import pytest

from j1939.synth import T0, synthetic_messages
from realtime.run_support import trained_model  # tests/realtime: the small trained model
from sfdia.cli import main
from sfdia.io.formats import csv_sidecar_path, read_table, write_table
from sfdia.io.table import Table

FORMATS = (".csv", ".parquet", ".mf4")


# --- MF4: what asammdf sees ------------------------------------------------------------------
def _decoded_like() -> Table:
    """A table as `sfdia convert` makes it from a CAN log with absolute timestamps."""
    t = np.arange(20) / 10.0
    bp = 150.0 + t
    bp[[3, 4, 11]] = np.nan
    ct = np.full(20, 90.0)
    ct[0] = np.nan
    meta = {"source": "truck.log", "format": "candump", "frames": 400, "t0_s": 1543532003.571,
            "config": "hdde9"}
    return Table.from_arrays(t, {"BP": bp, "CT": ct}, {"BP": "kPa", "CT": "degC"},
                             ["a note"], meta)


def test_mf4_opened_by_asammdf_start_time_comments_units_invalidation_values(tmp_path):
    from asammdf import MDF

    tab = _decoded_like()
    p = write_table(tab, tmp_path / "x.mf4")
    mdf = MDF(p)
    try:
        # the recording's start: the log's first timestamp, not the time of the conversion
        assert mdf.header.start_time == datetime.fromtimestamp(1543532003.571, UTC)
        assert "a note" in mdf.header.comment
        bp = mdf.get("BP")  # asammdf leaves invalid samples out
        assert bp.unit == "kPa"
        np.testing.assert_array_equal(bp.timestamps, np.delete(tab.t, [3, 4, 11]))
        np.testing.assert_array_equal(bp.samples, 150.0 + bp.timestamps)
        raw = mdf.get("BP", ignore_invalidation_bits=True)
        mask = np.zeros(20, bool)
        mask[[3, 4, 11]] = True
        np.testing.assert_array_equal(np.asarray(raw.invalidation_bits), mask)
        # the comment: name, description (from the configuration), unit, SPN, source
        for text in ("BP: boost (intake manifold) pressure, absolute", "[kPa]", "J1939 SPN 102",
                     '<e name="spn">102</e>'):
            assert text in bp.comment
        assert bp.source.name == "J1939 PGN 65270 (IC1)" and bp.source.path == "truck.log"
        ct = mdf.get("CT")
        assert ct.unit == "degC" and "J1939 SPN 110" in ct.comment and ct.samples.size == 19
        # a plain DataFrame export works too
        assert list(mdf.to_dataframe().columns) == ["BP", "CT"]
    finally:
        mdf.close()
    back = read_table(p)  # sfdia reads the invalid samples back as missing values
    assert np.array_equal(np.isnan(back.array(["BP"])[:, 0]), mask)
    assert back.meta["t0_s"] == 1543532003.571 and back.notes == ["a note"]


def test_mf4_start_time_unknown_or_local(tmp_path):
    from asammdf import MDF

    tab = _decoded_like()
    tab.meta["t0_s"] = 0.0  # a candump log with relative timestamps: no absolute time
    with MDF(write_table(tab, tmp_path / "rel.mf4")) as mdf:
        assert mdf.header.start_time == datetime(1970, 1, 1, tzinfo=UTC)
        assert "recording start unknown" in mdf.header.comment
    tab.meta["start_time"] = "2024-05-02T08:15:30.250000"  # a logger's local time, no zone
    with MDF(write_table(tab, tmp_path / "local.mf4")) as mdf:
        assert mdf.header.start_time == datetime(2024, 5, 2, 8, 15, 30, 250000)
    # a validated table: the start of the recording it came from
    val = Table.from_arrays(tab.t, {"BP": tab.array(["BP"])[:, 0]}, {"BP": "kPa"},
                            meta={"input_meta": {"t0_s": T0}})
    with MDF(write_table(val, tmp_path / "val.mf4")) as mdf:
        assert mdf.header.start_time == datetime.fromtimestamp(T0, UTC)


def test_mf4_of_an_earlier_sfdia_still_reads(tmp_path):
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.comment = json.dumps({"format": "sfdia-table/1", "units": {"BP": "kPa"},
                                     "notes": ["old"], "meta": {"k": 1}})
    t = np.arange(5) / 5
    mdf.append([Signal(np.array([1.0, np.nan, 3.0, 4.0, 5.0]), t, name="BP", unit="kPa")])
    mdf.save(tmp_path / "old.mf4", overwrite=True)
    mdf.close()
    tab = read_table(tmp_path / "old.mf4")
    assert tab.notes == ["old"] and tab.meta["k"] == 1 and np.isnan(tab.array(["BP"])[1, 0])


# --- CSV: plain, the sidecar, files of earlier versions ---------------------------------------
def test_csv_from_a_can_log_prints_times_as_the_rate_implies(tmp_path):
    log = tmp_path / "bus.log"
    msgs = synthetic_messages(6.0)
    with can.Logger(str(log)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    out = tmp_path / "t.csv"
    assert main(["convert", str(log), "-o", str(out), "--rate-hz", "10", "-q"]) == 0
    first = [ln.split(",")[0] for ln in out.read_text().splitlines()[1:6]]
    # 0.1 s after an absolute start of 1.7e9 s is 0.09999990463256836 in float64: printed 0.1
    assert first == ["0.0", "0.1", "0.2", "0.3", "0.4"]
    side = json.loads(csv_sidecar_path(out).read_text())
    # the recording starts at the log's first frame
    t_first = min(m.timestamp for m in msgs)
    assert datetime.fromisoformat(side["recording_start"]) == datetime.fromtimestamp(t_first, UTC)
    bp = next(c for c in side["columns"] if c["name"] == "BP")
    assert bp["unit"] == "kPa" and bp["spn"] == 102 and "boost" in bp["description"]
    # no other column carries float noise either: every number has at most 6 decimals
    body = pl.read_csv(out)
    for c in body.columns:
        if body[c].dtype == pl.Float64:
            v = body[c].drop_nulls().to_numpy()
            assert np.array_equal(v, np.round(v, 6)), c


def test_csv_of_an_earlier_sfdia_with_meta_lines_still_reads(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text("# sfdia-table/1\n# note: resampled\n# meta.rate_hz: 2.0\n"
                 '# meta.missing: {"BP": [[0.0, 0.5, 6]]}\n'
                 "time_s [s],BP [kPa],CT [degC]\n0.0,101.0,\n0.5,102.0,\n")
    tab = read_table(p)
    assert tab.notes[0] == "resampled" and tab.meta["rate_hz"] == 2.0
    assert tab.meta["missing"] == {"BP": [[0.0, 0.5, 6]]}
    assert tab.units == {"BP": "kPa", "CT": "degC"} and np.all(np.isnan(tab.array(["CT"])))


def test_a_sidecar_of_another_version_of_the_csv_is_not_used(tmp_path):
    tab = _decoded_like()
    p = write_table(tab, tmp_path / "x.csv")
    assert read_table(p).notes == ["a note"] and read_table(p).meta["t0_s"] == 1543532003.571
    p.write_text(p.read_text().replace("150.1", "150.2"))  # edited by hand afterwards
    back = read_table(p)
    assert "t0_s" not in back.meta and any("describes another version" in n for n in back.notes)
    assert back.units == {"BP": "kPa", "CT": "degC"}  # the header still says it


def test_an_all_missing_last_column_survives_with_its_sidecar(tmp_path):
    tab = Table.from_arrays(np.arange(4) / 2, {"A": np.ones(4), "B": np.full(4, np.nan)},
                            {"A": "kPa", "B": "degC"})
    back = read_table(write_table(tab, tmp_path / "x.csv"))
    assert back.channels == ["A", "B"] and np.all(np.isnan(back.array(["B"])))


def test_csv_writes_stay_atomic_with_the_sidecar(tmp_path, monkeypatch):
    from sfdia.io import formats

    p = write_table(_decoded_like(), tmp_path / "x.csv")
    before = (p.read_bytes(), csv_sidecar_path(p).read_bytes())

    def broken(table, tmp):
        tmp.write_text("half")
        raise RuntimeError("disk full")

    monkeypatch.setitem(formats._WRITERS, ".csv", broken)
    with pytest.raises(RuntimeError):
        write_table(_decoded_like(), p)
    assert (p.read_bytes(), csv_sidecar_path(p).read_bytes()) == before
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.csv", "x.csv.meta.json"]


# --- every output, every format, the standard readers -----------------------------------------
def _open_csv(p: Path) -> list[str]:
    """polars, pandas (when installed) and the csv module, all without options; the header."""
    df = pl.read_csv(p)
    with open(p, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert rows[0] == df.columns and len(rows) - 1 == df.height
    try:
        import pandas as pd
    except ImportError:
        pd = None
    if pd is not None:
        pdf = pd.read_csv(p)
        assert list(pdf.columns) == df.columns and len(pdf) == df.height
    return df.columns


def _open_parquet(p: Path) -> list[str]:
    import pyarrow.parquet as pq

    at = pq.read_table(p)
    assert b"sfdia" in (at.schema.metadata or {})  # sfdia's metadata kept in the schema
    json.loads(at.schema.metadata[b"sfdia"])
    df = pl.read_parquet(p)
    assert df.columns == at.column_names and df.height == at.num_rows
    try:
        import pandas as pd
    except ImportError:
        pd = None
    if pd is not None:
        assert len(pd.read_parquet(p)) == at.num_rows
    return at.column_names


def _open_mf4(p: Path) -> list[str]:
    from asammdf import MDF

    with MDF(p) as mdf:
        names = [ch.name for g in mdf.groups for ch in g.channels]
        assert mdf.header.start_time.year >= 1970
        df = mdf.to_dataframe()
        assert len(df) > 0
        return names


OPEN = {".csv": _open_csv, ".parquet": _open_parquet, ".mf4": _open_mf4}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, list[Path]]:
    """Every kind of file sfdia writes, in each of its formats."""
    from sfdia.evaluation.sweep import write_sweep
    from sfdia.realtime.monitor import CoreOptions, ValidationCore
    from sfdia.realtime.statuslog import StatusLogWriter
    from sfdia.scheme import Scheme
    from sfdia.training import save_model

    d = tmp_path_factory.mktemp("outputs")
    model = trained_model()
    save_model(model, d / "model")
    got: dict[str, list[Path]] = {}
    # sfdia simulate: a plant run (10 Hz, the model's 5 Hz is reached by the validate below)
    got["simulate"] = []
    for ext in FORMATS:
        p = d / f"sim{ext}"
        assert main(["simulate", "--duration-s", "120", "--fault", "BP:step:60:77", "--out",
                     str(p)]) == 0
        got["simulate"].append(p)
    # sfdia convert: a CAN log with absolute timestamps
    log = d / "bus.log"
    with can.Logger(str(log)) as lg:
        for m in synthetic_messages(6.0):
            lg.on_message_received(m)
    got["convert"] = []
    for ext in FORMATS:
        p = d / f"conv{ext}"
        assert main(["convert", str(log), "-o", str(p), "--rate-hz", "10", "-q"]) == 0
        got["convert"].append(p)
    # sfdia validate: the validated tables and the summaries (CSV of episodes, Parquet of logs)
    got["validate"], got["summary"] = [], []
    for ext in FORMATS:
        out, summ = d / f"val{ext}", d / f"summ{ext}"
        args = ["validate", "--model", str(d / "model"), str(d / "sim.parquet"), "--out",
                str(out), "-q"]
        if ext != ".mf4":
            args += ["--summary", str(summ)]
            got["summary"].append(summ)
        assert main(args) == 0
        got["validate"].append(out)
    # sfdia run: the status log, streamed
    got["status log"] = []
    for ext in FORMATS:
        p = d / f"status{ext}"
        w = StatusLogWriter(p)
        core = ValidationCore(Scheme(model), options=CoreOptions(recorder_sink=w, publish=False))
        for m in synthetic_messages(8.0):
            core.feed(m.timestamp, m.arbitration_id, bytes(m.data))
        core.recorder.flush()
        w.close(notes=["a note"], meta={"source": "sfdia run", "t0_bus": core.t_start})
        got["status log"].append(p)
    # sfdia evaluate --sweep: the cell table beside the sweep document
    cells = [{"sensor": "BP", "mode": "step", "amplitude_T_slow": 2.0, "cases": 3,
              "detection_share": 2 / 3, "delay_median_s": 3.4}]
    got["sweep cells"] = [write_sweep(d / "sweep.json", {"cells": cells})["csv"]]
    return got


@pytest.mark.parametrize("kind", ["simulate", "convert", "validate", "summary", "status log",
                                  "sweep cells"])
def test_every_output_opens_with_the_standard_reader_and_no_options(outputs, kind):
    paths = outputs[kind]
    assert paths
    for p in paths:
        cols = OPEN[p.suffix](p)
        assert cols, p
        if p.suffix == ".csv" and kind not in ("sweep cells",):
            side = json.loads(csv_sidecar_path(p).read_text())  # what the CSV cannot carry
            assert side["csv"] == p.name and len(side["sha256"]) == 64


def test_the_outputs_keep_their_metadata_and_read_back(outputs):
    import pyarrow.parquet as pq
    from asammdf import MDF

    val = {p.suffix: p for p in outputs["validate"]}
    doc = json.loads(pq.read_table(val[".parquet"]).schema.metadata[b"sfdia"])
    assert doc["format"] == "sfdia-table/1" and doc["units"]["BP_est"] == "kPa"
    assert doc["meta"]["provenance"]["format"] == "sfdia-validate/1"
    tabs = [read_table(p) for p in outputs["validate"]]
    for t in tabs[1:]:
        assert t.channels == tabs[0].channels and t.units == tabs[0].units
        assert np.array_equal(t.array(t.channels), tabs[0].array(t.channels), equal_nan=True)
        assert t.meta["provenance"] == tabs[0].meta["provenance"]
    with MDF(val[".mf4"]) as mdf:
        est = mdf.get("BP_est")
        assert "estimate A of the approximation bank" in est.comment and est.unit == "kPa"
        assert "J1939 SPN 102" in mdf.get("BP").comment
    # the status log: its start is the bus time of the run's first step
    st = {p.suffix: p for p in outputs["status log"]}
    with MDF(st[".mf4"]) as mdf:
        assert abs(mdf.header.start_time.timestamp() - T0) < 5.0
        assert "validated value V" in mdf.get("BP").comment
    side = json.loads(csv_sidecar_path(st[".csv"]).read_text())
    assert side["notes"] == ["a note"] and side["rows"] == len(read_table(st[".csv"]))
