"""``sfdia run`` and ``sfdia simulate --interface`` from the command line (in-process, virtual bus)."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.io.formats import read_table

from .run_support import SA, T0, drain, new_channel, trained_model, vbus


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    from sfdia.training import save_model

    d = tmp_path_factory.mktemp("rt") / "model"
    save_model(trained_model(), d)
    return d


def _wait_for_listener(channel: str, n: int = 1, timeout: float = 10.0) -> None:
    """Block until ``n`` buses are open on a virtual channel (the command's own)."""
    from can.interfaces import virtual

    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if len(virtual.channels.get(channel, ())) >= n:
            return
        time.sleep(0.005)
    raise AssertionError(f"nothing listens on {channel}")


def _engine_later(channel: str, duration_s: float, speed=None, faults=()):
    from sfdia.faults import parse_fault_spec
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    def go():
        _wait_for_listener(channel)
        bus = vbus(channel)
        try:
            sim = EngineSimulator("whtc", 20.0, seed=3, ambient_kpa=101.3, duration_s=duration_s)
            EngineBus(sim, bus, faults=[parse_fault_spec(f) for f in faults], speed=speed,
                      t0=T0).run()
        finally:
            bus.shutdown()

    th = threading.Thread(target=go, daemon=True)
    th.start()
    return th


@pytest.mark.parametrize("suffix", [".parquet", ".mf4"])
def test_cli_monitor_writes_the_status_log(model_dir, tmp_path, capsys, suffix):
    ch = new_channel("cli")
    log = tmp_path / f"status{suffix}"
    th = _engine_later(ch, 45.0, faults=["BP:step:32:77"])
    rc = main(["run", "--model", str(model_dir), "--interface", "virtual", "--channel", ch,
               "--duration-s", "44", "--status-log", str(log), "--no-live"])
    th.join(10)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "sample latency" in out and "frames in" in out and "DTCs active 102/" in out
    assert "J1939 address 0x80: claimed (NAME" in out
    tab = read_table(log)
    for c in ("BP", "BP_meas", "BP_est", "BP_res_fast", "BP_accommodated", "BP_fmi", "CT_reason",
              "compute_ms"):
        assert c in tab.channels
    assert 215 <= len(tab) <= 221  # 5 Hz over 44 s
    acc = tab.array(["BP_accommodated"])[:, 0]
    fmi = tab.array(["BP_fmi"])[:, 0]
    assert acc[-1] == 1 and np.isfinite(fmi[-1]) and np.all(np.isnan(fmi[acc == 0]))
    assert [p.name for p in tmp_path.iterdir()] == [log.name]  # no temporary file left


def test_cli_monitor_commissioning(model_dir, capsys):
    from sfdia.training import load_model

    warm = load_model(model_dir).settings.warmup_s
    ch = new_channel("com")
    th = _engine_later(ch, 45.0)
    rc = main(["run", "--model", str(model_dir), "--interface", "virtual", "--channel", ch,
               "--duration-s", "44", "--commission-s", str(40.0 - warm), "--no-live"])
    th.join(10)
    out = capsys.readouterr().out
    assert rc == 0, out
    line = next(ln for ln in out.splitlines() if ln.startswith("commissioning"))
    assert "applied" in line and "BP G <- " in line and "FP G <- " in line


def test_cli_sigterm_ends_the_run_cleanly(model_dir, tmp_path, capsys):
    ch = new_channel("term")
    log = tmp_path / "status.parquet"
    th = _engine_later(ch, 120.0, speed=40.0)

    def term():
        _wait_for_listener(ch, 2)
        time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)

    killer = threading.Thread(target=term, daemon=True)
    killer.start()
    rc = main(["run", "--model", str(model_dir), "--interface", "virtual", "--channel", ch,
               "--status-log", str(log), "--no-live"])
    killer.join(10)
    th.join(10)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    tab = read_table(log)
    assert len(tab) > 20
    assert f"{len(tab)} samples" in out  # the summary names the status log's rows
    assert [p.name for p in tmp_path.iterdir()] == [log.name]


@pytest.mark.parametrize("args, msg", [
    (["--model", "/nonexistent/model"], "not a model directory"),
    (["--status-log", "x.txt"], "--status-log"),
    (["--interface", "nonsense"], "not a python-can interface"),
    (["--source-address", "0x1FF"], "--source-address"),
    (["--duration-s", "-1"], "--duration-s"),
    (["--out-channel", "same"], "--out-channel: must differ from --channel"),
    (["--name-identity", "0x200000"], "--name-identity"),
    (["--name-function", "engine"], "--name-function"),
    (["--name-manufacturer", "2048"], "--name-manufacturer"),
    (["--commission-s", "-5"], "commission_s: expected"),
    (["--sensor-address", "engine"], "--sensor-address: expected a number 0..253"),
])
def test_cli_run_user_errors(model_dir, capsys, args, msg):
    base = {"--model": str(model_dir), "--interface": "virtual", "--channel": "same"}
    for k in range(0, len(args), 2):
        base[args[k]] = args[k + 1]
    argv = ["run", "--no-live"] + [x for kv in base.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_simulate_publishes_on_the_bus(capsys):
    ch = new_channel("sim")
    rx = vbus(ch)
    try:
        rc = main(["simulate", "--interface", "virtual", "--channel", ch, "--rate-hz", "20",
                   "--duration-s", "3", "--speed", "0", "--cycle", "steady",
                   "--fault", "CT:dropout:1", "--silence", "IC1@1"])
        got = drain(rx)
    finally:
        rx.shutdown()
    assert rc == 0, capsys.readouterr()
    assert len(got) > 60 and {m.arbitration_id & 0xFF for m in got} == {0}
    assert got[0].arbitration_id == 0x18EEFF00  # the engine claims its address first
    assert "published" in capsys.readouterr().out
    rx = vbus(ch)
    try:
        assert main(["simulate", "--interface", "virtual", "--channel", ch, "--rate-hz", "20",
                     "--duration-s", "1", "--speed", "0", "--cycle", "steady",
                     "--no-address-claim"]) == 0
        got = drain(rx)
    finally:
        rx.shutdown()
    assert got and all(m.arbitration_id != 0x18EEFF00 for m in got)
    assert main(["simulate", "--cycle", "steady", "--duration-s", "3"]) == 2  # no --out, no bus
    assert main(["simulate", "--interface", "virtual", "--duration-s", "3"]) == 2
    assert SA == 0x80
