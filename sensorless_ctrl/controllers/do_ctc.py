"""The baseline: computed torque with Chen's nonlinear disturbance observer (SPEC §5; Chen et al. 2000).

Write the plant as M q̈ + C q̇ + g = τ + d, where d lumps −τd and model error.
With p(q̇) = K q̇ and L(q) = K M̂(q)⁻¹ (K constant, diagonal, positive):

    ż = −L z + L (Ĉ q̇ + ĝ − τ − p(q̇)),    d̂ = z + p(q̇)

so that, for an exact M̂, d − d̂ obeys ė_d = −K M̂⁻¹ e_d (plus ḋ). The control is

    τ = M̂(q) (q̈d + Kv (q̇d − q̇) + Kp (qd − q)) + Ĉ q̇ + ĝ − d̂

z starts at −p(q̇0) so that d̂(0) = 0, and is advanced by forward Euler at Ts.

The observer gain is not given by the paper. By default K = ωo diag(M̂(q_rest)),
which puts every joint's observer pole near −ωo at the rest posture, whatever its
inertia (a single scalar K would be either useless on the heavy joints or unstable
on the 6 g wrist); ωo defaults to 50 rad/s. Away from the rest posture the poles
are the eigenvalues of −K M̂(q)⁻¹ and move with the configuration: along the
reproduction study's rose they span about 24 to 268 rad/s (docs/reproduction.md).
The velocity q̇ comes from the loop's observer: a noisy velocity sensor by default, or the differentiator, or a
finite difference.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sensorless_ctrl._validate import per_joint, positive_scalar
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.gains import scaled_defaults
from sensorless_ctrl.presets import preset, register_preset
from sensorless_ctrl.robot import Robot

__all__ = ["PAPER_DOCTC_GAINS", "DisturbanceObserverCTC"]

#: The paper's DO-CTC gains (Section 4B).
PAPER_DOCTC_GAINS = {"kp": (375.0, 2375.0, 2375.0, 1375.0, 1125.0), "kv": (300.0, 700.0, 900.0, 300.0, 400.0)}
register_preset("catalyst5", "do_ctc", PAPER_DOCTC_GAINS)


@CONTROLLERS.register("do_ctc")
class DisturbanceObserverCTC(Controller):
    """Computed torque with Chen's nonlinear disturbance observer.

    Args:
        robot: The controller's robot model.
        dt_s: Sample time Ts [s].
        kp: Kp per joint [1/s²]. Default: the paper's on the Catalyst; elsewhere, when kp and kv
            are both left out, the model-scaled ones a scenario file gives
            (:func:`~sensorless_ctrl.gains.scaled_defaults`), else 100.
        kv: Kv per joint [1/s]. Default: as kp (20 when kp alone is given).
        observer_bandwidth_rad_s: ωo [rad/s] of the default observer gain.
        observer_gain: K per joint [kg·m²/s] (overrides ωo).
        saturate: Clip the torque at the model's effort limits.
    """

    scaled_defaults: ClassVar[Mapping[str, str]] = {"kp": "kp", "kv": "kd"}

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        kp: float | tuple[float, ...] | None = None,
        kv: float | tuple[float, ...] | None = None,
        observer_bandwidth_rad_s: float = 50.0,
        observer_gain: float | tuple[float, ...] | None = None,
        saturate: bool = False,
    ) -> None:
        super().__init__(robot, dt_s, saturate)
        gains = preset(robot, "do_ctc", {"kp": 100.0, "kv": 20.0})  # the paper's on the Catalyst
        if kp is None and kv is None:  # a scenario file's model-scaled defaults (none on the Catalyst)
            gains = {**gains, **scaled_defaults(robot, self)}
        self.kp = per_joint("kp", gains["kp"] if kp is None else kp, self.n)
        self.kv = per_joint("kv", gains["kv"] if kv is None else kv, self.n)
        self.observer_bandwidth_rad_s = positive_scalar("observer_bandwidth_rad_s", observer_bandwidth_rad_s)
        if observer_gain is None:  # the bandwidth times the inertia at rest, per joint
            diag = np.diag(self.ops.mass(robot.q_rest)).copy()
            self.observer_gain = per_joint("observer_gain", self.observer_bandwidth_rad_s * diag, self.n)
        else:
            self.observer_gain = per_joint("observer_gain", observer_gain, self.n)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the gain's name in Chen's observer, kept for older code
        """The observer gain K (``observer_gain``), per joint."""
        return self.observer_gain

    def initial_state(self, ops: Backend, q_hat: Any, v_hat: Any) -> Any:
        """z(0) = −K q̇(0), so that d̂(0) = 0."""
        return -self.observer_gain * v_hat

    def update(
        self, ops: Backend, state: Any, t_s: Any, q_hat: Any, v_hat: Any, qd: Any, dqd: Any, ddqd: Any
    ) -> tuple[Any, Any]:
        z = state
        p = self.observer_gain * v_hat
        d_hat = z + p
        e = ops.difference(q_hat, qd)
        M = ops.mass(q_hat)
        nle = ops.nle(q_hat, v_hat)
        tau = self.clip(ops, M @ (ddqd + self.kv * (dqd - v_hat) + self.kp * e) + nle - d_hat)
        z_next = z + self.dt_s * self.observer_gain * ops.solve(M, nle - tau - p - z)
        return z_next, tau

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "kp": self.kp.tolist(),
            "kv": self.kv.tolist(),
            "observer_gain": self.observer_gain.tolist(),
            "observer_bandwidth_rad_s": self.observer_bandwidth_rad_s,
        }
