"""Task-space control of the tool's position: operational-space inverse dynamics and a task-space super-twisting law.

Both track the tool frame's position p(q) [m] (the paths are 3D positions). The task reference is
the forward kinematics of the joint reference, which is the inverse kinematics of the path:

    p_d = p(q_d),   ṗ_d = J(q_d) q̇_d,   p̈_d = J(q_d) q̈_d + J̇(q_d, q̇_d) q̇_d,

with J the tool's positional Jacobian [3 × nv] (world-aligned). The joints are driven in the
operational space of Khatib (1987): with Λ⁻¹ = J M⁻¹ Jᵀ and a posture acceleration
a₀ = q̈_d + K_d,0 (q̇_d − q̂̇) + K_p,0 (q_d ⊖ q̂) (tracked in the task's null space, which is what a
redundant arm needs; the joint reference is a posture consistent with the path),

    τ = M̂ a₀ + ĥ + Jᵀ Λ (a_x − J̇ q̂̇ − J a₀),

which gives, on the exact model, p̈ = a_x and, orthogonally to the task (in the metric of M),
q̈ = a₀. Λ⁻¹ is damped by ε tr(Λ⁻¹)/3 (``damping`` = ε, 1e-6 by default), so that an arm at a
singularity, or with fewer than three joints, stays defined: the task is then tracked in the
directions the arm can move in.

* :class:`OperationalSpace`: a_x = p̈_d + K_d (ṗ_d − ṗ̂) + K_p (p_d − p̂), a PD in task space.
* :class:`TaskSpaceSuperTwisting`: the paper's law (SPEC §4) with its sliding surface on the tool's
  position error e_x = p_d − p̂: σ = c e_x + ė_x [m/s] and
  a_x = p̈_d + c ė_x + a |σ|^(1/2) sign σ + w, w⁺ = w + Ts b sign σ (the state w [3]).

Everything comes from the controller's own model at the estimated state: the laws run sensorless
with any velocity observer, and compile and export like every law.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl._validate import per_joint, positive_scalar
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.controllers.super_twisting import PAPER_TABLE3
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot

__all__ = ["OperationalSpace", "TaskSpaceController", "TaskSpaceSuperTwisting"]

#: What a task-space gain's three values are for (in messages).
TASK_AXES = "the 3 task axes (x, y, z)"


class TaskSpaceController(Controller):
    """Base of the tool-position laws: the task reference, and the operational-space torque of a task acceleration.

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        kp_null: Posture stiffness per joint [1/s²] (the null-space term).
        kd_null: Posture damping per joint [1/s].
        damping: ε, the relative damping of Λ⁻¹ (> 0; see the module).
        frame: The controlled frame (default: the tool frame).
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        kp_null: float | tuple[float, ...] = 100.0,
        kd_null: float | tuple[float, ...] = 20.0,
        damping: float = 1e-6,
        frame: str = "",
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        self.kp_null = per_joint("kp_null", kp_null, self.n)
        self.kd_null = per_joint("kd_null", kd_null, self.n)
        self.damping = positive_scalar("damping", damping)
        if not isinstance(frame, str):
            raise InvalidParameterError("frame", frame, "a frame's name ('' for the tool frame)")
        self.frame = frame or None
        self.ops.frame_id(self.frame)  # an unknown frame is refused now, not at the first sample
        self._check_moves()

    def _check_moves(self) -> None:
        """Refuse a frame the joints do not move (its positional Jacobian is zero: no task can be tracked).

        Checked at the rest configuration and at two seeded random ones (a frame on every joint axis
        at one posture may move at another).
        """
        import pinocchio as pin

        from sensorless_ctrl.backend import NumpyBackend

        model = self.robot.model
        numpy_ops = NumpyBackend(self.robot)
        rng = np.random.default_rng(0)
        rest = self.robot.q_rest
        configs = [rest, *(pin.integrate(model, rest, rng.uniform(-1.0, 1.0, model.nv)) for _ in range(2))]
        if all(np.abs(numpy_ops.frame_jacobian(q, self.frame)[:3, :]).max() < 1e-12 for q in configs):
            name = self.frame or "the tool frame"
            raise InvalidParameterError(
                "frame", self.frame or "", f"a frame the joints move ({name!r} does not move: its Jacobian is zero)"
            )

    def task_reference(self, ops: Backend, qd: Any, dqd: Any, ddqd: Any) -> tuple[Any, Any, Any]:
        """(p_d, ṗ_d, p̈_d) of the joint reference, by the model's kinematics."""
        Jd = ops.frame_jacobian(qd, self.frame)[:3, :]
        pd = ops.frame_position(qd, self.frame)
        return pd, Jd @ dqd, Jd @ ddqd + ops.frame_jdot_v(qd, dqd, self.frame)[:3]

    def task_state(self, ops: Backend, q_hat: Any, v_hat: Any) -> tuple[Any, Any, Any]:
        """(p̂, ṗ̂, J) at the estimated state."""
        J = ops.frame_jacobian(q_hat, self.frame)[:3, :]
        return ops.frame_position(q_hat, self.frame), J @ v_hat, J

    def torque(self, ops: Backend, q_hat: Any, v_hat: Any, J: Any, a_x: Any, qd: Any, dqd: Any, ddqd: Any) -> Any:
        """τ = M̂ a₀ + ĥ + Jᵀ Λ (a_x − J̇ q̂̇ − J a₀) (see the module), clipped when asked."""
        a0 = ddqd + self.kd_null * (dqd - v_hat) + self.kp_null * ops.difference(q_hat, qd)
        M = ops.mass(q_hat)
        lam_inv = J @ ops.solve(M, J.T)
        eps = self.damping * (lam_inv[0, 0] + lam_inv[1, 1] + lam_inv[2, 2]) / 3.0
        lam_inv = lam_inv + eps * ops.eye(3)
        jdv = ops.frame_jdot_v(q_hat, v_hat, self.frame)[:3]
        force = ops.solve(lam_inv, a_x - jdv - J @ a0)
        tau = M @ a0 + ops.nle(q_hat, v_hat) + J.T @ force
        return self.clip(ops, tau)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "frame": self.frame or "tool",
            "kp_null": self.kp_null.tolist(),
            "kd_null": self.kd_null.tolist(),
            "damping": self.damping,
        }


