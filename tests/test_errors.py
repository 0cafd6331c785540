"""Errors name parameters the library's way, the command line its flags'; rates have one owner.

The library's message names the Python keyword (``duration_s``); the command line prints the
same error with its flag (``--duration-s``) through ``sfdia.cli.common.FLAGS``; a parameter with
no flag keeps its name. Every flag of that table exists on some command.
"""

from __future__ import annotations

import pickle

import click
import pytest

from sfdia.cli import COMMANDS, main
from sfdia.cli.common import FLAGS, error_line, flag_of
from sfdia.errors import ConfigError, DataError, SfdiaError
from sfdia.rates import (
    ANY_RATE,
    DATA_RATE,
    LIVE_RATE,
    OBD_STEP_RATE,
    PLANT_RATE,
    SIMULATE_RATE,
    check_rate,
)


def test_a_parameter_error_names_the_keyword_and_renders_with_another_name():
    e = ConfigError("expected a positive number, got -1.0", param="duration_s")
    assert str(e) == "duration_s: expected a positive number, got -1.0"
    assert e.render(lambda p: p.upper()) == "DURATION_S: expected a positive number, got -1.0"
    assert error_line(e) == "--duration-s: expected a positive number, got -1.0"
    v = ConfigError("unsupported file type '.txt'", param="status_log", value="run.txt")
    assert str(v) == "status_log run.txt: unsupported file type '.txt'"
    assert error_line(v) == "--status-log run.txt: unsupported file type '.txt'"


def test_other_parameters_in_the_text_are_rendered_too_and_braces_of_data_survive():
    e = ConfigError("must differ from {channel} (file {a}.log)", param="out_channel",
                    refs=("channel",))
    assert str(e) == "out_channel: must differ from channel (file {a}.log)"
    assert error_line(e) == "--out-channel: must differ from --channel (file {a}.log)"


def test_a_parameter_without_a_flag_keeps_its_name_and_a_plain_error_is_unchanged():
    e = ConfigError("expected a number of seconds >= 0, got -1", param="recv_error_limit_s")
    assert "recv_error_limit_s" not in FLAGS and flag_of("recv_error_limit_s") == \
        "recv_error_limit_s"
    assert error_line(e) == str(e)
    plain = DataError("trip.csv: no samples")
    assert error_line(plain) == str(plain) == "trip.csv: no samples" and plain.param is None


def test_errors_pickle_with_their_parameter():
    e = pickle.loads(pickle.dumps(ConfigError("x", param="workers", value=0, refs=("workers",))))
    assert type(e) is ConfigError and (e.param, e.value, e.refs) == ("workers", "0",
                                                                     ("workers",))
    assert error_line(e) == "--workers 0: x"
    from sfdia.obd.pids import NegativeResponse

    n = NegativeResponse(0x12)  # its own constructor: pickled as before
    assert n.nrc == 0x12 and isinstance(n, SfdiaError)


def _all_flags() -> set[str]:
    import importlib

    out: set[str] = set()

    def walk(cmd: click.Command) -> None:
        for p in cmd.params:
            out.update(o for o in p.opts if o.startswith("--"))
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    for mod, _ in COMMANDS.values():
        walk(importlib.import_module(mod).command)
    return out


def test_every_mapped_flag_is_a_flag_of_some_command():
    flags = _all_flags()
    assert set(FLAGS.values()) <= flags, set(FLAGS.values()) - flags


@pytest.mark.parametrize(("argv", "line"), [
    (["simulate", "--out", "x.parquet", "--rate-hz", "5000"],
     "sfdia: error: --rate-hz: expected a rate in Hz in [0.1, 1000], got 5000.0"),
    (["run", "--model", "nowhere", "--rate-hz", "2500"],
     "sfdia: error: --rate-hz: expected a rate in Hz in (0, 2000], got 2500.0"),
])
def test_the_command_line_names_its_flag(argv, line, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [line]


# --- rates: one owner, named limits ---------------------------------------------------------

@pytest.mark.parametrize(("limit", "inside", "outside"), [
    (ANY_RATE, [1e-6, 5.0, 1e9], [0.0, -1.0, float("inf"), float("nan")]),
    (DATA_RATE, [1e-3, 10_000.0], [0.0, 10_000.5]),
    (LIVE_RATE, [200.0, 2_000.0], [2_000.1, 0.0]),
    (OBD_STEP_RATE, [2.03, 1_000.0], [1_000.1]),
    (PLANT_RATE, [0.01, 1_000.0], [0.009, 1_000.1]),
    (SIMULATE_RATE, [0.1, 1_000.0], [0.099, 1_000.1]),
])
def test_rate_limits(limit, inside, outside):
    for r in inside:
        assert check_rate(r, limit=limit) == r
    for r in outside:
        with pytest.raises(ConfigError, match=r"^rate_hz: expected a rate in Hz in "):
            check_rate(r, limit=limit)


def test_rate_check_keeps_the_callers_error_class_and_refuses_non_numbers():
    with pytest.raises(DataError, match=r"^rate_hz: .*in \(0, 10000\], got 0"):
        check_rate(0, limit=DATA_RATE, error=DataError)
    with pytest.raises(ValueError, match=r"^step_hz: .*got True"):
        check_rate(True, param="step_hz", error=ValueError)
    with pytest.raises(ConfigError, match="got '5'"):
        check_rate("5")
    import numpy as np

    assert check_rate(np.int64(200), limit=LIVE_RATE) == 200.0
    assert str(SIMULATE_RATE) == "[0.1, 1000]" and str(ANY_RATE) == "(0, inf)"


def test_the_rate_checks_of_the_library_are_the_owners():
    from sfdia.io.resample import resample
    from sfdia.j1939.logtable import can_log_to_table
    from sfdia.plant import EngineSimulator
    from sfdia.synthetic import synthetic_table

    with pytest.raises(DataError, match=r"^rate_hz: expected a rate in Hz in \(0, inf\)"):
        resample(synthetic_table(20, 5.0), -1.0)
    with pytest.raises(DataError, match=r"^rate_hz: expected a rate in Hz in \(0, 10000\]"):
        can_log_to_table(None, rate_hz=20_000.0)
    with pytest.raises(ConfigError, match=r"^rate_hz: expected a rate in Hz in \[0.01, 1000\]"):
        EngineSimulator("steady", 2_000.0)
