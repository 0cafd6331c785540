"""Shared pieces of the ``sfdia run`` tests: a small trained model, engine-on-the-bus runs.

The model is trained once per test session (a few seconds) on the built-in plant, as
``sfdia train`` / ``sfdia tune`` would: 30 min of the training cycle at 5 Hz, validation on another
seed.
"""

from __future__ import annotations

import threading
import uuid
from dataclasses import dataclass
from functools import lru_cache

import can
import numpy as np

from sfdia.j1939.codec import Reason, default_codec
from sfdia.j1939.dm1 import DM1
from sfdia.j1939.ids import PGN_DM1, pgn_of
from sfdia.j1939.transport import BamReassembler

T0 = 1_700_000_000.0
SA = 0x80
BARO = round(101.3 / 0.5) * 0.5  # ambient 101.3 kPa on AMB at 0.5 kPa resolution
BP_H = 77.0  # the seed's H = 50 % of the validation range of BP (≈ 155 kPa)


@lru_cache(maxsize=1)
def trained_model():
    from sfdia.plant import EngineSimulator
    from sfdia.signals import load_config
    from sfdia.training import SearchGrid, train, tune

    tr = EngineSimulator("training", rate_hz=5.0, seed=1, ambient_kpa=101.3,
                         duration_s=1800).run()
    va = EngineSimulator("training", rate_hz=5.0, seed=2, ambient_kpa=101.3,
                         duration_s=900).run()
    res = train(tr, va, load_config("hdde9"), grid=SearchGrid(E1=(0.05,), E2=(0.2,), lam=(0.6,)))
    res.model.thresholds = tune(res.model, va, method="ours").thresholds
    return res.model


def new_channel(tag: str = "run") -> str:
    return f"sfdia-{tag}-{uuid.uuid4().hex[:8]}"


def vbus(channel: str, preserve: bool = True) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=preserve)


def drain(bus, timeout: float = 0.05) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=timeout)) is not None:
        out.append(m)
    return out


def dm1s(msgs, sa: int = SA, pgn: int = PGN_DM1) -> list[tuple[float, DM1]]:
    """Every DM1 (single frame or BAM) from ``sa`` in ``msgs``: (bus time, DM1); with ``pgn``
    another message of its layout (DM2)."""
    r = BamReassembler()
    out = []
    for m in msgs:
        if m.arbitration_id & 0xFF != sa:
            continue
        if pgn_of(m.arbitration_id) == pgn:
            out.append((m.timestamp, DM1.from_bytes(bytes(m.data))))
        else:
            got = r.feed(m.arbitration_id, bytes(m.data), m.timestamp)
            if got is not None and got[1] == pgn:
                out.append((m.timestamp, DM1.from_bytes(got[2])))
    return out


def decoded(msgs, spn: int, sa: int) -> tuple[np.ndarray, np.ndarray]:
    """(bus time, value) of parameter ``spn`` in frames from ``sa`` (NaN when not OK)."""
    codec = default_codec()
    t, v = [], []
    for m in msgs:
        if m.arbitration_id & 0xFF != sa or not m.is_extended_id:
            continue
        for d in codec.decode(m.arbitration_id, bytes(m.data)):
            if d.spn == spn:
                t.append(m.timestamp)
                v.append(d.value if d.reason == Reason.OK else np.nan)
    return np.array(t), np.array(v)


@dataclass
class Monitored:
    summary: object
    engine: object  # EngineBusResult
    heard: list  # every frame a plain listener on the bus received
    runner: object


def run_monitor(duration_s: float = 90.0, faults=(), silence=(), bus_wrapper=None, speed=None,
                status_log=None, scheme=None, recv_wrapper=None, **opts) -> Monitored:
    """The plant on a virtual bus, ``sfdia run`` as a monitor, a listener; all in-process.
    ``bus_wrapper`` wraps the engine's bus, ``recv_wrapper`` the one sfdia receives from."""
    from sfdia.faults import parse_fault_spec
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.scheme import Scheme

    ch = new_channel("mon")
    sch = scheme or Scheme(trained_model())
    own_bus = vbus(ch) if recv_wrapper is not None else None
    runner = Runner(sch, RunOptions(channel=ch, duration_s=duration_s - 1.0,
                                    idle_advance_s=None, status_log=status_log, **opts),
                    bus=recv_wrapper(own_bus) if own_bus is not None else None)
    listener = vbus(ch)
    ebus = vbus(ch)
    try:
        sim = EngineSimulator("whtc", 20.0, seed=3, ambient_kpa=101.3, duration_s=duration_s)
        fl = [parse_fault_spec(f) if isinstance(f, str) else f for f in faults]
        eng = EngineBus(sim, bus_wrapper(ebus) if bus_wrapper else ebus, faults=fl,
                        silence=silence, speed=speed, t0=T0)
        runner.start()
        res = eng.run()
        summary = runner.run()
        heard = drain(listener)
    finally:
        listener.shutdown()
        ebus.shutdown()
        runner.finish()
        if own_bus is not None:
            own_bus.shutdown()
    return Monitored(summary, res, heard, runner)


def truth(res, name: str, t_bus: np.ndarray) -> np.ndarray:
    """The plant's true value of ``name`` at bus times ``t_bus`` (zero-order hold)."""
    tab = res.table
    tt = tab.t
    v = tab.array([f"{name}_true"])[:, 0]
    k = np.clip(np.searchsorted(tt, t_bus - T0 + 1e-9, side="right") - 1, 0, len(tt) - 1)
    return v[k]


def zoh(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The latest ``v_src`` at or before each ``t``."""
    k = np.clip(np.searchsorted(t_src, t + 1e-9, side="right") - 1, 0, len(t_src) - 1)
    return v_src[k]


def start_later(fn, *args, **kw) -> threading.Thread:
    th = threading.Thread(target=fn, args=args, kwargs=kw, daemon=True)
    th.start()
    return th
