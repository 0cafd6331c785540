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

Latencies (constant-memory :class:`~sfdia.realtime.stats.LatencyStats`): *sample* latency, from
receiving the frame that made a sample due to having sent that sample's frames (deadline: the
sample period); *forward* latency in gateway mode, from receiving a frame to having sent it on
(deadline ``forward_deadline_s``), separately for the frames that carry validated parameters.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sfdia.errors import ConfigError
from sfdia.j1939.address import J1939Name, default_identity, is_network_management
from sfdia.provenance import jsonable
from sfdia.realtime.gateway import GatewayRewriter
from sfdia.realtime.monitor import DEFAULT_SA, CoreOptions, Frame, ValidationCore
from sfdia.realtime.stats import LatencyStats
from sfdia.scheme import Scheme

STATUS_SUFFIXES = (".parquet", ".mf4", ".csv")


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
    address_claim: bool = True  # J1939-81: claim ``sa`` before sending (``--no-address-claim``)
    name: J1939Name | None = None  # default: sfdia's NAME with this machine's identity number
    sensor_sa: int | None = None  # read the sensors from this source address only (None: any)
    # a receive that fails (CanError / OSError: a controller overflow, a bus-off recovery) is
    # retried; failing without a frame in between for this long ends the run
    recv_error_limit_s: float = 2.0
    accept_clear: bool = True  # a J1939 DM11 request clears episodes and latches (--no-dtc-clear)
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
        if not 0 <= self.sa <= 253:
            raise ConfigError(f"--source-address: expected 0..253, got {self.sa}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ConfigError(f"--duration-s: expected a positive number, got {self.duration_s}")
        if not (math.isfinite(self.recv_error_limit_s) and self.recv_error_limit_s >= 0):
            raise ConfigError(f"recv_error_limit_s: expected a number of seconds >= 0, got "
                              f"{self.recv_error_limit_s!r}")
        if not (isinstance(self.status_chunk_rows, int) and self.status_chunk_rows > 0):
            raise ConfigError(f"status_chunk_rows: expected a positive number of rows, got "
                              f"{self.status_chunk_rows!r}")
        if self.status_log is not None:
            suf = Path(self.status_log).suffix.lower()
            if suf not in STATUS_SUFFIXES:
                raise ConfigError(f"--status-log {self.status_log}: unsupported file type "
                                  f"{suf or '(none)'!r}; allowed: {', '.join(STATUS_SUFFIXES)}")
        if self.gateway and self.out_channel == self.channel and (
                (self.out_interface or self.interface) == self.interface):
            raise ConfigError("--out-channel must differ from --channel (gateway between two "
                              "buses)")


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


class Runner:
    """A live run of ``scheme`` (see the module docstring). Buses are opened from ``options``
    unless given (``bus``: the sensor side; ``out_bus``: the EMS side in gateway mode)."""

    def __init__(self, scheme: Scheme, options: RunOptions, *, bus=None, out_bus=None) -> None:
        options.check()
        self.fatal: str | None = None  # why the run could not work at all (the CLI's error)
        self.opt = options
        core_opt = options.core or CoreOptions()
        core_opt.sa = options.sa
        core_opt.publish = not options.gateway
        core_opt.fmi_settle_s = options.fmi_settle_s
        core_opt.sensor_sa = options.sensor_sa
        core_opt.accept_clear = options.accept_clear
        if options.address_claim:
            core_opt.claim_name = options.name or J1939Name(identity_number=default_identity())
        else:
            core_opt.claim_name = None
        self.status_writer = None
        if options.status_log is not None and core_opt.record:
            from sfdia.realtime.statuslog import StatusLogWriter

            # streamed to a temporary file beside the target in blocks, renamed at the end
            self.status_writer = StatusLogWriter(options.status_log)
            core_opt.recorder_sink = self.status_writer
            core_opt.recorder_chunk_rows = options.status_chunk_rows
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
        self._forwarded: dict[tuple[int, bytes], float] = {}  # gateway: sent on the EMS side
        self.loop_frames = 0  # gateway: forwarded frames seen again on the sensor side
        self.sample_latency = LatencyStats(deadline_s=self.period_s)
        self.forward_latency = LatencyStats(deadline_s=options.forward_deadline_s)
        self.forward_validated = LatencyStats(deadline_s=options.forward_deadline_s)
        self.frames_in = 0
        self.frames_back = 0  # gateway: EMS side -> sensor side
        self.frames_out = 0
        self.dropped = 0
        self.send_errors: collections.deque[str] = collections.deque(maxlen=20)
        self.recv_errors = 0
        self.recv_error_texts: collections.deque[str] = collections.deque(maxlen=5)
        self._recv_failing: dict[str, float] = {}  # side -> wall time of the first failure
        self.problems: list[str] = []
        self.scheme_error: str | None = None
        self.stop_event = threading.Event()
        self._threads: list[threading.Thread] = []
        self._inbox: collections.deque = collections.deque()
        self._nm_inbox: collections.deque = collections.deque()  # gateway: EMS-side claims
        self._wake = threading.Event()
        self._next_due = -math.inf
        self._t_first_frame: float | None = None
        self._t_last_frame: float | None = None
        self._wall_last_frame = 0.0
        self._wall0 = 0.0
        self._wall1: float | None = None
        self._lock = threading.Lock()  # sends on the EMS side come from two threads
        self._old_switch: float | None = None
        self._summary: RunSummary | None = None
        self.max_backlog = 0
        self._lat_buf: list[float] = []

    # --- control --------------------------------------------------------------------------------
    def start(self) -> None:
        if self._threads:
            return
        if self.opt.switch_interval_s:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.opt.switch_interval_s)
        if self.opt.warm_up:
            self.core.warm_up()  # numba compiles (or loads) the step now, not at sample 1
        self._wall0 = time.perf_counter()
        claim = [(time.time(), cid, d) for cid, d in self.core.start_claim(None)]
        if claim:  # J1939-81: the claim goes first; the core holds its traffic 250 ms
            self._send_own(claim)
        if self.opt.gateway:
            targets = [(self._forward_in, "sfdia-forward-in"), (self._forward_back, "sfdia-back"),
                       (self._scheme_worker, "sfdia-scheme")]
        else:
            targets = [(self._monitor_loop, "sfdia-monitor")]
        for fn, name in targets:
            th = threading.Thread(target=self._guard(fn), name=name, daemon=True)
            self._threads.append(th)
            th.start()

    def _guard(self, fn):
        def run() -> None:
            try:
                fn()
            except Exception as exc:  # an I/O thread died: report it and end the run cleanly
                self.problems.append(f"{threading.current_thread().name}: {type(exc).__name__}: "
                                     f"{exc}")
                self.stop_event.set()
        return run

    def stop(self) -> None:
        """Ask the run to end (safe from a signal handler)."""
        self.stop_event.set()
        self._wake.set()

    def alive(self) -> bool:
        return any(th.is_alive() for th in self._threads)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the run ended by itself or was stopped; True if it ended."""
        return self.stop_event.wait(timeout)

    def run(self) -> RunSummary:
        """Start, wait for the end (duration, stop, failure), finish."""
        self.start()
        try:
            while self.alive() and not self.stop_event.is_set():
                self.stop_event.wait(0.1)
        finally:
            summary = self.finish()
        return summary

    def finish(self) -> RunSummary:
        """Stop the threads, write the status log, close the buses; returns the summary."""
        if self._summary is not None:
            return self._summary
        self.stop()
        for th in self._threads:
            th.join(timeout=5.0)
        self._flush_latency()
        self._wall1 = time.perf_counter()
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
        path = None
        rows = 0
        rec = self.core.recorder
        summary = self.summary()
        sink = self.status_writer
        try:
            if sink is not None and rec is not None:
                if len(rec):
                    meta = {"source": "sfdia run", "mode": summary.mode,
                            "summary": jsonable(summary.as_dict(), strict=False),
                            "t0_bus": self.core.t_start}
                    notes = ["sfdia run status log: validated values, bus values, reasons, "
                             "residuals and decisions per scheme sample"]
                    rec.flush()
                    sink.close(notes=notes, meta=meta)
                    path = str(self.opt.status_log)
                    rows = len(rec)
                else:
                    self.problems.append("no scheme sample was run: status log not written")
        finally:  # the buses are closed even when the log cannot be written
            if sink is not None and not sink.closed:
                sink.abort()  # never a half-written file under the final name
            for b in self._own:
                try:
                    b.shutdown()
                except Exception as exc:
                    self.problems.append(f"closing the bus: {exc}")
        summary = self.summary()
        summary.status_log, summary.status_rows = path, rows
        self._summary = summary
        return summary

    # --- sending, end of run, failures -----------------------------------------------------------
    def _send(self, bus, frames: list[Frame]) -> None:
        import can

        for t, cid, data in frames:
            msg = can.Message(timestamp=t, arbitration_id=cid, is_extended_id=True, data=data)
            try:
                with self._lock:
                    bus.send(msg, timeout=self.opt.send_timeout_s)
                self.frames_out += 1
            except can.CanError as exc:
                self.dropped += 1
                self.send_errors.append(str(exc))

    def _send_own(self, frames: list[Frame]) -> None:
        """sfdia's own frames: on the bus (monitor); on the EMS side (gateway), except address
        claims, which go to both sides (the gateway is transparent: one address space)."""
        if not frames:
            return
        if not self.opt.gateway:
            self._send(self.bus, frames)
            return
        nm = [f for f in frames if is_network_management(f[1])]
        if nm:
            self._send(self.bus, nm)
        self._send(self.out_bus, frames)

    def _reached_end(self) -> bool:
        d = self.opt.duration_s
        t0, t1 = self._t_first_frame, self._t_last_frame
        return d is not None and t0 is not None and t1 is not None and t1 - t0 >= d - 1e-9

    def _silent_end(self) -> bool:
        """No frame at all yet: ``duration_s`` counts wall time (a dead bus still ends)."""
        d = self.opt.duration_s
        return (d is not None and self._t_first_frame is None
                and time.perf_counter() - self._wall0 >= d)

    def _alone_on_virtual(self) -> bool:
        """No frame yet, ``virtual_grace_s`` passed, and no other bus of this process on the
        virtual channel: nothing can ever arrive. Sets :attr:`fatal` with the reason."""
        g = self.opt.virtual_grace_s
        if (g is None or self._t_first_frame is not None
                or time.perf_counter() - self._wall0 < g):
            return False
        from sfdia.realtime.bus import virtual_peers

        if virtual_peers(self.bus) != 0:
            return False
        self.fatal = virtual_alone_message(self.opt.channel)
        self.problems.append(self.fatal)
        return True

    def _idle_end(self, t: float) -> bool:
        d, t0 = self.opt.duration_s, self._t_first_frame
        return d is not None and t0 is not None and t - t0 >= d - 1e-9

    def _scheme_failed(self, exc: BaseException) -> None:
        self.scheme_error = f"{type(exc).__name__}: {exc}"
        t = self.core.t_last
        where = f" at bus time {t - self.core.t_first:.3f} s" if t is not None and \
            self.core.t_first is not None else ""
        self.problems.append(f"the scheme raised{where}: {self.scheme_error}")

    def _idle_time(self) -> float | None:
        """Bus time estimated from the wall clock on a silent bus, or None."""
        lim = self.opt.idle_advance_s
        if lim is None or self._t_last_frame is None:
            return None
        quiet = time.perf_counter() - self._wall_last_frame
        return self._t_last_frame + quiet if quiet >= lim else None

    def _recv(self, bus, timeout: float, side: str):
        """``bus.recv``, riding out receive errors: each one is counted and kept for the summary
        and reads as "no frame" (a short pause, so a failing interface is not spun on); one
        that persists for ``recv_error_limit_s`` without a frame in between is raised, which
        ends the run with the reason among its problems."""
        import can

        try:
            msg = bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            now = time.perf_counter()
            self.recv_errors += 1
            self.recv_error_texts.append(f"{side}: {type(exc).__name__}: {exc}")
            since = self._recv_failing.setdefault(side, now)
            if now - since >= self.opt.recv_error_limit_s:
                raise can.CanError(f"receive on the {side} side failing for {now - since:.1f} s "
                                   f"({self.recv_errors} errors; last: {exc})") from exc
            self.stop_event.wait(min(timeout, 0.01))
            return None
        if self._recv_failing:
            self._recv_failing.pop(side, None)
        return msg

    # --- monitor mode ---------------------------------------------------------------------------
    def _monitor_loop(self) -> None:
        core, bus = self.core, self.bus
        timeout = self.opt.recv_timeout_s
        while not self.stop_event.is_set():
            msg = self._recv(bus, timeout, "bus")
            w = time.perf_counter()
            if msg is None:
                if self._silent_end() or self._alone_on_virtual():
                    break
                t = self._idle_time()
                if t is not None:
                    n0 = core.steps
                    try:
                        out = core.advance(t)
                    except Exception as exc:
                        self._scheme_failed(exc)
                        break
                    self._send_own(out)
                    self._count_latency(core.steps - n0, w)
                    if self._idle_end(t):
                        break
                continue
            self.frames_in += 1
            self._t_last_frame, self._wall_last_frame = float(msg.timestamp), w
            if self._t_first_frame is None:
                self._t_first_frame = self._t_last_frame
            n0 = core.steps
            try:
                out = core.feed_message(msg)
            except Exception as exc:
                self._scheme_failed(exc)
                break
            if out:
                self._send_own(out)
            self._count_latency(core.steps - n0, w)
            if self._reached_end():
                break
        self.stop_event.set()

    def _count_latency(self, n: int, w: float) -> None:
        if n > 0:
            lat = time.perf_counter() - w
            self._lat_buf.extend([lat] * n)
            if len(self._lat_buf) >= 64:  # histogram updates in batches
                self._flush_latency()

    def _flush_latency(self) -> None:
        """Buffered sample latencies into the statistics (from the scheme's thread, or after
        the threads ended)."""
        buf, self._lat_buf = self._lat_buf, []
        self.sample_latency.add_many(buf)
        self.core.flush_stats()

    # --- gateway mode ---------------------------------------------------------------------------
    def _forward_in(self) -> None:
        import can

        src, dst, rw = self.bus, self.out_bus, self.rewriter
        timeout = self.opt.recv_timeout_s
        # latencies in batches: a histogram update per frame would cost more than the forwarding
        buf_all: list[float] = []
        buf_val: list[float] = []
        loop_window, fwd = self.opt.loop_window_s, self._forwarded
        loop_t0, loop_n0, loop_in0 = time.perf_counter(), 0, 0
        while not self.stop_event.is_set():
            msg = self._recv(src, timeout, "sensor")
            if msg is None:
                self._wake.set()  # let the scheme thread advance a silent bus
                if self._silent_end() or self._alone_on_virtual():
                    self.stop_event.set()
                continue
            w = time.perf_counter()
            self.frames_in += 1
            t = float(msg.timestamp)
            key = (msg.arbitration_id, bytes(msg.data))
            sent = fwd.get(key)
            if sent is not None and w - sent < loop_window:
                self.loop_frames += 1  # a frame we forwarded, back on the sensor side
            if w - loop_t0 >= 1.0:  # once a second: a loop? and forget old forwards
                n, m = self.loop_frames - loop_n0, self.frames_in - loop_in0
                if n > self.opt.loop_limit and 2 * n > m:
                    self.fatal = (
                        f"the gateway's sensor side ({self.opt.interface}:{self.opt.channel}) "
                        f"receives the frames it forwards to the EMS side ({n} of {m} frames in "
                        f"the last second): the two channels are one bus, or connected (a "
                        f"bridge, a loop-back, another gateway); stopped instead of forwarding "
                        f"them again and again. A gateway needs two separate buses")
                    self.problems.append(self.fatal)
                    self.stop_event.set()
                    break
                loop_t0, loop_n0, loop_in0 = w, self.loop_frames, self.frames_in
                old = [k for k, v in fwd.items() if w - v >= loop_window]
                for k in old:
                    del fwd[k]
            validated = False
            out = msg
            if msg.is_extended_id and not msg.is_remote_frame and not msg.is_error_frame:
                cid = msg.arbitration_id
                if rw.carries(cid):
                    validated = True
                    data = bytes(msg.data)
                    new = rw.rewrite(t, cid, data)
                    if new is not data:
                        out = can.Message(timestamp=msg.timestamp, arbitration_id=cid,
                                          is_extended_id=True, data=new)
            if not msg.is_error_frame:  # error frames are a bus condition, not traffic
                try:
                    with self._lock:
                        dst.send(out, timeout=self.opt.send_timeout_s)
                    self.frames_out += 1
                    fwd[key if out is msg else (cid, bytes(out.data))] = w
                except can.CanError as exc:
                    self.dropped += 1
                    self.send_errors.append(str(exc))
            lat = time.perf_counter() - w
            buf_all.append(lat)
            if validated:
                buf_val.append(lat)
            if len(buf_all) >= 256:
                self.forward_latency.add_many(buf_all)
                self.forward_validated.add_many(buf_val)
                buf_all.clear()
                buf_val.clear()
            self._t_last_frame, self._wall_last_frame = t, w
            if self._t_first_frame is None:
                self._t_first_frame = t
            self._inbox.append(msg)
            n = len(self._inbox)
            if n > self.max_backlog:
                self.max_backlog = n
            if t >= self._next_due:
                self._wake.set()
            if self._reached_end():
                self.stop_event.set()
        self.forward_latency.add_many(buf_all)
        self.forward_validated.add_many(buf_val)
        self._wake.set()

    def _forward_back(self) -> None:
        import can

        src, dst = self.out_bus, self.bus
        while not self.stop_event.is_set():
            msg = self._recv(src, self.opt.recv_timeout_s, "EMS")
            if msg is None or msg.is_error_frame:
                continue
            if msg.is_extended_id and is_network_management(msg.arbitration_id):
                self._nm_inbox.append(msg)  # claims on the EMS side count for our address
                self._wake.set()
            try:
                dst.send(msg, timeout=self.opt.send_timeout_s)
                self.frames_back += 1
            except can.CanError as exc:
                self.dropped += 1
                self.send_errors.append(str(exc))

    def _scheme_worker(self) -> None:
        core, rw, box = self.core, self.rewriter, self._inbox
        failed = False
        while True:
            stopping = self.stop_event.is_set()
            self._wake.wait(self.opt.recv_timeout_s)
            self._wake.clear()
            w = time.perf_counter()
            while self._nm_inbox:
                m = self._nm_inbox.popleft()
                if not failed:
                    self._send_own(core.feed_network(float(m.timestamp), m.arbitration_id,
                                                     bytes(m.data)))
            while box:
                msg = box.popleft()
                if failed:
                    continue
                n0 = core.steps
                try:
                    out = core.feed_message(msg)
                except Exception as exc:  # fail open: the forwarder passes frames unchanged
                    failed = True
                    rw.failed = f"{type(exc).__name__}: {exc}"
                    self._scheme_failed(exc)
                    continue
                if core.steps != n0:
                    rw.snapshot = core.snapshot
                if out:
                    self._send_own(out)
                self._count_latency(core.steps - n0, w)
            if not failed:
                nt = core.clock.next_time()
                self._next_due = nt if nt is not None else -math.inf
                t = self._idle_time()
                if t is not None:
                    try:
                        out = core.advance(t)
                    except Exception as exc:
                        failed = True
                        rw.failed = f"{type(exc).__name__}: {exc}"
                        self._scheme_failed(exc)
                        out = []
                    rw.snapshot = core.snapshot
                    self._send_own(out)
            if core.claimer is not None:
                if core.claimer.lost and rw.suspended is None:
                    rw.suspended = "no J1939 address (cannot claim)"
                elif not core.claimer.lost and rw.suspended is not None:
                    rw.suspended = None  # an address again (commanded): rewriting resumes
            if stopping and not box:
                break

    # --- figures --------------------------------------------------------------------------------
    def summary(self) -> RunSummary:
        c = self.core
        t0, t1 = self._t_first_frame, self._t_last_frame
        bus_s = (t1 - t0) if t0 is not None and t1 is not None else 0.0
        wall = (self._wall1 or time.perf_counter()) - self._wall0 if self._wall0 else 0.0
        counters = {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "decode_errors": c.decode_errors,
            "dropped": self.dropped,
            "deadline_overruns": self.sample_latency.overruns,
            "non_j1939_frames": c.counters.extra.get("non-J1939 frames", 0),
            "dm1_messages": c.dm1.sent_messages,
        }
        if c.claimer is not None and not self.opt.gateway:
            counters["samples_without_address"] = c.suppressed  # own groups held back
        if self.opt.gateway:
            rw = self.rewriter
            counters.update({"frames_back": self.frames_back, "rewritten": rw.rewritten,
                             "passthrough_failopen": rw.passthrough,
                             "passthrough_before_start": rw.before_start,
                             "rewrite_errors": rw.errors, "forward_overruns":
                             self.forward_latency.overruns, "max_backlog": self.max_backlog})
        counters["receive_errors"] = self.recv_errors
        if c.hand_back_samples:
            counters["hand_back_samples"] = c.hand_back_samples
        echoes = sum(getattr(b, "echoes", 0) for b in {id(self.bus): self.bus,
                                                        id(self.out_bus): self.out_bus}.values()
                     if b is not None)
        if echoes:
            counters["own_echoes_dropped"] = echoes
        if self.opt.gateway and self.loop_frames:
            counters["looped_frames"] = self.loop_frames
        problems = list(self.problems)
        if self.recv_errors:
            problems.append(f"{self.recv_errors} receive error(s) on the bus, retried; last: "
                            f"{self.recv_error_texts[-1]}")
        if self.send_errors:
            problems.append(f"{self.dropped} frame(s) could not be sent; last: "
                            f"{self.send_errors[-1]}")
        if c.clock.skipped:
            problems.append(f"{c.clock.skipped} sample(s) skipped: the loop fell behind")
        if self.opt.gateway and self.rewriter.passthrough:
            why = (f"sfdia has {self.rewriter.suspended}" if self.rewriter.suspended else
                   f"the scheme's output was stale (> {self.stale_s * 1e3:.0f} ms) or failed")
            problems.append(f"{self.rewriter.passthrough} frame(s) forwarded unchanged because "
                            f"{why}")
        if self._t_first_frame is None and self._wall0 and self.fatal is None:
            from sfdia.realtime.bus import virtual_peers

            problems.append("no frame received on the bus" + (
                " (a virtual bus: only buses of this process can send to it)"
                if virtual_peers(self.bus) is not None else ""))
        problems += c.sampler.sender_problems()
        cl = c.claimer
        if cl is not None and cl.lost:
            problems.append(
                f"no J1939 address: the claim of {cl.preferred:#04x} was lost and no other "
                "could be claimed; Cannot Claim sent, sfdia sends nothing of its own (no "
                "validated values, no DM1)" + ("; frames are forwarded unchanged (fail open)"
                                               if self.opt.gateway else
                                               "; decoding and the status log go on"))
        if cl is not None and cl.same_name_claims:
            problems.append(f"{cl.same_name_claims} address claim(s) for our address with our own "
                            "NAME: another node with the same NAME? (set --name-identity)")
        not_on_bus = c.smap.not_on_bus
        if not_on_bus:
            problems.append(f"sensors without a J1939 SPN, never on the bus: "
                            f"{', '.join(not_on_bus)}")
        snap = c.snapshot
        return RunSummary(
            mode="gateway" if self.opt.gateway else "monitor",
            bus_s=bus_s, wall_s=wall, steps=c.steps, skipped=c.clock.skipped,
            waiting=c.waiting_samples,
            sample_latency=self.sample_latency.summary(), compute=c.compute.summary(),
            forward_latency=self.forward_latency.summary() if self.opt.gateway else None,
            forward_validated=self.forward_validated.summary() if self.opt.gateway else None,
            counters=counters, dtcs_ever=c.ever_dtcs(),
            dtcs_active=list(snap.dtcs) if snap is not None else [],
            dtc_events=list(c.dtc_events), decode_breakdown=c.error_breakdown(),
            problems=problems, scheme_error=self.scheme_error, status_log=None, t0=c.t_start,
            address=cl.summary() if cl is not None else None,
            service_events=list(c.service_events),
        )


__all__ = ["STATUS_SUFFIXES", "RunOptions", "RunSummary", "Runner"]
