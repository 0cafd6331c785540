"""sfdia: real-time sensor failure detection, isolation and accommodation for engines.

The data flow follows the package layout::

    signals -> io -> faults -> nets -> scheme -> training / evaluation -> cli
                                     plant/ and realtime/ use scheme
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
