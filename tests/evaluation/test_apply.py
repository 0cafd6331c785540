"""Applying a model to a recording (sfdia.evaluation.apply): the validated table, episodes, fault
codes; streaming equals batch; the checks on the input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sfdia.errors import DataError, ModelError
from sfdia.evaluation.apply import (
    EPISODE_FIELDS,
    FORMAT,
    build_summary,
    validate_table,
    write_summary,
)
from sfdia.faults import Fault, inject
from sfdia.io.table import Table
from sfdia.scheme import Scheme
from sfdia.synthetic import synthetic_config, synthetic_table

RATE = 5.0
ONSET = 200.0


@pytest.fixture(scope="module")
def model():
    from sfdia.scheme.model import Feature
    from sfdia.training import SearchGrid, train, tune

    cfg = synthetic_config()
    tr, va = synthetic_table(3600, RATE, seed=21), synthetic_table(900, RATE, seed=22)
    res = train(tr, va, cfg, features=[Feature("LOAD", 60.0)],
                grid=SearchGrid(E1=(0.05,), E2=(0.2,), lam=(0.6,)))
    res.model.thresholds = tune(res.model, va, slow_factor=1.5).thresholds
    return res.model


@pytest.fixture(scope="module")
def nominal():
    return synthetic_table(600, RATE, seed=23)


def with_faults(table: Table, faults, model) -> Table:
    names = model.config.names
    S = inject(table.t, table.array(names), names, faults, ranges=model.ranges())
    return Table.from_arrays(table.t, dict(zip(names, S.T, strict=True)), dict(table.units))


@pytest.fixture(scope="module")
def stepped(model, nominal):
    return with_faults(nominal, [Fault("FUELP", "step", ONSET, amplitude_pct_range=50.0)], model)


def test_nominal_log_is_passed_through(model, nominal):
    out, summ, trace = validate_table(model, nominal, source="nominal")
    cfg = model.config
    # the live status log's names, in its order, plus the threshold in force
    want = ["time_s"]
    for n in cfg.names:
        want += [n, f"{n}_meas"]
    for n in cfg.monitored:
        want += [f"{n}_{s}" for s in ("est", "res", "res_fast", "res_slow", "accommodated",
                                      "latched", "handed_back", "threshold")]
    want += ["learning"]
    assert out.frame.columns == want
    assert out.units["PRES"] == "kPa" and out.units["PRES_res"] == "kPa"
    assert out.units["PRES_accommodated"] == "-" and out.units["learning"] == "-"
    assert summ["episodes"] == [] and not summ["accommodated"]
    for n in cfg.names:
        np.testing.assert_array_equal(out.array([n])[:, 0], nominal.array([n])[:, 0])
        np.testing.assert_array_equal(out.array([f"{n}_meas"])[:, 0], nominal.array([n])[:, 0])
    for n in cfg.monitored:
        p = summ["per_sensor"][n]
        assert p["accommodated_share"] == 0.0 and p["episodes"] == 0 and not p["latched"]
        assert p["invalid_samples"] == 0 and 0 < p["peak_slow_ratio"] < 1
        # no schedule, no allowance: the constant T_slow
        i = cfg.monitored.index(n)
        assert np.all(out.array([f"{n}_threshold"])[:, 0] == model.thresholds.T_slow[i])
    assert summ["samples"] == 3000 and summ["duration_s"] == 600.0 and summ["time_gaps"] == 0
    prov = out.meta["provenance"]
    assert prov["format"] == FORMAT and prov["input"] == "nominal"
    assert prov["versions"]["sfdia"] and prov["settings"]["logic"] == "unified"
    assert set(prov["thresholds"]["T_slow"]) == set(cfg.monitored)
    assert trace.n == 3000


def test_step_is_accommodated_and_v_is_the_estimate(model, stepped):
    out, summ, _ = validate_table(model, stepped, source="step")
    t = out.t
    acc = out.array(["FUELP_accommodated"])[:, 0] == 1
    assert not acc[t < ONSET].any()
    first = t[np.flatnonzero(acc)[0]]
    assert ONSET <= first <= ONSET + 3.0
    V, A, S = (out.array([c])[:, 0] for c in ("FUELP", "FUELP_est", "FUELP_meas"))
    np.testing.assert_array_equal(V[acc], A[acc])
    np.testing.assert_array_equal(V[~acc], S[~acc])
    # the raw reading is the faulted one, untouched
    np.testing.assert_array_equal(S, stepped.array(["FUELP"])[:, 0])
    eps = [e for e in summ["episodes"] if e["sensor"] == "FUELP"]
    assert eps[0]["start_s"] == pytest.approx(first)
    assert set(EPISODE_FIELDS) - {"file", "spn", "fmi", "fmi_nature", "fmi_detail",
                                  "fmi_initial"} <= set(eps[0])
    assert "FUELP_fmi" not in out.frame.columns  # the synthetic configuration has no SPNs
    p = summ["per_sensor"]["FUELP"]
    assert p["accommodated_share"] == pytest.approx(acc.mean())
    assert summ["accommodated"]
    # the other monitored sensors are not isolated by mistake
    assert all(e["sensor"] == "FUELP" for e in summ["episodes"])


def test_streaming_equals_batch(model, stepped):
    out, _, _ = validate_table(model, stepped)
    sch = Scheme(model)
    cfg = model.config
    S = stepped.array(cfg.names)
    rows = {c: [] for c in ("V", "A", "R", "RF", "RS", "AE", "LAT", "learn")}
    for k, ti in enumerate(stepped.t):
        V, st = sch.step(S[k], t=float(ti))
        for key, val in (("V", V), ("A", st.A), ("R", st.R), ("RF", st.R_fast),
                         ("RS", st.R_slow), ("AE", st.AE), ("LAT", st.latched),
                         ("learn", st.learning)):
            rows[key].append(val)
    a = {k: np.array(v, dtype=np.float64) for k, v in rows.items()}
    np.testing.assert_array_equal(out.array(cfg.names), a["V"])
    for i, n in enumerate(cfg.monitored):
        for col, key in (("est", "A"), ("res", "R"), ("res_fast", "RF"), ("res_slow", "RS"),
                         ("accommodated", "AE"), ("latched", "LAT")):
            np.testing.assert_array_equal(out.array([f"{n}_{col}"])[:, 0], a[key][:, i],
                                          err_msg=f"{n}_{col}")
    np.testing.assert_array_equal(out.array(["learning"])[:, 0], a["learn"])


def test_time_gap_keeps_the_state_and_writes_no_rows_inside(model, stepped):
    keep = np.ones(len(stepped), bool)
    keep[500:600] = False  # 20 s missing: 100 s .. 120 s
    gapped = Table(stepped.frame.filter(keep), dict(stepped.units))
    out, summ, _ = validate_table(model, gapped)
    assert len(out) == keep.sum() and summ["time_gaps"] == 1
    np.testing.assert_array_equal(out.t, stepped.t[keep])
    # one scheme over the rows as they come, gap included: the same numbers
    sch = Scheme(model)
    S = gapped.array(model.config.names)
    V = np.array([sch.step(S[k], t=float(ti))[0] for k, ti in enumerate(gapped.t)])
    np.testing.assert_array_equal(out.array(model.config.names), V)


def test_faster_log_is_resampled_with_notes(model, nominal):
    fast = synthetic_table(120, 10.0, seed=5)
    out, summ, _ = validate_table(model, fast)
    assert len(out) == 600 and np.allclose(np.diff(out.t), 0.2)
    assert any("resampled" in n for n in summ["notes"])
    assert any("resampled" in n for n in out.notes)


def test_activity_allowance_threshold_is_the_one_in_force(model, nominal):
    """With a transient allowance β the episode threshold is T_slow + (β/Ts)·act, act the
    low-passed movement |ΔG| of the residual-bank estimate (docs/scheme.md): the column holds
    that, recomputed here sample by sample from the estimates, not the trace's own record."""
    beta = 2.0
    st = model.settings.with_(activity_gain=beta)
    out, _, trace = validate_table(model, nominal, settings=st)
    th = out.array(["PRES_threshold"])[:, 0]
    G = trace.G[:, 0]  # PRES is the first monitored sensor
    a = math.exp(-1.0 / (st.for_sensor("PRES").activity_tau_s * RATE))
    act = np.zeros(len(G))
    for r in range(1, len(G)):
        act[r] = a * act[r - 1] + (1.0 - a) * abs(G[r] - G[r - 1])
    want = model.thresholds.T_slow[0] + beta * RATE * act
    np.testing.assert_allclose(th, want, rtol=1e-12, atol=0.0)
    assert th[0] == model.thresholds.T_slow[0] and np.ptp(th) > 0.1 * model.thresholds.T_slow[0]


