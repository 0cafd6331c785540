"""sfdia: real-time sensor failure detection, isolation and accommodation for engines.

The packages stand in layers, each importing only those below it (``docs/architecture.md``,
checked by ``tests/test_layers.py``)::

    cli -> demo -> obd, fleet -> realtime, evaluation -> plant, training
        -> j1939, scheme -> io -> faults, nets -> signals -> electrical -> errors
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
