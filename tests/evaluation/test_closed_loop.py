"""`sfdia evaluate` on a plant scenario, closed loop: the EMS reads the validated vector and the
result gains the engine block (seed Tables 17, 24, 26)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from sfdia.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def plant_model(tmp_path_factory):
    from sfdia.io.formats import write_table
    from sfdia.plant import EngineSimulator, make_cycle

    d = tmp_path_factory.mktemp("closed")
    for name, seed, dur in (("training", 1, 3600.0), ("validation", 2, 1200.0)):
        cyc = dataclasses.replace(make_cycle(name, seed=seed, duration_s=dur), soak_s=())
        write_table(EngineSimulator(cyc, rate_hz=5.0, seed=seed, ambient_kpa=101.3).run(),
                    d / f"{name}.parquet")
    rc = main(["train", str(d / "training.parquet"), "--val", str(d / "validation.parquet"),
               "--out", str(d / "model"), "--E1", "0.05", "--E2", "0.2", "--lambda", "0.6"])
    assert rc == 0
    return d


def _scenario(d, name: str, accommodation: bool) -> str:
    p = d / f"{name}.toml"
    p.write_text(f"""
[data]
plant = {{ cycle = "whtc", seed = 3, duration_s = 420.0 }}
rate_hz = 10.0
closed_loop = true
accommodation = {str(accommodation).lower()}

[[fault]]
sensor = "BP"
mode = "step"
start_s = 200.0
amplitude = 107.085
""")
    return str(p)


def test_closed_loop_bp_step_with_and_without_accommodation(plant_model):
    d = plant_model
    res = {}
    for acc in (True, False):
        out = d / f"r_{acc}.json"
        rc = main(["evaluate", "--model", str(d / "model"), "--scenario",
                   _scenario(d, f"bp_{acc}", acc), "--json", str(out)])
        assert rc == 0
        res[acc] = json.loads(out.read_text())
    on, off = res[True], res[False]
    f = on["faults"][0]
    assert f["accommodated_s"] is not None and f["accommodated_s"] < 3.0
    # a small model may isolate a second sensor while the engine runs on the BP estimate; never
    # outside the fault
    assert all(fa["during_fault_on"] == ["BP"] for fa in on["false_accommodations"])
    e_on, e_off = on["engine"], off["engine"]
    for key in ("power_rms_pct", "nox_rms_pct", "co_rms_pct", "hc_rms_pct", "work_kwh",
                "baseline_work_kwh", "nox_g_kwh_diff_pct", "bsfc_g_kwh"):
        assert key in e_on
    # the failure left in place moves the engine; accommodated it stays near the baseline
    assert e_off["nox_rms_pct"] > 2 * e_on["nox_rms_pct"]
    assert e_off["co_rms_pct"] > 2 * e_on["co_rms_pct"]
    assert e_on["power_rms_pct"] < 3.0
    assert on["timing"]["mode"].startswith("closed loop")
    # 40 CFR 1065.514 against the WHTC's first 420 s (seed Table 37): the accommodated run is a
    # valid test cycle; the regressions cover every reference point not omitted
    cv = e_on["cycle_validation"]
    assert cv["standard"] == "40 CFR 1065.514" and cv["points"] == 420
    assert cv["passed"], cv["failures"]
    assert cv["signals"]["torque"]["n"] + cv["signals"]["torque"]["omitted"] == 420
    assert 0.97 <= cv["signals"]["speed"]["r2"] <= 1.0
    assert on["provenance"]["scenario"]["data"]["plant"]["cycle"] == "whtc"


def test_commissioning_removes_the_false_accommodations_of_an_aged_engine(plant_model):
    """The model never saw an aged engine (worn pumps, fouled EGR, lower turbo efficiency):
    deciding from the first minute gives false accommodations; 300 s of commissioning (declared
    healthy, re-calibrated) removes them, and a real BP step afterwards is still caught."""
    d = plant_model
    out = {}
    for adapt in ("seed", "protected"):
        for com in (0.0, 300.0):
            for fault in ("", '[[fault]]\nsensor = "BP"\nmode = "step"\nstart_s = 500.0\n'
                              'amplitude_pct_range = 25.0\n'):
                p = d / f"aged_{adapt}_{com:g}_{bool(fault)}.toml"
                p.write_text(f"""
[data]
plant = {{ cycle = "whtc", seed = 4, duration_s = 900.0, variant = "aged" }}
rate_hz = 10.0
closed_loop = true
[scheme]
commission_s = {com}
adaptation = "{adapt}"
{fault}""")
                rj = d / f"aged_{adapt}_{com:g}_{bool(fault)}.json"
                assert main(["evaluate", "--model", str(d / "model"), "--scenario", str(p),
                             "--json", str(rj)]) == 0
                key = (com, bool(fault)) if adapt == "seed" else (adapt, com, bool(fault))
                out[key] = json.loads(rj.read_text())
    # the protected adaptation learns nothing in the first minute after the stretch (samples
    # wait confirm_s before they are learned): commissioning still removes most of them
    n_prot = [len(out["protected", c, False]["false_accommodations"]) for c in (0.0, 300.0)]
    assert n_prot[0] >= 1 and n_prot[1] < n_prot[0]
    assert out["protected", 300.0, True]["faults"][0]["accommodated_s"] < 5.0
    assert len(out[0.0, False]["false_accommodations"]) >= 1
    assert out[300.0, False]["false_accommodations"] == []
    com = out[300.0, False]["commissioning"]
    assert com["applied"] and com["commission_s"] == 300.0
    assert all(v["samples"] == 3000 for v in com["sensors"].values())  # 300 s at 10 Hz
    assert "commissioning" not in out[0.0, False]
    f = out[300.0, True]["faults"][0]
    assert f["accommodated_s"] is not None and f["accommodated_s"] < 5.0
    assert out[300.0, True]["false_accommodations"] == []