def test_invalid_samples_are_accommodated_and_counted(model, nominal):
    t = nominal.t
    cols = {n: nominal.array([n])[:, 0].copy() for n in model.config.names}
    cols["PRES"][(t >= 300) & (t < 302)] = np.nan  # a 2 s dropout
    cols["PRES"][(t >= 400) & (t < 401)] = 9999.0  # beyond the valid range
    tab = Table.from_arrays(t, cols, dict(nominal.units))
    out, summ, _ = validate_table(model, tab)
    p = summ["per_sensor"]["PRES"]
    assert p["invalid_samples"] == 15
    acc = out.array(["PRES_accommodated"])[:, 0] == 1
    assert acc[(t >= 300) & (t < 302)].all() and acc[(t >= 400) & (t < 401)].all()
    e = [x for x in summ["episodes"] if x["sensor"] == "PRES"]
    assert [x["start_s"] for x in e[:2]] == [300.0, 400.0]
    assert e[0]["invalid_samples"] == 10


def test_missing_sensors_are_named_with_their_role(model, nominal):
    tab = Table(nominal.frame.drop(["PRES", "OILT"]), dict(nominal.units))
    with pytest.raises(DataError, match=r"lacks sensor\(s\) the model needs: OILT \(trusted\), "
                                        r"PRES \(monitored\)"):
        validate_table(model, tab, source="x.csv")
    cols = {n: nominal.array([n])[:, 0] for n in model.config.names}
    cols["SPEED"] = np.full(len(nominal), np.nan)
    with pytest.raises(DataError, match=r"trusted sensor\(s\) SPEED never have a valid value"):
        validate_table(model, Table.from_arrays(nominal.t, cols, dict(nominal.units)))
    units = dict(nominal.units) | {"PRES": "bar"}
    with pytest.raises(DataError, match="PRES is in 'bar', the model expects 'kPa'"):
        validate_table(model, Table(nominal.frame, units))


