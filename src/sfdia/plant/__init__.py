"""The built-in engine: a heavy-duty diesel "digital twin" with its controller, cycles and sensors.

Blocks (``docs/plant.md``):

* :mod:`~sfdia.plant.core` — the Wahlström–Eriksson mean-value model (air path, torque), compiled;
* :mod:`~sfdia.plant.addons` — thermal and fluid circuits (boost temperature, coolant, oil, oil and
  fuel pressure, inlet air), dynamometer, injection-timing effect;
* :mod:`~sfdia.plant.ems` — the engine controller fed the (validated) sensor vector;
* :mod:`~sfdia.plant.sensors` — lag, noise, calibration offsets, J1939 quantisation;
* :mod:`~sfdia.plant.emissions` — empirical NOx / CO / HC / CO2 proxies;
* :mod:`~sfdia.plant.cycles` — WHTC and seeded training / validation cycles;
* :mod:`~sfdia.plant.variants` — aging, fouling, pump wear, production spread;
* :mod:`~sfdia.plant.simulator` — :class:`EngineSimulator` (step by step) and :func:`simulate`.

The compiled kernels keep IEEE floating point (no ``fastmath``): with fast-math flags, LLVM may
reassociate sums differently depending on how a kernel was built (compiled now, with its callees
inlined, or loaded from numba's on-disk cache), so the same run gave results differing in their
last bits between a process that had just compiled the plant and one that loaded it: a sweep's
in-process run and its Dask workers disagreed (``docs/fleet.md``). Strict IEEE costs ~5 % here.
"""

from __future__ import annotations

from pathlib import Path as _Path

from sfdia import _jitcache

# the plant's kernels bake in constants and callees from sibling modules (sfdia._jitcache)
_jitcache.check([_Path(__file__).resolve().parent], "sfdia_plant_sources.sha256")

from sfdia.plant.cycles import CYCLES, Cycle, make_cycle  # noqa: E402
from sfdia.plant.sensors import SENSOR_NAMES, SENSOR_UNITS  # noqa: E402
from sfdia.plant.simulator import EngineSimulator, run_open_loop, simulate, summarize  # noqa: E402
from sfdia.plant.variants import VARIANTS, Variant, resolve_variant  # noqa: E402

__all__ = [
    "CYCLES", "SENSOR_NAMES", "SENSOR_UNITS", "VARIANTS", "Cycle", "EngineSimulator", "Variant",
    "make_cycle", "resolve_variant", "run_open_loop", "simulate", "summarize",
]
