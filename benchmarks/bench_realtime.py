"""Benchmarks of ``sfdia run`` on python-can's virtual bus (issue 5's performance targets).

1. *Monitor, loaded bus*: 2 000 frames/s (a fully loaded 250 kbit/s J1939 bus), paced by the wall
   clock, into ``sfdia run`` in monitor mode with the scheme at 200 Hz: every frame must be
   received (no drops), every sample run (no skipped samples), sample latency p50/p99/max.
2. *Gateway latency*: the same load through the inline gateway; an EMS-side thread measures each
   frame's latency from just before the sensor-side send to its reception on the EMS side (both
   queues, the forwarder and the thread switches included), for all frames and for the IC1 frames
   whose BP is rewritten (BP out of range on the sensor side, so it is accommodated and rewritten
   in every frame). Target p99 ≤ 5 ms.
3. *Throughput*: the validation core alone, frames as fast as they come (no bus), at 200 Hz.

Run: ``python benchmarks/bench_realtime.py [--seconds 10]``. Trains a small model first (a few s).
"""

from __future__ import annotations

import argparse
import threading
import time
import uuid

import can
import numpy as np

from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import (
    PGN_AMB,
    PGN_EEC1,
    PGN_EFL_P1,
    PGN_ET1,
    PGN_IC1,
    PGN_TC,
    pack_id,
    pgn_of,
)

RATE_HZ = 200.0
LOAD_FPS = 2000


def model():
    from sfdia.plant import EngineSimulator
    from sfdia.signals import load_config
    from sfdia.training import SearchGrid, train, tune

    tr = EngineSimulator("training", rate_hz=5.0, seed=1, ambient_kpa=101.3, duration_s=1800).run()
    va = EngineSimulator("training", rate_hz=5.0, seed=2, ambient_kpa=101.3, duration_s=900).run()
    res = train(tr, va, load_config("hdde9"), grid=SearchGrid(E1=(0.05,), E2=(0.2,), lam=(0.6,)))
    res.model.thresholds = tune(res.model, va, method="ours").thresholds
    return res.model


def engine_frames(bad_bp: bool):
    """One template frame per engine group (10 ms EEC1 and IC1, others at their rates)."""
    c = default_codec()
    bp = 480.0 if bad_bp else 60.0  # gauge: 480 + baro is above BP's 500 kPa range
    return {
        PGN_EEC1: (0.01, c.encode(PGN_EEC1, {190: 1400.0}, sa=0)),
        PGN_IC1: (0.01, c.encode(PGN_IC1, {102: bp, 105: 45.0}, sa=0)),
        PGN_ET1: (1.0, c.encode(PGN_ET1, {110: 85.0, 175: 95.0}, sa=0)),
        PGN_EFL_P1: (0.5, c.encode(PGN_EFL_P1, {94: 420.0, 100: 300.0}, sa=0)),
        PGN_AMB: (1.0, c.encode(PGN_AMB, {108: 101.0, 171: 25.0, 172: 30.0}, sa=0)),
        PGN_TC: (1.0, c.encode(PGN_TC, {103: 60000.0}, sa=0)),
    }