def test_model_without_thresholds_is_refused(model, nominal):
    import copy

    m = copy.copy(model)
    m.thresholds = None
    with pytest.raises(ModelError, match="no thresholds"):
        validate_table(m, nominal)


def test_summary_files(model, nominal, stepped, tmp_path):
    a = validate_table(model, nominal, source="a.parquet").summary
    b = validate_table(model, stepped, source="b.parquet").summary
    doc = build_summary([a, b], model_info={"path": "m"}, settings=model.settings, rate_hz=RATE)
    assert doc["format"] == FORMAT and doc["accommodated"]
    assert doc["episodes"] == len(b["episodes"]) >= 1
    p = write_summary(tmp_path / "s.json", doc)
    back = json.loads(p.read_text())
    assert [f["file"] for f in back["files"]] == ["a.parquet", "b.parquet"]
    assert back["files"][1]["episodes"][0]["start_s"] == b["episodes"][0]["start_s"]
    body = write_summary(tmp_path / "s.csv", doc).read_text().splitlines()
    assert body[0] == ",".join(EPISODE_FIELDS)  # a plain CSV: the header, one row per episode
    assert len(body) - 1 == doc["episodes"]
    assert body[1].startswith("b.parquet,FUELP,")
    side = json.loads((tmp_path / "s.csv.meta.json").read_text())  # the rest: the sidecar
    assert side["format"] == FORMAT and side["csv"] == "s.csv"
    assert [(f["file"], f["samples"]) for f in side["files"]] == [("a.parquet", 3000),
                                                                  ("b.parquet", 3000)]
    with pytest.raises(DataError, match=r"allowed: \.json, \.csv"):
        write_summary(tmp_path / "s.txt", doc)


