"""``sfdia run``: the scheme live on a CAN bus, as a J1939 monitor or an inline gateway.

Both modes first claim their source address (J1939-81: ``--no-address-claim``, ``--name-*``,
``--fixed-address``). Monitor (one bus): reads the engine's parameters, runs the scheme at its
rate on the bus clock and publishes the validated values under its own source address, plus DM1
for failed sensors. Gateway (``--out-channel``): forwards every frame between the sensor side
(``--channel``) and the EMS side, with accommodated parameters rewritten in place; it fails open. Ctrl-C or SIGTERM ends the run
cleanly: the status log (streamed to a temporary file) is renamed onto its name and a summary
printed. See ``docs/realtime.md``.

OBD-II (``--obd``, ``--elm327 PORT``): polls a car's service 01 PIDs (ISO 15765-4 on the CAN bus
of ``--interface`` / ``--channel``, or through an ELM327 adapter) and runs the scheme on them, as
a monitor only: no gateway on a diagnostic port. ``--simulate-ecu TRIP.csv`` answers from a logged
trip in this process. See ``docs/obd-live.md``.
"""

from __future__ import annotations

import signal
from pathlib import Path

import click

from sfdia.cli.common import install_stop_signals
from sfdia.errors import ConfigError
from sfdia.rates import LIVE_RATE, OBD_STEP_RATE, check_rate


def _number(opt: str, text: str | None, bits: int) -> int | None:
    if text is None:
        return None
    try:
        v = int(str(text), 0)
    except ValueError:
        v = -1
    if not 0 <= v < (1 << bits):
        raise ConfigError(f"{opt}: expected a number 0..{(1 << bits) - 1}, got {text!r}")
    return v


def _refuse_obd_model(config) -> None:
    """A model of OBD-II PIDs (no J1939 SPN at all) on a J1939 run: it would wait forever."""
    from sfdia.obd.pids import pid_for_sensor

    if all(s.spn is None for s in config.sensors) and all(
            pid_for_sensor(s.name) is not None for s in config.sensors):
        raise ConfigError(f"the model's configuration {config.name!r} is OBD-II PIDs, none with "
                          "a J1939 SPN: add --obd (CAN, ISO 15765-4) or --elm327 PORT")


@click.command("run")
@click.option("--model", "model_dir", required=True, type=click.Path(file_okay=False),
              help="Model directory (from `sfdia train` + `sfdia tune`).")
@click.option("--interface", default="socketcan", show_default=True,
              help="python-can interface: socketcan, pcan, kvaser, vector, ...; udp_multicast "
                   "between processes on one machine (channel: a multicast address such as "
                   "239.74.163.2; pip install \"sfdia[live]\"); virtual only within this process "
                   "(--simulate-ecu, or the Python API).")
@click.option("--channel", default="can0", show_default=True,
              help="Bus channel (sensor side in gateway mode), e.g. can0, vcan0.")
@click.option("--out-channel", default=None,
              help="Gateway mode: the EMS-side channel; frames are forwarded both ways.")
@click.option("--out-interface", default=None, help="Interface of --out-channel (default: the same).")
@click.option("--bitrate", type=int, default=None, help="Bit rate for interfaces that set it.")
@click.option("--source-address", "sa", default="0x80", show_default=True,
              help="sfdia's J1939 source address (validated values and DM1); the preferred "
                   "address of its claim.")
@click.option("--no-address-claim", is_flag=True,
              help="Do not claim the source address (J1939-81); use it as given.")
@click.option("--name-identity", default=None,
              help="Identity number of sfdia's J1939 NAME, 0..2097151 (default: from the host "
                   "name; set it when several sfdia run on one machine).")
@click.option("--name-manufacturer", default=None,
              help="Manufacturer code of the NAME, 0..2047 (default 0).")
@click.option("--name-function", default=None,
              help="Function of the NAME, 0..255 (default 255).")
@click.option("--fixed-address", is_flag=True,
              help="Not arbitrary address capable: if the address is lost, send Cannot Claim "
                   "instead of moving to a free one in 128-247.")
