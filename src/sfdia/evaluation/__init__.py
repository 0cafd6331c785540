"""Offline evaluation: scenarios, metrics, result files and plots (``docs/evaluation.md``).

A scenario (:mod:`~sfdia.evaluation.scenario`) names the data and the failures to inject
(:mod:`sfdia.faults`); the scheme's run is recorded as a :class:`SchemeTrace`; the metrics
(:mod:`~sfdia.evaluation.metrics`) measure how fast and how well each failure was detected,
isolated and accommodated and how often a healthy sensor was; :mod:`~sfdia.evaluation.results`
writes the ``sfdia-evaluation/1`` result file and :mod:`~sfdia.evaluation.plots` the per-sensor
figures; :mod:`~sfdia.evaluation.sweep` runs a grid of one-fault cases (``sfdia-sweep/1``).
"""

from __future__ import annotations

from sfdia.evaluation.metrics import Episode, episodes, fault_metrics, rms_pct, run_metrics
from sfdia.evaluation.results import FORMAT, build_result, read_result, write_result
from sfdia.evaluation.scenario import Scenario, load_scenario, scenario_from_dict
from sfdia.evaluation.sweep import SweepResult, SweepSpec, run_sweep, summarize, write_sweep
from sfdia.evaluation.trace import SchemeTrace

__all__ = [
    "FORMAT", "Episode", "Scenario", "SchemeTrace", "SweepResult", "SweepSpec", "build_result",
    "episodes", "fault_metrics", "load_scenario", "read_result", "rms_pct", "run_metrics",
    "run_sweep", "scenario_from_dict", "summarize", "write_result", "write_sweep",
]
