"""The result's ``electrical`` block: absent when the layer plays no part, events when it does."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from sfdia.electrical import LinearTransducer
from sfdia.evaluation.pipeline import electrical_block
from sfdia.faults import Fault, inject
from sfdia.io.table import Table


def _model(electrical=None):
    return SimpleNamespace(config=SimpleNamespace(electrical=electrical or {}))


def test_absent_without_the_electrical_layer(blank_trace):
    tr = blank_trace(60.0)
    scn = SimpleNamespace(plant={"cycle": "whtc"}, faults=[Fault("BP", "step", 10.0, amplitude=5.0)])
    assert electrical_block(_model(), scn, tr, None) is None


def test_events_of_an_electrical_fault(blank_trace):
    tr = blank_trace(60.0)
    faults = [Fault("CT", "open", 10.0, end_s=20.0), Fault("BP", "short_gnd", 30.0)]
    tr.S[:] = inject(tr.t, tr.S, tr.names, faults)
    b = electrical_block(_model(), SimpleNamespace(plant=None, faults=faults), tr, None)
    assert b["source"] == {"BP": "built-in", "CT": "built-in"}  # FP is not in this trace
    assert b["sfdia"]["CT"] == [{"fmi": 3, "start_s": 10.0, "end_s": 20.0, "samples": 100}]
    assert b["sfdia"]["BP"] == [{"fmi": 4, "start_s": 30.0, "end_s": 59.9, "samples": 300}]
    assert b["ems"] is None  # not a closed-loop run with the EMS's check


def test_configuration_functions_and_the_ems_columns(blank_trace):
    tr = blank_trace(60.0)
    own = {"BP": LinearTransducer(0.5, 0.01, limits_v=(0.6, 4.5))}  # 150 ± 50 kPa: 1.5 … 2.5 V
    codes = np.zeros(tr.t.size)
    codes[100:150] = 3
    tab = Table.from_arrays(tr.t, {"ems_fmi_BP": codes, "ems_fmi_CT": 0 * codes},
                            {"ems_fmi_BP": "-", "ems_fmi_CT": "-"})
    scn = SimpleNamespace(plant={"ems_range_check": True}, faults=[])
    b = electrical_block(_model(own), scn, tr, tab)
    assert b["source"]["BP"] == "configuration" and b["transfer_functions"]["BP"]["offset_v"] == 0.5
    assert b["sfdia"] == {"BP": [], "CT": []}
    assert b["ems"]["BP"] == {"substitute": 100.0, "events": [
        {"fmi": 3, "start_s": 10.0, "end_s": 15.0, "samples": 50}]}
    assert b["ems"]["CT"]["events"] == []
