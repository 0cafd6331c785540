"""The real-time validation core: bus frames in, scheme samples, validated frames and DM1 out.

:class:`ValidationCore` is what ``sfdia run`` does between receiving a frame and sending one, with
no bus and no thread in it, so it is tested frame by frame and reused by both modes (monitor and
gateway, :mod:`sfdia.realtime.run`). Symbols are the seed's (sfdia-spec): S the raw sample, V the
validated vector, A the approximation bank's estimates, R = S − G the residuals, AE accommodation.

Per received frame at bus time ``t`` (the message timestamp: the scheme is paced by the bus clock,
never by the machine's clock):

1. the scheme's sample instants τ = t₀ + k/rate that have passed (:class:`SampleClock`) and are
   before ``t`` are stepped first, then the frame updates the latest value per sensor
   (:class:`HoldSampler`: zero-order hold, error / not-available values and stopped messages as
   NaN with their reason), then instants equal to ``t`` are stepped: a sample sees exactly the
   frames stamped at or before it, whatever the batching of the frames;
2. a step feeds the held sample to :meth:`Scheme.step <sfdia.scheme.Scheme.step>` (NaN: a
   monitored sensor is accommodated, a trusted one held), chooses a DTC per failed sensor and
   (monitor mode) publishes the validated parameter groups under sfdia's own source address;
3. the DM1 publisher (:class:`DM1Publisher`) sends DM1 once a second and at once on change,
   several DTCs by BAM.

With address claiming (``CoreOptions.claim_name``, :mod:`sfdia.j1939.address`) address claims
and requests are answered from :meth:`ValidationCore.feed` too, and the core's own frames
(validated groups, DM1) wait for the 250 ms hold-off after its claim and stop for good when the
address is lost (the scheme, the DTCs and the status log go on). Requests (PGN 59904) are
answered whether or not the core claims: DM1 and the validated groups it publishes are sent on
request (DM1 at once, a group at the next sample), a request addressed to sfdia for any other PGN
gets a NACK (J1939-21), a global one for a PGN it does not send gets no answer. The J1939-73
service messages a diagnostic tool sends are requests too: DM2 (previously active DTCs) is sent,
DM3 clears the previously active DTCs, and DM11 (clear active DTCs, after a repair) clears the
scheme's episodes and latches (:meth:`Scheme.clear_decisions <sfdia.scheme.Scheme.clear_decisions>`):
every sensor is passed on again, and one still failed is caught again after its persistence.
DM3 and DM11 addressed to sfdia are acknowledged (ACK); with ``CoreOptions.accept_clear`` off, a
DM11 is refused (NACK, or nothing when global) and logged.

DTCs: a sensor whose values are missing on the bus gets the FMI of the reason (9: message timed
out, 19: error / not-available / reserved / short frames); a monitored sensor that the scheme
accommodates gets the FMI of the failure's nature (:func:`choose_fmi`) over the window since the
estimated onset (the contiguous run of samples, ending at the declaration, whose filtered residual
is above half its threshold), chosen at once and re-chosen once ``fmi_settle_s`` later over the
longer window, then kept until the sensor is handed back. A sensor whose configuration gives an
electrical transfer function with limits (``[sensors.NAME.electrical]``, docs/electrical.md) gets
FMI 3 / 4 at once when its reading's voltage is above / below those limits, before and apart from
the scheme's decision. The amber warning lamp is on while any DTC is active.

The scheme is only started once every sensor on the bus has sent a value or timed out (no spurious
accommodation episode at start-up because IC1 arrives half a second after EEC1). Published
validated groups follow their source: a group is sent at the first sample after a new source frame
of it, or its standard period after the previous publication (so an accommodated sensor whose
message stopped keeps being published, from the estimate).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sfdia.electrical import describe_code, range_codes
from sfdia.io.describe import MONITORED_SUFFIXES, describe_columns, status_log_columns
from sfdia.j1939.address import (
    PGN_ADDRESS_CLAIMED,
    PGN_REQUEST,
    AddressClaimer,
    J1939Name,
    ack_frame,
    nack_frame,
    requested_pgn,
)
from sfdia.j1939.channels import SensorMap
from sfdia.j1939.codec import J1939Codec, Reason, default_codec
from sfdia.j1939.dm1 import DM1Publisher
from sfdia.j1939.fmi import BAD_REASONS, FmiTracker, choose_fmi
from sfdia.j1939.ids import GLOBAL_ADDRESS, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, pgn_of
from sfdia.realtime.encoder import ValidatedEncoder
from sfdia.realtime.sampler import HoldSampler, Sample, SampleClock
from sfdia.realtime.stats import LatencyStats, RunCounters
from sfdia.scheme import Scheme, StepStatus

DEFAULT_SA = 0x80  # first of J1939's self-configurable addresses (128..247)

Frame = tuple[float, int, bytes]  # (bus time, 29-bit id, data)


@dataclass(frozen=True)
class Snapshot:
    """The latest step, for the gateway's rewrite, the live view and the summary (immutable)."""

    t: float  # bus time of the sample
    sample: Sample
    V: np.ndarray
    status: StepStatus
    dtcs: tuple[tuple[int, int], ...]  # active (SPN, FMI)
    fmi_detail: dict[str, str]  # sensor -> nature of its failure
    baro_kpa: float


