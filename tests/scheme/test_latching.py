"""Latching refinements for long real runs (``latch_window_s``, ``invalid_counts``), on the
constant model of conftest (residual of M1 = S − 500 exactly, T_slow = 20, 10 Hz)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.scheme import Scheme, SchemeSettings

ST = SchemeSettings(warmup_s=0.0, online_learning=False, omega_fast=50.0, omega_slow=50.0,
                    domain_margin=0.0, t_persist_s=1e9)
RATE = 10.0


def pulses(starts_s: list[float], width_s: float = 1.0, value: float = 600.0,
           n_s: float = 400.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(n_s * RATE)) / RATE
    S = np.full((len(t), 4), 500.0)
    S[:, :2] = 50.0
    for a in starts_s:
        S[(t >= a) & (t < a + width_s), 2] = value
    return S, t


def episodes_latched(tr) -> tuple[int, float | None]:
    lat = np.flatnonzero(tr.latched[:, 0])
    on = tr.AE[:, 0].astype(int)
    n = int(np.sum(np.diff(np.concatenate([[0], on])) == 1))
    return n, (float(tr.t[lat[0]]) if lat.size else None)


def test_the_third_episode_latches_however_far_apart_by_default(const_model):
    S, t = pulses([50.0, 150.0, 250.0])
    n, lat = episodes_latched(Scheme(const_model, ST).run(S, t))
    assert lat == pytest.approx(250.0) and n == 3


def test_episodes_far_apart_start_the_count_anew(const_model):
    S, t = pulses([50.0, 150.0, 250.0, 300.0, 320.0])
    tr = Scheme(const_model, ST.with_(latch_window_s=60.0)).run(S, t)
    # 50 → 150 → 250: each more than 60 s after the previous one ended: never three in a row;
    # 250, 300 (49 s after 251), 320 (19 s after 301): the third of a count, latched at 320
    n, lat = episodes_latched(tr)
    assert lat == pytest.approx(320.0) and n == 5
    assert not tr.latched[t < 320.0, 0].any()


def test_dropouts_are_accommodated_but_need_not_count(const_model):
    S, t = pulses([50.0, 150.0, 250.0], value=np.nan)
    counted = Scheme(const_model, ST).run(S, t)
    assert episodes_latched(counted)[1] == pytest.approx(250.0)  # the seed: three dropouts latch
    tr = Scheme(const_model, ST.with_(invalid_counts=False)).run(S, t)
    n, lat = episodes_latched(tr)
    assert lat is None and n == 3
    # every dropout sample is replaced by the estimate
    drop = np.isnan(S[:, 2])
    assert tr.AE[drop, 0].all() and np.all(tr.V[drop, 2] == pytest.approx(500.0))
    # a residual episode still counts: two dropouts then three pulses latch at the third pulse
    S2, t2 = pulses([50.0, 100.0], value=np.nan)
    S3, _ = pulses([150.0, 200.0, 250.0])
    S2[t2 >= 140.0] = S3[t2 >= 140.0]
    assert episodes_latched(Scheme(const_model, ST.with_(invalid_counts=False)).run(S2, t2))[1] \
        == pytest.approx(250.0)


def test_settings_validation_and_round_trip():
    with pytest.raises(ConfigError, match="latch_window_s"):
        SchemeSettings(latch_window_s=0.0)
    # a scenario's [scheme] table with "no" for a switch is refused, not read as true
    with pytest.raises(ConfigError, match="invalid_counts: expected true or false, got 'no'"):
        SchemeSettings(invalid_counts="no")
    with pytest.raises(ConfigError, match="accommodation: expected true or false"):
        SchemeSettings(accommodation=1)
    with pytest.raises(ConfigError, match="n_latch: expected a whole number"):
        SchemeSettings(n_latch=2.5)
    st = SchemeSettings(latch_window_s=600.0, invalid_counts=False)
    assert SchemeSettings.from_dict(st.to_dict()) == st
    d = SchemeSettings().to_dict()
    assert d["latch_window_s"] == "inf" and SchemeSettings.from_dict(d).latch_window_s == math.inf


def _stream(sch: Scheme, S: np.ndarray, t: np.ndarray, a: int, b: int):
    rows = [sch.step(S[k], t[k])[1] for k in range(a, b)]
    return np.array([r.AE[0] for r in rows]), np.array([r.latched[0] for r in rows]), \
        np.array([r.learning for r in rows])


def test_clear_decisions_passes_a_repaired_sensor_on_and_catches_one_still_failed(const_model):
    """A service reset (J1939 DM11): episode, latch and count cleared; a failure still present
    is caught again after its persistence, a repaired sensor stays passed on."""
    S, t = pulses([50.0, 150.0, 250.0], width_s=60.0)  # the third pulse lasts to 310 s
    st = ST.with_(online_learning=True, persist_s=2.0)
    sch = Scheme(const_model, st)
    ae, lat, _ = _stream(sch, S, t, 0, 2600)  # to 260 s: latched at the third episode
    assert lat[-1] and ae[-1] and sch.latched_ever
    assert sch.clear_decisions() == ["M1"]
    assert not sch.latched_ever  # learning may resume once nothing is latched
    # still failed (the pulse goes on to 310 s): passed on at once, caught again after 2 s
    ae, lat, _ = _stream(sch, S, t, 2600, 2700)
    first = np.flatnonzero(ae)[0]
    assert not ae[0] and 19 <= first <= 22 and not lat[:first].any()
    assert sch._istate[1, 0] == 1  # the count started anew: one episode, not four
    # repaired (the pulse ended at 310 s): cleared again, it stays passed on and learning resumes
    _stream(sch, S, t, 2700, 3200)
    sch.clear_decisions(["M1"])
    ae, lat, learn = _stream(sch, S, t, 3200, 3600)
    assert not ae.any() and not lat.any() and learn[-1]
    with pytest.raises(Exception, match="not monitored: M9"):
        sch.clear_decisions(["M9"])


UNLATCH = ST.with_(t_persist_s=30.0, unlatch_s=60.0)


def test_a_latch_the_signals_agree_with_again_is_handed_back_after_unlatch_s(const_model):
    """A 50-s excursion latches (t_persist 30 s); 60 s after the reading agrees with its
    estimate again the sensor is passed on, its count at zero; by default it stays latched."""
    S, t = pulses([50.0], width_s=50.0)
    held = Scheme(const_model, ST.with_(t_persist_s=30.0)).run(S, t)
    assert held.latched[t >= 80.1, 0].all() and held.AE[t >= 80.1, 0].all()
    tr = Scheme(const_model, UNLATCH).run(S, t)
    lat = np.flatnonzero(tr.latched[:, 0])
    assert tr.t[lat[0]] == pytest.approx(80.0) and tr.t[lat[-1]] == pytest.approx(159.9)
    # replaced until 60 s after the reading came back at 100 s, passed on from then on
    assert tr.AE[(t >= 50.0) & (t < 160.0), 0].all() and not tr.AE[t >= 160.0, 0].any()
    assert np.all(tr.V[t >= 160.0, 2] == S[t >= 160.0, 2])
    # a new excursion is one episode of a fresh count, not a latch at once
    S2, _ = pulses([50.0, 250.0], width_s=50.0)
    S2[(t >= 250.0) & (t < 251.0), 2] = 600.0
    S2[(t >= 251.0) & (t < 300.0), 2] = 500.0
    tr2 = Scheme(const_model, UNLATCH).run(S2, t)
    assert tr2.AE[(t >= 250.0) & (t < 251.0), 0].all()
    assert not tr2.latched[t >= 200.0, 0].any() and not tr2.AE[t >= 260.0, 0].any()


def test_a_failure_that_stays_and_an_intermittent_one_stay_latched(const_model):
    S, t = pulses([50.0], width_s=1e6)  # failed for good from 50 s
    tr = Scheme(const_model, UNLATCH).run(S, t)
    assert tr.latched[t >= 80.1, 0].all() and tr.AE[t >= 50.0, 0].all()
    # bursts 40 s apart: the agreement between them never lasts 60 s
    S, t = pulses([50.0 + 40.0 * j for j in range(9)], width_s=1.0)
    tr = Scheme(const_model, UNLATCH).run(S, t)
    assert tr.latched[(t >= 130.1) & (t < 380.0), 0].all()
    # after the last burst (370 s) the signals agree: handed back 60 s later
    assert not tr.latched[t >= 431.0, 0].any()


def test_unlatching_streams_as_it_runs_in_batch(const_model):
    S, t = pulses([50.0, 250.0], width_s=50.0)
    tr = Scheme(const_model, UNLATCH).run(S, t)
    ae, lat, _ = _stream(Scheme(const_model, UNLATCH), S, t, 0, len(t))
    assert np.array_equal(ae, tr.AE[:, 0]) and np.array_equal(lat, tr.latched[:, 0])
    assert lat.any() and not lat[-1]


def test_unlatch_settings_are_checked_and_round_trip():
    from sfdia.scheme.generalised import check_settings

    for bad in (0.0, -5.0, float("nan"), True, "300"):
        with pytest.raises(ConfigError, match="unlatch_s"):
            SchemeSettings(unlatch_s=bad)
    st = SchemeSettings(unlatch_s=300.0)
    assert SchemeSettings.from_dict(st.to_dict()) == st
    d = SchemeSettings().to_dict()
    assert d["unlatch_s"] == "inf" and SchemeSettings.from_dict(d).unlatch_s == math.inf
    with pytest.raises(ConfigError, match="unlatch_s"):
        check_settings(st)  # the generalised scheme does not unlatch


def test_after_unlatching_the_seeds_learning_resumes_once_nothing_is_latched(const_model):
    S, t = pulses([50.0], width_s=50.0)
    st = UNLATCH.with_(online_learning=True, adaptation="seed")
    sch = Scheme(const_model, st)
    _, lat, learn = _stream(sch, S, t, 0, len(t))
    assert lat.any() and not lat[-1] and not sch.latched_ever
    assert not learn[(t > 80.1) & (t < 159.0)].any() and learn[-1]
    held = Scheme(const_model, st.with_(unlatch_s=math.inf))
    _, lat, learn = _stream(held, S, t, 0, len(t))
    assert lat[-1] and not learn[t > 80.1].any() and held.latched_ever