@click.option("--rate-hz", type=float, default=None,
              help="Scheme rate (default: the model's rate).")
@click.option("--duration-s", type=float, default=None,
              help="Stop after this many seconds of bus time (default: until Ctrl-C).")
@click.option("--status-log", type=click.Path(dir_okay=False), default=None,
              help="Write the validated outputs and states per sample: .parquet, .mf4 or .csv.")
@click.option("--sensor-address", default=None, metavar="SA",
              help="Read the sensors' parameter groups from this source address only (e.g. 0, "
                   "the engine). Without it any sender is used, and groups that came from "
                   "several senders are reported at the end.")
@click.option("--commission-s", type=float, default=0.0, show_default=True,
              help="Commissioning: for this many seconds after the warm-up the engine is taken "
                   "as healthy (no decision, no learning), then each estimate is re-calibrated "
                   "to this engine (docs/scheme.md). 0: none.")
@click.option("--no-dtc-clear", is_flag=True,
              help="Refuse J1939 DM11 (clear active DTCs) requests: by default a diagnostic "
                   "tool's DM11 clears the scheme's episodes and latches (after a repair).")
@click.option("--no-live", is_flag=True, help="No live terminal view (logs, CI).")
@click.option("--obd", is_flag=True,
              help="OBD-II: poll the car's service 01 PIDs (ISO 15765-4: functional requests "
                   "on 0x7DF, answers 0x7E8-0x7EF, 500 kbit/s) on --interface/--channel instead "
                   "of reading J1939. Monitor only. Needs pip install \"sfdia[obd]\".")
@click.option("--elm327", "elm_port", default=None, metavar="PORT",
              help="OBD-II through an ELM327 adapter on this serial port (/dev/ttyUSB0, "
                   "/dev/rfcomm0, COM3; 'auto' to scan); implies --obd.")
@click.option("--elm-baud", type=int, default=None, help="ELM327 baud rate (default: probed).")
@click.option("--simulate-ecu", "sim_trip", type=click.Path(dir_okay=False), default=None,
              metavar="TRIP.csv",
              help="OBD-II: a simulated engine ECU in this process on the same bus, answering "
                   "service 01 from a logged trip (with --interface virtual: no hardware).")
@click.option("--ecu-reply-ms", default="2-8", show_default=True, metavar="LO-HI",
              help="--simulate-ecu: its answer delay, uniform in LO-HI ms.")
@click.option("--ecu-miss", type=float, default=0.005, show_default=True,
              help="--simulate-ecu: share of requests it does not answer.")
@click.option("--ecu-rows-per-s", type=float, default=None,
              help="--simulate-ecu: rows of the trip per second (default: the rate the logger "
                   "wrote them, from its run-time counter; 2.03 for the Etios trips).")
@click.option("--step-hz", type=float, default=None,
              help="OBD-II: scheme samples per second of wall time (default: the model's rate). "
                   "Scheme time stays the model's: a model trained on a logger's rows at 1 'Hz' "
                   "(the Etios trips) keeps its per-row dynamics; 2.03 steps it once per logged "
                   "row period.")
