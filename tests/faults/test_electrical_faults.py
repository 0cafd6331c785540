"""Electrical failure modes: injected in the voltage domain, seen as engineering values."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.electrical import SEED_ELECTRICAL, LinearTransducer, range_codes
from sfdia.errors import ConfigError
from sfdia.evaluation.sweep_spec import SweepSpec
from sfdia.faults import Fault, FaultInjector, fault_from_dict, inject, parse_fault_spec

NAMES = ["AT", "BP", "CT", "FP"]
CT = SEED_ELECTRICAL["CT"]


@pytest.fixture(scope="module")
def signals():
    t = np.arange(0, 1000) / 10.0
    y = np.column_stack([20 + 0 * t, 200 + 50 * np.sin(t / 10), 85 + 0.05 * t, 500 + 0 * t])
    return t, y


def test_shorts_and_open_give_the_rail_values(signals):
    t, y = signals
    faults = [Fault("BP", "short_gnd", 10.0, end_s=20.0), Fault("CT", "open", 30.0, end_s=40.0),
              Fault("FP", "short_supply", 50.0, end_s=60.0), Fault("FP", "open", 70.0)]
    out = inject(t, y, NAMES, faults)
    # BP 0.01 V/kPa through 0: 0 V reads 0 kPa; FP 0.5 V + 0.004 V/kPa: 5 V reads 1125 kPa,
    # its open input (0 V, pull-down) reads -125 kPa
    assert np.all(out[100:200, 1] == 0.0)
    assert np.allclose(out[500:600, 3], 1125.0) and np.allclose(out[700:, 3], -125.0)
    # an open NTC: the pull-up lifts the pin to 5 V, converted 1 mV below the rail (very cold)
    assert np.allclose(out[300:400, 2], CT.to_value(5.0 - 1e-3)) and out[300, 2] < -80
    # outside the fault windows nothing changes
    assert np.array_equal(out[:100], y[:100]) and np.array_equal(out[200:300, 1], y[200:300, 1])
    # each of these is out of the EMS's voltage range
    assert (range_codes(SEED_ELECTRICAL["BP"], out[100:200, 1]) == 4).all()
    assert (range_codes(CT, out[300:400, 2]) == 3).all()
    assert (range_codes(SEED_ELECTRICAL["FP"], out[500:600, 3]) == 3).all()
    assert (range_codes(SEED_ELECTRICAL["FP"], out[700:, 3]) == 4).all()


def test_supply_shift_scales_the_ratiometric_output(signals):
    t, y = signals
    out = inject(t, y, NAMES, [Fault("FP", "supply_shift", 0.0, amplitude=-0.5),
                               Fault("BP", "supply_shift", 0.0, amplitude=0.25)])
    # FP 500 kPa is 2.5 V; at 4.5 V supply 2.25 V, which the EMS reads as (2.25 - 0.5)/0.004
    assert np.allclose(out[:, 3], 437.5)
    # BP through the origin: a pure gain of 5.25 / 5
    assert np.allclose(out[:, 1], y[:, 1] * 1.05)
    # an NTC divider: 85 °C at 4.5 V supply reads warmer (lower voltage), inside the limits
    ct = inject(t, y, NAMES, [Fault("CT", "supply_shift", 0.0, amplitude=-0.5)])[:, 2]
    v = CT.to_volts(y[:, 2]) * 0.9
    assert np.allclose(ct, CT.to_value(v)) and np.all(ct > y[:, 2] + 1.0)
    assert not range_codes(CT, ct).any()


def test_config_transfer_function_is_used(signals):
    t, y = signals
    own = {"BP": LinearTransducer(offset_v=0.5, slope_v=0.008, open_v=5.0)}
    out = inject(t, y, NAMES, [Fault("BP", "open", 0.0)], electrical=own)
    assert np.allclose(out[:, 1], (5.0 - 0.5) / 0.008)
    with pytest.raises(ConfigError, match=r"fault on AT: mode short_gnd acts on the voltage; "
                                          r"sensor 'AT' has no electrical transfer function"):
        inject(t, y, NAMES, [Fault("AT", "short_gnd", 0.0)])
    with pytest.raises(ConfigError, match=r"supply_shift of -6.0 V leaves no supply"):
        FaultInjector([Fault("BP", "supply_shift", 0.0, amplitude=-6.0)], NAMES)


def test_streaming_equals_batch_with_nan(signals):
    t, y = signals
    y = y.copy()
    y[5:8, 2] = np.nan
    faults = [Fault("CT", "supply_shift", 0.0, amplitude=0.3, end_s=50.0),
              Fault("CT", "short_gnd", 60.0), Fault("BP", "open", 20.0, end_s=25.0)]
    batch = inject(t, y, NAMES, faults)
    inj = FaultInjector(faults, NAMES)
    stream = np.array([inj.apply(tt, yy) for tt, yy in zip(t, y, strict=True)])
    assert np.array_equal(batch, stream, equal_nan=True)
    assert np.isnan(batch[5:8, 2]).all()  # no reading stays no reading


def test_parsing_and_validation():
    assert parse_fault_spec("CT:open:100") == Fault("CT", "open", 100.0)
    assert parse_fault_spec("FP:supply_shift:50:-0.5") == Fault("FP", "supply_shift", 50.0,
                                                                 amplitude=-0.5)
    with pytest.raises(ConfigError, match=r"mode open takes no amplitude"):
        fault_from_dict({"sensor": "CT", "mode": "open", "start_s": 1.0, "amplitude": 1.0})
    with pytest.raises(ConfigError, match=r"supply_shift needs amplitude \(volts"):
        fault_from_dict({"sensor": "CT", "mode": "supply_shift", "start_s": 1.0})
    with pytest.raises(ConfigError, match=r"not for mode supply_shift"):
        Fault("CT", "supply_shift", 1.0, amplitude_pct_range=10.0)


def test_sweeps_take_the_circuit_modes_without_amplitude():
    SweepSpec.from_dict({"modes": ["open", "short_gnd", "short_supply"], "onsets": 2}, "s")
    with pytest.raises(ConfigError, match=r"supply_shift cannot be swept"):
        SweepSpec.from_dict({"modes": ["supply_shift"], "amplitudes_pct_range": [1.0]}, "s")
