"""The FMI chooser on failures of known nature."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.j1939.codec import Reason
from sfdia.j1939.fmi import Nature, choose_fmi
from sfdia.signals import SensorSpec

BP = SensorSpec("BP", "kPa", 50.0, 500.0, "monitored", 102)
T = np.arange(200) * 0.1
RNG = np.random.default_rng(5)
TRUE = 200.0 + 50.0 * np.sin(T / 3.0)
NOISE = RNG.normal(0.0, 0.5, T.size)


def fmi(measured, reason=Reason.OK, **kw):
    return choose_fmi(BP, measured, TRUE + NOISE * 0.2, T, reason, **kw)


@pytest.mark.parametrize("reason,code", [(Reason.TIMEOUT, 9), (Reason.ERROR, 19),
                                         (Reason.NOT_AVAILABLE, 19), (Reason.RESERVED, 19)])
def test_reasons(reason, code):
    assert choose_fmi(BP, reason=reason).fmi == code


def test_out_of_range():
    assert fmi(np.full(T.size, 600.0)).fmi == 0
    assert fmi(np.full(T.size, 20.0)).fmi == 1


def test_bias_severity():
    assert fmi(TRUE + 100.0 + NOISE).fmi == 16  # 100 kPa of a 450 kPa span: moderately severe
    assert fmi(TRUE + 20.0 + NOISE).fmi == 15
    c = fmi(TRUE - 100.0 + NOISE)
    assert c.fmi == 18 and c.nature == Nature.BIAS_LOW
    assert fmi(TRUE - 20.0 + NOISE).fmi == 17


def test_drift():
    c = fmi(TRUE + 5.0 * T + NOISE)
    assert (c.fmi, c.nature) == (20, Nature.DRIFT_HIGH)
    assert fmi(TRUE - 5.0 * T + NOISE).fmi == 21


def test_erratic_and_stuck():
    assert fmi(TRUE + RNG.normal(0, 40, T.size)).fmi == 2
    spikes = TRUE + NOISE
    spikes[::7] += 150.0
    assert fmi(spikes).fmi == 2
    c = fmi(np.full(T.size, 210.0))
    assert (c.fmi, c.nature) == (2, Nature.STUCK)


def test_gain_error():
    c = fmi(1.3 * TRUE + NOISE - 60.0)
    assert (c.fmi, c.nature) == (13, Nature.GAIN)


def test_degenerate_windows():
    assert choose_fmi(BP).fmi == 2
    assert choose_fmi(BP, np.full(5, np.nan), np.zeros(5)).fmi == 2
    assert choose_fmi(BP, np.array([200.0, 201.0]), np.array([200.0, 200.0])).fmi == 2


def test_flat_reading_against_a_moving_estimate_is_a_bias_not_a_gain_error():
    """A sensor that reads a near-constant value while the engine moves: e = y − ŷ correlates
    with ŷ (slope −1), yet y does not follow ŷ, so it is no calibration (gain) error."""
    c = fmi(np.full(T.size, 330.0) + NOISE * 0.3)
    assert c.nature != Nature.GAIN
    assert c.fmi in (15, 16)
