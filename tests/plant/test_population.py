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