# --- a J1939 configuration: fault codes -----------------------------------------------------------
@pytest.fixture(scope="module")
def hd_model(small_hdde9_model):
    return small_hdde9_model


def test_boost_episode_raises_spn_102_with_the_live_fmi(hd_model):
    from sfdia.j1939.fmi import FMI_ABOVE_LEAST, FMI_ABOVE_MODERATE, FmiTracker
    from sfdia.plant import EngineSimulator

    te = EngineSimulator("whtc", rate_hz=5.0, seed=3, ambient_kpa=101.3, duration_s=400).run()
    tab = with_faults(Table(te.frame.select(["time_s", *hd_model.config.names]), dict(te.units)),
                      [Fault("BP", "step", ONSET, amplitude=77.0)], hd_model)
    out, summ, tr = validate_table(hd_model, tab)
    bp = [e for e in summ["episodes"] if e["sensor"] == "BP"]
    assert bp and ONSET <= bp[0]["start_s"] <= ONSET + 3.0
    e = bp[0]
    assert e["spn"] == 102 and e["fmi"] in (FMI_ABOVE_LEAST, FMI_ABOVE_MODERATE)
    assert e["fmi_nature"] == "offset high"
    # the live core's tracker, fed the same samples, chooses the same FMI at the same moments
    i = hd_model.monitored.index("BP")
    c = hd_model.config.index("BP")
    trk = FmiTracker(hd_model.config["BP"], tr.T_fast[i], tr.T_slow[i], 5.0, 30.0, 3.0)
    live = np.full(tr.n, np.nan)
    for k in range(tr.n):
        trk.push(tr.t[k], tr.S[k, c], tr.A[k, i], tr.R_fast[k, i], tr.R_slow[k, i])
        if tr.AE[k, i]:
            if trk.choice is None:
                from sfdia.j1939.codec import Reason

                trk.declare(tr.t[k], Reason.OK)
            live[k] = trk.update(tr.t[k]).fmi
        else:
            trk.release()
    np.testing.assert_array_equal(out.array(["BP_fmi"])[:, 0], live)
    assert out.units["BP_fmi"] == "-"
    assert summ["per_sensor"]["BP"]["spn"] == 102


def test_evaluate_runs_a_recording_with_time_gaps(model, nominal, tmp_path):
    """``sfdia evaluate`` on a recorded file whose time jumps over a gap (resample's gap policy
    keeps no sample inside it): the scheme's state is carried over the gap, as by
    ``validate_table``, instead of refusing the file; a fault after the gap is caught."""
    from sfdia.evaluation.pipeline import evaluate
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.io.formats import write_table

    keep = np.ones(len(nominal), dtype=bool)
    keep[500:600] = False  # 20 s without data at 100-120 s
    gapped = Table(nominal.frame.filter(keep), dict(nominal.units))
    write_table(gapped, tmp_path / "gapped.parquet")
    (tmp_path / "s.toml").write_text(
        f'[data]\nfile = "{tmp_path / "gapped.parquet"}"\nrate_hz = {RATE}\n'
        f'[[fault]]\nsensor = "FUELP"\nmode = "step"\nstart_s = {ONSET}\n'
        'amplitude_pct_range = 50.0\n')
    scn = load_scenario(tmp_path / "s.toml", names=model.config.names, ranges=model.ranges())
    run = evaluate(model, scn)
    assert len(run.trace.t) == keep.sum()
    f = run.result["faults"][0]
    assert f["accommodated_s"] is not None and f["accommodated_s"] <= 3.0
    # the same as one scheme over the two segments, state carried over
    S = inject(gapped.t, gapped.array(model.config.names), model.config.names, scn.faults,
               ranges=model.ranges())
    sch = Scheme(model)
    a = sch.run(S[:500], gapped.t[:500])
    b = sch.run(S[500:], gapped.t[500:], reset=False)
    np.testing.assert_array_equal(np.vstack([a.V, b.V]), run.trace.V)


