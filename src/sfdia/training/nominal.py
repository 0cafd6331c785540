"""What both threshold calibrations share: nominal replays of the validation data.

:func:`sfdia.training.tune.tune` (the seed's rule and ours) and
:func:`sfdia.training.robust.tune_robust` (real logs) both replay fault-free validation data
through the scheme, one recording at a time (:func:`recording_ranges`: joined files, engine
restarts after a soak), leave each recording's first :func:`calibration_warmup` seconds out, and
look at the peaks of the filtered residuals where the sensor reads a valid value
(:func:`valid_samples`), with an extreme-value floor (:func:`gumbel_level`). The warm-up they
skip is the one they record in the thresholds' details (``warmup_s``).
"""

from __future__ import annotations

import math

import numpy as np

from sfdia.errors import DataError
from sfdia.io.table import Table
from sfdia.scheme.model import Model
from sfdia.scheme.runtime import Scheme
from sfdia.scheme.settings import SchemeSettings

#: the calibrations never skip less than this at a recording's start [s]: the residual filters
#: start at zero and the history features from the first value, whatever ``warmup_s`` says
MIN_WARMUP_S = 10.0


def calibration_warmup(settings: SchemeSettings) -> float:
    """Seconds left out at the start of every recording by the calibration:
    max(``settings.warmup_s``, :data:`MIN_WARMUP_S`) — the scheme decides nothing in its
    warm-up, and the filters need :data:`MIN_WARMUP_S` to settle even where it is shorter."""
    return max(float(settings.warmup_s), MIN_WARMUP_S)


def engine_starts(table: Table) -> list[float]:
    """Times in ``table`` where the engine starts again after standing (``meta["soak_s"]`` of the
    built-in engine's tables: a soak, the engine cooled to ambient; of each joined file's own
    meta too, shifted by its offset). A logger would have started a new recording there."""
    out = [float(s) for s in table.meta.get("soak_s") or []]
    for p in table.meta.get("parts") or []:
        meta = p.get("meta") or {}
        out += [float(s) + float(p.get("offset_s", 0.0)) for s in meta.get("soak_s") or []]
    return sorted(out)


def recording_ranges(table: Table) -> list[tuple[int, int]]:
    """[start, stop) sample ranges of the recordings joined in ``table`` (one if not joined),
    each split again where the engine restarts after a soak (:func:`engine_starts`)."""
    t = table.t
    parts = table.meta.get("parts") or []
    if not parts:
        out = [(0, len(t))]
    else:
        out = []
        for p in parts:
            a = int(np.searchsorted(t, float(p["start_s"]) - 1e-9))
            b = int(np.searchsorted(t, float(p["end_s"]) + 1e-9))
            if b > a:
                out.append((a, b))
    cuts = [int(np.searchsorted(t, s - 1e-9)) for s in engine_starts(table)]
    if not cuts:
        return out
    split = []
    for a, b in out:
        inner = sorted({c for c in cuts if a < c < b})
        split += [(x, y) for x, y in zip([a, *inner], [*inner, b], strict=True)]
    return split


def gumbel_level(x: np.ndarray, block: int, target_blocks: float) -> float:
    """Level exceeded once in ``target_blocks`` blocks, from a Gumbel fit (method of moments) of the
    maxima of ``x`` over consecutive blocks of ``block`` samples; NaN with fewer than 5 blocks."""
    nb = len(x) // block
    if nb < 5:
        return float("nan")
    mx = x[: nb * block].reshape(nb, block).max(axis=1)
    beta = float(np.std(mx)) * math.sqrt(6.0) / math.pi
    mu = float(np.mean(mx)) - 0.5772156649 * beta
    return mu - beta * math.log(-math.log(1.0 - 1.0 / max(target_blocks, 1.0 + 1e-9)))


def nominal_run(scheme: Scheme, S: np.ndarray, t: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_fast, R_slow, G) of one recording through a fresh ``scheme``, with the state carried
    over its time gaps (:meth:`Scheme.run_recording`), as ``sfdia evaluate`` and ``sfdia
    validate`` run a recording."""
    tr = scheme.run_recording(S, t)
    return tr.R_fast, tr.R_slow, tr.G


#: fewest valid samples of a monitored sensor after the warm-ups to calibrate its thresholds on
MIN_VALID = 10


def valid_samples(model: Model, S: np.ndarray, name: str, use: np.ndarray | None = None
                  ) -> np.ndarray:
    """Where monitored sensor ``name`` reads a valid value (finite, inside its range) in ``S``;
    with ``use``, raises a DataError naming the sensor when fewer than :data:`MIN_VALID` of the
    ``use`` samples are valid (nothing to calibrate its thresholds on)."""
    spec = model.config[name]
    x = S[:, model.config.index(name)]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(x) & (x >= spec.lo) & (x <= spec.hi)
    if use is not None and int((ok & use).sum()) < MIN_VALID:
        raise DataError(
            f"validation data: {name} is missing or outside its range [{spec.lo:g}, "
            f"{spec.hi:g}] {spec.unit} in all but {int((ok & use).sum())} sample(s) after the "
            f"warm-ups; at least {MIN_VALID} valid ones are needed to calibrate its thresholds")
    return ok
