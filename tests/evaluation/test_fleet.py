"""The fleet evaluation: every engine of a population fault-free and with faults, per-run rows,
a summary and a document that records what produced it."""

from __future__ import annotations

import json

import pytest

from sfdia.evaluation.fleet import SCHEMA, evaluate_fleet, in_domain
from sfdia.faults import Fault
from sfdia.plant.population import Population


@pytest.fixture(scope="module")
def fleet_result(small_hdde9_model):
    model = small_hdde9_model
    # the nominal engine twice (the small model knows no other): the plumbing, not the spread
    pop = Population(engines=2, cycle="whtc", run_s=240.0, spread=False, ambient_c=(20.0, 25.0),
                     ambient_kpa=(101.3,), starts=("hot",), aging=(0.0,))
    H = 0.5 * (model.validation_range["BP"][1] - model.validation_range["BP"][0])
    sets = {"BP step": [Fault("BP", "step", 120.0, amplitude=H)]}
    return model, pop, evaluate_fleet(model, model.settings, pop, sets, rate_hz=5.0,
                                      closed_loop=False)


def test_every_engine_runs_fault_free_and_with_each_fault_set(fleet_result):
    _model, _pop, res = fleet_result
    rows = res.rows()
    assert [(r["engine"], r["mode"]) for r in rows] == [(0, "nominal"), (0, "BP step"),
                                                        (1, "nominal"), (1, "BP step")]
    assert [r["variant"] for r in rows[::2]] == ["nominal", "nominal"]
    assert sorted(r["ambient_c"] for r in rows[::2]) == [20.0, 25.0]
    for r in rows:
        assert 0.0 <= r["in_domain"] <= 1.0
        assert r["hours"] == pytest.approx(240.0 / 3600.0)
    # a step of half the validation range on BP is caught on both engines; isolated right
    # where the fault run had no other episode (the small model has one FP excursion on one)
    for r in rows[1::2]:
        assert r["BP_accommodated_s"] is not None and r["BP_accommodated_s"] < 5.0
        assert r["BP_isolated"] is (r["false_accommodations"] == 0)
    s = res.summary()
    assert s["runs"] == 4 and s["nominal_hours"] == pytest.approx(2 * 240.0 / 3600.0)
    d = s["delays"]["BP step"]["BP"]
    assert d["missed"] == 0 and d["cases"] == 2
    assert d["max_s"] == max(r["BP_accommodated_s"] for r in rows[1::2])
    assert s["false_accommodations_nominal"] == sum(r["false_accommodations"] for r in rows[::2])


def test_the_document_records_versions_population_and_settings(fleet_result):
    model, pop, res = fleet_result
    doc = json.loads(json.dumps(res.document("m")))
    assert doc["schema"] == SCHEMA and doc["sfdia"] and doc["numpy"]
    assert doc["population"] == pop.to_dict()
    assert doc["settings"]["adaptation"] == model.settings.adaptation
    assert doc["fault_sets"]["BP step"][0]["sensor"] == "BP"
    assert len(doc["runs"]) == 4


def test_in_domain_is_the_share_inside_the_training_ranges(small_hdde9_model):
    import numpy as np

    model = small_hdde9_model
    m = len(model.config.names)
    mid = model.lo[:m] + 0.5 * model.span[:m]
    S = np.tile(mid, (4, 1))
    S[1, 0] = model.lo[0] - 1.0  # below the training range
    S[2, 3] = model.lo[3] + model.span[3] + 1.0  # above it
    assert in_domain(model, S) == pytest.approx(0.5)


def test_dump_and_load_rebuild_the_same_result(fleet_result):
    from sfdia.evaluation.fleet import FleetResult

    _model, _pop, res = fleet_result
    back = FleetResult.load(json.loads(json.dumps(res.dump())))
    assert back.rows() == res.rows() and back.summary() == res.summary()
    assert back.document("m") == res.document("m")


def test_the_evaluation_fleet_keeps_apart_from_training_populations():
    from sfdia.evaluation.fleet import EVAL_FLEET_SPREAD_BASE, evaluation_fleet
    from sfdia.plant.population import EVAL_SPREAD_BASE

    pop = evaluation_fleet(5, 7, run_s=600.0)
    assert EVAL_FLEET_SPREAD_BASE + pop.engines <= EVAL_SPREAD_BASE
    runs = pop.runs()
    assert [r.variant.split("random:")[1] for r in runs] == [str(100 + e) for e in range(5)]
    assert {r.duration_s for r in runs} == {600.0} and {r.cycle for r in runs} == {"whtc"}
