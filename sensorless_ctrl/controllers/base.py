"""The controller contract: joint torques from the estimated state and the reference.

A controller owns its model of the robot (a :class:`~sensorless_ctrl.robot.Robot`,
nominal by default): it never sees the plant's. Like observers it is a pure
function of a state that the simulation loop keeps.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.registry import Registry
from sensorless_ctrl.robot import Robot

__all__ = ["CONTROLLERS", "Controller"]

#: Registry of controllers by name.
CONTROLLERS: Registry[Controller] = Registry("controller")


class Controller(ABC):
    """Base class of controllers.

    Args:
        model: The controller's own robot model (it never sees the plant's).
        dt_s: Sample time Ts [s] at which :meth:`update` is called.
        saturate: Clip the commanded torque at the model's effort limits.
    """

    registered_name: ClassVar[str] = ""

    def __init__(self, model: Robot, dt_s: float, saturate: bool = False) -> None:
        self.model = model
        self.pin_model = model.model
        self.data = model.model.createData()
        self.dt_s = positive_scalar("dt_s", dt_s)
        self.n = model.nv
        self.saturate = bool(saturate)
        self._limit = model.effort_limit

    def initial_state(self, q_hat: np.ndarray, v_hat: np.ndarray) -> Any:
        """The controller's internal state at the first sample (default: none)."""
        return None

    @abstractmethod
    def update(
        self,
        state: Any,
        t_s: float,
        q_hat: np.ndarray,
        v_hat: np.ndarray,
        qd: np.ndarray,
        dqd: np.ndarray,
        ddqd: np.ndarray,
    ) -> tuple[Any, np.ndarray]:
        """One control sample.

        Args:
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

    def error(self, q_hat: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Tracking error e = qd ⊖ q̂ [nv] (a plain difference unless a joint is continuous)."""
        return qd - q_hat if self.model.is_vector_space else self.model.difference(q_hat, qd)

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """M̂(q) a + Ĉ(q, v) v + ĝ(q) of the controller's model [N·m] (one RNEA)."""
        return pin.rnea(self.pin_model, self.data, q, v, a)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """ĝ(q) of the controller's model [N·m]."""
        return pin.computeGeneralizedGravity(self.pin_model, self.data, q)

    def clip(self, tau: np.ndarray) -> np.ndarray:
        """The torque clipped at the effort limits when :attr:`saturate` is set."""
        if self.saturate:
            return np.clip(tau, -self._limit, self._limit)
        return tau

    def describe(self) -> dict[str, Any]:
        """Parameters, for reports."""
        return {"name": self.registered_name}
