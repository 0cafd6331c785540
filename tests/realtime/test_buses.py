"""Buses people have: the virtual bus across processes, udp_multicast and its echoes, a gateway
whose two sides are one bus, and the compiled step warmed up before the first live sample."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from sfdia.cli import main
from sfdia.errors import ConfigError
from sfdia.realtime.bus import EchoFilter, echoes_own_frames, interface_of, open_bus, virtual_peers
from sfdia.realtime.run import Runner, RunOptions
from sfdia.scheme import Scheme

from .run_support import T0, new_channel, trained_model, vbus

REPO = Path(__file__).resolve().parents[2]


class EchoingBus(can.BusABC):
    """A bus that hands every frame it sends back to itself (as udp_multicast does), plus frames
    queued by the test as if another node sent them."""

    def __init__(self) -> None:
        super().__init__(channel="echo")
        self.queue: list[can.Message] = []
        self.fail_next = False

    def send(self, msg, timeout=None):
        if self.fail_next:
            self.fail_next = False
            raise can.CanOperationError("queue full")
        self.queue.append(msg)

    def _recv_internal(self, timeout):
        return (self.queue.pop(0) if self.queue else None), False


def _msg(cid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cid, data=data, is_extended_id=True)


def test_echo_filter_drops_each_echo_once_and_nothing_else():
    raw = EchoingBus()
    bus = EchoFilter(raw, window_s=0.5)
    bus.send(_msg(0x18FECA80, b"\x00\xff\x00\x00\x00\x00\xff\xff"))
    raw.queue.append(_msg(0x18FECA80, b"\x00\xff\x00\x00\x00\x00\xff\xff"))  # another copy
    raw.queue.append(_msg(0x18FECA80, b"\x40\xff"))  # same id, other data: not ours
    got = [bus.recv(0), bus.recv(0), bus.recv(0)]
    # the echo is dropped, the second identical frame (not an echo of anything) is kept
    assert [bytes(m.data) for m in got if m is not None] == [
        b"\x00\xff\x00\x00\x00\x00\xff\xff", b"\x40\xff"]
    assert got[2] is None and bus.echoes == 1 and bus.pending == 0
    # a frame that could not be sent has no echo to wait for
    raw.fail_next = True
    with pytest.raises(can.CanOperationError):
        bus.send(_msg(0x100, b"\x01"))
    assert bus.pending == 0
    # past the window a copy is a new frame
    bus.window_s = 0.01
    raw.send(_msg(0x101, b"\x02"))  # what another node sends
    bus.send(_msg(0x101, b"\x02"))
    raw.queue.clear()
    time.sleep(0.03)
    raw.queue.append(_msg(0x101, b"\x02"))
    assert bus.recv(0) is not None and bus.echoes == 1


def test_interfaces_that_echo_are_recognised():
    ch = new_channel("kind")
    v = vbus(ch)
    try:
        assert interface_of(v) == "virtual" and not echoes_own_frames(v)
        assert interface_of(EchoingBus()) is None  # an unknown class: left alone
        assert virtual_peers(v) == 0
        w = vbus(ch)
        assert virtual_peers(v) == 1
        w.shutdown()
        assert virtual_peers(v) == 0
    finally:
        v.shutdown()


def test_udp_multicast_without_msgpack_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "msgpack", None)  # import msgpack -> ImportError
    with pytest.raises(ConfigError, match=r'sfdia\[live\]'):
        open_bus("udp_multicast", "239.74.163.2")


def test_a_run_alone_on_a_virtual_bus_stops_with_the_reason():
    sch = Scheme(trained_model())
    r = Runner(sch, RunOptions(channel=new_channel("alone"), virtual_grace_s=0.3,
                               warm_up=False))
    t = time.perf_counter()
    s = r.run()
    assert time.perf_counter() - t < 5.0
    assert r.fatal is not None and "one Python process" in r.fatal and "udp_multicast" in r.fatal
    assert any("one Python process" in p for p in s.problems)


def test_cli_refuses_virtual_with_nobody_in_the_process(tmp_path, capsys):
    from sfdia.training import save_model

    d = tmp_path / "model"
    save_model(trained_model(), d)
    assert main(["run", "--model", str(d), "--interface", "virtual", "--channel",
                 new_channel("cli-alone"), "--no-live", "--no-address-claim"]) == 2
    err = capsys.readouterr().err
    assert "one Python process" in err and "udp_multicast" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert main(["simulate", "--interface", "virtual", "--channel", new_channel("sim-alone"),
                 "--cycle", "steady", "--duration-s", "2", "--speed", "0"]) == 2
    assert "one Python process" in capsys.readouterr().err


def test_gateway_whose_two_sides_are_one_bus_stops_with_the_reason():
    """Both sides on one virtual channel: every forwarded frame comes back on the sensor side."""
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    ch = new_channel("loop")
    a, b, eng_bus = vbus(ch), vbus(ch), vbus(ch)
    sch = Scheme(trained_model())
    r = Runner(sch, RunOptions(channel=ch, out_channel=ch + "-b", idle_advance_s=None,
                               address_claim=False, warm_up=False, loop_window_s=0.5,
                               loop_limit=50), bus=a, out_bus=b)
    try:
        r.start()
        sim = EngineSimulator("steady", 20.0, seed=3, ambient_kpa=101.3, duration_s=30.0)
        th = threading.Thread(target=EngineBus(sim, eng_bus, speed=5.0, t0=T0,
                                               claim_name=None).run,
                              kwargs={"stop_event": r.stop_event}, daemon=True)
        th.start()
        assert r.stop_event.wait(20.0), "the loop was not detected"
        s = r.finish()
        th.join(10)
    finally:
        for x in (a, b, eng_bus):
            x.shutdown()
    assert r.fatal is not None and "two channels are one bus" in r.fatal
    assert s.counters["looped_frames"] > 50


def _udp_ok() -> bool:
    try:
        bus = open_bus("udp_multicast", "239.74.163.40")
    except ConfigError:
        return False
    bus.shutdown()
    return True


udp = pytest.mark.skipif(not _udp_ok(), reason="no IP multicast on this machine")


@udp
def test_monitor_and_gateway_on_udp_multicast_ignore_their_own_echoes():
    """The engine on one multicast group; sfdia as a gateway to a second group: no frame is
    forwarded twice, no claim of our own is taken for another node's, the sides stay apart."""
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus

    g = uuid.uuid4().int % 200 + 20
    ga, gb = f"239.74.{g}.1", f"239.74.{g}.2"
    eng = open_bus("udp_multicast", ga)
    ems = open_bus("udp_multicast", gb)  # a listener on the EMS side
    sch = Scheme(trained_model())
    r = Runner(sch, RunOptions(interface="udp_multicast", channel=ga, out_channel=gb,
                               duration_s=4.0))
    try:
        r.start()
        sim = EngineSimulator("steady", 20.0, seed=3, ambient_kpa=101.3, duration_s=5.5)
        res = EngineBus(sim, eng, speed=1.0, t0=T0).run()
        s = r.run()
        heard = []
        while (m := ems.recv(0.2)) is not None:
            heard.append(m)
    finally:
        r.finish()
        eng.shutdown()
        ems.shutdown()
    c = s.counters
    assert res.frames > 80
    # every engine frame once on each side; nothing came back from the EMS side (nobody sends
    # there), our own frames were recognised as echoes
    assert c["frames_back"] == 0 and c["own_echoes_dropped"] >= c["frames_out"] - 2
    assert c["frames_in"] <= res.frames + 1  # + the engine's claim
    ids = [(m.arbitration_id, bytes(m.data)) for m in heard if m.arbitration_id & 0xFF == 0]
    assert len(ids) == c["frames_in"]  # the EMS side got each engine frame exactly once
    assert not any("own NAME" in p for p in s.problems) and r.fatal is None


