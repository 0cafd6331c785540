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
    ({"rate_hz": 0.0}, "rate_hz must be a positive number"),
    ({"rate_hz": 1.0, "method": "cubic"}, "unknown resampling method 'cubic'; allowed: linear"),
    ({"rate_hz": 1.0, "bridge_s": -1.0}, "bridge_s must be >= 0"),
    ({"rate_hz": 1.0, "gap_s": 0.0}, "gap_s must be a positive number"),
])
def test_bad_arguments(kwargs: dict, msg: str) -> None:
    with pytest.raises(DataError, match=msg):
        resample(_tab([0, 1, 2], x=[1, 2, 3]), **kwargs)
