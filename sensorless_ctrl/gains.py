"""Default gains scaled from the model, so that the default sensorless loop works on any arm.

The super-twisting loop on the controller's nominal model gives, per joint (SPEC §4),

    σ̇ = −a |σ|^(1/2) sign σ − w + ρ,    ẇ = b sign σ,

where ρ [rad/s²] is what the nominal model does not know, seen through the inverse inertia:
ρ = M(q)⁻¹ (g_payload(q) − g(q) + τd + …). The integral w has to travel to ρ: after a step
of ρ (the payload is picked up) that takes |Δρ| / b, during which the error grows. The paper's
Table 3 (b = 150 rad/s³ on the Catalyst, whose 1 kg payload step gives |Δρ| ≤ 14 rad/s²) does
it in about 0.1 s. On another arm, with half that recovery time as a margin (on an arm as light as
its payload, a double pendulum with 0.5 kg, 0.1 s leaves 6 mrad after 1.5 s and 0.05 s 1.6 mrad):

    b_j = max(150, max_q ρ_j(q) / T_r),    T_r = 0.05 s,
    a_j = 40 √(b_j / 150)      (Table 3's ratio a / √b, which keeps the algorithm's damping),
    c = 5 1/s                  (Table 3),

with ρ_j bounded over the reference's configurations by |M⁻¹ Δg| + |M⁻¹| |τd|max (the payload's
gravity torque and the disturbance bound). A wrist joint of a long arm (UR10 joint 4: ρ ≈ 42 rad/s²
with 0.5 kg) gets b ≈ 830.

The differentiator's L must dominate |α̈| of the joint it differentiates: the reference's
acceleration, plus the reaching phase's, at most a √(c e0) + ρ for an initial error e0; it is
L_j = max(300, 2 (max |q̈d| + a_j √(c e0) + ρ_j)), 300 rad/s² being the floor that covers the
default loop's transient (a larger L costs accuracy under noise, as √(L ε)).

Computed torque with PD has no integral action: a perturbation ρ leaves the error ρ / Kp. Its
gains are raised so that this stays below 1 mrad, critically damped:

    Kp_j = max(100, ρ_j / 1e-3 rad),    Kd_j = max(20, 2 √Kp_j).

DO-CTC gets the same Kp and Kv: its disturbance observer removes ρ, but while it converges the
error is again (ρ − d̂ ...) / Kp; its observer gain is already scaled by the inertia.

The Catalyst keeps the paper's Tables 2 and 3.

A law declares which of its parameters are model-scaled, and from which of these gains, in its
class attribute ``scaled_defaults`` (``SuperTwisting``: ``{"a": "a", "b": "b"}``; a plugin law
may declare its own). When a law's scaled parameters are all left out, it gets
:func:`scaled_defaults`: the gains designed (:func:`design_gains`) for the arm's default path
(:func:`~sensorless_ctrl.references.defaults.make_reference`), the payload and the disturbance
bound, which is what a scenario file with the defaults of every section gives it. A scenario
designs for its own reference, payload and disturbance, and passes the result to the law's
constructor; the law itself never reaches up to the scenario.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.presets import model_key
from sensorless_ctrl.references.defaults import make_reference
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.robot import Robot, add_point_mass

__all__ = [
    "DEFAULT_INITIAL_ERROR_RAD",
    "RECOVERY_S",
    "ScaledGains",
    "default_gains",
    "design_gains",
    "payload_allowance",
    "perturbation_bound",
    "scaled_defaults",
    "scaled_gains",
    "scaled_parameters",
    "wants_scaled",
]

#: The initial tracking error the default gains remove [rad] (a scenario file's default ``initial.offset_rad``).
DEFAULT_INITIAL_ERROR_RAD = 0.1

#: The paper's Table 3, the floor of the scaled gains.
_A, _B, _C = 40.0, 150.0, 5.0
#: The recovery time of the integral term after a perturbation step [s] (half of Table 3's on the Catalyst).
RECOVERY_S = 0.05
#: The differentiator's floor [rad/s²].
_L_FLOOR = 300.0
#: The steady error computed torque may leave under the perturbation bound [rad].
_CT_ERROR_RAD = 1e-3


#: The payload the default gains are sized for, in steps of this [kg] (at least one step).
PAYLOAD_STEP_KG = 0.5


def payload_allowance(payload_kg: float) -> float:
    """The payload the gains are sized for: ``payload_kg`` rounded up to a step of 0.5 kg, at least 0.5 kg.

    Rounding up keeps the gains, and so the compiled library, the same across a sweep over the
    payload (one set per step rather than one per run), and sizing for at least 0.5 kg keeps a
    payload-free scenario's loop ready for one.
    """
    steps = max(1, int(np.ceil(float(payload_kg) / PAYLOAD_STEP_KG - 1e-9)))
    return steps * PAYLOAD_STEP_KG


def _round_up(x: np.ndarray) -> np.ndarray:
    """Up to two significant digits (so that nearby conditions share gains, and a library)."""
    x = np.asarray(x, dtype=float)
    scale = 10.0 ** (np.floor(np.log10(np.maximum(x, 1e-300))) - 1)
    return np.asarray(np.ceil(x / scale - 1e-9) * scale)


@dataclass(frozen=True)
class ScaledGains:
    """Gains of the default sensorless loop for one arm, and what they were derived from.

    Attributes:
        a: Super-twisting a per joint.
        b: Super-twisting b per joint [rad/s³].
        c: Sliding-surface slope per joint [1/s].
        L: Differentiator L per joint [rad/s²].
        kp: Computed torque's Kp per joint [1/s²].
        kd: Computed torque's Kd per joint [1/s].
        rho: The perturbation bound per joint [rad/s²].
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    L: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    rho: np.ndarray


