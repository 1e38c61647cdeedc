"""Symbolic rigid-body dynamics in CasADi, from the very Pinocchio model that is simulated.

Pinocchio's pip wheel has no ``pinocchio.casadi`` (upstream: "Casadi packaging on PyPI / pip is
not compatible with pinocchio yet", stack-of-tasks/pinocchio issue 2759), so the functions are
built here by traversing the model (parents, joint placements, joint types and axes, inertias)
with spatial algebra on CasADi SX:

* ``rnea(q, v, a) -> tau``: recursive Newton–Euler, gravity included;
* ``crba(q) -> M``: the joint-space inertia, ∂τ/∂a of the RNEA (exact: τ is linear in a);
* ``coriolis(q, v) -> C``: Christoffel symbols of M, the convention of Pinocchio's
  ``computeCoriolisMatrix`` (Ṁ − 2C is skew-symmetric);
* ``gravity(q) -> g``, ``nle(q, v) -> h``;
* ``aba(q, v, tau) -> a``: forward dynamics, M⁻¹(τ − h) by a symbolic linear solve;
* ``fk_tool(q) -> (p, R)`` and ``jacobian_tool(q) -> J`` (6 × nv, LOCAL_WORLD_ALIGNED, linear rows first);
* of any frame (:func:`frame_function`): its placement, its Jacobian and J̇(q, v) v.

Supported joints: revolute about X, Y, Z or any axis, prismatic along X, Y, Z or any axis,
and continuous (unbounded) revolute joints, whose configuration is (cos θ, sin θ).
With ``payload_input=True`` the functions take one more input, ``payload_kg``, a point mass
at the tool frame added to the model's own inertia.

Where ``pinocchio.casadi`` is importable (a conda install), :func:`build_dynamics` can use it
instead (``backend="pinocchio"``); by default ("auto") the native builder is used, and the two
are tested against each other when both exist.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, cast

import casadi as ca
import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import MissingDependencyError, UnknownNameError
from sensorless_ctrl.robot import Robot, joint_motion
from sensorless_ctrl.symbolic.spatial import (
    act_force,
    act_inv_motion,
    cross_force,
    cross_motion,
    inertia_times,
    rotation_about,
)

__all__ = [
    "DYNAMICS_FUNCTIONS",
    "FRAME_FUNCTIONS",
    "SymbolicModel",
    "build_dynamics",
    "dynamics_function",
    "frame_function",
    "model_inertias",
    "pinocchio_casadi_available",
    "point_mass_parameters",
]

#: The functions :class:`SymbolicModel` provides, by name.
DYNAMICS_FUNCTIONS = ("rnea", "crba", "coriolis", "gravity", "nle", "aba", "fk_tool", "jacobian_tool")


def pinocchio_casadi_available() -> bool:
    """True when ``pinocchio.casadi`` can be imported (not with the pip wheel)."""
    try:
        import pinocchio.casadi  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True, eq=False)
class SymbolicModel:
    """CasADi functions of one robot model.

    Attributes:
        robot: The robot (and so the exact model, payload and masses) they were built from.
        functions: Name → :class:`casadi.Function` (see :data:`DYNAMICS_FUNCTIONS`).
        backend: "native" or "pinocchio".
        payload_input: Whether every function takes a ``payload_kg`` input.
    """

    robot: Robot
    functions: dict[str, ca.Function]
    backend: str
    payload_input: bool

    def __getitem__(self, name: str) -> ca.Function:
        try:
            return self.functions[name]
        except KeyError:
            raise UnknownNameError("symbolic function", name, list(self.functions)) from None


class _Builder:
    """Expressions of one model on symbols q, v, a (and payload)."""

    def __init__(self, robot: Robot, q: ca.SX, payload: ca.SX | None, inertias: ca.SX | None = None) -> None:
        self.robot = robot
        self.model = robot.model
        self.q = q
        self.payload = payload
        # Link inertias as dynamic parameters π (10 per joint, Pinocchio's order): the model's, or symbols.
        self.inertias = ca.SX(ca.DM(model_inertias(robot))) if inertias is None else inertias
        model = self.model
        self.joints = []
        for j in range(1, model.njoints):
            joint = model.joints[j]
            kind, axis = joint_motion(joint)
            self.joints.append((j, model.parents[j], joint.idx_q, joint.idx_v, kind, axis))
        self.tool = model.frames[robot.tool_frame_id]
        # Placements of each joint relative to its parent, as functions of q.
        self.li = {}
        for j, _parent, iq, _iv, kind, axis in self.joints:
            X = model.jointPlacements[j]
            R0, p0 = ca.SX(X.rotation), ca.SX(X.translation)
            if kind == "revolute":
                Rj, pj = rotation_about(axis, ca.cos(q[iq]), ca.sin(q[iq])), ca.SX.zeros(3)
            elif kind == "continuous":
                Rj, pj = rotation_about(axis, q[iq], q[iq + 1]), ca.SX.zeros(3)
            else:
                Rj, pj = ca.SX.eye(3), ca.SX(axis) * q[iq]
            self.li[j] = (R0 @ Rj, p0 + R0 @ pj)

    def subspace(self, kind: str, axis: np.ndarray) -> tuple[ca.SX, ca.SX]:
        """(linear, angular) parts of the joint's motion subspace S."""
        a = ca.SX(axis)
        return (a, ca.SX.zeros(3)) if kind == "prismatic" else (ca.SX.zeros(3), a)

    def inertia(self, j: int) -> tuple[ca.SX, ca.SX, ca.SX]:
        """(m, h = m c, I about the joint frame's origin) of body j, the payload included."""
        k = 10 * (j - 1)
        pi = self.inertias[k : k + 10]
        if self.payload is not None and j == self.tool.parentJoint:
            # A point mass at the tool frame's origin adds linearly to the dynamic parameters.
            pi = pi + self.payload * ca.SX(ca.DM(point_mass_parameters(self.tool.placement.translation)))
        m, h = pi[0], pi[1:4]
        rot = ca.vertcat(
            ca.horzcat(pi[4], pi[5], pi[7]), ca.horzcat(pi[5], pi[6], pi[8]), ca.horzcat(pi[7], pi[8], pi[9])
        )
        return m, h, rot

    def rnea(self, v: ca.SX, a: ca.SX, gravity: bool = True) -> ca.SX:
        g = np.asarray(self.model.gravity.linear) if gravity else np.zeros(3)
        vel = {0: (ca.SX.zeros(3), ca.SX.zeros(3))}
        acc = {0: (ca.SX(-g), ca.SX.zeros(3))}
        forces = {}
        for j, parent, _iq, iv, kind, axis in self.joints:
            R, p = self.li[j]
            s_lin, s_ang = self.subspace(kind, axis)
            vp_lin, vp_ang = act_inv_motion(R, p, *vel[parent])
            v_lin, v_ang = vp_lin + s_lin * v[iv], vp_ang + s_ang * v[iv]
            ap_lin, ap_ang = act_inv_motion(R, p, *acc[parent])
            c_lin, c_ang = cross_motion(v_lin, v_ang, s_lin * v[iv], s_ang * v[iv])
            a_lin, a_ang = ap_lin + s_lin * a[iv] + c_lin, ap_ang + s_ang * a[iv] + c_ang
            vel[j], acc[j] = (v_lin, v_ang), (a_lin, a_ang)
            mass, h, rot = self.inertia(j)
            f, n = inertia_times(mass, h, rot, a_lin, a_ang)
            hv_f, hv_n = inertia_times(mass, h, rot, v_lin, v_ang)
            xf, xn = cross_force(v_lin, v_ang, hv_f, hv_n)
            forces[j] = (f + xf, n + xn)
        tau: list[Any] = [None] * self.model.nv
        for j, parent, _iq, iv, kind, axis in reversed(self.joints):
            f, n = forces[j]
            s_lin, s_ang = self.subspace(kind, axis)
            tau[iv] = ca.dot(s_lin, f) + ca.dot(s_ang, n)
            if parent > 0:
                R, p = self.li[j]
                pf, pn = act_force(R, p, f, n)
                forces[parent] = (forces[parent][0] + pf, forces[parent][1] + pn)
        armature = np.asarray(self.model.armature, dtype=float)
        for _j, _parent, _iq, iv, _kind, _axis in self.joints:
            if armature[iv] != 0:  # the rotor's inertia through the gear, as Pinocchio's RNEA counts it
                tau[iv] = tau[iv] + float(armature[iv]) * a[iv]
        return cast(ca.SX, ca.vertcat(*tau))  # every entry is an SX expression

    def placements(self) -> dict[int, tuple[ca.SX, ca.SX]]:
        """OMi of every joint."""
        out = {0: (ca.SX.eye(3), ca.SX.zeros(3))}
        for j, parent, *_ in self.joints:
            Rp, pp = out[parent]
            R, p = self.li[j]
            out[j] = (Rp @ R, pp + Rp @ p)
        return out

    def tool_placement(self, frame_id: int | None = None) -> tuple[ca.SX, ca.SX]:
        """(R, p) of a frame (default the tool's) in the world."""
        frame = self.tool if frame_id is None else self.model.frames[frame_id]
        oMi = self.placements()
        R, p = oMi[frame.parentJoint]
        F = frame.placement
        return R @ ca.SX(F.rotation), p + R @ ca.SX(F.translation)

    def tool_jacobian(self, frame_id: int | None = None) -> ca.SX:
        """The frame's (default the tool's) Jacobian, LOCAL_WORLD_ALIGNED, linear rows first [6 × nv]."""
        frame = self.tool if frame_id is None else self.model.frames[frame_id]
        oMi = self.placements()
        _, p_tool = self.tool_placement(frame_id)
        support = set(self.model.supports[frame.parentJoint])
        cols = []
        for j, _parent, _iq, _iv, kind, axis in self.joints:
            if j not in support:
                cols.append(ca.SX.zeros(6))
                continue
            R, p = oMi[j]
            s_lin, s_ang = self.subspace(kind, axis)
            w = R @ s_ang
            v = R @ s_lin + ca.cross(p, w)  # world motion at the world origin
            cols.append(ca.vertcat(v + ca.cross(w, p_tool), w))
        return ca.horzcat(*cols)


