"""The status log streamed to disk in blocks: same table as the whole-run writer, bounded memory,
never a half-written file under the final name."""

from __future__ import annotations

import numpy as np
import pytest

from j1939.synth import synthetic_messages
from sfdia.io.formats import read_table, write_table
from sfdia.realtime.monitor import CoreOptions, StatusRecorder, ValidationCore
from sfdia.realtime.statuslog import StatusLogWriter
from sfdia.scheme import Scheme

from .run_support import run_monitor, trained_model

NOTES = ["a note"]


def _meta(core):
    return {"source": "test", "mode": "monitor", "t0_bus": core.t_start}


def _streamed_and_whole(path_stream, chunk_rows=7, seconds=14.0):
    """One core fed a synthetic bus; its rows both streamed (sink) and kept (plain recorder)."""
    writer = StatusLogWriter(path_stream)
    core = ValidationCore(Scheme(trained_model()), options=CoreOptions(
        recorder_sink=writer, recorder_chunk_rows=chunk_rows, publish=False))
    whole = StatusRecorder(core)
    add = core.recorder.add

    def both(*a):  # the same row to both recorders (compute_ms included)
        add(*a)
        whole.add(*a)
        assert core.recorder.buffered <= chunk_rows  # the memory bound, at every row

    core.recorder.add = both
    for m in synthetic_messages(seconds):
        core.feed(m.timestamp, m.arbitration_id, bytes(m.data))
    return core, writer, whole


@pytest.mark.parametrize("suffix", [".parquet", ".csv", ".mf4"])
def test_streamed_log_reads_back_as_the_whole_run_table(tmp_path, suffix):
    streamed = tmp_path / f"s{suffix}"
    core, writer, whole = _streamed_and_whole(streamed)
    rec = core.recorder
    assert len(rec) == len(whole) == core.steps > 40
    assert writer.blocks >= 5 and writer.max_block <= 7 and rec.peak_buffered <= 7
    rec.flush()
    assert not streamed.exists()  # still the temporary file until the end
    writer.close(notes=NOTES, meta=_meta(core))
    ref = tmp_path / f"w{suffix}"
    write_table(whole.table(meta=_meta(core), notes=NOTES), ref)
    a, b = read_table(streamed), read_table(ref)
    assert a.frame.equals(b.frame, null_equal=True)
    assert a.units == b.units and a.notes == b.notes
    assert {k: v for k, v in a.meta.items() if k not in ("source", "sidecar")} == \
        {k: v for k, v in b.meta.items() if k not in ("source", "sidecar")}
    side = [f"{p.name}.meta.json" for p in (streamed, ref)] if suffix == ".csv" else []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([streamed.name, ref.name, *side])


def test_an_unfinished_log_never_appears_under_its_name(tmp_path):
    target = tmp_path / "run.parquet"
    _core, writer, _ = _streamed_and_whole(target, seconds=8.0)
    assert writer.rows > 0 and not target.exists()  # "killed": close() never called
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert len(leftovers) == 1 and leftovers[0].startswith(".run.parquet.")
    writer.abort()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".parquet", ".csv", ".mf4"])
def test_an_error_inside_removes_every_temporary_file(tmp_path, suffix):
    target = tmp_path / f"run{suffix}"
    with pytest.raises(RuntimeError, match="boom"), StatusLogWriter(target) as w:
        w.open([("x", "kPa"), ("y", "-")])
        w.write(np.array([[0.0, 1.0, np.nan], [0.2, 2.0, 3.0]]))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_a_run_streams_its_log_in_blocks(tmp_path):
    log = tmp_path / "status.parquet"
    run = run_monitor(25.0, status_log=log, status_chunk_rows=16)
    s, rec = run.summary, run.runner.core.recorder
    assert s.status_rows == s.steps == len(rec) and s.steps > 100
    assert rec.peak_buffered <= 16 and run.runner.status_writer.max_block <= 16
    assert run.runner.status_writer.blocks >= s.steps // 16
    tab = read_table(log)
    assert len(tab) == s.steps and tab.meta["t0_bus"] == s.t0
    assert np.all(np.diff(tab.t) > 0)
    assert [p.name for p in tmp_path.iterdir()] == [log.name]


def test_status_log_in_a_missing_directory_is_a_clear_error(tmp_path):
    from sfdia.errors import ConfigError
    from sfdia.realtime.run import Runner, RunOptions

    bad = tmp_path / "file"
    bad.write_text("x")
    with pytest.raises(ConfigError, match=r"^status_log: ") as got:
        Runner(Scheme(trained_model()), RunOptions(channel="unused-status",
                                                   status_log=bad / "log.parquet"))
    assert got.value.param == "status_log"
    from sfdia.cli.common import error_line

    assert error_line(got.value).startswith("--status-log: ")


def test_status_log_has_the_hand_back_flag_of_each_monitored_sensor():
    """Each row's ``<M>_handed_back`` is the step's flag (the other columns keep their places)."""
    from sfdia.realtime.sampler import Sample
    from sfdia.scheme.runtime import StepStatus

    core = ValidationCore(Scheme(trained_model()), options=CoreOptions(publish=False))
    rec = StatusRecorder(core)
    m, k = len(core.config.sensors), len(core.monitored)
    smp = Sample(0.0, np.arange(m, dtype=float), np.zeros(m, dtype=np.uint8), np.zeros(m))
    for r in range(3):
        hb = np.zeros(k, dtype=bool)
        hb[0] = r == 1
        lat = np.zeros(k, dtype=bool)
        lat[0] = r >= 1
        st = StepStatus(*(np.full(k, 1.0 + r) for _ in range(5)), np.ones(k, dtype=bool),
                        np.zeros(k, dtype=bool), lat, False, hb)
        rec.add(0.2 * r, smp, smp.values.copy(), st, {}, 0.001)
    tab = rec.table()
    first, other = core.monitored[0], core.monitored[1]
    np.testing.assert_array_equal(tab.array([f"{first}_handed_back"])[:, 0], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(tab.array([f"{first}_latched"])[:, 0], [0.0, 1.0, 1.0])
    np.testing.assert_array_equal(tab.array([f"{other}_handed_back"])[:, 0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(tab.array([f"{first}_res_slow"])[:, 0], [1.0, 2.0, 3.0])