class Load:
    """Wall-clock paced traffic: the engine groups plus proprietary filler up to ``fps``.

    Frames other than AMB carry a 24-bit sequence number in bytes 6–8 (outside every parameter
    sfdia uses), so a receiver can match each frame to its send time."""

    def __init__(self, bus, seconds: float, fps: int = LOAD_FPS, bad_bp: bool = False) -> None:
        self.bus, self.seconds, self.fps = bus, seconds, fps
        self.groups = engine_frames(bad_bp)
        n = int(seconds * fps * 1.1) + 1000
        self.sent_at = np.full(n, np.nan)
        self.sent = 0
        self.failed = 0

    def run(self) -> None:
        groups = [(per, cid, bytearray(d)) for per, (cid, d) in self.groups.values()]
        nxt = [0.0] * len(groups)
        filler_ids = [pack_id(6, 0xFF00 + k, 0x10 + (k % 16)) for k in range(64)]
        per_tick = self.fps // 200  # frames per 5 ms tick
        w0 = time.perf_counter()
        t_rel = 0.0
        seq = 0
        k = 0
        while t_rel < self.seconds:
            batch = []
            for g, (per, cid, data) in enumerate(groups):
                if nxt[g] <= t_rel + 1e-9:
                    nxt[g] += per
                    batch.append((cid, data))
            while len(batch) < per_tick:
                batch.append((filler_ids[k % 64], bytearray(8)))
                k += 1
            gap = 0.005 / len(batch)  # frames one after the other, as on a real bus
            for j, (cid, data) in enumerate(batch):
                wait = w0 + t_rel + j * gap - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                tracked = pgn_of(cid) != PGN_AMB
                if tracked:
                    data = bytearray(data)
                    data[5:8] = (seq & 0xFFFFFF).to_bytes(3, "little")
                now = time.perf_counter()
                msg = can.Message(timestamp=time.time(), arbitration_id=cid, is_extended_id=True,
                                  data=bytes(data))
                try:
                    self.bus.send(msg)
                    self.sent += 1
                    if tracked:
                        self.sent_at[seq] = now
                        seq += 1
                except can.CanError:
                    self.failed += 1
            t_rel += 0.005
        self.tracked = seq


def bench_monitor(mdl, seconds: float) -> dict:
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.scheme import Scheme

    ch = f"bench-{uuid.uuid4().hex[:6]}"
    runner = Runner(Scheme(mdl, rate_hz=RATE_HZ),
                    RunOptions(channel=ch, duration_s=None, idle_advance_s=None))
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    load = Load(tx, seconds)
    runner.start()
    w = time.perf_counter()
    load.run()
    elapsed = time.perf_counter() - w
    t_end = time.perf_counter() + 5.0
    while runner.frames_in < load.sent and time.perf_counter() < t_end:
        time.sleep(0.01)
    s = runner.finish()
    tx.shutdown()
    return {"sent": load.sent, "fps": load.sent / elapsed, "summary": s}


def bench_gateway(mdl, seconds: float) -> dict:
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.scheme import Scheme

    ch = f"bench-{uuid.uuid4().hex[:6]}"
    runner = Runner(Scheme(mdl, rate_hz=RATE_HZ),
                    RunOptions(channel=ch + "in", out_channel=ch + "out", idle_advance_s=None))
    tx = can.Bus(interface="virtual", channel=ch + "in", preserve_timestamps=True)
    ems = can.Bus(interface="virtual", channel=ch + "out")
    load = Load(tx, seconds, bad_bp=True)
    lat, lat_ic1 = [], []
    rewritten = [0]
    stop = threading.Event()
    bp_raw = engine_frames(True)[PGN_IC1][1][1][1]

    def receive():
        while not stop.is_set():
            m = ems.recv(timeout=0.05)
            if m is None:
                continue
            now = time.perf_counter()
            if pgn_of(m.arbitration_id) == PGN_AMB or (m.arbitration_id & 0xFF) == 0x80:
                continue  # AMB carries no sequence number; sfdia's own DM1
            seq = int.from_bytes(bytes(m.data[5:8]), "little")
            t0 = load.sent_at[seq]
            if np.isfinite(t0):
                lat.append(now - t0)
                if pgn_of(m.arbitration_id) == PGN_IC1:
                    lat_ic1.append(now - t0)
                    if m.data[1] != bp_raw:
                        rewritten[0] += 1

    rx = threading.Thread(target=receive, daemon=True)
    runner.start()
    rx.start()
    load.run()
    time.sleep(0.5)
    stop.set()
    rx.join()
    s = runner.finish()
    tx.shutdown()
    ems.shutdown()
    a, b = np.array(lat), np.array(lat_ic1)
    return {"sent": load.sent, "tracked": load.tracked, "received": a.size, "p50": np.percentile(a, 50) * 1e3,
            "p99": np.percentile(a, 99) * 1e3, "max": a.max() * 1e3,
            "ic1_p50": np.percentile(b, 50) * 1e3, "ic1_p99": np.percentile(b, 99) * 1e3,
            "ic1_max": b.max() * 1e3, "ic1": b.size, "rewritten": rewritten[0], "summary": s}


