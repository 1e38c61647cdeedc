"""The CasADi backend: the same laws traced into SX expressions.

Array operations map to CasADi's (``fabs``, ``if_else``, ``fmax``, ``solve``, ...); model
operations call the symbolic dynamics of :mod:`sensorless_ctrl.symbolic.dynamics`, built
from the very Pinocchio model the backend is bound to, one function at a time and only when a
law asks for it. ⊕ and ⊖ are written per joint: a plain sum for revolute and prismatic
joints, a rotation of (cos θ, sin θ) for continuous ones (what ``pin.integrate`` and
``pin.difference`` do for these joints; the pip wheel of Pinocchio has no ``pinocchio.casadi``).
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from sensorless_ctrl.backend import Backend
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.symbolic.dynamics import dynamics_function, frame_function

__all__ = ["CasadiBackend", "sym_difference", "sym_integrate"]


def sym_difference(robot: Robot, q0: ca.SX, q1: ca.SX) -> ca.SX:
    """The displacement q1 ⊖ q0 [nv] for a serial arm of 1-DOF joints (continuous joints by their angle)."""
    model = robot.model
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        i = joint.idx_q
        if joint.nq == 1:
            out.append(q1[i] - q0[i])
        else:
            c0, s0, c1, s1 = q0[i], q0[i + 1], q1[i], q1[i + 1]
            out.append(ca.atan2(c0 * s1 - s0 * c1, c0 * c1 + s0 * s1))
    return ca.vertcat(*out)


def sym_integrate(robot: Robot, q: ca.SX, dv: ca.SX) -> ca.SX:
    """The configuration q ⊕ dv [nq]."""
    model = robot.model
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        i, k = joint.idx_q, joint.idx_v
        if joint.nq == 1:
            out.append(q[i] + dv[k])
        else:
            c, s = ca.cos(dv[k]), ca.sin(dv[k])
            out += [c * q[i] - s * q[i + 1], s * q[i] + c * q[i + 1]]
    return ca.vertcat(*out)


def _sx(x: Any) -> ca.SX:
    return x if isinstance(x, ca.SX) else ca.SX(ca.DM(x))


class CasadiBackend(Backend):
    """Symbolic tracing on CasADi SX.

    Args:
        robot: The model.
        payload: Provide :meth:`forward_dynamics` with a payload input (a point mass at the
            tool frame added to the model's inertia); the robot's own payload is removed first.
        inertias: Symbols of the link inertias (dynamic parameters, see
            :func:`~sensorless_ctrl.symbolic.dynamics.model_inertias`) to use instead of the
            model's: the functions then serve any mass perturbation of the model.
    """

    name = "casadi"
    symbolic = True
    sqrt = staticmethod(ca.sqrt)
    abs = staticmethod(ca.fabs)
    sign = staticmethod(ca.sign)
    tanh = staticmethod(ca.tanh)
    exp = staticmethod(ca.exp)
    floor = staticmethod(ca.floor)
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    maximum = staticmethod(ca.fmax)
    minimum = staticmethod(ca.fmin)
    solve = staticmethod(ca.solve)
    dot = staticmethod(ca.dot)

    def __init__(self, robot: Robot, payload: bool = False, inertias: ca.SX | None = None) -> None:
        super().__init__(robot.with_payload(0.0) if payload else robot)
        self._payload = payload
        self.inertias = inertias
        self._functions: dict[str, ca.Function] = {}

    def _fn(self, name: str) -> ca.Function:
        fn = self._functions.get(name)
        if fn is None:
            fn = dynamics_function(self.robot, name, self._payload, self.inertias is not None)
            self._functions[name] = fn
        return fn

    def where(self, condition: Any, a: Any, b: Any) -> ca.SX:
        """``a`` where ``condition`` holds, else ``b``, elementwise (``casadi.if_else``)."""
        return ca.if_else(_sx(condition), _sx(a), _sx(b))

    def zeros(self, n: int) -> ca.SX:
        """A column of ``n`` zeros."""
        return ca.SX.zeros(n)

    def eye(self, n: int) -> ca.SX:
        """The identity matrix of size ``n``."""
        return ca.SX.eye(n)

    def concat(self, *parts: Any) -> ca.SX:
        return ca.vertcat(*(_sx(p) for p in parts))

    def rnea(self, q: Any, v: Any, a: Any) -> ca.SX:
        """Inverse dynamics (Pinocchio's RNEA traced): the torque for the acceleration ``a``."""
        return self._call("rnea", q, v, a)

    def mass(self, q: Any) -> ca.SX:
        return self._call("crba", q)

    def mass_inverse(self, q: Any) -> ca.SX:
        M = self._call("crba", q)
        return ca.solve(M, ca.SX.eye(self.nv))

    def coriolis(self, q: Any, v: Any) -> ca.SX:
        return self._call("coriolis", q, v)

    def _frame_fn(self, name: str, frame: str | None) -> ca.Function:
        fid = self.frame_id(frame)
        key = f"{name}:{fid}"
        fn = self._functions.get(key)
        if fn is None:
            fn = self._functions[key] = frame_function(self.robot, name, fid)
        return fn

    def frame_placement(self, q: Any, frame: str | None = None) -> tuple[ca.SX, ca.SX]:
        p, R = self._frame_fn("frame_placement", frame)(_sx(q))
        return p, R

    def frame_jacobian(self, q: Any, frame: str | None = None) -> ca.SX:
        return self._frame_fn("frame_jacobian", frame)(_sx(q))

    def frame_jdot_v(self, q: Any, v: Any, frame: str | None = None) -> ca.SX:
        return self._frame_fn("frame_jdot_v", frame)(_sx(q), _sx(v))

    def nle(self, q: Any, v: Any) -> ca.SX:
        """The nonlinear effects C(q, v) v + g(q) (RNEA at zero acceleration)."""
        return self._call("nle", q, v)

    def gravity(self, q: Any) -> ca.SX:
        """The generalized gravity torque g(q) (RNEA at zero velocity and acceleration)."""
        return self._call("gravity", q)

    def aba(self, q: Any, v: Any, tau: Any) -> ca.SX:
        """Forward dynamics (Pinocchio's ABA traced): the acceleration under ``tau``."""
        return self._call("aba", q, v, tau)

    def forward_dynamics(self, payload_kg: Any) -> Any:
        def aba(q: Any, v: Any, tau: Any) -> ca.SX:
            return self._call("aba", q, v, tau, payload_kg=payload_kg)

        return aba

    def _call(self, name: str, *args: Any, payload_kg: Any = None) -> ca.SX:
        inputs = [_sx(x) for x in args]
        if self._payload:
            inputs.append(_sx(0.0 if payload_kg is None else payload_kg))
        if self.inertias is not None:
            inputs.append(self.inertias)
        return self._fn(name)(*inputs)

    def integrate(self, q: Any, dv: Any) -> ca.SX:
        """The configuration reached from ``q`` by the displacement ``dv`` (``pin.integrate``)."""
        if self.is_vector_space:
            out: ca.SX = q + dv
            return out
        return sym_integrate(self.robot, _sx(q), _sx(dv))

    def difference(self, q0: Any, q1: Any) -> ca.SX:
        """The displacement that takes ``q0`` to ``q1`` on the configuration manifold (``pin.difference``)."""
        if self.is_vector_space:
            out: ca.SX = q1 - q0
            return out
        return sym_difference(self.robot, _sx(q0), _sx(q1))
