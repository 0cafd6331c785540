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
from collections.abc import Sequence
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError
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


def _leaf_parts(meta: dict, offset_s: float = 0.0) -> list[tuple[dict, float]]:
    """The recordings of ``meta["parts"]`` as (part, offset of the table it sits in), a part
    that is itself joined recordings (a population's file among other files) split into its
    own parts: every engine run is a recording, however the files were joined."""
    out: list[tuple[dict, float]] = []
    for p in meta.get("parts") or []:
        inner = _leaf_parts(p.get("meta") or {}, offset_s + float(p.get("offset_s", 0.0)))
        out += inner or [(p, offset_s)]
    return out


def _flat_parts(meta: dict) -> list[tuple[float, float]]:
    """(start, end) times of the recordings of ``meta["parts"]`` (:func:`_leaf_parts`)."""
    return [(float(p["start_s"]) + off, float(p["end_s"]) + off) for p, off in _leaf_parts(meta)]


def start_counts(table: Table) -> dict[str, int]:
    """How many recordings of ``table`` start hot, cold or warm (a restart after a stop), as the
    built-in engine's populations record it (each run's ``population_run.start``); empty for
    recordings that do not say (real logs). A calibration decided by its rarest start should
    say how many of it it saw."""
    out: dict[str, int] = {}
    metas = [p.get("meta") or {} for p, _ in _leaf_parts(table.meta)] or [table.meta]
    for meta in metas:
        start = (meta.get("population_run") or {}).get("start")
        if isinstance(start, str):
            out[start] = out.get(start, 0) + 1
    return out


def recording_ranges(table: Table) -> list[tuple[int, int]]:
    """[start, stop) sample ranges of the recordings joined in ``table`` (one if not joined),
    each split again where the engine restarts after a soak (:func:`engine_starts`)."""
    t = table.t
    parts = _flat_parts(table.meta)
    if not parts:
        out = [(0, len(t))]
    else:
        out = []
        for start, end in parts:
            a = int(np.searchsorted(t, start - 1e-9))
            b = int(np.searchsorted(t, end + 1e-9))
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


def per_recording(model: Model, recording_models: Sequence[Model] | None,
                  n_recordings: int) -> list[Model]:
    """The model that replays each of ``n_recordings`` validation recordings: ``model`` for every
    one, or the given ones (cross-fitting), which must be as many as the recordings and share
    ``model``'s sensors and monitored sensors (their residuals are pooled column by column)."""
    if recording_models is None:
        return [model] * n_recordings
    models = list(recording_models)
    if len(models) != n_recordings:
        raise ConfigError(f"cross-fitting: {len(models)} models for {n_recordings} validation "
                          "recordings; give one model per recording, in order")
    for m in models:
        if m.config.names != model.config.names or m.monitored != model.monitored:
            raise ConfigError("cross-fitting: a recording's model has other sensors "
                              f"({', '.join(m.config.names)}; monitored {', '.join(m.monitored)}) "
                              f"than the model calibrated ({', '.join(model.config.names)}; "
                              f"monitored {', '.join(model.monitored)})")
    return models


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


#: the stuck-at check (sfdia.scheme.kernel, step 5): a reading unchanged for at least this long …
STUCK_MIN_S = 2.0
#: … while the estimate moved over at least this fraction of the sensor's T_slow, or …
STUCK_MOVE_FLOOR = 0.5
#: … this margin over the most the estimate moved during any healthy flat stretch of the
#: validation data at least that long (a coarsely quantised reading stays flat for minutes)
STUCK_MARGIN = 1.5


def flat_runs(t: np.ndarray, x: np.ndarray, g: np.ndarray, ranges: list[tuple[int, int]]
              ) -> list[tuple[float, float]]:
    """(duration s, range of ``g``) of every run of two or more consecutive valid samples of one
    reading ``x`` with exactly the same value, within each recording of ``ranges``. The duration
    runs from the run's first sample to its last, as the compiled step counts it; a NaN (invalid)
    reading ends a run."""
    out = []
    for a, b in ranges:
        k = a
        while k < b:
            j = k + 1
            if np.isfinite(x[k]):
                while j < b and x[j] == x[k]:
                    j += 1
                if j - k >= 2:
                    gg = g[k:j]
                    gg = gg[np.isfinite(gg)]
                    out.append((float(t[j - 1] - t[k]),
                                float(gg.max() - gg.min()) if gg.size else 0.0))
            k = j
    return out


def stuck_levels(t: np.ndarray, x: np.ndarray, g: np.ndarray, ranges: list[tuple[int, int]],
                 T_slow: float, rate_hz: float) -> tuple[tuple[float, float], dict[str, Any]]:
    """The stuck-at check of one monitored sensor, calibrated on its healthy validation readings
    ``x`` with the residual-bank estimates ``g`` (invalid readings as NaN): ``(stuck_s,
    stuck_move)`` and a report row.

    stuck_s = max(:data:`STUCK_MIN_S`, two samples); stuck_move = max(:data:`STUCK_MOVE_FLOOR`
    × T_slow, :data:`STUCK_MARGIN` × the largest range of the estimate over a healthy flat run
    of at least stuck_s): the check never fires on these data, and where healthy readings never
    repeat (a noisy analogue signal) a frozen one is caught once the estimate moved half a
    threshold, well before its residual reaches T_slow."""
    stuck_s = max(STUCK_MIN_S, 2.0 / rate_hz)
    runs = flat_runs(t, x, g, ranges)
    long = [r for d, r in runs if d >= stuck_s - 1e-9]
    worst = max(long, default=0.0)
    move = max(STUCK_MOVE_FLOOR * T_slow, STUCK_MARGIN * worst)
    return (stuck_s, move), {
        "stuck_s": stuck_s, "stuck_move": move, "flat_runs": len(runs),
        "flat_runs_long": len(long), "longest_flat_s": max((d for d, _ in runs), default=0.0),
        "flat_max_move": worst}