def bench_core(mdl, n_frames: int = 200_000) -> dict:
    from sfdia.realtime.monitor import CoreOptions, ValidationCore
    from sfdia.scheme import Scheme

    core = ValidationCore(Scheme(mdl, rate_hz=RATE_HZ), options=CoreOptions(record=False))
    groups = engine_frames(False)
    frames = []
    t = 0.0
    nxt = dict.fromkeys(groups, 0.0)
    filler = pack_id(6, 0xFF10, 0x21)
    while len(frames) < n_frames:
        for p, (per, (cid, d)) in groups.items():
            if nxt[p] <= t:
                nxt[p] += per
                frames.append((t, cid, d))
        for _ in range(18):
            frames.append((t, filler, bytes(8)))
        t += 0.01
    w = time.perf_counter()
    for tt, cid, d in frames:
        core.feed(tt, cid, d)
    el = time.perf_counter() - w
    return {"frames": len(frames), "fps": len(frames) / el, "steps": core.steps,
            "bus_s": t, "x_real_time": t / el, "step_p99_ms": core.compute.quantile(0.99) * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each loaded run")
    args = ap.parse_args()
    print("training a small model ...", flush=True)
    mdl = model()
    print(f"\n1. monitor, {LOAD_FPS} frames/s offered, scheme at {RATE_HZ:g} Hz, "
          f"{args.seconds:g} s")
    r = bench_monitor(mdl, args.seconds)
    s = r["summary"]
    lost = r["sent"] - s.counters["frames_in"]
    print(f"   offered {r['fps']:.0f} frames/s (target >= 2000); received "
          f"{s.counters['frames_in']}/{r['sent']} (dropped {lost}, target 0); samples "
          f"{s.steps}, skipped {s.skipped} (target 0)")
    sl = s.sample_latency
    print(f"   sample latency p50 {sl['p50_ms']:.3f} p99 {sl['p99_ms']:.3f} max "
          f"{sl['max_ms']:.3f} ms, overruns {sl['overruns']} (deadline {sl['deadline_ms']:g} ms);"
          f" scheme step p99 {s.compute['p99_ms']:.3f} ms")
    print(f"\n2. gateway, {LOAD_FPS} frames/s, scheme at {RATE_HZ:g} Hz, BP accommodated")
    g = bench_gateway(mdl, args.seconds)
    print(f"   frames {g['received']}/{g['tracked']} tracked at the EMS side; "
          f"latency p50 {g['p50']:.3f} p99 {g['p99']:.3f} max {g['max']:.3f} ms "
          "(target p99 <= 5 ms)")
    print(f"   IC1 frames with BP rewritten: {g['rewritten']}/{g['ic1']}; latency p50 "
          f"{g['ic1_p50']:.3f} p99 {g['ic1_p99']:.3f} max {g['ic1_max']:.3f} ms "
          "(target p99 <= 5 ms)")
    gs = g["summary"]
    fl = gs.forward_latency
    print(f"   forwarder (recv -> sent) p50 {fl['p50_ms']:.3f} p99 {fl['p99_ms']:.3f} ms; samples "
          f"{gs.steps}, skipped {gs.skipped}, fail-open passthrough "
          f"{gs.counters['passthrough_failopen']}")
    print("\n3. validation core alone (no bus), scheme at 200 Hz")
    c = bench_core(mdl)
    print(f"   {c['frames']} frames in {c['frames'] / c['fps']:.2f} s: {c['fps']:.0f} frames/s, "
          f"{c['x_real_time']:.1f}x real time at 2000 frames/s; step p99 {c['step_p99_ms']:.3f} ms")


if __name__ == "__main__":
    main()
