"""The SFDIA scheme: residual bank, approximation bank, residual filters, decision logic and
accommodation switch, over one compiled time step (``Scheme.step`` streaming, ``Scheme.run`` batch)."""

from sfdia.scheme.model import Feature, Model, Thresholds
from sfdia.scheme.runtime import Scheme, StepStatus
from sfdia.scheme.settings import SchemeSettings
from sfdia.scheme.trace import SchemeTrace

__all__ = ["Feature", "Model", "Scheme", "SchemeSettings", "SchemeTrace", "StepStatus", "Thresholds"]