@CONTROLLERS.register("operational_space")
class OperationalSpace(TaskSpaceController):
    """Operational-space inverse dynamics on the tool's position, with a null-space posture term.

    a_x = p̈_d + K_d (ṗ_d − ṗ̂) + K_p (p_d − p̂); τ = M̂ a₀ + ĥ + Jᵀ Λ (a_x − J̇ q̂̇ − J a₀).

    Args:
        robot: The controller's robot model.
        dt_s: Sample time [s].
        kp: Task stiffness per axis x, y, z [1/s²].
        kd: Task damping per axis [1/s] (default 2 √kp: critically damped).
        kp_null: Posture stiffness per joint [1/s²].
        kd_null: Posture damping per joint [1/s].
        damping: Relative damping of Λ⁻¹.
        frame: The controlled frame (default: the tool frame).
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        kp: float | tuple[float, ...] = 900.0,
        kd: float | tuple[float, ...] | None = None,
        kp_null: float | tuple[float, ...] = 100.0,
        kd_null: float | tuple[float, ...] = 20.0,
        damping: float = 1e-6,
        frame: str = "",
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, kp_null, kd_null, damping, frame, saturate)
        self.kp = per_joint("kp", kp, 3, each=TASK_AXES)
        self.kd = per_joint("kd", 2.0 * self.kp**0.5 if kd is None else kd, 3, each=TASK_AXES)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        pd, dpd, ddpd = self.task_reference(ops, qd, dqd, ddqd)
        p, dp, J = self.task_state(ops, q_hat, v_hat)
        a_x = ddpd + self.kd * (dpd - dp) + self.kp * (pd - p)
        return None, self.torque(ops, q_hat, v_hat, J, a_x, qd, dqd, ddqd)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "kp": self.kp.tolist(), "kd": self.kd.tolist()}


@CONTROLLERS.register("task_super_twisting")
class TaskSpaceSuperTwisting(TaskSpaceController):
    """The paper's super-twisting law with its sliding surface on the tool's position error.

    σ = c e_x + ė_x; a_x = p̈_d + c ė_x + a |σ|^(1/2) sign σ + w, w⁺ = w + Ts b sign σ;
    τ = M̂ a₀ + ĥ + Jᵀ Λ (a_x − J̇ q̂̇ − J a₀).

    Args:
        robot: The controller's robot model.
        dt_s: Sample time Ts [s].
        a: Gain of |σ|^(1/2) sign σ per axis [m^(1/2)/s^(3/2)] (Table 3's value by default).
        b: Gain of ∫ sign σ per axis [m/s³] (Table 3's value by default).
        c: Slope of the sliding surface per axis [1/s] (Table 3's value by default).
        kp_null: Posture stiffness per joint [1/s²].
        kd_null: Posture damping per joint [1/s].
        damping: Relative damping of Λ⁻¹.
        frame: The controlled frame (default: the tool frame).
        saturate: Clip the torque at the model's effort limits.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        a: float | tuple[float, ...] = PAPER_TABLE3["a"],
        b: float | tuple[float, ...] = PAPER_TABLE3["b"],
        c: float | tuple[float, ...] = PAPER_TABLE3["c"],
        kp_null: float | tuple[float, ...] = 100.0,
        kd_null: float | tuple[float, ...] = 20.0,
        damping: float = 1e-6,
        frame: str = "",
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, kp_null, kd_null, damping, frame, saturate)
        self.a = per_joint("a", a, 3, each=TASK_AXES)
        self.b = per_joint("b", b, 3, each=TASK_AXES)
        self.c = per_joint("c", c, 3, each=TASK_AXES)
        self._tsb = self.dt_s * self.b

    def initial_state(self, ops: Backend, q_hat: Any, v_hat: Any) -> Any:
        """The integral term w = b ∫ sign σ [3] starts at zero."""
        return ops.zeros(3)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        pd, dpd, ddpd = self.task_reference(ops, qd, dqd, ddqd)
        p, dp, J = self.task_state(ops, q_hat, v_hat)
        edot = dpd - dp
        sigma = self.c * (pd - p) + edot
        sgn = ops.sign(sigma)
        a_x = ddpd + self.c * edot + self.a * ops.sqrt(ops.abs(sigma)) * sgn + state
        return state + self._tsb * sgn, self.torque(ops, q_hat, v_hat, J, a_x, qd, dqd, ddqd)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist()}
