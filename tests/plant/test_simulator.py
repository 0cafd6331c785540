"""The simulator: physical ranges over a hot WHTC, couplings, EMS behaviour, sensors, variants."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sfdia.errors import ConfigError, SfdiaError
from sfdia.plant import EngineSimulator, make_cycle, summarize
from sfdia.plant.sensors import SENSOR_MODELS, SENSOR_NAMES


def col(tab, name):
    return tab.array([name])[:, 0]


def test_hot_whtc_channels_in_the_seed_engine_ranges(hot_whtc):
    t = hot_whtc
    bp, ct, fp, op = (col(t, n + "_true") for n in ("BP", "CT", "FP", "OP"))
    assert 95 <= bp.min() and bp.max() <= 320 and bp.max() > 250
    assert 80 <= ct.min() and ct.max() <= 95
    assert 350 <= fp.min() and fp.max() <= 550
    assert 100 <= op.min() and op.max() <= 500
    at, bt, ot = col(t, "AT_true"), col(t, "BT_true"), col(t, "OT_true")
    assert 25 <= at.min() and at.max() <= 35           # ambient 25 degC + under-hood heating
    assert 24 <= bt.min() and bt.max() <= 90           # after the charge-air cooler
    assert 75 <= ot.min() and ot.max() <= 110
    assert col(t, "RPM_true").max() == pytest.approx(1680, abs=10)


def test_hot_whtc_cycle_figures(hot_whtc):
    s = summarize(hot_whtc)
    assert 190 <= s["bsfc_g_kwh"] <= 230
    assert s["work_kwh"] == pytest.approx(28.1, rel=0.06)  # torque tracking with turbo lag
    assert s["torque_rms_err_pct"] < 6.0
    assert 0.5 < s["nox_g_kwh"] < 10 and s["co_g_kwh"] > 0 and s["hc_g_kwh"] > 0


def test_table_layout_units_meta(hot_whtc):
    t = hot_whtc
    assert len(t) == 18000
    assert t.channels[:9] == list(SENSOR_NAMES)
    for n in SENSOR_NAMES:
        assert f"{n}_true" in t.channels
    assert t.units["BP"] == "kPa" and t.units["VTS"] == "rev/s" and t.units["power_kw"] == "kW"
    for c in ("u_delta_mg", "u_egr_pct", "u_vgt_pct", "soi_deg", "torque_nm", "power_kw",
              "fuel_gps", "nox_gps", "co_gps", "hc_gps"):
        assert c in t.channels
    assert t.meta["cycle"] == "whtc" and t.meta["seed"] == 0
    assert t.meta["variant"]["name"] == "nominal" and "numba" in t.meta["versions"]


def test_channels_are_physically_coupled(hot_whtc):
    t = hot_whtc
    run = col(t, "motoring") < 0.5
    fuel = col(t, "fuel_gps")
    bp, fp, rpm = col(t, "BP_true"), col(t, "FP_true"), col(t, "RPM_true")
    assert np.corrcoef(bp[run], fuel[run])[0, 1] > 0.7
    # FP: rises with speed, falls with fuel flow (least squares on both)
    a = np.column_stack([rpm, fuel, np.ones_like(rpm)])
    coef = np.linalg.lstsq(a, fp, rcond=None)[0]
    assert coef[0] > 0.05 and coef[1] < -1.0
    # OP: rises with speed, falls with oil temperature
    op, ot = col(t, "OP_true"), col(t, "OT_true")
    coef = np.linalg.lstsq(np.column_stack([rpm, ot, np.ones_like(rpm)]), op, rcond=None)[0]
    assert coef[0] > 0.1 and coef[1] < 0
    # VTS follows the air flow; CT follows OT through the oil cooler
    assert np.corrcoef(col(t, "VTS_true"), col(t, "w_air_kgps"))[0, 1] > 0.8
    assert np.corrcoef(col(t, "CT_true"), ot)[0, 1] > 0.5


def test_stepping_equals_batch():
    a = EngineSimulator("whtc", duration_s=40.0, seed=5).run()
    sim = EngineSimulator("whtc", duration_s=40.0, seed=5)
    n = 0
    while not sim.done:
        y = sim.measure()
        sim.advance(y)
        n += 1
    assert n == sim.n_samples == 400
    b = sim.table()
    assert np.array_equal(a.array(a.channels), b.array(b.channels), equal_nan=True)
    with pytest.raises(SfdiaError, match="done"):
        sim.advance(None)


def test_ems_reads_only_its_view():
    """A wrong BP in the view changes the actuators while the true state is the same."""
    cyc = make_cycle("steady", seed=1, duration_s=60.0)
    ref = EngineSimulator(cyc, sensor_noise=False)
    bad = EngineSimulator(cyc, sensor_noise=False)
    i_bp = SENSOR_NAMES.index("BP")
    for _ in range(300):
        ref.advance(ref.measure())
        v = bad.measure()
        v[i_bp] += 107.085
        bad.advance(v)
    r, b = ref.table(), bad.table()
    sl = slice(100, 300)
    # high BP reading: VGT opens, timing retards, real boost falls
    assert col(b, "u_vgt_pct")[sl].mean() > col(r, "u_vgt_pct")[sl].mean() + 5
    assert col(b, "soi_deg")[sl].mean() < col(r, "soi_deg")[sl].mean() - 2
    assert col(b, "BP_true")[sl].mean() < col(r, "BP_true")[sl].mean()
    # readings vs true: the simulator's own readings are unaffected by the view
    assert np.allclose(col(b, "BP")[:1], col(r, "BP")[:1])


def test_bp_failure_without_accommodation_moves_power_and_proxies(hot_whtc, hot_whtc_bp_step):
    base, fail = summarize(hot_whtc), summarize(hot_whtc_bp_step)
    for k in ("co_g_kwh", "hc_g_kwh", "nox_g_kwh"):
        assert abs(fail[k] - base[k]) / base[k] > 0.03, k
    p0 = col(hot_whtc, "power_kw")[2000:]
    p1 = col(hot_whtc_bp_step, "power_kw")[2000:]
    assert 100 * np.sqrt(np.mean((p1 - p0) ** 2)) / np.ptp(p0) > 1.0
    # the faulty reading is what the table (and the EMS) saw; the true BP stays physical
    assert col(hot_whtc_bp_step, "BP")[2500] - col(hot_whtc_bp_step, "BP_true")[2500] > 90


def test_cold_start_warms_through_the_thermostat():
    t = EngineSimulator("whtc", cold_start=True, ambient_c=10.0, sensor_noise=False).run()
    ct, th = col(t, "CT_true"), col(t, "thermostat_open")
    assert ct[0] == pytest.approx(10.0, abs=0.5)
    assert th[:3000].max() < 0.01                   # closed while cold
    k_open = int(np.argmax(th > 0.05))
    assert k_open > 0 and ct[k_open] > 80.0         # opens from 82 degC
    assert ct[-1] > 80.0 and np.all(np.diff(ct[: k_open]) > -0.05)


def _start(**kw):
    return EngineSimulator("steady", seed=4, duration_s=30.0, ambient_c=-10.0,
                           sensor_noise=False, **kw).run()


def test_a_warm_restart_cools_the_hot_engine_by_the_stop():
    from sfdia.plant.simulator import HOT_COOLANT_C, HOT_OIL_C, stop_fraction

    hot, cold = _start(), _start(cold_start=True)
    # the edges are the starts there were: a stop of 0 is the hot start, of inf the cold one
    for a, b in ((hot, _start(stop_s=0.0)), (cold, _start(stop_s=float("inf")))):
        assert np.array_equal(a.array(a.channels), b.array(b.channels), equal_nan=True)
    # τ = C_cool / UA_loss = 3e5 / 60 s: after one τ the excess over ambient is e⁻¹ of the hot one
    warm = _start(stop_s=5000.0)
    assert stop_fraction({"C_cool": 3e5, "UA_loss": 60.0}, 5000.0) == pytest.approx(np.exp(-1))
    assert col(warm, "CT_true")[0] == pytest.approx(-10.0 + (HOT_COOLANT_C + 10.0) / np.e, abs=0.2)
    assert col(warm, "OT_true")[0] == pytest.approx(-10.0 + (HOT_OIL_C + 10.0) / np.e, abs=0.2)
    assert col(warm, "thermostat_open")[:5].max() == 0.0  # 25 degC: closed
    assert warm.meta["stop_s"] == 5000.0 and warm.meta["cold_start"] is False
    # the longer the stop, the cooler the start, between the hot and the soaked engine
    ct0 = [col(t, "CT_true")[0] for t in (hot, _start(stop_s=900.0), warm,
                                          _start(stop_s=20000.0), cold)]
    assert all(a > b for a, b in itertools.pairwise(ct0))


@pytest.mark.parametrize("kw, msg", [({"stop_s": -1.0}, "stop_s"),
                                     ({"stop_s": float("nan")}, "stop_s"),
                                     ({"stop_s": 60.0, "cold_start": True}, "exclude")])
def test_a_bad_stop_is_one_error(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        EngineSimulator("steady", duration_s=10.0, **kw)


def test_sensor_noise_and_offsets():
    cyc = make_cycle("steady", seed=2, duration_s=120.0)
    # both engines' EMS read the clean readings, so the states stay identical and the readings
    # differ by exactly the measurement noise
    c_sim = EngineSimulator(cyc, seed=3, sensor_noise=False)
    n_sim = EngineSimulator(cyc, seed=3)
    while not c_sim.done:
        y = c_sim.measure()
        n_sim.measure()
        c_sim.advance(y)
        n_sim.advance(y)
    clean, noisy = c_sim.table(), n_sim.table()
    for i, m in enumerate(SENSOR_MODELS):
        d = col(noisy, m.name) - col(clean, m.name)
        if m.name == "CT":
            assert 0.15 < d.std() < 0.8
        else:
            assert d.std() == pytest.approx(m.noise_sd, rel=0.15), m.name
        assert np.array_equal(col(noisy, m.name + "_true"), col(clean, m.name + "_true"))
        del i
    assert col(noisy, "FP").std() > 0  # FP is the noisiest pressure
    off = EngineSimulator(cyc, seed=3, sensor_noise=False, variant="offsets").run()
    assert np.mean(col(off, "BP") - col(off, "BP_true")) == pytest.approx(3.0, abs=0.5)


def test_quantise_to_j1939_resolution():
    t = EngineSimulator("whtc", duration_s=20.0, quantise=True).run()
    for n, res in (("BP", 2.0), ("CT", 1.0), ("FP", 4.0), ("OP", 4.0)):
        v = col(t, n) / res
        assert np.allclose(v, np.round(v)), n


def test_variants_differ_and_are_seeded():
    cyc = make_cycle("steady", seed=4, duration_s=200.0)
    nom = EngineSimulator(cyc, sensor_noise=False).run()
    aged = EngineSimulator(cyc, sensor_noise=False, variant="aged").run()
    assert col(aged, "OP_true").mean() < col(nom, "OP_true").mean()
    assert col(aged, "FP_true").mean() < col(nom, "FP_true").mean()
    assert summarize(aged)["bsfc_g_kwh"] > summarize(nom)["bsfc_g_kwh"]
    r1 = EngineSimulator(cyc, variant="random:7")
    r2 = EngineSimulator(cyc, variant="random:7")
    r3 = EngineSimulator(cyc, variant="random:8")
    assert np.array_equal(r1.P, r2.P) and not np.array_equal(r1.P, r3.P)
    assert EngineSimulator(cyc, variant="aged+random:7").variant.name == "aged+random:7"


def test_ambient_schedule_and_altitude():
    cyc = make_cycle("training", seed=0, duration_s=600.0)
    sim = EngineSimulator(cyc)
    assert sim.ambient_c is None or sim.ambient_c == pytest.approx(cyc.ambient_c[0])
    hi = EngineSimulator("whtc", duration_s=100, ambient_kpa=80.0, sensor_noise=False).run()
    lo = EngineSimulator("whtc", duration_s=100, ambient_kpa=101.3, sensor_noise=False).run()
    assert col(hi, "BP_true")[:50].mean() < col(lo, "BP_true")[:50].mean() - 10


def test_rates_and_bad_arguments():
    for rate in (5.0, 200.0):
        s = EngineSimulator("whtc", rate_hz=rate, duration_s=2.0)
        assert s.n_samples == int(2 * rate)
    with pytest.raises(ConfigError, match="unknown engine variant 'x'"):
        EngineSimulator("whtc", variant="x")
    with pytest.raises(ConfigError, match="rate_hz"):
        EngineSimulator("whtc", rate_hz=-1)
    with pytest.raises(ConfigError, match="ambient_c"):
        EngineSimulator("whtc", ambient_c=float("nan"))
    sim = EngineSimulator("whtc", duration_s=1.0)
    with pytest.raises(ConfigError, match="9 values"):
        sim.advance(np.zeros(3))


def test_stepping_equals_batch_across_a_soak_and_ambient_change():
    cyc = make_cycle("training", seed=0, duration_s=2200.0)
    assert any(0 < s < 2200 for s in cyc.soak_s)
    a = EngineSimulator(cyc, rate_hz=2.0, seed=1).run()
    sim = EngineSimulator(cyc, rate_hz=2.0, seed=1)
    while not sim.done:
        sim.advance(sim.measure())
    b = sim.table()
    assert np.array_equal(a.array(a.channels), b.array(b.channels), equal_nan=True)
    k = int(next(s for s in cyc.soak_s if s > 0) * 2.0 + 0.5)
    ct = col(a, "CT_true")
    assert ct[k - 1] > 60 and abs(ct[k] - col(a, "ambient_c")[k]) < 1.0  # cold again


def _run_with_view(cyc, edit, n, **kw):
    sim = EngineSimulator(cyc, sensor_noise=False, **kw)
    for _ in range(n):
        v = sim.measure()
        edit(v)
        sim.advance(v)
    return sim.table()


def test_protection_derates_on_readings_and_on_a_real_overheat():
    cyc = make_cycle("steady", seed=6, duration_s=120.0)
    i = SENSOR_NAMES.index
    ref = _run_with_view(cyc, lambda v: None, 600)
    hot = _run_with_view(cyc, lambda v: v.__setitem__(i("CT"), 112.0), 600)
    low_op = _run_with_view(cyc, lambda v: v.__setitem__(i("OP"), 30.0), 600)
    gone = _run_with_view(cyc, lambda v: v.__setitem__(i("FP"), np.nan), 600)
    assert col(ref, "derate").min() == 1.0
    assert col(hot, "derate")[100:].max() < 0.9
    assert col(low_op, "derate")[100:].max() <= 0.45
    assert col(gone, "derate").min() == 1.0  # a missing FP keeps the last valid reading
    assert np.isfinite(col(gone, "torque_nm")).all()
    # a real overheat (radiator almost gone) is seen by the healthy CT sensor and derates
    t = EngineSimulator("steady", seed=6, duration_s=900.0, sensor_noise=False,
                        params={"UA_rad": 150.0, "UA_fan": 0.0}).run()
    assert col(t, "CT_true").max() > 105.0 and col(t, "derate").min() < 1.0
