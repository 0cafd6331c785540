"""The demo's fleet verdict: met / not met computed from a fleet summary's numbers."""

from __future__ import annotations

from sfdia.demo.experiment import FLEET_TARGET_DELAY_S, fleet_targets


def _summary(fa_nominal: int, fa_faults: int, delays: dict) -> dict:
    return {"false_accommodations_nominal": fa_nominal,
            "false_accommodations_fault_runs": fa_faults, "delays": delays}


def _d(median, mx, missed=0, cases=3):
    return {"median_s": median, "max_s": mx, "missed": missed, "cases": cases}


def test_every_target_met():
    delays = {m: {s: _d(0.5 * v, v) for s, v in per.items()}
              for m, per in FLEET_TARGET_DELAY_S.items()}
    met, unmet = fleet_targets(_summary(0, 0, delays))
    assert unmet == [] and len(met) == 2 + 6


def test_a_false_accommodation_a_slow_sensor_and_a_miss_are_not_met():
    delays = {m: {s: _d(0.5 * v, v) for s, v in per.items()}
              for m, per in FLEET_TARGET_DELAY_S.items()}
    delays["FM1"]["CT"] = _d(2.0, 5.01)  # just over the 5 s target
    delays["FM2"]["BP"] = _d(10.0, 12.0, missed=1)  # fast where caught, but one missed
    met, unmet = fleet_targets(_summary(0, 2, delays))
    assert len(unmet) == 3 and len(met) == 1 + 4
    assert any("fault runs" in u for u in unmet)
    assert any(u.startswith("FM1 CT: up to 5.01 s") for u in unmet)
    assert any(u.startswith("FM2 BP: 1 of 3 never") for u in unmet)
