"""CAN log readers and the log -> table conversion, on the real captures and synthetic logs."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sfdia.errors import DataError
from sfdia.io.canlog import CANDUMP_LOG, CANDUMP_PRETTY, read_can_log
from sfdia.j1939.logtable import can_log_to_table, hold_reasons, hold_resample, missing_runs

from .synth import T0, TRUTH


def _truck(shared_data: Path, name: str) -> Path:
    p = shared_data / "j1939_truck" / name
    if not p.is_file():
        pytest.skip(f"{p} is absent")
    return p


@pytest.fixture(scope="session")
def research(shared_data):
    return read_can_log(_truck(shared_data, "research_truck_drive_normal.log"))


def test_research_truck_decodes_to_published_ranges(research):
    assert research.format == CANDUMP_PRETTY
    assert len(research) > 19000 and research.garbage == 0
    tb = can_log_to_table(research, "hdde9", rate_hz=10)
    assert tb.meta["frames"] == len(research)

    def rng(name):
        v = tb.frame[name].drop_nulls().to_numpy()
        return v.min(), v.max()

    lo, hi = rng("RPM")
    assert 1150 <= lo < 1200 and 1750 < hi <= 1790
    assert rng("CT") == (92.0, 93.0)
    lo, hi = rng("OP")
    assert 205 <= lo <= 215 and 320 <= hi <= 325
    lo, hi = rng("VTS")  # rev/s
    assert 55_500 / 60 <= lo and hi <= 69_500 / 60  # ≈ 56-69 krpm
    # BP is absolute: gauge 30-50 kPa + the truck's barometric pressure (0xA8 -> 84 kPa)
    lo, hi = rng("BP")
    assert 30 <= lo - 84.5 and hi - 84.5 <= 52  # barometric pressure 84-84.5 kPa
    assert any("SPN 108" in n for n in tb.notes)
    # AT, OT, FP are "not available" on this truck: missing, never numbers, and reported
    for name in ("AT", "OT", "FP"):
        assert tb.frame[name].null_count() == len(tb)
        assert any(n.startswith(f"{name} (SPN") and "not available" in n for n in tb.notes)
    assert tb.meta["reason_counts"]["FP"] == {"not available": 60}
    assert tb.units["VTS"] == "rev/s"
    assert np.allclose(np.diff(tb.t), 0.1)


def test_research_truck_gauge_boost_raw(research):
    from sfdia.j1939.codec import default_codec

    d = default_codec().decode_arrays(research.can_id, research.data, research.dlc,
                                      research.extended, [102, 103])
    assert 30 <= np.nanmin(d[102].value) and np.nanmax(d[102].value) <= 52  # ≈ 30-50
    assert 55_500 <= np.nanmin(d[103].value) and np.nanmax(d[103].value) <= 69_500


def test_navistar_survives_with_its_not_available_values_counted(shared_data):
    fr = read_can_log(_truck(shared_data, "navistar_maxxforce_candump.log"))
    assert fr.format == CANDUMP_LOG and len(fr) > 29000
    tb = can_log_to_table(fr)
    counts = tb.meta["reason_counts"]
    assert counts["CT"].get("error indicator", 0) > 30
    assert counts["FP"].get("error indicator", 0) > 80
    total_missing = sum(v for c in counts.values() for k, v in c.items() if k != "valid")
    assert total_missing > 400
    # engine off on a bench: no error value became a number
    assert tb.frame["RPM"].drop_nulls().max() == 0.0
    assert tb.frame["CT"].drop_nulls().len() < len(tb) / 10
    assert tb.meta["reason_counts"]["VTS"] == {}
    assert any("VTS (SPN 103" in n and "no frames" in n for n in tb.notes)


def test_kenworth_reads(shared_data):
    fr = read_can_log(_truck(shared_data, "kenworth_candump_short.log"))
    assert len(fr) == 103 and fr.garbage == 0
    tb = can_log_to_table(fr, rate_hz=20)
    assert "default barometric pressure 101.3 kPa" in " ".join(tb.notes)


GARBAGE_LOG = """\
(1700000000.000000) can0 18FEEE00#82FF40269AFFFFFF
this is not a frame
(1700000000.010000) can0 18FEEE00#82FF4
(1700000000.020000) can0 0CF00400#219B9BDD2F000F9B
(1700000000.030000) can0 0CF00400#219B9BDD2F000F9B00
(garbage) can0 0CF00400#219B9BDD2F000F9B

