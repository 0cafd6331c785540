"""A population of engines: its design (engines, aging, ambient grid, starts) and its table."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sfdia.errors import ConfigError
from sfdia.io.formats import read_table, write_table
from sfdia.plant.population import SPREAD_BASE, Population, simulate_population
from sfdia.plant.variants import VARIANTS, resolve_variant
from sfdia.training.robust import recording_ranges


def test_aging_fraction_interpolates_the_preset():
    full = VARIANTS["aged"]
    half = resolve_variant("aged@0.5")
    for k, f in full.scale.items():
        assert half.scale[k] == pytest.approx(1.0 + 0.5 * (f - 1.0))
    assert resolve_variant("aged@0").scale == {k: 1.0 for k in full.scale}
    assert resolve_variant("aged@1").scale == pytest.approx(full.scale)
    off = resolve_variant("offsets@0.5")
    assert off.offsets["BP"] == pytest.approx(0.5 * VARIANTS["offsets"].offsets["BP"])
    # combined with a spread engine, the factors multiply
    both = resolve_variant("aged@0.5+random:3")
    spread = resolve_variant("random:3")
    assert both.scale["eta_cmax"] == pytest.approx(half.scale["eta_cmax"] * spread.scale["eta_cmax"])


@pytest.mark.parametrize("spec", ["aged@x", "aged@-0.1", "aged@3", "aged@nan", "nosuch@0.5"])
def test_bad_aging_fraction_is_one_clear_error(spec):
    with pytest.raises(ConfigError, match="engine variant"):
        resolve_variant(spec)


def test_every_grid_point_is_used_before_any_is_used_again():
    pop = Population(engines=30, seed=4)
    runs = pop.runs()
    grid = list(itertools.product(pop.ambient_c, pop.ambient_kpa, pop.starts))
    assert len(grid) == 24
    first = {(r.ambient_c, r.ambient_kpa, r.start) for r in runs[:24]}
    assert first == set(grid)
    # aging states in turn, a distinct spread engine each, seeds apart from evaluation fleets
    assert [r.variant for r in runs[:3]] == [f"random:{SPREAD_BASE * 5}",
                                             f"aged@0.5+random:{SPREAD_BASE * 5 + 1}",
                                             f"aged@1+random:{SPREAD_BASE * 5 + 2}"]
    assert len({r.cycle_seed for r in runs}) == len(runs)
    # the design is a pure function of the specification
    assert runs == Population(engines=30, seed=4).runs()
    assert runs != Population(engines=30, seed=5).runs()


def test_starts_and_their_ambient_temperatures_come_in_turn():
    mix = ("training", "steady", "ramps", "urban", "highway")
    pop = Population(engines=16, seed=1, cycle=mix, stops_s=(1800.0, 5400.0))
    runs = pop.runs()
    kinds = [(r.start, r.stop_s) for r in runs]
    # every round of four runs holds each start once: 16 runs, four of each
    for k in range(0, 16, 4):
        assert len(set(kinds[k:k + 4])) == 4
    for kind in set(kinds):
        temps = [r.ambient_c for r in runs if (r.start, r.stop_s) == kind]
        assert sorted(temps) == [-10.0, 5.0, 20.0, 40.0]  # one cold start at each temperature
    # still every grid point before any repeats, and a pure function of the specification
    big = Population(engines=240, seed=1, cycle=mix, stops_s=(1800.0, 5400.0)).runs()
    grid = {(r.ambient_c, r.ambient_kpa, r.start, r.stop_s, r.cycle) for r in big}
    assert len(grid) == 240
    assert big[:16] == runs
    # stratify = false: the plain seeded permutation of the grid, as populations had before
    plain = Population(engines=16, seed=1, cycle=mix, stops_s=(1800.0, 5400.0), stratify=False)
    starts = [(s, None) for s in plain.starts] + [("warm", 1800.0), ("warm", 5400.0)]
    g = list(itertools.product(plain.ambient_c, plain.ambient_kpa, starts, mix))
    perm = np.random.default_rng(np.random.SeedSequence([1, 0x9091])).permutation(len(g))
    assert [(r.ambient_c, r.ambient_kpa, (r.start, r.stop_s), r.cycle)
            for r in plain.runs()] == [g[i] for i in perm[:16]]
    # the same grid points, only in another order
    assert {(r.ambient_c, r.ambient_kpa, r.start, r.stop_s, r.cycle) for r in Population(
        engines=240, seed=1, cycle=mix, stops_s=(1800.0, 5400.0), stratify=False).runs()} == grid
    assert Population.from_dict({"stratify": False}).stratify is False


def test_a_cycle_mix_puts_both_starts_under_every_kind_of_load():
    mix = ("training", "steady", "ramps", "urban", "highway")
    pop = Population(engines=40, seed=2, ambient_c=(0.0, 20.0), ambient_kpa=(101.3,),
                     cycle=mix)
    runs = pop.runs()
    grid = set(itertools.product(pop.ambient_c, pop.starts, mix))
    assert len(grid) == 20
    # every ambient × start × cycle before any repeats: cold starts under every load
    assert {(r.ambient_c, r.start, r.cycle) for r in runs[:20]} == grid
    assert {(r.start, r.cycle) for r in runs} == set(itertools.product(("hot", "cold"), mix))
    # one generator is the population without a mix, run for run
    assert Population(engines=5, cycle=("training",)).runs() == Population(engines=5).runs()
    # a TOML list, and back
    doc = Population.from_dict({"cycle": ["steady", "urban"], "engines": 2}).to_dict()
    assert doc["cycle"] == ["steady", "urban"]
    assert Population.from_dict(doc).cycles == ("steady", "urban")


def test_warm_restarts_are_starts_of_their_own_cooled_by_their_stop():
    pop = Population(engines=24, seed=2, ambient_c=(-10.0, 20.0), ambient_kpa=(101.3,),
                     stops_s=(1800.0, 5400.0))
    runs = pop.runs()
    starts = {(r.start, r.stop_s) for r in runs}
    assert starts == {("hot", None), ("cold", None), ("warm", 1800.0), ("warm", 5400.0)}
    # every ambient × start before any repeats
    assert len({(r.ambient_c, r.start, r.stop_s) for r in runs[:8]}) == 8
    warm = next(r for r in runs if r.stop_s == 5400.0)
    assert "warm start after a 5400-s stop" in warm.label() and not warm.cold_start
    # without stops the population is the one there was, run for run
    assert Population(engines=6, seed=2, stops_s=()).runs() == Population(engines=6, seed=2).runs()
    doc = Population.from_dict({"stops_s": [900, 3600], "engines": 2}).to_dict()
    assert doc["stops_s"] == [900, 3600]
    assert Population.from_dict(doc).stops_s == (900, 3600)
    # simulated: the run starts between the hot and the soaked engine
    one = Population(engines=1, runs_per_engine=2, run_s=60.0, ambient_c=(-10.0,),
                     ambient_kpa=(101.3,), starts=("cold",), aging=(0.0,), stops_s=(3600.0,),
                     seed=1)
    tab = simulate_population(one, 5.0, runs=[r for r in one.runs() if r.start == "warm"])
    ct0 = tab.array(["CT_true"])[0, 0]
    assert -10.0 + 0.3 * 96.0 < ct0 < -10.0 + 0.6 * 96.0  # e^(−0.72) = 0.49 of the excess left
    part = tab.meta["parts"][0]
    assert part["meta"]["stop_s"] == 3600.0 and part["meta"]["population_run"]["start"] == "warm"


def test_a_cold_run_of_a_plain_kind_meets_load_while_cold():
    """The training generator's warm-up opens gently; a cold run of ``steady`` does not."""
    pop = Population(engines=2, run_s=240.0, ambient_c=(-10.0,), ambient_kpa=(101.3,),
                     starts=("cold",), aging=(0.0,), cycle=("training", "steady"), seed=3)
    tab = simulate_population(pop, 5.0)
    X = tab.array(["CT", "VTS"])
    by = {}
    for (a, b), run in zip(recording_ranges(tab), pop.runs(), strict=True):
        assert X[a, 0] == pytest.approx(-10.0, abs=1.5)  # soaked at the ambient
        by[run.cycle] = (float(np.nanmean(X[a:b, 1])), float(np.nanmax(X[a:b, 1])))
    # turbo speed, a load proxy: the cold steady holds run well above the warm-up's load
    assert by["steady"][0] > 1.3 * by["training"][0]
    assert by["steady"][1] > 1.3 * by["training"][1]