def perturbation_bound(
    robot: Robot,
    configurations: Sequence[np.ndarray] | np.ndarray,
    payload_kg: float,
    disturbance_nm: np.ndarray | None = None,
) -> np.ndarray:
    """The maximum over the configurations of |M⁻¹ (g with the payload − g)| + |M⁻¹| |τd| per joint [rad/s²]."""
    model = robot.model
    data = model.createData()
    heavy = pin.Model(model)
    if payload_kg > 0:
        add_point_mass(heavy, robot.tool_frame_id, payload_kg)
    heavy_data = heavy.createData()
    tau_d = np.zeros(robot.nv) if disturbance_nm is None else np.abs(np.asarray(disturbance_nm, dtype=float))
    out = np.zeros(robot.nv)
    for q in configurations:
        dg = pin.computeGeneralizedGravity(heavy, heavy_data, q) - pin.computeGeneralizedGravity(model, data, q)
        M = pin.crba(model, data, q)
        M_inv = np.linalg.inv(np.triu(M) + np.triu(M, 1).T)
        out = np.maximum(out, np.abs(M_inv @ dg) + np.abs(M_inv) @ tau_d)
    return out


def scaled_gains(
    robot: Robot,
    configurations: Sequence[np.ndarray] | np.ndarray,
    payload_kg: float,
    disturbance_nm: np.ndarray | None = None,
    reference_acceleration: np.ndarray | None = None,
    initial_error_rad: float | np.ndarray = 0.1,
) -> ScaledGains:
    """The default super-twisting and differentiator gains for an arm (see the module's derivation).

    Args:
        robot: The controller's model.
        configurations: Configurations the reference passes through.
        payload_kg: The largest payload the loop must carry [kg].
        disturbance_nm: Bound of the joint torque disturbance per joint [N·m].
        reference_acceleration: max |q̈d| per joint [rad/s²].
        initial_error_rad: The initial tracking error the loop must remove [rad].
    """
    rho = perturbation_bound(robot, configurations, payload_kg, disturbance_nm)
    b = np.maximum(_B, _round_up(rho / RECOVERY_S))
    a = _A * np.sqrt(b / _B)
    c = np.full(robot.nv, _C)
    acc = np.zeros(robot.nv) if reference_acceleration is None else np.abs(np.asarray(reference_acceleration))
    e0 = np.broadcast_to(np.abs(np.asarray(initial_error_rad, dtype=float)), (robot.nv,))
    L = np.maximum(_L_FLOOR, _round_up(2.0 * (acc + a * np.sqrt(c * e0) + rho)))
    kp = np.maximum(100.0, _round_up(rho / _CT_ERROR_RAD))
    kd = np.maximum(20.0, 2.0 * np.sqrt(kp))
    return ScaledGains(a, b, c, L, kp, kd, rho)


