"""The demo's cycle-statistics checks (seed Tables 14–16, 37), from constructed results: an
accommodated run outside the 40 CFR 1065.514 limits, and a run with sfdia in the loop outside
the E178 limits of the runs without it, are each reported; the report section shows them."""

from __future__ import annotations

import numpy as np

from sfdia.demo.experiment import (
    REPEAT_QUANTITIES,
    DemoConfig,
    DemoResult,
    RunRecord,
    failed_checks,
    repeat_statistics,
)
from sfdia.demo.report import _cyclestats_section
from sfdia.evaluation.cyclestats import CycleLimits, validate_cycle

LIM = CycleLimits(500.0, 2000.0, 2000.0, 300.0)


def _validation(torque_gain: float):
    rng = np.random.default_rng(0)
    n, m = rng.uniform(600, 1900, 100), rng.uniform(50, 1800, 100)
    return validate_cycle(n, m, n, torque_gain * m, LIM, work_kwh=9.8, reference_work_kwh=10.0)


def _run(name: str, variant: str, mode: str) -> RunRecord:
    return RunRecord(name, variant, mode, None, {"false_accommodations": [], "faults": []})


def _repeats(work_with: float) -> dict:
    base = {"work_kwh": 10.0, "hc_g_kwh": 0.2, "nox_g_kwh": 3.0, "co_g_kwh": 2.0,
            "co2_g_kwh": 750.0, "bsfc_g_kwh": 238.0}
    runs = [{**{k: v * (1 + d) for k, v in base.items()}, "noise_seed": s}
            for s, d in ((1, 0.0), (2, 0.001), (3, -0.001))]
    loop = [{**r, "accommodated_s": 0.0} for r in runs]
    loop[1] = {**loop[1], "work_kwh": work_with}
    return {"baseline": runs, "sfdia": loop}


def _result(torque_gain: float, work_with: float) -> DemoResult:
    runs = [_run("BP step without accommodation", "ours", "BP-step-noacc"),
            _run("ours FM1", "ours", "FM1")]
    return DemoResult(DemoConfig.make(quick=True), [], {}, {}, {}, runs,
                      None,  # type: ignore[arg-type]  (no baseline table needed)
                      repeats=_repeats(work_with),
                      cycle_validation={"BP step without accommodation": _validation(0.5),
                                        "ours FM1": _validation(torque_gain)})


def test_everything_within_limits_passes():
    res = _result(1.0, 10.005)
    assert failed_checks(res) == []
    stats = repeat_statistics(res)
    assert set(stats) == {"baseline", "sfdia"} and set(stats["baseline"]) == set(REPEAT_QUANTITIES)
    md = _cyclestats_section(res)
    assert "seed Table 15" in md and "all met" in md and "1.1547" in md


def test_an_accommodated_run_outside_the_limits_and_a_run_outside_e178_are_reported():
    res = _result(0.8, 10.5)
    problems = failed_checks(res)
    # the failed run without accommodation is reported, not a failed check (the seed's own
    # question: did the engine still meet the limits?)
    assert len(problems) == 2, problems
    assert problems[0].startswith("ours FM1: outside the 40 CFR 1065.514 limits (torque slope")
    assert "noise seed 2" in problems[1] and "work outside" in problems[1]
    md = _cyclestats_section(res)
    assert "**outside: torque slope" in md and "**no**" in md
