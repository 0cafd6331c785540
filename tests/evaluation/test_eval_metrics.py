"""Metrics on hand-built traces where every answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.errors import DataError
from sfdia.evaluation.metrics import episodes, fault_metrics, rms_pct, run_metrics
from sfdia.faults import Fault


def test_rms_pct_seed_eq26():
    y = np.array([0.0, 10.0, 0.0, 10.0])
    yhat = y + np.array([1.0, -1.0, 1.0, -1.0])
    assert rms_pct(y, yhat) == pytest.approx(10.0)  # 100 · 1 / 10
    assert rms_pct(y, yhat, span=20.0) == pytest.approx(5.0)
    assert rms_pct(y, y) == 0.0
    assert rms_pct(np.array([1.0, np.nan, 3.0]), np.array([1.0, 5.0, 4.0])) == pytest.approx(
        100 * math.sqrt(0.5) / 2)
    assert rms_pct(np.ones(3), np.zeros(3)) is None  # no range
    assert rms_pct(np.array([np.nan]), np.array([1.0])) is None
    with pytest.raises(DataError):
        rms_pct(np.ones(3), np.ones(4))


def test_episodes_edges():
    t = np.arange(10.0)
    f = np.array([1, 1, 0, 0, 1, 0, 0, 1, 1, 1], bool)
    e = episodes(t, f)
    assert [(x.start_s, x.end_s) for x in e] == [(0, 2), (4, 5), (7, None)]
    assert episodes(t, np.zeros(10, bool)) == []


def test_step_detected_at_known_sample(trace, true_values, set_on):
    f = Fault("BP", "step", 200.0, amplitude=107.085)
    set_on(trace, "LE", "BP", 200.3, None, False)  # learning stopped 0.3 s after onset
    set_on(trace, "AE", "BP", 201.4, None)  # accommodated 1.4 s after, latched at once
    set_on(trace, "latched", "BP", 201.4, None)
    set_on(trace, "learning", None, 200.3, None, False)
    c = trace.sensor_index("BP")
    trace.S[trace.t >= 200, c] += 107.085
    acc = trace.AE[:, 0]
    trace.V[:, c] = np.where(acc, true_values[:, c] + 2.0, trace.S[:, c])  # estimate off by 2 kPa
    m = fault_metrics(trace, f, true_values)
    assert m["learning_stopped_s"] == pytest.approx(0.3)
    assert m["accommodated_s"] == pytest.approx(1.4)
    assert m["latched_s"] == pytest.approx(1.4)
    assert m["episodes"] == [{"start_s": pytest.approx(201.4), "end_s": None}]
    span = true_values[:, c].max() - true_values[:, c].min()
    assert m["rms_pct_accommodated"] == pytest.approx(100 * 2.0 / span)
    assert m["accommodated_samples"] == round((600 - 201.4) * 10)
    assert m["window_s"] == [200.0, pytest.approx(599.9)]


def test_missed_detection_is_none(trace, true_values):
    m = fault_metrics(trace, Fault("CT", "ramp", 300.0, amplitude=5.63), true_values)
    assert m["accommodated_s"] is None and m["learning_stopped_s"] is None
    assert m["latched_s"] is None and m["episodes"] == [] and m["rms_pct_accommodated"] is None


def test_intermittent_three_episodes_release_delays(trace, true_values, set_on):
    # pulses at 320–340, 360–380, 400–420 s; accommodated 4.3, 3.1, 4.2 s into each pulse
    # (the seed's CT real-time figures); handed back 2.5 s and 1.0 s after the first two pulses,
    # latched at the third.
    f = Fault("CT", "intermittent", 320.0, amplitude=5.63, pulse_s=20, gap_s=20, pulses=3)
    set_on(trace, "AE", "CT", 324.3, 342.5)
    set_on(trace, "AE", "CT", 363.1, 381.0)
    set_on(trace, "AE", "CT", 404.2, None)
    set_on(trace, "latched", "CT", 404.2, None)
    set_on(trace, "LE", "CT", 320.5, 341.0, False)
    m = fault_metrics(trace, f, true_values)
    assert m["accommodated_s"] == pytest.approx(4.3)
    assert m["learning_stopped_s"] == pytest.approx(0.5)
    assert m["latched_s"] == pytest.approx(84.2)
    eps = m["episodes"]
    assert [e["pulse"] for e in eps] == [0, 1, 2]
    assert [e["start_s"] for e in eps] == pytest.approx([324.3, 363.1, 404.2])
    assert eps[0]["end_s"] == pytest.approx(342.5) and eps[2]["end_s"] is None
    assert eps[0]["release_delay_s"] == pytest.approx(2.5)
    assert eps[1]["release_delay_s"] == pytest.approx(1.0)
    assert eps[2]["release_delay_s"] is None
    pm = m["pulse_metrics"]
    assert [p["accommodated_s"] for p in pm] == pytest.approx([4.3, 3.1, 4.2])
    assert [p["release_delay_s"] for p in pm[:2]] == pytest.approx([2.5, 1.0])
    assert pm[2]["release_delay_s"] is None
    assert m["window_s"] == [320.0, 430.0]


def test_false_accommodation_outside_window_and_wrong_sensor(trace, true_values, set_on):
    faults = [Fault("BP", "step", 200.0, amplitude=100.0, end_s=300.0)]  # window 200–310 s
    set_on(trace, "AE", "BP", 201.0, 300.5)  # the right reaction
    set_on(trace, "AE", "BP", 450.0, 455.0)  # a false alarm long after
    set_on(trace, "AE", "CT", 250.0, 252.0)  # the wrong sensor isolated during the BP fault
    set_on(trace, "learning", None, 200.2, 301.0, False)  # inside the window: not false
    set_on(trace, "learning", None, 449.0, 456.0, False)  # outside: false
    set_on(trace, "learning", None, 500.0, 500.5, False)  # outside: false
    r = run_metrics(trace, faults, true_values)
    fa = r["false_accommodations"]
    assert [(x["sensor"], x["start_s"], x["end_s"]) for x in fa] == [
        ("CT", pytest.approx(250.0), pytest.approx(252.0)),
        ("BP", pytest.approx(450.0), pytest.approx(455.0))]
    assert fa[0]["during_fault_on"] == ["BP"] and fa[1]["during_fault_on"] == []
    assert r["false_learning_stops"] == 2
    assert r["false_learning_stop_times_s"] == pytest.approx([449.0, 500.0])
    # nominal time: 600 s run minus the 200–310 s window (both ends inclusive at 10 Hz)
    nominal_s = 600.0 - (1101 / 10.0)
    assert r["nominal_hours"] == pytest.approx(nominal_s / 3600.0)
    assert r["false_accommodations_per_hour"] == pytest.approx(2 / (nominal_s / 3600.0))
    assert r["faults"][0]["episodes"] == [
        {"start_s": pytest.approx(201.0), "end_s": pytest.approx(300.5),
         "release_delay_s": pytest.approx(0.5)}]
    assert r["duration_s"] == pytest.approx(600.0) and r["rate_hz"] == pytest.approx(10.0)
    assert r["samples"] == 6000


def test_nominal_run(trace, true_values):
    r = run_metrics(trace, [], true_values)
    assert r["faults"] == [] and r["false_accommodations"] == []
    assert r["false_learning_stops"] == 0
    assert r["nominal_hours"] == pytest.approx(600 / 3600)
    assert r["false_accommodations_per_hour"] == 0.0


def test_reaction_after_window_is_not_a_detection(trace, true_values, set_on):
    f = Fault("BP", "step", 100.0, amplitude=1.0, end_s=120.0)  # window 100–130 s
    set_on(trace, "AE", "BP", 140.0, 150.0)
    r = run_metrics(trace, [f], true_values)
    assert r["faults"][0]["accommodated_s"] is None
    assert len(r["false_accommodations"]) == 1


def test_fault_on_trusted_sensor(trace, true_values, set_on):
    f = Fault("RPM", "step", 100.0, amplitude=300.0)
    set_on(trace, "AE", "BP", 101.0, None)
    r = run_metrics(trace, [f], true_values)
    assert r["faults"][0]["monitored"] is False and r["faults"][0]["accommodated_s"] is None
    assert r["false_accommodations"][0]["sensor"] == "BP"
    assert r["false_accommodations"][0]["during_fault_on"] == ["RPM"]


def test_pct_amplitude_reported_in_units(trace, true_values):
    f = Fault("BP", "step", 100.0, amplitude_pct_range=50.0)
    m = fault_metrics(trace, f, true_values, ranges={"BP": 214.17})
    assert m["amplitude"] == pytest.approx(107.085) and m["amplitude_pct_range"] == 50.0


def test_true_values_as_dict_and_bad_shape(trace, true_values, set_on):
    set_on(trace, "AE", "BP", 100.0, None)
    c = trace.sensor_index("BP")
    trace.V[:, c] += 1.0
    f = Fault("BP", "step", 100.0, amplitude=1.0)
    a = fault_metrics(trace, f, true_values)["rms_pct_accommodated"]
    b = fault_metrics(trace, f, {"BP": true_values[:, c]})["rms_pct_accommodated"]
    assert a == pytest.approx(b) and a > 0
    with pytest.raises(DataError, match="true values have shape"):
        fault_metrics(trace, f, true_values[:10])


def test_trace_validation(blank_trace):
    tr = blank_trace(10.0)
    tr.AE = tr.AE[:, :1]
    with pytest.raises(DataError, match=r"AE has shape \(100, 1\), expected \(100, 2\)"):
        run_metrics(tr, [], None)


def test_isolation_of_the_right_sensor(trace, true_values, set_on):
    f = Fault("BP", "step", 200.0, amplitude=100.0)
    set_on(trace, "AE", "BP", 201.4, None)
    r = run_metrics(trace, [f], true_values)
    m = r["faults"][0]
    assert m["isolation"] == {"BP": pytest.approx(1.4), "CT": None}
    assert m["isolated_correctly"] is True
    assert r["isolation_matrix"] == {"BP": {"BP": 1, "CT": 0}}
    assert r["false_accommodations"] == []


def test_isolation_of_the_wrong_sensor_is_a_false_accommodation(trace, true_values, set_on):
    # BP fails; CT is replaced 3 s later and BP never: wrong isolation, and CT's episode is a
    # false accommodation during the BP fault
    f = Fault("BP", "step", 200.0, amplitude=100.0, end_s=300.0)  # window 200–310 s
    set_on(trace, "AE", "CT", 203.0, 260.0)
    r = run_metrics(trace, [f], true_values)
    m = r["faults"][0]
    assert m["isolation"] == {"BP": None, "CT": pytest.approx(3.0)}
    assert m["isolated_correctly"] is False and m["accommodated_s"] is None
    assert r["isolation_matrix"] == {"BP": {"BP": 0, "CT": 1}}
    assert [(x["sensor"], x["during_fault_on"]) for x in r["false_accommodations"]] == [
        ("CT", ["BP"])]


def test_both_sensors_accommodated_is_not_a_correct_isolation(trace, true_values, set_on):
    f = Fault("BP", "step", 200.0, amplitude=100.0)
    set_on(trace, "AE", "BP", 201.0, None)
    set_on(trace, "AE", "CT", 400.0, 410.0)  # much later, still inside the (open) window
    r = run_metrics(trace, [f], true_values)
    m = r["faults"][0]
    assert m["isolation"] == {"BP": pytest.approx(1.0), "CT": pytest.approx(200.0)}
    assert m["isolated_correctly"] is False
    assert r["isolation_matrix"] == {"BP": {"BP": 1, "CT": 1}}
    assert len(r["false_accommodations"]) == 1


def test_episode_begun_before_the_window_counts_for_the_fault(trace, true_values, set_on):
    # CT falsely accommodated from 150 s, still on when BP fails at 200 s: a false accommodation
    # that overlaps the BP fault, and the BP fault's isolation sees CT at its onset
    f = Fault("BP", "step", 200.0, amplitude=100.0)
    set_on(trace, "AE", "CT", 150.0, 230.0)
    set_on(trace, "AE", "BP", 201.0, None)
    r = run_metrics(trace, [f], true_values)
    m = r["faults"][0]
    assert m["isolation"] == {"BP": pytest.approx(1.0), "CT": 0.0}
    assert m["isolated_correctly"] is False
    fa = r["false_accommodations"]
    assert [(x["sensor"], x["start_s"], x["during_fault_on"]) for x in fa] == [
        ("CT", pytest.approx(150.0), ["BP"])]


def test_simultaneous_faults_each_isolated_correctly(trace, true_values, set_on):
    faults = [Fault("BP", "step", 200.0, amplitude=100.0, end_s=300.0),
              Fault("CT", "step", 250.0, amplitude=5.0, end_s=350.0)]
    set_on(trace, "AE", "BP", 201.0, 301.0)
    set_on(trace, "AE", "CT", 252.0, 351.0)
    r = run_metrics(trace, faults, true_values)
    bp, ct = r["faults"]
    # each sensor accommodated inside its own window: neither isolation is wrong
    assert bp["isolation"] == {"BP": pytest.approx(1.0), "CT": pytest.approx(52.0)}
    assert ct["isolation"] == {"BP": 0.0, "CT": pytest.approx(2.0)}
    assert bp["isolated_correctly"] is True and ct["isolated_correctly"] is True
    assert r["isolation_matrix"] == {"BP": {"BP": 1, "CT": 1}, "CT": {"BP": 1, "CT": 1}}
    assert r["false_accommodations"] == []


def test_isolation_of_a_fault_on_a_trusted_sensor(trace, true_values, set_on):
    f = Fault("RPM", "step", 100.0, amplitude=300.0)
    set_on(trace, "AE", "CT", 105.0, 120.0)
    m = run_metrics(trace, [f], true_values)["faults"][0]
    assert m["isolation"] == {"BP": None, "CT": pytest.approx(5.0)}
    assert m["isolated_correctly"] is None


def test_fault_metrics_alone_has_the_isolation(trace, true_values, set_on):
    set_on(trace, "AE", "BP", 100.5, None)
    m = fault_metrics(trace, Fault("BP", "step", 100.0, amplitude=1.0), true_values)
    assert m["isolation"] == {"BP": pytest.approx(0.5), "CT": None}
    assert m["isolated_correctly"] is True


def test_a_sensor_accommodated_before_the_onset_is_no_catch(trace, true_values, set_on):
    f = Fault("BP", "step", 200.0, amplitude=50.0)
    set_on(trace, "AE", "BP", 150.0, None)  # accommodated 50 s before the fault began
    m = fault_metrics(trace, f, true_values)
    assert m["accommodated_s"] == 0.0 and m["pre_accommodated"] is True
    set_on(trace, "AE", "BP", 0.0, None, False)
    set_on(trace, "AE", "BP", 201.0, None)
    m2 = fault_metrics(trace, f, true_values)
    assert m2["accommodated_s"] == pytest.approx(1.0) and m2["pre_accommodated"] is False


def test_false_accommodation_events_merge_flicker_of_one_sensor():
    from sfdia.evaluation.metrics import merge_events

    eps = [
        {"sensor": "BP", "start_s": 100.0, "end_s": 101.0},
        {"sensor": "BP", "start_s": 105.0, "end_s": 106.0},   # 4 s later: the same event
        {"sensor": "BP", "start_s": 135.9, "end_s": 140.0},   # 29.9 s after 106: still the same
        {"sensor": "BP", "start_s": 170.0, "end_s": 171.0},   # 30 s after 140: a new event
        {"sensor": "CT", "start_s": 105.0, "end_s": None},    # another sensor: its own event
        {"sensor": "CT", "start_s": 900.0, "end_s": 901.0},   # swallowed: CT never handed back
    ]
    assert merge_events(eps) == 3
    assert merge_events(eps, gap_s=0.5) == 5
    assert merge_events([]) == 0


def test_run_metrics_reports_events_beside_episodes(trace, set_on):
    for a in (20.0, 24.0, 28.0, 120.0):  # three flickers within 10 s, one far later
        set_on(trace, "AE", "BP", a, a + 1.0)
    set_on(trace, "AE", "CT", 22.0, 23.0)  # another sensor at the same time: its own event
    m = run_metrics(trace, [], None)
    assert len(m["false_accommodations"]) == 5
    assert m["false_accommodation_events"] == 3
