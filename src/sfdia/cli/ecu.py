"""``sfdia ecu TRIP.csv``: a simulated engine ECU answering OBD-II service 01 from a logged trip.

On a CAN bus (``--interface`` / ``--channel``): ISO 15765-4, 11-bit identifiers, functional
requests on 0x7DF and physical ones on 0x7E0 + n, answers on 0x7E8 + n through ``can-isotp``,
after a delay (``--reply-ms``) and now and then not at all (``--miss``), like a car. With
``--interface udp_multicast`` it answers an ``sfdia run --obd`` in another process on the same
machine; SocketCAN's vcan works too. Ctrl-C / SIGTERM stop it. See ``docs/obd-live.md``.
"""

from __future__ import annotations

import signal
import threading
import time

import click

from sfdia.errors import ConfigError


@click.command("ecu")
@click.argument("trip", type=click.Path(dir_okay=False))
@click.option("--interface", default="socketcan", show_default=True,
              help="python-can interface (udp_multicast, socketcan, ...).")
@click.option("--channel", default="vcan0", show_default=True,
              help="Bus channel (udp_multicast: a multicast address, e.g. 239.74.163.2).")
@click.option("--bitrate", type=int, default=None, help="Bit rate for interfaces that set it.")
@click.option("--ecu", "n", type=click.IntRange(0, 7), default=0, show_default=True,
              help="ECU number n: requests on 0x7E0+n, answers on 0x7E8+n.")
@click.option("--reply-ms", default="2-8", show_default=True, metavar="LO-HI",
              help="Answer delay, uniform in LO-HI milliseconds.")
@click.option("--miss", type=float, default=0.005, show_default=True,
              help="Share of requests not answered.")
@click.option("--rows-per-s", type=float, default=None,
              help="Rows of the trip per second (default: the logger's rate, from its run-time "
                   "counter).")
@click.option("--duration-s", type=float, default=None,
              help="Stop after this many seconds (default: the trip's end, then Ctrl-C).")
@click.option("--seed", type=int, default=1, show_default=True, help="Seed of the misses.")
def command(trip: str, interface: str, channel: str, bitrate: int | None, n: int,
            reply_ms: str, miss: float, rows_per_s: float | None, duration_s: float | None,
            seed: int) -> None:
    """A simulated engine ECU answering OBD-II service 01 from a logged trip."""
    from sfdia.cli.common import console
    from sfdia.cli.run_obd import parse_ms_range
    from sfdia.obd.ecu import SimulatedEcu, TripSource
    from sfdia.realtime.bus import open_bus, virtual_alone_message, virtual_peers

    delay = parse_ms_range(reply_ms, "--reply-ms")
    if not 0 <= miss < 1:
        raise ConfigError(f"--miss: expected a share 0 <= x < 1, got {miss}")
    if rows_per_s is not None and not rows_per_s > 0:
        raise ConfigError(f"--rows-per-s: expected a positive number, got {rows_per_s}")
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"--duration-s: expected a positive number, got {duration_s}")
    source = TripSource.from_file(trip, rows_per_s)
    bus = open_bus(interface, channel, bitrate, drop_own_echoes=False)
    try:
        if virtual_peers(bus) == 0:
            raise ConfigError(virtual_alone_message(channel, "be heard from"))
        ecu = SimulatedEcu(bus, source, n=n, reply_delay_s=delay, miss_rate=miss,
                           seed=seed).start()
        stop = threading.Event()
        old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: stop.set())
        console.print(f"sfdia ecu: engine ECU {0x7E8 + n:#05x} on {interface}:{channel}, "
                      f"{len(source.supported)} PIDs from {trip} ({source.n} rows at "
                      f"{source.rows_per_s:g} rows/s); Ctrl-C to stop")
        t0 = time.monotonic()
        try:
            while not stop.wait(0.2):
                if duration_s is not None and time.monotonic() - t0 >= duration_s:
                    break
                if duration_s is None and source.finished:
                    console.print("end of the trip: the last row is answered until Ctrl-C")
                    stop.wait()
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            ecu.stop()
    finally:
        bus.shutdown()
    console.print(f"sfdia ecu: {ecu.requests} requests, {ecu.answered} answered, {ecu.missed} "
                  f"left unanswered on purpose, {ecu.refused} refused (no PID of ours)")
