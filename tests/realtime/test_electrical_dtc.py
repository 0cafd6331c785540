"""The real-time core's electrical check: FMI 3 / 4 at once for out-of-range voltages."""

from __future__ import annotations

import copy

from j1939.synth import synthetic_messages
from sfdia.electrical import NtcDivider
from sfdia.realtime.monitor import ValidationCore
from sfdia.scheme import Scheme
from sfdia.signals import config_from_dict

from .run_support import trained_model

FRAMES = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in synthetic_messages(3.0)]


def _core(ct_limits):
    model = copy.copy(trained_model())
    if ct_limits is not None:
        doc = model.config.to_dict()
        doc["sensors"]["CT"]["electrical"] = {"kind": "ntc", "r25_ohm": 2500.0, "beta_k": 3500.0,
                                              "pullup_ohm": 1000.0, "limits_v": list(ct_limits)}
        object.__setattr__(model, "config", config_from_dict(doc, "ct.toml"))
    core = ValidationCore(Scheme(model))
    for t, cid, data in FRAMES:
        core.feed(t, cid, data)
    core.advance(FRAMES[-1][0] + 0.5)
    return core


def test_out_of_range_voltage_is_fmi_3_or_4_at_once():
    # the synthetic CT reads 90 °C: 1.171 V through this divider
    assert abs(float(NtcDivider(2500.0, 3500.0, 1000.0).to_volts(90.0)) - 1.171) < 1e-3
    high = _core((0.17, 1.0))  # 1.171 V > 1.0 V: voltage above normal
    on = [e for e in high.dtc_events if e[1] == "on" and e[2] == 110]
    assert on and on[0][3] == 3 and "1.171 V > 1 V" in on[0][4]
    assert on[0][0] <= high.t_start + 1e-9  # at the first sample
    assert (110, 3) in high.snapshot.dtcs
    low = _core((1.5, 4.9))  # 1.171 V < 1.5 V: below normal
    assert (110, 4) in low.snapshot.dtcs
    inside = _core((0.17, 4.92))
    assert not any(spn == 110 for spn, _ in inside.snapshot.dtcs)
    # without an electrical table: no such check (the default, unchanged)
    assert not any(spn == 110 for spn, _ in _core(None).snapshot.dtcs)