def test_runs_per_engine_and_evaluation_spread_base():
    pop = Population(engines=3, runs_per_engine=2, spread_base=100, spread=True)
    runs = pop.runs()
    assert [r.engine for r in runs] == [0, 0, 1, 1, 2, 2]
    assert runs[0].variant == "random:100" and runs[2].variant == "aged@0.5+random:101"
    assert Population(engines=1, aging=(0.0,), spread=False).runs()[0].variant == "nominal"


@pytest.mark.parametrize("doc, msg", [
    ({"engines": 0}, "engines"),
    ({"engines": 2.5}, "engines"),
    ({"ambient_c": [-80]}, "ambient_c"),
    ({"ambient_kpa": []}, "ambient_kpa"),
    ({"starts": ["warm"]}, "starts"),
    ({"run_s": 10}, "run_s"),
    ({"aging": ["x"]}, "aging"),
    ({"colour": 1}, "unknown key"),
    ({"cycle": ["steady", "nosuch"]}, "unknown cycle"),
    ({"cycle": []}, "cycle must be"),
    ({"cycle": 3}, "cycle must be"),
    ({"stops_s": [0]}, "stops_s"),
    ({"stops_s": ["1h"]}, "stops_s"),
    ({"stops_s": [float("inf")]}, "stops_s"),
    ({"stratify": "yes"}, "stratify must be true or false"),
])
def test_bad_population_is_one_clear_error(doc, msg):
    with pytest.raises(ConfigError, match=msg):
        Population.from_dict(doc, "test")


