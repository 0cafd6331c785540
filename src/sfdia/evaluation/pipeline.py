"""Running a scenario: data (recorded log or the built-in plant) → failure injection → scheme →
metrics → result file (``docs/evaluation.md``).

Recorded data are taken as fault-free truth; faults are injected on a copy, the scheme replays it
in one compiled batch pass. Plant scenarios run the engine either *open loop* (the plant is
simulated fault-free, then evaluated like a recording) or *closed loop*: sample by sample, the
sensors pass through the failure injection into the scheme, and the EMS reads the scheme's
validated vector — the seed's real-time experiment. Closed-loop results gain the ``engine`` block,
comparing power and emission proxies with the fault-free baseline run of the same cycle, engine
and seed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError
from sfdia.evaluation.metrics import rms_pct
from sfdia.evaluation.results import build_result
from sfdia.evaluation.scenario import Scenario
from sfdia.faults import Fault, FaultInjector, inject
from sfdia.io.table import Table
from sfdia.scheme import Model, Scheme, SchemeSettings, SchemeTrace
from sfdia.scheme.generalised import make_scheme

#: fewest samples a run needs (one sample has no rate, no time base for the metrics)
MIN_SAMPLES = 2
#: plant table columns compared with the baseline in the engine block
ENGINE_SIGNALS = {"power": "power_kw", "nox": "nox_gps", "co": "co_gps", "hc": "hc_gps",
                  "co2": "co2_gps", "fuel": "fuel_gps", "torque": "torque_nm"}


@dataclass
class EvaluationRun:
    """Everything one scenario run produced."""

    scenario: Scenario
    settings: SchemeSettings
    trace: SchemeTrace
    truth: np.ndarray
    result: dict[str, Any]
    table: Table | None = None
    baseline: Table | None = None


def scheme_settings(model: Model, scenario: Scenario, override: SchemeSettings | None = None
                    ) -> SchemeSettings:
    """The model's settings, the scenario's ``[scheme]`` overrides, its accommodation switch."""
    st = override or model.settings
    if scenario.scheme:
        sd = dict(scenario.scheme)
        preset = sd.pop("preset", None)
        base = SchemeSettings.preset(preset) if preset else st
        st = SchemeSettings.from_dict({**base.to_dict(), **sd})
    return st.with_(accommodation=scenario.accommodation)


def channel_index(sim: Any, names: Sequence[str]) -> np.ndarray:
    """Where each of a model's sensors ``names`` is in the built-in engine's channel vector
    (``EngineSimulator.channel_names``: its nine sensors, then the auxiliary channels)."""
    chans = list(sim.channel_names)
    missing = [n for n in names if n not in chans]
    if missing:
        raise ConfigError(f"the built-in engine provides channels {', '.join(chans)}; the model "
                          f"needs {', '.join(missing)} too")
    return np.array([chans.index(n) for n in names], dtype=np.int64)


def _plant_kwargs(plant: dict[str, Any], rate_hz: float,
                  electrical: dict[str, Any] | None = None) -> dict[str, Any]:
    kw = {k: plant[k] for k in ("ambient_c", "ambient_kpa", "variant", "seed", "duration_s",
                                "cold_start") if k in plant}
    if plant.get("stop_s") is not None:
        kw["stop_s"] = plant["stop_s"]
    if plant.get("ems_range_check"):
        # the EMS checks its channels with the model's transfer functions, else the built-in ones
        from sfdia.electrical import SEED_ELECTRICAL

        kw["ems_range_check"] = {**SEED_ELECTRICAL, **(electrical or {})}
    kw["cycle"] = plant.get("cycle", "whtc")
    kw["rate_hz"] = rate_hz
    return kw


def run_plant(model: Model, settings: SchemeSettings, plant: dict[str, Any], faults: Sequence[Fault],
              *, rate_hz: float, fault_seed: int = 0, closed_loop: bool = True,
              progress: Callable[[int, int], None] | None = None, until_s: float | None = None,
              scheme: Scheme | None = None) -> tuple[SchemeTrace, np.ndarray, Table]:
    """Run the built-in engine with the scheme; returns (trace, true sensor values, plant table).

    ``until_s``: stop after the last sample at or before this time (None: the whole cycle).
    ``scheme``: run this scheme (its state carried on, e.g. :meth:`Scheme.restart` after an
    earlier trip of the same engine) instead of a fresh one of ``model`` and ``settings``.
    """
    from sfdia.plant import EngineSimulator

    names = model.config.names
    sim = EngineSimulator(**_plant_kwargs(plant, rate_hz, model.config.electrical))
    idx = channel_index(sim, names)
    # what the EMS reads: the validated value of each of its sensors the model has, the raw
    # reading of the others
    ems = [(j, sim.sensor_names.index(n)) for j, n in enumerate(names) if n in sim.sensor_names]
    direct = len(ems) == len(names) == len(sim.sensor_names) and all(
        j == p for j, p in ems)
    fresh = scheme is None
    if scheme is None:
        scheme = make_scheme(model, settings, rate_hz=rate_hz)
    if not closed_loop:
        tab = head(sim.run(progress=progress), until_s)
        truth = tab.array([f"{n}_true" for n in names])
        clean = tab.array(names)
        S = inject(tab.t, clean, names, faults, ranges=model.ranges(), seed=fault_seed,
                   electrical=model.config.electrical)
        return scheme.run(S, tab.t, reset=fresh), truth, tab
    inj = (FaultInjector(list(faults), names, ranges=model.ranges(), seed=fault_seed,
                         electrical=model.config.electrical) if faults else None)
    n, m, k_mon = sim.n_samples, len(names), len(model.monitored)
    if until_s is not None:
        n = min(n, max(1, math.floor(until_s * rate_hz + 1e-9) + 1))
    S = np.empty((n, m))
    t = np.empty(n)
    V = np.empty((n, m))
    A, G, R, RF, RS = (np.empty((n, k_mon)) for _ in range(5))
    LE, AE, LAT, HB = (np.zeros((n, k_mon), dtype=np.bool_) for _ in range(4))
    LEARN = np.zeros(n, dtype=np.bool_)
    TSE = np.empty((n, k_mon))  # the episode threshold in force, as the step used it
    step = max(1, n // 200)
    while sim.sample_index < n:
        k = sim.sample_index
        t[k] = sim.time_s
        if direct:  # the model reads exactly the engine's nine sensors, in its order
            y = sim.measure()
        else:
            full = sim.measure_channels()
            y = full[idx]
        S[k] = inj.apply(t[k], y) if inj is not None else y
        LEARN[k] = scheme.step_into(S[k], t[k], (V[k], A[k], G[k], R[k], RF[k], RS[k], LE[k],
                                                 AE[k], LAT[k], HB[k]), TSE[k])
        if direct:
            sim.advance(V[k])
        else:
            view = full[: len(sim.sensor_names)].copy()
            for j, p in ems:
                view[p] = V[k, j]
            sim.advance(view)
        if progress is not None and (k % step == 0 or k + 1 == n):
            progress(k + 1, n)
    trace = scheme.trace_of(t, S, V, A, G, R, RF, RS, LE, AE, LAT, LEARN, HB, TSE)
    table = sim.table()
    return trace, table.array([f"{n}_true" for n in names]), table


def engine_block(run: Table, base: Table, trace: SchemeTrace, faults: Sequence[Fault]
                 ) -> dict[str, Any]:
    """Seed Tables 17/24/26: RMS % of power and proxies vs. the baseline over the accommodation
    phase (samples where a faulted sensor is accommodated; the whole fault windows when nothing
    was accommodated), cycle work and brake-specific proxies with % difference."""
    from sfdia.plant.simulator import summarize

    t = trace.t
    n = min(len(run), len(base))
    faulted = [trace.monitored.index(f.sensor) for f in faults if f.sensor in trace.monitored]
    acc = np.zeros(n, dtype=bool)
    for i in faulted:
        acc |= trace.AE[:n, i]
    phase = "accommodated samples"
    if not acc.any():
        phase = "fault windows (nothing accommodated)"
        for f in faults:
            a, b = f.window(float(t[-1]))
            acc |= (t[:n] >= a) & (t[:n] <= b)
    out: dict[str, Any] = {"phase": phase, "phase_s": float(acc.sum() / trace_rate(trace))}
    for key, col in ENGINE_SIGNALS.items():
        x = run.array([col])[:n, 0]
        y = base.array([col])[:n, 0]
        # seed eq. 26 over the phase, normalised by the baseline's range over the whole run
        out[f"{key}_rms_pct"] = rms_pct(y[acc], x[acc], float(np.nanmax(y) - np.nanmin(y)))
    sr, sb = summarize(run), summarize(base)
    for key in ("work_kwh", "bsfc_g_kwh", "nox_g_kwh", "co_g_kwh", "hc_g_kwh", "co2_g_kwh",
                "torque_rms_err_pct"):
        out[key] = sr[key]
        out[f"baseline_{key}"] = sb[key]
        out[f"{key}_diff_pct"] = (100.0 * (sr[key] - sb[key]) / sb[key]) if sb[key] else None
    return out


def cycle_validation_block(plant: dict[str, Any], table: Table) -> dict[str, Any]:
    """40 CFR 1065.514 of a closed-loop run against its reference cycle (the seed's Table 37,
    ``docs/cycle-statistics.md``); a cycle it cannot validate gives ``{"error": why}``."""
    from sfdia.errors import SfdiaError
    from sfdia.evaluation.cyclestats import validate_plant_run
    from sfdia.plant import make_cycle
    from sfdia.plant.cycles import Cycle

    kw = _plant_kwargs(dict(plant), 1.0)
    try:
        cyc, dur = kw["cycle"], kw.get("duration_s")
        if isinstance(cyc, Cycle):  # the run's own cycle, as EngineSimulator takes it
            cyc = cyc.truncated(dur) if dur is not None else cyc
        else:
            cyc = make_cycle(str(cyc), seed=int(kw.get("seed", 0)), duration_s=dur)
        return validate_plant_run(table, cyc).to_dict()
    except SfdiaError as e:
        return {"standard": "40 CFR 1065.514", "error": str(e)}


def invalid_notes(X: np.ndarray, model: Model) -> list[str]:
    """Notes on the recorded (fault-free) data the scheme will take as invalid before any fault
    is injected: missing values and values outside the sensor's range, per sensor. Their
    accommodations count as false ones; these notes say why."""
    n = len(X)
    miss, out = [], []
    for j, s in enumerate(model.config.sensors):
        x = X[:, j]
        k_miss = int(np.sum(~np.isfinite(x)))
        with np.errstate(invalid="ignore"):
            k_out = int(np.sum(np.isfinite(x) & ((x < s.lo) | (x > s.hi))))
        if k_miss:
            miss.append(f"{s.name} {k_miss}")
        if k_out:
            out.append(f"{s.name} {k_out}")
    notes = []
    if miss:
        notes.append(f"missing in the recorded data (invalid to the scheme), samples of {n}: "
                     + ", ".join(miss))
    if out:
        notes.append(f"outside the sensor's range in the recorded data (invalid to the scheme), "
                     f"samples of {n}: " + ", ".join(out))
    return notes


def trace_rate(trace: SchemeTrace) -> float:
    return float(1.0 / np.median(np.diff(trace.t))) if len(trace.t) > 1 else 1.0


@dataclass
class ScenarioData:
    """A scenario's fault-free data, read or simulated once, for any number of runs on it.

    ``t`` the sample times, ``clean`` the readings before any fault (n, m), ``truth`` the true
    values (a recording's readings; the plant's noise-free values), ``notes`` what reading the
    recording found or repaired, ``table`` the plant's table (plant scenarios: the open-loop run,
    which is also the closed loop's fault-free baseline).
    """

    t: np.ndarray
    clean: np.ndarray
    truth: np.ndarray
    notes: list[str]
    table: Table | None = None

    @property
    def span(self) -> tuple[float, float]:
        """(first, last) sample time in seconds."""
        return float(self.t[0]), float(self.t[-1])

    def head(self, until_s: float | None) -> ScenarioData:
        """The samples at or before ``until_s`` (None: all)."""
        if until_s is None:
            return self
        n = _n_until(self.t, until_s)
        return ScenarioData(self.t[:n], self.clean[:n], self.truth[:n], self.notes,
                            head(self.table, until_s) if self.table is not None else None)


def _n_until(t: np.ndarray, until_s: float) -> int:
    """Samples at or before ``until_s`` (at least one; a microsecond of tolerance)."""
    return max(1, int(np.searchsorted(t, until_s + 1e-6, side="right")))


def head(table: Table, until_s: float | None) -> Table:
    """The rows of ``table`` at or before ``until_s`` (None: the table itself)."""
    if until_s is None:
        return table
    n = _n_until(table.t, until_s)
    if n >= len(table):
        return table
    return Table(table.frame.head(n), dict(table.units), list(table.notes), dict(table.meta))


def scenario_data(model: Model, scenario: Scenario, *,
                  progress: Callable[[int, int], None] | None = None) -> ScenarioData:
    """Read the scenario's recording at the scheme's rate, or run the built-in plant open loop
    (fault-free), once: :func:`evaluate` takes the result as ``data`` for any number of runs."""
    from sfdia.io.load import load_data

    rate = scenario.rate_hz or model.rate_hz
    names = model.config.names
    if scenario.file is not None:
        data = load_data(scenario.file, model.config, rate_hz=rate)
        if len(data) < MIN_SAMPLES:
            raise DataError(f"{scenario.file}: {len(data)} sample(s) at the scheme's {rate:g} Hz; "
                            f"a run needs at least {MIN_SAMPLES}")
        truth = data.array(names)
        return ScenarioData(data.t, truth, truth, list(data.notes) + invalid_notes(truth, model))
    from sfdia.plant import EngineSimulator

    sim = EngineSimulator(**_plant_kwargs(dict(scenario.plant or {}), rate, model.config.electrical))
    channel_index(sim, names)
    tab = sim.run(progress=progress)
    return ScenarioData(tab.t, tab.array(names), tab.array([f"{n}_true" for n in names]), [], tab)


def evaluate(model: Model, scenario: Scenario, *, model_path: str | Path | None = None,
             settings: SchemeSettings | None = None, baseline: Table | None = None,
             progress: Callable[[int, int], None] | None = None,
             data: ScenarioData | None = None, until_s: float | None = None) -> EvaluationRun:
    """Run one scenario and build its result (``sfdia-evaluation/1``).

    ``data``: the scenario's fault-free data from :func:`scenario_data`, when several runs share
    it (a recording is then not read again, an open-loop plant not simulated again; a closed loop
    runs the plant again and takes ``data`` as its baseline). ``until_s``: the run stops after
    the last sample at or before this time (None: the whole data).
    """
    st = scheme_settings(model, scenario, settings)
    rate = scenario.rate_hz or model.rate_hz
    names = model.config.names
    table = None
    t0 = time.perf_counter()
    closed = scenario.file is None and scenario.closed_loop
    if not closed:
        if data is None:
            data = scenario_data(model, scenario, progress=progress)
        d = data.head(until_s)
        notes = list(d.notes)
        scenario.check(names=names, span=d.span, ranges=model.ranges())
        truth = d.truth
        S = inject(d.t, d.clean, names, scenario.faults, ranges=model.ranges(), seed=scenario.seed,
                   electrical=model.config.electrical)
        t_run = time.perf_counter()
        scheme = make_scheme(model, st, rate_hz=rate)
        if scenario.file is not None:
            # time gaps of the recording (resample's gap policy): the state is carried over them
            trace = scheme.run_recording(S, d.t)
        else:
            trace = scheme.run(S, d.t)
            table = d.table
        scheme_s = time.perf_counter() - t_run
    else:
        notes = []
        plant = dict(scenario.plant or {})
        if baseline is None and data is not None:
            baseline = data.table
        trace, truth, table = run_plant(model, st, plant, scenario.faults, rate_hz=rate,
                                        fault_seed=scenario.seed, closed_loop=True,
                                        progress=progress, until_s=until_s)
        scenario.check(names=names, span=(float(trace.t[0]), float(trace.t[-1])))
        scheme_s = time.perf_counter() - t0
    if len(trace.t) < MIN_SAMPLES:
        raise ConfigError(f"{scenario.source}: the run has {len(trace.t)} sample(s) at "
                          f"{rate:g} Hz; at least {MIN_SAMPLES} are needed")
    engine = None
    if table is not None and closed:
        if baseline is None:
            baseline = baseline_run(scenario.plant or {}, rate)
        engine = engine_block(table, head(baseline, float(trace.t[-1])), trace, scenario.faults)
        engine["cycle_validation"] = cycle_validation_block(scenario.plant or {}, table)
    n = len(trace.t)
    result = build_result(
        trace, scenario.faults, truth, ranges=model.ranges(), accommodation=st.accommodation,
        scenario=scenario, model_path=model_path, configuration={
            "settings": st.to_dict(),
            "thresholds": model.thresholds.to_dict(model.monitored) if model.thresholds else None,
            "rate_hz": rate},
        seed=scenario.seed, engine=engine,
        timing={"samples_per_s": n / max(scheme_s, 1e-9), "wall_s": time.perf_counter() - t0,
                "mode": "closed loop (streaming)" if closed else "batch replay"})
    # what the reader repaired or found (missing values, gaps, resampling): the numbers above
    # are only read right with these beside them
    result["notes"] = notes
    elec = electrical_block(model, scenario, trace, table if closed else None)
    if elec is not None:
        result["electrical"] = elec
    return EvaluationRun(scenario, st, trace, truth, result, table, baseline)


def electrical_block(model: Model, scenario: Scenario, trace: SchemeTrace,
                     table: Table | None) -> dict[str, Any] | None:
    """The electrical layer of a run (docs/electrical.md), None when it plays no part.

    It plays a part when the model's configuration gives transfer functions, a fault is an
    electrical mode, or the plant's EMS checks its ranges. ``sfdia``: per sensor with limits, the
    runs of samples whose reading (what sfdia received) has its voltage out of range, with FMI 3 /
    4: the check sfdia makes at once, apart from the analytical redundancy. ``ems``: the same seen
    by the built-in engine's EMS on what it was fed (closed loop with ``ems_range_check``; None
    otherwise), with the substitute value it used.
    """
    from sfdia.electrical import SEED_ELECTRICAL, range_check, range_events
    from sfdia.faults import ELECTRICAL_MODES
    from sfdia.plant.ems import EMS_SUBSTITUTES

    own = model.config.electrical
    plant = dict(scenario.plant or {})
    uses = (bool(own) or any(f.mode in ELECTRICAL_MODES for f in scenario.faults)
            or bool(plant.get("ems_range_check")))
    if not uses:
        return None
    tfs = {n: tf for n, tf in {**SEED_ELECTRICAL, **own}.items()
           if n in trace.names and tf.limits_v is not None}
    sfdia = range_check(tfs, list(trace.names), trace.t, trace.S)
    ems = None
    if table is not None and plant.get("ems_range_check"):
        ems = {}
        for n in tfs:
            col = f"ems_fmi_{n}"
            if col in table.channels:
                codes = table.array([col])[: len(trace.t), 0]
                ems[n] = {"substitute": EMS_SUBSTITUTES[n][0],
                          "events": range_events(trace.t[: len(codes)], codes)}
    return {"transfer_functions": {n: tf.to_dict() for n, tf in tfs.items()},
            "source": {n: "configuration" if n in own else "built-in" for n in tfs},
            "sfdia": sfdia, "ems": ems}


def baseline_run(plant: dict[str, Any], rate_hz: float) -> Table:
    """The fault-free run of the same cycle, engine and seed, with the EMS on the raw sensors."""
    from sfdia.plant import EngineSimulator

    return EngineSimulator(**_plant_kwargs(dict(plant), rate_hz)).run()
