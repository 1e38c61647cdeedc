"""Slotine–Li: the passivity-based adaptive-robotics baseline, here with the controller's fixed model.

With e = q_d ⊖ q̂, ė = q̇_d − q̂̇, the reference velocity q̇_r = q̇_d + Λ e and the sliding
variable s = q̇_r − q̂̇ = ė + Λ e (Slotine and Li 1987; Siciliano et al., *Robotics*, §8.5.3):

    τ = M̂(q̂) q̈_r + Ĉ(q̂, q̂̇) q̇_r + ĝ(q̂) + K_D s,    q̈_r = q̈_d + Λ ė.

On the exact model, V = ½ sᵀ M s + eᵀ Λ K_D e gives V̇ = −ėᵀ K_D ė − eᵀ Λ K_D Λ e: the property
Ṁ − 2C skew-symmetric is what the proof uses, so C must be the Christoffel-symbol Coriolis matrix
(``ops.coriolis``, Pinocchio's ``computeCoriolisMatrix``), not any factorisation of C q̇.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl._validate import per_joint, positive_scalar
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.robot import Robot

__all__ = ["SlotineLi"]


@CONTROLLERS.register("slotine_li")
class SlotineLi(Controller):
    """Slotine–Li passivity-based control: τ = M̂ q̈_r + Ĉ q̇_r + ĝ + K_D s.

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        lam: Λ per joint [1/s] (the slope of s = ė + Λ e).
        kd: K_D per joint [N·m·s/rad]. Default: ``bandwidth`` times the diagonal of M̂ at the
            model's rest posture (the same bandwidth on every joint of any arm).
        bandwidth: The default K_D's bandwidth [1/s].
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        lam: float | tuple[float, ...] = 10.0,
        kd: float | tuple[float, ...] | None = None,
        bandwidth: float = 40.0,
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        self.lam = per_joint("lam", lam, self.n)
        self.bandwidth = positive_scalar("bandwidth", bandwidth)
        diag = np.diag(self.ops.mass(robot.q_rest)).copy()
        self.kd = per_joint("kd", self.bandwidth * diag if kd is None else kd, self.n)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        e, edot = ops.difference(q_hat, qd), dqd - v_hat
        dqr, ddqr = dqd + self.lam * e, ddqd + self.lam * edot
        s = edot + self.lam * e
        tau = ops.mass(q_hat) @ ddqr + ops.coriolis(q_hat, v_hat) @ dqr + ops.gravity(q_hat) + self.kd * s
        return None, self.clip(ops, tau)

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "lam": self.lam.tolist(), "kd": self.kd.tolist()}
