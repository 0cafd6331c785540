"""The search's detection peak (training.fit.detection_peak): per recording as the calibration
replays it, and after each recording's own affine correction where the calibration is adapted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training import SearchGrid, train
from sfdia.training.fit import detection_peak

RATE = 5.0
W_FAST, W_SLOW = 1.0, 0.1


def _peak_by_hand(r: np.ndarray, warm: int) -> float:
    """max(slow, 0.75·fast) of r filtered from zero, over the samples from ``warm`` on."""
    out = []
    for omega in (W_FAST, W_SLOW):
        a = math.exp(-omega / RATE)
        z, best = 0.0, 0.0
        for k, v in enumerate(r):
            z = a * z + (1 - a) * v
            if k >= warm:
                best = max(best, abs(z))
        out.append(best)
    return max(out[1], 0.75 * out[0])


def test_one_recording_is_the_filter_peak_by_hand():
    rng = np.random.default_rng(3)
    n = 600
    yhat = rng.normal(0, 1, n)
    y = yhat + rng.normal(0, 0.5, n)
    ok = np.ones(n, bool)
    want = _peak_by_hand(y - yhat, round(30 * RATE))
    assert detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW) == pytest.approx(want, rel=1e-12)
    # recs of one recording = the default
    assert detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW, recs=[(0, n)]) == pytest.approx(
        want, rel=1e-12)


def test_a_start_transient_inside_a_recordings_warm_up_counts_for_nothing():
    n = 400
    yhat = np.zeros(2 * n)
    y = np.zeros(2 * n)
    y[n : n + 20] = 50.0  # the second recording's first 4 s: its history features restarting
    ok = np.ones(2 * n, bool)
    joined = detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW)
    assert joined > 10.0  # read as one recording, the transient is the peak
    per = detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW, recs=[(0, n), (n, 2 * n)])
    # each recording filtered from zero after its own 30 s: the transient has decayed by then
    a_s = math.exp(-W_SLOW / RATE)
    a_f = math.exp(-W_FAST / RATE)
    tail_slow = 50.0 * (1 - a_s ** 20) * a_s ** (150 - 19)
    tail_fast = 50.0 * (1 - a_f ** 20) * a_f ** (150 - 19)
    assert per == pytest.approx(max(tail_slow, 0.75 * tail_fast), rel=1e-9)
    assert per < 0.1 * joined


def test_adapted_peak_takes_out_each_recordings_own_offset_and_gain():
    rng = np.random.default_rng(5)
    n = 1500
    yhat = np.concatenate([rng.uniform(20, 90, n), rng.uniform(20, 90, n)])
    noise = rng.normal(0, 0.2, 2 * n)
    # two engines: one reads 4 above the estimate, the other 3 % high and 2 below
    y = np.concatenate([yhat[:n] + 4.0, 1.03 * yhat[n:] - 2.0]) + noise
    ok = np.ones(2 * n, bool)
    recs = [(0, n), (n, 2 * n)]
    blind = detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW, recs=recs)
    adapted = detection_peak(y, yhat, ok, RATE, W_FAST, W_SLOW, recs=recs, adapted=True,
                             lo_span=100.0)
    assert blind > 3.5
    # what is left is the noise, filtered: the fast filter's share of 0.2 white noise
    assert adapted < 0.5
    # the same as correcting each recording by its least-squares line by hand
    r = np.empty(2 * n)
    warm = round(30 * RATE)
    for a, b in recs:
        X = np.column_stack([np.ones(b - a - warm), yhat[a + warm : b]])
        c = np.linalg.lstsq(X, y[a + warm : b], rcond=None)[0]
        r[a:b] = y[a:b] - (c[0] + c[1] * yhat[a:b])
    want = max(_peak_by_hand(r[:n], warm), _peak_by_hand(r[n:], warm))
    assert adapted == pytest.approx(want, rel=1e-6)


def test_nothing_usable_is_nan():
    y = np.ones(100)
    assert math.isnan(detection_peak(y, y, np.zeros(100, bool), RATE, W_FAST, W_SLOW))
    # shorter than the warm-up
    assert math.isnan(detection_peak(y, y, np.ones(100, bool), RATE, W_FAST, W_SLOW,
                                     recs=[(0, 100)]))


def test_train_records_an_adapted_selection():
    tr, va = synthetic_table(900, 5.0, seed=31), synthetic_table(600, 5.0, seed=32)
    res = train(tr, va, synthetic_config(), grid=SearchGrid.quick(), families=("poly2",),
                select="detection", adapted=True)
    assert res.model.training["select_adapted"] is True
    for r in res.reports:
        if r.bank == "residual":
            assert np.isfinite(r.peak_val)
            assert r.peak_val <= min(g["peak_val"] for g in r.grid) + 1e-12
    plain = train(tr, va, synthetic_config(), grid=SearchGrid.quick(), families=("poly2",),
                  select="detection")
    assert plain.model.training["select_adapted"] is False
    # by RMS the adapted correction plays no part, and the record says so
    rms = train(tr, va, synthetic_config(), grid=SearchGrid.quick(), families=("poly2",),
                select="rms", adapted=True)
    assert rms.model.training["select_adapted"] is False
