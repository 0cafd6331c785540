"""Sample rates: the one owner of their limits and of the check that enforces them.

Every rate sfdia is given (a scheme's, a resampled table's, a simulation's, a live run's) is checked
by :func:`check_rate` against one of the named limits below, so a limit is changed in one place
and the message is the same everywhere (``rate_hz: expected a rate in Hz in (0, 10000], got 0``;
the command line names its flag instead, see :mod:`sfdia.errors`). They differ on purpose:

=================  ===============  ====================================================================
limit              range (Hz)       where, and why it is not the same as the others
=================  ===============  ====================================================================
``ANY_RATE``       (0, ∞)           the scheme (:class:`~sfdia.scheme.Scheme`), resampling, validation of
                                    a table, the live sample clock: the rate a model or a file already
                                    has; nothing but a positive finite number can be refused there
``DATA_RATE``      (0, 10 000]      a table made at a rate the user asks for (``convert``,
                                    ``validate``, ``train``, CAN-log decoding, scenario files): 0.1 ms
                                    a sample, far above J1939's fastest group (10 ms), and a bound on
                                    the rows a resample creates (an hour: 36 million)
``LIVE_RATE``      (0, 2 000]       ``sfdia run`` on J1939: a loaded 250 kbit/s bus carries about
                                    2 000 frames/s, so a faster scheme would step on values no frame
                                    has changed, with a deadline (its period) below the step's own
                                    time on a small machine (docs/benchmarks.md)
``OBD_STEP_RATE``  (0, 1 000]       ``sfdia run --obd``: a car answers a request in milliseconds, so
                                    faster steps only repeat the same held answers
``PLANT_RATE``     [0.01, 1 000]    the built-in engine (:class:`~sfdia.plant.EngineSimulator`): it
                                    integrates in steps of at most 1 ms, so it has no more than
                                    1 000 distinct samples a second to give
``SIMULATE_RATE``  [0.1, 1 000]     ``sfdia simulate``: the engine's limit, with a floor that keeps
                                    a cycle's transients (seconds long) between samples, not lost
=================  ===============  ====================================================================
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from sfdia.errors import ConfigError, SfdiaError


@dataclass(frozen=True)
class RateLimit:
    """Allowed rates: ``lo < rate <= hi`` (``lo <= rate`` when ``lo_inclusive``)."""

    lo: float
    hi: float
    lo_inclusive: bool = False

    def allows(self, rate: float) -> bool:
        above = rate >= self.lo if self.lo_inclusive else rate > self.lo
        return math.isfinite(rate) and above and rate <= self.hi

    def __str__(self) -> str:
        left = "[" if self.lo_inclusive else "("
        right = ")" if math.isinf(self.hi) else "]"
        return f"{left}{self.lo:g}, {self.hi:g}{right}"


ANY_RATE = RateLimit(0.0, math.inf)
DATA_RATE = RateLimit(0.0, 10_000.0)
LIVE_RATE = RateLimit(0.0, 2_000.0)
OBD_STEP_RATE = RateLimit(0.0, 1_000.0)
PLANT_RATE = RateLimit(0.01, 1_000.0, lo_inclusive=True)
SIMULATE_RATE = RateLimit(0.1, 1_000.0, lo_inclusive=True)


def check_rate(rate: object, *, param: str = "rate_hz", limit: RateLimit = ANY_RATE,
               error: type[Exception] = ConfigError) -> float:
    """``rate`` as a float if it is a number of Hz within ``limit``; else ``error`` (an
    :class:`~sfdia.errors.SfdiaError` subclass names ``param``; another class, e.g.
    ``ValueError`` for a programming error, gets the same text)."""
    ok = (isinstance(rate, numbers.Real) and not isinstance(rate, bool)
          and limit.allows(float(rate)))
    if ok:
        return float(rate)  # type: ignore[arg-type]
    detail = f"expected a rate in Hz in {limit}, got {rate!r}"
    if issubclass(error, SfdiaError):
        raise error(detail, param=param)
    raise error(f"{param}: {detail}")


__all__ = [
    "ANY_RATE",
    "DATA_RATE",
    "LIVE_RATE",
    "OBD_STEP_RATE",
    "PLANT_RATE",
    "SIMULATE_RATE",
    "RateLimit",
    "check_rate",
]
