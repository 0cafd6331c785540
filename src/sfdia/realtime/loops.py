"""The loops of ``sfdia run``: the monitor's one thread, the gateway's three (see
:mod:`sfdia.realtime.run` for what each does and when a run ends).

The pieces they share:

* :class:`BusClock`: the run's bus time as the receiving thread sees it (first and latest frame,
  the wall time of the latest), the end of the run (``duration_s`` of bus time, or of wall time
  on a bus that stays silent) and the bus time a silent bus has reached (``idle_advance_s``);
* :class:`CoreDriver`: the validation core as one thread drives it: frames in, the core's own
  frames out (through the run's send), the sample latency of every step counted (receiving the
  frame that made a sample due → its frames sent), a raise reported once (``scheme_error``);
* the ports (:class:`~sfdia.realtime.port.BusPort`): every send counted under the port's lock,
  every receive counted by the receiving thread, receive errors ridden out.

State is owned by one thread each (named where it is kept) or bumped under a lock (a port's send
counters); the summary and the live view read it from another thread.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sfdia.j1939.address import is_network_management
from sfdia.realtime.stats import LatencyStats

if TYPE_CHECKING:
    from sfdia.realtime.gateway import GatewayRewriter
    from sfdia.realtime.monitor import Frame, ValidationCore
    from sfdia.realtime.port import BusPort

#: sample latencies are added to their histogram in batches of this many (cheaper per sample)
LATENCY_BATCH = 64
#: forward latencies likewise (a histogram update per frame costs more than the forwarding)
FORWARD_BATCH = 256


class BusClock:
    """Bus time seen by the receiving thread (the only writer); see the module docstring."""

    def __init__(self, duration_s: float | None, idle_advance_s: float | None) -> None:
        self.duration_s = duration_s
        self.idle_advance_s = idle_advance_s
        self.wall0 = 0.0  # perf_counter at the start of the run
        self.first: float | None = None  # bus time of the first frame
        # (bus time, perf_counter) of the latest frame, replaced as one: never half updated
        self.latest: tuple[float, float] | None = None

    def heard(self, t: float, w: float) -> None:
        if self.first is None:
            self.first = t
        self.latest = (t, w)

    @property
    def span_s(self) -> float:
        """Bus time from the first frame to the latest."""
        last = self.latest
        return last[0] - self.first if self.first is not None and last is not None else 0.0

    def reached_end(self) -> bool:
        d = self.duration_s
        return d is not None and self.first is not None and self.span_s >= d - 1e-9

    def silent_end(self, now: float) -> bool:
        """No frame at all yet: ``duration_s`` counts wall time (a dead bus still ends)."""
        d = self.duration_s
        return d is not None and self.first is None and now - self.wall0 >= d

    def idle_time(self, now: float) -> float | None:
        """Bus time estimated from the wall clock on a silent bus, or None."""
        lim, last = self.idle_advance_s, self.latest
        if lim is None or last is None:
            return None
        quiet = now - last[1]
        return last[0] + quiet if quiet >= lim else None

    def idle_end(self, t: float) -> bool:
        d, t0 = self.duration_s, self.first
        return d is not None and t0 is not None and t - t0 >= d - 1e-9


class CoreDriver:
    """The validation core driven by one thread (see the module docstring). ``send``: puts the
    core's frames on the bus; ``report``: adds a problem to the run's; ``now``: the wall clock
    latencies are measured with (the run's)."""

    def __init__(self, core: ValidationCore, send: Callable[[list[Frame]], None],
                 report: Callable[[str], None],
                 now: Callable[[], float] = time.perf_counter) -> None:
        self.core = core
        self.now = now
        self.send = send
        self.report = report
        self.sample_latency = LatencyStats(deadline_s=core.period_s)
        self.error: str | None = None  # the scheme's raise, once
        self._lat: list[float] = []

    def feed(self, msg, w: float) -> bool:
        """One received message (``w``: perf_counter at its reception); False if the scheme
        raised (reported; the caller stops feeding)."""
        return self._drive(self.core.feed_message, msg, w)

    def advance(self, t: float, w: float) -> bool:
        """Bus time ``t`` reached on a silent bus; False if the scheme raised."""
        return self._drive(self.core.advance, t, w)

    def _drive(self, fn, arg, w: float) -> bool:
        """``fn(arg)`` on the core: its frames sent, its new samples counted; False if it raised."""
        n0 = self.core.steps
        try:
            out = fn(arg)
        except Exception as exc:
            self.failed(exc)
            return False
        if out:
            self.send(out)
        self.count(self.core.steps - n0, w)
        return True

    def failed(self, exc: BaseException) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        c = self.core
        where = (f" at bus time {c.t_last - c.t_first:.3f} s"
                 if c.t_last is not None and c.t_first is not None else "")
        self.report(f"the scheme raised{where}: {self.error}")

    def count(self, n: int, w: float) -> None:
        """``n`` samples stepped for the frame received at ``w``: their latency now."""
        if n > 0:
            lat = self.now() - w
            self._lat.extend([lat] * n)
            if len(self._lat) >= LATENCY_BATCH:
                self.flush()

    def flush(self) -> None:
        """Buffered latencies into the statistics (from the driving thread, or after it
        ended)."""
        buf, self._lat = self._lat, []
        self.sample_latency.add_many(buf)
        self.core.flush_stats()


def monitor_loop(driver: CoreDriver, port: BusPort, clock: BusClock, stop: threading.Event, recv_timeout_s: float,
                 nothing_to_hear: Callable[[], bool]) -> None:
    now = driver.now
    """Monitor mode, one thread: every frame into the core, its frames out on the same bus.
    ``nothing_to_hear()``: True when the run must end before any frame (``duration_s`` of wall
    time on a dead bus, a virtual bus alone on its channel)."""
    while not stop.is_set():
        msg = port.recv(recv_timeout_s)
        w = now()
        if msg is None:
            if nothing_to_hear():
                break
            t = clock.idle_time(now())
            if t is not None:
                if not driver.advance(t, w) or clock.idle_end(t):
                    break
            continue
        clock.heard(float(msg.timestamp), w)
        if not driver.feed(msg, w) or clock.reached_end():
            break
    stop.set()


@dataclass(frozen=True)
class GatewayTiming:
    """The gateway's waits and limits (the ``RunOptions`` of the same names)."""

    recv_timeout_s: float
    forward_deadline_s: float
    loop_window_s: float  # a forwarded frame seen again within this long came back
    loop_limit: int  # more of those in a second (and over half the frames): one bus, stop


class GatewayLoop:
    """Gateway mode: the three threads :meth:`forward_in`, :meth:`forward_back` and
    :meth:`scheme` (see :mod:`sfdia.realtime.run`). ``sensor`` / ``ems``: the ports of the two
    sides; the driver's ``send`` puts sfdia's own frames out (claims to both sides, the rest to
    the EMS side). ``nothing_to_hear()``: True when the run must end before any frame;
    ``looped(n, m)``: called when ``n`` of the ``m`` frames of the last second came back."""

    def __init__(self, driver: CoreDriver, rewriter: GatewayRewriter, sensor: BusPort,
                 ems: BusPort, clock: BusClock, stop: threading.Event,
                 timing: GatewayTiming, *, nothing_to_hear: Callable[[], bool],
                 looped: Callable[[int, int], None]) -> None:
        self.driver, self.rewriter = driver, rewriter
        self.sensor, self.ems = sensor, ems
        self.clock, self.stop = clock, stop
        self.recv_timeout_s = timing.recv_timeout_s
        self.loop_window_s, self.loop_limit = timing.loop_window_s, timing.loop_limit
        self.nothing_to_hear, self.looped = nothing_to_hear, looped
        self.forward_latency = LatencyStats(deadline_s=timing.forward_deadline_s)
        self.forward_validated = LatencyStats(deadline_s=timing.forward_deadline_s)
        # forward_in -> scheme: frames (the scheme's copy) and EMS-side claims (forward_back)
        self.inbox: collections.deque = collections.deque()
        self.nm_inbox: collections.deque = collections.deque()
        self.wake = threading.Event()
        self.next_due = -math.inf  # owned by the scheme thread: the next sample instant
        self.loop_frames = 0  # owned by forward_in: forwarded frames seen again on its side
        self.max_backlog = 0  # owned by forward_in
        self._forwarded: dict[tuple[int, bytes], float] = {}  # owned by forward_in

    # --- sensor side -> EMS side ----------------------------------------------------------------
    def forward_in(self) -> None:
        """Receive a sensor-side frame, rewrite it, send it on, queue the original (see the
        module docstring of :mod:`sfdia.realtime.run`)."""
        import can

        rw, src, fwd = self.rewriter, self.sensor, self._forwarded
        now = self.driver.now
        buf_all: list[float] = []
        buf_val: list[float] = []
        window = self.loop_window_s
        loop_t0, loop_n0, loop_in0 = now(), 0, 0
        while not self.stop.is_set():
            msg = src.recv(self.recv_timeout_s)
            if msg is None:
                self.wake.set()  # let the scheme thread advance a silent bus
                if self.nothing_to_hear():
                    self.stop.set()
                continue
            w = now()
            frames_in = src.received  # counted by src.recv, in this thread
            t = float(msg.timestamp)
            key = (msg.arbitration_id, bytes(msg.data))
            sent = fwd.get(key)
            if sent is not None and w - sent < window:
                self.loop_frames += 1  # a frame we forwarded, back on the sensor side
            if w - loop_t0 >= 1.0:  # once a second: a loop? and forget old forwards
                n, m = self.loop_frames - loop_n0, frames_in - loop_in0
                if n > self.loop_limit and 2 * n > m:
                    self.looped(n, m)
                    break
                loop_t0, loop_n0, loop_in0 = w, self.loop_frames, frames_in
                for k in [k for k, v in fwd.items() if w - v >= window]:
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
            # error frames are a bus condition, not traffic
            if not msg.is_error_frame and self.ems.send(out):
                fwd[key if out is msg else (cid, bytes(out.data))] = w
            lat = now() - w
            buf_all.append(lat)
            if validated:
                buf_val.append(lat)
            if len(buf_all) >= FORWARD_BATCH:
                self.forward_latency.add_many(buf_all)
                self.forward_validated.add_many(buf_val)
                buf_all.clear()
                buf_val.clear()
            self.clock.heard(t, w)
            self.inbox.append(msg)
            n = len(self.inbox)
            if n > self.max_backlog:
                self.max_backlog = n
            if t >= self.next_due:
                self.wake.set()
            if self.clock.reached_end():
                self.stop.set()
        self.forward_latency.add_many(buf_all)
        self.forward_validated.add_many(buf_val)
        self.wake.set()

    # --- EMS side -> sensor side ----------------------------------------------------------------
    def forward_back(self) -> None:
        """EMS-side frames back to the sensor side, unchanged; claims also to the scheme."""
        src, dst = self.ems, self.sensor
        while not self.stop.is_set():
            msg = src.recv(self.recv_timeout_s)
            if msg is None or msg.is_error_frame:
                continue
            if msg.is_extended_id and is_network_management(msg.arbitration_id):
                self.nm_inbox.append(msg)  # claims on the EMS side count for our address
                self.wake.set()
            dst.send(msg, "frames_back")

    # --- the scheme -----------------------------------------------------------------------------
    def scheme(self) -> None:
        """Drain the queues into the core; publish the snapshot for the rewrite. A raise fails
        open: the forwarder passes frames unchanged from then on."""
        driver, core, rw, box = self.driver, self.driver.core, self.rewriter, self.inbox
        now = driver.now
        failed = False

        def fail_open(exc: BaseException) -> None:
            nonlocal failed
            failed = True
            rw.failed = f"{type(exc).__name__}: {exc}"
            driver.failed(exc)

        while True:
            stopping = self.stop.is_set()
            self.wake.wait(self.recv_timeout_s)
            self.wake.clear()
            w = now()
            while self.nm_inbox:
                m = self.nm_inbox.popleft()
                if not failed:
                    driver.send(core.feed_network(float(m.timestamp), m.arbitration_id,
                                                  bytes(m.data)))
            while box:
                msg = box.popleft()
                if failed:
                    continue
                n0 = core.steps
                try:
                    out = core.feed_message(msg)
                except Exception as exc:
                    fail_open(exc)
                    continue
                if core.steps != n0:
                    rw.snapshot = core.snapshot
                if out:
                    driver.send(out)
                driver.count(core.steps - n0, w)
            if not failed:
                nt = core.next_due()
                self.next_due = nt if nt is not None else -math.inf
                t = self.clock.idle_time(now())
                if t is not None:
                    try:
                        out = core.advance(t)
                    except Exception as exc:
                        fail_open(exc)
                        out = []
                    rw.snapshot = core.snapshot
                    driver.send(out)
            lost = core.address_lost
            if lost and rw.suspended is None:
                rw.suspended = "no J1939 address (cannot claim)"
            elif not lost and rw.suspended is not None:
                rw.suspended = None  # an address again (commanded): rewriting resumes
            if stopping and not box:
                break


__all__ = ["BusClock", "CoreDriver", "GatewayLoop", "GatewayTiming", "monitor_loop"]
