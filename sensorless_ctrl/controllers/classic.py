"""Classical baselines: PD plus gravity, computed torque with PD, first-order sliding mode.

Errors are e = qd ⊖ q̂ and ė = q̇d − q̂̇. The model terms come from the
controller's own robot model, evaluated at the estimated state; one RNEA call
gives M̂(q̂) a + Ĉ(q̂, q̂̇) q̂̇ + ĝ(q̂).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sensorless_ctrl._validate import per_joint, positive_scalar
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.gains import scaled_defaults
from sensorless_ctrl.robot import Robot

__all__ = ["ComputedTorque", "PDGravity", "SlidingModeBoundaryLayer"]


@CONTROLLERS.register("pd_gravity")
class PDGravity(Controller):
    """τ = Kp e + Kd ė + ĝ(q̂).

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        kp: Stiffness per joint [N·m/rad]. Default: ωn² times the diagonal of
            M̂ at the model's rest posture (so that every joint gets the same bandwidth).
        kd: Damping per joint [N·m·s/rad]. Default: 2 ζ ωn times that diagonal.
        omega_n: ωn [rad/s] used for the default gains.
        zeta: ζ used for the default gains.
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        kp: float | tuple[float, ...] | None = None,
        kd: float | tuple[float, ...] | None = None,
        omega_n: float = 20.0,
        zeta: float = 1.0,
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        self.omega_n = positive_scalar("omega_n", omega_n)
        self.zeta = positive_scalar("zeta", zeta)
        diag = np.diag(self.ops.mass(robot.q_rest)).copy()
        self.kp = per_joint("kp", self.omega_n**2 * diag if kp is None else kp, self.n)
        self.kd = per_joint("kd", 2 * self.zeta * self.omega_n * diag if kd is None else kd, self.n)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        tau = self.kp * ops.difference(q_hat, qd) + self.kd * (dqd - v_hat) + ops.gravity(q_hat)
        return None, self.clip(ops, tau)

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "kp": self.kp.tolist(), "kd": self.kd.tolist()}


@CONTROLLERS.register("computed_torque")
class ComputedTorque(Controller):
    """τ = M̂(q̂)(q̈d + Kd ė + Kp e) + Ĉ(q̂, q̂̇) q̂̇ + ĝ(q̂).

    With the exact model and the true state, the error obeys ë + Kd ė + Kp e = 0.

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        kp: Kp per joint [1/s²]. Left out with kd: the model-scaled ones a scenario file gives
            (:func:`~sensorless_ctrl.gains.scaled_defaults`; 100 on the Catalyst), else 100.
        kd: Kd per joint [1/s] (as kp; 20 when kp alone is given).
        saturate: Clip the torque at the model's effort limits.
    """

    scaled_defaults: ClassVar[Mapping[str, str]] = {"kp": "kp", "kd": "kd"}

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        kp: float | tuple[float, ...] | None = None,
        kd: float | tuple[float, ...] | None = None,
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        scaled = scaled_defaults(robot, self) if kp is None and kd is None else {}
        self.kp = per_joint("kp", scaled.get("kp", 100.0) if kp is None else kp, self.n)
        self.kd = per_joint("kd", scaled.get("kd", 20.0) if kd is None else kd, self.n)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        a = ddqd + self.kd * (dqd - v_hat) + self.kp * ops.difference(q_hat, qd)
        return None, self.clip(ops, ops.rnea(q_hat, v_hat, a))

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "kp": self.kp.tolist(), "kd": self.kd.tolist()}


@CONTROLLERS.register("smc")
class SlidingModeBoundaryLayer(Controller):
    """First-order sliding mode with a boundary layer.

    s = ė + Λ e,  τ = M̂(q̂)(q̈d + Λ ė + k sat(s / φ)) + Ĉ q̂̇ + ĝ.

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        lam: Λ per joint [1/s].
        k: Switching gain per joint [rad/s²].
        phi: Boundary-layer width per joint [rad/s].
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        lam: float | tuple[float, ...] = 5.0,
        k: float | tuple[float, ...] = 30.0,
        phi: float | tuple[float, ...] = 0.05,
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        self.lam = per_joint("lam", lam, self.n)
        self.k = per_joint("k", k, self.n)
        self.phi = per_joint("phi", phi, self.n)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        edot = dqd - v_hat
        s = edot + self.lam * ops.difference(q_hat, qd)
        a = ddqd + self.lam * edot + self.k * ops.clip(s / self.phi, -1.0, 1.0)
        return None, self.clip(ops, ops.rnea(q_hat, v_hat, a))

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "lam": self.lam.tolist(), "k": self.k.tolist(), "phi": self.phi.tolist()}
