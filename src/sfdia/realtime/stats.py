"""Latency and deadline statistics of a real-time run, in constant memory.

:class:`LatencyStats` records per-sample latencies (frame in -> validated frame out, or the scheme's
step time) into a logarithmic histogram (``bins_per_decade`` bins per decade from 1 µs to 100 s, so
a quantile is within about ``10**(1/bins_per_decade) - 1`` ≈ 1.2 % of the exact value) plus the
exact count, mean, minimum and maximum, and counts deadline overruns. Hours of 200 Hz samples cost
the same few kilobytes as one second. :class:`RunCounters` holds the frame counters of a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


class LatencyStats:
    """Quantiles (p50/p99), max, mean and deadline overruns of latencies in seconds."""

    def __init__(self, deadline_s: float | None = None, lo_s: float = 1e-6, hi_s: float = 100.0,
                 bins_per_decade: int = 200) -> None:
        if deadline_s is not None and not deadline_s > 0:
            raise ValueError(f"deadline must be positive, got {deadline_s}")
        self.deadline_s = deadline_s
        self._log_lo = math.log10(lo_s)
        self._bpd = bins_per_decade
        self._nbins = round((math.log10(hi_s) - self._log_lo) * bins_per_decade)
        self._hist = np.zeros(self._nbins + 2, dtype=np.int64)  # [under, bins..., over]
        self.count = 0
        self.overruns = 0
        self.total_s = 0.0
        self.max_s = -math.inf
        self.min_s = math.inf

    def _bin(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            lg = np.log10(np.maximum(x, 1e-300))
            k = np.floor((lg - self._log_lo) * self._bpd).astype(np.int64)
        return np.clip(k + 1, 0, self._nbins + 1)

    def add(self, latency_s: float) -> None:
        """Record one latency (NaN is ignored)."""
        self.add_many(np.array([latency_s], dtype=np.float64))

    def add_many(self, latencies_s) -> None:
        x = np.asarray(latencies_s, dtype=np.float64).ravel()
        x = x[np.isfinite(x)]
        if x.size == 0:
            return
        np.add.at(self._hist, self._bin(x), 1)
        self.count += int(x.size)
        self.total_s += float(x.sum())
        self.max_s = max(self.max_s, float(x.max()))
        self.min_s = min(self.min_s, float(x.min()))
        if self.deadline_s is not None:
            self.overruns += int(np.count_nonzero(x > self.deadline_s))

    def merge(self, other: LatencyStats) -> None:
        if other._hist.shape != self._hist.shape or other._log_lo != self._log_lo:
            raise ValueError("cannot merge latency statistics with different binning")
        self._hist += other._hist
        self.count += other.count
        self.overruns += other.overruns
        self.total_s += other.total_s
        self.max_s = max(self.max_s, other.max_s)
        self.min_s = min(self.min_s, other.min_s)

    def quantile(self, q: float) -> float:
        """The ``q``-quantile (0..1), interpolated in log space inside its bin; NaN if empty."""
        if self.count == 0:
            return math.nan
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"quantile must be in [0, 1], got {q}")
        target = q * self.count
        cum = np.cumsum(self._hist)
        k = int(np.searchsorted(cum, max(target, 1e-12)))
        below = cum[k - 1] if k > 0 else 0
        frac = (target - below) / self._hist[k] if self._hist[k] else 0.0
        if k == 0:
            return self.min_s
        if k == self._nbins + 1:
            return self.max_s
        lo = 10 ** (self._log_lo + (k - 1) / self._bpd)
        hi = 10 ** (self._log_lo + k / self._bpd)
        v = lo * (hi / lo) ** frac
        return float(min(max(v, self.min_s), self.max_s))

    @property
    def mean_s(self) -> float:
        return self.total_s / self.count if self.count else math.nan

    def summary(self) -> dict[str, float | int | None]:
        """Counts and p50 / p99 / max / mean in milliseconds."""
        ms = 1e3
        return {
            "count": self.count,
            "p50_ms": self.quantile(0.5) * ms,
            "p99_ms": self.quantile(0.99) * ms,
            "max_ms": self.max_s * ms if self.count else math.nan,
            "mean_ms": self.mean_s * ms,
            "deadline_ms": self.deadline_s * ms if self.deadline_s is not None else None,
            "overruns": self.overruns,
        }

    def __str__(self) -> str:
        s = self.summary()
        txt = (f"n={s['count']} p50={s['p50_ms']:.3f} ms p99={s['p99_ms']:.3f} ms "
               f"max={s['max_ms']:.3f} ms")
        if self.deadline_s is not None:
            txt += f" overruns={s['overruns']} (deadline {s['deadline_ms']:.3f} ms)"
        return txt


@dataclass
class RunCounters:
    """Frame counters of a live run."""

    frames_in: int = 0
    frames_out: int = 0
    decode_errors: int = 0  # frames / values that were garbage, error or not available
    dropped: int = 0  # frames that could not be sent (bus errors, full queues)
    deadline_overruns: int = 0
    extra: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int]:
        d = {k: v for k, v in self.__dict__.items() if k != "extra"}
        d.update(self.extra)
        return d
