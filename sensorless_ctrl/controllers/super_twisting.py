"""The proposed controller: super-twisting on a sliding surface, with computed-torque terms (SPEC §4).

With e = qd ⊖ q̂ and ė = q̇d − q̂̇ from the estimates (the differentiator's
z0, z1), and σ = c e + ė per joint,

    τ = M̂(q̂) (v + c ė + q̈d) + Ĉ(q̂, q̂̇) q̂̇ + ĝ(q̂)
    v = a |σ|^(1/2) sign(σ) + b ∫ sign(σ) dt

On the nominal model this gives σ̇ = −v, the super-twisting algorithm. The
extracted text of the paper's eq. 10 reads "v + ė + q̈d"; the stability
derivation (eqs. 13–16) needs c ė, which is what is implemented. Eq. 10 writes
the perturbed matrices M_iu, M_cu, v_gu; M̂, Ĉ, ĝ here are the controller's own
(nominal) model, since a controller cannot know the plant's mass errors.

The integral w = b ∫ sign(σ) dt is the controller's state, advanced by
forward Euler at the sample time: w⁺ = w + Ts b sign(σ).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from sensorless_ctrl._validate import per_joint
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.gains import scaled_defaults
from sensorless_ctrl.robot import Robot

__all__ = ["PAPER_TABLE3", "SuperTwisting"]

#: Table 3 of the paper: a, b, c on every joint.
PAPER_TABLE3 = {"a": 40.0, "b": 150.0, "c": 5.0}


@CONTROLLERS.register("super_twisting")
class SuperTwisting(Controller):
    """Super-twisting sliding-mode controller with computed-torque terms.

    Args:
        robot: The controller's robot model (nominal: it never sees the payload or mass errors).
        dt_s: Sample time Ts [s].
        a: Gain of |σ|^(1/2) sign σ per joint [rad^(1/2)/s^(3/2)] (> 0).
        b: Gain of ∫ sign σ per joint [rad/s³] (> 0). When a and b are both left out they are
            the model-scaled ones a scenario file gives (:func:`~sensorless_ctrl.gains.scaled_defaults`):
            Table 3 on the Catalyst; when one is given, the other is Table 3's.
        c: Slope of the sliding surface per joint [1/s] (> 0).
        saturate: Clip the torque at the model's effort limits.
    """

    scaled_defaults: ClassVar[Mapping[str, str]] = {"a": "a", "b": "b"}

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        a: float | tuple[float, ...] | None = None,
        b: float | tuple[float, ...] | None = None,
        c: float | tuple[float, ...] = PAPER_TABLE3["c"],
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        scaled = scaled_defaults(robot, self) if a is None and b is None else {}
        self.a = per_joint("a", scaled.get("a", PAPER_TABLE3["a"]) if a is None else a, self.n)
        self.b = per_joint("b", scaled.get("b", PAPER_TABLE3["b"]) if b is None else b, self.n)
        self.c = per_joint("c", c, self.n)
        self._tsb = self.dt_s * self.b

    def initial_state(self, ops: Backend, q_hat: Any, v_hat: Any) -> Any:
        """The integral term w = b ∫ sign σ starts at zero."""
        return ops.zeros(self.n)

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        edot = dqd - v_hat
        sigma = self.c * ops.difference(q_hat, qd) + edot
        sgn = ops.sign(sigma)
        v = self.a * ops.sqrt(ops.abs(sigma)) * sgn + state
        tau = ops.rnea(q_hat, v_hat, v + self.c * edot + ddqd)
        return state + self._tsb * sgn, self.clip(ops, tau)

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist()}
