"""The control laws as CasADi functions, one sample each, with named inputs and outputs.

One step of the differentiator, of the super-twisting controller and of DO-CTC: state in,
state and torque out.

They are built from the same objects the simulation uses (the observer's and controller's
gains, the controller's own robot model), so a user deploys the exact law they simulated.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from sensorless_ctrl.controllers.do_ctc import DisturbanceObserverCTC
from sensorless_ctrl.controllers.super_twisting import SuperTwisting
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers.levant import LevantDifferentiator
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.symbolic.dynamics import build_dynamics

__all__ = ["do_ctc_step", "levant_step", "super_twisting_step", "sym_difference", "sym_integrate"]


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


def levant_step(observer: LevantDifferentiator) -> ca.Function:
    """One sample of the first-order differentiator: (z0, z1, y) → (z0_next, z1_next)."""
    if not isinstance(observer, LevantDifferentiator):
        raise InvalidParameterError("observer", type(observer).__name__, "a LevantDifferentiator")
    robot = observer.robot
    nq, nv = robot.nq, robot.nv
    z0, z1, y = ca.SX.sym("z0", nq), ca.SX.sym("z1", nv), ca.SX.sym("y", nq)
    h = observer.dt_s
    k1, k2 = ca.DM(observer.k1), ca.DM(observer.k2)
    if observer.scheme == "implicit":
        b = sym_difference(robot, y, sym_integrate(robot, z0, h * z1))
        sigma, zeta = [], []
        for i in range(nv):
            h2k2 = h * h * float(k2[i])
            ab = ca.fabs(b[i])
            s = 0.5 * (-h * float(k1[i]) + ca.sqrt((h * float(k1[i])) ** 2 + 4 * ca.fmax(ab - h2k2, 0)))
            inside = ab <= h2k2
            sigma.append(ca.if_else(inside, 0, ca.sign(b[i]) * s * s))
            zeta.append(ca.if_else(inside, b[i] / h2k2, ca.sign(b[i])))
        z1n = z1 - h * k2 * ca.vertcat(*zeta)
        z0n = sym_integrate(robot, y, ca.vertcat(*sigma))
    else:
        e = sym_difference(robot, y, z0)
        sgn = ca.sign(e)
        dz0 = -k1 * ca.sqrt(ca.fabs(e)) * sgn + z1
        z1n = z1 - h * k2 * sgn
        z0n = sym_integrate(robot, z0, h * dz0)
    return ca.Function("levant_step", [z0, z1, y], [z0n, z1n], ["z0", "z1", "y"], ["z0_next", "z1_next"])


def _reference_symbols(robot: Robot) -> tuple[ca.SX, ...]:
    return (
        ca.SX.sym("q_hat", robot.nq),
        ca.SX.sym("v_hat", robot.nv),
        ca.SX.sym("qd", robot.nq),
        ca.SX.sym("dqd", robot.nv),
        ca.SX.sym("ddqd", robot.nv),
    )


def _clip(controller: SuperTwisting | DisturbanceObserverCTC, tau: ca.SX) -> ca.SX:
    if not controller.saturate:
        return tau
    lim = np.where(np.isfinite(controller.model.effort_limit), controller.model.effort_limit, 1e300)
    return ca.fmin(ca.fmax(tau, -ca.DM(lim)), ca.DM(lim))


def super_twisting_step(controller: SuperTwisting) -> ca.Function:
    """One sample of the super-twisting controller: (w, q_hat, v_hat, qd, dqd, ddqd) → (w_next, tau)."""
    if not isinstance(controller, SuperTwisting):
        raise InvalidParameterError("controller", type(controller).__name__, "a SuperTwisting controller")
    robot = controller.model
    rnea = build_dynamics(robot)["rnea"]
    w = ca.SX.sym("w", robot.nv)
    q_hat, v_hat, qd, dqd, ddqd = _reference_symbols(robot)
    a, b, c = ca.DM(controller.a), ca.DM(controller.b), ca.DM(controller.c)
    e = sym_difference(robot, q_hat, qd)
    edot = dqd - v_hat
    sigma = c * e + edot
    sgn = ca.sign(sigma)
    v = a * ca.sqrt(ca.fabs(sigma)) * sgn + w
    tau = _clip(controller, rnea(q_hat, v_hat, v + c * edot + ddqd))
    return ca.Function(
        "super_twisting_step",
        [w, q_hat, v_hat, qd, dqd, ddqd],
        [w + controller.dt_s * b * sgn, tau],
        ["w", "q_hat", "v_hat", "qd", "dqd", "ddqd"],
        ["w_next", "tau"],
    )


def do_ctc_step(controller: DisturbanceObserverCTC) -> ca.Function:
    """One sample of DO-CTC: (z, q_hat, v_hat, qd, dqd, ddqd) → (z_next, tau, d_hat)."""
    if not isinstance(controller, DisturbanceObserverCTC):
        raise InvalidParameterError("controller", type(controller).__name__, "a DisturbanceObserverCTC controller")
    robot = controller.model
    dyn = build_dynamics(robot)
    z = ca.SX.sym("z", robot.nv)
    q_hat, v_hat, qd, dqd, ddqd = _reference_symbols(robot)
    K, kp, kv = ca.DM(controller.K), ca.DM(controller.kp), ca.DM(controller.kv)
    p = K * v_hat
    d_hat = z + p
    e = sym_difference(robot, q_hat, qd)
    M = dyn["crba"](q_hat)
    nle = dyn["nle"](q_hat, v_hat)
    tau = _clip(controller, M @ (ddqd + kv * (dqd - v_hat) + kp * e) + nle - d_hat)
    z_next = z + controller.dt_s * K * ca.solve(M, nle - tau - p - z)
    return ca.Function(
        "do_ctc_step",
        [z, q_hat, v_hat, qd, dqd, ddqd],
        [z_next, tau, d_hat],
        ["z", "q_hat", "v_hat", "qd", "dqd", "ddqd"],
        ["z_next", "tau", "d_hat"],
    )
