"""Decode benchmark of the J1939 layer.

Synthesises one hour of a loaded 250 kbit/s J1939 bus (2 000 frames/s, about 7.2 million frames: the
engine's parameter groups at their standard rates plus other traffic) as a candump log file, then
times reading + decoding it to a table (target of issue 5: <= 60 s), and the per-frame decoder
of the live path (target: well above 2 000 frames/s).

    python benchmarks/bench_j1939.py [--seconds 3600] [--rate 2000] [--keep PATH]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sfdia.io.canlog import read_can_log
from sfdia.j1939.codec import default_codec
from sfdia.j1939.ids import PGN_AMB, PGN_EEC1, PGN_EFL_P1, PGN_ET1, PGN_IC1, PGN_TC, pack_id
from sfdia.j1939.logtable import can_log_to_table

HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
TARGET_LOG_S = 60.0
TARGET_STREAM_FPS = 2000.0


def synth_candump(path: Path, seconds: float, rate: float, seed: int = 0) -> int:
    """Write a candump log (``(t) can0 ID#DATA``) of ``seconds`` at ``rate`` frames/s; returns n."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    # one second of identifiers: the engine's groups at their rates, the rest other broadcast PGNs
    per_s = int(rate)
    ours = ([pack_id(3, PGN_EEC1, 0)] * 100 + [pack_id(6, PGN_IC1, 0)] * 2
            + [pack_id(6, PGN_EFL_P1, 0)] * 2
            + [pack_id(6, g, 0) for g in (PGN_ET1, PGN_AMB, PGN_TC)])
    others = [pack_id(6, 0xFE00 | ps, sa) for ps in range(0x80, 0xC0) for sa in (0, 3, 0x0B, 0x31)]
    slot = np.array(ours + list(rng.choice(others, per_s - len(ours))), dtype=np.uint32)
    rng.shuffle(slot)
    ids = np.tile(slot, n // per_s + 1)[:n]
    t_us = (1_700_000_000 * 1_000_000 + np.arange(n, dtype=np.int64) * int(1e6 / rate)
            + rng.integers(0, 200, n))
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    # (1700000000.123456) can0 18FEEE00#0011223344556677\n  -> 51 bytes a line
    line = np.empty((n, 51), dtype=np.uint8)
    line[:, 0] = ord("(")
    sec, us = np.divmod(t_us, 1_000_000)
    for k in range(10):
        line[:, 10 - k] = 48 + (sec // 10**k) % 10
    line[:, 11] = ord(".")
    for k in range(6):
        line[:, 17 - k] = 48 + (us // 10**k) % 10
    line[:, 18:25] = np.frombuffer(b") can0 ", dtype=np.uint8)
    for k in range(8):
        line[:, 25 + k] = HEX[(ids >> np.uint32(28 - 4 * k)) & np.uint32(0xF)]
    line[:, 33] = ord("#")
    line[:, 34:50:2] = HEX[data >> 4]
    line[:, 35:51:2] = HEX[data & 0xF]
    line[:, 50] = ord("\n")
    path.write_bytes(line.tobytes())
    return n


def gateway_path(frames, n: int = 200_000) -> None:
    """Per-frame cost of the gateway's own work (hold sampler + in-place rewrite of every frame),
    without the bus and the scheme: the share sfdia adds to frame-in -> frame-out latency."""
    from sfdia.j1939.channels import SensorMap
    from sfdia.realtime.encoder import ValidatedEncoder
    from sfdia.realtime.sampler import HoldSampler
    from sfdia.realtime.stats import LatencyStats
    from sfdia.signals import load_config

    cfg = load_config("hdde9")
    smap = SensorMap.from_config(cfg)
    sampler, enc = HoldSampler(smap), ValidatedEncoder(smap)
    values = np.full(len(cfg), 150.0)
    ids = frames.can_id[:n].tolist()
    rows = [bytes(r) for r in frames.data[:n]]
    ts = frames.t[:n].tolist()
    lat = np.empty(len(ids))
    clock = time.perf_counter
    t_all = clock()
    for i, (cid, d, tb) in enumerate(zip(ids, rows, ts, strict=True)):
        t = clock()
        sampler.feed(tb, cid, d)
        enc.rewrite(cid, d, values, 101.3)
        lat[i] = clock() - t
    t_all = clock() - t_all
    st = LatencyStats(deadline_s=5e-3)
    st.add_many(lat)
    s = st.summary()
    print(f"gateway per-frame work:       {len(ids) / t_all:,.0f} frames/s; latency p50 "
          f"{s['p50_ms'] * 1e3:.1f} us, p99 {s['p99_ms'] * 1e3:.1f} us, max {s['max_ms']:.3f} ms "
          f"(target: p99 <= 5 ms end to end incl. bus and scheme)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--keep", type=Path, default=None, help="write the log here and keep it")
    args = ap.parse_args()

    tmpdir = None
    if args.keep is None:
        tmpdir = tempfile.mkdtemp(prefix="sfdia-bench-")
        path = Path(tmpdir) / "bus.log"
    else:
        path = args.keep
    t = time.perf_counter()
    n = synth_candump(path, args.seconds, args.rate)
    print(f"synthesised {n:,} frames ({path.stat().st_size / 1e6:.0f} MB) "
          f"in {time.perf_counter() - t:.1f} s")
    try:
        codec = default_codec()
        t = time.perf_counter()
        frames = read_can_log(path)
        t_read = time.perf_counter() - t
        t = time.perf_counter()
        codec.decode_arrays(frames.can_id, frames.data, frames.dlc, frames.extended)
        t_dec = time.perf_counter() - t
        t = time.perf_counter()
        table = can_log_to_table(frames, "hdde9", rate_hz=10.0)
        t_tab = time.perf_counter() - t
        total = t_read + t_tab
        n = len(frames)
        print(f"read candump log:             {t_read:6.2f} s  ({n / t_read:,.0f} frames/s)")
        print(f"decode all SPNs (vectorised): {t_dec:6.2f} s  ({n / t_dec:,.0f} frames/s)")
        print(f"decode + resample to table:   {t_tab:6.2f} s  ({len(table):,} rows at 10 Hz)")
        verdict = ("n/a (shorter log)" if args.seconds < 3600
                   else "met" if total <= TARGET_LOG_S else "MISSED")
        print(f"read + decode to table:       {total:6.2f} s  ({len(frames) / total:,.0f} frames/s)"
              f"   target <= {TARGET_LOG_S:.0f} s for 1 h: {verdict}")

        # the live path: one frame at a time, frames of the engine's groups only (the others are
        # a dictionary miss)
        from sfdia.j1939.ids import pgns_of

        sel = np.flatnonzero(np.isin(pgns_of(frames.can_id), list(codec.by_pgn)))[:200_000]
        m = int(sel.size)
        ids = frames.can_id[sel].tolist()
        rows = [bytes(r) for r in frames.data[sel]]
        t = time.perf_counter()
        for cid, d in zip(ids, rows, strict=True):
            codec.decode(cid, d)
        t_one = time.perf_counter() - t
        print(f"per-frame decode (live path): {m / t_one:,.0f} frames/s"
              f"   target >= {TARGET_STREAM_FPS:,.0f} frames/s: "
              f"{'met' if m / t_one >= TARGET_STREAM_FPS else 'MISSED'}")
        gateway_path(frames)
    finally:
        if tmpdir is not None:
            os.unlink(path)
            os.rmdir(tmpdir)


if __name__ == "__main__":
    main()