def model_inertias(robot: Robot) -> np.ndarray:
    """The link inertias of a robot as dynamic parameters, 10 per joint (Pinocchio's order), [10 nv]."""
    model = robot.model
    return np.concatenate([np.asarray(model.inertias[j].toDynamicParameters()) for j in range(1, model.njoints)])


def point_mass_parameters(position: np.ndarray) -> np.ndarray:
    """The dynamic parameters of a unit point mass at ``position`` (in the body's frame)."""
    c = np.asarray(position, dtype=float)
    rot = c @ c * np.eye(3) - np.outer(c, c)
    return np.array([1.0, *c, rot[0, 0], rot[0, 1], rot[1, 1], rot[0, 2], rot[1, 2], rot[2, 2]])


def _native(
    robot: Robot, payload_input: bool, names: tuple[str, ...] = DYNAMICS_FUNCTIONS, inertia_input: bool = False
) -> dict[str, ca.Function]:
    model = robot.model
    nq, nv = model.nq, model.nv
    q, v, a, tau = ca.SX.sym("q", nq), ca.SX.sym("v", nv), ca.SX.sym("a", nv), ca.SX.sym("tau", nv)
    m = ca.SX.sym("payload_kg") if payload_input else None
    pi = ca.SX.sym("inertias", 10 * nv) if inertia_input else None
    b = _Builder(robot, q, m, pi)
    extra: list[ca.SX] = []
    extra_names: list[str] = []
    if m is not None:
        extra, extra_names = [m], ["payload_kg"]
    if pi is not None:
        extra, extra_names = [*extra, pi], [*extra_names, "inertias"]
    cache: dict[str, ca.SX] = {}

    def mass() -> ca.SX:
        if "M" not in cache:
            M = ca.jacobian(b.rnea(ca.SX.zeros(nv), a, gravity=False), a)
            M = ca.substitute(M, a, ca.SX.zeros(nv))
            cache["M"] = 0.5 * (M + M.T)
        return cache["M"]

    def nle() -> ca.SX:
        if "h" not in cache:
            cache["h"] = b.rnea(v, ca.SX.zeros(nv))
        return cache["h"]

    def coriolis() -> ca.SX:
        # Christoffel symbols: C[k, j] = Σ_i ½ (∂M_kj/∂θ_i + ∂M_ki/∂θ_j − ∂M_ij/∂θ_k) v_i, with
        # derivatives along the joint coordinates θ (the tangent directions of the configuration).
        dM = _tangent_derivatives(robot, mass(), q)
        C = ca.SX.zeros(nv, nv)
        for k in range(nv):
            for j in range(nv):
                C[k, j] = sum(0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * v[i] for i in range(nv))
        return C

    io = {
        "rnea": lambda: ([q, v, a], ["q", "v", "a"], [b.rnea(v, a)], ["tau"]),
        "crba": lambda: ([q], ["q"], [mass()], ["M"]),
        "coriolis": lambda: ([q, v], ["q", "v"], [coriolis()], ["C"]),
        "gravity": lambda: ([q], ["q"], [b.rnea(ca.SX.zeros(nv), ca.SX.zeros(nv))], ["g"]),
        "nle": lambda: ([q, v], ["q", "v"], [nle()], ["nle"]),
        "aba": lambda: ([q, v, tau], ["q", "v", "tau"], [ca.solve(mass(), tau - nle())], ["a"]),
        "fk_tool": lambda: ([q], ["q"], list(b.tool_placement())[::-1], ["p", "R"]),
        "jacobian_tool": lambda: ([q], ["q"], [b.tool_jacobian()], ["J"]),
    }
    out = {}
    for name in names:
        ins, in_names, outs, out_names = io[name]()
        out[name] = ca.Function(name, ins + extra, outs, in_names + extra_names, out_names)
    return out


