"""The controller contract: joint torques from the estimated state and the reference.

A controller owns its model of the robot (a :class:`~sensorless_ctrl.robot.Robot`,
nominal by default): it never sees the plant's. Like observers it is a pure
function of a state that the simulation loop keeps, written once on the backend ``ops``
(:mod:`sensorless_ctrl.backend`), whose model operations (``ops.rnea``, ``ops.mass``, ...)
are those of the controller's own model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sensorless_ctrl._validate import boolean, positive_scalar
from sensorless_ctrl.backend import Backend, NumpyBackend
from sensorless_ctrl.registry import Registry
from sensorless_ctrl.robot import Robot

__all__ = ["CONTROLLERS", "Controller"]

#: Registry of controllers by name.
CONTROLLERS: Registry[Controller] = Registry("controller")


class Controller(ABC):
    """Base class of controllers.

    Args:
        robot: The controller's own robot model (it never sees the plant's).
        dt_s: Sample time Ts [s] at which :meth:`update` is called.
        saturate: Clip the commanded torque at the model's effort limits.

    Attributes:
        ops: The numeric backend bound to ``robot``, for evaluating the law by hand.
    """

    registered_name: ClassVar[str] = ""
    #: The parameters that are model-scaled when all of them are left out, each with the field of
    #: :class:`~sensorless_ctrl.gains.ScaledGains` it takes (see :mod:`sensorless_ctrl.gains`).
    scaled_defaults: ClassVar[Mapping[str, str]] = {}

    def __init__(self, robot: Robot, dt_s: float, saturate: bool = False) -> None:
        self.robot = robot
        self.dt_s = positive_scalar("dt_s", dt_s)
        self.n = robot.nv
        self.saturate = boolean("saturate", saturate)
        limit = robot.effort_limit
        self._limit = np.where(np.isfinite(limit), limit, 1e300)
        self.ops = NumpyBackend(robot)

    @property
    def model(self) -> Robot:
        """The controller's robot (the name it had before ``robot``, which observers use too)."""
        return self.robot

    def initial_state(self, ops: Backend, q_hat: Any, v_hat: Any) -> Any:
        """The controller's internal state at the first sample (default: none)."""
        return None

    @abstractmethod
    def update(
        self,
        ops: Backend,
        state: Any,
        t_s: Any,
        q_hat: Any,
        v_hat: Any,
        qd: Any,
        dqd: Any,
        ddqd: Any,
    ) -> tuple[Any, Any]:
        """One control sample.

        Args:
            ops: The backend to compute with (its model is the controller's).
            state: The state returned by the previous call (or :meth:`initial_state`).
            t_s: Time [s].
            q_hat: Estimated configuration [nq].
            v_hat: Estimated joint velocity (nv) [rad/s].
            qd: Reference configuration [nq].
            dqd: Reference velocity (nv) [rad/s].
            ddqd: Reference acceleration (nv) [rad/s²].

        Returns:
            (new state, torque (nv) [N·m]).
        """

    def clip(self, ops: Backend, tau: Any) -> Any:
        """The torque clipped at the effort limits when :attr:`saturate` is set."""
        if self.saturate:
            return ops.clip(tau, -self._limit, self._limit)
        return tau

    def describe(self) -> dict[str, Any]:
        """Parameters, for reports."""
        return {"name": self.registered_name}