def test_population_table_joins_runs_that_restart(tmp_path):
    pop = Population(engines=3, run_s=120.0, ambient_c=(-10.0, 30.0), ambient_kpa=(80.0,),
                     starts=("cold",), aging=(0.0, 1.0))
    tab = simulate_population(pop, 5.0)
    ranges = recording_ranges(tab)
    assert len(ranges) == 3
    assert [b - a for a, b in ranges] == [600, 600, 600]
    # one missing sample between runs: history features and filters restart there
    X = tab.array(["CT", "AT"])
    for (_, b), (a2, _) in itertools.pairwise(ranges):
        assert a2 == b + 1 and np.all(np.isnan(X[b]))
    # each run at its own ambient, cold: the coolant starts at the ambient temperature
    for (a, _), run in zip(ranges, pop.runs(), strict=True):
        assert X[a, 0] == pytest.approx(run.ambient_c, abs=1.5)
    # the parts survive a Parquet round trip (training and calibration split on them)
    p = tmp_path / "pop.parquet"
    write_table(tab, p)
    back = read_table(p)
    assert recording_ranges(back) == ranges
    assert back.meta["population"]["engines"] == 3
    assert back.meta["parts"][1]["meta"]["population_run"]["variant"] == pop.runs()[1].variant


def test_simulate_population_then_train_adapted_on_the_command_line(tmp_path, capsys):
    from sfdia.cli import main
    from sfdia.training import load_model

    tr, va = tmp_path / "fleet-train.parquet", tmp_path / "fleet-val.parquet"
    assert main(["simulate", "--population", "3", "--duration-s", "240", "--rate-hz", "5",
                 "--cycle", "training,steady", "--out", str(tr)]) == 0
    assert "3 runs of 3 engines" in capsys.readouterr().out
    runs = [p["meta"]["population_run"] for p in read_table(tr).meta["parts"]]
    assert {r["cycle"] for r in runs} == {"training", "steady"}
    toml = tmp_path / "val.toml"
    toml.write_text("[population]\nengines = 2\nseed = 1\nrun_s = 240\n"
                    "ambient_kpa = [90, 101.3]\nstops_s = [1800]\n", encoding="utf-8")
    assert main(["simulate", "--population", str(toml), "--rate-hz", "5", "--out", str(va)]) == 0
    assert "hot/cold starts and warm restarts after 1800 s stops" in capsys.readouterr().out
    assert len(recording_ranges(read_table(va))) == 2
    out = tmp_path / "model"
    assert main(["train", str(tr), "--val", str(va), "--out", str(out), "--grid", "quick",
                 "--family", "ridge", "--adapted", "--select", "detection"]) == 0
    printed = capsys.readouterr().out
    assert "Guarded tracking" in printed
    model = load_model(out)
    # the search judged each validation engine's residual after its own correction
    assert model.training["select_adapted"] is True
    # the calibration says what it saw: two recordings, and of which starts
    det = model.thresholds.details
    assert det["recordings"] == 2 and sum(det["starts"].values()) == 2
    assert "calibrated on 2 recordings: " in printed
    assert all(f"note: only {c} " in printed for c in det["starts"].values())
    guards = {n: model.settings.for_sensor(n).track_guard for n in model.monitored}
    assert all(g >= 1.0 for g in guards.values()) and max(guards.values()) > 1.0
    assert model.thresholds.details["adapted"] is True


