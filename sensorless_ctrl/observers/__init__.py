"""Observers (velocity estimators), registered by name in :data:`OBSERVERS`."""

from sensorless_ctrl.observers.base import OBSERVERS, Observer, observer_label
from sensorless_ctrl.observers.estimators import (
    DirtyDerivative,
    FiniteDifference,
    HighGainObserver,
    TrueState,
    VelocitySensor,
)
from sensorless_ctrl.observers.filtering import FilteringDifferentiator
from sensorless_ctrl.observers.homogeneous import DiscreteHomogeneousDifferentiator
from sensorless_ctrl.observers.levant import ArbitraryOrderDifferentiator, LevantDifferentiator
from sensorless_ctrl.observers.ore import OptimalRobustExactDifferentiator

__all__ = [
    "OBSERVERS",
    "ArbitraryOrderDifferentiator",
    "DirtyDerivative",
    "DiscreteHomogeneousDifferentiator",
    "FilteringDifferentiator",
    "FiniteDifference",
    "HighGainObserver",
    "LevantDifferentiator",
    "Observer",
    "OptimalRobustExactDifferentiator",
    "TrueState",
    "VelocitySensor",
    "observer_label",
]
