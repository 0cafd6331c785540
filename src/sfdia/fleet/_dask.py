"""Pieces that import :mod:`distributed` (only loaded when a cluster is used)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin


class WarmupPlugin(WorkerPlugin):
    """Runs ``fn`` once on every worker as it starts (and on those that join later): loading the
    compiled numba kernels from their cache before the first task needs them. Best effort: a
    warm-up that fails leaves the worker as it is (the first task pays the loading instead)."""

    idempotent = True

    def __init__(self, fn: Callable[[], None]) -> None:
        self.fn = fn

    def setup(self, worker: Any) -> None:
        with contextlib.suppress(Exception):
            self.fn()