def test_population_options_that_cannot_combine_are_one_clear_error(tmp_path, capsys):
    from sfdia.cli import main

    out = tmp_path / "p.parquet"
    assert main(["simulate", "--population", "2", "--variant", "aged", "--out", str(out)]) == 2
    assert "cannot be combined" in capsys.readouterr().err
    assert main(["simulate", "--population", "two", "--out", str(out)]) == 2
    assert "number of engines" in capsys.readouterr().err
    assert main(["simulate", "--population", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert main(["simulate", "--population", "2", "--cycle", "nosuch", "--out", str(out)]) == 2
    assert "unknown cycle" in capsys.readouterr().err
    assert main(["simulate", "--population", "2", "--cycle", "steady,nosuch",
                 "--out", str(out)]) == 2
    assert "unknown cycle(s) 'nosuch'" in capsys.readouterr().err
    assert main(["train", str(out), "--val", str(out), "--out", str(tmp_path / "m"),
                 "--no-tune", "--adapted"]) == 2
    assert not out.exists()


def test_the_shipped_training_population_covers_the_envelope():
    """examples/population_train.toml and population_val.toml (README, docs/fleet-training.md):
    the demo's fleet populations; engines of the spread, new, half aged and aged, at every edge
    of −10…40 °C × 70…101.3 kPa, hot, cold and warm restarts under every kind of load."""
    import tomllib
    from pathlib import Path

    from sfdia.demo.experiment import FLEET_CYCLES, FLEET_STOPS_S, DemoConfig

    def shipped(name: str) -> Population:
        p = Path(__file__).resolve().parents[2] / "examples" / name
        return Population.from_dict(tomllib.loads(p.read_text(encoding="utf-8"))["population"])

    pop = shipped("population_train.toml")
    demo = DemoConfig.make(quick=False, fleet=True).fleet_populations()
    assert pop == demo["training"] and shipped("population_val.toml") == demo["validation"]
    runs = pop.runs()
    assert len(runs) == 32 and len({r.variant for r in runs}) == 32
    assert {r.variant.split("+")[0] for r in runs} >= {"aged@0.5", "aged@1"}
    assert sum(r.variant.startswith("random:") for r in runs) == 11  # every third new
    assert pop.hours == pytest.approx(16.0)
    seen = {(r.ambient_c, r.ambient_kpa) for r in runs}
    for corner in ((-10.0, 70.0), (-10.0, 101.3), (40.0, 70.0), (40.0, 101.3)):
        # a corner of the envelope, or its neighbour on the grid: every edge is in the data
        assert any(abs(c - corner[0]) <= 10 and abs(k - corner[1]) <= 11.3 for c, k in seen)
    assert {(r.start, r.stop_s) for r in runs} == {("hot", None), ("cold", None),
                                                   *(("warm", s) for s in FLEET_STOPS_S)}
    assert pop.cycles == FLEET_CYCLES
    plain = {"steady", "ramps", "urban", "highway"}
    for start in ("cold", "warm"):  # under the plain kinds of load too
        assert len({r.cycle for r in runs if r.start == start} & plain) >= 2
    # the calibration's data: four of each start, a cold start at every temperature
    val = shipped("population_val.toml").runs()
    assert {k: sum((r.start, r.stop_s) == k for r in val) for k in
            {(r.start, r.stop_s) for r in val}} == {("hot", None): 4, ("cold", None): 4,
                                                    ("warm", 1800.0): 4, ("warm", 5400.0): 4}
    assert sorted(r.ambient_c for r in val if r.start == "cold") == [-10.0, 5.0, 20.0, 40.0]
