"""The demo's "every sensor monitored" section: hdde9 with all nine sensors monitored (the
generalised scheme, :mod:`sfdia.scheme.generalised`) beside the seed's three-sensor scheme.

Trained on the demo's training data (the *ours* history inputs, ``poly2`` estimators, the ``ours``
calibration with its 10-hour Gumbel floor) and cached like the demo's other models; evaluated by
open-loop batch replays of the demo's hot WHTC (the fault-free baseline run, the EMS on the raw
sensors): the nominal run, a step of 50 % of each sensor's validation range on each of the nine
sensors at several onsets, and two simultaneous steps (BP and FP) that no single set can isolate.
The same steps on BP, CT and FP are replayed through the *ours* three-sensor model for the
comparison. Open loop: the EMS reads the raw sensors, so each replay is the same engine run.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.demo.common import OURS_TARGET_HOURS, Stage, _key
from sfdia.evaluation.metrics import run_metrics
from sfdia.faults import Fault, inject
from sfdia.io.table import Table
from sfdia.scheme import Feature, Model, Scheme, SchemeSettings
from sfdia.scheme.generalised import GeneralisedModel, GeneralisedScheme
from sfdia.signals import load_config
from sfdia.training import load_model, save_model
from sfdia.training.generalised import train_generalised, tune_generalised

#: the issue's targets: accommodation within this many seconds of the onset (temperatures: the
#: second figure)
TARGET_S = 2.0
TARGET_TEMPERATURE_S = 10.0
#: the ridge penalties searched (three of the training's five: the section's cost in the demo)
RIDGE_GRID = (1e-6, 1e-4, 1e-2)
#: the seed's three monitored sensors
SEED_SENSORS = ("BP", "CT", "FP")


#: each step is scored over this long from its onset (as the sensitivity sweeps)
WINDOW_S = 300.0


def onsets(quick: bool) -> list[float]:
    """Step onsets on the WHTC (the quick demo's cycle is 800 s long)."""
    return [200.0, 450.0] if quick else [300.0, 800.0, 1300.0]


@dataclass
class AllMonitored:
    """What the section reports."""

    model: GeneralisedModel
    key: str
    cached: bool
    train_s: float
    #: per sensor: H and, per onset, (accommodated after s, isolated correctly, wrongly
    #: accommodated sensors)
    steps: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the three-sensor *ours* model on the same steps of BP, CT and FP
    three: dict[str, list[float | None]] = field(default_factory=dict)
    nominal: dict[str, Any] = field(default_factory=dict)
    double: dict[str, Any] = field(default_factory=dict)
    onsets: list[float] = field(default_factory=list)
    seconds: float = 0.0

    def targets(self) -> dict[str, Any]:
        """Per sensor whether every onset met the issue's target, and the nominal run's false
        accommodations."""
        out = {}
        for s, d in self.steps.items():
            lim = TARGET_TEMPERATURE_S if self.model.config[s].unit == "degC" else TARGET_S
            ok = all(r["accommodated_s"] is not None and r["accommodated_s"] <= lim
                     and r["isolated_correctly"] for r in d["runs"])
            out[s] = {"limit_s": lim, "met": ok}
        return {"sensors": out, "false_accommodations": len(self.nominal["false"]),
                "met": sum(v["met"] for v in out.values())}


def train_allmon(tr: Table, va: Table, rate_hz: float, features: tuple[str, ...],
                 target_hours: float) -> GeneralisedModel:
    """The section's model (module docstring)."""
    res = train_generalised(tr, va, load_config("hdde9_all"), rate_hz=rate_hz,
                            features=[Feature.parse(f) for f in features],
                            settings=SchemeSettings.preset("unified"), ridge_grid=RIDGE_GRID)
    res.model.thresholds, _ = tune_generalised(res.model, va, target_hours=target_hours)
    return res.model


def snapshots(scheme: Any, clean: np.ndarray, t: np.ndarray, onsets_s: list[float]
              ) -> dict[float, Any]:
    """Onset → a deep copy of ``scheme`` (a :class:`Scheme` or :class:`GeneralisedScheme`) in
    its state at that onset of one fault-free run of ``clean``."""
    out = {}
    k = 0
    scheme.reset()
    for on in sorted(onsets_s):
        k0 = int(np.searchsorted(t, on - 1e-9))
        if k0 > k:
            scheme.run(clean[k:k0], t[k:k0], reset=False)
            k = k0
        out[on] = copy.deepcopy(scheme)
    return out


def window_run(snaps: dict[float, Any], clean: np.ndarray, t: np.ndarray, names: list[str],
               on: float, faults: list[Fault], ranges: dict[str, float],
               window_s: float = WINDOW_S) -> Any:
    """The trace over [on, on + window_s) with ``faults`` injected, from the snapshot at ``on``
    (:func:`snapshots`): the same numbers as a run from the start with the faults (nothing
    differs before the onset), at the cost of the window alone."""
    k0 = int(np.searchsorted(t, on - 1e-9))
    k1 = int(np.searchsorted(t, on + window_s - 1e-9))
    S = inject(t[k0:k1], clean[k0:k1], names, faults, ranges=ranges)
    return copy.deepcopy(snaps[on]).run(S, t[k0:k1], reset=False)


def evaluate_allmon(model: GeneralisedModel, ours: Model, baseline: Table, rate_hz: float,
                    quick: bool) -> tuple[dict, dict, dict, dict]:
    """(steps, three-sensor comparison, nominal, double) on the baseline run (module docstring;
    each step over :data:`WINDOW_S` from its onset, :func:`window_run`)."""
    names = model.config.names
    clean = baseline.array(names)
    t = baseline.t
    rng = model.ranges()
    gos = GeneralisedScheme(model, rate_hz=rate_hz)
    tr = gos.run(clean, t)
    snaps = snapshots(gos, clean, t, onsets(quick))
    met = run_metrics(tr, [], None)
    summ = tr.isolation_summary()
    nominal = {"false": met["false_accommodations"], "patterns": summ["pattern_samples"],
               "not_isolable": summ["not_isolable_count"]}
    steps: dict[str, dict[str, Any]] = {}
    for s in names:
        runs = []
        for on in onsets(quick):
            f = Fault(s, "step", on, amplitude=0.5 * rng[s])
            fm = run_metrics(window_run(snaps, clean, t, names, on, [f], rng), [f],
                             None)["faults"][0]
            runs.append({"onset_s": on, "accommodated_s": fm["accommodated_s"],
                         "isolated_correctly": bool(fm["isolated_correctly"]),
                         "wrong": [k for k, v in fm["isolation"].items()
                                   if v is not None and k != s]})
        steps[s] = {"H": 0.5 * rng[s], "unit": model.config[s].unit, "runs": runs}
    three: dict[str, list[float | None]] = {}
    sch = Scheme(ours, rate_hz=rate_hz)
    onames = ours.config.names
    oclean = baseline.array(onames)
    osnaps = snapshots(sch, oclean, t, onsets(quick))
    for s in SEED_SENSORS:
        three[s] = []
        for on in onsets(quick):
            # the same step: 50 % of the all-monitored model's validation range of the sensor
            f = Fault(s, "step", on, amplitude=0.5 * rng[s])
            fm = run_metrics(window_run(osnaps, oclean, t, onames, on, [f], ours.ranges()), [f],
                             None)["faults"][0]
            three[s].append(fm["accommodated_s"])
    on = onsets(quick)[0]
    both = [Fault("BP", "step", on, amplitude=0.5 * rng["BP"]),
            Fault("FP", "step", on, amplitude=0.5 * rng["FP"])]
    trd = window_run(snaps, clean, t, names, on, both, rng)
    win = np.ones(len(trd.t), dtype=bool)
    ds = trd.isolation_summary()
    double = {"onset_s": on, "sensors": ["BP", "FP"],
              "accommodated": [n for j, n in enumerate(names) if trd.AE[win, j].any()],
              "not_isolable_s": ds["not_isolable_s"], "patterns": ds["pattern_samples"]}
    return steps, three, nominal, double


def allmon_section(demo: Any, tr: Table, va: Table, baseline: Table, ours: Model,
                   key_doc: dict[str, Any]) -> AllMonitored:
    """Train (or load from the demo's cache) and evaluate the section's model."""
    cfg = demo.cfg
    doc = {**key_doc, "variant": "allmon", "features": list(cfg.features),
           "target_hours": OURS_TARGET_HOURS}
    path = Path(demo.cache) / "models" / f"allmon-{_key(doc)}"
    t0 = time.perf_counter()
    cached = (path / "manifest.json").exists()
    if cached:
        model = load_model(path)
    else:
        model = train_allmon(tr, va, cfg.data_rate_hz, cfg.features, OURS_TARGET_HOURS)
        save_model(model, path)
    t_train = time.perf_counter() - t0
    demo.stages.append(Stage("model: all nine monitored", t_train, cached, str(path)))
    t1 = time.perf_counter()
    steps, three, nominal, double = evaluate_allmon(model, ours, baseline, cfg.run_rate_hz,
                                                    cfg.quick)
    n_win = 1 + (len(steps) + len(three)) * len(onsets(cfg.quick))
    demo.stages.append(Stage("all nine monitored: replays", time.perf_counter() - t1, False,
                             f"the nominal run and {n_win} open-loop windows of {WINDOW_S:g} s"))
    return AllMonitored(model, path.name, cached, t_train, steps, three, nominal, double,
                        onsets(cfg.quick), time.perf_counter() - t0)


def _d(v: float | None) -> str:
    return "never" if v is None else f"{v:.1f}"


def report_section(a: AllMonitored | None, table: Any) -> str:
    """The report's section (``table(head, rows)`` the report's Markdown table)."""
    if a is None:
        return ""
    m = a.model
    iso = m.isolability()
    tg = a.targets()
    ons = ", ".join(f"{o:g} s" for o in a.onsets)
    rows = []
    for s, d in a.steps.items():
        lim = tg["sensors"][s]["limit_s"]
        cells = []
        for r in d["runs"]:
            c = _d(r["accommodated_s"])
            if not r["isolated_correctly"]:
                c += " (also " + ", ".join(r["wrong"]) + ")" if r["wrong"] else " (wrong)"
            cells.append(c)
        three = a.three.get(s)
        rows.append([s, f"{d['H']:.4g} {d['unit']}", *cells,
                     " / ".join(_d(v) for v in three) if three else "—",
                     f"≤ {lim:g} s: {'met' if tg['sensors'][s]['met'] else 'not met'}"])
    head = ["sensor", "step H (50 % of range)", *[f"onset {o:g} s" for o in a.onsets],
            "three-sensor *ours*", "target"]
    nf = len(a.nominal["false"])
    dbl = a.double
    text = [
        "## Every sensor monitored (hdde9, all nine)",
        "",
        "The seed trusts six of its nine sensors. With none trusted (configuration `hdde9_all`), "
        "the generalised scheme runs (docs/scheme.md, \"Every sensor monitored\"): residual set k "
        "estimates every other sensor without sensor k, so a failure of k leaves set k quiet and "
        "fires the others; a signature table names the sensor, which is replaced by its estimate "
        f"from the other eight. {len(m.sets)} sets, {len(m.residuals)} residual estimators and "
        f"{len(m.accommodation)} accommodation estimators (`poly2`, the *ours* history inputs), "
        "trained on the demo's training data, thresholds by the *ours* calibration per residual "
        f"({'cached' if a.cached else f'trained and tuned in {a.train_s:.1f} s'}). Open-loop "
        f"replays of the hot WHTC (the EMS on the raw sensors); steps at {ons}, each scored over "
        f"the {WINDOW_S:g} s from its onset. Cells: seconds "
        "from the onset to the accommodation of the failed sensor; \"also X\": X was "
        "accommodated too during the window (a wrong isolation, then handed back).",
        "",
        table(head, rows),
        "",
        f"Targets met (issue 16): {tg['met']} of {len(a.steps)} sensors isolated to the right "
        f"sensor within the target at every onset (2 s; temperatures 10 s); false "
        f"accommodations on the nominal run: {nf}"
        + ("" if not nf else " (" + ", ".join(f"{f['sensor']} at {f['start_s']:.1f} s"
                                              for f in a.nominal["false"][:5]) + ")") + ".",
        "",
        f"Separable at the reference step by the signature table: {', '.join(iso['isolable'])}"
        + (f"; not separable from every other sensor: {', '.join(iso['not_isolable'])} — a "
           "sensor that is hard to estimate without another (the inlet and boost air "
           "temperatures without each other; boost pressure without turbo speed) has sets too "
           "coarse to wait for, so at an onset the pattern can point at its partner for a "
           "moment (\"also X\" above)" if iso["not_isolable"] else "") + ".",
        "",
        f"Two failures at once (BP and FP at {dbl['onset_s']:g} s): every set reads one of them "
        f"and fires, so the pattern is **not isolable** for {dbl['not_isolable_s']:.0f} s; "
        + ("nothing was accommodated (no wrong sensor replaced)." if not dbl["accommodated"]
           else f"accommodated: {', '.join(dbl['accommodated'])}.")
        + f" {iso['pairs_not_isolable']} sensor pairs have no pair set in this model "
          "(`sfdia train --pairs` adds them).",
    ]
    return "\n".join(text) + "\n"
