"""Latency statistics against exact quantiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.realtime.stats import LatencyStats, RunCounters


def test_quantiles_against_numpy():
    rng = np.random.default_rng(1)
    x = rng.lognormal(np.log(1e-3), 0.8, 100_000)  # ~1 ms latencies with a long tail
    s = LatencyStats(deadline_s=5e-3)
    s.add_many(x[:50_000])
    for v in x[50_000:50_010]:
        s.add(float(v))
    s.add_many(x[50_010:])
    tol = 10 ** (1 / 200) - 1 + 1e-3
    for q in (0.5, 0.9, 0.99, 0.999):
        assert s.quantile(q) == pytest.approx(np.quantile(x, q), rel=tol)
    assert s.max_s == x.max() and s.min_s == x.min() and s.count == x.size
    assert s.overruns == int(np.sum(x > 5e-3))
    summ = s.summary()
    assert summ["p99_ms"] == pytest.approx(np.quantile(x, 0.99) * 1e3, rel=tol)
    assert summ["mean_ms"] == pytest.approx(x.mean() * 1e3)
    assert "overruns" in str(s)


def test_merge_equals_single():
    rng = np.random.default_rng(2)
    x = rng.uniform(1e-4, 1e-2, 10_000)
    a, b, c = LatencyStats(1e-3), LatencyStats(1e-3), LatencyStats(1e-3)
    a.add_many(x[:3000])
    b.add_many(x[3000:])
    c.add_many(x)
    a.merge(b)
    assert a.summary() == pytest.approx(c.summary())


def test_empty_and_edges():
    s = LatencyStats()
    assert math.isnan(s.quantile(0.5)) and s.summary()["count"] == 0
    s.add(float("nan"))
    assert s.count == 0
    s.add(0.0)  # below the histogram: the minimum
    s.add(1e3)  # above: the maximum
    assert s.quantile(0.0) == 0.0 and s.quantile(1.0) == 1e3
    with pytest.raises(ValueError):
        s.quantile(1.5)
    with pytest.raises(ValueError):
        LatencyStats(deadline_s=0)


def test_counters():
    c = RunCounters(frames_in=3)
    c.extra["bam_errors"] = 1
    assert c.as_dict()["frames_in"] == 3 and c.as_dict()["bam_errors"] == 1
