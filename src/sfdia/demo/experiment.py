"""The seed's experiment on the built-in engine, end to end (``sfdia demo``).

1. Fault-free training (3.6 h) and validation (1.17 h) sets at 5 Hz from the plant's seeded duty
   cycles, hot engine (no soak events), constant ambient pressure (the seed's test cell) — cached by a hash of their
   settings and of the plant's code, so a second run skips them.
2. Two models, each trained with the EMRAN hyper-parameter search and tuned:
   *seed* — the seed's static inputs, its threshold rule (1.1 / 1.2 / 1.15 × max|fast|) and logics
   (FM1/FM2 latch at once, FM3 at the third pulse);
   *ours* — history inputs (low-pass copies of load-related signals), every network choosing
   its estimator family (the seed's EMRAN, ridge, quadratic ridge, quadratic ridge + EMRAN,
   quadratic + a batch-fitted RBF network) —
   the residual bank by its nominal detection peak, the approximation bank by RMS —, our
   calibration, the unified episode logic and the protected online adaptation.
   *peer* — the obvious simple competitor on the same data, inputs and calibration rule: a
   quadratic ridge regression (the ``poly2`` family) for every network, no online learning.
3. Sensitivity sweeps (open loop, on a hot WHTC of another seed that played no part in anything
   else): steps and stuck-at sensors over amplitude, sign and onset, ramps at the seed's slope and
   half of it, for every model; and for *ours* the issue's target grid, steps of 1.5–3 × T_slow at
   ten onsets (:mod:`sfdia.evaluation.sweep`).
4. The experiment matrix closed-loop on a hot WHTC at 10 Hz: fault-free baseline (EMS on the raw
   sensors), nominal runs with the scheme in the loop, a BP step alone without and with
   accommodation (seed Table 17 against Table 26), and — as in the seed's real-time test, one run
   per failure mode — FM1, FM2 and FM3 on BP, CT and FP at the seed's onsets and amplitudes, with
   accommodation, once per model.
5. The seed's cycle statistics (Tables 14–16, 37; :mod:`sfdia.evaluation.cyclestats`): repeat
   runs of the fault-free engine with other sensor-noise seeds, without sfdia (the EMS on the raw
   sensors) and with *ours* in the loop — COV and ASTM E178 outlier limits of cycle work, fuel
   and the emission proxies — and the 40 CFR 1065.514 regressions of every failed run.
6. Every sensor monitored (:mod:`sfdia.demo.allmon`): hdde9 with all nine sensors monitored
   (the generalised scheme), trained on the same data, steps of 50 % of each sensor's range on
   the hot WHTC (open-loop replays), beside the three-sensor scheme.
7. Opt-in (``sfdia demo --fleet``): a fleet of engines the models never saw. A *fleet* model
   trained on the nominal engine at many ambient temperatures and calibrated on a population of
   engines (production spread, aging, altitude; ``tune(..., adapted=True)`` for 100 h with
   regime thresholds, guarded tracking),
   and the *ours* test-cell model, closed loop on an evaluation fleet
   (:func:`sfdia.evaluation.fleet.evaluation_fleet`): fault-free, FM1 and FM2 per engine, on the
   engine's first trip and (fleet model) after some fault-free service.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sfdia import __version__
from sfdia.demo import seed_reference as SEED
from sfdia.demo.allmon import allmon_section
from sfdia.demo.common import OURS_TARGET_HOURS, Stage, _code_hash, _key
from sfdia.evaluation.cyclestats import (
    CycleValidation,
    OutlierTest,
    repeatability,
    validate_plant_run,
)
from sfdia.evaluation.fleet import FleetResult, evaluate_fleet, evaluation_fleet
from sfdia.evaluation.pipeline import engine_block, run_plant
from sfdia.evaluation.results import build_result
from sfdia.faults import Fault
from sfdia.io.formats import read_table, write_table
from sfdia.io.table import Table
from sfdia.plant.population import Population
from sfdia.scheme import Feature, Model, SchemeSettings, SchemeTrace
from sfdia.signals import load_config
from sfdia.training import SearchGrid, TrainResult, load_model, save_model, train, tune
from sfdia.training.robust import find_warmups, warmup_features


@dataclass(frozen=True)
class DemoConfig:
    quick: bool = False
    seed: int = 0
    train_s: float = 3.6 * 3600
    val_s: float = 1.17 * 3600
    data_rate_hz: float = 5.0
    run_rate_hz: float = 10.0
    test_cycle: str = "whtc"
    test_s: float | None = None  # None: the whole WHTC (1800 s)
    ambient_c: float = 25.0
    ambient_kpa: float = 101.3
    #: history inputs of the *ours* and *peer* models (each network's feature search keeps them
    #: or not): load history at three time scales, since coolant and oil temperatures integrate
    #: the heat input. 1–3 s low-passes of the speeds (rates of change for a linear estimator)
    #: lowered the FP and CT thresholds on the validation data by a third and a quarter but
    #: raised FP's nominal fast residual on hot WHTCs by a quarter (false accommodations on the
    #: demo's nominal run): they fit the training cycles' transients, not the WHTC's
    #: (docs/benchmarks.md, "History inputs that did not generalise")
    features: tuple[str, ...] = ("VTS@lp30s", "VTS@lp120s", "VTS@lp300s", "RPM@lp120s")
    #: the opt-in fleet stage (module docstring, 5.): it costs far more than the 5-minute budget
    fleet: bool = False

    @classmethod
    def make(cls, quick: bool, seed: int = 0, fleet: bool = False) -> DemoConfig:
        if quick:
            return cls(quick=True, seed=seed, test_s=800.0, fleet=fleet)
        return cls(seed=seed, fleet=fleet)

    def fleet_populations(self) -> dict[str, Population]:
        """The fleet stage's populations: ``training`` (engines of the production spread, new,
        half aged and aged, hot and cold, over the envelope: six ambient temperatures × four
        ambient pressures), ``validation`` (other engines of the fleet's distribution: spread,
        aging, altitude; the adapted calibration's data) and ``evaluation`` (engines of spread
        seeds no training population uses, a wider grid)."""
        # training: the fleet over the whole envelope (examples/population_train.toml); runs of
        # 30 min, so that a cold start's warm-up and a long climb are in the data whole; 8 h of
        # validation engines: the calibration's peaks from 2.4 h fell short of 100 h of service
        # (docs/fleet-training.md, "Which population to train on"); both on FLEET_CYCLES, so
        # that hot and cold starts meet every load; and warm restarts (FLEET_STOPS_S) beside
        # the hot and the cold start, the start a fleet meets most
        n_tr, tr_s = (4, 300.0) if self.quick else (32, 1800.0)
        n_va, va_s = (3, 300.0) if self.quick else (16, 1800.0)
        return {
            "training": Population(engines=n_tr, run_s=tr_s, seed=self.seed,
                                   ambient_kpa=(70.0, 80.0, 90.0, 101.3),
                                   ambient_c=(-10.0, 0.0, 10.0, 20.0, 30.0, 40.0),
                                   cycle=FLEET_CYCLES, stops_s=FLEET_STOPS_S),
            "validation": Population(engines=n_va, run_s=va_s, seed=self.seed + 1,
                                     cycle=FLEET_CYCLES, stops_s=FLEET_STOPS_S),
            # quick: 800 s still hold every FM1 and FM2 onset (the last at 600 s) and the ramp;
            # engines of their own (spread seeds from FLEET_SPREAD_BASE): none of the design
            # choices of the fleet model looked at them (benchmarks/fleet_study.py's fleet did)
            "evaluation": evaluation_fleet(3 if self.quick else 20,
                                           self.seed + FLEET_EVAL_SEED_OFFSET,
                                           run_s=800.0 if self.quick else 1800.0,
                                           spread_base=FLEET_SPREAD_BASE,
                                           stops_s=FLEET_STOPS_S),
        }

    @property
    def fleet_history_s(self) -> float:
        """Fault-free service before each run of the fleet model *in service*."""
        return 300.0 if self.quick else 1800.0

    def grid(self, variant: str | None = None) -> SearchGrid:
        """The E1/E2/λ grid of a model's EMRAN parts (the seed's search): the full 60 points,
        or for the *ours* model :data:`OURS_GRID`."""
        if self.quick:
            return SearchGrid(E1=(0.05, 0.1), E2=(0.2,), lam=(0.6,))
        if variant == "ours":
            return OURS_GRID
        return SearchGrid(E1=(0.02, 0.05, 0.1, 0.2, 0.3), E2=(0.1, 0.2, 0.4, 0.8),
                          lam=(0.3, 0.6, 1.0))


#: the estimator families the *ours* model's networks choose from, and how (training.fit): the
#: polynomial families (the seed's pure EMRAN is the *seed* model's; neither it nor plain ridge
#: won a network of the five-family search, and its pure EMRAN part was the costliest)
OURS_FAMILIES = ("poly2", "poly2+emran", "poly2+rbf")
#: the fleet model's history inputs and families: those its fleet study and evaluation were
#: measured with (docs/fleet-training.md). Beyond the load history, the oil circuit's: the oil
#: cooler ties the coolant to the oil, UA_oc (OT − CT) = heat into the oil − C_oil dOT/dt, so
#: OT's rate of change at two time scales (3/20/120-s low-passes) and the oil pressure's
#: low-passes (the oil's viscosity: its temperature without the OT sensor's lag) tell the
#: coolant's estimate where the thermostat's opening has taken the coolant; 10/60-s turbo speed
#: and the 300-s charge-air and inlet-air temperatures, the heat input the oil integrates. On
#: the demo's validation population and 48 starts of 10 min (no fleet or soak the model is
#: measured on) CT's largest early slow residual of an offline quadratic ridge fell from 5.9 to
#: 3.8 °C, its warm one from 2.6 to 2.0 (docs/fleet-training.md, thirteenth session)
FLEET_FEATURES = ("VTS@lp30s", "VTS@lp120s", "VTS@lp300s", "RPM@lp120s",
                  "OT@lp3s", "OT@lp20s", "OT@lp120s", "OP@lp10s", "OP@lp60s",
                  "VTS@lp10s", "VTS@lp60s", "BT@lp300s", "AT@lp300s")
FLEET_FAMILIES = ("emran", "ridge", "poly2", "poly2+emran", "poly2+rbf")
OURS_SELECT = "detection"
#: the *ours* model's E1/E2/λ grid: only its ``poly2+emran`` family has an EMRAN part to search
#: (``poly2+rbf`` fits its RBF part in batch over widths of its own). Eight points, chosen after
#: the full 60-point grid (:meth:`DemoConfig.grid`) had been run on the demo's data: they hold
#: that search's one EMRAN choice (CT's residual network: E1 0.2, E2 0.8, λ 0.3; 3 neurons), so
#: the model is the same to the last bit (every weight compared) at an eighth of the search's
#: EMRAN fits, for README command 1's time budget. ``sfdia train`` keeps the full grid.
OURS_GRID = SearchGrid(E1=(0.05, 0.2), E2=(0.2, 0.8), lam=(0.3, 1.0))
#: commissioning stretch of the aged-engine run (the WHTC's urban part, after the warm-up)
AGED_COMMISSION_S = 300.0
#: the evaluation fleet's seed, offset from the demo's, and its engines' spread seeds: neither
#: benchmarks/fleet_study.py's development fleet (seed 7, spread seeds from 100) nor a training
#: population's
FLEET_EVAL_SEED_OFFSET = 300
FLEET_SPREAD_BASE = 500
#: the fleet populations' cycle generators, one per run in a seeded order: the ``training``
#: generator opens every run with a warm-up's gentle load, so alone it never shows a warm engine
#: started straight into a climb, nor a cold one under load; the plain kinds do (the soak's
#: false accommodations of the tenth session: docs/fleet-training.md). The WHTC stays out: the
#: evaluation fleet and the probes run it
FLEET_CYCLES = ("training", "steady", "ramps", "urban", "highway")
#: warm restarts in every fleet population, beside the hot and the cold start: the hot engine
#: stood 30 min or 90 min (70 % and 34 % of its excess over ambient left, docs/plant.md,
#: "Starts"). A fleet restarts warm more often than it starts from either end; with fully hot
#: restarts only, the soak's stops of 10 min to 3 h had every engine start at 86 °C, and a
#: lukewarm start at −10 °C kept a healthy coolant replaced for 10 min (docs/fleet-training.md,
#: twelfth session)
FLEET_STOPS_S = (1800.0, 5400.0)
#: the fleet model's sensors: the seed's nine and the barometric pressure (docs/fleet-training.md)
FLEET_CONFIG = "hdde10"
#: the fleet model's prior "no correction", in seconds of samples: each engine is learned within
#: minutes of service rather than the test-cell model's hours
FLEET_TRACK_PRIOR_S = 600.0
#: the fleet model's latch release (SchemeSettings.unlatch_s): a latch the signals agree with
#: again for five minutes was a transient the estimate could not follow, not a failure; in the
#: tenth session's soak two such latches kept a healthy coolant sensor replaced for the rest of
#: an hour's trip (docs/fleet-training.md)
FLEET_UNLATCH_S = 300.0
#: the fleet model's calibration horizon: an engine's life is long (issue 12's soak, 100 h),
#: and a 10-h Gumbel floor let a warm coolant threshold false-alarm there (docs/fleet-training.md)
FLEET_TARGET_HOURS = 100.0
#: regime thresholds (``tune(..., regime=...)``): the warm engine (oil, 60-s low-pass, at or
#: above 75 °C: a little below the lowest level a warm engine's oil held in the validation
#: population, 81.6 °C at light load) gets its own T_slow; a warm-up keeps the whole data's
FLEET_REGIME = ("OT@lp60s", 75.0)
#: … once the oil has stayed there for 5 minutes since it got there or the engine started: a
#: warm restart's oil is hot at once while the coolant's thermostat is still finding its place,
#: the residuals of its first minutes are a warm-up's (docs/fleet-training.md, fourteenth session)
FLEET_REGIME_DWELL_S = 300.0
#: the sensors whose fast filter decides too (SchemeSettings.fast_decides, per sensor) in the
#: *ours*, *peer* and fleet models (the seed-style model keeps the seed's slow-filter decisions):
#: steps of 1.5–3 × T_slow accommodated in about half the time, FP's FM1 on the development fleet
#: within a second in service although guarded tracking widens its thresholds; the pressures
#: only — on the coolant, whose T_fast is hardly above its T_slow, the fast filter of the demo's
#: model opened one false episode in 2 h of the peers' recordings (docs/benchmarks.md, eighth
#: session)
FAST_DECIDING = ("BP", "FP")


def fast_deciding(names: tuple[str, ...] = FAST_DECIDING) -> dict[str, dict[str, bool]]:
    """The per-sensor settings that let the fast filter of ``names`` decide."""
    return {n: {"fast_decides": True} for n in names}
#: the fleet stage's studies: label → (model, in service?)
#: the issue's targets for a fleet model: accommodation within these seconds of onset (and no
#: false accommodation anywhere)
FLEET_TARGET_DELAY_S = {"FM1": {"BP": 1.0, "CT": 5.0, "FP": 1.0},
                        "FM2": {"BP": 30.0, "CT": 60.0, "FP": 30.0}}
FLEET_STUDIES = {"ours (test cell), first trip": ("ours", False),
                 "fleet, first trip": ("fleet", False),
                 "fleet, in service": ("fleet", True)}


@dataclass
class RunRecord:
    """One closed-loop run of the matrix."""

    name: str
    variant: str  # "seed" or "ours"
    mode: str  # FM1 FM2 FM3 (BP, CT and FP in one run), nominal, BP-step, BP-step-noacc
    sensor: str | None
    result: dict[str, Any]
    trace: SchemeTrace | None = None
    truth: np.ndarray | None = None
    table: Table | None = None
    faults: list[Fault] = field(default_factory=list)


@dataclass
class ElectricalRun:
    """One closed-loop run of the electrical layer's section (the EMS checks its ranges)."""

    name: str
    case: str  # "inside" (a failure inside the voltage limits) or "outside"
    sfdia: bool  # sfdia accommodating between the sensors and the EMS (False: the EMS reads raw)
    faults: list[Fault]
    result: dict[str, Any]


