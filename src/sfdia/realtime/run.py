"""``sfdia run``: the scheme live on a J1939 bus, as a monitor or as an inline gateway.

Monitor mode (one bus): a loop thread receives every frame and hands it to the
:class:`~sfdia.realtime.monitor.ValidationCore`, which paces the scheme by the bus clock and
returns the validated parameter groups and DM1 frames to send under sfdia's own source address.

Gateway mode (``out_channel``: sfdia between the sensors and the EMS), three threads:

* *forward in → out*: receives a sensor-side frame, rewrites the accommodated parameters in place
  (:class:`~sfdia.realtime.gateway.GatewayRewriter`), sends it on the EMS side, then queues the
  original for the scheme. It never waits for the scheme: if the scheme raised, stalls or lags its
  deadline, frames keep flowing unchanged (fail open) and the problem is reported;
* *forward out → in*: EMS-side frames back to the sensor side, unchanged;
* *scheme*: drains the queue into the core (woken when a sample instant has passed on the bus
  clock), publishes the latest snapshot for the rewrite and sends DM1 on the EMS side.

A silent bus does not stop the clock: after ``idle_advance_s`` of wall time without a frame, the bus
time is advanced by the wall clock, so stopped messages still time out (FMI 9). The run ends at
``duration_s`` of bus time, on :meth:`Runner.stop` (Ctrl-C / SIGTERM in the CLI) or when the
monitor's scheme raises; :meth:`Runner.finish` joins the threads, completes the status log (streamed
in blocks during the run to a temporary file beside the target by
:class:`~sfdia.realtime.statuslog.StatusLogWriter`, renamed now: never half-written) and returns a
:class:`RunSummary`. Before anything else the run claims its J1939 source address
(:mod:`sfdia.j1939.address`; the core holds its own frames for the 250 ms hold-off and stops
them if the address is lost).

Buses (:mod:`sfdia.realtime.bus`): a bus that hands sfdia's own frames back (``udp_multicast``)
is wrapped in an :class:`~sfdia.realtime.bus.EchoFilter`, so the monitor never reads its own
claims and the gateway never forwards its own frames again; a gateway whose sensor side still
receives the frames it forwarded to the EMS side (the two channels are one bus, or bridged) stops
with that reason (``loop_limit``). On python-can's in-process ``virtual`` bus, a run that has
heard nothing after ``virtual_grace_s`` while no other bus of this process is on its channel
stops with the reason (:attr:`Runner.fatal`): nothing could ever arrive. Before the loop opens,
the compiled scheme step and the encoder are run once on a throwaway copy
(:meth:`~sfdia.realtime.monitor.ValidationCore.warm_up`), so the first live sample does not pay
numba's compilation.

The code: :class:`Runner` opens the buses, builds the core and composes the summary;
:mod:`sfdia.realtime.loops` has the loops (the monitor's, the gateway's three threads) and
:mod:`sfdia.realtime.port` the one send and receive every loop uses (counted under a lock, receive
errors ridden out); :class:`~sfdia.realtime.liverun.LiveRun` the threads, stop and status log
that the OBD-II run shares. The core reports its own figures
(:meth:`~sfdia.realtime.monitor.ValidationCore.summary`). The caller's ``RunOptions`` and
``CoreOptions`` are never changed: the run works on copies.

Latencies (constant-memory :class:`~sfdia.realtime.stats.LatencyStats`): *sample* latency, from
receiving the frame that made a sample due to having sent that sample's frames (deadline: the
sample period); *forward* latency in gateway mode, from receiving a frame to having sent it on
(deadline ``forward_deadline_s``), separately for the frames that carry validated parameters.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from sfdia.errors import ConfigError
from sfdia.j1939.address import J1939Name, default_identity, is_network_management
from sfdia.provenance import jsonable
from sfdia.realtime.gateway import GatewayRewriter
from sfdia.realtime.liverun import LiveRun
from sfdia.realtime.loops import BusClock, CoreDriver, GatewayLoop, GatewayTiming, monitor_loop
from sfdia.realtime.monitor import DEFAULT_SA, CoreOptions, Frame, ValidationCore
from sfdia.realtime.port import BusPort, last_errors, traffic
from sfdia.realtime.statuslog import SUFFIXES as STATUS_SUFFIXES
from sfdia.realtime.statuslog import StatusLogWriter, check_status_log
from sfdia.scheme import Scheme


@dataclass
class RunOptions:
    """Options of a live run (the ``sfdia run`` flags)."""

    interface: str = "virtual"
    channel: str = "vcan0"
    out_channel: str | None = None  # gateway mode when set
    out_interface: str | None = None  # default: ``interface``
    sa: int = DEFAULT_SA
    duration_s: float | None = None  # bus time
    status_log: Path | None = None
    bitrate: int | None = None
    idle_advance_s: float | None = 0.5
    stale_s: float | None = None  # gateway: default max(3 sample periods, 20 ms)
    forward_deadline_s: float = 0.005
    recv_timeout_s: float = 0.05
    send_timeout_s: float = 0.005
    fmi_settle_s: float = 3.0
    switch_interval_s: float | None = 0.0005  # the interpreter's thread switch (latency)
    core: CoreOptions | None = None
    status_chunk_rows: int = 4096  # status log rows per block written (the memory bound)
    address_claim: bool = True  # J1939-81: claim ``sa`` before sending
    name: J1939Name | None = None  # default: sfdia's NAME with this machine's identity number
    sensor_sa: int | None = None  # read the sensors from this source address only (None: any)
    # a receive that fails (CanError / OSError: a controller overflow, a bus-off recovery) is
    # retried; failing without a frame in between for this long ends the run
    recv_error_limit_s: float = 2.0
    accept_clear: bool = True  # a J1939 DM11 request clears episodes and latches
    warm_up: bool = True  # compile the scheme step before the loop (the first sample on time)
    # a virtual bus with no other bus of this process on its channel: stop after this long
    virtual_grace_s: float | None = 2.0
    # gateway: frames forwarded to the EMS side that come back on the sensor side within
    # ``loop_window_s``; more than ``loop_limit`` in a second, and more than half the frames
    # received in it, end the run (the two sides are one bus)
    loop_window_s: float = 0.005
    loop_limit: int = 200

    @property
    def gateway(self) -> bool:
        return self.out_channel is not None

    def check(self) -> None:
        """One :class:`~sfdia.errors.ConfigError` naming the first bad option (its keyword)."""
        if not 0 <= self.sa <= 253:
            raise ConfigError(f"expected 0..253, got {self.sa}", param="sa")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ConfigError(f"expected a positive number, got {self.duration_s}",
                              param="duration_s")
        if not (math.isfinite(self.recv_error_limit_s) and self.recv_error_limit_s >= 0):
            raise ConfigError(f"expected a number of seconds >= 0, got "
                              f"{self.recv_error_limit_s!r}", param="recv_error_limit_s")
        if not (isinstance(self.status_chunk_rows, int) and self.status_chunk_rows > 0):
            raise ConfigError(f"expected a positive number of rows, got "
                              f"{self.status_chunk_rows!r}", param="status_chunk_rows")
        if self.status_log is not None:
            check_status_log(self.status_log)
        if self.gateway and self.out_channel == self.channel and (
                (self.out_interface or self.interface) == self.interface):
            raise ConfigError("must differ from {channel} (gateway between two buses)",
                              param="out_channel", refs=("channel",))

    def core_options(self) -> CoreOptions:
        """The core's options for this run: a copy of :attr:`core` (or the defaults) with what
        the run decides (address, mode, FMI settling, sensor sender, DM11, claim NAME)."""
        return replace(
            self.core or CoreOptions(), sa=self.sa, publish=not self.gateway,
            fmi_settle_s=self.fmi_settle_s, sensor_sa=self.sensor_sa,
            accept_clear=self.accept_clear,
            claim_name=(self.name or J1939Name(identity_number=default_identity()))
            if self.address_claim else None)


@dataclass
class RunSummary:
    """Figures of a finished run (printed at exit, also in the status log's meta)."""

    mode: str
    bus_s: float
    wall_s: float
    steps: int
    skipped: int
    waiting: int
    sample_latency: dict[str, Any]
    compute: dict[str, Any]
    forward_latency: dict[str, Any] | None
    forward_validated: dict[str, Any] | None
    counters: dict[str, int]
    dtcs_ever: list[tuple[int, int]]
    dtcs_active: list[tuple[int, int]]
    dtc_events: list[tuple[float, str, int, int, str]]
    decode_breakdown: dict[str, int]
    problems: list[str]
    scheme_error: str | None
    status_log: str | None
    status_rows: int = 0
    t0: float | None = None  # bus time of the first scheme sample (status log time 0)
    address: dict[str, Any] | None = None  # J1939-81 claim (AddressClaimer.summary), or None
    service_events: list[tuple[float, int, str]] | None = None  # DM3 / DM11: (t, requester, what)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _open(interface: str, channel: str, bitrate: int | None):
    from sfdia.realtime.bus import open_bus

    kw: dict[str, Any] = {}
    if interface == "virtual":
        kw["preserve_timestamps"] = True  # the sender's stamps are the bus clock
    return open_bus(interface, channel, bitrate, **kw)


def _filtered(bus):
    """``bus``, wrapped in an :class:`~sfdia.realtime.bus.EchoFilter` if its interface hands a
    node's own frames back (a ``udp_multicast`` bus given by the caller)."""
    from sfdia.realtime.bus import EchoFilter, echoes_own_frames

    return EchoFilter(bus) if echoes_own_frames(bus) else bus


def virtual_alone_message(channel: str) -> str:
    """Why a run on a virtual bus with no other bus of its process on ``channel`` hears nothing."""
    from sfdia.realtime.bus import virtual_alone_message as msg

    return msg(channel, "arrive on")


class Runner(LiveRun):
    """A live run of ``scheme`` (see the module docstring). Buses are opened from ``options``
    unless given (``bus``: the sensor side; ``out_bus``: the EMS side in gateway mode).
    ``clock``: the wall clock latencies and silences are measured with (``time.perf_counter``;
    a test's may jump ahead instead of sleeping)."""

    def __init__(self, scheme: Scheme, options: RunOptions, *, bus=None, out_bus=None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        options.check()
        super().__init__(options.switch_interval_s)
        self.opt = options
        self.clock = clock
        core_opt = options.core_options()
        self.status_writer = None
        if options.status_log is not None and core_opt.record:
            # streamed to a temporary file beside the target in blocks, renamed at the end
            self.status_writer = StatusLogWriter(options.status_log)
            core_opt = replace(core_opt, recorder_sink=self.status_writer,
                               recorder_chunk_rows=options.status_chunk_rows)
        try:
            self._setup(scheme, options, core_opt, bus, out_bus)
        except BaseException as exc:
            if self.status_writer is not None:
                self.status_writer.abort(exc)
            raise

    def _setup(self, scheme: Scheme, options: RunOptions, core_opt: CoreOptions, bus,
               out_bus) -> None:
        self.core = ValidationCore(scheme, options=core_opt)
        self.period_s = self.core.period_s
        self.stale_s = options.stale_s if options.stale_s is not None else max(
            3 * self.period_s, 0.02)
        self.rewriter = (GatewayRewriter(self.core.smap, self.core.monitored, self.stale_s,
                                         self.core.codec) if options.gateway else None)
        self._own: list = []
        if bus is None:
            bus = _open(options.interface, options.channel, options.bitrate)
            self._own.append(bus)
        self.bus = _filtered(bus)
        if options.gateway and out_bus is None:
            out_bus = _open(options.out_interface or options.interface, options.out_channel,
                            options.bitrate)
            self._own.append(out_bus)
        self.out_bus = _filtered(out_bus) if out_bus is not None else None
        port = {"send_timeout_s": options.send_timeout_s,
                "recv_error_limit_s": options.recv_error_limit_s, "stop": self.stop_event}
        self.port = BusPort(self.bus, "sensor" if options.gateway else "bus", **port)
        self.out_port = (BusPort(self.out_bus, "EMS", **port)
                         if self.out_bus is not None else None)
        self.bus_clock = BusClock(options.duration_s, options.idle_advance_s)
        self.driver = CoreDriver(self.core, self._send_own, self.problems.append, self.clock)
        timing = GatewayTiming(options.recv_timeout_s, options.forward_deadline_s,
                               options.loop_window_s, options.loop_limit)
        self.gateway = (GatewayLoop(
            self.driver, self.rewriter, self.port, self.out_port, self.bus_clock,
            self.stop_event, timing, nothing_to_hear=self._nothing_to_hear, looped=self._looped)
            if options.gateway else None)
        self._wall1: float | None = None
        self._summary: RunSummary | None = None

    # --- what the loops and the live view read ---------------------------------------------------
    @property
    def frames_in(self) -> int:
        return self.port.received

    @property
    def scheme_error(self) -> str | None:
        return self.driver.error

    @property
    def sample_latency(self):
        return self.driver.sample_latency

    # --- control --------------------------------------------------------------------------------
    def start(self) -> None:
        if self._threads:
            return
        self._set_switch_interval()
        if self.opt.warm_up:
            self.core.warm_up()  # numba compiles (or loads) the step now, not at sample 1
        self.bus_clock.wall0 = self.clock()
        claim = [(time.time(), cid, d) for cid, d in self.core.start_claim(None)]
        if claim:  # J1939-81: the claim goes first; the core holds its traffic 250 ms
            self._send_own(claim)
        gw = self.gateway
        if gw is not None:
            targets = [(gw.forward_in, "sfdia-forward-in"), (gw.forward_back, "sfdia-back"),
                       (gw.scheme, "sfdia-scheme")]
        else:
            targets = [(self._monitor, "sfdia-monitor")]
        self._start_threads(targets)

    def _monitor(self) -> None:
        monitor_loop(self.driver, self.port, self.bus_clock, self.stop_event,
                     self.opt.recv_timeout_s, self._nothing_to_hear)

    def stop(self) -> None:
        """Ask the run to end (safe from a signal handler)."""
        self.stop_event.set()
        if self.gateway is not None:
            self.gateway.wake.set()

    def finish(self) -> RunSummary:
        """Stop the threads, write the status log, close the buses; returns the summary."""
        if self._summary is not None:
            return self._summary
        self._join()
        self.driver.flush()
        self._wall1 = self.clock()
        try:
            path, rows = self._close_status_log(
                self.status_writer, self.core.recorder, self.opt.status_log,
                notes=["sfdia run status log: validated values, bus values, reasons, "
                       "residuals and decisions per scheme sample"],
                meta=lambda: {"source": "sfdia run", "mode": self._mode,
                              "summary": jsonable(self.summary().as_dict(), strict=False),
                              "t0_bus": self.core.t_start})
        finally:  # the buses are closed even when the log cannot be written
            for b in self._own:
                try:
                    b.shutdown()
                except Exception as exc:
                    self.problems.append(f"closing the bus: {exc}")
        summary = self.summary()
        summary.status_log, summary.status_rows = path, rows
        self._summary = summary
        return summary

    # --- sending, end of run --------------------------------------------------------------------
    def _send_own(self, frames: list[Frame]) -> None:
        """sfdia's own frames: on the bus (monitor); on the EMS side (gateway), except address
        claims, which go to both sides (the gateway is transparent: one address space)."""
        if not frames:
            return
        if self.out_port is None:
            self.port.send_frames(frames)
            return
        nm = [f for f in frames if is_network_management(f[1])]
        if nm:
            self.port.send_frames(nm)
        self.out_port.send_frames(frames)

    def _nothing_to_hear(self) -> bool:
        """No frame yet and the run must end: ``duration_s`` of wall time passed, or a virtual
        bus alone on its channel (:meth:`_alone_on_virtual`)."""
        return self.bus_clock.silent_end(self.clock()) or self._alone_on_virtual()

    def _alone_on_virtual(self) -> bool:
        """No frame yet, ``virtual_grace_s`` passed, and no other bus of this process on the
        virtual channel: nothing can ever arrive. Sets :attr:`fatal` with the reason."""
        g = self.opt.virtual_grace_s
        if (g is None or self.bus_clock.first is not None
                or self.clock() - self.bus_clock.wall0 < g):
            return False
        from sfdia.realtime.bus import virtual_peers

        if virtual_peers(self.bus) != 0:
            return False
        self.fatal = virtual_alone_message(self.opt.channel)
        self.problems.append(self.fatal)
        return True

    def _looped(self, n: int, m: int) -> None:
        """The gateway's sensor side receives what it forwarded: stop (see ``loop_limit``)."""
        self.fatal = (
            f"the gateway's sensor side ({self.opt.interface}:{self.opt.channel}) receives the "
            f"frames it forwards to the EMS side ({n} of {m} frames in the last second): the "
            "two channels are one bus, or connected (a bridge, a loop-back, another gateway); "
            "stopped instead of forwarding them again and again. A gateway needs two separate "
            "buses")
        self.problems.append(self.fatal)
        self.stop_event.set()

    # --- figures --------------------------------------------------------------------------------
    @property
    def _mode(self) -> str:
        return "gateway" if self.gateway is not None else "monitor"

    def summary(self) -> RunSummary:
        """The run's figures now: the core's own (:meth:`ValidationCore.summary`) with the
        run's traffic, latencies and problems."""
        gw, rw = self.gateway, self.rewriter
        c = self.core.summary(without_address="frames are forwarded unchanged (fail open)"
                              if gw is not None else "decoding and the status log go on")
        n = traffic(self.port, (self.port, self.out_port))
        w0 = self.bus_clock.wall0
        wall = (self._wall1 or self.clock()) - w0 if w0 else 0.0
        counters = {
            "frames_in": n.get("frames_in", 0), "frames_out": n.get("frames_out", 0),
            "decode_errors": c.decode_errors, "dropped": n.get("dropped", 0),
            "deadline_overruns": self.sample_latency.overruns,
            "non_j1939_frames": c.non_j1939_frames, "dm1_messages": c.dm1_messages,
        }
        if c.suppressed is not None and gw is None:
            counters["samples_without_address"] = c.suppressed  # own groups held back
        if gw is not None:
            counters.update({"frames_back": n.get("frames_back", 0), "rewritten": rw.rewritten,
                             "passthrough_failopen": rw.passthrough,
                             "passthrough_before_start": rw.before_start,
                             "rewrite_errors": rw.errors,
                             "forward_overruns": gw.forward_latency.overruns,
                             "max_backlog": gw.max_backlog})
        counters["receive_errors"] = n.get("receive_errors", 0)
        if c.hand_back_samples:
            counters["hand_back_samples"] = c.hand_back_samples
        buses = {id(self.bus): self.bus, id(self.out_bus): self.out_bus}.values()
        echoes = sum(getattr(b, "echoes", 0) for b in buses if b is not None)
        if echoes:
            counters["own_echoes_dropped"] = echoes
        if gw is not None and gw.loop_frames:
            counters["looped_frames"] = gw.loop_frames
        return RunSummary(
            mode=self._mode, bus_s=self.bus_clock.span_s, wall_s=wall, steps=c.steps,
            skipped=c.skipped, waiting=c.waiting,
            sample_latency=self.sample_latency.summary(), compute=c.compute,
            forward_latency=gw.forward_latency.summary() if gw is not None else None,
            forward_validated=gw.forward_validated.summary() if gw is not None else None,
            counters=counters, dtcs_ever=c.dtcs_ever, dtcs_active=c.dtcs_active,
            dtc_events=c.dtc_events, decode_breakdown=c.decode_breakdown,
            problems=self._problems(counters) + c.problems, scheme_error=self.scheme_error,
            status_log=None, t0=c.t0, address=c.address, service_events=c.service_events)

    def _problems(self, counters: dict[str, int]) -> list[str]:
        """The run's own problems (the core's follow them in the summary)."""
        out = list(self.problems)
        send_err, recv_err = last_errors((self.port, self.out_port))
        if counters["receive_errors"]:
            out.append(f"{counters['receive_errors']} receive error(s) on the bus, retried; "
                       f"last: {recv_err}")
        if send_err is not None:
            out.append(f"{counters['dropped']} frame(s) could not be sent; last: {send_err}")
        rw = self.rewriter
        if rw is not None and rw.passthrough:
            why = (f"sfdia has {rw.suspended}" if rw.suspended else
                   f"the scheme's output was stale (> {self.stale_s * 1e3:.0f} ms) or failed")
            out.append(f"{rw.passthrough} frame(s) forwarded unchanged because {why}")
        if self.bus_clock.first is None and self.bus_clock.wall0 and self.fatal is None:
            from sfdia.realtime.bus import virtual_peers

            out.append("no frame received on the bus" + (
                " (a virtual bus: only buses of this process can send to it)"
                if virtual_peers(self.bus) is not None else ""))
        return out


__all__ = ["STATUS_SUFFIXES", "RunOptions", "RunSummary", "Runner"]
