"""The barometric pressure channel AP (J1939 SPN 108) of the built-in engine, and a model of the
``hdde10`` configuration (the nine sensors and AP) running closed loop on it."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.evaluation.pipeline import run_plant
from sfdia.faults import Fault
from sfdia.plant import EngineSimulator, make_cycle
from sfdia.plant.simulator import AP_NOISE_SD, AUX_NAMES
from sfdia.signals import load_config


def test_ap_reads_the_ambient_pressure_with_its_own_noise():
    sim = EngineSimulator("whtc", 10.0, ambient_kpa=80.0, duration_s=300, seed=4)
    tab = sim.run()
    ap, ap_true = tab.array(["AP", "AP_true"]).T
    assert np.all(ap_true == pytest.approx(80.0))
    assert np.std(ap - ap_true) == pytest.approx(AP_NOISE_SD, rel=0.15)
    # the nine sensors are exactly those of a run that had no AP channel: its noise is a stream
    # of its own (every earlier result stays as it was)
    quiet = EngineSimulator("whtc", 10.0, ambient_kpa=80.0, duration_s=300, seed=4,
                            sensor_noise=False).run()
    assert not np.array_equal(tab.array(["BP"]), quiet.array(["BP"]))  # noise is on
    q = EngineSimulator("whtc", 10.0, ambient_kpa=80.0, duration_s=300, seed=4, quantise=True)
    qa = q.run().array(["AP"])[:, 0]
    np.testing.assert_allclose(qa / 0.5, np.round(qa / 0.5))  # J1939 resolution 0.5 kPa
    # a schedule: the generated cycles change altitude along the way
    cyc = make_cycle("training", seed=0, duration_s=1200.0)
    s2 = EngineSimulator(cyc, 5.0)
    t2 = s2.run()
    assert cyc.ambient_kpa is not None  # the training cycle has an ambient schedule
    np.testing.assert_allclose(t2.array(["AP_true"])[:, 0],
                               np.interp(t2.t, cyc.t, cyc.ambient_kpa), rtol=1e-6)


def test_measure_channels_is_the_sensors_then_the_auxiliary_channels():
    a = EngineSimulator("whtc", 10.0, ambient_kpa=90.0, duration_s=5, seed=2)
    b = EngineSimulator("whtc", 10.0, ambient_kpa=90.0, duration_s=5, seed=2)
    assert a.channel_names == list(a.sensor_names) + list(AUX_NAMES)
    while not a.done:
        ya, yb = a.measure_channels(), b.measure()
        np.testing.assert_array_equal(ya[:9], yb)
        assert ya[9] == pytest.approx(90.0, abs=5 * AP_NOISE_SD)
        a.advance()
        b.advance()
    np.testing.assert_allclose(a.table().array(["AP"])[:, 0],
                               b.table().array(["AP"])[:, 0])


@pytest.fixture(scope="module")
def hdde10_model():
    from sfdia.plant.population import Population, simulate_population
    from sfdia.training import train, tune

    cfg = load_config("hdde10")
    kw = dict(spread=False, aging=(0.0,), starts=("hot",), ambient_c=(20.0,),
              ambient_kpa=(80.0, 101.3), run_s=600.0)
    tr = simulate_population(Population(engines=2, seed=0, **kw), 5.0)
    va = simulate_population(Population(engines=2, seed=1, **kw), 5.0)
    res = train(tr, va, cfg, families=("ridge",))
    res.model.thresholds = tune(res.model, va, method="ours").thresholds
    return res.model


def test_an_hdde10_model_closes_the_loop_and_uses_ap(hdde10_model):
    model = hdde10_model
    assert "AP" in model.config.names
    assert any("AP" in ins for ins in model.residual_inputs)
    plant = {"cycle": "whtc", "seed": 5, "duration_s": 400.0, "ambient_kpa": 85.0}
    tr, truth, tab = run_plant(model, model.settings, plant, [], rate_hz=5.0)
    j = model.config.names.index("AP")
    np.testing.assert_allclose(tr.S[:, j], tab.array(["AP"])[:, 0])
    np.testing.assert_allclose(truth[:, j], 85.0)
    # with nothing accommodated the EMS read the raw readings: the engine ran as open loop
    assert not tr.AE.any()
    open_loop = EngineSimulator(cycle="whtc", rate_hz=5.0, seed=5, duration_s=400.0,
                                ambient_kpa=85.0).run()
    np.testing.assert_allclose(tab.array(["torque_nm"]), open_loop.array(["torque_nm"]))
    # a BP failure is caught, and the EMS then reads the estimate, not the failed sensor
    i = model.monitored.index("BP")
    f = Fault("BP", "step", 200.0, amplitude=2.0 * float(model.thresholds.T_slow[i]))
    # (the 20-min training runs do not cover the WHTC: no domain check for this plumbing test)
    st = model.settings.with_(domain_margin=0.0)
    tr2, _, _tab2 = run_plant(model, st, plant, [f], rate_hz=5.0)
    after = tr2.t > 210.0
    assert tr2.AE[after, i].all()
    # the EMS read the estimate: the boost the controller saw is not the failed reading
    assert np.abs(tr2.V[after, model.config.names.index("BP")]
                  - tr2.S[after, model.config.names.index("BP")]).min() > 0.5 * f.amplitude


def test_a_model_needing_a_channel_the_engine_lacks_is_one_clear_error(small_hdde9_model):
    import copy

    from sfdia.errors import ConfigError
    from sfdia.signals import SensorConfig, SensorSpec

    model = copy.deepcopy(small_hdde9_model)
    specs = [*list(model.config), SensorSpec("EGT", "degC", 0.0, 900.0, "trusted")]
    model.config = SensorConfig("x", tuple(specs))
    with pytest.raises(ConfigError, match="EGT"):
        run_plant(model, model.settings, {"cycle": "whtc", "duration_s": 10.0}, [], rate_hz=5.0)
