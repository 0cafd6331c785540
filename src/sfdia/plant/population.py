"""A fleet of simulated engines: production spread, aging states, an ambient grid, hot and cold starts.

A model trained on one engine in one test cell knows that engine only (docs/fleet-training.md).
:class:`Population` describes a fleet to train on, or to evaluate on, in a few numbers:

* ``engines`` distinct engines, each with its own production spread (``random:SEED``, the spread
  seeds ``SPREAD_BASE·(seed + 1) + e``, never those of :data:`EVAL_SPREAD_BASE` fleets) and one of
  the ``aging`` states (fractions of the ``aged`` preset: 0 new, 1 the preset's high mileage), in
  turn;
* ``runs_per_engine`` runs of ``run_s`` seconds each, each at a point of the ambient grid
  (``ambient_c`` × ``ambient_kpa``), a start (``hot``: the engine warm, ``cold``: soaked at
  the ambient temperature, or a *warm restart* after each stop of ``stops_s``: the hot engine
  stood that long and cooled part of the way, :func:`sfdia.plant.simulator.stop_fraction`) and
  a seeded cycle of ``cycle`` (one generator, or a mix of them), the grid × starts × cycles
  visited in a seeded order so that every point is used before any is used again; with
  ``stratify`` (the default) that order also takes the starts in turn, and within each start
  the ambient temperatures in turn, so that 16 runs of four starts hold four of each, one per
  temperature (a calibration rests on its rarest start).

The ``training`` generator opens every run with a warm-up's gentle load (idle, then at most 45 %
load), so on its own a population never holds a warm engine started straight into a climb, nor
a cold engine under load: a mix with the plain kinds (``steady``, ``ramps``, ``urban``,
``highway``) puts both starts under every kind of load (docs/fleet-training.md).

:func:`simulate_population` runs every engine and joins the runs into one table, one missing
sample between runs (as :func:`sfdia.io.load.join_recordings` joins recorded files): training
restarts every history feature there and calibration every filter
(:func:`sfdia.training.robust.recording_ranges`). Each run's own meta (engine, ambient, start,
seeds) is in ``meta["parts"]``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.plant.cycles import CYCLES

#: spread seeds of training populations: SPREAD_BASE·(seed + 1) + engine
SPREAD_BASE = 10_000
#: spread seeds below this are left to evaluation fleets (``sfdia.evaluation.fleet``)
EVAL_SPREAD_BASE = 1_000
STARTS = ("hot", "cold")
#: the most samples one population may hold (the joined table is in memory)
MAX_SAMPLES = 20_000_000


@dataclass(frozen=True)
class PopulationRun:
    """One run of a population: which engine, where, how started."""

    index: int
    engine: int
    variant: str
    ambient_c: float
    ambient_kpa: float
    start: str
    cycle: str
    cycle_seed: int
    duration_s: float
    #: a warm restart (``start`` "warm"): seconds the hot engine stood before the run
    stop_s: float | None = None

    @property
    def cold_start(self) -> bool:
        return self.start == "cold"

    def label(self) -> str:
        start = (f"warm start after a {self.stop_s:g}-s stop" if self.stop_s is not None
                 else f"{self.start} start")
        return (f"run {self.index}: engine {self.engine} ({self.variant}), {self.ambient_c:g} °C, "
                f"{self.ambient_kpa:g} kPa, {start}")


@dataclass(frozen=True)
class Population:
    """A fleet of engines and the conditions they run in (module docstring)."""

    engines: int = 12
    runs_per_engine: int = 1
    seed: int = 0
    aging: tuple[float, ...] = (0.0, 0.5, 1.0)
    # the envelope a fleet model is certified for: its edges must be in the data (outside the
    # training range the scheme's domain check decides nothing)
    ambient_c: tuple[float, ...] = (-10.0, 5.0, 20.0, 40.0)
    ambient_kpa: tuple[float, ...] = (70.0, 85.0, 101.3)
    starts: tuple[str, ...] = STARTS
    #: warm restarts: each stop (s) is one more start beside ``starts`` (none: hot and cold only)
    stops_s: tuple[float, ...] = ()
    #: a cycle generator (or CSV file) for every run, or a mix of them, one per run in turn
    cycle: str | tuple[str, ...] = "training"
    run_s: float = 1080.0
    #: production spread on every engine (False: every engine the nominal one, aged as given)
    spread: bool = True
    #: spread seeds SPREAD_BASE·(seed + 1) + e (training), or spread_base + e when set (evaluation)
    spread_base: int | None = None
    #: the seeded order takes the starts in turn, and within each start the ambient
    #: temperatures in turn (False: the grid's plain seeded order, as populations made
    #: before this option had)
    stratify: bool = True

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        def bad(msg: str) -> ConfigError:
            return ConfigError(f"population: {msg}")

        for name in ("engines", "runs_per_engine"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 100_000):
                raise bad(f"{name} must be an integer in [1, 100000], got {v!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise bad(f"seed must be a non-negative integer, got {self.seed!r}")
        for name, lo, hi in (("aging", 0.0, 2.0), ("ambient_c", -50.0, 60.0),
                             ("ambient_kpa", 50.0, 110.0)):
            vals = getattr(self, name)
            if not vals or any(not (isinstance(v, int | float) and not isinstance(v, bool)
                                    and lo <= v <= hi) for v in vals):
                raise bad(f"{name} must be a non-empty list of numbers in [{lo:g}, {hi:g}], "
                          f"got {list(vals)!r}")
        if not self.starts or any(s not in STARTS for s in self.starts):
            raise bad(f"starts must be a non-empty list of {', '.join(STARTS)}, got "
                      f"{list(self.starts)!r} (warm restarts: stops_s, the stops in seconds)")
        if any(not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    and v > 0) for v in self.stops_s):
            raise bad(f"stops_s must be a list of positive numbers of seconds, got "
                      f"{list(self.stops_s)!r}")
        mix = self.cycles
        if not mix or any(not isinstance(c, str) or not c.strip() for c in mix):
            raise bad(f"cycle must be a cycle's name or a non-empty list of names, got "
                      f"{self.cycle!r}")
        unknown = [c for c in mix if c.strip().lower() not in CYCLES
                   and not c.lower().endswith(".csv")]
        if unknown:
            raise bad(f"unknown cycle(s) {', '.join(map(repr, unknown))}; allowed: "
                      f"{', '.join(CYCLES)} or .csv files")
        if not (isinstance(self.run_s, int | float) and math.isfinite(self.run_s)
                and 60.0 <= self.run_s <= 86_400.0):
            raise bad(f"run_s must be a number of seconds in [60, 86400], got {self.run_s!r}")
        if self.spread_base is not None and not (isinstance(self.spread_base, int)
                                                 and self.spread_base >= 0):
            raise bad(f"spread_base must be a non-negative integer, got {self.spread_base!r}")
        if not isinstance(self.stratify, bool):
            raise bad(f"stratify must be true or false, got {self.stratify!r}")

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], where: str = "population") -> Population:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                              f"{', '.join(sorted(known))}")
        kw: dict[str, Any] = {}
        for k, v in doc.items():
            if k in ("aging", "ambient_c", "ambient_kpa", "starts", "stops_s") or (
                    k == "cycle" and isinstance(v, list | tuple)):
                if not isinstance(v, list | tuple):
                    v = [v]
                kw[k] = tuple(v)
            else:
                kw[k] = v
        try:
            return cls(**kw)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {str(exc).removeprefix('population: ')}") from None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @property
    def cycles(self) -> tuple[str, ...]:
        """The cycle generators of the runs (one, or the mix)."""
        if isinstance(self.cycle, str):
            return (self.cycle,)
        return tuple(self.cycle) if isinstance(self.cycle, list | tuple) else ()

    def cycle_label(self) -> str:
        return "/".join(self.cycles)

    @property
    def n_runs(self) -> int:
        return self.engines * self.runs_per_engine

    @property
    def hours(self) -> float:
        return self.n_runs * self.run_s / 3600.0

    def variant(self, engine: int) -> str:
        """The engine's variant specification (:func:`sfdia.plant.variants.resolve_variant`)."""
        a = self.aging[engine % len(self.aging)]
        parts = [f"aged@{a:g}"] if a > 0 else []
        if self.spread:
            base = (self.spread_base if self.spread_base is not None
                    else SPREAD_BASE * (self.seed + 1))
            parts.append(f"random:{base + engine}")
        return "+".join(parts) or "nominal"

    def runs(self) -> list[PopulationRun]:
        """Every run, engine by engine (the conditions: module docstring)."""
        # one cycle: the grid (and its seeded order) of a population without a mix
        starts: list[tuple[str, float | None]] = [(s, None) for s in self.starts]
        starts += [("warm", float(d)) for d in self.stops_s]
        grid = list(itertools.product(self.ambient_c, self.ambient_kpa, starts, self.cycles))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x9091]))
        order: list[int] = []
        while len(order) < self.n_runs:
            perm = rng.permutation(len(grid)).tolist()
            if self.stratify:
                # a calibration rests on its rarest start (a cold start at −10 °C): a small
                # population must not leave one out by the luck of its draw
                perm = _in_turn(perm, lambda g: grid[g][2], lambda g: grid[g][0])
            order += perm
        out = []
        for r in range(self.n_runs):
            e = r // self.runs_per_engine
            ta, pa, (start, stop), cyc = grid[order[r]]
            out.append(PopulationRun(r, e, self.variant(e), float(ta), float(pa), start,
                                     cyc, 1_000_000 * (self.seed + 1) + r,
                                     float(self.run_s), stop))
        return out


