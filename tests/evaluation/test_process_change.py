"""The seed's limit (§3.5, spec §9): a real process change must not be masked. When the radiator
really fails, coolant and oil temperatures rise together far beyond the training data; the CT
estimate does not extrapolate, so the scheme flags CT — but once the estimators' inputs leave the
training domain it hands CT back (``domain_handback``) and the EMS's protection sees the
overheat."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model():
    from sfdia.plant import EngineSimulator, make_cycle
    from sfdia.signals import load_config
    from sfdia.training import SearchGrid, train, tune

    tabs = []
    for name, seed, dur in (("training", 1, 3600.0), ("validation", 2, 1200.0)):
        cyc = dataclasses.replace(make_cycle(name, seed=seed, duration_s=dur), soak_s=())
        tabs.append(EngineSimulator(cyc, rate_hz=5.0, seed=seed, ambient_kpa=101.3).run())
    res = train(tabs[0], tabs[1], load_config("hdde9"), grid=SearchGrid((0.05,), (0.2,), (0.6,)))
    res.model.thresholds = tune(res.model, tabs[1], method="ours").thresholds
    return res.model


def _overheat(model, settings):
    from sfdia.plant import EngineSimulator
    from sfdia.scheme import Scheme

    sim = EngineSimulator("steady", seed=6, rate_hz=10.0, duration_s=600.0, ambient_kpa=101.3,
                          params={"UA_rad": 150.0, "UA_fan": 0.0})
    sch = Scheme(model, settings, rate_hz=10.0)
    ct_seen = []
    while not sim.done:
        V, _ = sch.step(sim.measure(), sim.time_s)
        ct_seen.append(V[model.config.index("CT")])
        sim.advance(V)
    tab = sim.table()
    return tab, np.array(ct_seen)


def test_a_real_overheat_reaches_the_ems(model):
    tab, ct_seen = _overheat(model, model.settings)
    ct_true = tab.array(["CT_true"])[:, 0]
    t = tab.t
    hot = np.flatnonzero(ct_true > 110.0)
    assert hot.size, "the radiator failure must overheat the engine"
    # within a minute of the real coolant passing 110 °C, the EMS reads it and derates
    k = hot[0] + 60 * 10  # 60 s at 10 Hz
    assert ct_seen[k] > 105.0
    assert tab.array(["derate"])[k:, 0].min() < 1.0
    assert t[k] < t[-1]


def test_without_the_domain_hand_back_the_overheat_is_masked(model):
    """The same run with the hand-back off: CT stays replaced by its estimate (the seed's logic
    has no such guard), which is why the hand-back is on by default."""
    tab, ct_seen = _overheat(model, model.settings.with_(domain_handback=False))
    assert tab.array(["CT_true"])[:, 0].max() > 150.0
    assert ct_seen.max() < 100.0
