"""The record of one scheme run that evaluation works on.

The scheme's offline ``run()`` fills a :class:`SchemeTrace` (defined with the scheme, re-exported
here); metrics, result files and plots read
it. Symbols follow the seed (§3.3): S the sensor values fed to the scheme, V the validated output,
A the approximation-bank estimates, G the residual-bank estimates g_i, R = S_i − G_i the residuals,
LE the learning-enable and AE the accommodation flags. Here AE_i = 1 means sensor i *is*
accommodated (replaced by A_i) at that sample, and LE_i = 1 means sensor i's fast residual is below
its threshold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sfdia.errors import DataError
from sfdia.scheme.trace import SchemeTrace


# Evaluation reads any object with the fields above (the scheme may return its own record type), so
# the helpers below are functions of such an object rather than methods.
def sample_time(trace: Any) -> float:
    """Sample time: median spacing of ``trace.t`` (0 for a single sample)."""
    t = np.asarray(trace.t, dtype=np.float64)
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


def sensor_index(trace: Any, sensor: str) -> int:
    """Column of ``sensor`` in S and V (all sensors)."""
    names = list(trace.names)
    if sensor not in names:
        raise DataError(f"sensor {sensor!r} is not in the run; sensors: {', '.join(names)}")
    return names.index(sensor)


def monitored_index(trace: Any, sensor: str) -> int:
    """Column of ``sensor`` in the (n, k) arrays (monitored sensors)."""
    mon = list(trace.monitored)
    if sensor not in mon:
        raise DataError(f"sensor {sensor!r} is not monitored; monitored: {', '.join(mon)}")
    return mon.index(sensor)


def validate_trace(trace: Any) -> None:
    """Check the fields and shapes of a scheme record; :class:`DataError` names the first bad."""
    missing = [f for f in TRACE_FIELDS if not hasattr(trace, f)]
    if missing:
        raise DataError(f"scheme trace: missing fields {', '.join(missing)}")
    t = np.asarray(trace.t)
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 1:
        raise DataError(f"scheme trace: t must be a non-empty (n,) array, got shape {t.shape}")
    names, mon = list(trace.names), list(trace.monitored)
    m, k = len(names), len(mon)
    absent = [s for s in mon if s not in names]
    if absent:
        raise DataError(f"scheme trace: monitored sensors {absent} not among names "
                        f"{', '.join(names)}")
    want = {"S": (n, m), "V": (n, m), "A": (n, k), "G": (n, k), "R": (n, k),
            "R_fast": (n, k), "R_slow": (n, k), "LE": (n, k), "AE": (n, k),
            "latched": (n, k), "learning": (n,), "T_fast": (k,), "T_slow": (k,),
            "T_release": (k,)}
    for name, shape in want.items():
        got = np.shape(getattr(trace, name))
        if got != shape:
            raise DataError(f"scheme trace: {name} has shape {got}, expected {shape}")


TRACE_FIELDS = ("t", "names", "monitored", "S", "V", "A", "G", "R", "R_fast", "R_slow", "LE", "AE",
                "latched", "learning", "T_fast", "T_slow", "T_release")


__all__ = ["TRACE_FIELDS", "SchemeTrace", "monitored_index", "sample_time", "sensor_index",
           "validate_trace"]