def _in_turn(items: list[int], key: Callable[[int], Any],
             subkey: Callable[[int], Any] | None = None) -> list[int]:
    """``items`` reordered so that their ``key`` values come in turn (each value once per round,
    in the order they first appear, as long as it has items left), keeping their order within a
    value; with ``subkey`` each value's items are first put in turn by it the same way."""
    groups: dict[Any, list[int]] = {}
    for it in items:
        groups.setdefault(key(it), []).append(it)
    queues = [_in_turn(g, subkey) if subkey is not None else g for g in groups.values()]
    out: list[int] = []
    for r in range(max(len(q) for q in queues)):
        out += [q[r] for q in queues if r < len(q)]
    return out


def simulate_run(run: PopulationRun, rate_hz: float, *, sensor_noise: bool = True,
                 quantise: bool = False) -> Table:
    """One run of a population, open loop (the EMS on the raw sensors), soak events dropped: a
    cold run starts soaked once, at its ambient."""
    import dataclasses

    from sfdia.plant.cycles import make_cycle
    from sfdia.plant.simulator import EngineSimulator

    cyc = dataclasses.replace(make_cycle(run.cycle, seed=run.cycle_seed,
                                         duration_s=run.duration_s), soak_s=())
    sim = EngineSimulator(cyc, rate_hz, run.variant, run.ambient_c, run.ambient_kpa,
                          run.cycle_seed, sensor_noise, quantise, run.cold_start,
                          stop_s=run.stop_s)
    tab = sim.run()
    tab.meta["population_run"] = asdict(run)
    return tab