@dataclass
class DemoResult:
    config: DemoConfig
    stages: list[Stage]
    training: dict[str, TrainResult | None]
    tuning: dict[str, list[dict[str, Any]]]
    models: dict[str, Model]
    runs: list[RunRecord]
    baseline: Table
    seconds: float = 0.0
    #: sensitivity sweeps: variant → sweep name → its ``sfdia-sweep/1`` document
    sweeps: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the opt-in fleet stage (empty without ``--fleet``)
    fleet: list[FleetStudy] = field(default_factory=list)
    #: the fleet model (``--fleet``), and its adapted calibration's guards g per sensor
    fleet_model: Model | None = None
    fleet_guards: dict[str, float] = field(default_factory=dict)
    #: the seed's Tables 14–16: repeat runs of the fault-free engine, ``"baseline"`` (the EMS on
    #: the raw sensors) and ``"sfdia"`` (*ours* in the loop), one :func:`summarize` dict per run
    #: (with ``noise_seed`` and, for sfdia, ``accommodated_s``)
    repeats: dict[str, list[dict[str, float]]] = field(default_factory=dict)
    #: the seed's Table 37: run name → its 40 CFR 1065.514 cycle validation
    cycle_validation: dict[str, CycleValidation] = field(default_factory=dict)
    #: the electrical layer (docs/electrical.md): one :class:`ElectricalRun` per run of
    #: :data:`ELECTRICAL_RUNS`
    electrical: list[ElectricalRun] = field(default_factory=list)
    #: every sensor monitored: hdde9 with all nine monitored (sfdia.demo.allmon)
    allmon: Any = None

    def fleet_documents(self) -> dict[str, dict[str, Any]]:
        """Label → the study's ``sfdia-fleet/1`` document."""
        return {f.label: f.result.document(f.model_key) for f in self.fleet}


