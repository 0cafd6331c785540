"""``sfdia run``: the scheme live on a CAN bus, as a J1939 monitor or an inline gateway.

Monitor (one bus): reads the engine's parameters, runs the scheme at its rate on the bus clock and
publishes the validated values under its own source address, plus DM1 for failed sensors. Gateway
(``--out-channel``): forwards every frame between the sensor side (``--channel``) and the EMS side,
with accommodated parameters rewritten in place; it fails open. Ctrl-C or SIGTERM ends the run
cleanly: the status log is written atomically and a summary printed. See ``docs/realtime.md``.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import click

from sfdia.errors import ConfigError


def _address(text: str) -> int:
    try:
        v = int(str(text), 0)
    except ValueError:
        raise ConfigError(f"--source-address: expected a number 0..253 (e.g. 128 or 0x80), got "
                          f"{text!r}") from None
    if not 0 <= v <= 253:
        raise ConfigError(f"--source-address: expected 0..253, got {v}")
    return v


def _install_signals(runner) -> dict:
    """SIGINT / SIGTERM end the run cleanly (a second Ctrl-C interrupts at once)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}

    def handler(signum, frame):
        if runner.stop_event.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        runner.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old


@click.command("run")
@click.option("--model", "model_dir", required=True, type=click.Path(file_okay=False),
              help="Model directory (from `sfdia train` + `sfdia tune`).")
@click.option("--interface", default="socketcan", show_default=True,
              help="python-can interface: socketcan, virtual, pcan, kvaser, vector, ...")
@click.option("--channel", default="can0", show_default=True,
              help="Bus channel (sensor side in gateway mode), e.g. can0, vcan0.")
@click.option("--out-channel", default=None,
              help="Gateway mode: the EMS-side channel; frames are forwarded both ways.")
@click.option("--out-interface", default=None, help="Interface of --out-channel (default: the same).")
@click.option("--bitrate", type=int, default=None, help="Bit rate for interfaces that set it.")
@click.option("--source-address", "sa", default="0x80", show_default=True,
              help="sfdia's J1939 source address (validated values and DM1).")
@click.option("--rate-hz", type=float, default=None,
              help="Scheme rate (default: the model's rate).")
@click.option("--duration-s", type=float, default=None,
              help="Stop after this many seconds of bus time (default: until Ctrl-C).")
@click.option("--status-log", type=click.Path(dir_okay=False), default=None,
              help="Write the validated outputs and states per sample: .parquet, .mf4 or .csv.")
@click.option("--no-live", is_flag=True, help="No live terminal view (logs, CI).")
def command(model_dir: str, interface: str, channel: str, out_channel: str | None,
            out_interface: str | None, bitrate: int | None, sa: str, rate_hz: float | None,
            duration_s: float | None, status_log: str | None, no_live: bool) -> None:
    """Run the scheme in real time on a CAN bus (monitor or gateway)."""
    from sfdia.cli.common import console, quiet
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.realtime.status import live_view, summary_lines
    from sfdia.scheme import Scheme
    from sfdia.training import load_model

    if rate_hz is not None and not (rate_hz > 0 and rate_hz <= 2000):
        raise ConfigError(f"--rate-hz: expected a rate in (0, 2000] Hz, got {rate_hz}")
    opts = RunOptions(interface=interface, channel=channel, out_channel=out_channel,
                      out_interface=out_interface, sa=_address(sa), duration_s=duration_s,
                      status_log=Path(status_log) if status_log else None, bitrate=bitrate)
    opts.check()
    model = load_model(model_dir)
    scheme = Scheme(model, rate_hz=rate_hz)
    runner = Runner(scheme, opts)
    mode = (f"gateway {interface}:{channel} <-> {opts.out_interface or interface}:{out_channel}"
            if out_channel else f"monitor {interface}:{channel}")
    old = _install_signals(runner)
    live = not no_live and not quiet() and console.is_terminal
    try:
        runner.start()
        if not live:
            console.print(f"sfdia run: {mode}, scheme at {scheme.rate_hz:g} Hz, source address "
                          f"{opts.sa:#04x}; Ctrl-C to stop")
            while runner.alive() and not runner.stop_event.is_set():
                runner.wait(0.25)
        else:
            from rich.live import Live

            with Live(live_view(runner), console=console, refresh_per_second=4,
                      transient=False) as view:
                while runner.alive() and not runner.stop_event.is_set():
                    runner.wait(0.25)
                    view.update(live_view(runner))
                view.update(live_view(runner))
    finally:
        summary = runner.finish()
        for sig, h in old.items():
            signal.signal(sig, h)
    console.print(f"sfdia run ({mode}): {summary.bus_s:.1f} s of bus time in "
                  f"{summary.wall_s:.1f} s, {summary.steps} samples")
    for line in summary_lines(summary):
        console.print(line, markup=False, highlight=False)
    if summary.scheme_error:
        raise click.exceptions.Exit(1)