@dataclass
class CoreOptions:
    """Settings of :class:`ValidationCore` (defaults are those of ``sfdia run``)."""

    sa: int = DEFAULT_SA
    publish: bool = True  # monitor mode: publish validated groups under ``sa``
    timeout_s: float | dict[int, float] | None = None  # per message; default 3 periods
    fmi_lookback_s: float = 30.0
    fmi_settle_s: float = 3.0
    dm1_period_s: float = 1.0
    priority: int = 6
    max_catchup: int = 5
    record: bool = True  # keep every step for the status log
    extra_ignore_sa: tuple[int, ...] = field(default_factory=tuple)
    sensor_sa: int | None = None  # only this sender's frames carry sensor values (None: any)
    claim_name: J1939Name | None = None  # J1939-81 address claiming under this NAME (None: off)
    recorder_sink: object | None = None  # status rows streamed to this writer (StatusRecorder)
    recorder_chunk_rows: int | None = None  # rows per block (default StatusRecorder.CHUNK)
    accept_clear: bool = True  # a DM11 request clears the scheme's episodes and latches


@dataclass
class CoreSummary:
    """What the validation core reports of itself (:meth:`ValidationCore.summary`): its figures
    and problems, for the run's summary (:class:`~sfdia.realtime.run.RunSummary`)."""

    steps: int
    skipped: int  # samples skipped: the loop fell behind
    waiting: int  # samples before every sensor had data
    compute: dict[str, Any]  # scheme step + encoding per sample (LatencyStats.summary)
    decode_errors: int
    non_j1939_frames: int
    dm1_messages: int
    suppressed: int | None  # own groups held back without an address (None: no claiming)
    hand_back_samples: int
    dtcs_ever: list[tuple[int, int]]
    dtcs_active: list[tuple[int, int]]
    dtc_events: list[tuple[float, str, int, int, str]]
    decode_breakdown: dict[str, int]
    problems: list[str]
    t0: float | None  # bus time of the first scheme step
    address: dict[str, Any] | None  # J1939-81 claim (AddressClaimer.summary), or None
    address_lost: bool
    service_events: list[tuple[float, int, str]]


