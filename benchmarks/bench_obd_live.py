"""Benchmark of live OBD-II (``sfdia run --obd``) on the simulated ECU (issue 14's targets).

The simulated engine ECU (:class:`sfdia.obd.ecu.SimulatedEcu`) answers service 01 from a logged
Etios trip on a python-can virtual bus in this process (``--interface udp_multicast``: the ECU in
a second process, ``sfdia ecu``), with a car's reply delay (uniform 2–8 ms) and misses (0.5 %).
An Etios model (trained here on two trips, as tests/realdata does; a few seconds) is fed by
:class:`sfdia.obd.live.ObdRunner` at one sample per logged row period (2.03 samples/s). Printed:

* per PID its answers per second against the log's rate (each row of the log is one sample of
  every PID: 2.03 rows/s of engine time; each PID's value changes only about every 4 rows);
* requests, answers, timeouts (each one an answer the ECU left out: nothing lost unnoticed);
* latencies p50 / p99 / max: response (request sent → value in the scheme's input), sample
  (sample instant → validated output), end to end (a sample's slowest answer + its step; target
  p99 ≤ 50 ms), and the age of the values at each sample.

Run: ``python benchmarks/bench_obd_live.py [--seconds 60] [--interface udp_multicast]``; needs
``../shared/data/obd_toyota_etios`` (or ``$SFDIA_SHARED_DATA``) and ``pip install ".[obd]"``.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path


def data_dir() -> Path:
    env = os.environ.get("SFDIA_SHARED_DATA")
    d = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    d = d / "obd_toyota_etios"
    if not (d / "drive7.csv").is_file():
        sys.exit(f"the Etios trips are not in {d} (set SFDIA_SHARED_DATA)")
    return d


def etios_model(d: Path, out: Path) -> None:
    from sfdia.cli import main

    args = ["train", str(d / "drive7.csv"), str(d / "ufpe3.csv"), "--val", str(d / "drive5.csv"),
            "--config", "obd_toyota_etios", "--out", str(out), "--rate-hz", "1",
            "--feature", "THROTTLE@lp2s", "--feature", "ENGINE_RPM@lp4s",
            "--feature", "COOLANT_TEMPERATURE@lp30s", "--feature", "INTAKE_AIR_TEMP@lp30s",
            "--E1", "0.3,10", "--E2", "0.5", "--lambda", "0.8", "--no-feature-search",
            "--own-history", "residual", "--hygiene", "--no-tune", "--jobs", "2",
            "--set", "persist_s=8", "--set", "domain_margin=0.05"]
    assert main(args) == 0
    assert main(["tune", "--model", str(out), "--val", str(d / "drive5.csv"), "--method",
                 "robust", "--target-hours", "10"]) == 0


def fmt(d: dict) -> str:
    return f"p50 {d['p50_ms']:.2f}  p99 {d['p99_ms']:.2f}  max {d['max_ms']:.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--trip", default="long4")
    ap.add_argument("--interface", default="virtual", choices=["virtual", "udp_multicast"])
    ap.add_argument("--miss", type=float, default=0.005)
    a = ap.parse_args()

    import can

    from sfdia.obd.ecu import SimulatedEcu, TripSource
    from sfdia.obd.link import CanObdLink
    from sfdia.obd.live import ObdOptions, ObdRunner
    from sfdia.realtime.bus import open_bus
    from sfdia.scheme import Scheme
    from sfdia.training import load_model

    d = data_dir()
    trip = d / f"{a.trip}.csv"
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = Path(tmp) / "model"
        etios_model(d, model_dir)
        src = TripSource.from_file(trip)
        logged = src.rows_per_s
        if a.interface == "virtual":
            ch = f"bench-obd-{uuid.uuid4().hex[:6]}"
            ebus = can.Bus(interface="virtual", channel=ch)
            tbus = can.Bus(interface="virtual", channel=ch)
            ecu = SimulatedEcu(ebus, src, miss_rate=a.miss, seed=1).start()
            proc = None
        else:
            ch = f"239.74.{uuid.uuid4().int % 200 + 20}.9"
            proc = subprocess.Popen([sys.executable, "-m", "sfdia", "ecu", str(trip),
                                     "--interface", "udp_multicast", "--channel", ch,
                                     "--miss", str(a.miss), "--duration-s",
                                     str(a.seconds + 30)], stdout=subprocess.PIPE, text=True)
            for line in proc.stdout:  # its start line: listening
                if "Ctrl-C" in line:
                    break
            ebus = ecu = None
            tbus = open_bus("udp_multicast", ch, drop_own_echoes=False)
        link = CanObdLink(tbus)
        runner = ObdRunner(Scheme(load_model(model_dir)), link,
                           ObdOptions(step_hz=logged, duration_s=a.seconds), own_link=True)
        s = runner.run()
        if ecu is not None:
            ecu.stop()
            ebus.shutdown()
        if proc is not None:
            proc.terminate()
            proc.wait(10)
        tbus.shutdown()

    print(f"sfdia live OBD-II on the simulated ECU ({a.interface}), trip {a.trip}, "
          f"{s.wall_s:.1f} s; {platform.machine()} {os.cpu_count()} cores, "
          f"{time.strftime('%Y-%m-%d')}")
    print(f"requests {s.requests}  answered {s.answered}  timeouts {s.timeouts}  negative "
          f"{s.negative}  malformed {s.malformed}  late {s.late}"
          + (f"  (the ECU left out {ecu.missed})" if ecu is not None else ""))
    print(f"response latency  {fmt(s.response_latency)}")
    print(f"sample latency    {fmt(s.sample_latency)}")
    print(f"end to end        {fmt(s.end_to_end)}  (target p99 <= 50 ms: "
          f"{'met' if s.end_to_end['p99_ms'] <= 50 else 'NOT met'})")
    print(f"value age         {fmt(s.value_age)}")
    print(f"samples {s.steps} (skipped {s.skipped}) at {runner.step_hz:.2f}/s")
    low = [n for n, p in s.pids.items() if p["rate_hz"] < logged]
    print(f"per PID answers/s (logged rate {logged:.2f} rows/s): min "
          f"{min(p['rate_hz'] for p in s.pids.values()):.1f}, max "
          f"{max(p['rate_hz'] for p in s.pids.values()):.1f}; "
          + ("every PID at or above the logged rate" if not low else
             f"BELOW the logged rate: {', '.join(low)}"))
    for n, p in s.pids.items():
        print(f"  {p['pid']} {n:<36} {p['rate_hz']:6.1f}/s  missed {p['missed']}")
    for p in s.problems:
        print(f"problem: {p}")


if __name__ == "__main__":
    main()
