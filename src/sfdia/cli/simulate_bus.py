"""``sfdia simulate --interface IF --channel CH``: the built-in engine publishing on a CAN bus.

Instead of writing a data file, the plant is stepped in real time (``--speed`` times faster, or as
fast as possible with ``--speed 0``) and broadcasts its sensors as J1939 frames from the engine
ECU's source address 0 at their standard rates (:class:`sfdia.plant.engine_bus.EngineBus`).
``--fault`` injects failures between the sensors and the bus, ``--silence MSG@START[-END]`` stops a
whole message. ``--feedback-sa ADDR`` closes the loop: the EMS reads the validated values that
source address publishes (``sfdia run`` in monitor mode, default 0x80), or, with
``--feedback-channel``, the engine's own frames as an inline gateway rewrote them on that channel.
Ctrl-C / SIGTERM stop the engine cleanly; ``--out`` (optional here) then holds what was simulated.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from sfdia.errors import ConfigError


def bus_options(f: Callable) -> Callable:
    """The bus options of ``sfdia simulate`` (added to its command)."""
    opts = [
        click.option("--interface", "bus_interface", default=None,
                     help="Publish on a CAN bus instead of writing a file: python-can interface "
                          "(socketcan, virtual, ...)."),
        click.option("--channel", "bus_channel", default=None,
                     help="Bus channel to publish on (with --interface), e.g. vcan0."),
        click.option("--speed", "bus_speed", type=float, default=1.0, show_default=True,
                     help="With --interface: times real time (0: as fast as possible)."),
        click.option("--silence", "bus_silence", multiple=True,
                     help="With --interface: stop a message, MSG@START[-END] seconds, e.g. "
                          "IC1@60. Repeatable."),
        click.option("--feedback-sa", "bus_feedback_sa", default=None,
                     help="With --interface: closed loop, the EMS reads the validated values "
                          "from this source address (e.g. 0x80 for `sfdia run`)."),
        click.option("--feedback-channel", "bus_feedback_channel", default=None,
                     help="Channel the validated values arrive on (default: --channel; a "
                          "gateway's EMS side with --feedback-sa 0)."),
        click.option("--bitrate", "bus_bitrate", type=int, default=None,
                     help="With --interface: bit rate for interfaces that set it."),
        click.option("--no-address-claim", "bus_no_claim", is_flag=True,
                     help="With --interface: do not claim the engine's address 0 (J1939-81)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _address(text: str) -> int:
    try:
        v = int(str(text), 0)
    except ValueError:
        raise ConfigError(f"--feedback-sa: expected an address 0..253, got {text!r}") from None
    if not 0 <= v <= 253:
        raise ConfigError(f"--feedback-sa: expected 0..253, got {v}")
    return v


def _check_virtual(bus, channel: str, wait_s: float = 1.0) -> None:
    """A virtual bus that no other bus of this process listens to (within ``wait_s``): nothing
    would ever hear the engine (python-can's virtual bus stays inside one process)."""
    import time

    from sfdia.realtime.bus import virtual_alone_message, virtual_peers

    end = time.monotonic() + wait_s
    while (n := virtual_peers(bus)) == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if n == 0:
        raise ConfigError(virtual_alone_message(channel, "be heard from"))


def wants_bus(kw: dict[str, Any]) -> bool:
    return bool(kw.get("bus_interface") or kw.get("bus_channel"))


def run_on_bus(sim, faults: list, kw: dict[str, Any], out: Path | None = None) -> None:
    """Publish ``sim`` on the bus described by the ``bus_*`` options in ``kw``."""
    from sfdia.cli.common import console
    from sfdia.plant.engine_bus import ENGINE_NAME, EngineBus, parse_silence
    from sfdia.realtime.bus import open_bus

    interface, channel = kw.get("bus_interface"), kw.get("bus_channel")
    if not interface or not channel:
        raise ConfigError("--interface and --channel go together (e.g. --interface virtual "
                          "--channel vcan0)")
    speed = kw.get("bus_speed", 1.0)
    if speed is None or not speed >= 0:
        raise ConfigError(f"--speed: expected a factor >= 0 (0: as fast as possible), got {speed}")
    silence = [parse_silence(s) for s in kw.get("bus_silence") or ()]
    fb_sa = kw.get("bus_feedback_sa")
    fb_sa = _address(fb_sa) if fb_sa is not None else None
    fb_ch = kw.get("bus_feedback_channel")
    if fb_ch is not None and fb_sa is None:
        raise ConfigError("--feedback-channel needs --feedback-sa (0 on a gateway's EMS side)")
    extra = {"preserve_timestamps": True} if interface == "virtual" else {}
    bus = open_bus(interface, channel, kw.get("bus_bitrate"), **extra)
    fb_bus = None
    try:
        _check_virtual(bus, channel)
        if fb_sa is not None:
            fb_bus = open_bus(interface, fb_ch or channel, kw.get("bus_bitrate"))
        eng = EngineBus(sim, bus, faults=faults, speed=speed or None, silence=silence,
                        feedback_bus=fb_bus, feedback_sa=fb_sa,
                        claim_name=None if kw.get("bus_no_claim") else ENGINE_NAME)
        stop = threading.Event()
        old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: stop.set())
        console.print(f"sfdia simulate: engine (source address 0) on {interface}:{channel}, "
                      f"{sim.n_samples / sim.rate_hz:.0f} s of cycle {sim.cycle.name} at "
                      + (f"{speed:g}x real time" if speed else "full speed")
                      + (f", {len(faults)} fault(s)" if faults else "")
                      + (f", closed loop on source address {fb_sa:#04x}" if fb_sa is not None
                         else "") + "; Ctrl-C to stop")
        try:
            res = eng.run(stop_event=stop)
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
    finally:
        bus.shutdown()
        if fb_bus is not None:
            fb_bus.shutdown()
    console.print(f"published {res.frames} frames over {res.samples / sim.rate_hz:.1f} s of engine "
                  f"time in {res.wall_s:.1f} s" + (f", {res.failed_sends} could not be sent"
                                                     if res.failed_sends else ""))
    if eng.claimer is not None and eng.claimer.lost:
        console.print(f"address 0 lost to a node with a lower NAME: Cannot Claim sent, "
                      f"{eng.suppressed} frame(s) not published")
    if out is not None and res.samples:
        from sfdia.io.formats import write_table

        write_table(res.table, out)
        console.print(f"{out}: {res.samples} samples")
