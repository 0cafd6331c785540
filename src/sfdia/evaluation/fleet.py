"""A model on a fleet of engines it never saw: false accommodations and delays engine by engine.

Every run of a :class:`~sfdia.plant.population.Population` (engines of the production spread and
aging states, an ambient grid, hot and cold starts; for evaluation its ``spread_base`` keeps the
engines apart from every training population's) runs closed loop with the scheme between the
sensors and the EMS, once fault-free and once per fault set (e.g. the seed's FM1: BP, CT and FP
failing at their own onsets). Per run the result keeps the false accommodations, each fault's
accommodation delay and isolation, and the share of samples inside what the model's training
covered (every sensor inside its training range).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sfdia import __version__
from sfdia.evaluation.metrics import merge_events
from sfdia.evaluation.pipeline import run_plant
from sfdia.evaluation.results import build_result
from sfdia.faults import Fault
from sfdia.plant.population import Population, PopulationRun
from sfdia.scheme import Model, SchemeSettings

SCHEMA = "sfdia-fleet/1"
#: the evaluation fleet's spread seeds start here (training populations use 10 000 and up)
EVAL_FLEET_SPREAD_BASE = 100
#: the evaluation fleet's ambient grid: wider than a training population's at both ends
EVAL_FLEET_AMBIENT_C = (-10.0, 5.0, 25.0, 40.0)
EVAL_FLEET_AMBIENT_KPA = (70.0, 85.0, 101.3)


def evaluation_fleet(engines: int, seed: int,
                     ambient_c: tuple[float, ...] = EVAL_FLEET_AMBIENT_C,
                     ambient_kpa: tuple[float, ...] = EVAL_FLEET_AMBIENT_KPA,
                     starts: tuple[str, ...] = ("hot", "cold"),
                     run_s: float = 1800.0,
                     spread_base: int = EVAL_FLEET_SPREAD_BASE,
                     stops_s: tuple[float, ...] = ()) -> Population:
    """The fleet the models are evaluated on (benchmarks/fleet_study.py, ``sfdia demo --fleet``):
    ``engines`` engines of the production spread with spread seeds no training population uses,
    aging 0 / 0.5 / 1 in turn, each on a WHTC (``run_s`` of it) of its own seed at a point of the
    ambient grid, from a hot or a cold start, or a warm restart after each stop of ``stops_s``.
    ``spread_base``: the engines' spread seeds ``spread_base + e`` (below
    :data:`~sfdia.plant.population.SPREAD_BASE`, never a training population's); the
    benchmark's development fleet uses the default, the demo its own."""
    return Population(engines=engines, cycle="whtc", run_s=run_s, seed=seed,
                      spread_base=spread_base, ambient_c=ambient_c,
                      ambient_kpa=ambient_kpa, starts=starts, stops_s=tuple(stops_s))


@dataclass
class FleetCase:
    """One closed-loop run of the fleet evaluation."""

    run: PopulationRun
    mode: str  # "nominal" or the name of a fault set
    result: dict[str, Any]
    in_domain: float  # share of samples with every sensor inside the model's training range

    def row(self) -> dict[str, Any]:
        r = self.result
        out: dict[str, Any] = {
            **{k: v for k, v in asdict(self.run).items() if k != "duration_s"},
            "mode": self.mode, "hours": self.run.duration_s / 3600.0,
            "false_accommodations": len(r["false_accommodations"]),
            "false_events": merge_events(r["false_accommodations"]),
            "false_sensors": sorted({f["sensor"] for f in r["false_accommodations"]}),
            "in_domain": self.in_domain,
        }
        for f in r["faults"]:
            out[f"{f['sensor']}_accommodated_s"] = f["accommodated_s"]
            out[f"{f['sensor']}_isolated"] = f.get("isolated_correctly")
        return out


