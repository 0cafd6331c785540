"""The seed's cycle statistics (:mod:`sfdia.evaluation.cyclestats`): 40 CFR 1065.514 regressions
and limits, COV, ASTM E178 — against hand-worked examples, published values and properties."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.demo import seed_reference as SEED
from sfdia.errors import ConfigError, DataError
from sfdia.evaluation.cyclestats import (
    CycleLimits,
    builtin_limits,
    cov_pct,
    grubbs_critical,
    grubbs_statistics,
    max_test_speed,
    omission_masks,
    outlier_test,
    regression,
    validate_cycle,
    validate_plant_run,
)

# --- the regression of 1065.602 ------------------------------------------------------------------


def test_regression_worked_example():
    # x = 0..4, y = 1 3 2 5 4: x̄ = 2, ȳ = 3, Σdx·dy = 8, Σdx² = 10 → a1 = 0.8, a0 = 3 − 1.6 = 1.4;
    # fitted 1.4 2.2 3.0 3.8 4.6, residuals −0.4 0.8 −1.0 1.2 −0.6, Σe² = 3.6 →
    # SEE = √(3.6 / 3) = √1.2; Σdy² = 10 → r² = 1 − 3.6/10 = 0.64
    r = regression([0, 1, 2, 3, 4], [1, 3, 2, 5, 4])
    assert r.slope == pytest.approx(0.8)
    assert r.intercept == pytest.approx(1.4)
    assert r.see == pytest.approx(math.sqrt(1.2))
    assert r.r2 == pytest.approx(0.64)
    assert r.n == 5


def test_regression_second_worked_example():
    # x = 10 20 30, y = 12 18 33: x̄ = 20, ȳ = 21, dx = −10 0 10, dy = −9 −3 12 → Σdx·dy = 210,
    # Σdx² = 200 → a1 = 1.05, a0 = 21 − 21 = 0; fitted 10.5 21 31.5, residuals 1.5 −3 1.5,
    # Σe² = 13.5 → SEE = √13.5 (N − 2 = 1); Σdy² = 234 → r² = 1 − 13.5/234
    r = regression([10, 20, 30], [12, 18, 33])
    assert (r.slope, r.intercept) == pytest.approx((1.05, 0.0), abs=1e-12)
    assert r.see == pytest.approx(math.sqrt(13.5))
    assert r.r2 == pytest.approx(1 - 13.5 / 234)


@pytest.mark.parametrize(("x", "y", "msg"), [
    ([1, 2], [1, 2], "at least 3"),
    ([1, 2, 3], [1, 2], "3 reference and 2 feedback"),
    ([1, 2, np.nan], [1, 2, 3], "not finite"),
    ([5, 5, 5], [1, 2, 3], "constant"),
])
def test_regression_bad_input_is_one_clear_error(x, y, msg):
    with pytest.raises(DataError, match=msg):
        regression(x, y)


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=3, max_size=30).filter(
    lambda p: np.ptp([a for a, _ in p]) > 1e-3), st.randoms(use_true_random=False))
def test_regression_does_not_depend_on_the_order_of_the_pairs(pairs, rnd):
    x, y = map(np.array, zip(*pairs, strict=True))
    perm = list(range(len(pairs)))
    rnd.shuffle(perm)
    a, b = regression(x, y), regression(x[perm], y[perm])
    for k in ("slope", "intercept", "see", "r2"):
        assert getattr(a, k) == pytest.approx(getattr(b, k), rel=1e-9, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=3, max_size=30).filter(lambda v: np.ptp(v) > 1e-3),
       st.floats(0.1, 10.0), st.floats(-100, 100))
def test_perfect_feedback_and_affine_feedback(x, gain, offset):
    x = np.array(x)
    r = regression(x, x)
    assert (r.slope, r.intercept, r.see) == pytest.approx((1.0, 0.0, 0.0), abs=1e-6)
    assert r.r2 == pytest.approx(1.0)
    r = regression(x, gain * x + offset)
    assert r.slope == pytest.approx(gain, rel=1e-6)
    assert r.intercept == pytest.approx(offset, abs=1e-6 * (1 + abs(offset) + gain * np.abs(x).max()))


# --- the limits of 1065.514 Table 2 --------------------------------------------------------------


def test_the_seeds_table_37_limits_are_table_2_for_its_engine():
    # the seed's engine: warm idle 652 rpm (10 %: ±65.2), maximum test speed 2100 rpm (5 %: 105),
    # maximum mapped torque 1416.9 ft-lb (2 %: ±28.338, 10 %: 141.69), power 376.6 bhp (2 %:
    # ±7.532, 10 %: 37.66) — the units only have to agree with the data's
    tab = CycleLimits(652.0, 2100.0, 1416.9, 376.6).table()
    for sig, stats in SEED.CYCLE_REGRESSION.items():
        for stat, (lo, _value, hi) in stats.items():
            if (sig, stat) == ("power", "r2"):
                continue  # the next test
            ours_lo, ours_hi = tab[sig][stat]
            assert ours_lo == pytest.approx(lo, abs=5e-4), (sig, stat)
            if stat == "r2":
                assert ours_hi is None  # r² has no upper criterion (the seed prints 1.000)
                continue
            assert ours_hi == pytest.approx(hi, abs=5e-4), (sig, stat)


def test_power_r2_criterion_is_the_regulations_not_the_seeds():
    # today's 1065.514 Table 2: r² ≥ 0.910 for power; the seed's lab printed 0.850 (torque's)
    assert CycleLimits(652.0, 2100.0, 1416.9, 376.6).table()["power"]["r2"] == (0.910, None)
    assert SEED.CYCLE_REGRESSION["power"]["r2"][0] == 0.850


def test_max_test_speed_by_hand():
    # P = 50 100 50 kW at 1000 2000 3000 rpm: 98 % of P_max at 1960 and 2040 rpm → f_nPmax = 2000;
    # sums of squares 0.5² + 0.5², 1 + 1, 1.5² + 0.5² = 0.5, 2.0, 2.5; 98 % of 2.5 = 2.45 is
    # crossed at 2900 rpm and held to the map's end, 3000 rpm → f_ntest = 2950
    assert max_test_speed([1000, 2000, 3000], [50, 100, 50]) == pytest.approx(2950.0)
    # P = 10 20 100: 98 kW crossed at 2975 rpm, held to 3000 → f_nPmax = 2987.5; sums of squares
    # (n/2987.5)² + (P/100)² = 0.12204, 0.48818, 2.00838; 98 % = 1.96821 crossed at
    # 2000 + (1.96821 − 0.48818)/(2.00838 − 0.48818) · 1000 = 2973.6 → f_ntest = 2986.8
    assert max_test_speed([1000, 2000, 3000], [10, 20, 100]) == pytest.approx(2986.8, abs=0.05)


def test_builtin_engine_limits():
    lim = builtin_limits()
    # the shipped full-load curve's maximum, 2155.97 N·m at 725 rpm, and 500 rpm warm idle
    assert lim.max_torque_nm == pytest.approx(2155.97)
    assert lim.warm_idle_rpm == 500.0
    assert 1500.0 < lim.max_test_speed_rpm <= 2000.0
    assert 300.0 < lim.max_power_kw < 450.0


def test_limits_must_be_positive():
    with pytest.raises(ConfigError, match="max_torque_nm"):
        CycleLimits(600.0, 2000.0, 0.0, 300.0)


# --- validation: verdicts and omissions ----------------------------------------------------------

LIM = CycleLimits(500.0, 2000.0, 2000.0, 300.0)


def _cycle(k: int = 200, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(600, 1900, k), rng.uniform(50, 1800, k)


def test_perfect_feedback_passes_every_criterion():
    n, m = _cycle()
    v = validate_cycle(n, m, n, m, LIM)
    assert v.passed and v.failures == []
    for s in v.signals.values():
        assert s.regression.slope == pytest.approx(1.0) and s.regression.r2 == pytest.approx(1.0)


def test_a_slow_engine_fails_the_speed_slope_only():
    n, m = _cycle()
    v = validate_cycle(n, m, 0.94 * n + 30.0, m, LIM)
    assert not v.passed
    assert v.failures == ["speed slope"]  # power: 0.94 · T·n + 30 T  — still within 0.83..1.03


def test_slope_is_rounded_to_three_decimals_before_the_comparison():
    n, m = _cycle()
    # 0.9496 → 0.950 passes; 0.9494 → 0.949 fails (1065.514(e): rounded as the criterion)
    assert validate_cycle(n, m, 0.9496 * n + 0.0496 * n.mean(), m, LIM).signals["speed"].passed["slope"]
    assert not validate_cycle(n, m, 0.9494 * n + 0.0506 * n.mean(), m,
                              LIM).signals["speed"].passed["slope"]


def test_intercept_and_see_against_their_limits():
    n, m = _cycle()
    # torque offset by 45 N·m: |a0| = 45 > 2 % of 2000 = 40
    assert validate_cycle(n, m, n, m + 45.0, LIM).failures == ["torque intercept"]
    # torque offset by 35 N·m passes
    assert validate_cycle(n, m, n, m + 35.0, LIM).signals["torque"].ok
    # noise of 250 N·m sd on torque: SEE ≈ 250 > 10 % of 2000 = 200
    rng = np.random.default_rng(3)
    v = validate_cycle(n, m, n, m + rng.normal(0, 250, n.size), LIM)
    assert "torque see" in v.failures
    assert v.signals["torque"].regression.see == pytest.approx(250, rel=0.15)


def test_omission_rules_by_hand():
    # point: 0 motoring; 1 idle (0 %, 0 %) with 5 N·m; 2 minimum demand, torque above the
    # reference (T_ref 0 at 1000 rpm, T 30 N·m < 2 %); 3 maximum demand, torque 100 N·m short;
    # 4 maximum demand, both short beyond tolerance (not omitted); 5 maximum demand, speed 1 %
    # short; 6 ordinary
    nr = np.array([900., 500., 1000., 1500., 1500., 1500., 1200.])
    tr = np.array([np.nan, 0., 0., 1800., 1800., 1800., 800.])
    nf = np.array([905., 500., 1000., 1500., 1400., 1485., 1210.])
    tf = np.array([-100., 5., 30., 1700., 1700., 1800., 790.])
    demand = np.array([-1, -1, -1, 1, 1, 1, 0])
    keep, by = omission_masks(nr, tr, nf, tf, LIM, demand=demand)
    assert keep["torque"].tolist() == [False, True, False, False, True, True, True]
    assert keep["speed"].tolist() == [True, False, True, True, True, False, True]
    assert keep["power"].tolist() == [False, False, False, False, True, False, True]
    assert by["torque"] == {"motoring": 1, "min-demand": 1, "max-demand": 1}
    assert by["speed"] == {"idle": 1, "max-demand": 1}
    # no rules: the motoring point has no reference torque, one clear error
    with pytest.raises(DataError, match="motoring"):
        validate_cycle(nr, tr, nf, tf, LIM, demand=demand, omit=False)
    with pytest.raises(ConfigError, match="unknown rule"):
        validate_cycle(nr, tr, nf, tf, LIM, omit=["idling"])


def test_only_the_rules_asked_for_are_applied():
    nr = np.array([900., 500., 1000., 1500., 1200.])
    tr = np.array([np.nan, 0., 0., 1800., 800.])
    nf, tf = nr + 1.0, np.array([-50., 5., 30., 1700., 790.])
    keep, by = omission_masks(nr, tr, nf, tf, LIM, omit=["motoring"])
    assert by == {"speed": {}, "torque": {"motoring": 1}, "power": {"motoring": 1}}
    assert keep["speed"].all()


# --- COV and ASTM E178 ---------------------------------------------------------------------------


def test_cov_of_the_1065_602_example():
    # 1065.602(b), (c): y = 10.60 11.91 11.09 → ȳ = 11.20, σ = 0.6619 (N − 1)
    assert cov_pct([10.60, 11.91, 11.09]) == pytest.approx(100 * 0.6619 / 11.20, rel=2e-4)


def test_cov_bad_input():
    with pytest.raises(DataError, match="at least 2"):
        cov_pct([1.0])
    with pytest.raises(DataError, match="mean is zero"):
        cov_pct([-1.0, 1.0])
    with pytest.raises(DataError, match="not finite"):
        cov_pct([1.0, np.nan])


#: ASTM E178 Table 1 (Grubbs), one-sided test, a handful of the published values
E178_ONE_SIDED = {
    0.01: {3: 1.155, 4: 1.492, 5: 1.749, 6: 1.944, 7: 2.097, 8: 2.221, 9: 2.323, 10: 2.410,
           20: 2.884, 25: 3.009, 30: 3.103},
    0.05: {3: 1.153, 6: 1.822, 7: 1.938, 8: 2.032, 9: 2.110, 10: 2.176, 20: 2.557, 25: 2.663,
           30: 2.745},
}


@pytest.mark.parametrize(("alpha", "n"), [(a, n) for a, v in E178_ONE_SIDED.items() for n in v])
def test_grubbs_critical_values_match_e178(alpha, n):
    assert grubbs_critical(n, alpha, "high") == pytest.approx(E178_ONE_SIDED[alpha][n], abs=6e-4)
    assert grubbs_critical(n, alpha, "low") == grubbs_critical(n, alpha, "high")


def test_two_sided_is_the_one_sided_value_at_half_the_level():
    for n in (3, 5, 12):
        assert grubbs_critical(n, 0.01, "two") == pytest.approx(grubbs_critical(n, 0.005, "high"))
    # E178 Table 1, one-sided 2.5 %: the two-sided 5 % values
    assert grubbs_critical(10, 0.05, "two") == pytest.approx(2.290, abs=6e-4)
    assert grubbs_critical(6, 0.05, "two") == pytest.approx(1.887, abs=6e-4)


def test_grubbs_bad_arguments():
    with pytest.raises(DataError, match="at least 3"):
        grubbs_critical(2)
    with pytest.raises(ConfigError, match="sided"):
        grubbs_critical(5, 0.01, "both")
    with pytest.raises(ConfigError, match="alpha"):
        grubbs_critical(5, 1.5)


def test_outlier_limits_reproduce_the_seeds_tables_14_to_16():
    # the seed's outlier limits are x̄ ± T_crit · s with T_crit(3, 1 %) = 1.155: its CO2 column
    # (printed with enough digits) gives its limits back to the hundredth of a gram
    j = SEED.REPEAT_QUANTITIES.index("co2")
    for tab in SEED.REPEATS.values():
        o = outlier_test([r[j] for r in tab["runs"]], 0.01, "two")
        assert o.upper == pytest.approx(tab["max"][j], abs=0.015)
        assert o.lower == pytest.approx(tab["min"][j], abs=0.015)
        assert round(o.cov_pct, 2) == tab["cov_pct"][j]
        assert not o.outlier


def test_a_clear_outlier_is_found_and_the_limits_are_right():
    x = [10.0, 10.1, 9.9, 10.05, 9.95, 10.0, 15.0]
    o = outlier_test(x, 0.01, "two")
    assert o.outlier and o.suspect == 6
    m, s = np.mean(x), np.std(x, ddof=1)
    assert o.statistic == pytest.approx((15.0 - m) / s)
    assert o.critical == pytest.approx(grubbs_critical(7, 0.01, "two"))
    assert (o.lower, o.upper) == pytest.approx((m - o.critical * s, m + o.critical * s))
    assert not o.within(15.0) and o.within(10.0)
    # the same data tested one-sided for a low outlier: the smallest value is no outlier
    lo = outlier_test(x, 0.01, "low")
    assert lo.suspect == 2 and not lo.outlier and lo.upper is None


def test_three_runs_can_never_show_an_outlier_at_one_percent():
    # Grubbs' statistic of 3 values is at most 2/√3 = 1.1547, the 1 % critical value
    assert grubbs_critical(3, 0.01, "two") == pytest.approx(2 / math.sqrt(3), abs=1e-4)
    assert grubbs_statistics([0.0, 0.0, 1.0])[0] == pytest.approx(2 / math.sqrt(3))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=40),
       st.floats(0.01, 100.0), st.floats(-1e3, 1e3))
def test_grubbs_statistic_is_bounded_and_affine_invariant(x, scale, shift):
    hi, lo = grubbs_statistics(x)
    n = len(x)
    bound = (n - 1) / math.sqrt(n)
    assert 0.0 <= hi <= bound + 1e-9 and 0.0 <= lo <= bound + 1e-9
    if np.std(x) > 1e-6 * (1 + np.abs(x).max()):
        hi2, lo2 = grubbs_statistics(np.asarray(x) * scale + shift)
        assert (hi2, lo2) == pytest.approx((hi, lo), rel=1e-6, abs=1e-9)


def test_critical_values_grow_with_n_and_with_confidence():
    vals = [grubbs_critical(n, 0.01) for n in range(3, 40)]
    assert all(b > a for a, b in itertools.pairwise(vals))
    assert grubbs_critical(10, 0.01) > grubbs_critical(10, 0.05)


# --- the built-in engine -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_run():
    from sfdia.plant import EngineSimulator
    from sfdia.plant.cycles import make_cycle

    cyc = make_cycle("whtc", duration_s=300.0)
    return EngineSimulator(cyc, rate_hz=10.0, seed=3).run(), cyc


def test_a_fault_free_run_of_the_built_in_engine_meets_1065_514(short_run):
    table, cyc = short_run
    v = validate_plant_run(table, cyc)
    assert v.passed, v.failures
    assert v.points == 300
    # the motoring points of the WHTC's first 300 s are left out of torque and power
    assert v.signals["torque"].omitted_by.get("motoring") == int(cyc.motoring.sum())
    assert v.signals["speed"].regression.r2 > 0.97
    assert 0.9 < v.work_ratio < 1.1
    doc = v.to_dict()
    assert doc["standard"] == "40 CFR 1065.514" and doc["signals"]["power"]["ok"]


def test_a_run_with_torque_too_low_fails(short_run):
    import polars as pl

    from sfdia.io.table import Table

    table, cyc = short_run
    frame = table.frame.with_columns(pl.col("torque_nm") * 0.8)
    low = Table(frame, dict(table.units), list(table.notes), dict(table.meta))
    v = validate_plant_run(low, cyc)
    assert "torque slope" in v.failures and "power slope" in v.failures
    assert not any(f.startswith("speed") for f in v.failures)


def test_shift_and_bad_tables(short_run):
    table, cyc = short_run
    # samples at 0, 0.1, …, 299.9 s: a 1 s delay puts the last point (299 s) past the record, a
    # 0.5 s advance the first one before it
    late = validate_plant_run(table, cyc, shift_s=1.0)
    assert late.shift_s == 1.0 and late.points == 299
    assert validate_plant_run(table, cyc, shift_s=-0.5).points == 299
    assert validate_plant_run(table, cyc, shift_s=0.5).points == 300
    with pytest.raises(DataError, match="torque_nm"):
        from sfdia.io.table import Table

        validate_plant_run(Table(table.frame.drop("torque_nm"), {}, [], {}), cyc)
