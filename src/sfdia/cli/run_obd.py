"""``sfdia run --obd`` / ``--elm327``: the scheme on a car's OBD-II port (docs/obd-live.md).

The link: ISO 15765-4 on a python-can bus (``--interface`` / ``--channel``, 500 kbit/s on most
cars) through ``can-isotp``, or an ELM327 adapter (``--elm327 PORT``) through python-OBD.
``--simulate-ecu TRIP.csv`` starts a simulated engine ECU in this process on the same bus (on
``--interface virtual`` nothing else is needed). Monitor only: requests out, answers in.
"""

from __future__ import annotations

import signal
from pathlib import Path

from sfdia.cli.common import install_stop_signals
from sfdia.errors import ConfigError


def live_view(runner):
    """A rich renderable of an :class:`~sfdia.obd.live.ObdRunner` now: per sensor the polled
    value S, the validated V, its state and answers per second; then the first figures."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    from sfdia.j1939.codec import Reason
    from sfdia.obd.live import summary_lines

    snap = runner.snapshot
    t = Table(title=f"sfdia run --obd ({runner.link.name}), {runner.steps} samples")
    for c in ("sensor", "PID", "S", "V", "state", "answers/s"):
        t.add_column(c)
    poll_s = runner.poll_s
    if snap is not None:
        mon = list(runner.scheme.monitored)
        for i, n in enumerate(runner.names):
            state = "ok"
            if snap.reasons[i]:
                state = Reason(int(snap.reasons[i])).name.lower()
            if n in mon:
                j = mon.index(n)
                if snap.status.latched[j]:
                    state = "latched"
                elif snap.status.AE[j]:
                    state = "accommodated"
            rate = runner.answers[n] / poll_s if poll_s > 0 else 0.0
            t.add_row(n, f"{runner.pid_of[n].pid:#04x}", f"{snap.S[i]:.1f}", f"{snap.V[i]:.1f}",
                      Text(state, style="bold red" if state in ("accommodated", "latched")
                           else ""), f"{rate:.1f}")
    s = runner.summary()
    lines = [Text(x) for x in summary_lines(s)[:5]]
    return Group(t, *lines)


def parse_ms_range(text: str, opt: str = "--ecu-reply-ms") -> tuple[float, float]:
    """``"2-8"`` -> (0.002, 0.008) s; one number is a fixed delay."""
    try:
        parts = [float(x) for x in str(text).split("-")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not 0 <= parts[0] <= parts[1] < 1000:
        raise ConfigError(f"{opt}: expected LO-HI milliseconds (0 <= LO <= HI < 1000), got "
                          f"{text!r}")
    return parts[0] / 1e3, parts[1] / 1e3


def run_obd(*, model_dir: str, interface: str, channel: str, bitrate: int | None,
            rate_hz: float | None, duration_s: float | None, status_log: str | None,
            commission_s: float, no_live: bool, elm_port: str | None, elm_baud: int | None,
            sim_trip: str | None, ecu_reply_ms: str, ecu_miss: float,
            ecu_rows_per_s: float | None, step_hz: float | None) -> None:
    """``sfdia run --obd``: the scheme on a car's OBD-II port (CAN or an ELM327), optionally
    against a simulated ECU replaying a trip.

    Long on purpose: the ``--obd`` options of ``sfdia run``, one keyword each, passed on by
    name from the click command."""
    from sfdia.cli.common import console, quiet
    from sfdia.obd.live import ObdOptions, ObdRunner, summary_lines
    from sfdia.obd.pids import pids_for_config
    from sfdia.realtime.bus import open_bus, virtual_alone_message, virtual_peers
    from sfdia.scheme import Scheme
    from sfdia.training import load_model

    if elm_port is not None and sim_trip is not None:
        raise ConfigError("--simulate-ecu answers on a CAN bus; it cannot stand behind an "
                          "ELM327 adapter (use --interface virtual for a bench without one)")
    if not 0 <= ecu_miss < 1:
        raise ConfigError(f"--ecu-miss: expected a share 0 <= x < 1, got {ecu_miss}")
    if ecu_rows_per_s is not None and not ecu_rows_per_s > 0:
        raise ConfigError(f"--ecu-rows-per-s: expected a positive number, got {ecu_rows_per_s}")
    delay = parse_ms_range(ecu_reply_ms)
    opts = ObdOptions(step_hz=step_hz, duration_s=duration_s,
                      status_log=Path(status_log) if status_log else None)
    opts.check()
    model = load_model(model_dir)
    pids_for_config(model.config)  # every sensor a PID, or one clear error
    settings = model.settings.with_(commission_s=commission_s) if commission_s else None
    scheme = Scheme(model, settings, rate_hz=rate_hz)

    bus = ecu = ecu_bus = None
    source = None
    if sim_trip is not None:
        from sfdia.obd.ecu import TripSource

        source = TripSource.from_file(sim_trip, ecu_rows_per_s)
    try:
        if elm_port is not None:
            from sfdia.obd.link import ElmObdLink

            link = ElmObdLink(None if elm_port == "auto" else elm_port, elm_baud)
        else:
            from sfdia.obd.link import CanObdLink

            # can-isotp needs python-can's own bus (udp_multicast echoes are harmless here: a
            # node's requests and answers use different identifiers)
            bus = open_bus(interface, channel, bitrate, drop_own_echoes=False)
            if source is not None:
                from sfdia.obd.ecu import SimulatedEcu

                ecu_bus = open_bus(interface, channel, bitrate, drop_own_echoes=False)
                ecu = SimulatedEcu(ecu_bus, source, reply_delay_s=delay, miss_rate=ecu_miss,
                                   seed=1).start()
            elif virtual_peers(bus) == 0:
                raise ConfigError(virtual_alone_message(channel))
            link = CanObdLink(bus)
        runner = ObdRunner(scheme, link, opts, own_link=True)
        stop_old = install_stop_signals(runner)
        try:
            runner.start()
            what = link.name + (f" on {interface}:{channel}" if elm_port is None else "")
            if ecu is not None:
                what += f", simulated ECU answering from {sim_trip}"
            console.print(f"sfdia run --obd: {what}; {len(runner.groups)} request(s) per cycle, "
                          f"scheme at {runner.step_hz:g} samples/s; Ctrl-C to stop")
            _watch(runner, live=not no_live and not quiet() and console.is_terminal)
        finally:
            summary = runner.finish()
            for sig, h in stop_old.items():
                signal.signal(sig, h)
    finally:
        if ecu is not None:
            ecu.stop()
        for b in (bus, ecu_bus):
            if b is not None:
                b.shutdown()
    console.print(f"sfdia run --obd: {summary.steps} samples in {summary.wall_s:.1f} s")
    for line in summary_lines(summary):
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    if commission_s:
        from sfdia.cli.common import commissioning_lines

        for line in commissioning_lines(scheme.commissioning()):
            console.print(line, markup=False, highlight=False, soft_wrap=True)
    if runner.fatal:
        raise ConfigError(runner.fatal)


def _watch(runner, *, live: bool) -> None:
    """Wait for the run to end (Ctrl-C, its duration, a fatal error), showing the live view on a
    terminal."""
    from sfdia.cli.common import console

    if live:
        from rich.live import Live

        with Live(live_view(runner), console=console, refresh_per_second=4) as view:
            while runner.alive() and not runner.stop_event.is_set():
                runner.wait(0.25)
                view.update(live_view(runner))
    else:
        while runner.alive() and not runner.stop_event.is_set():
            runner.wait(0.25)
