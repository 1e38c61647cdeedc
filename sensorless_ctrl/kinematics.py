"""Forward kinematics of many configurations at once, for metrics and plots of the tool's path.

Pinocchio evaluates one configuration per call; a run's history has 10⁵ of them, and a Python loop
over ``framesForwardKinematics`` costs about 3 µs each. This evaluates the same chain of
placements (Pinocchio's model: joint placements, joint motions and the frame's placement) on
numpy arrays of configurations, every sample at once; it is tested against Pinocchio.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot, joint_motion

__all__ = ["frame_positions"]


Entry = np.ndarray | float


def _dot3(a: Sequence[Entry], b: Sequence[Entry]) -> Entry:
    """Σ a_j b_j, skipping the products with a constant 0 (most entries of a joint's motion and placement)."""
    out: Entry = 0.0
    for x, y in zip(a, b):
        if (isinstance(x, float) and x == 0.0) or (isinstance(y, float) and y == 0.0):
            continue
        out = out + x * y
    return out


def _product(R: Sequence[Sequence[Entry]], A: Sequence[Sequence[Entry]]) -> list[list[Entry]]:
    """R A for 3 × 3 matrices whose entries are arrays over the samples or constants."""
    return [[_dot3(R[i], [A[0][k], A[1][k], A[2][k]]) for k in range(3)] for i in range(3)]


def _apply(R: Sequence[Sequence[Entry]], x: Sequence[float]) -> list[Entry]:
    """R x for a constant vector x."""
    return [_dot3(R[i], x) for i in range(3)]


def _clean(values: list[float]) -> list[float]:
    """Constants with round-off zeros (|x| < 1e-15 of a unit rotation's entries) made exact 0.0."""
    return [0.0 if abs(x) < 1e-15 else float(x) for x in values]


def _rotation(axis: np.ndarray, c: np.ndarray, s: np.ndarray) -> list[list[np.ndarray | float]]:
    """Rot(axis, θ) with cos θ = c, sin θ = s, entry by entry: c I + s [axis]× + (1 − c) axis axisᵀ."""
    x, y, z = (float(a) for a in axis)
    if (x, y, z) in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):  # about a frame axis: 4 entries are 0 or 1
        k = (x, y, z).index(1.0)
        i, j = (k + 1) % 3, (k + 2) % 3
        out: list[list[Entry]] = [[0.0] * 3 for _ in range(3)]
        out[k][k] = 1.0
        out[i][i], out[i][j], out[j][i], out[j][j] = c, -s, s, c
        return out
    d = 1.0 - c
    return [
        [c + d * x * x, d * x * y - s * z, d * x * z + s * y],
        [d * y * x + s * z, c + d * y * y, d * y * z - s * x],
        [d * z * x - s * y, d * z * y + s * x, c + d * z * z],
    ]


def frame_positions(robot: Robot, q: np.ndarray, frame_id: int | None = None) -> np.ndarray:
    """The position in the world [m] of a frame (default: the tool's) for each configuration, (N, 3).

    The placements are composed entry by entry on arrays over the samples (each entry of a
    rotation is one array), which keeps every operation a pass over contiguous memory.

    Args:
        robot: The robot (1-DOF joints: revolute, prismatic, continuous).
        q: Configurations, (N, nq).
        frame_id: The frame's index in the model (default: the tool frame).
    """
    model = robot.model
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise InvalidParameterError("q", q.shape, f"configurations of shape (N, {model.nq})")
    frame = model.frames[robot.tool_frame_id if frame_id is None else frame_id]
    chain = list(model.supports[frame.parentJoint])[1:]  # the joints from the base to the frame's
    N = q.shape[0]
    R: list[list[Entry]] = [[1.0 if i == k else 0.0 for k in range(3)] for i in range(3)]
    p: list[Entry] = [0.0, 0.0, 0.0]
    cols = np.ascontiguousarray(q.T)
    for j in chain:
        joint = model.joints[j]
        X = model.jointPlacements[j]
        p = [a + b for a, b in zip(p, _apply(R, _clean(X.translation.tolist())))]
        R = _product(R, [_clean(row) for row in X.rotation.tolist()])
        kind, axis = joint_motion(joint)
        i = joint.idx_q
        if kind == "prismatic":
            p = [a + b * cols[i] for a, b in zip(p, _apply(R, _clean(axis.tolist())))]
        else:
            c, s = (np.cos(cols[i]), np.sin(cols[i])) if kind == "revolute" else (cols[i], cols[i + 1])
            R = _product(R, _rotation(axis, c, s))
    tip = _apply(R, _clean(frame.placement.translation.tolist()))
    return np.stack([np.broadcast_to(a + b, (N,)) for a, b in zip(p, tip)], axis=1)
