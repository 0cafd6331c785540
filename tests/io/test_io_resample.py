"""Resampling and the gap/NaN policy; usable-sample masks and segments."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.errors import DataError
from sfdia.io.resample import (
    BRIDGED,
    MISSING,
    SHORT,
    resample,
    segments,
    usability,
)
from sfdia.io.table import Table


def _tab(t, **cols) -> Table:
    return Table.from_arrays(np.asarray(t, float), {k: np.asarray(v, float) for k, v in cols.items()},
                             {k: "u" for k in cols})


@settings(max_examples=80, deadline=None)
@given(
    t0=st.floats(-1e4, 1e4),
    rate=st.sampled_from([0.5, 1.0, 2.0, 5.0, 10.0, 100.0]),
    values=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=60),
)
def test_on_grid_is_identity(t0: float, rate: float, values: list[float]) -> None:
    t = t0 + np.arange(len(values)) / rate
    tab = _tab(t, x=values)
    out = resample(tab, rate)
    assert np.array_equal(out.t, tab.t)
    assert np.array_equal(out.array(["x"]), tab.array(["x"]))


@settings(max_examples=80, deadline=None)
@given(
    a=st.floats(-100, 100), b=st.floats(-1e3, 1e3),
    steps=st.lists(st.floats(0.05, 1.0), min_size=2, max_size=40),
    rate=st.floats(0.5, 50.0),
)
def test_linear_signal_reproduced_exactly(a: float, b: float, steps: list[float], rate: float) -> None:
    # irregular sampling, no gaps (gap_s above every step)
    t = np.concatenate(([0.0], np.cumsum(steps)))
    tab = _tab(t, x=a * t + b)
    out = resample(tab, rate, gap_s=2.0)
    assert out.t[0] == 0.0 and np.allclose(np.diff(out.t), 1 / rate)
    assert out.t[-1] <= t[-1] + 1e-9
    scale = 1.0 + abs(a) * t[-1] + abs(b)
    assert np.allclose(out.array(["x"])[:, 0], a * out.t + b, rtol=0, atol=1e-9 * scale)


def test_upsampling_by_hand() -> None:
    out = resample(_tab([0, 1, 2], x=[0, 10, 40]), 4.0)
    assert np.allclose(out.t, np.arange(9) * 0.25)
    assert np.allclose(out.array(["x"])[:, 0], [0, 2.5, 5, 7.5, 10, 17.5, 25, 32.5, 40])
    hold = resample(_tab([0, 1, 2], x=[0, 10, 40]), 2.0, method="previous")
    assert np.allclose(hold.array(["x"])[:, 0], [0, 0, 10, 10, 40])


def test_time_gap_splits_and_is_not_filled() -> None:
    t = np.r_[np.arange(10.0), np.arange(20.0, 25.0)]
    out = resample(_tab(t, x=t), 2.0)
    # no grid sample strictly between 9 s and 20 s
    assert not np.any((out.t > 9.0) & (out.t < 20.0))
    assert np.all(np.isfinite(out.array(["x"])))
    assert out.meta["resample"]["time_gaps"] == [[9.0, 20.0]]
    assert any("1 time gap(s)" in n for n in out.notes)
    assert segments(out) == [(0, 19), (19, 28)]


def test_missing_values_stay_missing_unless_bridging_asked() -> None:
    t = np.arange(10.0)
    x = t.copy()
    x[4] = np.nan
    out = resample(_tab(t, x=x, y=t), 2.0)
    xs = out.array(["x"])[:, 0]
    # every grid sample that needs sample 4 (3 < t < 5) is missing, for x only
    need = (out.t > 3) & (out.t < 5)
    assert np.all(np.isnan(xs[need])) and np.all(np.isfinite(xs[~need]))
    assert np.all(np.isfinite(out.array(["y"])))
    assert "bridged" not in out.meta
    br = resample(_tab(t, x=x, y=t), 2.0, bridge_s=2.0)
    assert np.allclose(br.array(["x"])[:, 0], br.t)  # linear across the gap
    assert br.meta["bridged"] == {"x": [[3.5, 4.5]]}
    assert any("bridged gaps of at most 2 s" in n for n in br.notes)
    u = usability(br)
    assert np.array_equal(u.reasons[need] & BRIDGED, np.full(need.sum(), BRIDGED))
    assert u.mask.sum() == len(br) - need.sum()
    assert usability(br, allow_bridged=True).mask.all()
    # the gap is wider than bridge_s: stays missing
    nb = resample(_tab(t, x=x), 2.0, bridge_s=1.5)
    assert np.all(np.isnan(nb.array(["x"])[:, 0][need]))


def test_bridging_a_time_gap() -> None:
    t = np.array([0.0, 1.0, 2.0, 4.0, 5.0])
    out = resample(_tab(t, x=t), 1.0, bridge_s=2.0)
    assert np.allclose(out.t, [0, 1, 2, 3, 4, 5]) and np.allclose(out.array(["x"])[:, 0], out.t)
    assert out.meta["bridged"] == {"x": [[3.0, 3.0]]}
    assert np.array_equal(resample(_tab(t, x=t), 1.0).t, t)


def test_mean_downsampling() -> None:
    t = np.arange(0, 10, 0.1)
    out = resample(_tab(t, x=np.arange(t.size)), 1.0, method="mean")
    # cell [k - 0.5, k + 0.5): source samples 10k-5 .. 10k+4
    assert out.array(["x"])[0, 0] == pytest.approx(np.mean(np.arange(0, 5)))
    assert out.array(["x"])[3, 0] == pytest.approx(np.mean(np.arange(25, 35)))
    with pytest.raises(DataError, match="only downsamples"):
        resample(_tab(t, x=t), 100.0, method="mean")


def test_usability_reasons_and_short_segments() -> None:
    t = np.arange(20.0)
    x = np.ones(20)
    x[5] = np.nan
    u = usability(_tab(t, x=x, y=t), min_segment_s=6.0)
    assert u.reasons[5] == MISSING
    assert np.all(u.reasons[:5] == SHORT)  # 5 s < 6 s
    assert u.segments == [(6, 20)]
    assert "14 of 20 samples usable" in u.summary()
    assert u.counts() == {"missing": 1, "short": 5}
    extra = np.zeros(20, np.uint32)
    extra[10] = 1 << 3
    u2 = usability(_tab(t, x=x, y=t), extra=extra)
    assert u2.segments == [(0, 5), (6, 10), (11, 20)]
    with pytest.raises(DataError, match="one entry per sample"):
        usability(_tab(t, x=x), extra=np.zeros(3))


@pytest.mark.parametrize("kwargs, msg", [
    ({"rate_hz": 0.0}, r"rate_hz: expected a rate in Hz in \(0, inf\), got 0.0"),
    ({"rate_hz": 1.0, "method": "cubic"},
     "unknown resampling method 'cubic'; allowed: auto, cell, linear, previous, mean"),
    ({"rate_hz": 1.0, "bridge_s": -1.0}, "bridge_s must be >= 0"),
    ({"rate_hz": 1.0, "gap_s": 0.0}, "gap_s must be a positive number"),
])
def test_bad_arguments(kwargs: dict, msg: str) -> None:
    with pytest.raises(DataError, match=msg):
        resample(_tab([0, 1, 2], x=[1, 2, 3]), **kwargs)


# --- decimation with an anti-alias step (method "cell", the default when downsampling) --------
def _ten_hz(x, seconds: float = 60.0) -> Table:
    t = np.arange(round(seconds * 10)) / 10.0
    return _tab(t, x=x(t) if callable(x) else x)


def test_downsampling_uses_the_cell_mean_with_weights_quarter_half_quarter() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(size=600)
    out = resample(_ten_hz(x), 5.0)
    assert out.meta["resample"]["method"] == "cell"
    assert any("cell mean, anti-aliased" in n for n in out.notes)
    y = out.array(["x"])[:, 0]
    # output k sits on source sample 2k; its cell [t - 0.1, t + 0.1] of the linear
    # interpolation weighs samples 2k-1, 2k, 2k+1 by 1/4, 1/2, 1/4 (by hand: two half-intervals
    # of 0.1 s, each the mean of its end values)
    k = np.arange(1, 299)
    np.testing.assert_allclose(y[k], 0.25 * x[2 * k - 1] + 0.5 * x[2 * k] + 0.25 * x[2 * k + 1],
                               rtol=0, atol=1e-12)
    # the ends: the cell shrinks to the first / last sample (no value from outside the record)
    assert y[0] == x[0]
    assert np.array_equal(out.t, np.arange(300) / 5.0)


def test_a_sine_above_the_new_nyquist_is_attenuated_and_a_slow_one_kept() -> None:
    # 10 -> 5 Hz: the gain of 1/4, 1/2, 1/4 at f is (1 + cos(2 pi f / 10)) / 2
    fast = resample(_ten_hz(lambda t: np.sin(2 * np.pi * 4.0 * t + 0.3)), 5.0).array(["x"])
    gain4 = (1 + np.cos(2 * np.pi * 4.0 / 10)) / 2  # 0.0955
    assert np.max(np.abs(fast[1:-1])) <= gain4 + 1e-12
    assert np.max(np.abs(fast[1:-1])) > 0.7 * gain4  # attenuated, not zeroed by the phase
    # linear interpolation (no anti-alias step) keeps the 4 Hz sine at full amplitude, aliased
    lin = resample(_ten_hz(lambda t: np.sin(2 * np.pi * 4.0 * t + 0.3)), 5.0, method="linear")
    assert np.max(np.abs(lin.array(["x"]))) > 0.9
    slow = resample(_ten_hz(lambda t: np.sin(2 * np.pi * 0.2 * t)), 5.0)
    np.testing.assert_allclose(slow.array(["x"])[1:-1, 0],
                               (1 + np.cos(2 * np.pi * 0.02)) / 2 * np.sin(2 * np.pi * 0.2
                                                                           * slow.t[1:-1]),
                               atol=1e-12)


@pytest.mark.parametrize("rate", [5.0, 3.0, 2.5, 1.0, 0.7])
def test_a_constant_stays_exactly_constant(rate: float) -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.08, 0.12, 500))  # irregular, about 10 Hz
    out = resample(_tab(t, x=np.full(t.size, 101.3)), rate)
    assert out.meta["resample"]["method"] == "cell"
    assert np.all(out.array(["x"]) == 101.3)


@pytest.mark.parametrize("rate", [5.0, 3.0, 2.0])
def test_a_step_keeps_its_mean(rate: float) -> None:
    x = lambda t: np.where(t >= 20.05, 130.0, 100.0)  # noqa: E731
    tab = _ten_hz(x)
    out = resample(tab, rate)
    y, tg = out.array(["x"])[:, 0], out.t
    T = 1 / rate
    inner = (tg > 1.0) & (tg < 58.0)  # cells inside the record: full size
    a, b = tg[inner][0] - T / 2, tg[inner][-1] + T / 2
    # the integral of the source's linear interpolation over the same span, by hand
    ts = tab.t
    xs = tab.array(["x"])[:, 0]
    fine = np.linspace(a, b, 200_001)
    ref = np.trapezoid(np.interp(fine, ts, xs), fine)
    assert np.sum(y[inner]) * T == pytest.approx(ref, rel=1e-6)
    # far from the step the level is exact, at it the cell averages the two levels
    assert np.all(y[tg < 19.0] == 100.0) and np.all(y[tg > 21.0] == 130.0)
    assert np.all((y >= 100.0) & (y <= 130.0))


def test_cell_mean_never_reaches_across_a_gap_or_a_missing_value() -> None:
    t = np.concatenate([np.arange(0, 10, 0.1), np.arange(20, 30, 0.1)])
    x = np.where(t < 15, 0.0, 100.0)
    x[150] = np.nan  # one missing value at t = 25.0
    out = resample(_tab(t, x=x), 5.0)
    y, tg = out.array(["x"])[:, 0], out.t
    assert not np.any((tg > 9.9) & (tg < 20.0))  # the time gap: no sample inside
    assert np.all(y[tg < 10] == 0.0)  # the last cell before the gap sees only the zeros
    near = np.isfinite(y) & (tg >= 20)
    assert np.all(y[near] == 100.0)
    # the missing value: the same grid samples missing as linear interpolation leaves missing
    lin = resample(_tab(t, x=x), 5.0, method="linear").array(["x"])[:, 0]
    assert np.array_equal(np.isnan(y), np.isnan(lin)) and np.isnan(y).sum() == 1


def test_cell_mean_bridges_only_on_request_and_flags_it() -> None:
    t = np.arange(0, 10, 0.1)
    x = t.copy()
    x[50:53] = np.nan
    plain = resample(_tab(t, x=x), 5.0)
    assert np.isnan(plain.array(["x"])).sum() == 2 and "bridged" not in plain.meta
    br = resample(_tab(t, x=x), 5.0, bridge_s=0.5)
    y = br.array(["x"])[:, 0]
    assert np.all(np.isfinite(y)) and np.allclose(y, br.t, atol=1e-12)  # linear across
    assert br.meta["bridged"]["x"] == [[5.0, 5.2]]  # the cells that use the bridged stretch


def test_upsampling_and_same_rate_stay_linear() -> None:
    up = resample(_tab([0, 1, 2], x=[0, 10, 40]), 4.0)
    assert up.meta["resample"]["method"] == "linear"
    jitter = resample(_tab([0.0, 0.201, 0.399, 0.6], x=[0, 1, 2, 3]), 5.0)
    assert jitter.meta["resample"]["method"] == "linear"