#: The kinematic functions of one frame, by name: :func:`frame_function` builds them.
FRAME_FUNCTIONS = ("frame_placement", "frame_jacobian", "frame_jdot_v")


def frame_function(robot: Robot, name: str, frame_id: int) -> ca.Function:
    """A kinematic function of the frame ``frame_id`` of the robot's model.

    * ``frame_placement(q) -> (p, R)``: the frame's position and rotation in the world;
    * ``frame_jacobian(q) -> J`` [6 × nv]: LOCAL_WORLD_ALIGNED, linear rows first (Pinocchio's
      ``getFrameJacobian``), so that (ṗ, ω) = J v;
    * ``frame_jdot_v(q, v) -> Jdv`` [6]: J̇(q, v) v, the frame's classical acceleration at zero joint
      acceleration (Pinocchio's ``getFrameClassicalAcceleration`` with a = 0), so that
      (p̈, ω̇) = J a + J̇ v. It is the derivative of J(q) v along v (v held), by the chain rule
      through the joint coordinates: exact, on continuous joints too.
    """
    if name not in FRAME_FUNCTIONS:
        raise UnknownNameError("frame function", name, list(FRAME_FUNCTIONS))
    model = robot.model
    if not 0 <= frame_id < model.nframes:
        raise UnknownNameError("frame", str(frame_id), [f.name for f in model.frames])
    q, v = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv)
    b = _Builder(robot, q, None)
    if name == "frame_placement":
        R, p = b.tool_placement(frame_id)
        return ca.Function(name, [q], [p, R], ["q"], ["p", "R"])
    J = b.tool_jacobian(frame_id)
    if name == "frame_jacobian":
        return ca.Function(name, [q], [J], ["q"], ["J"])
    Jv = J @ v
    dJv = _tangent_derivatives(robot, Jv, q)
    jdot_v = sum((dJv[i] * v[i] for i in range(model.nv)), ca.SX.zeros(6))
    return ca.Function(name, [q, v], [jdot_v], ["q", "v"], ["Jdv"])


