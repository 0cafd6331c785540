"""Result files of an evaluation run: format ``sfdia-evaluation/1`` (``docs/evaluation.md``).

:func:`build_result` turns a scheme run (a :class:`~sfdia.evaluation.trace.SchemeTrace`), the faults
injected and the fault-free values into the result dictionary: every field of the contract, a few
more
(fields may be added, never renamed or dropped without a new ``format``), and a ``provenance`` block
saying which software, configuration, seed, scenario and model produced it. :func:`write_result`
writes it as JSON atomically; NaN and infinities become ``null`` (JSON has no NaN).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.evaluation.metrics import run_metrics
from sfdia.evaluation.trace import SchemeTrace
from sfdia.faults import Fault
from sfdia.io.atomic import write_text_atomic
from sfdia.io.remote import location
from sfdia.provenance import jsonable, versions
from sfdia.scheme.trace import hand_back_summary

FORMAT = "sfdia-evaluation/1"

#: The top-level fields the contract promises in every result file.
CONTRACT_FIELDS = (
    "format", "duration_s", "rate_hz", "samples", "sensors", "monitored", "faults",
    "false_accommodations", "false_learning_stops", "nominal_hours",
)
#: The fields of each entry of ``faults``.
FAULT_FIELDS = (
    "sensor", "mode", "start_s", "end_s", "amplitude", "learning_stopped_s", "accommodated_s",
    "latched_s", "episodes", "rms_pct_accommodated",
)


def build_result(
    trace: SchemeTrace,
    faults: Sequence[Fault],
    true_values: np.ndarray | Mapping[str, np.ndarray] | None,
    *,
    ranges: Mapping[str, float] | None = None,
    accommodation: bool = True,
    scenario: Any = None,
    model_path: str | Path | None = None,
    configuration: Mapping[str, Any] | None = None,
    seed: int | None = None,
    engine: Mapping[str, Any] | None = None,
    timing: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The result dictionary of one run (contract fields first, then ``provenance``).

    ``scenario`` is a :class:`~sfdia.evaluation.scenario.Scenario` (or anything with ``to_dict()``,
    a dict, or a path); ``configuration`` the scheme's settings as a dict; ``engine`` and ``timing``
    the caller's closed-loop and speed figures, copied verbatim.
    """
    m = run_metrics(trace, faults, true_values, ranges=ranges)
    res: dict[str, Any] = {"format": FORMAT}
    res.update(m)
    res["accommodation"] = bool(accommodation)
    # beside the contract: suspect sensors handed back to the EMS outside the training domain
    hb = trace.hand_backs() if hasattr(trace, "hand_backs") else []
    res["hand_backs"] = hand_back_summary(hb)
    if hasattr(trace, "isolation_summary"):
        # every sensor monitored (the generalised scheme): the residual sets' patterns, and the
        # stretches that could not be isolated
        res["isolation_logic"] = trace.isolation_summary()
    if engine is not None:
        res["engine"] = dict(engine)
    com = getattr(trace, "commissioning", None)
    if com is not None:  # SchemeSettings.commission_s: the re-calibration the run applied
        res["commissioning"] = dict(com)
    if timing is not None:
        res["timing"] = dict(timing)
    scen: Any = scenario
    if scenario is not None and not isinstance(scenario, Mapping | str | Path):
        scen = scenario.to_dict() if hasattr(scenario, "to_dict") else str(scenario)
    res["provenance"] = {
        "versions": versions(),
        "configuration": dict(configuration) if configuration is not None else None,
        "seed": seed,
        "scenario": scen,
        "model": str(model_path) if model_path is not None else None,
    }
    return jsonable(res)


def dumps(result: Mapping[str, Any]) -> str:
    """The result as JSON text (strict: no NaN)."""
    return json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n"


def write_result(path: str | Path, result: Mapping[str, Any]) -> Path | str:
    """Write ``result`` as JSON to ``path`` atomically (a URL: written locally and uploaded
    whole, :mod:`sfdia.io.atomic`); return the path."""
    from sfdia.errors import DataError

    path = location(path)
    text = dumps(result)
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise DataError(f"{path}: cannot write the result there ({exc.strerror or exc})") from None
    return path


def read_document(path: str | Path, fmt: str, what: str) -> dict[str, Any]:
    """Read a JSON document of format family ``fmt`` (``"sfdia-evaluation/1"``: any
    ``sfdia-evaluation/`` version) back; one DataError naming the file for anything else."""
    from sfdia.errors import DataError

    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: no such {what} file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not a JSON {what} file: {exc}") from None
    got = doc.get("format") if isinstance(doc, dict) else None
    if not isinstance(got, str) or not got.startswith(fmt.split("/")[0] + "/"):
        raise DataError(f"{path}: format is {got!r}, expected {fmt!r}")
    return doc


def read_result(path: str | Path) -> dict[str, Any]:
    """Read a result file back (checks the format)."""
    return read_document(path, FORMAT, "result")


__all__ = [
    "CONTRACT_FIELDS", "FAULT_FIELDS", "FORMAT", "build_result", "dumps", "read_result",
    "versions", "write_result",
]
