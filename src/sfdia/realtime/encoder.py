"""Validated values back onto the bus, in the same parameter groups as the measurements.

Two uses (issue 5):

* monitor mode, :meth:`ValidatedEncoder.frames`: one frame per parameter group carrying the
  validated sensors, sent under sfdia's own source address (other parameters of the group
  "not available");
* gateway mode, :meth:`ValidatedEncoder.rewrite`: a forwarded frame with the validated parameters
  replaced in place and every other bit untouched, so the engine controller receives the same
  message from the same source with the accommodated value.

Values are in the sensor configuration's units (converted back with
:class:`~sfdia.j1939.channels.SensorChannel`: absolute boost -> gauge with the barometric
pressure in use, rev/s -> rpm); a NaN is sent as the J1939 error indicator (or "not available",
by choice), values outside a parameter's range are clipped to it (never turned into error codes
by overflow).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from sfdia.j1939.channels import DEFAULT_BARO_KPA, SensorMap
from sfdia.j1939.codec import J1939Codec, Reason, default_codec
from sfdia.j1939.ids import pgn_of


class ValidatedEncoder:
    """Encoder of validated values for the ``sensors`` (default: the monitored ones on the bus)."""

    def __init__(
        self,
        smap: SensorMap,
        codec: J1939Codec | None = None,
        sensors: Iterable[str] | None = None,
        missing: Reason = Reason.ERROR,
    ) -> None:
        self.smap = smap
        self.codec = codec or default_codec()
        names = list(sensors) if sensors is not None else [
            c.sensor for c in smap.channels if smap.config[c.sensor].monitored
        ]
        self.channels = [smap.channel(n) for n in names]
        self.missing = missing
        self.by_pgn: dict[int, list] = {}
        for ch in self.channels:
            self.by_pgn.setdefault(ch.pgn, []).append(ch)

    @property
    def pgns(self) -> list[int]:
        return sorted(self.by_pgn)

    def _spn_values(self, pgn: int, values: np.ndarray, baro: float) -> dict[int, float]:
        out = {}
        for ch in self.by_pgn.get(pgn, ()):
            v = float(values[ch.index])
            out[ch.spn] = ch.to_j1939(v, baro) if math.isfinite(v) else math.nan
        return out

    def frames(
        self, values: np.ndarray, sa: int, priority: int = 6, baro_kpa: float = DEFAULT_BARO_KPA
    ) -> list[tuple[int, bytes]]:
        """Monitor mode: ``(can_id, data)`` per parameter group; ``values`` in configuration
        order."""
        return [
            self.codec.encode(pgn, self._spn_values(pgn, values, baro_kpa), sa, priority,
                              missing=self.missing)
            for pgn in self.pgns
        ]

    def rewrite(
        self, can_id: int, data: bytes, values: np.ndarray, baro_kpa: float = DEFAULT_BARO_KPA
    ) -> bytes:
        """Gateway mode: ``data`` with the validated parameters replaced (other frames
        unchanged)."""
        pgn = pgn_of(can_id)
        if pgn not in self.by_pgn:
            return bytes(data)
        return self.codec.rewrite(can_id, data, self._spn_values(pgn, values, baro_kpa),
                                  self.missing)
