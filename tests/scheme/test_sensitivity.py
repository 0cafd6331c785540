"""Sensitivity over ranges, not one case: steps from 1.5 × T_slow up on every monitored sensor,
both signs, several onsets, on a recording the model never saw — each caught within a bound,
only the failed sensor accommodated, and the nominal run clean."""

from __future__ import annotations

import pytest

from sfdia.evaluation.scenario import scenario_from_dict
from sfdia.evaluation.sweep import run_sweep
from sfdia.io.formats import write_table
from sfdia.synthetic import synthetic_table

#: delay bounds (s): the pressures as the issue asks of BP/FP, the slow temperature as of CT
BOUND = {"PRES": 10.0, "FUELP": 10.0, "TEMP": 30.0}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    p = tmp_path_factory.mktemp("sens") / "unseen.parquet"
    write_table(synthetic_table(1500.0, 5.0, seed=41), p)  # a seed no model was fitted on
    return p


@pytest.mark.parametrize("adaptation", ["protected", "seed"])
def test_steps_from_one_and_a_half_t_slow_up_are_caught_on_every_sensor(synth_model, recording,
                                                                         adaptation):
    scn = scenario_from_dict({
        "data": {"file": str(recording)},
        "scheme": {"adaptation": adaptation},
        "sweep": {"modes": ["step"], "amplitudes_T_slow": [1.5, 2.0, 3.0], "signs": [1, -1],
                  "onsets": 4, "first_onset_s": 200.0, "last_onset_s": 1100.0,
                  "window_s": 200.0}}, "sens.toml", names=synth_model.config.names,
        ranges=synth_model.ranges())
    sw = run_sweep(synth_model, scn)
    assert len(sw.results) == 3 * 3 * 2 * 4
    assert sw.nominal["false_accommodations"] == []
    late = []
    for r in sw.results:
        f = r["faults"][0]
        d = f["accommodated_s"]
        if d is None or d > BOUND[f["sensor"]]:
            late.append((f["sensor"], f["amplitude"], f["start_s"], d))
        elif adaptation == "protected":
            # the right sensor, and only it (the isolation matrix is diagonal)
            assert f["isolated_correctly"], (f["sensor"], f["start_s"], f["isolation"])
    if adaptation == "protected":
        assert late == []
        for s, row in sw.summary["isolation_matrix"].items():
            assert {k: v for k, v in row.items() if v} == {s: 24}
    else:
        # the seed's online learning absorbs some mid-size steps: the very defect the protected
        # adaptation removes (if this ever passes, the control no longer shows it)
        assert late
