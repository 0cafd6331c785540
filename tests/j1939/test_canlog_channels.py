"""Multi-channel CAN logs (``--channel``) and truncated .blf files, on small synthetic logs
written by python-can's own writers."""

from __future__ import annotations

import can
import numpy as np
import pytest

from sfdia.cli import main
from sfdia.errors import DataError
from sfdia.io.canlog import read_can_log
from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import PGN_ET1
from sfdia.j1939.logtable import can_log_to_table

from .synth import T0, synthetic_messages

SUFFIXES = [".log", ".asc", ".blf", ".trc", ".mf4"]
# the channel names as each format writes them for python-can channels can0 / can1
NAMES = {".log": ("can0", "can1"), ".asc": ("1", "2"), ".blf": ("1", "2"), ".trc": ("1", "2"),
         ".mf4": ("0", "1")}
CT_SECOND = 70.0  # the coolant temperature the second bus reports (the first: 90 degC)


def _two_buses(duration_s: float = 4.0, second_junk: bool = False) -> list[can.Message]:
    """The synthetic engine on can0; on can1 the same engine with another coolant temperature
    (or, ``second_junk``, only a parameter group the sensors do not use)."""
    codec = default_codec()
    out = []
    for m in synthetic_messages(duration_s):
        out.append(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                               is_extended_id=True, data=m.data, channel="can0"))
        if second_junk:
            data = bytes([1, 2, 3, 4, 5, 6, 7, 8])
            out.append(can.Message(timestamp=m.timestamp + 2e-4, arbitration_id=0x18FEF121,
                                   is_extended_id=True, data=data, channel="can1"))
            continue
        data = bytes(m.data)
        if m.arbitration_id & 0x3FFFF00 == PGN_ET1 << 8:
            _, data = codec.encode(PGN_ET1, {110: CT_SECOND, 175: 100.0}, sa=0)
        out.append(can.Message(timestamp=m.timestamp + 2e-4, arbitration_id=m.arbitration_id,
                               is_extended_id=True, data=data, channel="can1"))
    return out


def _write(path, messages):
    with can.Logger(str(path)) as lg:
        for m in messages:
            lg.on_message_received(m)
    return path


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_frames_keep_their_channel_and_one_is_chosen(tmp_path, suffix):
    msgs = _two_buses()
    p = _write(tmp_path / f"two{suffix}", msgs)
    first, second = NAMES[suffix]
    fr = read_can_log(p)
    n = len(msgs) // 2
    assert fr.channel_counts() == {first: n, second: n}
    with pytest.raises(DataError) as err:  # the same parameters on both: not merged
        can_log_to_table(fr, rate_hz=5)
    text = str(err.value)
    assert f"{first} {n} frame(s)" in text and f"{second} {n} frame(s)" in text
    # the library names its parameter, the command line its flag
    assert f"choose one with channel (one of {first}, {second})" in text
    from sfdia.cli.common import error_line

    assert f"choose one with --channel (one of {first}, {second})" in error_line(err.value)
    tb = can_log_to_table(fr, rate_hz=5, channel=second)
    assert set(tb.frame["CT"].drop_nulls().to_list()) == {CT_SECOND}
    assert tb.meta["frames"] == n and tb.meta["channels"] == {second: n}
    assert any(f"channel {second}: {n} of {2 * n} frames kept" in x for x in tb.notes)
    only = read_can_log(p, channel=first)
    assert len(only) == n and set(can_log_to_table(only, rate_hz=5)
                                  .frame["CT"].drop_nulls().to_list()) == {90.0}
    # time order and the frames themselves are those of that channel
    assert np.all(np.diff(only.t) >= 0)
    want = sorted(m.arbitration_id for m in msgs if m.channel == "can0")
    assert sorted(only.can_id.tolist()) == want
    with pytest.raises(DataError, match=f"no frames on channel 'can7'.*{first} {n} frame"):
        read_can_log(p, channel="can7")


def test_a_second_channel_without_the_sensors_is_used_alone_and_noted(tmp_path):
    msgs = _two_buses(second_junk=True)
    fr = read_can_log(_write(tmp_path / "two.log", msgs))
    tb = can_log_to_table(fr, rate_hz=5)
    assert tb.meta["channels"] == {"can0": len(msgs) // 2}
    note = next(x for x in tb.notes if "CAN channels" in x)
    assert "can1" in note and "only can0 carries the sensors' parameter groups" in note
    assert set(tb.frame["CT"].drop_nulls().to_list()) == {90.0}


def test_a_single_channel_log_has_no_channel_note(tmp_path, messages):
    tb = can_log_to_table(_write(tmp_path / "one.blf", messages), rate_hz=5)
    assert not any("channel" in x.lower() for x in tb.notes)
    assert tb.meta["channels"] == {"1": len(messages)} and tb.meta["truncated"] is None


def test_a_truncated_blf_says_where_it_ends(tmp_path):
    msgs = synthetic_messages(30.0)
    p = tmp_path / "cut.blf"
    with can.Logger(str(p), max_container_size=4096) as lg:  # several containers
        for m in msgs:
            lg.on_message_received(m)
    whole = p.read_bytes()
    full = read_can_log(p)
    assert len(full) == len(msgs) and full.truncated is None
    assert not any("truncated" in x for x in full.report())
    cut = len(whole) * 2 // 3
    p.write_bytes(whole[:cut])
    fr = read_can_log(p)
    assert 0 < len(fr) < len(msgs)
    assert fr.truncated == f"object {len(fr) + 1} / byte {cut}"
    note = next(x for x in fr.report() if "truncated" in x)
    assert f"truncated at object {len(fr) + 1} / byte {cut}" in note
    assert f"announces {len(whole)} bytes and {len(msgs)} objects" in note
    # the frames read are the first ones of the recording
    np.testing.assert_allclose(fr.t, [m.timestamp for m in msgs[: len(fr)]])
    tb = can_log_to_table(fr, rate_hz=5)
    assert tb.meta["truncated"] == fr.truncated and any("truncated" in x for x in tb.notes)


def test_cli_convert_channel_option(tmp_path, capsys):
    msgs = _two_buses()
    p = _write(tmp_path / "two.log", msgs)
    out = tmp_path / "t.csv"
    assert main(["convert", str(p), "-o", str(out), "--rate-hz", "5"]) == 2
    err = capsys.readouterr().err
    assert "can0" in err and "can1" in err and "--channel" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert main(["convert", str(p), "-o", str(out), "--rate-hz", "5", "--channel", "can1"]) == 0
    from sfdia.io.formats import read_table

    tb = read_table(out)
    assert set(tb.frame["CT"].drop_nulls().to_list()) == {CT_SECOND}
    t0_can1 = min(m.timestamp for m in msgs if m.channel == "can1")
    assert tb.meta["t0_s"] == pytest.approx(t0_can1, abs=1e-5) and t0_can1 > T0
    assert main(["convert", str(p), "-o", str(out), "--channel", "can9"]) == 2
    assert "no frames on channel 'can9'" in capsys.readouterr().err