@dataclass
class FleetStudy:
    """One model on the evaluation fleet, first trip or in service."""

    label: str
    model: str  # "ours" or "fleet"
    model_key: str  # the cached model's folder name
    result: FleetResult
    cached: bool = False


#: the models of the demo, in the order of the report's columns
VARIANTS = ("seed", "ours", "peer")
#: WHTC seed of the sensitivity sweeps (offset from the demo's seed): a cycle used nowhere else
SWEEP_SEED_OFFSET = 200
#: repeat runs of the fault-free engine per set for the seed's Tables 14–16 (the seed ran three);
#: the first is the demo's own run, the others differ only in their sensor-noise seeds
REPEAT_RUNS = 3
#: the other repeats' noise seeds: the test cycle's seed + this + 1, + 2, …
REPEAT_NOISE_OFFSET = 900
#: the seed's repeat quantities (Tables 14–17) → the column of :func:`summarize`
REPEAT_QUANTITIES = {"work": "work_kwh", "hc": "hc_g_kwh", "nox": "nox_g_kwh", "co": "co_g_kwh",
                     "co2": "co2_g_kwh", "fuel": "bsfc_g_kwh"}
#: significance of the seed's E178 test; two-sided: an outlier either way would matter
REPEAT_ALPHA = 0.01
#: the electrical layer's runs (docs/electrical.md, seed §4.1): a failure inside the EMS's
#: voltage limits (the seed's BP step: about 3.5 V where the true boost reads 2.4 V, within
#: 0.1–4.55 V) and one outside them (CT's thermistor open: the pull-up's 5 V, above 4.92 V), each
#: with sfdia in the loop and without (the EMS on the raw readings); name, case, sfdia, faults
ELECTRICAL_RUNS = (
    ("BP step inside the voltage limits, with sfdia", "inside", True),
    ("BP step inside the voltage limits, EMS alone", "inside", False),
    ("CT open circuit (outside the limits), with sfdia", "outside", True),
    ("CT open circuit (outside the limits), EMS alone", "outside", False),
)
#: how long each electrical run lasts: both failures start and the open circuit ends within it
ELECTRICAL_RUN_S = 500.0
#: the runs given the 1065.514 cycle validation (seed Table 37): every failed one
CYCLE_VALIDATION_MODES = ("BP-step-noacc", "BP-step", "FM1", "FM2", "FM3")


def sweep_specs(quick: bool) -> dict[str, dict[str, Any]]:
    """The demo's sweeps (``[sweep]`` tables, docs/evaluation.md): name → (table, variants)."""
    onsets = 2 if quick else 4
    # onsets from 200 s to 1400 s of the WHTC (the quick demo's cycle is shorter: to its end
    # minus the 300 s window)
    last = {} if quick else {"last_onset_s": 1400.0}
    return {
        "steps and stuck-at, % of range": {
            "variants": VARIANTS,
            "sweep": {"modes": ["step", "stuck"], "amplitudes_pct_range": [5, 10, 25, 50],
                      "onsets": onsets, "first_onset_s": 200.0, **last,
                      "window_s": 300.0}},
        "ramps over 100 s (50 % of range: the seed's slope; 25 %: half of it)": {
            "variants": VARIANTS,
            "sweep": {"modes": ["ramp"], "amplitudes_pct_range": [25, 50], "ramp_s": 100.0,
                      "onsets": onsets, "first_onset_s": 200.0, **last,
                      "window_s": 300.0}},
        "steps of 1.5–3 × T_slow at ten onsets": {
            "variants": ("ours",),
            "sweep": {"modes": ["step"], "amplitudes_T_slow": [1.5, 2, 3],
                      "onsets": 3 if quick else 10, "first_onset_s": 150.0,
                      **({} if quick else {"last_onset_s": 1450.0}), "window_s": 300.0}},
    }


def seed_mode_faults(mode: str) -> list[Fault]:
    """The seed's real-time test of one failure mode: BP, CT and FP fail at their own onsets."""
    return [f for s in SEED.MONITORED for f in seed_faults(mode, s)]


def seed_faults(mode: str, sensor: str) -> list[Fault]:
    """The seed's failure of ``mode`` (FM1 step, FM2 ramp, FM3 intermittent) on ``sensor``."""
    H = SEED.TUNING[sensor]["H"]
    t0 = SEED.ONSET[mode][sensor]
    if mode == "FM1":
        return [Fault(sensor, "step", t0, amplitude=H)]
    if mode == "FM2":
        return [Fault(sensor, "ramp", t0, amplitude=H, ramp_s=SEED.RAMP_S)]
    return [Fault(sensor, "intermittent", t0, amplitude=H, pulse_s=SEED.PULSE_S, gap_s=SEED.GAP_S,
                  pulses=SEED.PULSES)]


