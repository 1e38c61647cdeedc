"""Joint-space references given directly (no inverse kinematics)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sensorless_ctrl._validate import per_joint
from sensorless_ctrl.references.base import JointSamples
from sensorless_ctrl.robot import Robot

__all__ = ["FunctionReference", "SinusoidalJointReference"]


@dataclass(frozen=True, eq=False)
class FunctionReference:
    """A reference from three vectorized functions of time.

    Attributes:
        robot: The robot the reference is for.
        theta: t [N] → joint coordinates [N, nv] (angles, unwrapped).
        dtheta: t → velocities [N, nv].
        ddtheta: t → accelerations [N, nv].
    """

    robot: Robot
    theta: Callable[[np.ndarray], np.ndarray]
    dtheta: Callable[[np.ndarray], np.ndarray]
    ddtheta: Callable[[np.ndarray], np.ndarray]

    def sample(self, t_s: np.ndarray) -> JointSamples:
        """Reference at the times ``t_s``."""
        t = np.asarray(t_s, dtype=float)
        theta = np.asarray(self.theta(t), dtype=float).reshape(t.size, self.robot.nv)
        return JointSamples(
            t_s=t,
            q=self.robot.from_coordinates(theta).reshape(t.size, self.robot.nq),
            v=np.asarray(self.dtheta(t), dtype=float).reshape(t.size, self.robot.nv),
            a=np.asarray(self.ddtheta(t), dtype=float).reshape(t.size, self.robot.nv),
        )


class SinusoidalJointReference(FunctionReference):
    """θd(t) = θ0 + A sin(ω t), per joint.

    Args:
        robot: The robot.
        center: θ0 per joint [rad].
        amplitude: A per joint [rad].
        omega_rad_s: ω per joint [rad/s].
    """

    def __init__(
        self,
        robot: Robot,
        center: np.ndarray,
        amplitude: float | np.ndarray = 0.1,
        omega_rad_s: float | np.ndarray = 1.0,
    ) -> None:
        c = np.asarray(center, dtype=float)
        a = per_joint("amplitude", amplitude, robot.nv, positive=False)
        w = per_joint("omega_rad_s", omega_rad_s, robot.nv)
        super().__init__(
            robot,
            lambda t: c + a * np.sin(np.outer(t, w)),
            lambda t: a * w * np.cos(np.outer(t, w)),
            lambda t: -a * w * w * np.sin(np.outer(t, w)),
        )
