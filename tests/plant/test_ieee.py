"""The plant's compiled kernels keep IEEE floating point: with numba's ``fastmath`` the same run
gave results differing in their last bits between a process that had just compiled the plant and
one that loaded it from numba's cache (a sweep in process vs its Dask workers, docs/fleet.md)."""

from __future__ import annotations

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import sfdia.plant


def test_no_plant_kernel_is_compiled_with_fastmath():
    kernels = {}
    for mod in pkgutil.iter_modules(sfdia.plant.__path__):
        m = importlib.import_module(f"sfdia.plant.{mod.name}")
        for name, obj in vars(m).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == m.__name__:
                kernels[f"{m.__name__}.{name}"] = obj.targetoptions
    assert len(kernels) >= 20  # the plant's kernels were found (core, addons, ems, ...)
    assert "sfdia.plant.integrate.run_samples" in kernels
    fast = sorted(k for k, opts in kernels.items() if opts.get("fastmath"))
    assert fast == []
