"""The inline gateway's rewrite: sfdia between the sensors and the engine controller (EMS).

Every frame received on the sensor side is forwarded to the EMS side (and every EMS-side frame
back, unchanged). In a forwarded frame the parameters of the monitored sensors are the validated
values V: the scheme's V is the measurement S itself while a sensor is healthy, and its estimate A
while it is accommodated (seed eq. 25). So :class:`GatewayRewriter` leaves a healthy sensor's bits
untouched (the EMS reads the fresh measurement with no added delay, not the value of the previous
scheme sample) and writes the latest A in place of an accommodated one (also when the frame
carries an error indicator for it), every other bit of the frame unchanged.

It *fails open*: the rewrite uses the scheme's latest :class:`~sfdia.realtime.monitor.Snapshot`
only while it is fresh, i.e. its sample is at most ``stale_s`` older than the frame on the bus
clock. If the scheme raised, stalls, or falls behind its deadline (so its samples lag the bus),
frames pass unchanged and :attr:`GatewayRewriter.passthrough` counts them: a monitoring tool must
never be the reason an engine loses its signals. Any error inside the rewrite forwards the
original frame too.
"""

from __future__ import annotations

import math

from sfdia.j1939.channels import SensorMap
from sfdia.j1939.codec import J1939Codec, default_codec
from sfdia.j1939.ids import pgn_of
from sfdia.realtime.monitor import Snapshot


class GatewayRewriter:
    """In-place rewrite of accommodated parameters in forwarded frames (see the module doc)."""

    def __init__(self, smap: SensorMap, monitored: list[str], stale_s: float,
                 codec: J1939Codec | None = None) -> None:
        self.codec = codec or default_codec()
        self.smap = smap
        self.stale_s = float(stale_s)
        # PGN -> [(channel, index among the monitored sensors)]
        self.by_pgn: dict[int, list] = {}
        for i, name in enumerate(monitored):
            try:
                ch = smap.channel(name)
            except Exception:
                continue  # a monitored sensor not on the bus cannot be rewritten
            self.by_pgn.setdefault(ch.pgn, []).append((ch, i))
        self.snapshot: Snapshot | None = None  # set by the scheme's thread (atomic reference)
        self.failed: str | None = None  # set when the scheme raised: pass everything unchanged
        # set when sfdia has no J1939 address (lost the claim): a node without an address does
        # not alter the traffic either, frames pass unchanged
        self.suspended: str | None = None
        self.rewritten = 0
        self.passthrough = 0  # frames that would carry validated values but passed unchanged
        self.before_start = 0  # ... because the scheme had not run its first sample yet
        self.errors = 0

    def carries(self, can_id: int) -> bool:
        return pgn_of(can_id) in self.by_pgn

    def fresh(self, t: float) -> bool:
        s = self.snapshot
        return (self.failed is None and self.suspended is None and s is not None
                and t - s.t <= self.stale_s)

    def rewrite(self, t: float, can_id: int, data: bytes) -> bytes:
        """The data to forward for a frame received at bus time ``t``."""
        chans = self.by_pgn.get(pgn_of(can_id))
        if not chans:
            return data
        s = self.snapshot
        if s is None and self.failed is None and self.suspended is None:
            self.before_start += 1  # start-up: the scheme waits until every sensor was heard
            return data
        if (self.failed is not None or self.suspended is not None or s is None
                or t - s.t > self.stale_s):
            self.passthrough += 1
            return data
        try:
            values = {}
            for ch, i in chans:
                if s.status.AE[i]:
                    a = float(s.status.A[i])
                    values[ch.spn] = ch.to_j1939(a, s.baro_kpa) if math.isfinite(a) else math.nan
            if not values:
                return data
            out = self.codec.rewrite(can_id, data, values)
            self.rewritten += 1
            return out
        except Exception:  # fail open: forward the original frame
            self.errors += 1
            return data
