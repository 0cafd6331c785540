"""Commissioning (``SchemeSettings.commission_s``): a declared-healthy stretch after the warm-up in
which the scheme decides and learns nothing and re-calibrates each estimate to the engine at hand.

The hand-built model of test_per_sensor: G_1 = A_1 = X1 for monitored M1, G_2 = A_2 = 50 for M2.
The "engine" reads M1 = 5 + 1.1·X1 (a sensor chain that is 10 % steeper and 5 units high), so
without commissioning M1's residual 5 + 0.1·X1 crosses T_slow = 10 as soon as X1 > 50.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_per_sensor import BASE, T_SLOW, pair_model  # the hand-built model (same folder)

from sfdia.errors import ConfigError
from sfdia.scheme import Scheme, SchemeSettings

N = 200
COM = 60.0  # s of commissioning (1 Hz), after no warm-up


def engine(step_at: int | None = None, h: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(float(N))
    x1 = 40.0 + 30.0 * np.sin(2 * np.pi * t / 37.0)  # 10 … 70: the stretch spans the range
    S = np.empty((N, 3))
    S[:, 0] = x1
    S[:, 1] = 5.0 + 1.1 * x1
    S[:, 2] = 50.0
    if step_at is not None:
        S[step_at:, 1] += h
    return S, t


def test_without_commissioning_the_steeper_sensor_is_falsely_accommodated():
    S, t = engine()
    tr = Scheme(pair_model(), BASE).run(S, t)
    assert tr.AE[:, 0].any()
    first = int(np.flatnonzero(tr.AE[:, 0])[0])
    assert 5.0 + 0.1 * S[first, 0] > T_SLOW  # where the residual passes the threshold


def test_commissioning_fits_gain_and_offset_and_then_decides_on_the_corrected_residual():
    S, t = engine(step_at=150)
    st = BASE.with_(commission_s=COM)
    sch = Scheme(pair_model(), st)
    tr = sch.run(S, t)
    rep = sch.commissioning()
    assert rep["applied"] and rep["commission_s"] == COM
    m1 = rep["sensors"]["M1"]
    # least squares over the 60 samples of the stretch: exact for an exactly affine sensor
    assert m1["samples"] == 60
    assert m1["residual_bank"]["a"] == pytest.approx(5.0, abs=1e-9)
    assert m1["residual_bank"]["b"] == pytest.approx(1.1, abs=1e-12)
    assert m1["approximation_bank"]["b"] == pytest.approx(1.1, abs=1e-12)
    # M2's estimate never moves: an offset-only correction (0 here), b = 1
    m2 = rep["sensors"]["M2"]["residual_bank"]
    assert m2 == {"a": pytest.approx(0.0, abs=1e-12), "b": 1.0}
    # no decision during the stretch although the residual is over the threshold there
    assert not tr.AE[:60].any()
    assert np.abs(tr.R[:60, 0]).max() > T_SLOW
    # afterwards the corrected residual is zero until the real failure at 150, caught at once
    np.testing.assert_allclose(tr.R[60:150, 0], 0.0, atol=1e-9)
    assert not tr.AE[60:150].any()
    assert tr.AE[150, 0] and int(np.flatnonzero(tr.AE[:, 0])[0]) == 150
    # the accommodated value is the corrected estimate: the true reading of this engine
    np.testing.assert_allclose(tr.V[151:, 1], 5.0 + 1.1 * S[151:, 0], atol=1e-9)
    np.testing.assert_allclose(tr.G[60:, 0], 5.0 + 1.1 * S[60:, 0], atol=1e-9)
    # nothing is learned during the stretch
    assert not tr.learning[:60].any()
    # coverage: the estimate's range over the stretch, and how often it left it since
    lo, hi = S[:60, 0].min(), S[:60, 0].max()
    assert m1["estimate_range"] == pytest.approx([lo, hi])
    outside = np.mean((S[60:, 0] < lo) | (S[60:, 0] > hi))
    assert m1["samples_after"] == N - 60 and m1["outside_share"] == pytest.approx(outside)
    assert m1["outside_share"] < 0.1  # the stretch saw the whole sine


def test_commissioning_reports_operation_outside_the_stretch():
    S, t = engine()
    S[100:, 0] += 40.0  # later the engine runs where the stretch never was (X1 50 … 110)
    S[100:, 1] = 5.0 + 1.1 * S[100:, 0]
    sch = Scheme(pair_model(), BASE.with_(commission_s=COM))
    sch.run(S, t)
    com = sch.commissioning()
    m1 = com["sensors"]["M1"]
    hi = S[:60, 0].max()
    assert m1["outside_share"] == pytest.approx(np.mean(S[60:, 0] > hi))
    assert m1["outside_share"] > 0.3
    # and warns, naming the sensor and the share
    assert len(com["warnings"]) == 1
    assert com["warnings"][0].startswith(
        f"M1: the estimate was outside the commissioned range {100 * m1['outside_share']:.0f} %")
    # the stretch that saw the whole operating range: no warning
    S2, t2 = engine()
    sch2 = Scheme(pair_model(), BASE.with_(commission_s=COM))
    sch2.run(S2, t2)
    assert sch2.commissioning()["warnings"] == []


def test_commissioning_streaming_equals_batch():
    S, t = engine(step_at=150)
    st = BASE.with_(commission_s=COM, online_learning=True, eta_online=1e-3)
    tr = Scheme(pair_model(), st).run(S, t)
    b = Scheme(pair_model(), st)
    rows = [b.step(S[r], t[r]) for r in range(N)]
    np.testing.assert_array_equal(np.array([r[0] for r in rows]), tr.V)
    np.testing.assert_array_equal(np.array([r[1].G for r in rows]), tr.G)
    np.testing.assert_array_equal(np.array([r[1].AE for r in rows]), tr.AE)


def test_offset_only_when_the_gain_is_implausible_or_the_estimate_does_not_move():
    S, t = engine()
    S[:, 1] = 5.0 + 3.0 * S[:, 0]  # a gain of 3 is not an aged engine: offset only
    sch = Scheme(pair_model(), BASE.with_(commission_s=COM))
    sch.run(S, t)
    m1 = sch.commissioning()["sensors"]["M1"]["residual_bank"]
    assert m1["b"] == 1.0
    assert m1["a"] == pytest.approx(np.mean(S[:60, 1] - S[:60, 0]))
    # the defaults: no commissioning, the identity correction
    plain = Scheme(pair_model(), BASE)
    a = plain.run(S, t)
    assert not plain.commissioning()["applied"]
    assert plain.commissioning()["sensors"]["M1"]["residual_bank"] == {"a": 0.0, "b": 1.0}
    np.testing.assert_allclose(a.G[:, 0], S[:, 0], rtol=1e-15)


def test_invalid_commissioning_setting():
    with pytest.raises(ConfigError, match="commission_s: expected ≥ 0 seconds"):
        SchemeSettings(commission_s=-1.0)
    with pytest.raises(ConfigError, match="commission_s"):
        SchemeSettings(commission_s=float("inf"))