def command(model_dir: str, interface: str, channel: str, out_channel: str | None,
            out_interface: str | None, bitrate: int | None, sa: str, no_address_claim: bool,
            name_identity: str | None, name_manufacturer: str | None, name_function: str | None,
            fixed_address: bool, rate_hz: float | None, duration_s: float | None,
            status_log: str | None, sensor_address: str | None, commission_s: float,
            no_dtc_clear: bool, no_live: bool, obd: bool, elm_port: str | None,
            elm_baud: int | None, sim_trip: str | None, ecu_reply_ms: str, ecu_miss: float,
            ecu_rows_per_s: float | None, step_hz: float | None) -> None:
    """Run the scheme in real time on a CAN bus (J1939 monitor or gateway) or on a car's OBD-II
    port (--obd, --elm327: monitor only).

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each checked
    and turned into the library's arguments here."""
    from sfdia.cli.common import console, parse_address, quiet
    from sfdia.cli.status import live_view, summary_lines
    from sfdia.j1939.address import J1939Name, default_identity
    from sfdia.realtime.run import Runner, RunOptions
    from sfdia.scheme import Scheme
    from sfdia.training import load_model

    if rate_hz is not None:
        check_rate(rate_hz, limit=LIVE_RATE)
    obd = obd or elm_port is not None or sim_trip is not None
    if obd:
        from sfdia.cli.run_obd import run_obd

        if out_channel is not None:
            raise ConfigError("--out-channel with --obd: no gateway on a car's diagnostic port "
                              "(sfdia would have to stand between the ECUs and the tester and "
                              "rewrite their answers); OBD-II runs are monitor only")
        if sensor_address is not None:
            raise ConfigError("--sensor-address is a J1939 option; with --obd the answering ECU "
                              "is found from its supported-PID bitmaps")
        if step_hz is not None:
            check_rate(step_hz, param="step_hz", limit=OBD_STEP_RATE)
        run_obd(model_dir=model_dir, interface=interface, channel=channel, bitrate=bitrate,
                rate_hz=rate_hz, duration_s=duration_s, status_log=status_log,
                commission_s=commission_s, no_live=no_live, elm_port=elm_port,
                elm_baud=elm_baud, sim_trip=sim_trip, ecu_reply_ms=ecu_reply_ms,
                ecu_miss=ecu_miss, ecu_rows_per_s=ecu_rows_per_s, step_hz=step_hz)
        return
    if step_hz is not None:
        raise ConfigError("--step-hz is an OBD-II option (with --obd): a J1939 run is paced by "
                          "the bus clock at --rate-hz")
    ident = _number("--name-identity", name_identity, 21)
    name = J1939Name(identity_number=default_identity() if ident is None else ident,
                     manufacturer_code=_number("--name-manufacturer", name_manufacturer, 11) or 0,
                     function=_number("--name-function", name_function, 8) if name_function
                     is not None else 255, arbitrary_address_capable=not fixed_address)
    opts = RunOptions(interface=interface, channel=channel, out_channel=out_channel,
                      out_interface=out_interface, sa=parse_address(sa), duration_s=duration_s,
                      status_log=Path(status_log) if status_log else None, bitrate=bitrate,
                      address_claim=not no_address_claim, name=name,
                      sensor_sa=parse_address(sensor_address, "--sensor-address"),
                      accept_clear=not no_dtc_clear)
    opts.check()
    model = load_model(model_dir)
    _refuse_obd_model(model.config)
    settings = model.settings.with_(commission_s=commission_s) if commission_s else None
    scheme = Scheme(model, settings, rate_hz=rate_hz)
    runner = Runner(scheme, opts)
    mode = (f"gateway {interface}:{channel} <-> {opts.out_interface or interface}:{out_channel}"
            if out_channel else f"monitor {interface}:{channel}")
    old = install_stop_signals(runner)
    live = not no_live and not quiet() and console.is_terminal
    try:
        runner.start()
        if not live:
            claim = (f"claiming it with NAME {name}" if opts.address_claim
                     else "not claimed")
            console.print(f"sfdia run: {mode}, scheme at {scheme.rate_hz:g} Hz, source address "
                          f"{opts.sa:#04x} ({claim}); Ctrl-C to stop")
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
    if runner.fatal is not None and not summary.counters.get("frames_in"):
        raise ConfigError(runner.fatal)  # nothing ran: one line, exit status 2
    console.print(f"sfdia run ({mode}): {summary.bus_s:.1f} s of bus time in "
                  f"{summary.wall_s:.1f} s, {summary.steps} samples")
    for line in summary_lines(summary):
        console.print(line, markup=False, highlight=False)
    if commission_s:
        from sfdia.cli.common import commissioning_lines

        for line in commissioning_lines(scheme.commissioning()):
            console.print(line, markup=False, highlight=False, soft_wrap=True)
    if runner.fatal is not None:
        raise ConfigError(runner.fatal)
    if summary.scheme_error:
        raise click.exceptions.Exit(1)