class ValidationCore:
    """Scheme + sampler + encoder + DM1 on bus time; see the module docstring. ``options`` is
    copied: the core changes its own copy (the source address after a claim), never the
    caller's."""

    def __init__(self, scheme: Scheme, smap: SensorMap | None = None,
                 codec: J1939Codec | None = None, options: CoreOptions | None = None) -> None:
        self.scheme = scheme
        # readings on a bus are quantised (one raw step of the parameter): a stuck-at check
        # calibrated on continuous values would take their flat stretches for a frozen sensor
        self.stuck_check_off = scheme.disable_stuck_check(scheme.thresholds.stuck_on_continuous())
        self.opt = replace(options) if options is not None else CoreOptions()
        self.codec = codec or default_codec()
        self.config = scheme.model.config
        self.smap = smap or SensorMap.from_config(self.config, self.codec)
        self.names = list(self.config.names)
        self.monitored = list(self.config.monitored)
        self._electrical = [(self.names.index(n), tf) for n, tf in self.config.electrical.items()
                            if tf.limits_v is not None]
        self.sampler = HoldSampler(self.smap, self.codec, self.opt.timeout_s,
                                   ignore_sa=[self.opt.sa, *self.opt.extra_ignore_sa],
                                   sensor_sa=self.opt.sensor_sa)
        self.clock = SampleClock(scheme.rate_hz, max_catchup=self.opt.max_catchup)
        self.encoder = ValidatedEncoder(self.smap, self.codec)
        self.dm1 = DM1Publisher(sa=self.opt.sa, period_s=self.opt.dm1_period_s,
                                priority=self.opt.priority)
        self.period_s = 1.0 / scheme.rate_hz
        self.counters = RunCounters()
        self.compute = LatencyStats(deadline_s=self.period_s)  # scheme step + encoding, per sample
        self._compute_buf: list[float] = []
        self.t_first: float | None = None  # bus time of the first frame
        self.t_start: float | None = None  # bus time of the first scheme step
        self.t_last: float | None = None
        self.steps = 0
        self.waiting_samples = 0  # samples before every sensor had data
        #: samples with a suspect sensor handed back (inputs outside the training domain)
        self.hand_back_samples = 0
        self.snapshot: Snapshot | None = None
        self.dtc_events: list[tuple[float, str, int, int, str]] = []  # (t, on/off, SPN, FMI, why)
        self.service_events: list[tuple[float, int, str]] = []  # (t, requester, what): DM3, DM11
        self._col = {n: i for i, n in enumerate(self.names)}
        self._mon_col = [self._col[n] for n in self.monitored]
        self._on_bus = [c.index for c in self.smap.channels]
        th = scheme.thresholds
        self._trackers = [
            FmiTracker(self.config[n], th.T_fast[i], th.T_slow[i], scheme.rate_hz,
                        self.opt.fmi_lookback_s, self.opt.fmi_settle_s)
            for i, n in enumerate(self.monitored)
        ]
        self._pub_pgns = self.encoder.pgns if self.opt.publish else []
        self._pub_period = {
            p: max((q.period_s or 1.0) for q in self.codec.by_pgn[p]) for p in self._pub_pgns
        }
        self._fresh = dict.fromkeys(self._pub_pgns, False)
        self._pub_next = dict.fromkeys(self._pub_pgns, -math.inf)
        self._active: dict[int, tuple[int, str]] = {}  # SPN -> (FMI, why)
        self._spn_name = {self.config[n].spn: n for n in self.names if self.config[n].spn}
        self.recorder = StatusRecorder(self, sink=self.opt.recorder_sink,
                                       chunk_rows=self.opt.recorder_chunk_rows) \
            if self.opt.record else None
        self.claimer = (AddressClaimer(self.opt.claim_name, self.opt.sa)
                        if self.opt.claim_name is not None else None)
        self.suppressed = 0  # samples whose validated groups were held: no address (yet)

    # --- address claiming (J1939-81) ------------------------------------------------------------
    def start_claim(self, t: float | None = None) -> list[tuple[int, bytes]]:
        """The Address Claimed frame to send first (nothing without claiming). ``t`` None: the
        250 ms hold-off starts at the first frame fed (the bus clock is not known yet)."""
        return self.claimer.start(t) if self.claimer is not None else []

    def may_send(self, t: float) -> bool:
        """True when sfdia may send its own frames at bus time ``t``."""
        return self.claimer is None or self.claimer.may_send(t)

    @property
    def address_lost(self) -> bool:
        """True while sfdia claims and has no address (lost, and no other could be claimed)."""
        return self.claimer is not None and self.claimer.lost

    def next_due(self) -> float | None:
        """Bus time of the next sample instant (None before the first frame)."""
        return self.clock.next_time()

    def _claim_feed(self, t: float, can_id: int, data: bytes,
                    pgn: int | None = None) -> list[Frame]:
        """Network management: the claimer's answers (and its delayed ones due by ``t``), and
        requests for the PGNs sfdia sends (``pgn``: the frame's, if already known)."""
        if pgn is None:
            pgn = pgn_of(can_id)
        c = self.claimer
        out: list[tuple[int, bytes]] = []
        if c is not None:
            before = c.address
            out = c.feed(t, can_id, data) + c.due(t)
            if c.address is not None and c.address != before:
                self._set_sa(c.address)
        if pgn == PGN_REQUEST:
            out += self._answer_request(t, can_id, data)
        return [(t, cid, d) for cid, d in out]

    def _answer_request(self, t: float, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        pgn = requested_pgn(data)
        da, requester = (can_id >> 8) & 0xFF, can_id & 0xFF
        if (pgn is None or pgn == PGN_ADDRESS_CLAIMED or requester == self.opt.sa
                or da not in (GLOBAL_ADDRESS, self.opt.sa) or not self.may_send(t)):
            return []  # the claim is the claimer's; no answer without an address
        self.counters.extra["requests received"] = (
            self.counters.extra.get("requests received", 0) + 1)
        if pgn == PGN_DM1:
            self.dm1.request()  # sent by the DM1 poll that ends this feed
            return []
        if pgn == PGN_DM2:
            self.dm1.request_previous(t)  # through the DM1 queue: one transfer at a time
            return []
        if pgn == PGN_DM3:
            n = self.dm1.clear_previous()
            self.service_events.append((t, requester, f"DM3: {n} previously active DTC(s) "
                                                      "cleared"))
            return [ack_frame(pgn, requester, self.opt.sa)] if da != GLOBAL_ADDRESS else []
        if pgn == PGN_DM11:
            if not self.opt.accept_clear:
                self.service_events.append((t, requester, "DM11 refused (accept_clear off)"))
                return [nack_frame(pgn, requester, self.opt.sa)] if da != GLOBAL_ADDRESS else []
            cleared = self.scheme.clear_decisions()
            for tr in self._trackers:
                tr.release()
            self.service_events.append((t, requester, "DM11: episodes and latches cleared"
                                        + (f" ({', '.join(cleared)})" if cleared else "")))
            return [ack_frame(pgn, requester, self.opt.sa)] if da != GLOBAL_ADDRESS else []
        if pgn in self._fresh:
            self._fresh[pgn] = True  # published at the next sample
            return []
        if da == GLOBAL_ADDRESS:
            return []  # J1939-21: a global request we cannot serve is not answered
        self.counters.extra["requests refused (NACK)"] = (
            self.counters.extra.get("requests refused (NACK)", 0) + 1)
        return [nack_frame(pgn, requester, self.opt.sa)]

    def _set_sa(self, sa: int) -> None:
        # the address given up stays ignored: most likely another sfdia publishing validated
        # groups there, which must not be read as sensor values
        self.opt.sa = sa
        self.dm1.sa = sa
        self.sampler.ignore_sa.add(sa)

    def feed_network(self, t: float, can_id: int, data: bytes) -> list[Frame]:
        """A network-management frame from another segment (a gateway's EMS side): address
        claims and requests only, no sensor values."""
        return self._claim_feed(t, can_id, data)

    # --- start-up -------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """Run the per-sample path once on dummy data before the loop opens: the scheme's
        compiled step (numba compiles it, or loads it from its cache, at the first call: hundreds
        of milliseconds, more than a sample period) on a throwaway copy of the scheme, at every
        sensor's mid-range, then the encoder. The live scheme's state is not touched."""
        # a fresh plain Scheme of the same model, settings, thresholds and rate compiles the same
        # step (a deep copy of the live one would copy whatever a subclass holds: locks, buses)
        sch = self.scheme
        scratch = Scheme(sch.model, sch.settings, sch.thresholds, sch.rate_hz)
        x = np.array([0.5 * (s.lo + s.hi) for s in self.config.sensors])
        V = x
        for k in range(2):  # the first step and a later one (the kernel's two start paths)
            V, _ = scratch.step(x, k / scratch.rate_hz)
        if self._pub_pgns or self.encoder.pgns:
            self.encoder.frames(V, self.opt.sa, self.opt.priority, 101.3)

    # --- frames ---------------------------------------------------------------------------------
    def feed(self, t: float, can_id: int, data: bytes) -> list[Frame]:
        """One received (extended, data) frame at bus time ``t``; returns the frames to send."""
        if self.t_first is None:
            self.t_first = t
            self.sampler.start_t = t
        pgn = pgn_of(can_id)  # once per frame: network management and the publication below
        out: list[Frame] = (self._claim_feed(t, can_id, data, pgn)
                            if self.claimer is not None or pgn == PGN_REQUEST else [])
        later = []
        for tau in self.clock.due(t):
            if tau < t:
                out += self._step(tau)
            else:
                later.append(tau)
        self.sampler.feed(t, can_id, data)
        if self._pub_pgns and (can_id & 0xFF) != self.opt.sa and pgn in self._fresh:
            self._fresh[pgn] = True
        for tau in later:
            out += self._step(tau)
        self.t_last = t if self.t_last is None else max(self.t_last, t)
        out += self._poll_dm1(t)
        return out

    def feed_message(self, msg) -> list[Frame]:
        """A python-can message; error, remote and 11-bit frames are counted and skipped."""
        if msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id:
            self.sampler.frames_in += 1
            self.sampler.frames_ignored += 1
            self.counters.extra["non-J1939 frames"] = (
                self.counters.extra.get("non-J1939 frames", 0) + 1)
            return []
        return self.feed(float(msg.timestamp), msg.arbitration_id, bytes(msg.data))

    def advance(self, t: float) -> list[Frame]:
        """Bus time ``t`` reached without a frame (a silent bus): steps due by then, DM1."""
        if self.t_first is None:
            return []
        out: list[Frame] = ([(t, cid, d) for cid, d in self.claimer.due(t)]
                            if self.claimer is not None else [])
        for tau in self.clock.due(t):
            out += self._step(tau)
        self.t_last = t if self.t_last is None else max(self.t_last, t)
        return out + self._poll_dm1(t)

    def _poll_dm1(self, t: float) -> list[Frame]:
        if self.t_start is None or not self.may_send(t):
            return []
        return [(t, cid, d) for cid, d in self.dm1.poll(t)]

    # --- samples --------------------------------------------------------------------------------
    def _ready(self, smp: Sample) -> bool:
        return not any(smp.reasons[c] == Reason.NO_DATA for c in self._on_bus)

    def _step(self, tau: float) -> list[Frame]:
        w0 = time.perf_counter()
        smp = self.sampler.sample(tau)
        if self.t_start is None:
            if not self._ready(smp):
                self.waiting_samples += 1
                return []
            self.t_start = tau
        V, st = self.scheme.step(smp.values, tau - self.t_start)
        self.steps += 1
        if st.handed_back is not None and st.handed_back.any():
            self.hand_back_samples += 1
        self._update_dtcs(tau, smp, st)
        dtcs = tuple(sorted((spn, f) for spn, (f, _) in self._active.items()))
        self.dm1.set_active(dtcs)
        baro = self.sampler.baro_at(tau)
        detail = {self._spn_name.get(spn, str(spn)): why for spn, (_, why) in self._active.items()}
        self.snapshot = Snapshot(tau, smp, V, st, dtcs, detail, baro)
        out: list[Frame] = []
        if self._pub_pgns and not self.may_send(tau):
            self.suppressed += 1  # no address (yet): the groups wait (still marked fresh)
        elif self._pub_pgns:
            due = [p for p in self._pub_pgns
                   if self._fresh[p] or tau >= self._pub_next[p] - 1e-9]
            if due:
                frames = self.encoder.frames(V, self.opt.sa, self.opt.priority, baro)
                for p, (cid, data) in zip(self.encoder.pgns, frames, strict=True):
                    if p not in due:
                        continue
                    out.append((tau, cid, data))
                    # on the source's rhythm while it sends; on the standard period's grid
                    # (the average rate kept) while it is silent
                    per = self._pub_period[p]
                    nxt = self._pub_next[p] + per
                    self._pub_next[p] = tau + per if self._fresh[p] or nxt <= tau else nxt
                    self._fresh[p] = False
        dt = time.perf_counter() - w0
        self._compute_buf.append(dt)
        if len(self._compute_buf) >= 256:  # histogram updates in batches (cheaper per sample)
            self.flush_stats()
        if self.recorder is not None:
            self.recorder.add(tau - self.t_start, smp, V, st, self._active, dt)
        return out

    def _update_dtcs(self, tau: float, smp: Sample, st: StepStatus) -> None:
        new: dict[int, tuple[int, str]] = {}
        for c in self._on_bus:
            r = Reason(int(smp.reasons[c]))
            spec = self.config.sensors[c]
            if r in BAD_REASONS and spec.spn:
                ch = choose_fmi(spec, reason=r)
                new[spec.spn] = (ch.fmi, f"{ch.nature.value}")
        # the electrical check (only for sensors whose configuration gives a transfer function
        # with limits): a reading whose voltage is out of range is a circuit fault at once, FMI 3
        # / 4, ahead of and independent of the analytical-redundancy decision below
        for c, tf in self._electrical:
            spec = self.config.sensors[c]
            code = int(range_codes(tf, smp.values[c]))
            if code and spec.spn and spec.spn not in new:
                new[spec.spn] = (code, describe_code(tf, float(smp.values[c]), code))
        for i, tr in enumerate(self._trackers):
            c = self._mon_col[i]
            tr.push(tau, smp.values[c], float(st.A[i]), float(st.R_fast[i]), float(st.R_slow[i]))
            spn = tr.spec.spn
            if st.AE[i]:
                if tr.choice is None:
                    tr.declare(tau, Reason(int(smp.reasons[c])))
                ch = tr.update(tau)
                if spn and spn not in new and ch is not None:
                    why = ch.nature.value + (f" ({ch.detail})" if ch.detail else "")
                    new[spn] = (ch.fmi, why)
            else:
                tr.release()
        for spn, (f, why) in new.items():
            old = self._active.get(spn)
            if old is None or old[0] != f:
                if old is not None:
                    self.dtc_events.append((tau, "off", spn, old[0], old[1]))
                self.dtc_events.append((tau, "on", spn, f, why))
        for spn, (f, why) in self._active.items():
            if spn not in new:
                self.dtc_events.append((tau, "off", spn, f, why))
        self._active = new

    # --- figures --------------------------------------------------------------------------------
    def flush_stats(self) -> None:
        """Move the buffered step times into :attr:`compute` (call from the core's thread)."""
        buf, self._compute_buf = self._compute_buf, []
        self.compute.add_many(buf)

    @property
    def decode_errors(self) -> int:
        """Values that were error / not available / reserved / in too-short frames."""
        return int(sum(self.sampler.reason_counts.values()))

    def error_breakdown(self) -> dict[str, int]:
        out: dict[str, int] = {}
        # a copy first: the live view asks while the core's thread may add a key
        for (name, why), n in list(self.sampler.reason_counts.items()):
            out[f"{name}: {why}"] = out.get(f"{name}: {why}", 0) + n
        return out

    def ever_dtcs(self) -> list[tuple[int, int]]:
        """Every (SPN, FMI) that was active at some point of the run."""
        return sorted({(spn, f) for _, on, spn, f, _ in list(self.dtc_events) if on == "on"})

    def summary(self, *, without_address: str = "decoding and the status log go on"
                ) -> CoreSummary:
        """The core's figures and problems now (callable from another thread while the core
        runs: it reads, never changes). ``without_address``: what goes on when the address is
        lost, for that problem's text (a gateway forwards frames unchanged)."""
        smp, cl, snap = self.sampler, self.claimer, self.snapshot
        problems = []
        if self.clock.skipped:
            problems.append(f"{self.clock.skipped} sample(s) skipped: the loop fell behind")
        problems += smp.sender_problems()
        lost = cl is not None and cl.lost
        if lost:
            problems.append(
                f"no J1939 address: the claim of {cl.preferred:#04x} was lost and no other "
                "could be claimed; Cannot Claim sent, sfdia sends nothing of its own (no "
                f"validated values, no DM1); {without_address}")
        if cl is not None and cl.same_name_claims:
            problems.append(f"{cl.same_name_claims} address claim(s) for our address with our own "
                            "NAME: another node with the same NAME? (give sfdia another "
                            "identity number)")
        if self.smap.not_on_bus:
            problems.append(f"sensors without a J1939 SPN, never on the bus: "
                            f"{', '.join(self.smap.not_on_bus)}")
        return CoreSummary(
            steps=self.steps, skipped=self.clock.skipped, waiting=self.waiting_samples,
            compute=self.compute.summary(), decode_errors=self.decode_errors,
            non_j1939_frames=self.counters.extra.get("non-J1939 frames", 0),
            dm1_messages=self.dm1.sent_messages,
            suppressed=self.suppressed if cl is not None else None,
            hand_back_samples=self.hand_back_samples, dtcs_ever=self.ever_dtcs(),
            dtcs_active=list(snap.dtcs) if snap is not None else [],
            dtc_events=list(self.dtc_events), decode_breakdown=self.error_breakdown(),
            problems=problems, t0=self.t_start,
            address=cl.summary() if cl is not None else None, address_lost=lost,
            service_events=list(self.service_events))


#: StatusRecorder.add writes A, R, R_fast, R_slow, AE, latched, handed_back: the order of
#: MONITORED_SUFFIXES (tests/realtime/test_statuslog.py reads them back by name)
_PER_MONITORED = len(MONITORED_SUFFIXES)


class StatusRecorder:
    """Every scheme step of a run, for the status log (Parquet / MF4 / CSV).

    Columns (sfdia's names): ``<sensor>`` validated value V, ``<sensor>_meas`` the held bus value
    S, ``<sensor>_reason`` its :class:`Reason` code; per monitored sensor ``_est`` (A), ``_res``
    (R), ``_res_fast``, ``_res_slow``, ``_accommodated``, ``_latched``, ``_handed_back``;
    ``<sensor>_fmi`` the active DTC's FMI (empty when none); ``learning`` and ``compute_ms``
    (scheme step + encoding).

    Rows fill a block of ``chunk_rows`` NumPy rows. With a ``sink`` (a
    :class:`~sfdia.realtime.statuslog.StatusLogWriter`: ``sink.open(columns, info)``,
    ``sink.write(block)``) each full block is written out and reused, so memory holds one block
    whatever the run's length; without one, the blocks are kept (:meth:`table`; a 200 Hz hour is
    about 200 MB).
    """

    CHUNK = 4096

    def __init__(self, core: ValidationCore, sink=None, chunk_rows: int | None = None) -> None:
        cfg = core.config
        self.sink = sink
        self.chunk = int(chunk_rows or self.CHUNK)
        self.written = 0  # rows handed to the sink
        self.peak_buffered = 0
        self.core = core
        cols = status_log_columns(cfg)  # io.describe: the one owner of the names
        self.columns = cols
        # what each column is, for the status log's channel comments / CSV sidecar
        self.channel_info = describe_columns([c for c, _ in cols], cfg, source="sfdia run")
        self._spn = [s.spn for s in cfg.sensors]
        self._chunks: list[np.ndarray] = []
        self._buf = np.empty((self.chunk, 1 + len(cols)))
        self._n = 0
        if sink is not None:
            sink.open(cols, self.channel_info)

    def add(self, t: float, smp: Sample, V: np.ndarray, st: StepStatus,
            active: dict[int, tuple[int, str]], compute_s: float) -> None:
        m = V.shape[0]
        row = self._buf[self._n]
        row[0] = t
        row[1:1 + 3 * m:3] = V
        row[2:2 + 3 * m:3] = smp.values
        row[3:3 + 3 * m:3] = smp.reasons
        j = 1 + 3 * m
        k = st.A.shape[0]
        w = _PER_MONITORED  # the columns of MONITORED_SUFFIXES, in their order
        blk = row[j:j + w * k]
        blk[0::w], blk[1::w], blk[2::w] = st.A, st.R, st.R_fast
        blk[3::w], blk[4::w], blk[5::w] = st.R_slow, st.AE, st.latched
        blk[6::w] = st.handed_back if st.handed_back is not None else 0.0
        j += w * k
        for c, spn in enumerate(self._spn):
            got = active.get(spn) if spn else None
            row[j + c] = got[0] if got is not None else np.nan
        row[j + m] = float(st.learning)
        row[j + m + 1] = compute_s * 1e3
        self._n += 1
        if self._n > self.peak_buffered:
            self.peak_buffered = self._n
        if self._n == self.chunk:
            if self.sink is not None:
                self.flush()
            else:
                self._chunks.append(self._buf)
                self._buf = np.empty((self.chunk, 1 + len(self.columns)))
                self._n = 0

    @property
    def buffered(self) -> int:
        """Rows held in memory now (at most ``chunk_rows`` with a sink)."""
        return len(self._chunks) * self.chunk + self._n

    def flush(self) -> None:
        """Hand the buffered rows to the sink (the block is reused)."""
        if self.sink is not None and self._n:
            self.sink.write(self._buf[: self._n])
            self.written += self._n
            self._n = 0

    def __len__(self) -> int:
        return self.written + len(self._chunks) * self.chunk + self._n

    def array(self) -> np.ndarray:
        """The rows kept in memory (all of them without a sink)."""
        return np.concatenate([*self._chunks, self._buf[: self._n]], axis=0)

    def table(self, meta: dict | None = None, notes: Iterable[str] = ()):
        """The recorded steps as a :class:`~sfdia.io.table.Table` (``time_s``: since the first
        step; the bus time of that step is ``meta['t0_bus']``)."""
        from sfdia.io.table import Table

        if self.written:
            raise RuntimeError("the status rows were streamed to the sink; read its file")
        a = self.array()
        cols = {name: a[:, 1 + i] for i, (name, _) in enumerate(self.columns)}
        units = dict(self.columns)
        m = dict(meta or {})
        m.setdefault("t0_bus", self.core.t_start)
        m.setdefault("channel_info", self.channel_info)
        return Table.from_arrays(a[:, 0], cols, units, notes=list(notes), meta=m)