def seed_settings(mode: str) -> SchemeSettings:
    """The seed's logic for a failure mode: FM1/FM2 latch at once, FM3 at the third episode."""
    return SchemeSettings.preset("seed-intermittent" if mode == "FM3" else "seed-latch")


class Demo:
    """Runs the experiment; ``progress(stage, done, total)`` is called along the way."""

    def __init__(self, cfg: DemoConfig, cache_dir: Path,
                 progress: Callable[[str, int, int], None] | None = None) -> None:
        self.cfg = cfg
        self.cache = Path(cache_dir)
        self.progress = progress or (lambda stage, done, total: None)
        self.stages: list[Stage] = []
        self.names = load_config("hdde9").names
        self.model_keys: dict[str, str] = {}  # variant → the cached model's folder name

    # --- data ------------------------------------------------------------------------------------
    def _plant_table(self, cycle: str, seed: int, duration_s: float | None, rate_hz: float) -> Table:
        from sfdia.plant import EngineSimulator, make_cycle

        doc = {"hot": True, "cycle": cycle, "seed": seed, "duration_s": duration_s, "rate_hz": rate_hz,
               "ambient_kpa": self.cfg.ambient_kpa, "sfdia": __version__, "plant": _code_hash()}
        path = self.cache / "data" / f"{cycle}-{_key(doc)}.parquet"
        t0 = time.perf_counter()
        key = _key(doc)
        if path.exists():
            tab = read_table(path)
            tab.meta["cache_key"] = key
            self.stages.append(Stage(f"data: {cycle}", time.perf_counter() - t0, True, str(path)))
            return tab
        # the seed's data came from a hot engine in a test cell: no soak (cold start) events
        cyc = dataclasses.replace(make_cycle(cycle, seed=seed, duration_s=duration_s), soak_s=())
        sim = EngineSimulator(cyc, rate_hz=rate_hz, seed=seed, ambient_kpa=self.cfg.ambient_kpa)
        tab = sim.run(progress=lambda d, n: self.progress(f"simulating {cycle}", d, n))
        write_table(tab, path)
        tab.meta["cache_key"] = key
        self.stages.append(Stage(f"data: {cycle}", time.perf_counter() - t0, False,
                                 f"{len(tab)} samples at {rate_hz:g} Hz"))
        return tab

    # --- models ----------------------------------------------------------------------------------
    def _model(self, variant: str, tr: Table, va: Table) -> tuple[Model, TrainResult | None,
                                                                  list[dict[str, Any]]]:
        cfg = self.cfg
        feats = [Feature.parse(f) for f in cfg.features] if variant != "seed" else []
        families = {"seed": ("emran",), "ours": OURS_FAMILIES, "peer": ("poly2",)}[variant]
        select = OURS_SELECT if variant == "ours" else "rms"
        grid = cfg.grid(variant)
        fast = fast_deciding() if variant != "seed" else {}
        doc = {"variant": variant, "features": [f.name for f in feats], "grid": asdict(grid),
               "fast_decides": sorted(fast),
               "train": tr.meta.get("cache_key", len(tr)), "val": va.meta.get("cache_key", len(va)),
               "sfdia": __version__, "plant": _code_hash(),
               # the code that trains and calibrates: a changed calibration makes the model anew
               "code": _code_hash("nets", "training", "scheme"), "train_s": cfg.train_s,
               "val_s": cfg.val_s, "seed": cfg.seed, "feature_search": bool(feats),
               "target_hours": OURS_TARGET_HOURS if variant != "seed" else None,
               "families": list(families), "select": select}
        path = self.cache / "models" / f"{variant}-{_key(doc)}"
        self.model_keys[variant] = path.name
        t0 = time.perf_counter()
        if (path / "manifest.json").exists():
            model = load_model(path)
            rows = model.thresholds.details.get("rows", []) if model.thresholds else []
            self.stages.append(Stage(f"model: {variant}", time.perf_counter() - t0, True, str(path)))
            return model, None, rows
        hdde9 = load_config("hdde9")
        settings = {"seed": SchemeSettings.preset("seed-latch"),
                    "ours": SchemeSettings.preset("unified", sensors=fast),
                    # a static peer: it does not learn online; the same decisions as ours
                    "peer": SchemeSettings.preset("unified", online_learning=False,
                                                  sensors=fast)}[variant]
        res = train(tr, va, hdde9, rate_hz=cfg.data_rate_hz, features=feats, grid=grid,
                    feature_search=bool(feats), families=families, select=select,
                    settings=settings,
                    progress=lambda d, n, lab: self.progress(f"training ({variant}): {lab}", d, n))
        if variant == "seed":
            tu = tune(res.model, va, method="seed", fast_factor=1.1,
                      slow_factor={"BP": 1.2, "CT": 1.15, "FP": 1.15})
        else:
            # our calibration with its extreme-value floor: the margin widens when the
            # validation data are short (quick mode) and costs nothing when they are long
            tu = tune(res.model, va, method="ours", target_hours=OURS_TARGET_HOURS)
        res.model.thresholds = tu.thresholds
        save_model(res.model, path)
        self.stages.append(Stage(f"model: {variant}", time.perf_counter() - t0, False,
                                 f"{res.seconds:.1f} s search"))
        return res.model, res, tu.rows

    # --- runs ------------------------------------------------------------------------------------
    def _plant(self) -> dict[str, Any]:
        p: dict[str, Any] = {"cycle": self.cfg.test_cycle, "seed": self.cfg.seed + 100,
                             "ambient_c": self.cfg.ambient_c, "ambient_kpa": self.cfg.ambient_kpa}
        if self.cfg.test_s is not None:
            p["duration_s"] = self.cfg.test_s
        return p

    def _run(self, name: str, variant: str, mode: str, sensor: str | None, model: Model,
             settings: SchemeSettings, faults: list[Fault], baseline: Table,
             engine_variant: str | None = None) -> RunRecord:
        plant = self._plant()
        if engine_variant is not None:
            plant["variant"] = engine_variant
        trace, truth, table = run_plant(
            model, settings, plant, faults, rate_hz=self.cfg.run_rate_hz,
            fault_seed=self.cfg.seed, closed_loop=True,
            progress=lambda d, n: self.progress(f"closed loop: {name}", d, n))
        # the engine block compares with the nominal engine's baseline: not for another engine
        engine = engine_block(table, baseline, trace, faults) if engine_variant is None else None
        result = build_result(
            trace, faults, truth, ranges=model.ranges(), accommodation=settings.accommodation,
            scenario={"demo": name, "plant": plant, "closed_loop": True},
            configuration={"variant": variant, "settings": settings.to_dict(),
                           "thresholds": model.thresholds.to_dict(model.monitored)},
            seed=self.cfg.seed, engine=engine)
        return RunRecord(name, variant, mode, sensor, result, trace, truth, table, faults)

    def run(self) -> DemoResult:
        t_start = time.perf_counter()
        cfg = self.cfg
        tr = self._plant_table("training", cfg.seed + 1, cfg.train_s, cfg.data_rate_hz)
        va = self._plant_table("validation", cfg.seed + 2, cfg.val_s, cfg.data_rate_hz)
        models, training, tuning = {}, {}, {}
        for variant in VARIANTS:
            models[variant], training[variant], tuning[variant] = self._model(variant, tr, va)
        from sfdia.plant import EngineSimulator

        t0 = time.perf_counter()
        baseline = EngineSimulator(**{**self._plant(), "rate_hz": cfg.run_rate_hz}).run()
        self.stages.append(Stage("baseline run", time.perf_counter() - t0))
        plan: list[tuple[str, str, str, str | None, SchemeSettings, list[Fault]]] = []
        plan_engine: dict[str, str] = {}  # run name -> engine variant (default: the nominal one)
        ours = models["ours"].settings
        plan.append(("seed nominal", "seed", "nominal", None, seed_settings("FM1"), []))
        plan.append(("ours nominal", "ours", "nominal", None, ours, []))
        bp = seed_faults("FM1", "BP")
        plan.append(("BP step without accommodation", "ours", "BP-step-noacc", "BP",
                     ours.with_(accommodation=False), bp))
        plan.append(("BP step with accommodation", "ours", "BP-step", "BP", ours, bp))
        for mode in ("FM1", "FM2", "FM3"):
            for variant in VARIANTS:
                st = seed_settings(mode) if variant == "seed" else models[variant].settings
                plan.append((f"{variant} {mode}", variant, mode, None, st, seed_mode_faults(mode)))
        # an engine the models never saw (aged: turbocharger, EGR cooler, pumps), fault-free,
        # deciding from the warm-up on and with a commissioning stretch (docs/scheme.md)
        for name, mode, st in (("ours, aged engine", "aged", ours),
                               (f"ours, aged engine, {AGED_COMMISSION_S:g} s commissioning",
                                "aged-commissioned", ours.with_(commission_s=AGED_COMMISSION_S))):
            plan.append((name, "ours", mode, None, st, []))
            plan_engine[name] = "aged"
        runs = []
        t0 = time.perf_counter()
        for k, (name, variant, mode, sensor, st, faults) in enumerate(plan):
            self.progress("experiment matrix", k, len(plan))
            runs.append(self._run(name, variant, mode, sensor, models[variant], st, faults,
                                  baseline, plan_engine.get(name)))
        self.progress("experiment matrix", len(plan), len(plan))
        self.stages.append(Stage("experiment matrix", time.perf_counter() - t0, False,
                                 f"{len(plan)} closed-loop runs"))
        allmon = allmon_section(self, tr, va, baseline, models["ours"], {
            "train": tr.meta.get("cache_key", len(tr)), "val": va.meta.get("cache_key", len(va)),
            "sfdia": __version__, "plant": _code_hash(), "code": _code_hash("scheme", "training"),
            "seed": cfg.seed})
        repeats = self._repeats(models["ours"], baseline, runs)
        validation = self._cycle_validation(baseline, runs)
        electrical = self._electrical(models["ours"], baseline)
        sweeps = self._sweeps(models)
        fleet: list[FleetStudy] = []
        fleet_model, guards = None, {}
        if cfg.fleet:
            fleet_model, guards = self._fleet_model()
            fleet = self._fleet_studies({**models, "fleet": fleet_model})
        return DemoResult(cfg, self.stages, training, tuning, models, runs, baseline,
                          time.perf_counter() - t_start, sweeps, fleet, fleet_model, guards,
                          repeats=repeats, cycle_validation=validation,
                          electrical=electrical, allmon=allmon)

    # --- the electrical layer (docs/electrical.md) ---------------------------------------------
    def _electrical(self, model: Model, baseline: Table) -> list[ElectricalRun]:
        """The runs of :data:`ELECTRICAL_RUNS`: the test cycle's first :data:`ELECTRICAL_RUN_S`,
        closed loop, the built-in EMS checking its inputs' voltages (``ems_range_check``)."""
        from sfdia.evaluation.pipeline import evaluate
        from sfdia.evaluation.scenario import scenario_from_dict

        t0 = time.perf_counter()
        plant = {**self._plant(), "ems_range_check": True, "duration_s": ELECTRICAL_RUN_S}
        faults = {"inside": seed_faults("FM1", "BP"),
                  "outside": [Fault("CT", "open", 300.0, end_s=400.0)]}
        out = []
        for name, case, with_sfdia in ELECTRICAL_RUNS:
            scn = scenario_from_dict(
                {"name": name, "data": {"plant": plant, "rate_hz": self.cfg.run_rate_hz,
                                        "closed_loop": True, "accommodation": with_sfdia},
                 "fault": [f.to_dict() for f in faults[case]]},
                f"demo: {name}", names=model.config.names, ranges=model.ranges())
            # a healthy run reads inside every limit: the demo's baseline is this plant's too
            run = evaluate(model, scn, baseline=baseline,
                           progress=lambda d, n, lab=name: self.progress(f"electrical: {lab}", d, n))
            out.append(ElectricalRun(name, case, with_sfdia, list(faults[case]), run.result))
        self.stages.append(Stage("electrical layer", time.perf_counter() - t0, False,
                                 f"{len(out)} closed-loop runs of {ELECTRICAL_RUN_S:g} s"))
        return out

    # --- the seed's cycle statistics (Tables 14–16, 37) ----------------------------------------
    def repeat_noise_seeds(self) -> list[int]:
        """Sensor-noise seeds of the repeat runs: the test cycle's own, then new ones."""
        s0 = int(self._plant()["seed"])
        return [s0] + [s0 + REPEAT_NOISE_OFFSET + k for k in range(1, REPEAT_RUNS)]

    def _repeats(self, model: Model, baseline: Table, runs: list[RunRecord]
                 ) -> dict[str, list[dict[str, float]]]:
        """Repeat runs of the fault-free engine (seed Tables 14–16): the demo's baseline and
        *ours nominal* are the first of each set; the others run the same cycle with other
        sensor-noise seeds, open loop (the EMS on the raw sensors) and with *ours* in the loop."""
        from sfdia.plant import EngineSimulator, make_cycle
        from sfdia.plant.simulator import summarize

        t0 = time.perf_counter()
        plant = self._plant()
        # the cycle drawn once with the test's seed: the repeats change the noise, not the cycle
        cyc = make_cycle(plant["cycle"], seed=plant["seed"], duration_s=plant.get("duration_s"))
        nominal = next(r for r in runs if r.variant == "ours" and r.mode == "nominal")
        seeds = self.repeat_noise_seeds()
        base = [{**summarize(baseline), "noise_seed": seeds[0]}]
        loop = [{**summarize(nominal.table), "noise_seed": seeds[0],
                 "accommodated_s": _accommodated_s(nominal.trace)}]
        for k, s in enumerate(seeds[1:], start=1):
            self.progress("repeat runs", k - 1, len(seeds) - 1)
            kw = {key: v for key, v in plant.items() if key not in ("cycle", "seed", "duration_s")}
            tab = EngineSimulator(cyc, rate_hz=self.cfg.run_rate_hz, seed=s, **kw).run()
            base.append({**summarize(tab), "noise_seed": s})
            trace, _truth, tab = run_plant(model, model.settings, {**kw, "cycle": cyc, "seed": s},
                                           [], rate_hz=self.cfg.run_rate_hz,
                                           fault_seed=self.cfg.seed, closed_loop=True)
            loop.append({**summarize(tab), "noise_seed": s,
                         "accommodated_s": _accommodated_s(trace)})
        self.progress("repeat runs", len(seeds) - 1, len(seeds) - 1)
        others = ", ".join(map(str, seeds[1:]))
        self.stages.append(Stage("repeat runs", time.perf_counter() - t0, False,
                                 f"{2 * (len(seeds) - 1)} runs (noise seeds {others})"))
        return {"baseline": base, "sfdia": loop}

    def _cycle_validation(self, baseline: Table, runs: list[RunRecord]
                          ) -> dict[str, CycleValidation]:
        """40 CFR 1065.514 (seed Table 37) of the baseline and of every failed run."""
        from sfdia.plant import make_cycle

        plant = self._plant()
        cyc = make_cycle(plant["cycle"], seed=plant["seed"], duration_s=plant.get("duration_s"))
        out = {"baseline (no sfdia, no failure)": validate_plant_run(baseline, cyc)}
        for r in runs:
            if r.mode in CYCLE_VALIDATION_MODES and r.table is not None:
                out[r.name] = validate_plant_run(r.table, cyc)
        return out

    # --- the fleet stage (--fleet) ---------------------------------------------------------------
    def _population_table(self, name: str, pop: Population) -> Table:
        from sfdia.plant.population import simulate_population

        doc = {"population": pop.to_dict(), "rate_hz": self.cfg.data_rate_hz,
               "sfdia": __version__, "plant": _code_hash()}
        key = _key(doc)
        path = self.cache / "data" / f"fleet-{name}-{key}.parquet"
        t0 = time.perf_counter()
        if path.exists():
            tab = read_table(path)
            cached, detail = True, str(path)
        else:
            tab = simulate_population(pop, self.cfg.data_rate_hz, progress=lambda d, n, lab:
                                      self.progress(f"simulating fleet {name}", d, n))
            write_table(tab, path)
            cached, detail = False, (f"{pop.n_runs} runs, {pop.hours:.2f} h at "
                                     f"{self.cfg.data_rate_hz:g} Hz")
        tab.meta["cache_key"] = key
        self.stages.append(Stage(f"data: fleet {name}", time.perf_counter() - t0, cached, detail))
        return tab

    def _fleet_model(self) -> tuple[Model, dict[str, float]]:
        """The *fleet* model: our training on the training population, the adapted calibration
        on the validation population, guarded tracking with a short prior."""
        cfg = self.cfg
        pops = cfg.fleet_populations()
        tr = self._population_table("training", pops["training"])
        va = self._population_table("validation", pops["validation"])
        config = load_config(FLEET_CONFIG)
        # the warm-up inputs of `sfdia train --warmup-inputs --own-history none`: low-pass
        # copies of the trusted sensors that warm up after a cold start (OT and BT here), so the
        # coolant's estimate knows how far the engine has warmed without reading CT's own past
        feats = [Feature.parse(f) for f in FLEET_FEATURES] + warmup_features(
            find_warmups(tr, config), config, trusted_only=True)
        grid = cfg.grid()
        doc = {"variant": "fleet", "features": [f.name for f in feats], "grid": asdict(grid),
               "train": tr.meta["cache_key"], "val": va.meta["cache_key"], "sfdia": __version__,
               "code": _code_hash("plant", "scheme", "nets", "training"), "seed": cfg.seed,
               "target_hours": FLEET_TARGET_HOURS, "regime": list(FLEET_REGIME),
               "regime_dwell_s": FLEET_REGIME_DWELL_S,
               "families": list(FLEET_FAMILIES),
               "select": OURS_SELECT, "select_adapted": True, "track_prior_s": FLEET_TRACK_PRIOR_S,
               "fast_decides": list(FAST_DECIDING), "config": FLEET_CONFIG,
               "cycles": list(FLEET_CYCLES), "unlatch_s": FLEET_UNLATCH_S,
               "stops_s": list(FLEET_STOPS_S)}
        path = self.cache / "models" / f"fleet-{_key(doc)}"
        self.model_keys["fleet"] = path.name
        t0 = time.perf_counter()
        if (path / "manifest.json").exists():
            model = load_model(path)
            self.stages.append(Stage("model: fleet", time.perf_counter() - t0, True, str(path)))
            return model, dict(model.training.get("fleet_guards", {}))
        res = train(tr, va, config, rate_hz=cfg.data_rate_hz, features=feats,
                    grid=grid, feature_search=True, families=FLEET_FAMILIES, select=OURS_SELECT,
                    adapted=True,
                    settings=SchemeSettings.preset("unified"),
                    progress=lambda d, n, lab: self.progress(f"training (fleet): {lab}", d, n))
        model = res.model
        # (the regime needs its variable among the model's inputs: the warm-up inputs above)
        regime = FLEET_REGIME if FLEET_REGIME[0] in model.feature_names else None
        tu = tune(model, va, method="ours", target_hours=FLEET_TARGET_HOURS, adapted=True,
                  regime=regime, regime_dwell_s=FLEET_REGIME_DWELL_S if regime else 0.0)
        model.thresholds = tu.thresholds
        model.settings = tu.guarded_settings(
            model.settings.with_(track_prior_s=FLEET_TRACK_PRIOR_S, unlatch_s=FLEET_UNLATCH_S,
                                 sensors=fast_deciding()))
        model.training["fleet_guards"] = dict(tu.guards)
        save_model(model, path)
        self.stages.append(Stage("model: fleet", time.perf_counter() - t0, False,
                                 f"{res.seconds:.1f} s search, adapted calibration"))
        return model, dict(tu.guards)

    def _fleet_studies(self, models: dict[str, Model]) -> list[FleetStudy]:
        """:data:`FLEET_STUDIES` on the evaluation fleet, each cached by its model, fleet,
        faults, history and the code."""
        from sfdia.io.atomic import write_text_atomic
        from sfdia.provenance import jsonable

        cfg = self.cfg
        pop = cfg.fleet_populations()["evaluation"]
        sets = {m: seed_mode_faults(m) for m in ("FM1", "FM2")}
        code = _code_hash("plant", "scheme", "nets", "evaluation", "faults")
        out = []
        t0 = time.perf_counter()
        for label, (variant, in_service) in FLEET_STUDIES.items():
            model = models[variant]
            hist = cfg.fleet_history_s if in_service else 0.0
            mkey = self.model_keys.get(variant, variant)
            key = _key({"model": mkey, "population": pop.to_dict(),
                        "faults": {k: [f.to_dict() for f in v] for k, v in sets.items()},
                        "history_s": hist, "settings": model.settings.to_dict(),
                        "rate_hz": cfg.run_rate_hz, "seed": cfg.seed, "sfdia": __version__,
                        "code": code})
            path = self.cache / "fleet" / f"{variant}-{key}.json"
            if path.exists():
                res = FleetResult.load(json.loads(path.read_text(encoding="utf-8")))
                out.append(FleetStudy(label, variant, mkey, res, True))
                continue
            res = evaluate_fleet(model, model.settings, pop, sets, rate_hz=cfg.run_rate_hz,
                                 fault_seed=cfg.seed, history_s=hist,
                                 progress=lambda d, n, lab, x=label:
                                 self.progress(f"fleet ({x})", d, n))
            write_text_atomic(path, json.dumps(jsonable(res.dump()), allow_nan=False))
            out.append(FleetStudy(label, variant, mkey, res))
        cached = sum(f.cached for f in out)
        self.stages.append(Stage("fleet evaluation", time.perf_counter() - t0, cached == len(out),
                                 f"{len(out)} studies of {pop.engines} engines × "
                                 f"{1 + len(sets)} runs ({cached} cached)"))
        return out

    def _sweeps(self, models: dict[str, Model]) -> dict[str, dict[str, Any]]:
        """The sensitivity sweeps of :func:`sweep_specs` (open loop, one WHTC read once): variant
        → name → its ``sfdia-sweep/1`` document, cached by the model, the sweep and the code."""
        from sfdia.evaluation.scenario import scenario_from_dict
        from sfdia.evaluation.sweep import read_sweep, run_sweep, write_sweep

        t0 = time.perf_counter()
        plant = {**self._plant(), "seed": self.cfg.seed + SWEEP_SEED_OFFSET}
        out: dict[str, dict[str, Any]] = {v: {} for v in VARIANTS}
        n = cached = 0
        code = _code_hash("plant", "scheme", "nets", "evaluation", "faults")
        for name, doc in sweep_specs(self.cfg.quick).items():
            for variant in doc["variants"]:
                model = models[variant]
                key = _key({"model": self.model_keys.get(variant, variant), "name": name,
                            "sweep": doc["sweep"], "plant": plant, "sfdia": __version__,
                            "code": code, "rate_hz": self.cfg.run_rate_hz})
                path = self.cache / "sweeps" / f"{variant}-{key}.json"
                if path.exists():
                    sweep = read_sweep(path)
                    cached += 1
                else:
                    scn = scenario_from_dict(
                        {"name": name, "data": {"plant": plant, "rate_hz": self.cfg.run_rate_hz,
                                                "closed_loop": False},
                         "sweep": doc["sweep"]}, f"demo sweep {name!r}", names=model.config.names,
                        ranges=model.ranges())
                    res = run_sweep(model, scn, progress=lambda d, tot, lab, v=variant:
                                    self.progress(f"sweep ({v}): {lab}", d, tot))
                    sweep = res.document()
                    write_sweep(path, sweep)
                out[variant][name] = sweep
                n += len(sweep["cases"]) + (sweep.get("nominal_case") is not None)
        self.stages.append(Stage("sensitivity sweeps", time.perf_counter() - t0, cached > 0,
                                 f"{n} open-loop cases on WHTC seed {plant['seed']}"))
        return out