def design_gains(
    robot: Robot,
    reference: TaskSpaceReference,
    duration_s: float,
    payload_kg: float,
    disturbance_bound_nm: np.ndarray,
    initial_error_rad: float,
) -> ScaledGains:
    """The scaled gains for a loop that follows ``reference`` for ``duration_s``.

    The configurations are every 8th of 201 samples over the duration, the reference's largest
    acceleration per joint, the payload rounded up by :func:`payload_allowance`.
    """
    t = np.linspace(0.0, duration_s, 201)
    samples = reference.sample(t)
    return scaled_gains(
        robot,
        samples.q[::8],
        payload_allowance(payload_kg),
        disturbance_bound_nm,
        np.abs(samples.a).max(axis=0),
        initial_error_rad,
    )


#: The default designs computed in this process, by model, payload and disturbance bound (None:
#: the arm's default path could not be built). Robots are never modified: sharing is safe.
_DESIGNS: dict[str, ScaledGains | None] = {}


def default_gains(
    robot: Robot,
    payload_kg: float = 0.0,
    disturbance_bound_nm: float | Sequence[float] | np.ndarray | None = None,
) -> ScaledGains | None:
    """The gains designed for the arm's default circle over its default duration (computed once per process).

    The conditions are those of a scenario file that states nothing else: the path of
    :func:`~sensorless_ctrl.references.defaults.make_reference`, an initial error of
    :data:`DEFAULT_INITIAL_ERROR_RAD`, this payload and disturbance bound. None, with a warning
    said once, when the default path cannot be built on this arm.
    """
    bound = np.zeros(robot.nv) if disturbance_bound_nm is None else np.abs(np.asarray(disturbance_bound_nm, float))
    bound = np.broadcast_to(bound, (robot.nv,)).astype(float)
    key = repr((robot.content_hash, float(payload_kg), bound.tolist()))
    if key in _DESIGNS:
        return _DESIGNS[key]
    try:
        reference = make_reference(robot)
    except SensorlessCtrlError as exc:
        _DESIGNS[key] = None
        warnings.warn(
            f"no model-scaled default gains for {robot.name!r}: the scenario's default path cannot be "
            f"built on it ({exc}); the laws keep their fixed defaults",
            stacklevel=4,
        )
        return None
    gains = design_gains(robot, reference, reference.duration_s, payload_kg, bound, DEFAULT_INITIAL_ERROR_RAD)
    _DESIGNS[key] = gains
    return gains


def _declared(law: Any) -> Mapping[str, str]:
    declared = getattr(law, "scaled_defaults", None) or {}
    if not isinstance(declared, Mapping) or not all(
        isinstance(k, str) and v in ScaledGains.__dataclass_fields__ for k, v in declared.items()
    ):
        fields = ", ".join(ScaledGains.__dataclass_fields__)
        raise TypeError(f"{law!r}.scaled_defaults must map parameter names to gains among {fields}; got {declared!r}")
    return declared


def wants_scaled(law: Any, given: Mapping[str, Any] | set[str]) -> bool:
    """Whether ``law`` (a class or instance) gets scaled defaults: it declares some, and none of them is given."""
    declared = _declared(law)
    return bool(declared) and not set(declared) & set(given)


def scaled_parameters(law: Any, gains: ScaledGains) -> dict[str, tuple[float, ...]]:
    """The parameters ``law`` declares as model-scaled, taken from ``gains`` (one value per joint)."""
    return {name: tuple(getattr(gains, field).tolist()) for name, field in _declared(law).items()}


def scaled_defaults(
    robot: Robot,
    law: Any,
    payload_kg: float = 0.0,
    disturbance_bound_nm: float | Sequence[float] | np.ndarray | None = None,
) -> dict[str, tuple[float, ...]]:
    """The model-scaled parameters ``law`` (a class or instance) gets on ``robot`` when it leaves them out.

    Empty on the Catalyst (the paper's tables stand), for a law that declares none, or when the
    default path cannot be built on this arm (then the law's fixed defaults apply).
    """
    if not _declared(law) or model_key(robot) == "catalyst5":
        return {}
    gains = default_gains(robot, payload_kg, disturbance_bound_nm)
    return {} if gains is None else scaled_parameters(law, gains)
