"""``sfdia run --obd``: the scheme live on a car's OBD-II port (monitor only).

Two threads:

* *poll*: asks the configuration's PIDs over and over, as fast as the car answers (each request
  waits for its answers; up to six PIDs per request on CAN, one through an ELM327), grouped by the
  ECU that supports them, and keeps the latest value of each sensor with the time it arrived;
* *scheme*: at the instants t₀ + k / ``step_hz`` of the wall clock, builds the sample from the
  latest values (a value older than ``stale_s`` is missing: a monitored sensor is accommodated, a
  trusted one held by the scheme) and steps the scheme with scheme time k / rate (so a model
  trained on a logger's rows keeps its per-row dynamics whatever ``step_hz`` is).

Before the threads start: the compiled scheme step is warmed up on a throwaway copy, the ECUs'
supported-PID bitmaps are read (a configured PID that no ECU supports is an error naming it) and
the scheme waits until every sensor has answered once (at most ``start_timeout_s``).

Figures (:class:`ObdSummary`): requests sent, answered, timed out (an ECU that supports a PID
asked and did not answer within P2), negative and malformed answers, per PID the answers, the
rate (Hz) and the misses; the *response latency* (request sent → its values decoded and in the
scheme's input), the *sample latency* (sample instant → validated output; deadline: the step
period), the *age* of the values a sample used; the *end-to-end latency* of a sample, the response latency
of its slowest value plus the time from the sample instant to the validated output (what sfdia
and the car add between a request and the validated value; the value's wait for the next sample
instant, at most one polling cycle, is its age); accommodation episodes with their times. Nothing
is sent to the car but service 01 requests: no gateway on a diagnostic port.

The run's threads, stop, status log and end are those of the J1939 run
(:class:`~sfdia.realtime.liverun.LiveRun`); a failing link is ridden out as a failing bus is
(:class:`~sfdia.realtime.port.FailureStreak`). The terminal view is the command line's
(``sfdia.cli.run_obd``).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.j1939.codec import Reason
from sfdia.obd import pids as P
from sfdia.obd.link import decode_values
from sfdia.provenance import jsonable
from sfdia.rates import OBD_STEP_RATE, check_rate
from sfdia.realtime.liverun import LiveRun
from sfdia.realtime.monitor import StatusRecorder
from sfdia.realtime.port import FailureStreak
from sfdia.realtime.stats import LatencyStats
from sfdia.realtime.statuslog import SUFFIXES as STATUS_SUFFIXES
from sfdia.realtime.statuslog import StatusLogWriter, check_status_log
from sfdia.scheme import Scheme


@dataclass
class ObdOptions:
    """Options of a live OBD-II run (the ``sfdia run --obd`` flags)."""

    step_hz: float | None = None  # scheme steps per second of wall time; default: scheme rate
    duration_s: float | None = None  # wall time of stepping
    status_log: Path | None = None
    stale_s: float = 5.0  # a value older than this is missing (the car stopped answering it)
    start_timeout_s: float = 10.0  # wait this long for every sensor's first answer
    discover_wait_s: float = 0.2  # answers to the supported-PID requests
    warm_up: bool = True
    max_pids: int | None = None  # per request (default: what the link allows)
    status_chunk_rows: int = 4096
    max_catchup: int = 5  # samples behind before the oldest are skipped
    switch_interval_s: float | None = 0.0005
    link_error_limit_s: float = 2.0  # a link failing this long without an answer ends the run

    def check(self) -> None:
        """One :class:`~sfdia.errors.ConfigError` naming the first bad option (its keyword)."""
        if self.step_hz is not None:
            check_rate(self.step_hz, param="step_hz", limit=OBD_STEP_RATE)
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ConfigError(f"expected a positive number, got {self.duration_s}",
                              param="duration_s")
        if not (math.isfinite(self.stale_s) and self.stale_s > 0):
            raise ConfigError(f"expected a positive number of seconds, got {self.stale_s}",
                              param="stale_s")
        if self.max_pids is not None and not 1 <= self.max_pids <= P.MAX_PIDS_PER_REQUEST:
            raise ConfigError(f"expected 1..{P.MAX_PIDS_PER_REQUEST}, got {self.max_pids}",
                              param="max_pids")
        if self.status_log is not None:
            check_status_log(self.status_log)


@dataclass
class ObdSummary:
    """Figures of a finished OBD-II run."""

    link: str
    wall_s: float
    poll_s: float
    steps: int
    skipped: int
    requests: int
    answered: int
    timeouts: int
    negative: int
    malformed: int
    late: int
    pids: dict[str, dict[str, Any]]  # sensor -> pid, answers, rate_hz, missed
    response_latency: dict[str, Any]
    sample_latency: dict[str, Any]
    value_age: dict[str, Any]
    end_to_end: dict[str, Any]
    compute: dict[str, Any]
    accommodation_events: list[tuple[float, str, str]]  # (scheme time, sensor, "on"/"off")
    ecus: dict[str, list[str]]
    problems: list[str]
    status_log: str | None = None
    status_rows: int = 0

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class _Snapshot:
    """What the live view shows: the latest sample and decisions (replaced, never mutated)."""

    def __init__(self, t: float, S: np.ndarray, reasons: np.ndarray, V: np.ndarray, st) -> None:
        self.t, self.S, self.reasons, self.V, self.status = t, S, reasons, V, st


class _Sample:
    def __init__(self, values: np.ndarray, reasons: np.ndarray) -> None:
        self.values, self.reasons = values, reasons


class _CoreView:
    """The attributes :class:`~sfdia.realtime.monitor.StatusRecorder` reads of its core."""

    def __init__(self, scheme: Scheme) -> None:
        self.config = scheme.model.config
        self.monitored = list(self.config.monitored)
        self.t_start: float | None = None


class ObdRunner(LiveRun):
    """A live OBD-II run of ``scheme`` through ``link`` (:class:`~sfdia.obd.link.CanObdLink` or
    :class:`~sfdia.obd.link.ElmObdLink`); see the module docstring. The link stays the
    caller's (closed by :meth:`finish` only with ``own_link``).

    Counters are owned by one thread each: the request figures (``requests``, ``answers``, …)
    by the poll thread, the sample figures (``steps``, ``skipped``, latencies) by the step
    thread; the latest values are handed between them under a lock."""

    def __init__(self, scheme: Scheme, link, options: ObdOptions | None = None, *,
                 own_link: bool = False) -> None:
        self.opt = options or ObdOptions()
        self.opt.check()
        super().__init__(self.opt.switch_interval_s)
        self.scheme = scheme
        # OBD-II answers are quantised (J1979 scaling): see ValidationCore on the stuck-at check
        self.stuck_check_off = scheme.disable_stuck_check(scheme.thresholds.stuck_on_continuous())
        self.link = link
        self.own_link = own_link
        cfg = scheme.model.config
        self.names = list(cfg.names)
        self.pid_of = P.pids_for_config(cfg)
        self.step_hz = float(self.opt.step_hz or scheme.rate_hz)
        self.period_s = 1.0 / self.step_hz
        m = len(self.names)
        self._col = {n: i for i, n in enumerate(self.names)}
        self._val = np.full(m, np.nan)
        self._t_val = np.full(m, -np.inf)  # perf_counter of the answer
        self._lat_of = np.full(m, np.nan)  # response latency of the request that brought it
        self._lat_used = self._lat_of
        self._lock = threading.Lock()
        self.response_latency = LatencyStats(deadline_s=0.050)
        self.sample_latency = LatencyStats(deadline_s=self.period_s)
        self.value_age = LatencyStats()
        self.end_to_end = LatencyStats(deadline_s=0.050)
        self.compute = LatencyStats(deadline_s=self.period_s)
        self.requests = self.answered = self.timeouts = self.negative = self.malformed = 0
        self.answers = dict.fromkeys(self.names, 0)
        self.missed = dict.fromkeys(self.names, 0)
        self.steps = self.skipped = 0
        self.acc_events: list[tuple[float, str, str]] = []
        self.snapshot: _Snapshot | None = None
        self.groups: list[list[int]] = []
        self._pid_names: dict[int, list[str]] = {}
        for n, p in self.pid_of.items():
            self._pid_names.setdefault(p.pid, []).append(n)
        self._wall0 = self._wall1 = 0.0
        self._poll0: float | None = None
        self._poll1: float | None = None
        self._summary: ObdSummary | None = None
        self.view = _CoreView(scheme)
        self.status_writer = None
        self.recorder = None
        if self.opt.status_log is not None:
            self.status_writer = StatusLogWriter(self.opt.status_log)
            self.recorder = StatusRecorder(self.view, sink=self.status_writer,
                                           chunk_rows=self.opt.status_chunk_rows)

    # --- start-up -------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """The compiled scheme step once on a throwaway copy (numba compiles at the first call)."""
        import copy

        scratch = copy.deepcopy(self.scheme)
        x = np.array([0.5 * (s.lo + s.hi) for s in self.scheme.model.config.sensors])
        for k in range(2):
            scratch.step(x, k / scratch.rate_hz)

    def _plan(self) -> None:
        """Discovery: who supports what; the request groups (per ECU, up to ``max_pids``)."""
        sup = self.link.discover(self.opt.discover_wait_s)
        if not any(sup.values()):
            raise ConfigError(f"no ECU answered the supported-PID request (service 01 PID 0x00) "
                              f"through {self.link.name}: ignition on, the adapter on the OBD "
                              "connector, the right channel and bit rate (500 kbit/s on most "
                              "cars)?")
        owner = self.link.owner
        lost = [f"{n} (PID {p.pid:#04x})" for n, p in self.pid_of.items() if p.pid not in owner]
        if lost:
            raise ConfigError(f"the vehicle does not support PID(s) the configuration needs: "
                              f"{', '.join(lost)} (supported: "
                              f"{', '.join(f'{q:#04x}' for q in sorted(owner))})")
        k = self.opt.max_pids or self.link.max_pids
        by_ecu: dict[int, list[int]] = {}
        for p in sorted(self._pid_names):
            by_ecu.setdefault(owner[p], []).append(p)
        self.groups = [ps[i:i + k] for ps in by_ecu.values() for i in range(0, len(ps), k)]
        self.ecus = {f"{rid:#05x}": [f"{p:#04x}" for p in sorted(s)] for rid, s in sup.items()}

    def start(self) -> None:
        if self._threads:
            return
        if self.opt.warm_up:
            self.warm_up()
        self._plan()
        self._set_switch_interval()
        self._wall0 = time.perf_counter()
        self._start_threads([(self._poll_loop, "sfdia-obd-poll"),
                             (self._step_loop, "sfdia-obd-step")])

    @property
    def poll_s(self) -> float:
        """Seconds of polling so far (or of the whole run once it ended)."""
        if self._poll0 is None:
            return 0.0
        return (self._poll1 or self._wall1 or time.perf_counter()) - self._poll0

    # --- polling --------------------------------------------------------------------------------
    def _poll_loop(self) -> None:
        failing = FailureStreak(self.opt.link_error_limit_s)
        self._poll0 = time.perf_counter()
        while not self.stop_event.is_set():
            for pids in self.groups:
                if self.stop_event.is_set():
                    break
                try:
                    res = self.link.query(pids)
                except Exception as exc:  # a bus / adapter error: counted, retried
                    self.problems.append(f"query {[hex(p) for p in pids]}: "
                                         f"{type(exc).__name__}: {exc}")
                    if failing.over(time.perf_counter()):
                        self.fatal = (f"the OBD-II link keeps failing ({type(exc).__name__}: "
                                      f"{exc})")
                        self.stop_event.set()
                        return
                    self.stop_event.wait(0.01)
                    continue
                failing.ok()
                self._store(res)
        self._poll1 = time.perf_counter()

    def _store(self, res) -> None:
        decoded = decode_values({n: self.pid_of[n] for p in res.pids
                                 for n in self._pid_names.get(p, [])}, res.values)
        done = time.perf_counter()
        lat = done - res.t_sent
        with self._lock:
            for name, v in decoded.items():
                c = self._col[name]
                self._val[c] = v
                self._t_val[c] = done
                self._lat_of[c] = lat
        self.requests += 1
        if res.values:
            self.answered += 1
            self.response_latency.add(lat)
        self.timeouts += res.timeouts
        self.negative += len(res.negative)
        self.malformed += len(res.errors)
        for name in decoded:
            self.answers[name] += 1
        for p in res.missing:
            for name in self._pid_names.get(p, []):
                self.missed[name] += 1

    # --- the scheme -----------------------------------------------------------------------------
    def _sample(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            v = self._val.copy()
            age = now - self._t_val
            self._lat_used = self._lat_of.copy()
        reasons = np.zeros(len(v), dtype=np.uint8)
        never = ~np.isfinite(age)
        stale = (age > self.opt.stale_s) & ~never
        reasons[stale] = Reason.TIMEOUT
        reasons[never] = Reason.NO_DATA
        v[stale | never] = np.nan
        return v, reasons, age

    def _step_loop(self) -> None:
        end0 = time.perf_counter() + self.opt.start_timeout_s
        while not self.stop_event.is_set() and time.perf_counter() < end0:
            with self._lock:
                if np.all(np.isfinite(self._t_val)):
                    break
            self.stop_event.wait(0.005)
        with self._lock:
            never = [n for n, t in zip(self.names, self._t_val, strict=True) if not np.isfinite(t)]
        if never:
            self.problems.append(f"no answer within {self.opt.start_timeout_s:g} s for "
                                 f"{', '.join(never)}: started without them (missing)")
        t0 = time.perf_counter()
        self.view.t_start = 0.0
        k = 0
        rate = self.scheme.rate_hz
        mon = [self._col[n] for n in self.scheme.monitored]
        prev_ae = np.zeros(len(mon), dtype=bool)
        while not self.stop_event.is_set():
            due = t0 + k * self.period_s
            if self.opt.duration_s is not None and due - t0 > self.opt.duration_s + 1e-9:
                break
            wait = due - time.perf_counter()
            if wait > 0 and self.stop_event.wait(wait):
                break
            now = time.perf_counter()
            behind = int((now - due) / self.period_s)
            if behind > self.opt.max_catchup:
                self.skipped += behind
                k += behind
                continue
            S, reasons, age = self._sample(now)
            w = time.perf_counter()
            V, st = self.scheme.step(S, k / rate)
            ts = k / rate
            if self.recorder is not None:
                self.recorder.add(ts, _Sample(S, reasons), V, st, {}, time.perf_counter() - w)
            done = time.perf_counter()
            self.compute.add(done - w)
            self.sample_latency.add(done - due)
            lat = self._lat_used[np.isfinite(self._lat_used)]
            if lat.size:  # the slowest answer of the sample + the step after its instant
                self.end_to_end.add(float(lat.max()) + (done - due))
            self.value_age.add_many(age[np.isfinite(age)])
            ae = np.asarray(st.AE, dtype=bool)
            for i in np.flatnonzero(ae != prev_ae):
                self.acc_events.append((ts, self.scheme.monitored[i], "on" if ae[i] else "off"))
            prev_ae = ae
            self.snapshot = _Snapshot(ts, S, reasons, V, st)
            self.steps += 1
            k += 1
        self.stop_event.set()

    # --- the end --------------------------------------------------------------------------------
    def finish(self) -> ObdSummary:
        """Stop the threads, write the status log, close an owned link; the summary."""
        if self._summary is not None:
            return self._summary
        self._join()
        self._wall1 = time.perf_counter()
        try:
            path, rows = self._close_status_log(
                self.status_writer, self.recorder, self.opt.status_log,
                notes=["sfdia run --obd status log: validated values, polled values, "
                       "reasons, residuals and decisions per scheme sample"],
                meta=lambda: {"source": "sfdia run --obd", "mode": "obd monitor",
                              "summary": jsonable(self.summary().as_dict(), strict=False)})
        finally:
            if self.own_link:
                self.link.close()
        s = self.summary()
        s.status_log, s.status_rows = path, rows
        self._summary = s
        return s

    def summary(self) -> ObdSummary:
        end = self._wall1 or time.perf_counter()
        poll_s = self.poll_s
        pids = {}
        for n in self.names:
            p = self.pid_of[n]
            pids[n] = {"pid": f"{p.pid:#04x}", "answers": self.answers[n],
                       "rate_hz": self.answers[n] / poll_s if poll_s > 0 else 0.0,
                       "missed": self.missed[n]}
        problems = list(self.problems)
        if self.timeouts:
            problems.append(f"{self.timeouts} answer(s) not received within P2 (timeouts) of "
                            f"{self.requests} request(s); the values were held until the next "
                            "answer")
        if self.skipped:
            problems.append(f"{self.skipped} sample(s) skipped: the loop fell behind")
        late = getattr(self.link, "late", 0)
        return ObdSummary(
            link=self.link.name, wall_s=(end - self._wall0) if self._wall0 else 0.0,
            poll_s=poll_s, steps=self.steps, skipped=self.skipped, requests=self.requests,
            answered=self.answered, timeouts=self.timeouts, negative=self.negative,
            malformed=self.malformed, late=late, pids=pids,
            response_latency=self.response_latency.summary(),
            sample_latency=self.sample_latency.summary(), value_age=self.value_age.summary(),
            end_to_end=self.end_to_end.summary(),
            compute=self.compute.summary(), accommodation_events=list(self.acc_events),
            ecus=getattr(self, "ecus", {}), problems=problems)


def _ms(d: dict[str, Any]) -> str:
    if not d.get("count"):
        return "none"
    out = f"p50 {d['p50_ms']:.2f}  p99 {d['p99_ms']:.2f}  max {d['max_ms']:.2f} ms"
    if d.get("deadline_ms") is not None:
        out += f"  ({d['overruns']} over {d['deadline_ms']:.0f} ms)"
    return out


def summary_lines(s: ObdSummary) -> list[str]:
    """The figures of an :class:`ObdSummary` as text lines."""
    out = [
        f"requests {s.requests}  answered {s.answered}  timeouts {s.timeouts}  negative "
        f"{s.negative}  malformed {s.malformed}  late answers {s.late}",
        f"response latency (request -> value in the scheme's input) {_ms(s.response_latency)}",
        f"sample latency (sample instant -> validated output) {_ms(s.sample_latency)}",
        f"age of the values at each sample {_ms(s.value_age)}",
        f"end to end (slowest answer of a sample + its step) {_ms(s.end_to_end)}",
        f"scheme step {_ms(s.compute)}",
        "ECUs: " + "; ".join(f"{rid} supports {len(v)} PIDs" for rid, v in s.ecus.items()),
        "PIDs (answers/s): " + ", ".join(
            f"{n} {d['pid']} {d['rate_hz']:.1f}" + (f" ({d['missed']} missed)" if d["missed"]
                                                    else "") for n, d in s.pids.items()),
    ]
    for t, name, what in s.accommodation_events[:50]:
        out.append(f"  {name} accommodation {what} at {t:.1f} s (scheme time)")
    for p in s.problems:
        out.append(f"problem: {p}")
    if s.status_log:
        out.append(f"status log {s.status_log}: {s.status_rows} samples")
    return out


__all__ = ["STATUS_SUFFIXES", "ObdOptions", "ObdRunner", "ObdSummary", "summary_lines"]

