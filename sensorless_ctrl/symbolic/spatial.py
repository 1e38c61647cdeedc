"""Spatial algebra on CasADi SX, in Pinocchio's conventions.

A motion is (v, ω) and a force (f, n), linear part first. A placement M = (R, p)
maps coordinates of a child frame to its parent: x_parent = R x_child + p.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = [
    "act_force",
    "act_inv_motion",
    "cross_force",
    "cross_motion",
    "inertia_times",
    "rotation_about",
]


def rotation_about(axis: np.ndarray, c: ca.SX, s: ca.SX) -> ca.SX:
    """Rotation by the angle whose cosine and sine are c, s about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return ca.SX(np.eye(3)) + s * ca.SX(k) + (1 - c) * ca.SX(k @ k)


def act_inv_motion(R: ca.SX, p: ca.SX, v: ca.SX, w: ca.SX) -> tuple[ca.SX, ca.SX]:
    """A parent-frame motion expressed in the child frame (Pinocchio's ``M.actInv(m)``)."""
    Rt = R.T
    return Rt @ (v - ca.cross(p, w)), Rt @ w


def act_force(R: ca.SX, p: ca.SX, f: ca.SX, n: ca.SX) -> tuple[ca.SX, ca.SX]:
    """A child-frame force expressed in the parent frame (Pinocchio's ``M.act(f)``)."""
    Rf = R @ f
    return Rf, R @ n + ca.cross(p, Rf)


def cross_motion(v1: ca.SX, w1: ca.SX, v2: ca.SX, w2: ca.SX) -> tuple[ca.SX, ca.SX]:
    """m1 × m2 for motions."""
    return ca.cross(w1, v2) + ca.cross(v1, w2), ca.cross(w1, w2)


def cross_force(v: ca.SX, w: ca.SX, f: ca.SX, n: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The dual cross product m ×* f (a motion acting on a force)."""
    return ca.cross(w, f), ca.cross(w, n) + ca.cross(v, f)


def inertia_times(
    mass: float | ca.SX, h: np.ndarray | ca.SX, inertia: np.ndarray | ca.SX, v: ca.SX, w: ca.SX
) -> tuple[ca.SX, ca.SX]:
    """The force I m of a spatial inertia on a motion (v, w).

    The inertia is given by its dynamic parameters at the frame's origin: the mass m, the first
    moment h = m c and the rotational inertia I about the origin (not the COM), so that
    f = m v − h × w and n = I w + h × v, linear in the parameters and defined for m = 0.
    """
    f = mass * v - ca.cross(h, w)
    n = ca.mtimes(inertia, w) + ca.cross(h, v)
    return f, n