def dynamics_function(robot: Robot, name: str, payload_input: bool = False, inertia_input: bool = False) -> ca.Function:
    """One of the functions of :func:`build_dynamics`, built alone (e.g. ``aba`` without the Coriolis matrix).

    With ``inertia_input`` the function takes one more input, ``inertias``: the link inertias as
    dynamic parameters (:func:`model_inertias`), so that one function serves every mass perturbation.
    """
    if name not in DYNAMICS_FUNCTIONS:
        raise UnknownNameError("symbolic function", name, list(DYNAMICS_FUNCTIONS))
    return _native(robot, payload_input, (name,), inertia_input)[name]


def _tangent_derivatives(robot: Robot, expr: ca.SX, q: ca.SX) -> list[ca.SX]:
    """∂expr/∂θ_i for each joint coordinate, by the chain rule through q(θ)."""
    model = robot.model
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        iq = joint.idx_q
        if joint.nq == 1:
            out.append(ca.jacobian(ca.vec(expr), q[iq]).reshape(expr.shape))
        else:  # (cos θ, sin θ): d/dθ = −sin θ ∂/∂c + cos θ ∂/∂s
            dc = ca.jacobian(ca.vec(expr), q[iq]).reshape(expr.shape)
            ds = ca.jacobian(ca.vec(expr), q[iq + 1]).reshape(expr.shape)
            out.append(-q[iq + 1] * dc + q[iq] * ds)
    return out


