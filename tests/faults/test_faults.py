"""Failure modes against hand-computed values; streaming equals batch for every mode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.errors import ConfigError, DataError
from sfdia.faults import MODES, Fault, FaultInjector, fault_from_dict, inject, parse_fault_spec

NAMES = ["AT", "BP", "CT"]
RATE = 10.0


@pytest.fixture(scope="module")
def signals():
    """10 Hz, 0..700 s, three smooth channels with distinct values."""
    t = np.arange(0, 7000) / RATE
    y = np.column_stack([20 + np.sin(t / 30), 150 + 40 * np.sin(t / 50), 85 + 0.01 * t])
    return t, y


def one(t, y, fault, **kw):
    return inject(t, y, NAMES, [fault], **kw)


def at(t, s):
    return int(np.searchsorted(t, s - 1e-9))


def test_step_adds_amplitude_from_onset(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "step", 200.0, amplitude=107.085))
    d = out - y
    assert np.all(d[: at(t, 200), 1] == 0)
    assert np.allclose(d[at(t, 200):, 1], 107.085)
    assert np.all(d[:, [0, 2]] == 0)  # other sensors untouched


def test_step_heals_at_end(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "step", 200.0, amplitude=-5.0, end_s=300.0))
    d = out[:, 1] - y[:, 1]
    assert d[at(t, 199.9)] == 0 and d[at(t, 200)] == pytest.approx(-5)
    assert d[at(t, 299.9)] == pytest.approx(-5) and d[at(t, 300)] == 0


def test_ramp_seed_eq14(signals):
    t, y = signals
    H = 5.63
    out = one(t, y, Fault("CT", "ramp", 400.0, amplitude=H, ramp_s=100.0))
    d = out[:, 2] - y[:, 2]
    assert d[at(t, 399.9)] == 0
    assert d[at(t, 400)] == pytest.approx(0.0, abs=1e-12)
    assert d[at(t, 450)] == pytest.approx(H / 2)  # t_f + 50 s = H/2 for T_R = 100 s
    assert d[at(t, 425)] == pytest.approx(H / 4)
    assert d[at(t, 500)] == pytest.approx(H)
    assert d[at(t, 650)] == pytest.approx(H)
    # slope 0.01·H per second, as the seed's FM2
    assert d[at(t, 410)] - d[at(t, 400)] == pytest.approx(0.1 * H)


def test_intermittent_on_off_times(signals):
    t, y = signals
    f = Fault("CT", "intermittent", 320.0, amplitude=5.63, pulse_s=20, gap_s=20, pulses=3)
    d = one(t, y, f)[:, 2] - y[:, 2]
    on = np.abs(d) > 0
    edges = np.flatnonzero(np.diff(on.astype(int)))  # index before each change
    assert np.allclose(t[edges + 1], [320, 340, 360, 380, 400, 420])
    assert on.sum() == 3 * 200  # 3 pulses × 20 s × 10 Hz
    assert np.allclose(d[on], 5.63)
    assert f.active_intervals(700) == [(320, 340), (360, 380), (400, 420)]


def test_intermittent_cut_by_end(signals):
    t, y = signals
    f = Fault("CT", "intermittent", 320.0, amplitude=1.0, end_s=370.0)
    d = one(t, y, f)[:, 2] - y[:, 2]
    assert f.active_intervals(700) == [(320, 340), (360, 370)]
    assert (d > 0).sum() == 200 + 100


def test_stuck_freezes_onset_value(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "stuck", 200.0, end_s=250.0))
    i0 = at(t, 200)
    assert np.all(out[i0: at(t, 250), 1] == y[i0, 1])
    assert np.array_equal(out[: i0, 1], y[: i0, 1]) and np.array_equal(out[at(t, 250):, 1],
                                                                          y[at(t, 250):, 1])


def test_stuck_keeps_last_valid_reading(signals):
    t, y = signals
    y = y.copy()
    i0 = at(t, 200)
    y[i0 - 2: i0 + 1, 1] = np.nan  # no reading at the onset: the last valid one stays
    out = one(t, y, Fault("BP", "stuck", 200.0))
    assert np.all(out[i0:, 1] == y[i0 - 3, 1])


def test_gain(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "gain", 100.0, amplitude=0.15))
    i0 = at(t, 100)
    assert np.allclose(out[i0:, 1], 1.15 * y[i0:, 1])
    assert np.array_equal(out[:i0], y[:i0])


def test_noise_std_and_seed(signals):
    t, y = signals
    f = Fault("BP", "noise", 100.0, amplitude=2.0, end_s=600.0)
    a = one(t, y, f, seed=1)
    b = one(t, y, f, seed=1)
    c = one(t, y, f, seed=2)
    d = (a - y)[:, 1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(d[: at(t, 100)] == 0) and np.all(d[at(t, 600):] == 0)
    assert np.std(d[at(t, 100): at(t, 600)]) == pytest.approx(2.0, rel=0.05)


def test_spike_every_period(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "spike", 100.0, amplitude=50.0, period_s=10.0, end_s=150.0))
    hit = np.flatnonzero(out[:, 1] != y[:, 1])
    assert np.allclose(t[hit], [100, 110, 120, 130, 140])  # single samples
    assert np.allclose(out[hit, 1] - y[hit, 1], 50.0)


def test_spike_period_not_multiple_of_sample_time(signals):
    t, y = signals
    out = one(t, y, Fault("BP", "spike", 100.0, amplitude=1.0, period_s=2.55, end_s=111.0))
    hit = t[out[:, 1] != y[:, 1]]
    # instants 100, 102.55, 105.1, 107.65, 110.2 → the first sample at or after each
    assert np.allclose(hit, [100.0, 102.6, 105.1, 107.7, 110.2])


def test_dropout(signals):
    t, y = signals
    out = one(t, y, Fault("CT", "dropout", 100.0, end_s=120.0))
    miss = np.flatnonzero(np.isnan(out[:, 2]))
    assert t[miss[0]] == pytest.approx(100) and t[miss[-1]] == pytest.approx(119.9)
    assert miss.size == 200 and not np.isnan(out[:, [0, 1]]).any()


def test_pct_of_range():
    f = Fault("BP", "step", 200.0, amplitude_pct_range=50.0)
    r = f.resolved({"BP": 214.17})
    assert r.amplitude == pytest.approx(107.085) and r.amplitude_pct_range is None
    t = np.arange(0, 300.0)
    y = np.zeros((t.size, 3))
    out = inject(t, y, NAMES, [f], ranges={"BP": 214.17})
    assert out[250, 1] == pytest.approx(107.085)
    with pytest.raises(ConfigError, match=r"amplitude_pct_range needs the range of BP.*CT"):
        inject(t, y, NAMES, [f], ranges={"CT": 3.0})


def test_several_faults_several_sensors(signals):
    t, y = signals
    faults = [Fault("BP", "step", 200, amplitude=10.0), Fault("CT", "ramp", 300, amplitude=4.0),
              Fault("BP", "gain", 250, amplitude=1.0, end_s=260)]
    out = inject(t, y, NAMES, faults)
    i = at(t, 255)
    assert out[i, 1] == pytest.approx((y[i, 1] + 10.0) * 2.0)  # applied in order: step, then gain
    assert out[at(t, 350), 2] == pytest.approx(y[at(t, 350), 2] + 2.0)
    assert out[at(t, 270), 1] == pytest.approx(y[at(t, 270), 1] + 10.0)
    assert np.array_equal(out[:, 0], y[:, 0])
    assert not np.shares_memory(out, y)


ALL = [
    Fault("BP", "step", 200.0, amplitude=107.085, end_s=500.0),
    Fault("CT", "ramp", 150.0, amplitude=5.63, ramp_s=100.0),
    Fault("CT", "intermittent", 320.0, amplitude=-3.0),
    Fault("BP", "stuck", 555.5, end_s=600.0),
    Fault("AT", "gain", 10.0, amplitude=-0.2),
    Fault("BP", "noise", 30.0, amplitude=1.5, end_s=90.0),
    Fault("AT", "noise", 50.0, amplitude=0.5),
    Fault("CT", "spike", 33.3, amplitude=7.0, period_s=7.7),
    Fault("AT", "dropout", 400.0, end_s=410.0),
    Fault("BP", "stuck", 405.0),  # stuck after a dropout on another sensor, over a step
    Fault("CT", "supply_shift", 100.0, amplitude=-0.4, end_s=130.0),
    Fault("CT", "open", 610.0, end_s=620.0),
    Fault("BP", "short_gnd", 620.0, end_s=640.0),
    Fault("CT", "short_supply", 650.0),
]


@pytest.mark.parametrize("fault", ALL, ids=[f"{f.sensor}-{f.mode}" for f in ALL])
def test_streaming_equals_batch_each_mode(signals, fault):
    t, y = signals
    batch = inject(t, y, NAMES, [fault], seed=7)
    inj = FaultInjector([fault], NAMES, seed=7)
    stream = np.array([inj.apply(tt, yy) for tt, yy in zip(t, y, strict=True)])
    assert np.array_equal(batch, stream, equal_nan=True)


def test_streaming_equals_batch_all_at_once(signals):
    t, y = signals
    batch = inject(t, y, NAMES, ALL, seed=3)
    inj = FaultInjector(ALL, NAMES, seed=3)
    stream = np.array([inj.apply(tt, yy) for tt, yy in zip(t, y, strict=True)])
    assert np.array_equal(batch, stream, equal_nan=True)
    inj.reset()  # the same again after a reset
    again = np.array([inj.apply(tt, yy) for tt, yy in zip(t, y, strict=True)])
    assert np.array_equal(again, stream, equal_nan=True)
    assert {f.mode for f in ALL} == set(MODES)


@settings(max_examples=40, deadline=None)
@given(start=st.floats(0, 50), period=st.floats(0.05, 20), rate=st.sampled_from([1.0, 5.0, 10.0,
                                                                                  200.0]))
def test_spike_streaming_equals_batch_any_grid(start, period, rate):
    t = np.arange(0, int(60 * rate)) / rate
    y = np.zeros((t.size, 3))
    f = Fault("BP", "spike", start, amplitude=1.0, period_s=period)
    batch = inject(t, y, NAMES, [f])
    inj = FaultInjector([f], NAMES)
    stream = np.array([inj.apply(tt, yy) for tt, yy in zip(t, y, strict=True)])
    assert np.array_equal(batch, stream)
    # at most one spike per sample, and one for every instant when samples are finer than the period
    n_inst = math.floor((t[-1] - start) / period) + 1 if t[-1] >= start else 0
    assert batch[:, 1].sum() <= n_inst
    if period > 1.0 / rate + 1e-9:
        assert batch[:, 1].sum() == n_inst


def test_window_and_intervals():
    assert Fault("BP", "step", 200.0, amplitude=1).window(1800.0) == (200.0, 1800.0)
    assert Fault("BP", "step", 200.0, amplitude=1, end_s=600).window(1800.0) == (200.0, 610.0)
    assert Fault("BP", "step", 200.0, amplitude=1, end_s=1795).window(1800.0) == (200.0, 1800.0)
    f = Fault("CT", "intermittent", 320.0, amplitude=1)
    assert f.window(1800.0) == (320.0, 430.0)  # last pulse ends at 420 s
    assert Fault("BP", "ramp", 200.0, amplitude=1).active_intervals(900) == [(200.0, 900.0)]


# --- the command-line shorthand ------------------------------------------------------------------
def test_parse_fault_spec():
    assert parse_fault_spec("BP:step:200:107.085") == Fault("BP", "step", 200.0, amplitude=107.085)
    assert parse_fault_spec("CT:ramp:400:5.63:ramp_s=100") == Fault("CT", "ramp", 400.0,
                                                                      amplitude=5.63, ramp_s=100.0)
    assert parse_fault_spec("BP:step:200:50%") == Fault("BP", "step", 200.0,
                                                        amplitude_pct_range=50.0)
    f = parse_fault_spec("FP:intermittent:400:87.5:pulses=4:pulse_s=10:gap_s=5")
    assert (f.pulses, f.pulse_s, f.gap_s) == (4, 10.0, 5.0)
    assert parse_fault_spec("BP:stuck:200:end_s=300") == Fault("BP", "stuck", 200.0, end_s=300.0)
    assert parse_fault_spec("BP:dropout:10") == Fault("BP", "dropout", 10.0)
    # keys of other modes are accepted and have no effect (as in scenario files)
    assert parse_fault_spec("BP:step:200:5:ramp_s=10").to_dict() == Fault(
        "BP", "step", 200.0, amplitude=5.0).to_dict()


@pytest.mark.parametrize("spec, msg", [
    ("BP:step", r"expected SENSOR:MODE:START"),
    ("BP:stpe:200:1", r"mode: unknown mode 'stpe'; allowed: step, ramp, intermittent, stuck"),
    ("BP:step:abc:1", r"start_s: expected a number, got 'abc'"),
    ("BP:step:200", r"amplitude: mode step needs amplitude"),
    ("BP:stuck:200:5", r"amplitude: mode stuck takes no amplitude"),
    ("BP:ramp:200:5:ramp_s=-1", r"ramp_s: ramp duration must be > 0 s"),
    ("BP:step:200:5:foo=1", r"foo: unknown key; allowed: start_s, amplitude"),
    ("BP:intermittent:200:5:pulses=2.5", r"pulses: expected an integer"),
    ("BP:intermittent:200:5:pulses=0", r"pulses: number of pulses must be an integer >= 1"),
    ("BP:intermittent:200:5:gap_s=-1", r"gap_s: gap between pulses must be >= 0 s"),
    ("BP:step:200:5:end_s=100", r"end_s: must be after start_s = 200.0"),
    ("BP:noise:200:-1", r"noise standard deviation must be >= 0"),
    ("BP:gain:200:10%", r"amplitude_pct_range: not for mode gain"),
    ("BP:spike:200:5:period_s=0", r"period_s: spike period must be > 0 s"),
])
def test_parse_fault_spec_errors(spec, msg):
    with pytest.raises(ConfigError, match=msg) as ei:
        parse_fault_spec(spec)
    assert spec in str(ei.value)  # the message names the offending argument


def test_validation_of_dataclass_and_sensors():
    with pytest.raises(ConfigError, match=r"fault.mode: unknown mode 'jump'; allowed: step"):
        Fault("BP", "jump", 1.0, amplitude=1)
    with pytest.raises(ConfigError, match=r"amplitude_pct_range: give either amplitude or"):
        Fault("BP", "step", 1.0, amplitude=1, amplitude_pct_range=5)
    with pytest.raises(ConfigError, match=r"sensor: unknown sensor 'XX'; allowed: AT, BP, CT"):
        inject(np.arange(3.0), np.zeros((3, 3)), NAMES, [Fault("XX", "step", 0.0, amplitude=1)])
    with pytest.raises(ConfigError, match=r"sensor: unknown sensor 'XX'"):
        FaultInjector([Fault("XX", "dropout", 0.0)], NAMES)
    with pytest.raises(DataError, match=r"strictly increasing"):
        inject(np.zeros(3), np.zeros((3, 3)), NAMES, [])
    with pytest.raises(ConfigError, match=r"x.start_s: required"):
        fault_from_dict({"sensor": "BP", "mode": "step"}, "x")


def test_fault_round_trip_through_dict():
    for f in ALL:
        assert fault_from_dict(f.to_dict()) == f


finite = st.floats(-1e6, 1e6, allow_nan=False)


@st.composite
def faults(draw):
    mode = draw(st.sampled_from(MODES))
    start = draw(finite)
    kw = {}
    if mode in ("step", "ramp", "intermittent", "spike"):
        if draw(st.booleans()):
            kw["amplitude"] = draw(finite)
        else:
            kw["amplitude_pct_range"] = draw(finite)
    elif mode == "gain":
        kw["amplitude"] = draw(st.floats(-0.99, 10))
    elif mode == "noise":
        kw["amplitude"] = draw(st.floats(0, 1e3))
    elif mode == "supply_shift":
        kw["amplitude"] = draw(finite)
    if draw(st.booleans()):
        kw["end_s"] = start + draw(st.floats(1e-3, 1e5))
    if mode == "ramp":
        kw["ramp_s"] = draw(st.floats(1e-3, 1e4))
    if mode == "intermittent":
        kw.update(pulse_s=draw(st.floats(1e-3, 1e3)), gap_s=draw(st.floats(0, 1e3)),
                  pulses=draw(st.integers(1, 50)))
    if mode == "spike":
        kw["period_s"] = draw(st.floats(1e-3, 1e3))
    sensor = draw(st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789", min_size=1, max_size=8))
    return Fault(sensor, mode, start, **kw)


@settings(max_examples=200, deadline=None)
@given(faults())
def test_spec_and_dict_round_trip(f):
    assert parse_fault_spec(f.to_spec()) == f
    assert fault_from_dict(f.to_dict()) == f