(1700000000.040000) can0 123#R
(1700000000.050000) can0 20000080#0000000000000000
(1700000000.060000) can0 0CF00400#219B9BDD
(1700000000.070000) can0 18FEEE00##0112233445566778899AABB
(1700000000.080000) can0 18FEEE00#8
(1700000000.090000) can0 123#1122
(1700000000.10\x00\xff
"""


def test_garbage_lines_are_counted_never_fatal(tmp_path):
    p = tmp_path / "g.log"
    p.write_bytes(GARBAGE_LOG.encode("latin-1"))
    fr = read_can_log(p)
    assert fr.format == CANDUMP_LOG
    # frames: ET1, EEC1, the short EEC1 and the standard 0x123
    assert len(fr) == 4
    assert fr.garbage == 6  # text, odd hex, over-long, bad timestamp, "#8", truncated binary
    assert fr.skipped["remote frame(s)"] == 1
    assert fr.skipped["error frame(s)"] == 1
    assert fr.skipped["CAN FD frame(s) (not J1939 classic)"] == 1
    tb = can_log_to_table(fr, rate_hz=100)
    assert any("6 garbage" in n for n in tb.notes)
    assert tb.meta["reason_counts"]["RPM"] == {"valid": 1, "frame too short": 1}
    assert tb.frame["CT"].drop_nulls()[0] == 90.0


PRETTY = """\
 (000.000000)  can0  18FEEE00   [8]  82 FF 40 26 9A FF FF FF
 (000.010000)  can0  0CF00400   [8]  21 9B 9B DD 2F 00 0F 9B   '!.../...'
 (000.020000)  can0  123   [0]  remote request
 (000.030000)  can0  0CF00400   [8]  21 9B 9B
garbage here
 (000.040000)  can0  RX - -  0CF00400   [8]  21 9B 9B 00 30 00 0F 9B
 (000.050000)  can0  18FEF600   [4]  FF 17 61 FF
"""


def test_pretty_format_variants(tmp_path):
    p = tmp_path / "p.log"
    p.write_text(PRETTY)
    fr = read_can_log(p)
    assert fr.format == CANDUMP_PRETTY
    assert len(fr) == 4 and fr.garbage == 2 and fr.skipped["remote frame(s)"] == 1
    assert list(fr.dlc) == [8, 8, 8, 4]
    assert fr.data[3, :4].tolist() == [0xFF, 0x17, 0x61, 0xFF] and fr.data[3, 4] == 0xFF
    np.testing.assert_allclose(fr.t, [0.0, 0.01, 0.04, 0.05])


def test_pretty_delta_timestamps_are_integrated(tmp_path):
    lines = [f" ({d:010.6f})  can0  0CF00400   [8]  21 9B 9B DD 2F 00 0F 9B" for d in
             [0.0, 0.02, 0.01, 0.03, 0.01, 0.02, 0.01]]
    p = tmp_path / "d.log"
    p.write_text("\n".join(lines))
    fr = read_can_log(p)
    np.testing.assert_allclose(fr.t, np.cumsum([0.0, 0.02, 0.01, 0.03, 0.01, 0.02, 0.01]))
    assert any("delta timestamps" in n for n in fr.notes)


def test_not_a_can_log(tmp_path):
    p = tmp_path / "x.log"
    p.write_text("hello\nworld\n")
    with pytest.raises(DataError, match="not a recognised CAN log"):
        read_can_log(p)
    with pytest.raises(DataError, match="no such file"):
        read_can_log(tmp_path / "none.log")
    q = tmp_path / "nots.log"
    q.write_text("  can0  0CF00400   [8]  21 9B 9B DD 2F 00 0F 9B\n")
    with pytest.raises(DataError, match="without timestamps"):
        read_can_log(q)


def test_hold_resample_with_staleness():
    t = np.array([0.0, 1.0, 5.0])
    v = np.array([1.0, np.nan, 3.0])
    g = np.array([-0.5, 0.0, 0.5, 1.0, 2.0, 3.9, 4.5, 5.0, 7.0, 8.5])
    out = hold_resample(t, v, g, stale_s=3.0)
    exp = [np.nan, 1, 1, np.nan, np.nan, np.nan, np.nan, 3, 3, np.nan]
    np.testing.assert_array_equal(out, exp)


def test_hold_reasons_and_missing_runs_say_why_a_sample_has_no_value():
    from sfdia.j1939.codec import Reason

    t = np.array([0.0, 1.0, 5.0])
    r = np.array([Reason.OK, Reason.ERROR, Reason.OK], dtype=np.uint8)
    g = np.array([-0.5, 0.0, 0.5, 1.0, 2.0, 3.9, 4.5, 5.0, 7.0, 8.5])
    got = hold_reasons(t, r, g, stale_s=3.0)
    N, E, T, O = Reason.NO_DATA, Reason.ERROR, Reason.TIMEOUT, Reason.OK
    np.testing.assert_array_equal(got, [N, O, O, E, E, E, T, O, O, T])
    # the same samples are missing as in the held values
    v = np.where(r == Reason.OK, 1.0, np.nan)
    np.testing.assert_array_equal(got != 0, np.isnan(hold_resample(t, v, g, 3.0)))
    assert missing_runs(g, got) == [[-0.5, -0.5, N], [1.0, 3.9, E], [4.5, 4.5, T], [8.5, 8.5, T]]
    assert missing_runs(g, np.zeros(10, np.uint8)) == []
    assert missing_runs(g, got, limit=2) == [[-0.5, -0.5, N], [1.0, 3.9, E]]
    assert hold_reasons(np.array([]), np.array([], np.uint8), g, 3.0).tolist() == [N] * 10


def _check_synthetic_table(tb):
    assert len(tb) >= 49
    # truth at the sample times (values quantised by the parameters' resolutions)
    rpm = tb.frame["RPM"].to_numpy()
    tt = tb.t
    ok = np.isfinite(rpm)
    assert ok[1:].all()
    assert np.max(np.abs(rpm[ok] - (1200 + 100 * tt[ok]))) <= 100 * 0.021 + 0.125
    assert set(tb.frame["CT"].drop_nulls().to_list()) == {90.0}
    assert set(tb.frame["VTS"].drop_nulls().to_list()) == {1000.0}  # 60000 rpm
    assert set(tb.frame["OP"].drop_nulls().to_list()) == {300.0}
    # BP absolute = gauge + 98 kPa barometric pressure from AMB
    bp = tb.frame["BP"].to_numpy()
    g = 40.0 + 2.0 * np.floor(tt - 0.001 * (65270 % 7) - 1e-9)
    m = np.isfinite(bp) & (tt > 1.1)
    assert np.all(np.abs(bp[m] - (g[m] + 98.0)) <= 2.0)
    assert set(np.unique(bp[m])) <= {138.0, 140.0, 142.0, 144.0, 146.0}


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".mf4"])
def test_python_can_formats_round_trip(tmp_path, messages, suffix):
    p = tmp_path / f"bus{suffix}"
    with can.Logger(str(p)) as lg:
        for m in messages:
            lg.on_message_received(m)
    fr = read_can_log(p)
    assert len(fr) == len(messages), fr.report()
    assert fr.garbage == 0
    ids = np.array([m.arbitration_id for m in messages], dtype=np.uint32)
    assert set(fr.can_id.tolist()) == set(ids.tolist())
    if suffix in (".log", ".blf", ".mf4"):  # absolute time stamps kept
        assert fr.t[0] == pytest.approx(messages[0].timestamp, abs=1e-5)
    _check_synthetic_table(can_log_to_table(fr, rate_hz=10))


def test_table_time_and_meta(messages, tmp_path):
    p = tmp_path / "bus.log"
    with can.Logger(str(p)) as lg:
        for m in messages:
            lg.on_message_received(m)
    tb = can_log_to_table(p, rate_hz=4.0, stale_s=0.6)
    assert tb.t[0] == 0.0 and tb.meta["t0_s"] == pytest.approx(T0)
    # times from the log's start exactly k / rate, not t0 + k/rate − t0 (absolute stamps ~1.7e9 s)
    tb10 = can_log_to_table(p, rate_hz=10.0)
    np.testing.assert_array_equal(tb10.t, np.arange(len(tb10)) / 10.0)
    assert tb.meta["stale_s"]["CT"] == 0.6
    # CT (1 s period) with a 0.6 s staleness limit is missing part of the time
    assert 0 < tb.frame["CT"].null_count() < len(tb)
    assert isinstance(tb.frame, pl.DataFrame)
    assert set(TRUTH)  # used


def test_bad_rate():
    with pytest.raises(DataError, match="rate"):
        can_log_to_table("x.log", rate_hz=0)
    with pytest.raises(DataError, match="rate"):
        can_log_to_table("x.log", rate_hz=math.nan)


frames_st = st.lists(
    st.tuples(st.integers(0, (1 << 29) - 1), st.booleans(), st.binary(min_size=0, max_size=8),
              st.integers(0, 10_000)),
    min_size=1, max_size=40,
)
garbage_st = st.lists(st.text(alphabet="abcxyz ()#0123456789-.", max_size=30)
                      .filter(lambda s: s.strip() != ""), max_size=5)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames_st, garbage_st, st.sampled_from(["log", "pretty"]))
def test_candump_parsers_round_trip(tmp_path, frames, garbage, kind):
    lines, t = [], 1_700_000_000.0
    for cid, ext, data, dt_us in frames:
        t += dt_us * 1e-6
        cid = cid if ext else cid & 0x7FF
        ids = f"{cid:08X}" if ext else f"{cid:03X}"
        if kind == "log":
            lines.append(f"({t:.6f}) can0 {ids}#{data.hex().upper()}")
        else:
            body = "".join(f" {b:02X}" for b in data)
            lines.append(f" ({t:.6f})  can0  {ids}   [{len(data)}] {body}")
    # garbage between frames: a leading letter and no "[" make sure none is a frame by accident
    for k, g in enumerate(garbage):
        lines.insert(min(2 * k, len(lines)), "x" + g)
    p = tmp_path / f"h-{kind}.log"
    p.write_text("\n".join(lines) + "\n")
    fr = read_can_log(p, CANDUMP_LOG if kind == "log" else CANDUMP_PRETTY)
    assert fr.garbage == len(garbage)
    assert len(fr) == len(frames)
    for k, (cid, ext, data, _) in enumerate(frames):
        assert fr.can_id[k] == (cid if ext else cid & 0x7FF)
        assert bool(fr.extended[k]) == ext
        assert fr.dlc[k] == len(data)
        assert bytes(fr.data[k, : len(data)]) == data


def test_chunked_reading_equals_whole(tmp_path):
    from sfdia.io.canlog import _read_candump

    p = tmp_path / "g.log"
    p.write_bytes((GARBAGE_LOG * 7).encode("latin-1"))
    whole = _read_candump(p, CANDUMP_LOG, chunk_bytes=1 << 20)
    for size in (16, 100, 333):
        part = _read_candump(p, CANDUMP_LOG, chunk_bytes=size)
        assert part.lines == whole.lines and part.garbage == whole.garbage
        assert part.garbage_examples == whole.garbage_examples
        assert part.skipped == whole.skipped
        for k in ("t", "can_id", "extended", "dlc", "data"):
            np.testing.assert_array_equal(getattr(part, k), getattr(whole, k))
    assert whole.garbage_examples[0][0] == 2  # line numbers count from 1 over the whole file


def test_damaged_python_can_files_are_survived(tmp_path, messages):
    # .asc: malformed lines in the middle are counted and reading carries on after them
    p = tmp_path / "bad.asc"
    with can.Logger(str(p)) as lg:
        for m in messages:
            lg.on_message_received(m)
    lines = p.read_text().splitlines()
    mid = len(lines) // 2
    lines[mid:mid] = ["   1.000000 1  18FEEE00x       Rx   d 8 zz 00 00 00 00 00 00 00",
                      "random words here"]
    p.write_text("\n".join(lines) + "\n")
    fr = read_can_log(p)
    assert len(fr) == len(messages)
    assert fr.garbage == 1  # the malformed frame line (python-can skips the plain-text one)
    assert any("garbage" in n for n in fr.report())
    # .blf cut short: the frames before the cut, never an exception
    q = tmp_path / "cut.blf"
    with can.Logger(str(q)) as lg:
        for m in messages:
            lg.on_message_received(m)
    b = q.read_bytes()
    q.write_bytes(b[: len(b) // 2])
    fr = read_can_log(q)
    assert 0 <= len(fr) < len(messages)
    # .mf4 cut short cannot be opened: one clear error
    r = tmp_path / "cut.mf4"
    with can.Logger(str(r)) as lg:
        for m in messages:
            lg.on_message_received(m)
    b = r.read_bytes()
    r.write_bytes(b[: len(b) // 3])
    with pytest.raises(DataError, match="cannot open as a mf4 CAN log"):
        read_can_log(r)
