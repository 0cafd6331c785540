"""Live OBD-II: the service 01 codec (hand-computed bytes), ISO-TP single and multi frame through
can-isotp with the simulated ECU on a virtual bus, the ELM327 path with a fake python-OBD
connection, and ``sfdia run --obd`` end to end on a logged Etios trip (skips without the data)."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sfdia.cli import main
from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.obd import pids as P

from .run_support import new_channel

pytest.importorskip("isotp")


# --- the codec -----------------------------------------------------------------------------------
@pytest.mark.parametrize("pid, data, value", [
    (0x0C, bytes([0x1A, 0xF8]), 1726.0),  # (256·26 + 248)/4
    (0x05, bytes([0x7B]), 83.0),  # 123 − 40
    (0x06, bytes([0x80]), 0.0),  # 100·128/128 − 100
    (0x07, bytes([0x7A]), -4.6875),  # 100·122/128 − 100
    (0x0B, bytes([0x65]), 101.0),
    (0x11, bytes([0xFF]), 100.0),
    (0x3C, bytes([0x13, 0x88]), 460.0),  # 5000/10 − 40
    (0x42, bytes([0x30, 0x5E]), 12.382),  # 12382/1000
])
def test_j1979_formulas(pid, data, value):
    p = P.PIDS[pid]
    assert p.decode(data) == pytest.approx(value)
    assert p.encode(value) == data  # the inverse, exact on the encoding's grid


def test_requests_and_responses_bytes():
    assert P.request([0x0C]) == bytes([0x01, 0x0C])
    assert P.request([0x05, 0x0B, 0x0C, 0x0D, 0x0F, 0x11]).hex() == "01050b0c0d0f11"
    with pytest.raises(ValueError):
        P.request([1, 2, 3, 4, 5, 6, 7])  # at most six PIDs
    # a multi-PID answer: PIDs in any order, each followed by its own number of bytes
    ans = bytes.fromhex("410c1af8057b0d32")
    assert P.parse_response(ans) == {0x0C: b"\x1a\xf8", 0x05: b"\x7b", 0x0D: b"\x32"}
    assert P.response([(0x0C, b"\x1a\xf8"), (0x05, b"\x7b")]).hex() == "410c1af8057b"
    with pytest.raises(P.NegativeResponse, match="request out of range") as e:
        P.parse_response(bytes.fromhex("7f0131"))
    assert e.value.nrc == 0x31
    with pytest.raises(P.ObdError, match="2 data bytes"):
        P.parse_response(bytes.fromhex("410c1a"))  # cut short
    with pytest.raises(P.ObdError, match="unknown length"):
        P.parse_response(bytes.fromhex("41fe0102"))
    with pytest.raises(P.ObdError, match="not a service 01 response"):
        P.parse_response(bytes.fromhex("620c00"))


def test_supported_pid_bitmaps():
    # J1979's example: PID 0x00 answering BE 1F A8 13 supports 01,03-06,0C-0F,11,13,15,1C,1F,20
    assert P.supported_in(0x00, bytes.fromhex("be1fa813")) == {
        0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x0C, 0x0D, 0x0E, 0x0F, 0x10, 0x11, 0x13, 0x15, 0x1C,
        0x1F, 0x20}
    assert P.bitmap(0x00, [0x01]) == bytes([0x80, 0, 0, 0])
    assert P.bitmap(0x00, [0x20]) == bytes([0, 0, 0, 0x01])  # the next bitmap PID
    assert P.bitmap(0x40, [0x42, 0x4C]) == bytes([0x40, 0x10, 0, 0])
    maps = P.bitmaps_for({0x05, 0x0C, 0x33, 0x42})
    assert set(maps) == {0x00, 0x20, 0x40}
    assert P.supported_in(0x00, maps[0x00]) == {0x05, 0x0C, 0x20}
    assert P.supported_in(0x20, maps[0x20]) == {0x33, 0x40}
    assert P.supported_in(0x40, maps[0x40]) == {0x42}


@given(st.dictionaries(st.sampled_from(sorted(P.PIDS)), st.floats(-1e4, 1e5), min_size=1,
                       max_size=6))
def test_response_round_trip(values):
    pairs = [(p, P.PIDS[p].encode(v)) for p, v in values.items()]
    got = P.parse_response(P.response(pairs))
    assert got == dict(pairs)
    for p, v in values.items():  # clipped to the encoding's range, within half a step
        k = P.PIDS[p].kind
        want = min(max(v, k.lo), k.hi)
        assert abs(P.PIDS[p].decode(got[p]) - want) <= k.scale / 2 + 1e-9


def test_sensor_names_map_to_pids():
    from sfdia.signals import load_config

    m = P.pids_for_config(load_config("obd_toyota_etios"))
    assert m["INTAKE_MANIFOLD_PRESSURE"].pid == 0x0B and m["COOLANT_TEMPERATURE"].pid == 0x05
    assert len({p.pid for p in m.values()}) == 16
    with pytest.raises(ConfigError, match="not OBD-II service 01 PIDs"):
        P.pids_for_config(load_config("hdde9"))


# --- ISO-TP with the simulated ECU ----------------------------------------------------------------
def _trip(n: int = 40) -> Table:
    """A small trip: MAP ramps 30..69 kPa, coolant 80 degC, rpm 800 + 10·i, one missing value."""
    i = np.arange(n, dtype=float)
    ch = {"INTAKE_MANIFOLD_PRESSURE": 30.0 + i, "COOLANT_TEMPERATURE": np.full(n, 80.0),
          "ENGINE_RPM": 800.0 + 10.0 * i, "VEHICLE_SPEED": np.full(n, 50.0),
          "THROTTLE": np.full(n, 20.0), "CONTROL_MODULE_VOLTAGE": np.full(n, 14.1),
          "CATALYST_TEMPERATURE_BANK1_SENSOR1": np.full(n, 600.0)}
    ch["VEHICLE_SPEED"][5] = np.nan
    return Table.from_arrays(i, ch, {k: "" for k in ch})


@pytest.fixture
def ecu_and_link():
    from sfdia.obd.ecu import SimulatedEcu, TripSource
    from sfdia.obd.link import CanObdLink

    ch = new_channel("obd")
    ebus = can.Bus(interface="virtual", channel=ch)
    tbus = can.Bus(interface="virtual", channel=ch)
    spy = can.Bus(interface="virtual", channel=ch)
    src = TripSource(_trip(), rows_per_s=1e-9)  # row 0 throughout
    ecu = SimulatedEcu(ebus, src, reply_delay_s=(0.0, 0.002)).start()
    link = CanObdLink(tbus)
    yield ecu, link, spy
    link.close()
    ecu.stop()
    for b in (ebus, tbus, spy):
        b.shutdown()


def _frames(spy):
    out = []
    while (m := spy.recv(0.05)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def test_isotp_single_and_multi_frame_with_the_simulated_ecu(ecu_and_link):
    ecu, link, spy = ecu_and_link
    assert ecu.requests == 0
    sup = link.discover(wait_s=0.1)
    assert sup == {0x7E8: {0x05, 0x0B, 0x0C, 0x0D, 0x11, 0x3C, 0x42}}
    _frames(spy)
    # one PID: a single frame each way; the request functional on 0x7DF, padded with 55
    r = link.query([0x0C])
    assert r.values == {0x0C: bytes([0x0C, 0x80])} and not r.missing and r.timeouts == 0
    fr = _frames(spy)
    assert fr[0] == (0x7DF, bytes.fromhex("02010c5555555555"))
    assert fr[1] == (0x7E8, bytes.fromhex("04410c0c80555555"))
    # six PIDs: 14 bytes of answer -> first frame + consecutive frame after our flow control
    r = link.query([0x05, 0x0B, 0x0C, 0x11, 0x3C, 0x42])
    assert r.timeouts == 0 and not r.missing
    assert P.PIDS[0x3C].decode(r.values[0x3C]) == 600.0
    assert P.PIDS[0x42].decode(r.values[0x42]) == pytest.approx(14.1)
    assert P.PIDS[0x0B].decode(r.values[0x0B]) == 30.0
    fr = _frames(spy)
    ids = [cid for cid, _ in fr]
    assert ids[:2] == [0x7DF, 0x7E8] and fr[1][1][0] >> 4 == 1  # first frame
    assert (0x7E0, bytes.fromhex("3000005555555555")) in fr  # flow control, physical
    assert fr[-1][0] == 0x7E8 and fr[-1][1][0] >> 4 == 2  # consecutive frame
    # a PID the ECU does not support is left out (and reported missing), the rest answered
    r = link.query([0x0C, 0x0F])
    assert set(r.values) == {0x0C} and r.missing == [0x0F]


def test_missing_answers_are_counted_as_timeouts():
    from sfdia.obd.ecu import SimulatedEcu, TripSource
    from sfdia.obd.link import CanObdLink

    ch = new_channel("miss")
    ebus, tbus = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual",
                                                                    channel=ch)
    ecu = SimulatedEcu(ebus, TripSource(_trip(), rows_per_s=1e-9), reply_delay_s=(0, 0.001),
                       miss_rate=0.3, seed=4).start()
    link = CanObdLink(tbus, p2_s=0.02)
    try:
        assert link.discover(wait_s=0.1)  # a missed bitmap request is asked again
        missed0 = ecu.missed
        res = [link.query([0x0C, 0x05]) for _ in range(40)]
    finally:
        link.close()
        ecu.stop()
        ebus.shutdown()
        tbus.shutdown()
    timeouts = sum(r.timeouts for r in res)
    assert timeouts == ecu.missed - missed0 > 0  # every answer left out, and only those
    assert sum(1 for r in res if r.values) == 40 - timeouts


# --- ELM327 through python-OBD, with a fake connection ---------------------------------------------
class FakeObd:
    """What ``obd.OBD`` offers sfdia: status, supports, query (raw messages), close."""

    def __init__(self, values: dict[int, float], status="Car Connected") -> None:
        import obd

        self.obd, self.values, self._status = obd, values, status
        self.queries: list[int] = []
        self.closed = False

    def status(self):
        return self._status

    def supports(self, cmd):
        return cmd.pid in self.values

    def query(self, cmd):
        from obd.OBDResponse import OBDResponse
        from obd.protocols.protocol import ECU, Message

        self.queries.append(cmd.pid)
        v = self.values.get(cmd.pid)
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return OBDResponse()  # no data: python-OBD's null response
        m = Message([])
        m.ecu = ECU.ENGINE  # what python-OBD's protocol layer sets for the engine's answers
        m.data = bytearray([0x41, cmd.pid]) + P.PIDS[cmd.pid].encode(v)
        return cmd([m])

    def close(self):
        self.closed = True


def test_elm327_link_decodes_raw_answers_and_counts_no_data():
    pytest.importorskip("obd")
    from sfdia.obd.link import ElmObdLink

    fake = FakeObd({0x0C: 1726.0, 0x05: 83.0, 0x0B: math.nan})
    link = ElmObdLink("/dev/fake", connection=fake)
    assert link.discover() == {0x7E8: {0x0C, 0x05, 0x0B}}
    r = link.query([0x0C, 0x05, 0x0B])
    assert fake.queries == [0x0C, 0x05, 0x0B]  # one PID per query
    assert P.PIDS[0x0C].decode(r.values[0x0C]) == 1726.0 and r.values[0x05] == b"\x7b"
    assert r.missing == [0x0B] and r.timeouts == 1
    link.close()
    assert fake.closed
    with pytest.raises(ConfigError, match="ignition on"):
        ElmObdLink("/dev/fake", connection=FakeObd({}, status="ELM Connected"))


def test_obd_runner_through_a_fake_elm327(tmp_path):
    """The whole live loop on the ELM path: every sensor polled, the scheme stepped, the status
    log written; a sensor the car stops answering goes missing after ``stale_s``."""
    pytest.importorskip("obd")
    from sfdia.io.formats import read_table
    from sfdia.obd.link import ElmObdLink
    from sfdia.obd.live import ObdOptions, ObdRunner
    from sfdia.scheme import Scheme

    model = _etios_like_model()
    cfg = model.config
    vals = {P.pid_for_sensor(s.name).pid: 0.5 * (s.lo + s.hi) for s in cfg.sensors}
    fake = FakeObd(vals)
    link = ElmObdLink("/dev/fake", connection=fake)
    log = tmp_path / "s.parquet"
    r = ObdRunner(Scheme(model), link, ObdOptions(step_hz=20.0, duration_s=1.5, stale_s=0.3,
                                                  status_log=log, warm_up=False))
    r.start()
    import time

    time.sleep(0.3)
    fake.values[0x0B] = math.nan  # the car stops answering MAP
    s = r.run()
    assert 29 <= s.steps + s.skipped <= 32  # 1.5 s at 20 Hz (a loaded machine may skip)
    assert s.requests > 16 and all(d["answers"] > 0 for d in s.pids.values())
    tab = read_table(log)
    reason = tab.array(["INTAKE_MANIFOLD_PRESSURE_reason"])[:, 0]
    assert reason[0] == 0 and reason[-1] == 5  # valid, then timed out (held no longer)
    assert s.pids["INTAKE_MANIFOLD_PRESSURE"]["missed"] > 0 and s.timeouts > 0


def _etios_like_model():
    """A tiny linear model of the Etios configuration (no real data needed)."""
    from functools import lru_cache

    @lru_cache(maxsize=1)
    def build():
        from sfdia.signals import load_config
        from sfdia.training import SearchGrid, train, tune

        cfg = load_config("obd_toyota_etios")

        def table(n, seed):
            r = np.random.default_rng(seed)
            t = np.arange(n, dtype=float)
            rpm = 1500 + 700 * np.sin(t / 40) + r.normal(0, 30, n)
            thr = 20 + 10 * np.sin(t / 40 + 0.3) + r.normal(0, 1, n)
            ch = {}
            for s in cfg.sensors:
                mid, half = 0.5 * (s.lo + s.hi), 0.1 * (s.hi - s.lo)
                ch[s.name] = mid + half * np.tanh((rpm - 1500) / 700) + r.normal(0, half / 50, n)
            ch["ENGINE_RPM"], ch["THROTTLE"] = rpm, thr
            ch["INTAKE_MANIFOLD_PRESSURE"] = 30 + 1.5 * thr + r.normal(0, 0.5, n)
            return Table.from_arrays(t, ch, {s.name: s.unit for s in cfg.sensors})

        res = train(table(900, 1), table(500, 2), cfg, grid=SearchGrid(E1=(10.0,), E2=(0.5,),
                                                                        lam=(0.8,)))
        res.model.thresholds = tune(res.model, table(500, 2), method="ours").thresholds
        return res.model

    return build()


# --- sfdia run --obd end to end on a logged trip ----------------------------------------------------
@pytest.fixture(scope="module")
def etios_trip(shared_data):
    p = shared_data / "obd_toyota_etios" / "idle6.csv"
    if not p.is_file():
        pytest.skip("the Etios trips are absent from the shared data folder")
    return p


@pytest.mark.slow
def test_sfdia_run_obd_on_the_simulated_ecu(etios_trip, tmp_path, capsys):
    from sfdia.io.formats import read_table
    from sfdia.training import save_model

    d = tmp_path / "model"
    save_model(_etios_like_model(), d)
    log = tmp_path / "status.parquet"
    rc = main(["run", "--model", str(d), "--obd", "--interface", "virtual", "--channel",
               new_channel("car"), "--simulate-ecu", str(etios_trip), "--duration-s", "3",
               "--step-hz", "4", "--status-log", str(log), "--no-live", "--ecu-miss", "0.02"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "requests" in out and "response latency" in out and "ECUs: 0x7e8" in out
    tab = read_table(log)
    assert 12 <= len(tab) <= 14
    # the polled MAP is the trip's (idle6 starts at 101 kPa, engine off)
    s_map = tab.array(["INTAKE_MANIFOLD_PRESSURE_meas"])[:, 0]
    assert np.all(np.isfinite(s_map)) and 90 <= s_map[0] <= 102
    line = next(ln for ln in out.splitlines() if ln.startswith("requests"))
    n_req, n_ans, n_to = (int(line.split()[k]) for k in (1, 3, 5))
    assert n_req == n_ans + n_to and n_req > 30  # nothing lost unnoticed


def test_cli_obd_user_errors(tmp_path, capsys):
    from sfdia.training import save_model

    d = tmp_path / "model"
    save_model(_etios_like_model(), d)
    cases = [
        (["--obd", "--out-channel", "can1"], "no gateway on a car's diagnostic port"),
        (["--obd", "--interface", "virtual", "--channel", new_channel("none")], "one Python process"),
        (["--obd", "--step-hz", "0"], "--step-hz"),
        (["--simulate-ecu", "x.csv", "--ecu-reply-ms", "9-2"], "--ecu-reply-ms"),
        (["--interface", "virtual", "--channel", "x"], "add --obd"),
    ]
    for args, msg in cases:
        assert main(["run", "--model", str(d), "--no-live", *args]) == 2, args
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, (args, err)