def test_hand_backs_reach_the_summary_and_the_table(model, stepped):
    """FUELP stepped from ONSET; from 400 s SPEED runs far above anything seen in training
    (the domain guard): FUELP is handed back there, and the summary lists exactly the samples
    the table's FUELP_handed_back column flags, the summary over files counts them."""
    names = model.config.names
    S = stepped.array(names).copy()
    j = names.index("SPEED")
    out_of_domain = stepped.t >= 400.0
    S[out_of_domain, j] = 2900.0
    tab = Table.from_arrays(stepped.t, dict(zip(names, S.T, strict=True)), dict(stepped.units))
    out, summ, trace = validate_table(model, tab, source="ood")
    flag = out.array(["FUELP_handed_back"])[:, 0]
    assert flag.sum() > 0 and np.all(flag[~out_of_domain] == 0)
    hb = summ["hand_backs"]
    assert hb["count"] >= 1 and hb["samples"] == int(trace.handed_back.sum())
    assert hb["per_sensor"]["FUELP"]["samples"] == int(flag.sum())
    first = hb["list"][0]
    assert first["sensor"] == "FUELP" and first["t_start_s"] >= 400.0
    # where handed back the validated value is the reading itself
    k = np.flatnonzero(flag)
    np.testing.assert_array_equal(out.array(["FUELP"])[k, 0], out.array(["FUELP_meas"])[k, 0])
    doc = build_summary([summ], model_info=None, settings=model.settings, rate_hz=RATE)
    assert doc["hand_backs"] == hb["count"]


def test_voltage_range_check_of_a_configuration_with_transfer_functions(model, nominal):
    """A configuration's [sensors.X.electrical] limits give FMI 3/4 events in the summary, apart
    from the analytical redundancy; without them there is no electrical block."""
    import dataclasses

    from sfdia.electrical import LinearTransducer, range_lines
    from sfdia.signals import SensorConfig

    assert "electrical" not in validate_table(model, nominal).summary
    # PRES: 0.5 V + 8 mV/kPa; the low limit 0.6 V is 12.5 kPa, the high one 4.5 V is 500 kPa
    tf = LinearTransducer(offset_v=0.5, slope_v=0.008, limits_v=(0.6, 4.5))
    cfg = model.config
    own = SensorConfig(cfg.name, tuple(dataclasses.replace(s, electrical=tf) if s.name == "PRES"
                                       else s for s in cfg.sensors))
    names = cfg.names
    S = nominal.array(names).copy()
    t = nominal.t
    S[(t >= 300.0) & (t < 310.0), names.index("PRES")] = 5.0  # a short: 0.54 V, a valid kPa value
    tab = Table.from_arrays(t, dict(zip(names, S.T, strict=True)), dict(nominal.units))
    summ = validate_table(model, tab, config=own).summary
    el = summ["electrical"]
    assert el["transfer_functions"]["PRES"]["slope_v"] == 0.008
    assert el["sfdia"] == {"PRES": [{"fmi": 4, "start_s": 300.0, "end_s": 310.0, "samples": 50}]}
    assert range_lines(el["sfdia"]) == [
        "voltage out of range (sfdia), PRES: FMI 4 (low) 300.0–310.0 s (50 samples)"]
    assert range_lines({"PRES": []}) == ["voltage range check (sfdia): PRES always in range"]
    many = [{"fmi": 3, "start_s": float(k), "end_s": k + 0.5, "samples": 3} for k in range(5)]
    assert range_lines({"BP": many}, who="the engine's EMS", limit=2) == [
        "voltage out of range (the engine's EMS), BP: FMI 3 (high) 0.0–0.5 s (3 samples), "
        "FMI 3 (high) 1.0–1.5 s (3 samples), and 3 more"]


def test_a_bus_log_turns_off_stuck_checks_calibrated_on_continuous_readings(model, nominal):
    """As the live core on a bus: a CAN log's readings are quantised, so the stuck-at checks
    calibrated on readings that never repeated are off, and the summary says so."""
    assert model.thresholds.stuck_on_continuous() == ["PRES", "TEMP", "FUELP"]
    plain = validate_table(model, nominal).summary
    assert not any("stuck-at check off" in n for n in plain["notes"])
    bus = Table(nominal.frame, dict(nominal.units), meta={**nominal.meta, "quantised": True})
    notes = validate_table(model, bus).summary["notes"]
    assert ("stuck-at check off for PRES, TEMP, FUELP: calibrated on readings that never "
            "repeated, and a bus log's readings are quantised") in notes