def _pinocchio_backend(robot: Robot, payload_input: bool) -> dict[str, ca.Function]:  # pragma: no cover - conda only
    try:
        import pinocchio.casadi as cpin
    except ImportError as exc:
        raise MissingDependencyError(
            "pinocchio.casadi is not available (Pinocchio's pip wheel does not ship it; "
            "install Pinocchio from conda-forge, or use backend='native')"
        ) from exc
    if payload_input:
        raise MissingDependencyError("payload_input is only supported by the native backend")
    cmodel = cpin.Model(robot.model)
    cdata = cmodel.createData()
    nq, nv = robot.nq, robot.nv
    q, v, a, tau = ca.SX.sym("q", nq), ca.SX.sym("v", nv), ca.SX.sym("a", nv), ca.SX.sym("tau", nv)
    fid = robot.tool_frame_id
    rnea = cpin.rnea(cmodel, cdata, q, v, a)
    M = cpin.crba(cmodel, cdata, q)
    M = ca.triu(M) + ca.triu(M, False).T
    C = cpin.computeCoriolisMatrix(cmodel, cdata, q, v)
    g = cpin.computeGeneralizedGravity(cmodel, cdata, q)
    h = cpin.nonLinearEffects(cmodel, cdata, q, v)
    acc = cpin.aba(cmodel, cdata, q, v, tau)
    cpin.framesForwardKinematics(cmodel, cdata, q)
    placement = cdata.oMf[fid]
    J = cpin.computeFrameJacobian(cmodel, cdata, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return {
        "rnea": ca.Function("rnea", [q, v, a], [rnea], ["q", "v", "a"], ["tau"]),
        "crba": ca.Function("crba", [q], [M], ["q"], ["M"]),
        "coriolis": ca.Function("coriolis", [q, v], [C], ["q", "v"], ["C"]),
        "gravity": ca.Function("gravity", [q], [g], ["q"], ["g"]),
        "nle": ca.Function("nle", [q, v], [h], ["q", "v"], ["nle"]),
        "aba": ca.Function("aba", [q, v, tau], [acc], ["q", "v", "tau"], ["a"]),
        "fk_tool": ca.Function("fk_tool", [q], [placement.translation, placement.rotation], ["q"], ["p", "R"]),
        "jacobian_tool": ca.Function("jacobian_tool", [q], [J], ["q"], ["J"]),
    }


def build_dynamics(
    robot: Robot,
    backend: Literal["auto", "native", "pinocchio"] = "auto",
    payload_input: bool = False,
) -> SymbolicModel:
    """CasADi functions of a robot's dynamics and tool kinematics.

    Args:
        robot: The robot; its model as it is (payload and mass factors included).
        backend: "native" (spatial algebra here), "pinocchio" (``pinocchio.casadi``), or
            "auto" (native; the pip wheel has no ``pinocchio.casadi``).
        payload_input: Add an input ``payload_kg``: a point mass at the tool frame (native only).

    Returns:
        The :class:`SymbolicModel`.
    """
    if backend not in ("auto", "native", "pinocchio"):
        raise UnknownNameError("symbolic backend", backend, ["auto", "native", "pinocchio"])
    if backend == "pinocchio":
        return SymbolicModel(robot, _pinocchio_backend(robot, payload_input), "pinocchio", payload_input)
    return SymbolicModel(robot, _native(robot, payload_input), "native", payload_input)