@dataclass
class FleetResult:
    population: Population
    settings: SchemeSettings
    cases: list[FleetCase] = field(default_factory=list)
    seconds: float = 0.0
    #: seconds of fault-free service before each run (0: every run is the engine's first trip)
    history_s: float = 0.0
    fault_sets: dict[str, list[Fault]] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        return [c.row() for c in self.cases]

    def summary(self) -> dict[str, Any]:
        """Totals: hours, false accommodations (nominal runs and fault runs), engines with any,
        and per fault set and sensor the median / max delay and the misses."""
        nominal = [c for c in self.cases if c.mode == "nominal"]
        out: dict[str, Any] = {
            "engines": self.population.engines, "runs": len(self.cases),
            "history_s": self.history_s,
            "hours": sum(c.run.duration_s for c in self.cases) / 3600.0,
            "nominal_hours": sum(c.run.duration_s for c in nominal) / 3600.0,
            "false_accommodations_nominal": sum(len(c.result["false_accommodations"])
                                                for c in nominal),
            "false_accommodations_fault_runs": sum(len(c.result["false_accommodations"])
                                                   for c in self.cases if c.mode != "nominal"),
            # hand-back flicker merged (metrics.merge_events): what a driver or a DTC log sees
            "false_events_nominal": sum(merge_events(c.result["false_accommodations"])
                                        for c in nominal),
            "false_events_fault_runs": sum(merge_events(c.result["false_accommodations"])
                                           for c in self.cases if c.mode != "nominal"),
            "engines_with_false_accommodations": len({c.run.engine for c in self.cases
                                                      if c.result["false_accommodations"]}),
            "in_domain_min": min((c.in_domain for c in self.cases), default=float("nan")),
            "delays": {},
        }
        for mode in self.fault_sets:
            per: dict[str, list[float | None]] = {}
            wrong: dict[str, int] = {}
            pre: dict[str, int] = {}
            for c in self.cases:
                if c.mode != mode:
                    continue
                for f in c.result["faults"]:
                    # a sensor already accommodated at the onset (a false accommodation that
                    # lasted) is no catch of this fault
                    if f.get("pre_accommodated"):
                        pre[f["sensor"]] = pre.get(f["sensor"], 0) + 1
                        per.setdefault(f["sensor"], []).append(None)
                        continue
                    per.setdefault(f["sensor"], []).append(f["accommodated_s"])
                    if f["accommodated_s"] is not None and not f.get("isolated_correctly", True):
                        wrong[f["sensor"]] = wrong.get(f["sensor"], 0) + 1
            out["delays"][mode] = {
                s: {"median_s": float(np.median(caught)) if caught else None,
                    "max_s": max(caught) if caught else None,
                    "missed": sum(d is None for d in ds), "cases": len(ds),
                    "pre_accommodated": pre.get(s, 0), "wrongly_isolated": wrong.get(s, 0)}
                for s, ds in per.items() for caught in [[d for d in ds if d is not None]]}
        return out

    def dump(self) -> dict[str, Any]:
        """Everything to rebuild this result with :meth:`load` (a cache: every run's whole
        result, not only its row)."""
        return {"population": self.population.to_dict(), "settings": self.settings.to_dict(),
                "history_s": self.history_s, "seconds": self.seconds,
                "fault_sets": {k: [f.to_dict() for f in v] for k, v in self.fault_sets.items()},
                "cases": [{"run": asdict(c.run), "mode": c.mode, "result": c.result,
                           "in_domain": c.in_domain} for c in self.cases]}

    @classmethod
    def load(cls, doc: Mapping[str, Any]) -> FleetResult:
        from sfdia.faults import fault_from_dict

        return cls(Population.from_dict(doc["population"]),
                   SchemeSettings.from_dict(doc["settings"]),
                   [FleetCase(PopulationRun(**c["run"]), c["mode"], c["result"],
                              float("nan") if c["in_domain"] is None else float(c["in_domain"]))
                    for c in doc["cases"]],
                   float(doc["seconds"]), float(doc["history_s"]),
                   {k: [fault_from_dict(f) for f in v] for k, v in doc["fault_sets"].items()})

    def document(self, model_path: str | None = None) -> dict[str, Any]:
        import platform

        return {
            "schema": SCHEMA, "sfdia": __version__, "python": platform.python_version(),
            "numpy": np.__version__, "model": model_path, "population": self.population.to_dict(),
            "settings": self.settings.to_dict(), "history_s": self.history_s,
            "fault_sets": {k: [f.to_dict() for f in v] for k, v in self.fault_sets.items()},
            "seconds": self.seconds, "summary": self.summary(), "runs": self.rows(),
        }


