"""The EMS's own out-of-range check: voltage limits, substitute values, off by default."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.electrical import SEED_ELECTRICAL
from sfdia.errors import ConfigError
from sfdia.faults import Fault
from sfdia.plant import EngineSimulator
from sfdia.plant.ems import EMS_SUBSTITUTES, EmsRangeCheck, eidx, ems_vector
from sfdia.plant.sensors import SENSOR_NAMES
from sfdia.plant.simulator import run_open_loop

NAMES = list(SENSOR_NAMES)


def test_range_check_substitutes_and_codes():
    chk = EmsRangeCheck(NAMES, dict(SEED_ELECTRICAL))
    view = np.array([20.0, 200.0, 300.0, 90.0, 85.0, 400.0, 40.0, 1200.0, 1000.0])
    out, codes = chk.apply(view)
    assert np.array_equal(out, view) and not codes.any()
    # BP 460 kPa is 4.60 V (> 4.55 V); CT -45 °C is above 4.92 V; FP -60 kPa is 0.26 V (< 0.3 V)
    bad = view.copy()
    bad[[1, 4, 5]] = [460.0, -45.0, -60.0]
    out, codes = chk.apply(bad)
    assert list(codes[[1, 4, 5]]) == [3, 3, 4] and not codes[[0, 2, 3, 6, 7, 8]].any()
    assert list(out[[1, 4, 5]]) == [EMS_SUBSTITUTES[n][0] for n in ("BP", "CT", "FP")]
    # just inside the limits: 454 kPa is 4.54 V
    bad[1] = 454.0
    assert chk.apply(bad)[1][1] == 0
    # the boost loop is frozen only while BP is out of range
    E = ems_vector()
    assert chk.calibration(E, np.zeros(9, dtype=np.int8)) is E
    E2 = chk.calibration(E, codes)
    assert E2[eidx("kp_vgt")] == 0.0 and E2[eidx("ki_vgt")] == 0.0 and E[eidx("kp_vgt")] > 0
    # a NaN reading (no value) is no range fault
    nan = view.copy()
    nan[1] = np.nan
    assert not chk.apply(nan)[1].any()


def test_no_substitute_is_a_clear_error():
    from sfdia.electrical import LinearTransducer

    with pytest.raises(ConfigError, match=r"no substitute value for OP"):
        EmsRangeCheck(NAMES, {"OP": LinearTransducer(0.5, 0.004, limits_v=(0.2, 4.8))})


def test_open_thermistor_seen_by_the_ems_and_substituted():
    kw = {"rate_hz": 10.0, "seed": 1, "duration_s": 40.0}
    fault = [Fault("CT", "open", 20.0, end_s=30.0)]
    sim = EngineSimulator(**kw, ems_range_check=True)
    tab = run_open_loop(sim, fault)
    codes = sim.ems_fault_codes()
    t = tab.t
    on = (t >= 20.0) & (t < 30.0)
    # the pull-up lifts the open NTC input to 5 V: above 4.92 V, FMI 3, exactly while it lasts
    assert np.all(codes["CT"][on] == 3) and not codes["CT"][~on].any()
    assert not codes["BP"].any() and not codes["FP"].any()
    assert np.array_equal(tab.array(["ems_fmi_CT"])[:, 0], codes["CT"].astype(float))
    # without the check the EMS takes the open circuit's -92 °C at face value: cold-engine timing
    # advance (0.08 deg/K below 80 °C, capped) and no EGR; with it, its 90 °C substitute: neither
    off = EngineSimulator(**kw)
    tab_off = run_open_loop(off, fault)
    assert "ems_fmi_CT" not in tab_off.channels and off.ems_fault_codes() == {}
    soi_on, soi_off = (x.array(["soi_deg"])[on, 0].mean() for x in (tab, tab_off))
    assert soi_off > soi_on + 5.0
    before = (t >= 10.0) & (t < 20.0)
    assert np.array_equal(tab.array(["soi_deg"])[before], tab_off.array(["soi_deg"])[before])


def test_off_by_default_and_on_without_faults_changes_nothing():
    kw = {"rate_hz": 10.0, "seed": 2, "duration_s": 20.0}
    a = EngineSimulator(**kw).run()
    b = EngineSimulator(**kw, ems_range_check=True).run()
    for c in a.channels:
        assert np.array_equal(a.array([c]), b.array([c]), equal_nan=True), c
    assert set(b.channels) - set(a.channels) == {"ems_fmi_BP", "ems_fmi_CT", "ems_fmi_FP"}
    with pytest.raises(ConfigError, match=r"ems_range_check"):
        EngineSimulator(**kw, ems_range_check="yes")
