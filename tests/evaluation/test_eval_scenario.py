"""Scenario files: the contract's example parses; every mistake gives one clear message."""

from __future__ import annotations

import textwrap

import pytest

from sfdia.errors import ConfigError
from sfdia.evaluation.scenario import Scenario, load_scenario, scenario_from_dict
from sfdia.faults import Fault

HDDE9 = ["AT", "BP", "OP", "OT", "CT", "FP", "BT", "RPM", "VTS"]

# The example of docs/evaluation.md, verbatim.
CONTRACT = '''
[data]
# either a recorded log in any supported format ...
file = "logs/drive8.csv"
# ... or the built-in plant
# plant = { cycle = "whtc", seed = 3, ambient_c = 25.0, ambient_kpa = 101.3, variant = "nominal" }
rate_hz = 10.0             # samples the scheme runs at (resampled if the source differs)
closed_loop = true         # plant only: the EMS is fed the SFDIA output (false: open loop)
accommodation = true       # false: detect but never replace (the seed's "failure without accommodation")

[[fault]]
sensor = "BP"
mode = "step"              # step | ramp | intermittent | stuck | gain | noise | spike | dropout
start_s = 200.0
amplitude = 107.085        # sensor units (gain: relative, e.g. 0.15); or
# amplitude_pct_range = 50 # percent of the sensor's validation range stored with the model
ramp_s = 100.0             # ramp: time to full amplitude
pulse_s = 20.0             # intermittent: pulse width
gap_s = 20.0               # intermittent: time between pulses
pulses = 3                 # intermittent: number of pulses
end_s = 600.0              # optional: the fault clears (sensor heals)
'''


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


@pytest.fixture
def logdir(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "drive8.csv").write_text("time_s,BP\n0,100\n", encoding="utf-8")
    return tmp_path


def test_contract_example_verbatim(logdir):
    s = load_scenario(write(logdir, CONTRACT), names=HDDE9, span=(0.0, 1800.0))
    assert s.file == logdir / "logs" / "drive8.csv" and s.plant is None
    assert s.rate_hz == 10.0 and s.closed_loop and s.accommodation and not s.nominal
    # the keys of other modes on this step fault are accepted and have no effect
    assert s.faults[0].to_dict() == Fault("BP", "step", 200.0, amplitude=107.085,
                                          end_s=600.0).to_dict()
    assert s.name == "s" and s.seed == 0


def test_plant_and_every_mode(tmp_path):
    s = load_scenario(write(tmp_path, '''
        name = "fm3-ct"
        seed = 4
        [data]
        plant = { cycle = "whtc", seed = 3, ambient_c = 25.0, ambient_kpa = 101.3, variant = "nominal" }
        closed_loop = false
        accommodation = false

        [[fault]]
        sensor = "CT"
        mode = "intermittent"
        start_s = 320.0
        amplitude_pct_range = 50
        pulse_s = 20.0
        gap_s = 20.0
        pulses = 3

        [[fault]]
        sensor = "BP"
        mode = "ramp"
        start_s = 200
        amplitude = -50
        ramp_s = 100

        [[fault]]
        sensor = "FP"
        mode = "stuck"
        start_s = 400

        [[fault]]
        sensor = "FP"
        mode = "spike"
        start_s = 10
        amplitude = 20
        period_s = 5
        end_s = 60
        '''), names=HDDE9)
    assert s.plant == {"cycle": "whtc", "seed": 3, "ambient_c": 25.0, "ambient_kpa": 101.3,
                       "variant": "nominal"}
    assert s.file is None and s.rate_hz is None and not s.closed_loop and not s.accommodation
    assert [f.mode for f in s.faults] == ["intermittent", "ramp", "stuck", "spike"]
    assert s.faults[0].amplitude_pct_range == 50.0 and s.faults[1].start_s == 200.0
    assert s.name == "fm3-ct" and s.seed == 4
    assert s.to_dict()["fault"][0]["pulses"] == 3


def test_a_warm_restart_reaches_the_plant(tmp_path):
    from sfdia.evaluation.pipeline import _plant_kwargs

    s = load_scenario(write(tmp_path, '[data]\nplant = { cycle = "whtc", stop_s = 3600 }\n'))
    assert s.plant["stop_s"] == 3600
    assert _plant_kwargs(s.plant, 10.0)["stop_s"] == 3600
    assert "stop_s" not in _plant_kwargs({"cycle": "whtc"}, 10.0)


def test_nominal_run(tmp_path):
    s = load_scenario(write(tmp_path, '[data]\nplant = { cycle = "whtc" }\n'))
    assert s.nominal and isinstance(s, Scenario)


