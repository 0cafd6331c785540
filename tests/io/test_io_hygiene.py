"""Real-data hygiene checks on a synthetic trip where every defect is placed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import DataError
from sfdia.io.hygiene import HygienePolicy, check
from sfdia.io.resample import (
    ENGINE_OFF,
    ENGINE_START,
    GAP,
    GLITCH,
    OUT_OF_RANGE,
    RESET,
    STALE,
)
from sfdia.io.table import Table
from sfdia.signals import config_from_dict

CFG = config_from_dict({
    "config": {"name": "car"},
    "sensors": {
        "MAP": {"unit": "kPa", "range": [10, 110], "role": "monitored"},
        "CT": {"unit": "degC", "range": [-40, 130], "role": "monitored"},
        "RPM": {"unit": "rpm", "range": [0, 7000]},
    },
})


def _trip(n: int = 300) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rng = np.random.default_rng(1)
    t = np.arange(n, dtype=float)
    rpm = 800 + 400 * np.sin(t / 17) ** 2 + rng.normal(0, 5, n)
    rpm[:10] = 0.0                          # engine off at key-on: 0..9 s
    mp = 30 + 20 * np.sin(t / 13) ** 2 + rng.normal(0, 0.5, n)
    ct = np.minimum(40 + t / 3, 90) + rng.normal(0, 0.2, n)
    clock = np.maximum(t - 10, 0)
    clock[200:] -= 150.0                    # a counter reset at 200 s (restart of the clock)
    clock = np.maximum(clock, 0)
    mp[150] = 105.0                         # glitch: one isolated sample
    ct[250:253] = 140.0                     # out of range (also not a glitch: 3 samples)
    cols = {"MAP": mp, "CT": ct, "RPM": rpm, "CLOCK": clock, "CONST": np.full(n, 255.0)}
    return t, cols


def test_every_defect_is_found_and_excluded() -> None:
    t, cols = _trip()
    # stale rows: the logger repeats one row from 100 s to 108 s
    for c in cols.values():
        c[101:109] = c[100]
    tab = Table.from_arrays(t, cols, {"MAP": "kPa", "CT": "degC", "RPM": "rpm", "CLOCK": "s"})
    tab.meta["clock_channel"] = "CLOCK"
    tab.meta["clock_jumps"] = [[60.0, 8.0]]
    rep = check(tab, CFG)
    r = rep.usable.reasons
    assert np.all(r[:10] & ENGINE_OFF) and not np.any(r[10:] & ENGINE_OFF)
    assert np.all(r[10:20] & ENGINE_START) and not np.any(r[20:] & ENGINE_START)
    assert np.all(r[101:109] & STALE) and not (r[100] & STALE)
    assert r[200] & RESET
    assert r[60] & GAP
    assert r[150] & GLITCH and np.count_nonzero(r & GLITCH) == 1
    assert np.all(r[250:253] & OUT_OF_RANGE) and np.count_nonzero(r & OUT_OF_RANGE) == 3
    kinds = {f.kind for f in rep.findings}
    assert {"engine_off", "engine_start", "stale", "reset", "gap", "glitch", "out_of_range",
            "constant"} <= kinds
    const = rep.by_kind("constant")
    assert [f.channel for f in const] == ["CONST"] and "always 255" in const[0].detail
    off = rep.by_kind("engine_off")[0]
    assert (off.start_s, off.end_s, off.samples) == (0.0, 9.0, 10)
    # every usable segment is at least min_segment_s long and contains no flagged sample
    for a, b in rep.usable.segments:
        assert b - a >= 30 and np.all(r[a:b] == 0)
    assert rep.mask.sum() == sum(b - a for a, b in rep.usable.segments)
    d = rep.to_dict()
    assert d["usable_samples"] == int(rep.mask.sum()) and d["reasons"]["engine_off"] == 10
    assert rep.notes()[0].startswith("hygiene: ")
    assert "engine_off (1):" in rep.summary()


def test_frozen_channel_reported_not_masked_by_default() -> None:
    t = np.arange(400.0)
    rpm = 800 + 50 * np.sin(t / 5)
    ct = np.r_[np.linspace(40, 88, 100), np.full(300, 88.0)]  # holds 88 for 300 s
    tab = Table.from_arrays(t, {"MAP": 30 + np.sin(t), "CT": ct, "RPM": rpm})
    rep = check(tab, CFG)
    fr = rep.by_kind("frozen")
    assert len(fr) == 1 and fr[0].channel == "CT" and fr[0].start_s == 99.0
    assert rep.mask.all()
    strict = check(tab, CFG, policy=HygienePolicy(mask_frozen=True))
    assert not strict.mask[150] and strict.mask[50]


def test_time_gap_and_no_rpm_channel() -> None:
    t = np.r_[np.arange(50.0), np.arange(80.0, 130.0)]
    tab = Table.from_arrays(t, {"A": np.sin(t), "B": np.cos(t)})
    rep = check(tab)
    assert rep.usable.reasons[50] & GAP
    assert rep.by_kind("gap")[0].detail == "no samples for 31 s"
    assert any("no engine-speed channel" in s for s in rep.skipped)
    assert any("no sensor configuration" in s for s in rep.skipped)
    assert rep.usable.segments == [(0, 50), (51, 100)]


def test_bad_policy_and_missing_channels() -> None:
    with pytest.raises(DataError, match="glitch_window must be an odd number"):
        HygienePolicy(glitch_window=4)
    with pytest.raises(DataError, match="stale_s must be a number >= 0"):
        HygienePolicy(stale_s=-1)
    tab = Table.from_arrays(np.arange(5.0), {"MAP": np.ones(5)})
    with pytest.raises(DataError, match=r"needs channel\(s\) CT, RPM that the data lacks"):
        check(tab, CFG)
    with pytest.raises(DataError, match="engine-speed channel 'N' is not in the data"):
        check(tab, rpm_channel="N")
