"""Cross-fitted calibration: thresholds from residuals of recordings no model saw.

A threshold calibrated on a few validation recordings bounds *their* nominal residuals; the next
engine or trip brings a bias of its own (another vehicle's sensor offsets, a trip in conditions
the others lacked) that a handful of recordings does not sample (docs/real-data.md,
"Leave-trips-out"). Cross-fitting uses every recording for calibration without calibrating on
residuals of data a model was fitted on: the recordings (training and validation logs alike) are
dealt into K groups; for each group a model is trained on the other groups only, and the group's
recordings are replayed by that model. The pooled out-of-fold residuals — each recording scored
by a model that never saw it, as the next trip will be — calibrate the final model's thresholds
(:func:`sfdia.training.tune.tune` with ``recording_models``). The final model itself is trained
as usual; its inner models differ from it only in the recordings left out, so their out-of-fold
residuals are, if anything, larger than its own on a new recording (a conservative calibration).

This is the calibration step of cross-conformal prediction (Vovk 2015; Barber et al. 2021,
"jackknife+"), here with the scheme's own threshold rule (a margin on the peak and the
extreme-value floor) in place of a quantile.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from sfdia.errors import ConfigError
from sfdia.io.table import Table
from sfdia.scheme.model import Model
from sfdia.training.nominal import recording_ranges

T = TypeVar("T")


def deal(items: Sequence[T], k: int, seed: int, kind: Callable[[T], str] | None = None
         ) -> list[list[T]]:
    """``items`` dealt into ``k`` groups: within each ``kind`` (default: one kind) shuffled by
    ``seed`` and dealt round-robin, so every group holds a mix of kinds (drives and idles, hot and
    cold starts); each group keeps the items' own order."""
    items = list(items)
    if not 2 <= k <= len(items):
        raise ConfigError(f"cross-fitting needs 2 to {len(items)} groups for {len(items)} "
                          f"recordings, got {k}")
    rng = np.random.default_rng(seed)
    kinds: dict[str, list[int]] = {}
    for i, it in enumerate(items):
        kinds.setdefault(kind(it) if kind else "", []).append(i)
    groups: list[list[int]] = [[] for _ in range(k)]
    pos = 0
    for kd in sorted(kinds):
        for i in rng.permutation(kinds[kd]):
            groups[pos % k].append(int(i))
            pos += 1
    return [[items[i] for i in sorted(g)] for g in groups]


@dataclass
class CrossFit(Generic[T]):
    """The groups, each group's model (trained without it) and, in :attr:`order`, every
    recording with the model that replays it (:attr:`recording_models`, for ``tune``)."""

    groups: list[list[T]]
    models: list[Model]

    @property
    def order(self) -> list[T]:
        """The recordings group after group: the order of the validation table to calibrate on."""
        return [it for g in self.groups for it in g]

    @property
    def recording_models(self) -> list[Model]:
        """One model per recording of :attr:`order`."""
        return [m for g, m in zip(self.groups, self.models, strict=True) for _ in g]


def cross_fit(items: Sequence[T], k: int, fit: Callable[[list[T], list[T]], Model], *,
              seed: int = 0, kind: Callable[[T], str] | None = None) -> CrossFit[T]:
    """Deal ``items`` into ``k`` groups (:func:`deal`) and train one model per group with
    ``fit(others, group)`` — ``others`` the items of every other group, to train (and select)
    on; ``group`` the held-out items, only for the caller's bookkeeping."""
    items = list(items)
    idx = deal(range(len(items)), k, seed, (lambda i: kind(items[i])) if kind else None)
    groups = [[items[i] for i in g] for g in idx]
    models = []
    for g, held in zip(groups, idx, strict=True):
        models.append(fit([it for i, it in enumerate(items) if i not in set(held)], g))
    return CrossFit(groups, models)


def models_by_recording(table: Table, part_models: Sequence[Model]) -> list[Model]:
    """One model per recording of ``table`` (:func:`~sfdia.training.nominal.recording_ranges`,
    which also splits a file at an engine restart after a soak) from one model per joined file
    (``meta["parts"]`` of :func:`sfdia.io.load.load_many`, in order; one file: one part)."""
    parts = table.meta.get("parts") or []
    if not parts:
        parts = [{"start_s": float(table.t[0]), "end_s": float(table.t[-1])}]
    if len(parts) != len(part_models):
        raise ConfigError(f"cross-fitting: {len(part_models)} models for {len(parts)} files")
    t = table.t
    out = []
    for a, _b in recording_ranges(table):
        at = next((i for i, p in enumerate(parts)
                   if float(p["start_s"]) - 1e-9 <= t[a] <= float(p["end_s"]) + 1e-9), None)
        if at is None:  # pragma: no cover - recording_ranges cuts inside the parts
            raise ConfigError(f"cross-fitting: a recording at t = {t[a]:g} s lies in no file")
        out.append(part_models[at])
    return out
