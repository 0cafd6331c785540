"""What the columns of a table are, and when its recording started: for the files sfdia writes.

Other tools show a channel's comment and source (MDF4), a CSV's sidecar JSON, a Parquet schema's
metadata; this module says what goes there.

* :func:`describe_columns` names sfdia's column conventions for the validated table of
  ``sfdia validate`` and the status log of ``sfdia run``: ``<sensor>`` (the validated value V),
  ``<sensor>_meas`` (the measurement S), ``_est`` (the estimate A), ``_res``/``_res_fast``/
  ``_res_slow`` (residuals), ``_accommodated``, ``_latched``, ``_handed_back``, ``_threshold``, ``_fmi``,
  ``_reason``, ``learning``, ``compute_ms``; with the configuration's description and SPN.
* :func:`channel_info` gives, per channel of a :class:`~sfdia.io.table.Table`, the
  ``description``, ``spn`` and ``source`` writers put in the file: from ``meta["channel_info"]``
  where the producer stored it, else from the built-in configuration named by ``meta["config"]``.
* :func:`recording_start` is the date-time of ``time_s = 0`` where the metadata knows it (an
  ISO 8601 ``start_time``, a CAN log's absolute first timestamp ``t0_s``, a live run's bus time
  ``t0_bus``, the input's metadata of a validated table, the first part of joined recordings);
  None where it does not (a log with relative timestamps).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from datetime import UTC, datetime, timedelta
from typing import Any

from sfdia.signals import builtin_configs, load_config

#: Derived columns (``<sensor>_<suffix>``) of the validated table and the status log.
SUFFIXES: dict[str, str] = {
    "meas": "measured value S, as read (before validation)",
    "est": "estimate A of the approximation bank",
    "res": "residual R = S - G (measurement minus the residual bank's estimate)",
    "res_fast": "fast-filtered residual R_fast",
    "res_slow": "slow-filtered residual R_slow",
    "accommodated": "1 while accommodated (the validated value is the estimate A), else 0",
    "latched": "1 once the sensor is latched as failed (for good), else 0",
    "handed_back": ("1 while the sensor, in an episode or latched, is handed back unreplaced "
                    "(the inputs are outside the training domain), else 0"),
    "threshold": "threshold the filtered residuals are compared with",
    "fmi": "J1939 FMI of the sensor's active fault code; empty when there is none",
    "reason": ("why the bus value is missing: 0 valid, 1 error indicator, 2 not available, "
               "3 reserved/out of range, 4 frame too short, 5 message timed out, 6 no message yet"),
    "true": "true value of the engine model (without sensor faults)",
}
#: Columns without a sensor.
SINGLES: dict[str, str] = {
    "learning": "1 while the estimators learn online, else 0",
    "compute_ms": "computation time of the scheme step and the encoding, milliseconds",
}

# --- the columns sfdia writes: the one owner of their names and order --------------------------
#: Per monitored sensor, in this order, in the status log of ``sfdia run`` and the validated
#: table of ``sfdia validate`` (which adds ``threshold`` after them): the approximation bank's
#: estimate A, the residuals R, R_fast, R_slow and the decisions.
MONITORED_SUFFIXES = ("est", "res", "res_fast", "res_slow", "accommodated", "latched",
                      "handed_back")
#: Suffixes of 0/1 flags and codes: their unit is ``"-"`` (the others have the sensor's unit).
UNITLESS_SUFFIXES = frozenset({"accommodated", "latched", "handed_back", "fmi", "reason"})


def column(sensor: str, suffix: str) -> str:
    """The name of ``sensor``'s derived column ``suffix`` (``BP``, ``res_fast`` -> ``BP_res_fast``)."""
    return f"{sensor}_{suffix}"


def suffix_unit(suffix: str, unit: str) -> str:
    """The unit of a derived column of a sensor in ``unit``."""
    return "-" if suffix in UNITLESS_SUFFIXES else unit


def status_log_columns(config: Any) -> list[tuple[str, str]]:
    """``[(name, unit)]`` of the status log of ``sfdia run`` for ``config``, after ``time_s``:
    per sensor the validated value, ``_meas`` and ``_reason``; per monitored sensor
    :data:`MONITORED_SUFFIXES`; per sensor ``_fmi``; then ``learning`` and ``compute_ms``."""
    cols: list[tuple[str, str]] = []
    for s in config.sensors:
        cols += [(s.name, s.unit), (column(s.name, "meas"), s.unit),
                 (column(s.name, "reason"), "-")]
    for n in config.monitored:
        u = config[n].unit
        cols += [(column(n, x), suffix_unit(x, u)) for x in MONITORED_SUFFIXES]
    cols += [(column(s.name, "fmi"), "-") for s in config.sensors]
    cols += [("learning", "-"), ("compute_ms", "ms")]
    return cols