def _accommodated_s(trace: SchemeTrace | None) -> float:
    """Seconds during which any monitored sensor was accommodated."""
    if trace is None or len(trace.t) < 2:
        return 0.0
    return float(np.sum(trace.AE.any(axis=1)) * float(np.median(np.diff(trace.t))))


def repeat_statistics(res: DemoResult) -> dict[str, dict[str, OutlierTest]]:
    """Set (``baseline``, ``sfdia``) → quantity → ASTM E178 at :data:`REPEAT_ALPHA`, two-sided
    (seed Tables 14–16), over the demo's repeat runs."""
    return {name: repeatability({q: [r[col] for r in runs] for q, col in REPEAT_QUANTITIES.items()},
                                REPEAT_ALPHA, "two")
            for name, runs in res.repeats.items() if len(runs) >= 3}


def fleet_targets(summary: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(met, not met) against :data:`FLEET_TARGET_DELAY_S` and zero false accommodations, from
    a :meth:`FleetResult.summary`: every delay target must hold on every engine (the maximum,
    no miss)."""
    met, unmet = [], []
    for key, what in (("false_accommodations_nominal", "on the fault-free runs"),
                      ("false_accommodations_fault_runs", "on the fault runs")):
        n = summary[key]
        (met if n == 0 else unmet).append(f"{n} false accommodation(s) {what} (target 0)")
    for mode, per in FLEET_TARGET_DELAY_S.items():
        for sensor, limit in per.items():
            d = summary["delays"].get(mode, {}).get(sensor)
            if d is None:
                continue
            if d["missed"]:
                unmet.append(f"{mode} {sensor}: {d['missed']} of {d['cases']} never accommodated "
                             f"(target ≤ {limit:g} s)")
            elif d["max_s"] is not None and d["max_s"] > limit:
                unmet.append(f"{mode} {sensor}: up to {d['max_s']:.2f} s (median "
                             f"{d['median_s']:.2f} s; target ≤ {limit:g} s)")
            else:
                met.append(f"{mode} {sensor}: at most {d['max_s']:.2f} s (target ≤ {limit:g} s)")
    return met, unmet


def summary_rows(res: DemoResult) -> list[dict[str, Any]]:
    """One row per fault run: delays and RMS % for seed and ours side by side with the seed's."""
    rows = []
    by = {(r.variant, r.mode): r for r in res.runs}
    for mode in ("FM1", "FM2", "FM3"):
        for sensor in SEED.MONITORED:
            row: dict[str, Any] = {"mode": mode, "sensor": sensor,
                                   "seed_paper_s": SEED.ACCOMMODATION_REALTIME[mode][sensor],
                                   "seed_paper_offline_s": SEED.ACCOMMODATION_OFFLINE[mode][sensor],
                                   "seed_paper_rms": SEED.RMS_ACCOMMODATED[mode][sensor]}
            for variant in VARIANTS:
                r = by.get((variant, mode))
                if r is None:
                    continue
                f = next(x for x in r.result["faults"] if x["sensor"] == sensor)
                delays = ([p.get("accommodated_s") for p in f.get("pulse_metrics", [])]
                          if mode == "FM3" else [f["accommodated_s"]])
                row[f"{variant}_s"] = delays
                row[f"{variant}_rms"] = f["rms_pct_accommodated"]
                row[f"{variant}_learning_stop_s"] = f["learning_stopped_s"]
                row[f"{variant}_latched_s"] = f["latched_s"]
                row[f"{variant}_release"] = [e.get("release_delay_s") for e in f["episodes"]]
            rows.append(row)
    return rows


@dataclass(frozen=True)
class Check:
    """One check of a demo run: what must hold, whether it did, the figure behind it, and the
    problem text when it did not (:func:`failed_checks`)."""

    name: str
    passed: bool
    figure: str
    problem: str = ""


def _n(k: int, what: str) -> str:
    return f"{k} {what}{'' if k == 1 else 's'}"


class _Checks(list):
    """The checks of :func:`demo_checks` so far, in the report's order."""

    def add(self, name: str, ok: bool, figure: str, problem: str) -> None:
        """One check: its name, passed or not, the figure it shows, what is wrong if not."""
        self.append(Check(name, bool(ok), figure, "" if ok else problem))


def demo_checks(res: DemoResult) -> list[Check]:
    """Every check a run of the demo makes, in the report's order, passed or not."""
    out = _Checks()
    _allmon_checks(res, out)
    _run_checks(res, out)
    _sweep_checks(res, out)
    _cycle_and_repeat_checks(res, out)
    _electrical_checks(res, out)
    _accommodation_benefit_check(res, out)
    return list(out)


def _allmon_checks(res: DemoResult, out: _Checks) -> None:
    """Every sensor monitored: a quiet nominal run, and nothing accommodated on a double
    failure (not isolable)."""
    a = res.allmon
    if a is None:
        return
    nf = len(a.nominal["false"])
    out.add("all nine monitored: no false accommodation on the nominal run", nf == 0,
            _n(nf, "false accommodation"),
            f"all nine monitored: {nf} false accommodation(s) on the nominal run")
    wrong = a.double["accommodated"]
    out.add("all nine monitored: two failures at once are not isolable and nothing is "
            "accommodated", not wrong, "nothing accommodated" if not wrong else
            ", ".join(wrong), "all nine monitored: two simultaneous failures accommodated "
            + ", ".join(wrong))


def _run_checks(res: DemoResult, out: _Checks) -> None:
    """The runs: fault-free ones quiet, each failure of FM1–FM3 and the BP step accommodated and
    nothing else, and commissioning no worse than deciding at once on the aged engine."""
    for r in res.runs:
        fa = r.result["false_accommodations"]
        if r.mode == "nominal":
            out.add(f"{r.name}: no false accommodation on a fault-free run", not fa,
                    _n(len(fa), "false accommodation"),
                    f"{r.name}: {len(fa)} false accommodation(s) on a fault-free run")
        if r.mode in ("FM1", "FM2", "FM3", "BP-step") and r.variant != "peer":
            for f in r.result["faults"]:
                acc = f["accommodated_s"]
                out.add(f"{r.name}: the {f['sensor']} failure is accommodated", acc is not None,
                        "never" if acc is None else f"after {acc:.2f} s",
                        f"{r.name}: the {f['sensor']} failure was never accommodated")
            out.add(f"{r.name}: no false accommodation", not fa,
                    _n(len(fa), "false accommodation"),
                    f"{r.name}: {len(fa)} false accommodation(s)")
    aged = {r.mode: r for r in res.runs if r.mode in ("aged", "aged-commissioned")}
    if len(aged) == 2:
        n0 = len(aged["aged"].result["false_accommodations"])
        n1 = len(aged["aged-commissioned"].result["false_accommodations"])
        out.add("aged engine: commissioning gives no more false accommodations than deciding at "
                "once", n1 <= n0, f"{n1} with commissioning, {n0} without",
                f"commissioning on the aged engine gave more false accommodations "
                f"({n1}) than deciding from the start ({n0})")


def _sweep_checks(res: DemoResult, out: _Checks) -> None:
    """The sweeps: a quiet nominal run each, and (ours) every detected fault isolated."""
    for variant, by_name in res.sweeps.items():
        for name, sw in by_name.items():
            nom = sw.get("nominal_case")
            if nom is not None:
                k = len(nom["false_accommodations"])
                out.add(f"sweep {name!r} ({variant}): no false accommodation on its nominal run",
                        not k, _n(k, "false accommodation"),
                        f"sweep {name!r} ({variant}): {k} false accommodation(s) on its "
                        "nominal run")
            if variant == "ours":
                det = [f for r in sw["cases"] for f in r["faults"]
                       if f.get("accommodated_s") is not None]
                wrong = [f for f in det if not f.get("isolated_correctly")]
                out.add(f"sweep {name!r} (ours): every detected fault isolated to its sensor "
                        "alone", not wrong, f"{len(wrong)} of {len(det)} detected cases with "
                        "another sensor accommodated too",
                        f"sweep {name!r} (ours): {len(wrong)} case(s) where another "
                        "sensor was accommodated too")


def _cycle_and_repeat_checks(res: DemoResult, out: _Checks) -> None:
    """Our accommodated runs still valid test cycles, and the fault-free runs with sfdia in the
    loop inside the E178 limits of the runs without it."""
    for name, v in res.cycle_validation.items():
        run = next((r for r in res.runs if r.name == name), None)
        # our accommodated runs must still be valid test cycles (seed Table 37's criterion)
        if run is not None and run.variant == "ours" and run.mode != "BP-step-noacc":
            out.add(f"{name}: a valid test cycle (40 CFR 1065.514)", v.passed,
                    "all limits met" if v.passed else "outside: " + ", ".join(v.failures),
                    f"{name}: outside the 40 CFR 1065.514 limits ({', '.join(v.failures)})")
    stats = repeat_statistics(res)
    if "baseline" in stats:
        for r in res.repeats.get("sfdia", []):
            bad = [q for q, col in REPEAT_QUANTITIES.items()
                   if not stats["baseline"][q].within(r[col])]
            out.add(f"fault-free run with sfdia in the loop (noise seed {r['noise_seed']}): "
                    "inside the E178 limits of the runs without sfdia", not bad,
                    "every quantity inside" if not bad else "outside: " + ", ".join(bad),
                    f"fault-free run with sfdia in the loop (noise seed "
                    f"{r['noise_seed']}): {', '.join(bad)} outside the baseline "
                    "runs' E178 limits")


def _ems_events(r: ElectricalRun, sensor: str) -> list[dict[str, Any]]:
    """The EMS's own range-check events of ``sensor`` in an electrical run."""
    return ((r.result.get("electrical") or {}).get("ems") or {}).get(sensor, {}).get(
        "events", [])


def _own_events(r: ElectricalRun, sensor: str) -> list[dict[str, Any]]:
    """sfdia's voltage-check events of ``sensor`` in an electrical run."""
    return (r.result.get("electrical") or {}).get("sfdia", {}).get(sensor, [])


def _electrical_checks(res: DemoResult, out: _Checks) -> None:
    """The four electrical runs (a BP step inside the voltage limits, an open CT outside them;
    with and without sfdia): who sees what."""
    el = {(r.case, r.sfdia): r for r in res.electrical}
    if len(el) != 4:
        return
    e = _ems_events(el["inside", False], "BP")
    out.add("electrical: the BP step inside the voltage limits is invisible to the EMS's range "
            "check", not e, _n(len(e), "EMS range event"),
            f"the EMS's range check flagged the BP step inside the limits ({len(e)} event(s))")
    acc_s = el["inside", True].result["faults"][0]["accommodated_s"]
    out.add("electrical: sfdia accommodates the BP step inside the voltage limits",
            acc_s is not None, "never" if acc_s is None else f"after {acc_s:.2f} s",
            "sfdia never accommodated the BP step inside the voltage limits")
    mine = _own_events(el["outside", True], "CT")
    at_once = bool(mine) and mine[0]["fmi"] == 3 and mine[0]["start_s"] == 300.0
    out.add("electrical: sfdia's voltage check flags the open CT at its first sample (FMI 3)",
            at_once, f"FMI {mine[0]['fmi']} from {mine[0]['start_s']:g} s" if mine else "no event",
            "sfdia's voltage check did not flag the open CT with FMI 3 at its first sample")
    alone = _ems_events(el["outside", False], "CT")
    fed = _ems_events(el["outside", True], "CT")
    out.add("electrical: the open CT is caught by the EMS alone too, and with sfdia the EMS is "
            "fed the estimate (its check sees nothing)",
            bool(alone) and alone[0]["fmi"] == 3 and not fed,
            f"EMS alone: {_n(len(alone), 'event')}; with sfdia: {_n(len(fed), 'event')}",
            "the EMS alone did not flag the open CT, or flagged it with sfdia in the loop")


def _accommodation_benefit_check(res: DemoResult, out: _Checks) -> None:
    """The BP step: the engine deviates more from the baseline without accommodation."""
    noacc = [r for r in res.runs if r.mode == "BP-step-noacc"]
    acc = [r for r in res.runs if r.mode == "BP-step"]
    if not (noacc and acc):
        return
    a = acc[0].result["engine"]
    b = noacc[0].result["engine"]
    worse = any((b.get(k) or 0) > (a.get(k) or math.inf) for k in ("power_rms_pct", "nox_rms_pct"))
    fig = ", ".join(f"{lab} RMS {_fmt(b.get(k))} % without vs. {_fmt(a.get(k))} % with"
                    for k, lab in (("power_rms_pct", "power"), ("nox_rms_pct", "NOx")))
    out.add("BP step: the engine deviates more from the baseline without accommodation than "
            "with it", worse, fig,
            "the run without accommodation did not deviate more from the baseline "
            "than the accommodated one")


def _fmt(v: Any) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.2f}"


def failed_checks(res: DemoResult) -> list[str]:
    """What a run of the demo must show; an empty list means every check passed."""
    return [c.problem for c in demo_checks(res) if not c.passed]
