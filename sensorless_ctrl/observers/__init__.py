"""Observers (velocity estimators), registered by name in :data:`OBSERVERS`."""

from sensorless_ctrl.observers.base import OBSERVERS, Observer, observer_label
from sensorless_ctrl.observers.estimators import (
    DirtyDerivative,
    FiniteDifference,
    HighGainObserver,
    TrueState,
    VelocitySensor,
)
from sensorless_ctrl.observers.levant import ArbitraryOrderDifferentiator, LevantDifferentiator

__all__ = [
    "OBSERVERS",
    "ArbitraryOrderDifferentiator",
    "DirtyDerivative",
    "FiniteDifference",
    "HighGainObserver",
    "LevantDifferentiator",
    "Observer",
    "TrueState",
    "VelocitySensor",
    "observer_label",
]