def _signatures_script(model_dir: Path, warm: bool) -> str:
    return f"""
import json, sys
sys.path.insert(0, {str(REPO / 'tests')!r})
from sfdia.scheme import kernel as KN
from sfdia.scheme import Scheme
from sfdia.training import load_model
from sfdia.realtime.run import Runner, RunOptions
from sfdia.plant import EngineSimulator
from sfdia.plant.engine_bus import EngineBus
import can
ch = 'warm-{uuid.uuid4().hex[:6]}'
n0 = len(KN.scheme_step.signatures)
r = Runner(Scheme(load_model({str(model_dir)!r})), RunOptions(channel=ch, duration_s=3.0,
           idle_advance_s=None, warm_up={warm}, address_claim=False))
eng = can.Bus(interface='virtual', channel=ch, preserve_timestamps=True)
# the engine made before the loop opens: a runner that hears nothing for duration_s of wall time
# ends, and building the simulator (its compiled code) can take that long on a loaded machine
sim = EngineSimulator('steady', 20.0, seed=3, ambient_kpa=101.3, duration_s=4.0)
bus_engine = EngineBus(sim, eng, speed=None, t0=1.7e9, claim_name=None)
r.start()
n1 = len(KN.scheme_step.signatures)
bus_engine.run()
s = r.run()
eng.shutdown()
print(json.dumps([n0, n1, len(KN.scheme_step.signatures), s.steps]))
"""


@pytest.mark.slow
def test_first_live_sample_does_not_compile(tmp_path):
    """In a fresh process: with the warm-up, the scheme step's dispatcher has its signature
    before the loop opens and the live samples add none; without it, the first live sample is
    what compiles (the check can fail)."""
    from sfdia.training import save_model

    d = tmp_path / "model"
    save_model(trained_model(), d)
    env = {"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"}
    got = {}
    for warm in (True, False):
        out = subprocess.run([sys.executable, "-c", _signatures_script(d, warm)], env=env,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        got[warm] = json.loads(out.stdout.strip().splitlines()[-1])
    # (signatures at import, after start, after the run; samples run)
    assert got[True][:3] == [0, 1, 1] and got[True][3] > 0, got
    assert got[False][:3] == [0, 0, 1] and got[False][3] > 0, got
