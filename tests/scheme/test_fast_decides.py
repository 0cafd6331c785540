"""``fast_decides``: an episode also starts on the fast filter (kernel step 5), on the constant
model of conftest (residual of M1 = S − 500 exactly), 10 Hz, ω_fast 1 rad/s, ω_slow 0.3 rad/s,
T_fast 30, T_slow 20."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.scheme import Scheme, SchemeSettings, Thresholds

RATE = 10.0
ST = SchemeSettings(warmup_s=0.0, online_learning=False, domain_margin=0.0, t_persist_s=1e9)
TH = Thresholds(np.array([30.0, 30.0]), np.array([20.0, 20.0]))
ONSET = 100  # sample of the step


def step(height: float, n: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / RATE
    S = np.full((n, 4), 500.0)
    S[:, :2] = 50.0
    S[ONSET:, 2] += height
    return S, t


def first_ae(tr) -> int | None:
    on = np.flatnonzero(tr.AE[:, 0])
    return int(on[0]) if on.size else None


def test_a_large_step_is_accommodated_on_the_fast_filter(const_model):
    S, t = step(100.0)
    slow = Scheme(const_model, ST, TH).run(S, t)
    fast = Scheme(const_model, ST.with_(fast_decides=True), TH).run(S, t)
    # by hand: x_n = 100·(1 − a^n) after n samples of the step; a_fast = exp(−0.1) passes 30 at
    # n = 4 (ln 0.7 / ln a = 3.57), a_slow = exp(−0.03) passes 20 at n = 8 (7.44)
    assert first_ae(fast) == ONSET + 3
    assert first_ae(slow) == ONSET + 7
    assert abs(fast.R_fast[ONSET + 3, 0]) > 30.0 > abs(fast.R_fast[ONSET + 2, 0])
    assert abs(fast.R_slow[ONSET + 3, 0]) < 20.0  # the slow filter had not decided yet
    # the other sensor is untouched either way
    assert not fast.AE[:, 1].any() and not slow.AE[:, 1].any()


def test_a_step_between_the_thresholds_is_decided_as_before(const_model):
    # 25: above T_slow, below T_fast — the fast filter never passes its threshold, so the
    # decision is the slow filter's alone, sample for sample
    S, t = step(25.0)
    slow = Scheme(const_model, ST, TH).run(S, t)
    fast = Scheme(const_model, ST.with_(fast_decides=True), TH).run(S, t)
    np.testing.assert_array_equal(slow.AE, fast.AE)
    assert first_ae(slow) == ONSET + 53  # 25·(1 − a^n) > 20: n = 54 (ln 0.2 / ln a = 53.6)
    # and nothing at all without a fault
    S0, t0 = step(0.0)
    assert not Scheme(const_model, ST.with_(fast_decides=True), TH).run(S0, t0).AE.any()


def test_streaming_equals_batch_with_the_fast_filter_deciding(const_model):
    S, t = step(100.0, n=400)
    st = ST.with_(fast_decides=True)
    batch = Scheme(const_model, st, TH).run(S, t)
    sch = Scheme(const_model, st, TH)
    ae = np.array([sch.step(S[r], float(t[r]))[1].AE for r in range(len(t))])
    np.testing.assert_array_equal(ae, batch.AE)


def test_the_setting_is_a_boolean_and_round_trips():
    assert SchemeSettings.from_dict(SchemeSettings(fast_decides=True).to_dict()).fast_decides
    assert not SchemeSettings.preset("unified").fast_decides
    with pytest.raises(ConfigError, match="fast_decides: expected true or false"):
        SchemeSettings(fast_decides="yes")


def test_per_sensor_the_fast_filter_decides_only_where_asked(const_model):
    # the step on both monitored sensors at once; the fast filter decides for M1 alone
    S, t = step(100.0)
    S[ONSET:, 3] += 100.0
    st = ST.with_(sensors={"M1": {"fast_decides": True}})
    tr = Scheme(const_model, st, TH).run(S, t)
    on = [int(np.flatnonzero(tr.AE[:, i])[0]) for i in range(2)]
    assert on == [ONSET + 3, ONSET + 7]
    assert st.for_sensor("M1").fast_decides and not st.for_sensor("M2").fast_decides
    assert SchemeSettings.from_dict(st.to_dict()).sensors == {"M1": {"fast_decides": True}}
    with pytest.raises(ConfigError, match=r"sensors\.M1\.fast_decides: expected true or false"):
        ST.with_(sensors={"M1": {"fast_decides": 1.0}})
