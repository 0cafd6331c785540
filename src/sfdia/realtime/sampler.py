"""Latest value per sensor, held between messages, with per-message timeouts (J1939 FMI 9).

The scheme runs at its own rate (the seed's sample time); J1939 parameters arrive at theirs (engine
speed every 10–50 ms, coolant every second). :class:`HoldSampler` keeps, for each sensor of a
:class:`~sfdia.j1939.channels.SensorMap`, the latest decoded value and its
:class:`~sfdia.j1939.codec.Reason`, and :meth:`HoldSampler.sample` returns them at any instant
of the bus clock, in the configuration's column order and units:

* a value is held until the next message carrying it (zero-order hold, as in the log converter);
* a message not seen for longer than its timeout (default three nominal periods, the J1939
  convention; :func:`sfdia.j1939.logtable.default_stale_s`) makes its sensors ``TIMEOUT``: NaN, to be
  reported with FMI 9 and treated as failed; before the first message they are ``NO_DATA`` until
  one timeout after the sampler started, then ``TIMEOUT`` too;
* "error" / "not available" raw values are NaN with their reason, never numbers.

Frames from ``ignore_sa`` (sfdia's own source address in monitor mode) are ignored, so validated
values published on the same bus are never read back as measurements. No bus is involved here:
feed it ``(t, can_id, data)`` from any source (:meth:`feed_message` takes python-can messages).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from sfdia.j1939.channels import SensorMap
from sfdia.j1939.codec import J1939Codec, Reason, default_codec
from sfdia.j1939.ids import pgn_of
from sfdia.j1939.logtable import default_stale_s
from sfdia.rates import check_rate


@dataclass
class Sample:
    """The sensors at one instant: ``values`` (NaN where missing), ``reasons`` (uint8 Reason codes),
    ``age_s`` (time since the value's message, inf if never), all in configuration order."""

    t: float
    values: np.ndarray
    reasons: np.ndarray
    age_s: np.ndarray

    def timed_out(self, names: list[str]) -> list[str]:
        return [n for n, r in zip(names, self.reasons, strict=True) if r == Reason.TIMEOUT]


class HoldSampler:
    """Zero-order hold of the bus's parameters for a sensor configuration (see the module doc)."""

    def __init__(
        self,
        smap: SensorMap,
        codec: J1939Codec | None = None,
        timeout_s: float | dict[int, float] | None = None,
        ignore_sa: Iterable[int] = (),
        start_t: float | None = None,
        sensor_sa: int | None = None,
    ) -> None:
        self.smap = smap
        self.codec = codec or default_codec()
        self.ignore_sa = set(ignore_sa)
        #: only this source address's frames carry sensor values (None: any sender); J1939
        #: decodes by parameter group, so two senders of one group would interleave their values
        self.sensor_sa = sensor_sa
        self.senders: dict[int, set[int]] = {}  # sensor parameter group -> source addresses seen
        n = len(smap.config)
        self._spn_col: dict[int, list[int]] = {}
        for ch in smap.channels:
            self._spn_col.setdefault(ch.spn, []).append(ch.index)
        self._chan = {ch.index: ch for ch in smap.channels}
        pgns = sorted({ch.pgn for ch in smap.channels}
                      | ({smap.baro.pgn} if smap.needs_baro and smap.baro else set()))
        self.timeout_s: dict[int, float] = {}
        for pgn in pgns:
            if isinstance(timeout_s, dict) and pgn in timeout_s:
                self.timeout_s[pgn] = float(timeout_s[pgn])
            elif isinstance(timeout_s, int | float):
                self.timeout_s[pgn] = float(timeout_s)
            else:
                period = max((p.period_s or 0.0) for p in self.codec.by_pgn.get(pgn, [])) or None
                self.timeout_s[pgn] = default_stale_s(period)
        self._pgn_last: dict[int, float] = {}
        self._raw = np.full(n, np.nan)  # latest J1939 value per column
        self._reason = np.full(n, Reason.NO_DATA, dtype=np.uint8)
        self._t = np.full(n, -np.inf)
        self._col_pgn = np.array([self._chan[i].pgn if i in self._chan else -1 for i in range(n)])
        self._baro = math.nan
        self._baro_t = -math.inf
        self.start_t = start_t
        self.frames_in = 0
        self.frames_used = 0
        self.frames_ignored = 0
        self.reason_counts: Counter = Counter()  # (sensor, reason text) -> frames

    def feed(self, t: float, can_id: int, data: bytes) -> int:
        """One received frame at bus time ``t``; returns the number of sensor values it updated."""
        self.frames_in += 1
        if self.start_t is None:
            self.start_t = t
        if (can_id & 0xFF) in self.ignore_sa:
            self.frames_ignored += 1
            return 0
        pgn = pgn_of(can_id)
        if pgn not in self.timeout_s:
            return 0
        sa = can_id & 0xFF
        seen = self.senders.setdefault(pgn, set())
        if sa not in seen:
            seen.add(sa)
        if self.sensor_sa is not None and sa != self.sensor_sa:
            self.frames_ignored += 1
            return 0
        self._pgn_last[pgn] = t
        self.frames_used += 1
        updated = 0
        for d in self.codec.decode(can_id, data):
            if self.smap.baro is not None and d.spn == self.smap.baro.spn:
                self._baro, self._baro_t = d.value, t
            for col in self._spn_col.get(d.spn, ()):
                self._raw[col] = d.value
                self._reason[col] = d.reason
                self._t[col] = t
                if d.reason != Reason.OK:
                    self.reason_counts[(self.smap.config.sensors[col].name, d.reason.text)] += 1
                updated += 1
        return updated

    def sender_problems(self) -> list[str]:
        """Parameter groups of the sensors sent by several source addresses (without a chosen
        ``sensor_sa`` their values interleave), and, with one, groups it never sent."""
        out = []
        for pgn, sas in sorted(self.senders.items()):
            if self.sensor_sa is None and len(sas) > 1:
                out.append(f"PGN {pgn} came from source addresses "
                           f"{', '.join(str(a) for a in sorted(sas))}: the values of several "
                           "senders were mixed; read the sensors from one source address (sensor_sa)")
            elif self.sensor_sa is not None and self.sensor_sa not in sas:
                out.append(f"PGN {pgn} came only from source address(es) "
                           f"{', '.join(str(a) for a in sorted(sas))}, not from "
                           f"the sensors' source address (sensor_sa) {self.sensor_sa}: its sensors had "
                           "no value")
        return out

    def feed_message(self, msg) -> int:
        """A python-can ``Message`` (error, remote and 11-bit frames are skipped)."""
        if msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id:
            self.frames_in += 1
            self.frames_ignored += 1
            return 0
        return self.feed(msg.timestamp, msg.arbitration_id, bytes(msg.data))

    def baro_at(self, t: float) -> float:
        """Barometric pressure (kPa) at bus time ``t``: the latest if fresh, else the default."""
        lim = self.timeout_s.get(self.smap.baro.pgn, 3.0) if self.smap.baro else 0.0
        fresh = math.isfinite(self._baro) and t - self._baro_t <= lim
        return self._baro if fresh else self.smap.baro_default_kpa

    def sample(self, t: float) -> Sample:
        """The sensors at bus time ``t`` in the configuration's units."""
        start = self.start_t if self.start_t is not None else t
        n = self._raw.shape[0]
        values = np.full(n, np.nan)
        reasons = self._reason.copy()
        age = t - self._t
        baro = self.baro_at(t)
        for col, ch in self._chan.items():
            pgn = ch.pgn
            last = self._pgn_last.get(pgn)
            lim = self.timeout_s[pgn]
            if last is None:
                reasons[col] = Reason.TIMEOUT if t - start > lim else Reason.NO_DATA
            elif t - last > lim:
                reasons[col] = Reason.TIMEOUT
            if reasons[col] == Reason.OK:
                values[col] = ch.to_sensor(self._raw[col], baro)
        return Sample(t, values, reasons, age)


class SampleClock:
    """The scheme's sample instants on the bus clock: ``t0 + k / rate_hz``.

    :meth:`due` returns the instants that have passed by bus time ``now`` and were not yet
    returned. When the loop falls behind by more than ``max_catchup`` samples, the oldest are
    skipped (counted in :attr:`skipped`) instead of being run late in a burst: a real-time scheme
    keeps up with the present.
    """

    def __init__(self, rate_hz: float, t0: float | None = None, max_catchup: int = 5) -> None:
        self.rate_hz = check_rate(rate_hz, error=ValueError)
        self.dt = 1.0 / self.rate_hz
        self.t0 = t0
        self.k = 0  # next sample index
        self.max_catchup = max_catchup
        self.skipped = 0

    def due(self, now: float) -> list[float]:
        if self.t0 is None:
            self.t0 = now
        n_due = math.floor((now - self.t0) * self.rate_hz + 1e-9) + 1 - self.k
        if n_due <= 0:
            return []
        if n_due > self.max_catchup:
            self.skipped += n_due - self.max_catchup
            self.k += n_due - self.max_catchup
            n_due = self.max_catchup
        out = [self.t0 + (self.k + i) * self.dt for i in range(n_due)]
        self.k += n_due
        return out

    def next_time(self) -> float | None:
        """Bus time of the next sample (None before the clock started)."""
        return None if self.t0 is None else self.t0 + self.k * self.dt