BAD = [
    ('[data]\nplant = {cycle="whtc"}\nfile = "x.csv"\n', r"data: give exactly one of file"),
    ('[data]\nrate_hz = 10.0\n', r"data: give exactly one of file"),
    ('rate_hz = 10\n', r"rate_hz: unknown key; allowed: name, description, seed, data, fault"),
    ('[data]\nfile = "missing.csv"\n', r"data.file: no such data file .*missing.csv"),
    ('[data]\nplant = {cycle="whtc", cylce="x"}\n',
     r"data.plant.cylce: unknown key; allowed: cycle, seed, ambient_c"),
    ('[data]\nplant = {seed="3"}\n', r"data.plant.seed: expected an integer, got '3'"),
    ('[data]\nplant = {stop_s=-5}\n', r"data.plant.stop_s: must be ≥ 0, got -5"),
    ('[data]\nplant = {stop_s=inf}\n', r"data.plant.stop_s: expected a finite number"),
    ('[data]\nplant = {stop_s=60, cold_start=true}\n',
     r"data.plant.stop_s: cold_start and stop_s exclude each other"),
    ('[data]\nplant = {cycle="whtc"}\nrate_hz = 0\n', r"data.rate_hz: expected a number of samples"),
    ('[data]\nplant = {cycle="whtc"}\nclosed_loop = "yes"\n',
     r"data.closed_loop: expected true or false"),
    ('[data]\nplant = {cycle="whtc"}\nfoo = 1\n',
     r"data.foo: unknown key; allowed: file, plant, rate_hz, closed_loop, accommodation"),
    ('[data]\nplant = {cycle="whtc"}\n[fault]\nsensor="BP"\n',
     r"fault: write each fault as an array table \[\[fault\]\]"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="stpe"\nstart_s=1\n',
     r"fault\[0\].mode: unknown mode 'stpe'; allowed: step, ramp, intermittent, stuck, gain, "
     r"noise, spike, dropout"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="step"\nstart_s=1\n',
     r"fault\[0\].amplitude: mode step needs amplitude"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="XX"\nmode="step"\nstart_s=1\n'
     'amplitude=1\n', r"fault\[0\].sensor: unknown sensor 'XX'; allowed: AT, BP, OP"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="step"\nstart_s=5000\n'
     'amplitude=1\n', r"fault\[0\].start_s: 5000.0 s is outside the data, which runs from 0 s "
     r"to 1800 s"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="step"\nstart_s=5\n'
     'amplitude="big"\n', r"fault\[0\].amplitude: expected a number, got 'big'"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="step"\nstart_s=5\n'
     'amplitude=1\ncolour="red"\n', r"fault\[0\].colour: unknown key; allowed: sensor, mode"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="dropout"\nstart_s=5\n'
     'end_s=2\n', r"fault\[0\].end_s: must be after start_s = 5.0"),
    ('[data]\nplant = {cycle="whtc"}\n[[fault]]\nsensor="BP"\nmode="intermittent"\nstart_s=5\n'
     'amplitude=1\npulses=0\n', r"fault\[0\].pulses: number of pulses must be an integer >= 1"),
    ('seed = -1\n[data]\nplant = {cycle="whtc"}\n', r"seed: expected an integer >= 0"),
    ('[data\n', r"not valid TOML"),
]


@pytest.mark.parametrize("text, msg", BAD, ids=[f"bad{k}" for k in range(len(BAD))])
def test_bad_scenarios(tmp_path, text, msg):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=msg) as ei:
        load_scenario(p, names=HDDE9, span=(0.0, 1800.0))
    assert str(p) in str(ei.value)  # every message names the file
    assert "\n" not in str(ei.value).strip() or "TOML" in str(ei.value)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match=r"nope.toml: no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_checks_after_loading(tmp_path):
    s = load_scenario(write(tmp_path, '''
        [data]
        plant = { cycle = "whtc" }
        [[fault]]
        sensor = "BP"
        mode = "step"
        start_s = 10
        amplitude_pct_range = 50
        '''))
    with pytest.raises(ConfigError, match=r"fault\[0\].amplitude_pct_range: no range known for 'BP'"):
        s.check(ranges={"CT": 3.0})
    with pytest.raises(ConfigError, match=r"fault\[0\].sensor: unknown sensor 'BP'; allowed: a, b"):
        s.check(names=["a", "b"])
    assert s.check(names=HDDE9, span=(0, 20), ranges={"BP": 200.0}) is s


def test_from_dict_without_file_check():
    s = scenario_from_dict({"data": {"file": "x.parquet"}}, check_file=False)
    assert str(s.file) == "x.parquet"
