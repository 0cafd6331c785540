"""WHTC de-normalisation and the seeded composite cycles."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.plant.cycles import make_cycle, max_torque, whtc_speed


def test_whtc_denormalisation():
    c = make_cycle("whtc")
    assert c.t.size == 1800 and c.duration_s == 1800.0
    # GTR No. 4 rule with n_idle 500, n_lo 749, n_pref 1225, n_hi 1922 rpm
    k = (0.45 * 749 + 0.45 * 1225 + 0.1 * 1922 - 500) * 2.0327 / 100
    assert whtc_speed(100.0) == pytest.approx(100 * k + 500)
    assert c.speed_rpm.min() == pytest.approx(500.0)
    assert c.speed_rpm.max() <= 100 * k + 500 + 1e-9
    # motoring rows have no torque demand
    assert c.motoring.sum() > 300
    assert np.all(np.isnan(c.torque_nm[c.motoring]))
    assert np.all(c.torque_nm[~c.motoring] <= max_torque(c.speed_rpm[~c.motoring]) + 1e-9)


def test_whtc_positive_work_as_plant_md():
    assert make_cycle("whtc").positive_work_kwh() == pytest.approx(28.1, rel=0.01)


def test_default_durations_and_truncation():
    assert make_cycle("training").duration_s == pytest.approx(3.6 * 3600)
    assert make_cycle("validation").duration_s == pytest.approx(1.17 * 3600)
    assert make_cycle("whtc", duration_s=300).duration_s == pytest.approx(300)
    assert make_cycle("urban", duration_s=500).duration_s == pytest.approx(500)


def test_generated_cycles_seeded_and_reproducible():
    a = make_cycle("training", seed=3, duration_s=2000)
    b = make_cycle("training", seed=3, duration_s=2000)
    c = make_cycle("training", seed=4, duration_s=2000)
    assert np.array_equal(a.speed_rpm, b.speed_rpm)
    assert np.array_equal(a.torque_nm, b.torque_nm, equal_nan=True)
    assert not np.array_equal(a.speed_rpm, c.speed_rpm)


def test_training_covers_the_operating_range_and_conditions():
    c = make_cycle("training", seed=0)
    assert c.speed_rpm.min() <= 520 and c.speed_rpm.max() >= 1900
    frac = c.torque_nm / max_torque(c.speed_rpm)
    assert np.nanmax(frac) > 0.9 and c.motoring.any()
    assert c.ambient_c.max() - c.ambient_c.min() > 20
    assert c.ambient_kpa.min() < 90
    assert len(c.soak_s) >= 2 and c.soak_s[0] == 0.0  # cold starts
    kinds = {k for _, _, k in c.segments}
    assert {"steady", "ramps", "urban", "highway", "cold start + warm-up"} <= kinds


def _windows(c, w=30):
    x = np.column_stack([c.speed_rpm / 2000.0,
                         np.nan_to_num(c.torque_nm, nan=-100.0) / 2200.0])
    v = np.lib.stride_tricks.sliding_window_view(x, (w, 2))[:, 0]
    return v.reshape(v.shape[0], -1)


def _moving(win):
    """Windows whose speed or torque keeps moving (idle or a hold looks alike everywhere)."""
    v = win.reshape(win.shape[0], -1, 2)
    return win[np.abs(np.diff(v, axis=1)).mean(axis=1).max(axis=1) > 0.005]


def test_training_validation_and_whtc_never_overlap():
    tr = make_cycle("training", seed=0)
    va = make_cycle("validation", seed=0)
    wh = make_cycle("whtc")
    wt = _moving(_windows(tr)[::60])
    for other in (va, wh):
        wo = _windows(other)
        d = np.sqrt(((wt[:, None, :] - wo[None, :, :]) ** 2).mean(axis=2)).min()
        assert d > 0.002
    wv = _moving(_windows(va)[::30])
    d = np.sqrt(((wv[:, None, :] - _windows(wh)[None, :, :]) ** 2).mean(axis=2)).min()
    assert d > 0.002


def test_bad_cycle_name_and_csv(tmp_path):
    with pytest.raises(ConfigError, match="unknown cycle 'nope'; allowed: whtc"):
        make_cycle("nope")
    with pytest.raises(ConfigError, match="duration_s"):
        make_cycle("whtc", duration_s=-1)
    p = tmp_path / "c.csv"
    p.write_text("time_s,speed_rpm,torque_nm\n0,600,100\n1,800,\n2,1000,500\n")
    c = make_cycle(str(p))
    assert c.motoring.tolist() == [False, True, False]
    assert c.duration_s == 3.0
