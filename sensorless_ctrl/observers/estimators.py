"""Baseline velocity estimators, so that the differentiator is compared, not assumed good.

All take the position measurement y at the sample time Ts:

* ``finite_difference``: v̂ = (y_k ⊖ y_{k−1}) / Ts.
* ``dirty_derivative``: the filtered difference ω s / (s + ω), discretized by
  backward Euler: x_k = x_{k−1} + (Ts ω / (1 + Ts ω)) (y_k ⊖ x_{k−1}), v̂ = ω (y_k ⊖ x_k).
* ``high_gain``: the linear high-gain observer
  x̂1' = x̂2 + (α1/ε)(y − x̂1), x̂2' = (α2/ε²)(y − x̂1), discretized by backward
  Euler (unconditionally stable, whatever ε Ts).
* ``velocity_sensor``: q̂ = y, v̂ = the (noisy) velocity sensor.
* ``true_state``: the plant's true state (an oracle, for reference runs).
"""

from __future__ import annotations

from typing import Any, ClassVar

from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.backend import Backend, Measurement
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.robot import Robot

__all__ = [
    "DirtyDerivative",
    "FiniteDifference",
    "HighGainObserver",
    "TrueState",
    "VelocitySensor",
]


@OBSERVERS.register("finite_difference")
class FiniteDifference(Observer):
    """Backward finite difference of the position measurement."""

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        y = meas.position
        return y, y, ops.zeros(self.n)

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        y = meas.position
        return y, y, ops.difference(state, y) / self.dt_s


@OBSERVERS.register("dirty_derivative")
class DirtyDerivative(Observer):
    """First-order filtered ("dirty") derivative with cut-off ``cutoff_rad_s``.

    Args:
        robot: The observed robot.
        dt_s: Sample time [s].
        cutoff_rad_s: Filter bandwidth ω [rad/s].
    """

    def __init__(self, robot: Robot, dt_s: float, cutoff_rad_s: float = 100.0) -> None:
        super().__init__(robot, dt_s)
        self.cutoff_rad_s = positive_scalar("cutoff_rad_s", cutoff_rad_s)
        w = self.cutoff_rad_s * self.dt_s
        self._gain = w / (1.0 + w)

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        y = meas.position
        return y, y, ops.zeros(self.n)

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        y = meas.position
        x = ops.integrate(state, self._gain * ops.difference(state, y))
        return x, y, self.cutoff_rad_s * ops.difference(x, y)

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "cutoff_rad_s": self.cutoff_rad_s}


@OBSERVERS.register("high_gain")
class HighGainObserver(Observer):
    """Linear high-gain observer (double integrator model), backward Euler.

    Args:
        robot: The observed robot.
        dt_s: Sample time [s].
        epsilon_s: ε [s]; the observer's poles are at the roots of s² + α1 s/ε + α2/ε².
        alpha1: α1 (> 0).
        alpha2: α2 (> 0).
    """

    def __init__(
        self, robot: Robot, dt_s: float, epsilon_s: float = 0.01, alpha1: float = 2.0, alpha2: float = 1.0
    ) -> None:
        super().__init__(robot, dt_s)
        self.epsilon_s = positive_scalar("epsilon_s", epsilon_s)
        self.alpha1 = positive_scalar("alpha1", alpha1)
        self.alpha2 = positive_scalar("alpha2", alpha2)
        ts = self.dt_s
        self._a = ts * self.alpha1 / self.epsilon_s
        self._b = ts * self.alpha2 / self.epsilon_s**2
        self._den = 1.0 + self._a + ts * self._b

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        x1 = meas.position
        x2 = ops.zeros(self.n)
        return (x1, x2), x1, x2

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        x1, x2 = state
        ts = self.dt_s
        d = ops.difference(x1, meas.position)
        delta1 = (ts * x2 + (self._a + ts * self._b) * d) / self._den
        x2n = x2 + self._b * (d - delta1)
        x1n = ops.integrate(x1, delta1)
        return (x1n, x2n), x1n, x2n

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "epsilon_s": self.epsilon_s, "alpha1": self.alpha1, "alpha2": self.alpha2}


@OBSERVERS.register("velocity_sensor")
class VelocitySensor(Observer):
    """Measured position and measured (noisy) velocity, used as they are."""

    reads: ClassVar[frozenset[str]] = frozenset({"position", "velocity_sensor"})

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        return None, meas.position, meas.velocity

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        return None, meas.position, meas.velocity


@OBSERVERS.register("true_state")
class TrueState(Observer):
    """The plant's true position and velocity (an oracle)."""

    reads: ClassVar[frozenset[str]] = frozenset({"position", "truth"})

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        return None, meas.true_q, meas.true_v

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        return None, meas.true_q, meas.true_v