def simulate_population(pop: Population, rate_hz: float, *, sensor_noise: bool = True,
                        quantise: bool = False,
                        progress: Callable[[int, int, str], None] | None = None,
                        runs: Sequence[PopulationRun] | None = None) -> Table:
    """Every run of ``pop`` (or ``runs`` of it), joined in time (module docstring)."""
    from sfdia.io.load import join_recordings

    runs = list(pop.runs() if runs is None else runs)
    n = sum(round(r.duration_s * rate_hz) + 2 for r in runs)
    if n > MAX_SAMPLES:
        raise ConfigError(f"population: {pop.n_runs} runs of {pop.run_s:g} s at {rate_hz:g} Hz are "
                          f"{n:,} samples; at most {MAX_SAMPLES:,} fit in one table (fewer runs, "
                          "shorter runs or a lower rate)")
    tables = []
    for k, run in enumerate(runs):
        if progress is not None:
            progress(k, len(runs), run.label())
        tables.append(simulate_run(run, rate_hz, sensor_noise=sensor_noise, quantise=quantise))
    if progress is not None:
        progress(len(runs), len(runs), "done")
    tab = join_recordings(tables, [r.label() for r in runs], rate_hz,
                          meta={"population": pop.to_dict(),
                                "cycle": f"population of {pop.cycle_label()}",
                                "variant": {"name": f"population of {pop.engines} engines"}})
    # each run's notes are the simulator's own, the same for every run: once, unprefixed
    tab.notes = list(dict.fromkeys(n for t in tables for n in t.notes))
    tab.notes.append(f"{len(runs)} runs of {pop.engines} engines joined in time with one missing "
                     "sample between them")
    return tab
