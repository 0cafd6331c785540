"""The stuck-at check: a reading that stops moving while its estimate moves opens an episode;
its calibration on the validation data's flat stretches; streaming equals batch."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ModelError
from sfdia.faults import Fault, inject
from sfdia.scheme import Scheme
from sfdia.scheme.model import Thresholds
from sfdia.synthetic import synthetic_config, synthetic_table
from sfdia.training.nominal import STUCK_MARGIN, STUCK_MIN_S, STUCK_MOVE_FLOOR, flat_runs

RATE = 5.0
ONSET = 300.0


@pytest.fixture(scope="module")
def trained():
    from sfdia.scheme.model import Feature
    from sfdia.training import SearchGrid, train, tune

    cfg = synthetic_config()
    tr, va = synthetic_table(3600, RATE, seed=21), synthetic_table(900, RATE, seed=22)
    res = train(tr, va, cfg, features=[Feature("LOAD", 60.0)],
                grid=SearchGrid(E1=(0.05,), E2=(0.2,), lam=(0.6,)))
    tu = tune(res.model, va, method="ours", target_hours=10.0)
    res.model.thresholds = tu.thresholds
    return res.model, va, tu


def test_flat_runs_by_hand():
    t = np.arange(10) * 0.5
    x = np.array([1.0, 1.0, 1.0, 2.0, np.nan, np.nan, 3.0, 3.0, 4.0, 4.0])
    g = np.array([0.0, 0.5, -0.25, 9.0, 9.0, 9.0, 1.0, 1.5, 7.0, 7.0])
    assert flat_runs(t, x, g, [(0, 10)]) == [(1.0, 0.75), (0.5, 0.5), (0.5, 0.0)]
    # a recording boundary ends a run; NaN never forms one
    assert flat_runs(t, x, g, [(0, 2), (2, 10)]) == [(0.5, 0.5), (0.5, 0.5), (0.5, 0.0)]


def test_calibration_on_noisy_readings(trained):
    """Synthetic readings carry noise: they never repeat, so the check is the floor: 2 s and
    half of T_slow."""
    model, _, tu = trained
    th = tu.thresholds
    assert set(th.stuck) == set(model.monitored)
    for i, name in enumerate(model.monitored):
        assert th.stuck[name] == (STUCK_MIN_S, pytest.approx(STUCK_MOVE_FLOOR * th.T_slow[i]))
        assert th.details["stuck"][name]["flat_runs"] == 0


def test_calibration_on_a_quantised_reading_clears_its_own_flat_stretches(trained):
    """A coarsely quantised healthy reading stays flat while the estimate moves: the check is
    raised above the most the estimate moved in any such stretch, and the calibration data then
    raise no episode."""
    from sfdia.io.table import Table
    from sfdia.training import tune

    model, va, _ = trained
    names = model.config.names
    S = va.array(names).copy()
    j = names.index("TEMP")
    S[:, j] = np.round(S[:, j] / 4.0) * 4.0  # a 4-degree quantum
    q = Table.from_arrays(va.t, dict(zip(names, S.T, strict=True)), dict(va.units))
    tu = tune(model, q, method="ours", target_hours=10.0)
    rep = tu.thresholds.details["stuck"]["TEMP"]
    assert rep["flat_runs_long"] > 0
    i = model.monitored.index("TEMP")
    assert tu.thresholds.stuck["TEMP"][1] == pytest.approx(max(
        STUCK_MOVE_FLOOR * tu.thresholds.T_slow[i], STUCK_MARGIN * rep["flat_max_move"]))
    model2 = _with(model, tu.thresholds)
    tr = Scheme(model2).run(S, va.t)
    assert not np.asarray(tr.AE, dtype=bool)[:, i].any()


def _with(model, th):
    import copy

    m = copy.deepcopy(model)
    m.thresholds = th
    return m


def _stuck_data(model, sensor):
    tab = synthetic_table(900, RATE, seed=23)
    names = model.config.names
    S = inject(tab.t, tab.array(names), names, [Fault(sensor, "stuck", ONSET)])
    return tab.t, S


@pytest.mark.parametrize("sensor", ["PRES", "TEMP", "FUELP"])
def test_a_frozen_reading_opens_an_episode_once_the_estimate_moved(trained, sensor):
    """The episode starts at the first sample at least stuck_s after the reading froze at which
    the residual-bank estimate's range since the freeze reaches stuck_move, unless the slow
    residual got there first; without the check it comes later, or never."""
    model, _, _ = trained
    t, S = _stuck_data(model, sensor)
    i = model.monitored.index(sensor)
    tr = Scheme(model).run(S, t)
    AE = np.asarray(tr.AE, dtype=bool)[:, i]
    assert not AE[t < ONSET].any()
    k0 = int(np.searchsorted(t, ONSET))  # the frozen value is the reading at the onset
    dur, move = model.thresholds.stuck[sensor]
    G = np.asarray(tr.G)[:, i]
    rng = np.maximum.accumulate(G[k0:]) - np.minimum.accumulate(G[k0:])
    cand = np.flatnonzero((t[k0:] - t[k0] >= dur - 1e-9) & (rng >= move))
    assert cand.size, "the estimate never moved enough in this run"
    by_stuck = k0 + int(cand[0])
    first = k0 + int(np.flatnonzero(AE[k0:])[0])
    assert first <= by_stuck
    off = Scheme(model, model.settings.with_(stuck_check=False)).run(S, t)
    AE_off = np.asarray(off.AE, dtype=bool)[:, i]
    later = np.flatnonzero(AE_off[k0:])
    if first < by_stuck:  # the residual was faster: the check changed nothing
        assert later.size and k0 + later[0] == first
    else:
        assert not later.size or k0 + later[0] > first
    # on these data the check is what catches the frozen pressures (2 s and 3 s after the
    # freeze, against 4.2 s and 42 s without it); the temperature's residual is faster
    assert (first == by_stuck) is (sensor != "TEMP")
    # the episode lasts as long as the reading stays frozen (it cannot be released; outside the
    # training domain it is handed back, the episode standing)
    HB = np.asarray(tr.handed_back, dtype=bool)[:, i]
    assert (AE | HB)[first:].all()


def test_streaming_equals_batch_with_the_check(trained):
    model, _, _ = trained
    t, S = _stuck_data(model, "TEMP")
    n = 2000
    batch = Scheme(model).run(S[:n], t[:n])
    sch = Scheme(model)
    for k in range(n):
        V, st = sch.step(S[k], float(t[k]))
        assert np.array_equal(V, batch.V[k], equal_nan=True)
        assert np.array_equal(st.AE, batch.AE[k])


def test_thresholds_keep_the_check_and_refuse_nonsense(trained):
    model, _, _ = trained
    th = model.thresholds
    back = Thresholds.from_dict(th.to_dict(model.monitored), model.monitored)
    assert back.stuck == th.stuck
    with pytest.raises(ModelError, match="stuck-at check of TEMP"):
        Thresholds(th.T_fast, th.T_slow, stuck={"TEMP": (0.0, 1.0)})
    d = th.to_dict(model.monitored)
    d["stuck"]["LOAD"] = {"stuck_s": 2.0, "stuck_move": 1.0}
    with pytest.raises(ModelError, match="stuck-at check for LOAD: not a monitored sensor"):
        Thresholds.from_dict(d, model.monitored)
    # the seed's rule calibrates none
    from sfdia.training import tune

    assert tune(model, synthetic_table(900, RATE, seed=22), method="seed").thresholds.stuck == {}


def test_a_check_calibrated_on_continuous_readings_can_be_turned_off(trained):
    """Where readings arrive quantised (a bus), the live cores turn off the checks calibrated on
    readings that never repeated; a sensor calibrated on flat stretches keeps its check."""
    from sfdia.io.table import Table
    from sfdia.training import tune

    model, va, tu = trained
    assert tu.thresholds.stuck_on_continuous() == list(model.monitored)
    names = model.config.names
    S = va.array(names).copy()
    j = names.index("TEMP")
    S[:, j] = np.round(S[:, j] / 4.0) * 4.0
    th = tune(model, Table.from_arrays(va.t, dict(zip(names, S.T, strict=True)), dict(va.units)),
              method="ours", target_hours=10.0).thresholds
    assert th.stuck_on_continuous() == ["PRES", "FUELP"]
    sch = Scheme(_with(model, tu.thresholds))
    assert sch.disable_stuck_check(["PRES", "TEMP"]) == ["PRES", "TEMP"]
    assert sch.disable_stuck_check(["PRES"]) == []  # already off
    t, S2 = _stuck_data(model, "FUELP")
    on = Scheme(_with(model, tu.thresholds)).run(S2, t)
    off = sch.run(S2, t)  # FUELP's check is still on in both: the same run
    assert np.array_equal(on.AE[:, 2], off.AE[:, 2])