def in_domain(model: Model, S: np.ndarray) -> float:
    """Share of the samples of ``S`` (n, m) whose every sensor reads inside the range its
    training data covered (the model's input scaling ``lo`` … ``lo + span``)."""
    m = S.shape[1]
    lo, hi = model.lo[:m], model.lo[:m] + model.span[:m]
    with np.errstate(invalid="ignore"):
        out = (S < lo) | (S > hi)
    return float((~out.any(axis=1)).mean()) if len(S) else float("nan")


def evaluate_fleet(
    model: Model,
    settings: SchemeSettings,
    population: Population,
    fault_sets: Mapping[str, Sequence[Fault]] | None = None,
    *,
    rate_hz: float = 10.0,
    closed_loop: bool = True,
    fault_seed: int = 0,
    history_s: float = 0.0,
    progress: Callable[[int, int, str], None] | None = None,
) -> FleetResult:
    """Every run of ``population`` fault-free, and once per fault set (module docstring).

    ``history_s`` > 0: the engine *in service* — before each run the scheme has driven this
    engine fault-free for that long (the population's cycle with another seed, at the run's
    ambient), and starts the run as a new trip (:meth:`Scheme.restart`: what it learned of the
    engine kept); 0: its *first trip*, from a fresh scheme."""
    import copy

    from sfdia.scheme import Scheme

    t0 = time.perf_counter()
    sets = {k: list(v) for k, v in (fault_sets or {}).items()}
    res = FleetResult(population, settings, fault_sets=sets, history_s=float(history_s))
    runs = population.runs()
    modes: list[tuple[str, list[Fault]]] = [("nominal", []), *sets.items()]
    total = len(runs) * len(modes)
    for run in runs:
        plant = {"cycle": run.cycle, "seed": run.cycle_seed, "ambient_c": run.ambient_c,
                 "ambient_kpa": run.ambient_kpa, "variant": run.variant,
                 "cold_start": run.cold_start, "duration_s": run.duration_s,
                 **({"stop_s": run.stop_s} if run.stop_s is not None else {})}
        served: Scheme | None = None
        if history_s > 0:
            served = Scheme(model, settings, rate_hz=rate_hz)
            hist = {**plant, "seed": plant["seed"] + 500_000, "duration_s": history_s}
            run_plant(model, settings, hist, [], rate_hz=rate_hz, closed_loop=closed_loop,
                      scheme=served)
            served.restart()
        for mode, faults in modes:
            if progress is not None:
                progress(len(res.cases), total, f"{run.label()}, {mode}")
            trace, truth, _ = run_plant(model, settings, plant, faults, rate_hz=rate_hz,
                                        fault_seed=fault_seed, closed_loop=closed_loop,
                                        scheme=copy.deepcopy(served) if served else None)
            result = build_result(trace, faults, truth, ranges=model.ranges(),
                                  accommodation=settings.accommodation,
                                  scenario={"fleet": run.label(), "plant": plant,
                                            "closed_loop": closed_loop},
                                  seed=fault_seed)
            res.cases.append(FleetCase(run, mode, result, in_domain(model, trace.S)))
    if progress is not None:
        progress(total, total, "done")
    res.seconds = time.perf_counter() - t0
    return res
