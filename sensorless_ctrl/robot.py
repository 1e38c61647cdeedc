"""Robot models: load the bundled Catalyst-5, any URDF, or an example-robot-data arm.

A :class:`Robot` wraps a Pinocchio model of a serial arm whose joints are all
one-degree-of-freedom (revolute, prismatic, or continuous revolute, for which
``nq != nv``), plus the frame where the tool (and a payload) sits. Joints that
are not on the chain from the base to the tool frame (grippers' fingers, say)
are locked at their reference value, so downstream code only sees the arm.

Perturbed copies of a robot (:meth:`Robot.perturbed`, :meth:`Robot.with_payload`)
never mutate the original.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import InvalidParameterError, RobotFileError, RobotLoadError, UnknownNameError
from sensorless_ctrl.presets import preset, register_model, register_preset

__all__ = [
    "BUNDLED_URDF_DIR",
    "Robot",
    "fingerprint",
    "joint_motion",
    "known_robots",
    "load_robot",
    "positional_rank",
]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
_UNALIGNED = {
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelPrismaticUnaligned": "prismatic",
    "JointModelRevoluteUnboundedUnaligned": "continuous",
}


def joint_motion(joint: Any) -> tuple[str, np.ndarray]:
    """("revolute" | "prismatic" | "continuous", unit axis in the joint's frame) of a 1-DOF Pinocchio joint.

    The one joint classifier: the kinematics, the symbolic dynamics and the checks all read it.

    Raises:
        UnknownNameError: Any other joint type (a serial arm's joints are these three).
    """
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelPX", "JointModelPY", "JointModelPZ"):
        return ("revolute" if name[-2] == "R" else "prismatic"), np.array(_AXES[name[-1]])
    if name in ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ"):
        return "continuous", np.array(_AXES[name[-1]])
    if name in _UNALIGNED:
        return _UNALIGNED[name], np.asarray(joint.extract().axis, dtype=float)
    raise UnknownNameError("joint type", name, ["revolute (X/Y/Z/unaligned)", "prismatic", "continuous"])


#: Digits kept of the numbers in a name-free fingerprint (a URDF copy of a bundled arm, whose
#: text rounds the numbers, is still recognized as that arm).
CONTENT_DECIMALS = 9


def _rounded(x: Any, decimals: int) -> list[float]:
    a = np.asarray(x, dtype=float).ravel()
    a = np.where(np.isfinite(a) & (np.abs(a) < 1e10), a, np.inf)  # "no limit" in any of its spellings
    return [float(v) for v in np.round(a, decimals)]


def fingerprint(robot: Robot, inertias: bool = True, names: bool = True) -> dict[str, Any]:
    """What identifies a robot: kinematics, joints, tool frame, gravity, limits (and, optionally, inertias).

    The one robot fingerprint of the package. With ``names`` (the compiled engine's cache keys,
    the deployed package's robot id) it holds the robot's and tool frame's names and the
    numbers to 15 digits; without (:attr:`Robot.content_hash`, by which presets are found) it
    holds no name, the numbers to :data:`CONTENT_DECIMALS` digits and every joint limit, so that
    the same arm under another name or from a rounded copy of its file is recognized.
    """
    model = robot.model
    frame = model.frames[robot.tool_frame_id]
    if not names:
        joints = range(1, model.njoints)
        d = CONTENT_DECIMALS
        return {
            "types": [model.joints[j].shortname() for j in joints],
            "parents": [int(model.parents[j]) for j in joints],
            "placements": [_rounded(model.jointPlacements[j].homogeneous, d) for j in joints],
            "inertias": [_rounded(model.inertias[j].toDynamicParameters(), d) for j in joints] if inertias else None,
            "limits": [
                _rounded(getattr(model, name), d)
                for name in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit")
            ],
            "tool": [int(frame.parentJoint), _rounded(frame.placement.homogeneous, d)],
            **_armature(model),
        }
    every = range(model.njoints)
    return {
        "name": robot.name,
        "tool": robot.tool_frame,
        "joints": [model.joints[j].shortname() for j in range(1, model.njoints)],
        "parents": list(model.parents),
        "placements": [np.asarray(model.jointPlacements[j].homogeneous).round(15).tolist() for j in every],
        "inertias": [np.asarray(model.inertias[j].toDynamicParameters()).round(15).tolist() for j in every]
        if inertias
        else None,
        "gravity": np.asarray(model.gravity.linear).tolist(),
        "frame": np.asarray(frame.placement.homogeneous).tolist(),
        "effort": robot.effort_limit.tolist(),
        **_armature(model),
    }


def _armature(model: pin.Model) -> dict[str, list[float]]:
    """The joints' armature for a fingerprint, where there is one (a model without keeps its old fingerprint)."""
    armature = np.asarray(model.armature, dtype=float)
    return {"armature": armature.tolist()} if np.any(armature != 0) else {}


#: Folder of the robot descriptions shipped with the package.
BUNDLED_URDF_DIR = Path(__file__).resolve().parent / "data"

_BUNDLED = {"catalyst5": "catalyst5.urdf"}
#: Rest postures of the bundled robots: elbow up, tool pointing down (q2 + q3 + q4 = 0).
_BUNDLED_REST = {"catalyst5": np.array([0.0, 0.25, 1.10, -1.35, 0.0])}

#: Joint acceleration limits [rad/s²] (a URDF has none): the A255 family's 8.7 rad/s².
register_preset("catalyst5", "acceleration_limit", np.full(5, 8.7))
register_preset("catalyst5", "rest", _BUNDLED_REST["catalyst5"])

#: Tool frames for the example-robot-data arms that are known to work.
_ERD_TOOL_FRAMES = {
    "ur3": "tool0",
    "ur5": "tool0",
    "ur10": "tool0",
    "ur3_limited": "tool0",
    "ur5_limited": "tool0",
    "ur10_limited": "tool0",
    "panda": "panda_hand_tcp",
    "double_pendulum": "link2",
    "double_pendulum_continuous": "link2",
    "double_pendulum_simple": "link2",
    "kinova": "j2s6s200_end_effector",
    "z1": "link06",
    "xarm7": "link7",
}

_ONE_DOF_JOINTS = {
    "JointModelRX",
    "JointModelRY",
    "JointModelRZ",
    "JointModelRevoluteUnaligned",
    "JointModelPX",
    "JointModelPY",
    "JointModelPZ",
    "JointModelPrismaticUnaligned",
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
}


def known_robots() -> list[str]:
    """Names accepted by :func:`load_robot` (besides URDF paths)."""
    return sorted(set(_BUNDLED) | set(_ERD_TOOL_FRAMES))


def fixed_base_robots() -> list[str]:
    """The bundled robots and example-robot-data's fixed-base ones: the names that load as arms.

    example-robot-data's loaders say whether a robot has a floating base (``free_flyer``);
    legged robots, humanoids and drones do, and are not arms. A fixed-base tree (two arms, a
    hand) loads as the chain from its base to the tool frame.
    """
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError:  # pragma: no cover - a dependency of the package
        ROBOTS = {}
    fixed = {name for name, loader in ROBOTS.items() if not getattr(loader, "free_flyer", True)}
    return sorted(set(_BUNDLED) | fixed)


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial arm: a Pinocchio model, its tool frame and its limits.

    Attributes:
        name: Short name ("catalyst5", "ur5", or the URDF's robot name).
        model: The Pinocchio model. Treat it as read-only: derive copies with
            :meth:`perturbed` and :meth:`with_payload`.
        tool_frame: Name of the frame where the tool and payloads sit.
        q_rest: A reference ("rest") configuration [nq], used as the IK posture.
        payload_kg: Point mass already added at the tool frame [kg].
        mass_factors: Factors applied to the link masses of the nominal model.
        source: Where the description came from (path or "example-robot-data:NAME").
        locked_joints: Joints of the description locked at their rest value because they are off
            the base-to-tool chain (a gripper's fingers, a second arm).
    """

    name: str
    model: pin.Model
    tool_frame: str
    q_rest: np.ndarray
    payload_kg: float = 0.0
    mass_factors: tuple[float, ...] | None = None
    source: str = ""
    locked_joints: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.model.existFrame(self.tool_frame):
            frames = [f.name for f in self.model.frames]
            raise UnknownNameError("frame", self.tool_frame, frames)
        for j in range(1, self.model.njoints):
            shortname = self.model.joints[j].shortname()
            if shortname not in _ONE_DOF_JOINTS:
                raise RobotLoadError(
                    f"joint {self.model.names[j]!r} is a {shortname}; sensorless_ctrl handles serial arms "
                    "whose joints are revolute, prismatic or continuous (one degree of freedom each)"
                )
        q_rest = np.asarray(self.q_rest, dtype=float).copy()
        q_rest.setflags(write=False)
        object.__setattr__(self, "q_rest", q_rest)

    # ----------------------------------------------------------------- sizes
    @property
    def nq(self) -> int:
        """Size of a configuration vector."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Number of joints (size of a velocity vector)."""
        return self.model.nv

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the actuated joints, base to tip."""
        return tuple(self.model.names[j] for j in range(1, self.model.njoints))

    @cached_property
    def tool_frame_id(self) -> int:
        """Pinocchio index of the tool frame."""
        return self.model.getFrameId(self.tool_frame)

    @cached_property
    def is_vector_space(self) -> bool:
        """True when configurations add like vectors (no continuous joint)."""
        return self.model.nq == self.model.nv

    @cached_property
    def continuous(self) -> np.ndarray:
        """Per joint [nv]: True for continuous (unbounded revolute) joints."""
        return np.array([self.model.joints[j].nq == 2 for j in range(1, self.model.njoints)])

    @cached_property
    def lower(self) -> np.ndarray:
        """Lower joint limits in joint coordinates [nv] (rad or m; -inf if unbounded)."""
        return self._limits(self.model.lowerPositionLimit, -np.inf)

    @cached_property
    def upper(self) -> np.ndarray:
        """Upper joint limits in joint coordinates [nv] (rad or m; +inf if unbounded)."""
        return self._limits(self.model.upperPositionLimit, np.inf)

    def _limits(self, values: np.ndarray, unbounded: float) -> np.ndarray:
        out = np.full(self.nv, unbounded)
        lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        for k, j in enumerate(range(1, self.model.njoints)):
            joint = self.model.joints[j]
            if joint.nq == 1:
                i = joint.idx_q
                value = float(values[i])
                # A URDF without a <limit> gives lower = upper (0, 0): that joint is unbounded.
                bounded = np.isfinite(value) and abs(value) < 1e10 and float(hi[i]) > float(lo[i])
                out[k] = value if bounded else unbounded
        return out

    @cached_property
    def velocity_limit(self) -> np.ndarray:
        """Joint speed limits [rad/s or m/s] (inf where the description gives none)."""
        v = np.asarray(self.model.velocityLimit, dtype=float).copy()
        v[~np.isfinite(v) | (v <= 0) | (v > 1e10)] = np.inf
        return v

    @cached_property
    def acceleration_limit(self) -> np.ndarray:
        """Joint acceleration limits [rad/s²] (inf where none is known)."""
        return np.asarray(preset(self, "acceleration_limit", np.full(self.nv, np.inf)), dtype=float)[: self.nv]

    @cached_property
    def content_hash(self) -> str:
        """SHA-256 of the robot's name-free :func:`fingerprint`: kinematics, inertias, limits and tool frame.

        Presets are found by it (:mod:`~sensorless_ctrl.presets`).
        """
        content = fingerprint(self, names=False)
        return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()

    @cached_property
    def effort_limit(self) -> np.ndarray:
        """Joint torque or force limits [N·m or N] (inf where the description gives none)."""
        e = np.asarray(self.model.effortLimit, dtype=float).copy()
        e[~np.isfinite(e) | (e <= 0) | (e > 1e10)] = np.inf
        return e

    @cached_property
    def total_mass(self) -> float:
        """Total mass of the moving links, payload included [kg]."""
        return float(sum(self.model.inertias[j].mass for j in range(1, self.model.njoints)))

    # ---------------------------------------------------- configuration maps
    def integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Configuration reached from ``q`` [nq] by the displacement ``dq`` [nv]."""
        if self.is_vector_space:
            moved: np.ndarray = q + dq
            return moved
        return pin.integrate(self.model, q, dq)

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Displacement [nv] that takes ``q0`` to ``q1`` (``q1 ⊖ q0``)."""
        if self.is_vector_space:
            step: np.ndarray = q1 - q0
            return step
        return pin.difference(self.model, q0, q1)

    def from_coordinates(self, theta: np.ndarray) -> np.ndarray:
        """Configuration [nq] (or [N, nq]) from joint coordinates (angles, unwrapped) [nv]."""
        theta = np.asarray(theta, dtype=float)
        if self.is_vector_space:
            return theta.copy()
        neutral = pin.neutral(self.model)
        if theta.ndim == 1:
            return pin.integrate(self.model, neutral, theta)
        return np.array([pin.integrate(self.model, neutral, row) for row in theta])

    def to_coordinates(self, q: np.ndarray) -> np.ndarray:
        """Joint coordinates [nv] of a configuration [nq] (continuous joints wrapped to (-pi, pi])."""
        q = np.asarray(q, dtype=float)
        if self.is_vector_space:
            return q.copy()
        neutral = pin.neutral(self.model)
        if q.ndim == 1:
            return pin.difference(self.model, neutral, q)
        return np.array([pin.difference(self.model, neutral, row) for row in q])

    # ---------------------------------------------------------- kinematics
    def tool_placement(self, q: np.ndarray, data: pin.Data | None = None) -> pin.SE3:
        """Placement of the tool frame in the base frame at ``q``."""
        data = data if data is not None else self.model.createData()
        pin.forwardKinematics(self.model, data, q)
        return pin.updateFramePlacement(self.model, data, self.tool_frame_id).copy()

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        """Position of the tool frame's origin in the base frame [m]."""
        return self.tool_placement(q).translation.copy()

    # ------------------------------------------------------- perturbations
    def perturbed(self, mass_factors: np.ndarray | list[float] | float) -> Robot:
        """A copy whose link masses are scaled by ``mass_factors`` (one per joint, or one for all).

        The centre of mass of each link is kept and its rotational inertia is
        scaled by the same factor, as for a uniformly denser link. The payload,
        if any, is kept unchanged.

        Args:
            mass_factors: Positive factor(s), [nv] or a scalar.

        Returns:
            A new :class:`Robot`; this one is not modified.
        """
        try:
            factors = np.broadcast_to(np.asarray(mass_factors, dtype=float), (self.nv,)).copy()
        except (TypeError, ValueError):
            raise InvalidParameterError(
                "mass_factors", mass_factors, f"{self.nv} finite factors > 0 (one per joint), or one for all"
            ) from None
        if factors.shape != (self.nv,) or not np.all(np.isfinite(factors)) or np.any(factors <= 0):
            raise InvalidParameterError(
                "mass_factors", mass_factors, f"{self.nv} finite factors > 0 (one per joint), or one for all"
            )
        base = self._without_payload()
        for k, j in enumerate(range(1, base.njoints)):
            inertia = base.inertias[j]
            base.inertias[j] = pin.Inertia(
                inertia.mass * factors[k], inertia.lever.copy(), inertia.inertia * factors[k]
            )
        previous = np.ones(self.nv) if self.mass_factors is None else np.asarray(self.mass_factors)
        robot = dataclasses.replace(self, model=base, payload_kg=0.0, mass_factors=tuple(previous * factors))
        return robot.with_payload(self.payload_kg)

    def with_payload(self, payload_kg: float) -> Robot:
        """A copy with a point mass of ``payload_kg`` at the tool frame (replacing any earlier payload).

        The payload's inertia is *added* to the inertia of the body that carries
        the tool frame; the link's own inertia is kept.

        Args:
            payload_kg: Mass at the tool frame's origin [kg], >= 0.
        """
        payload_kg = _check_payload(payload_kg)
        model = self._without_payload()
        if payload_kg > 0:
            add_point_mass(model, self.tool_frame_id, payload_kg)
        return dataclasses.replace(self, model=model, payload_kg=payload_kg)

    def _without_payload(self) -> pin.Model:
        model = pin.Model(self.model)
        if self.payload_kg > 0:
            add_point_mass(model, self.tool_frame_id, -self.payload_kg)
        return model

    def with_armature(self, armature: np.ndarray | list[float] | float) -> Robot:
        """A copy whose joints carry a reflected rotor inertia (N² J_m) [kg·m²], added to M's diagonal.

        It is Pinocchio's ``model.armature``: ABA, CRBA and RNEA count it, and so does the symbolic
        dynamics (:mod:`sensorless_ctrl.symbolic.dynamics`).
        """
        values = np.broadcast_to(np.asarray(armature, dtype=float), (self.nv,)).copy()
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise InvalidParameterError("armature", armature, f"one value or {self.nv} finite values >= 0 [kg·m²]")
        model = pin.Model(self.model)
        model.armature = values
        return dataclasses.replace(self, model=model)

    def copy(self) -> Robot:
        """A copy with its own Pinocchio model."""
        return dataclasses.replace(self, model=pin.Model(self.model))


def _check_payload(payload_kg: float) -> float:
    try:
        value = float(payload_kg)
    except (TypeError, ValueError):
        raise InvalidParameterError("payload_kg", payload_kg, "a mass >= 0 in kg") from None
    if not np.isfinite(value) or value < 0:
        raise InvalidParameterError("payload_kg", payload_kg, "a mass >= 0 in kg")
    return value


def point_mass_inertia(model: pin.Model, frame_id: int, mass_kg: float) -> tuple[int, pin.Inertia]:
    """The spatial inertia of a point mass at a frame, in the frame's parent joint.

    Returns:
        The joint index and the inertia to add to ``model.inertias[joint]``.
    """
    frame = model.frames[frame_id]
    return frame.parentJoint, pin.Inertia(mass_kg, frame.placement.translation.copy(), np.zeros((3, 3)))


def add_point_mass(model: pin.Model, frame_id: int, mass_kg: float) -> None:
    """Add (or, with a negative mass, remove) a point mass at a frame, in place."""
    joint, inertia = point_mass_inertia(model, frame_id, mass_kg)
    total = model.inertias[joint] + inertia
    if abs(total.mass) < 1e-12:  # removing exactly what was added: avoid round-off COM noise
        total = pin.Inertia(0.0, np.zeros(3), total.inertia)
    model.inertias[joint] = total


#: Frame names that say "end effector" (matched on the name, case-insensitive).
_TOOL_NAME = re.compile(r"(^|[_\-])(tool0|tool|tcp|ee|ee_link|end_effector|endeffector|eef)([_\-]|$)", re.IGNORECASE)
#: Names of gripper parts, never the default tool (their joints are locked).
_GRIPPER_NAME = re.compile(
    r"finger|gripper|knuckle|thumb|jaw|palm|index|middle|pinky|anchor|(^|_)(ring|little)(_|$)", re.IGNORECASE
)


def _default_tool_frame(model: pin.Model) -> str:
    """An end-effector frame: the deepest one named like ``tool0``, ``ee``, ``end_effector`` or ``*_ee``.

    Without one, the last frame of the deepest joint whose name is no gripper part (the tip of
    the arm, so that finger joints are locked), else of the deepest joint.
    """
    depth = {j: len(model.supports[j]) for j in range(model.njoints)}
    kinds = (pin.FrameType.OP_FRAME, pin.FrameType.BODY)
    named = [
        (depth[f.parentJoint], i)
        for i, f in enumerate(model.frames)
        if f.type in kinds and f.parentJoint > 0 and _TOOL_NAME.search(f.name) and not _GRIPPER_NAME.search(f.name)
    ]
    if named:
        return model.frames[max(named)[1]].name
    arm = [j for j in range(1, model.njoints) if not _GRIPPER_NAME.search(model.names[j])] or list(
        range(1, model.njoints)
    )
    deepest = max(arm, key=lambda j: depth[j])
    candidates = [f for f in model.frames if f.parentJoint == deepest]
    for frame in reversed(candidates):
        if frame.type in kinds and not _GRIPPER_NAME.search(frame.name):
            return frame.name
    return candidates[-1].name


def positional_rank(model: pin.Model, frame_id: int, seed: int = 0) -> int:
    """The largest rank of the frame's positional Jacobian over a few seeded configurations."""
    rng = np.random.default_rng(seed)
    data = model.createData()
    rank = 0
    for _ in range(6):
        q = pin.neutral(model)
        for j in range(1, model.njoints):
            joint = model.joints[j]
            angle = rng.uniform(-np.pi, np.pi)
            if joint.nq == 1:
                lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
                if np.isfinite(lo) and np.isfinite(hi) and hi > lo and hi - lo < 1e9:
                    angle = rng.uniform(lo, hi)
                q[joint.idx_q] = angle
            elif joint.nq == 2:
                q[joint.idx_q : joint.idx_q + 2] = [np.cos(angle), np.sin(angle)]
        jac = pin.computeFrameJacobian(model, data, q, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        jac = np.asarray(jac).reshape(6, model.nv)[:3]  # one joint: Pinocchio gives a vector
        sv = np.linalg.svd(jac, compute_uv=False)
        rank = max(rank, int(np.sum(sv > 1e-9 * max(sv[0], 1e-12))) if sv.size else 0)
    return rank


def _moving_tool_frame(model: pin.Model, frame_name: str) -> str:
    """The tool frame, or a frame at its body's centre of mass when that one moves in more directions.

    A URDF whose last link has no frame at its tip (a double pendulum's ``link2`` is the frame of
    joint 2 itself) gives a tool point that the last joint does not move; the link's centre of
    mass, when it reaches more directions of space, is used instead (added as ``tool_com``).
    """
    fid = model.getFrameId(frame_name)
    frame = model.frames[fid]
    joint = frame.parentJoint
    if joint == 0:
        return frame_name
    rank = positional_rank(model, fid)
    if rank >= min(3, len(model.supports[joint]) - 1):
        return frame_name
    name = "tool_com"
    if not model.existFrame(name):
        placement = pin.SE3(np.eye(3), model.inertias[joint].lever.copy())
        model.addFrame(pin.Frame(name, joint, frame.parentFrame, placement, pin.FrameType.OP_FRAME))
    com_id = model.getFrameId(name)
    return name if positional_rank(model, com_id) > rank else frame_name


def _reduce_to_chain(model: pin.Model, tool_frame: str, q_ref: np.ndarray) -> tuple[pin.Model, np.ndarray]:
    """Lock every joint that is not on the chain from the base to ``tool_frame``."""
    if not model.existFrame(tool_frame):
        raise UnknownNameError("frame", tool_frame, [f.name for f in model.frames])
    tip = model.frames[model.getFrameId(tool_frame)].parentJoint
    chain = set(model.supports[tip])
    locked = [j for j in range(1, model.njoints) if j not in chain]
    if not locked:
        return model, q_ref
    reduced = pin.buildReducedModel(model, locked, q_ref)
    keep: list[int] = []
    for j in range(1, model.njoints):
        if j in chain:
            joint = model.joints[j]
            keep.extend(range(joint.idx_q, joint.idx_q + joint.nq))
    return reduced, np.asarray(q_ref)[keep]


def _mid_range(model: pin.Model) -> np.ndarray:
    q = pin.neutral(model)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq == 1:
            lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
            if np.isfinite(lo) and np.isfinite(hi) and hi - lo < 1e9:
                q[joint.idx_q] = 0.5 * (lo + hi)
    return q


def load_robot(name_or_path: str | Path = "catalyst5", tool_frame: str | None = None) -> Robot:
    """Load a robot by name or from a URDF file.

    Args:
        name_or_path: ``"catalyst5"`` (the default, bundled), an example-robot-data
            name such as ``"ur5"`` or ``"panda"``, or the path of a URDF file.
        tool_frame: Frame where the tool sits. Defaults to ``"tool"`` when the
            model has one, a known frame for example-robot-data arms, else the
            last frame of the deepest joint.

    Returns:
        The :class:`Robot`, with joints off the base-to-tool chain locked.

    Raises:
        UnknownNameError: The name is neither bundled nor an example-robot-data robot.
        RobotLoadError: The file is missing or is not a serial arm of 1-DOF joints.
    """
    key = str(name_or_path)
    path = Path(key)
    if key in _BUNDLED:
        path = BUNDLED_URDF_DIR / _BUNDLED[key]
        model = _build_urdf(path)
        q_ref, name, source = _BUNDLED_REST.get(key, _mid_range(model)), key, str(path)
    elif path.suffix.lower() == ".urdf" or path.exists():
        if path.is_dir():
            raise RobotFileError(f"{str(path)!r} is a folder, not a URDF file (give a path to a .urdf file)")
        if not path.is_file():
            raise RobotFileError(f"URDF file {str(path)!r} does not exist (give a path to a .urdf file)")
        model = _build_urdf(path)
        q_ref, name, source = _mid_range(model), model.name or path.stem, str(path)
    else:
        model, q_ref = _load_erd(key)
        name, source = key, f"example-robot-data:{key}"
    if tool_frame is None:
        if model.existFrame("tool"):
            tool_frame = "tool"
        elif key in _ERD_TOOL_FRAMES and model.existFrame(_ERD_TOOL_FRAMES[key]):
            tool_frame = _ERD_TOOL_FRAMES[key]
        else:
            tool_frame = _default_tool_frame(model)
        tool_frame = _moving_tool_frame(model, tool_frame)
    full_names = [model.names[j] for j in range(1, model.njoints)]
    model, q_ref = _reduce_to_chain(model, tool_frame, q_ref)
    if model.nv == 0:
        raise RobotLoadError(f"robot {name!r} has no joint between its base and frame {tool_frame!r}")
    kept = {model.names[j] for j in range(1, model.njoints)}
    locked = tuple(n for n in full_names if n not in kept)
    q_rest = _inside_limits(model, q_ref)
    _check_inertia(model, q_rest, name)
    robot = Robot(name=name, model=model, tool_frame=tool_frame, q_rest=q_rest, source=source, locked_joints=locked)
    if key not in _BUNDLED:  # a copy of a known arm (another file, other names) gets its rest posture
        rest = preset(robot, "rest")
        if rest is not None:
            robot = dataclasses.replace(robot, q_rest=np.asarray(rest, dtype=float).copy())
    return robot


register_model("catalyst5", lambda: load_robot("catalyst5"))


def _check_inertia(model: pin.Model, q: np.ndarray, name: str) -> None:
    """Refuse a chain whose joint-space inertia M(q) is singular (links without ``<inertial>``), naming them.

    Raises:
        RobotLoadError: Some joint moves no mass or inertia.
    """
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    eig = np.linalg.eigvalsh(M)
    if eig.size and np.isfinite(eig).all() and eig[0] > 1e-12 * max(eig[-1], 1e-300):
        return
    massless = []
    for j in range(1, model.njoints):
        subtree = [k for k in range(j, model.njoints) if j in _ancestors(model, k)]
        if all(float(model.inertias[k].mass) <= 0.0 for k in subtree):
            bodies = [f.name for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY]
            massless.append(f"{model.names[j]} (link {', '.join(bodies) or '?'})")
    which = (
        f"joint(s) {'; '.join(massless)} move no mass"
        if massless
        else "its links' masses and inertias leave a direction of motion without inertia"
    )
    raise RobotLoadError(
        f"robot {name!r}: the joint-space inertia M(q) is singular: {which}; every moving link needs an "
        "<inertial> with a mass and an inertia in the URDF"
    )


def _ancestors(model: pin.Model, k: int) -> set[int]:
    out = set()
    while k > 0:
        out.add(k)
        k = model.parents[k]
    return out


def _inside_limits(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """The rest posture with each revolute angle moved by whole turns into its limits, if that helps.

    Some descriptions give a rest angle outside the joint's range but equal to one inside it
    modulo 2π (the Kinova's joint 3: −π/2 for a range of 0.33 to 5.95 rad); an angle that no
    turn brings inside is clipped.
    """
    q = np.asarray(q, dtype=float).copy()
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1:
            continue
        i = joint.idx_q
        lo, hi = float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo and abs(hi - lo) < 1e10) or lo <= q[i] <= hi:
            continue
        revolute = joint.shortname().startswith(("JointModelR", "JointModelRevolute"))
        if revolute:
            turns = np.ceil((lo - q[i]) / (2 * np.pi))
            wrapped = q[i] + 2 * np.pi * turns
            if lo <= wrapped <= hi:
                q[i] = wrapped
                continue
        q[i] = min(max(q[i], lo), hi)
    return q


def _build_urdf(path: Path) -> pin.Model:
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise RobotFileError(f"cannot parse URDF {str(path)!r}: {str(exc).splitlines()[0]}") from exc
    if model.njoints <= 1:
        raise RobotLoadError(f"URDF {str(path)!r} has no movable joint: an arm needs at least one")
    return model


def _load_erd(name: str) -> tuple[pin.Model, np.ndarray]:
    """An example-robot-data arm's model and reference posture: a private copy of one load per process.

    The model is read without the visual and collision geometry (:func:`_erd_model_only`): the
    meshes were most of a load's time, 0.3 to 2 s an arm (1 ms without them).
    """
    model, q_ref = _load_erd_once(name)
    return pin.Model(model), q_ref.copy()


@functools.lru_cache(maxsize=64)
def _load_erd_once(name: str) -> tuple[pin.Model, np.ndarray]:
    try:
        import example_robot_data as erd
        from example_robot_data.robots_loader import ROBOTS
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise RobotLoadError("example-robot-data is not installed: pip install example-robot-data-loaders") from exc
    if name not in ROBOTS:
        raise UnknownNameError("robot", name, fixed_base_robots())
    try:
        loaded = _erd_model_only(ROBOTS[name])
        if loaded is None:
            wrapper = erd.load(name)
            loaded = wrapper.model, wrapper.q0
    except Exception as exc:
        raise RobotLoadError(f"example-robot-data could not load {name!r}: {exc}") from exc
    model = loaded[0]
    if model.joints[1].shortname() == "JointModelFreeFlyer":
        raise RobotLoadError(f"{name!r} is a floating-base robot; sensorless_ctrl handles fixed-base serial arms")
    q_ref = np.asarray(loaded[1], dtype=float).copy()
    if name.startswith("ur") and not np.any(q_ref):
        q_ref = _ur_rest(model)
    return model, q_ref


def _erd_model_only(loader: Any) -> tuple[pin.Model, np.ndarray] | None:
    """An example-robot-data arm's model and reference posture as its loader makes them, without its geometry.

    The loader's own steps (``RobotLoader.__init__``): the URDF it names, read by
    ``pinocchio.buildModelFromUrdf`` (what ``RobotWrapper.BuildFromURDF`` reads the model with), and
    the reference posture (and rotor parameters) from its SRDF by example-robot-data's
    ``readParamsFromSrdf``; the visual and collision meshes, most of a load's time, are not read.
    None for a loader that does anything else (its own ``__init__``, an SDF, a free flyer): it is
    then loaded whole.
    """
    from os.path import join

    from example_robot_data.utils import RobotLoader, getModelPath, readParamsFromSrdf

    if loader.__init__ is not RobotLoader.__init__ or not loader.urdf_filename or loader.sdf_filename:
        return None
    if loader.free_flyer:
        return None
    df_path = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    model_path = loader.model_path if loader.model_path is not None else getModelPath(df_path, False)
    model = pin.buildModelFromUrdf(join(model_path, df_path))
    if loader.srdf_filename:
        srdf = join(model_path, loader.path, loader.srdf_subpath, loader.srdf_filename)
        q0 = readParamsFromSrdf(model, srdf, False, loader.has_rotor_parameters, loader.ref_posture)
    else:
        q0 = pin.neutral(model)
    return model, np.asarray(q0, dtype=float)


def _ur_rest(model: pin.Model) -> np.ndarray:
    """A non-singular elbow-up posture for the UR arms (their q0 is the stretched singularity)."""
    q = pin.neutral(model)
    angles = [0.0, -1.2, 1.6, -1.97, -1.57, 0.0]
    for k, j in enumerate(range(1, min(model.njoints, 7))):
        joint = model.joints[j]
        if joint.nq == 1:
            q[joint.idx_q] = angles[k]
        else:
            q[joint.idx_q : joint.idx_q + 2] = [np.cos(angles[k]), np.sin(angles[k])]
    return q
