"""The engine on the bus: the built-in plant publishing its sensors as SAE J1939 frames.

:class:`EngineBus` steps an :class:`~sfdia.plant.EngineSimulator` sample by sample and sends, as
the engine ECU (source address 0), each parameter group at its standard rate (the DBC's cycle
times: EEC1 50 ms, EFL/P1 and IC1 0.5 s, ET1, AMB and TC 1 s; each group offset by a few
milliseconds so they do not all fall on the same instant). A frame carries the latest reading
(zero-order hold of the plant's output samples) in J1939 units: boost as gauge pressure
(barometric pressure from the ambient), turbo speed in rpm, error indicators for missing values.

* **Failures** (:class:`sfdia.faults.Fault`, the ``--fault`` shorthands) are injected between the
  sensors and the bus, sample by sample with :class:`~sfdia.faults.FaultInjector` (the same numbers
  as the offline injection). ``silence`` stops whole messages (``("IC1", 60.0, None)``): the
  "message stopped arriving" failure (FMI 9).
* **Pacing**: ``speed=1`` sends in real time (frame ``k`` at wall time ``start + t_k``), ``speed=10``
  ten times faster, ``speed=None`` as fast as possible. Frames are stamped with the plant's clock
  (``t0 + t_k``), which is the bus clock ``sfdia run`` paces itself by on a virtual bus
  (``preserve_timestamps``), so faster-than-real-time runs stay deterministic.
* **Address claiming** (``claim_name``, on in ``sfdia simulate --interface``): the engine claims
  its address 0 (J1939-81, :mod:`sfdia.j1939.address`) with a claim stamped 250 ms before its
  first frame (and, paced, that long before it in wall time), answers requests for the claim, and
  on losing its address to a lower NAME (it is not arbitrary address capable) sends Cannot Claim
  and publishes nothing more (counted in :attr:`EngineBus.suppressed`); a Commanded Address is
  not obeyed (the engine keeps address 0).
* **Closed loop**: with ``feedback_bus`` the EMS reads, instead of a monitored sensor's raw reading,
  the latest validated value received from ``feedback_sa`` (sfdia's address in monitor mode, or
  the engine's own address 0 on the EMS side of a gateway) while it is fresh: plant → bus →
  ``sfdia run`` → bus → controller on one machine. Without it the EMS reads the (faulty) readings:
  a failure without sfdia.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.faults import FaultInjector
from sfdia.j1939.address import HOLDOFF_S, AddressClaimer, ClaimState, J1939Name
from sfdia.j1939.channels import SPN_BARO, SensorMap
from sfdia.j1939.codec import J1939Codec, Reason, default_codec
from sfdia.j1939.ids import pgn_of
from sfdia.signals import load_config

ENGINE_SA = 0x00
# the simulated engine ECU's NAME: function 0 (engine), a fixed address (not arbitrary capable)
ENGINE_NAME = J1939Name(identity_number=1, function=0, arbitrary_address_capable=False)
SPN_AMBIENT_TEMP = 171


@dataclass
class EngineBusResult:
    """What a run of the engine on the bus did."""

    samples: int
    frames: int
    failed_sends: int
    wall_s: float
    table: Any  # the simulator's Table (fault-free readings, true values, controls)
    readings: np.ndarray  # (samples, 9): the readings as published (faults included)
    views: np.ndarray  # (samples, 9): what the EMS read at each sample


def _pgn_by_name(codec: J1939Codec, key: str | int) -> int:
    if isinstance(key, int):
        if key not in codec.by_pgn:
            raise ConfigError(f"silence: PGN {key} is not in the J1939 database")
        return key
    names = {ps[0].message.upper(): pgn for pgn, ps in codec.by_pgn.items()}
    k = str(key).strip().upper()
    if k.isdigit():
        return _pgn_by_name(codec, int(k))
    if k not in names:
        raise ConfigError(f"silence: unknown message {key!r}; allowed: "
                          f"{', '.join(sorted(names))} or a PGN number")
    return names[k]


def parse_silence(text: str, codec: J1939Codec | None = None) -> tuple[int, float, float | None]:
    """``MSG@START[-END]`` (seconds of engine time), e.g. ``IC1@60`` or ``EEC1@30-45``."""
    codec = codec or default_codec()
    msg, sep, span = text.partition("@")
    if not sep:
        raise ConfigError("expected MESSAGE@START[-END], e.g. IC1@60", param="silence",
                          value=repr(text))
    a, _, b = span.partition("-")
    try:
        start = float(a)
        end = float(b) if b else None
    except ValueError:
        raise ConfigError("START and END must be seconds", param="silence",
                          value=repr(text)) from None
    if end is not None and end <= start:
        raise ConfigError("END must be after START", param="silence", value=repr(text))
    return _pgn_by_name(codec, msg), start, end


class EngineBus:
    """The simulated engine ECU on a CAN bus (see the module docstring)."""

    def __init__(
        self,
        sim,
        bus,
        *,
        faults: Sequence[Any] = (),
        fault_ranges: Mapping[str, float] | None = None,
        sa: int = ENGINE_SA,
        speed: float | None = 1.0,
        t0: float | None = None,
        silence: Iterable[tuple[str | int, float, float | None]] = (),
        feedback_bus=None,
        feedback_sa: int | None = None,
        codec: J1939Codec | None = None,
        priority: int = 6,
        phase_s: float = 0.003,
        claim_name: J1939Name | None = None,
    ) -> None:
        """``sim`` (an :class:`~sfdia.plant.simulator.EngineSimulator`) as the engine ECU on ``bus``.

        Long on purpose: one keyword per option of the simulated ECU (faults, addresses, pacing,
        silences, feedback bus, codec), all passed by name, as ``sfdia simulate --interface``
        has them."""
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise ConfigError(f"expected a positive factor, got {speed}", param="speed")
        self.sim = sim
        self.bus = bus
        self.codec = codec or default_codec()
        self.sa, self.priority, self.speed = int(sa), int(priority), speed
        self.config = load_config("hdde9")
        self.smap = SensorMap.from_config(self.config, self.codec)
        names = list(sim.sensor_names)
        self._col = {c.sensor: names.index(c.sensor) for c in self.smap.channels
                     if c.sensor in names}
        self.injector = None
        if faults:
            ranges = fault_ranges or {s.name: s.span for s in self.config.sensors}
            self.injector = FaultInjector(list(faults), names, ranges=ranges, seed=sim.seed)
        # parameter groups to publish: the channels' and the ambient conditions (baro)
        pgns = sorted({c.pgn for c in self.smap.channels} | {self.codec.by_spn[SPN_BARO].pgn})
        self.period = {p: max((q.period_s or 1.0) for q in self.codec.by_pgn[p]) for p in pgns}
        self._next = {p: (k + 1) * phase_s for k, p in enumerate(pgns)}
        self.silence = [(_pgn_by_name(self.codec, m), float(a), None if b is None else float(b))
                        for m, a, b in silence]
        self.t0 = t0
        self.feedback_bus = feedback_bus
        self.feedback_sa = feedback_sa
        self._fb_val = np.full(len(names), np.nan)
        self._fb_t = np.full(len(names), -np.inf)
        self._fb_lim = {c.sensor: 3 * self.period.get(c.pgn, 1.0) for c in self.smap.channels}
        self.frames = 0
        self.failed_sends = 0
        self.recv_errors = 0  # receive errors while listening for address claims
        self.suppressed = 0  # frames not sent: the address was lost
        # the engine keeps address 0: a Commanded Address is not obeyed
        self.claimer = (AddressClaimer(claim_name, self.sa, commanded_address=False)
                        if claim_name is not None else None)
        self._views: list[np.ndarray] = []
        self._readings: list[np.ndarray] = []

    # --- ambient ----------------------------------------------------------------------------------
    def _ambient(self, t: float) -> tuple[float, float]:
        sim, cyc = self.sim, self.sim.cycle
        if sim.ambient_kpa is not None:
            pa = sim.ambient_kpa
        elif getattr(cyc, "ambient_kpa", None) is not None:
            pa = float(np.interp(t, cyc.t, cyc.ambient_kpa))
        else:
            pa = 101.3
        if sim.ambient_c is not None:
            ta = sim.ambient_c
        elif getattr(cyc, "ambient_c", None) is not None:
            ta = float(np.interp(t, cyc.t, cyc.ambient_c))
        else:
            ta = 25.0
        return pa, ta

    def _silenced(self, pgn: int, t: float) -> bool:
        return any(p == pgn and t >= a and (b is None or t < b) for p, a, b in self.silence)

    def frames_for(self, pgn: int, y: np.ndarray, t: float) -> tuple[int, bytes]:
        """The frame of ``pgn`` for readings ``y`` (simulator order) at engine time ``t``."""
        pa, ta = self._ambient(t)
        values: dict[int, float] = {}
        for ch in self.smap.channels:
            if ch.pgn == pgn and ch.sensor in self._col:
                v = float(y[self._col[ch.sensor]])
                values[ch.spn] = ch.to_j1939(v, pa) if math.isfinite(v) else math.nan
        for p in self.codec.by_pgn[pgn]:
            if p.spn == SPN_BARO:
                values[p.spn] = pa
            elif p.spn == SPN_AMBIENT_TEMP:
                values[p.spn] = ta
        return self.codec.encode(pgn, values, self.sa, self.priority, missing=Reason.ERROR)

    # --- the loop ---------------------------------------------------------------------------------
    def _read_feedback(self) -> None:
        bus = self.feedback_bus
        if bus is None:
            return
        while (m := bus.recv(timeout=0)) is not None:
            if m.is_error_frame or not m.is_extended_id or (m.arbitration_id & 0xFF) != \
                    self.feedback_sa:
                continue
            pgn = pgn_of(m.arbitration_id)
            decoded = {d.spn: d for d in self.codec.decode(m.arbitration_id, bytes(m.data))}
            if not decoded:
                continue
            pa, _ = self._ambient(self.sim.time_s)
            for ch in self.smap.channels:
                if ch.pgn != pgn or ch.spn not in decoded or ch.sensor not in self._col:
                    continue
                d = decoded[ch.spn]
                if d.reason == Reason.OK:
                    c = self._col[ch.sensor]
                    self._fb_val[c] = ch.to_sensor(d.value, pa)
                    self._fb_t[c] = self.sim.time_s

    def _send(self, cid: int, data: bytes, t_bus: float) -> bool:
        import can

        msg = can.Message(timestamp=t_bus, arbitration_id=cid, is_extended_id=True, data=data)
        try:
            self.bus.send(msg, timeout=0.05)
            return True
        except can.CanError:
            self.failed_sends += 1
            return False

    def _listen(self, t: float) -> None:
        """Address claims and requests received on the bus (answered at engine time ``t``)."""
        import can

        c = self.claimer
        while True:
            try:
                m = self.bus.recv(timeout=0)
            except (can.CanError, OSError):
                self.recv_errors += 1  # claims are listened for again at the next sample
                break
            if m is None:
                break
            if m.is_error_frame or not m.is_extended_id:
                continue
            for cid, data in c.feed(self.t0 + t, m.arbitration_id, bytes(m.data)):
                self._send(cid, data, self.t0 + t)
        for cid, data in c.due(self.t0 + t):  # a Cannot Claim held back its random delay
            self._send(cid, data, self.t0 + t)

    def step(self, wall0: float | None = None) -> None:
        """One plant sample: readings → faults → due frames sent → EMS view → advance."""
        sim = self.sim
        t = sim.time_s
        if self.claimer is not None:
            self._listen(t)
        y = sim.measure()
        if self.injector is not None:
            y = self.injector.apply(t, y)
        t_next = t + sim.period
        due = sorted((nt, p) for p, nt in self._next.items() if nt < t_next - 1e-12)
        while due:
            nt, p = due.pop(0)
            self._next[p] = nt + self.period[p]
            if self._next[p] < t_next - 1e-12:
                due.append((self._next[p], p))
                due.sort()
            if self._silenced(p, nt):
                continue
            if self.claimer is not None and not self.claimer.may_send(self.t0 + nt):
                self.suppressed += 1
                continue
            cid, data = self.frames_for(p, y, nt)
            if self.speed is not None and wall0 is not None:
                wait = wall0 + nt / self.speed - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            if self._send(cid, data, self.t0 + nt):
                self.frames += 1
        view = y
        if self.feedback_bus is not None:
            self._read_feedback()
            view = np.array(y, copy=True)
            for name, c in self._col.items():
                if t - self._fb_t[c] <= self._fb_lim[name] and math.isfinite(self._fb_val[c]):
                    view[c] = self._fb_val[c]
        self._readings.append(np.asarray(y, dtype=np.float64))
        self._views.append(np.asarray(view, dtype=np.float64))
        sim.advance(view)

    def run(self, stop_event=None, duration_s: float | None = None) -> EngineBusResult:
        """Publish until the cycle ends, ``duration_s`` of engine time, or ``stop_event``."""
        if self.t0 is None:
            self.t0 = time.time()
        wall0 = time.perf_counter()
        if self.claimer is not None and self.claimer.state is ClaimState.IDLE:
            # the claim 250 ms (bus time) before the first frame; paced, that long in wall time
            t_claim = self.t0 + self.sim.time_s - HOLDOFF_S
            for cid, data in self.claimer.start(t_claim):
                self._send(cid, data, t_claim)
            if self.speed is not None:
                time.sleep(HOLDOFF_S / self.speed)
                wall0 = time.perf_counter()
        sim = self.sim
        while not sim.done:
            if stop_event is not None and stop_event.is_set():
                break
            if duration_s is not None and sim.time_s >= duration_s - 1e-9:
                break
            self.step(wall0)
        m = len(sim.sensor_names)
        views = np.array(self._views) if self._views else np.empty((0, m))
        readings = np.array(self._readings) if self._readings else np.empty((0, m))
        return EngineBusResult(sim.sample_index, self.frames, self.failed_sends,
                               time.perf_counter() - wall0, sim.table(), readings, views)