#: A CAN log's absolute timestamps (seconds since 1970) are later than this: 1973-03-03.
_EPOCH_MIN_S = 1e8


def _split(name: str, sensors: Iterable[str]) -> tuple[str, str]:
    """``BP_res_fast`` -> (``BP``, ``res_fast``); the longest sensor name that is a prefix wins."""
    best = ("", "")
    for s in sensors:
        if name.startswith(s + "_") and len(s) > len(best[0]):
            best = (s, name[len(s) + 1:])
    return best


def describe_columns(columns: Iterable[str], config: Any, *, plain: str = "validated",
                     source: str = "") -> dict[str, dict[str, Any]]:
    """``{column: {"description", "spn", "source"}}`` for columns named by sfdia's conventions.

    ``config``: a :class:`~sfdia.signals.SensorConfig` (descriptions, SPNs). ``plain``: what a
    column named just like a sensor holds: ``"validated"`` (the validated value V of
    ``sfdia validate`` and ``sfdia run``) or ``"measured"`` (a data file's reading).
    ``source``: where the values come from (e.g. ``"sfdia validate of trip.csv"``).
    """
    specs = {s.name: s for s in config.sensors} if config is not None else {}
    out: dict[str, dict[str, Any]] = {}
    for c in columns:
        d: dict[str, Any] = {}
        if c in specs:
            s = specs[c]
            what = ("validated value V: the measurement while healthy, the estimate A while "
                    "accommodated") if plain == "validated" else "measured value"
            d["description"] = f"{s.description or c}: {what}"
            d["spn"] = s.spn
        elif c in SINGLES:
            d["description"] = SINGLES[c]
        else:
            base, suffix = _split(c, specs)
            if base and suffix in SUFFIXES:
                s = specs[base]
                d["description"] = f"{s.description or base}: {SUFFIXES[suffix]}"
                d["spn"] = s.spn
        if not d:
            continue
        if source:
            d["source"] = source
        out[c] = {k: v for k, v in d.items() if v is not None}
    return out


def _config_named(name: Any) -> Any:
    """The built-in configuration called ``name``, or None (a user's file is not looked for)."""
    if not isinstance(name, str) or name not in builtin_configs():
        return None
    try:
        return load_config(name)
    except Exception:  # a broken built-in must not stop a file from being written
        return None


def channel_info(table: Any) -> dict[str, dict[str, Any]]:
    """Per channel of ``table``: ``description``, ``spn``, ``source`` where known (see the module
    docstring); channels nothing is known about are absent."""
    meta = table.meta
    given = meta.get("channel_info") or {}
    out: dict[str, dict[str, Any]] = {}
    missing = [c for c in table.channels if c not in given]
    if missing:
        cfg = _config_named(meta.get("config"))
        if cfg is not None:
            out.update(describe_columns(missing, cfg, plain="measured"))
    for c in table.channels:
        if c in given and isinstance(given[c], Mapping):
            out[c] = dict(given[c])
    return out


def _parse_start(v: Any) -> datetime | None:
    if isinstance(v, datetime):
        return v
    if isinstance(v, str) and v.strip():
        try:
            return datetime.fromisoformat(v.strip())
        except ValueError:
            return None
    return None


def recording_start(meta: Mapping[str, Any], _depth: int = 0) -> datetime | None:
    """The date-time of ``time_s = 0`` of a table with this ``meta``, or None where unknown.

    Naive date-times (a logger's local time without a zone) stay naive; absolute bus timestamps
    (seconds since 1970) are UTC."""
    if _depth > 4 or not isinstance(meta, Mapping):
        return None
    got = _parse_start(meta.get("start_time"))
    if got is not None:
        return got
    for key in ("t0_s", "t0_bus"):
        v = meta.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool) and v >= _EPOCH_MIN_S:
            return datetime.fromtimestamp(float(v), UTC)
    inner = meta.get("input_meta")
    if isinstance(inner, Mapping):
        got = recording_start(inner, _depth + 1)
        if got is not None:
            return got
    parts = meta.get("parts")
    if isinstance(parts, list) and parts and isinstance(parts[0], Mapping):
        first = parts[0]
        got = recording_start(first.get("meta") or {}, _depth + 1)
        off = first.get("offset_s")
        if got is not None and isinstance(off, int | float):
            # joined time = the part's own time + offset_s: joined 0 is its time -offset_s
            return got + timedelta(seconds=-float(off))
    return None


__all__ = ["SINGLES", "SUFFIXES", "channel_info", "describe_columns", "recording_start"]
