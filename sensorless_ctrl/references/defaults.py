"""Default paths: the paper's circle and rose on the Catalyst, and a sensible default on any robot.

The Catalyst's defaults (SPEC §6) sit where the tool, pointing down, reaches
comfortably: centre (0.30, 0, 0.50) m in the horizontal plane, in the elbow
branch that the rest posture selects (q2 ≈ 13°, q3 ≈ 65°). On that branch the
circle of radius 0.06 m needs q1 within ±11.5°, q2 in 12°–19°, q3 in 43°–80°,
q4 in −92°…−62°: every joint stays at least 12° (0.2 rad) inside its limits
(joint 3's upper limit is the closest), and joint 1 never wraps. The rose of
petal length 0.07 m needs q3 up to 82° (8° from its limit). Periods: 4 s for
the circle (2.4 laps in 10 s), 8 s for the rose (one full four-petal trace
plus a part), each after a 1 s quintic ramp from rest. Peak joint speeds stay
below 0.7 rad/s and accelerations below 2 rad/s², far below the A255's
3.67 rad/s and 8.7 rad/s² and below the differentiator's L (5 to 15 rad/s²).
"""

from __future__ import annotations

import numpy as np

from sensorless_ctrl.errors import UnknownNameError
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.references.paths import Circle, Path, Rose, Segment, TimeLaw
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.robot import Robot

__all__ = ["PAPER_PATHS", "default_path", "make_reference"]

#: The Catalyst's paper paths: (path, time law, tool axis).
PAPER_PATHS = {
    "circle": (Circle(center=(0.30, 0.0, 0.50), radius=0.06), TimeLaw(period_s=4.0, ramp_s=1.0)),
    "rose": (Rose(center=(0.30, 0.0, 0.50), amplitude=0.07), TimeLaw(period_s=8.0, ramp_s=1.0)),
}

_KINDS = ("circle", "rose", "segment")


def default_path(robot: Robot, kind: str) -> tuple[Path, TimeLaw, IKOptions]:
    """The default path of a kind for a robot, with its time law and IK options.

    On the Catalyst: the paper's paths with the tool pointing down. Elsewhere:
    the same shape, 0.05 m in size, horizontal, centred on the tool's position
    at the rest posture, with the tool axis free.
    """
    if kind not in _KINDS:
        raise UnknownNameError("path", kind, _KINDS)
    if robot.name == "catalyst5" and robot.nv == 5 and kind in PAPER_PATHS:
        path, law = PAPER_PATHS[kind]
        return path, law, IKOptions(tool_axis=(0.0, 0.0, -1.0))
    center = tuple(float(x) for x in robot.tool_position(robot.q_rest))
    normal = _least_mobile_direction(robot)
    plane = {"plane_normal": normal, "plane_x": (1.0, 0.0, 0.0) if abs(normal[0]) < 0.9 else (0.0, 1.0, 0.0)}
    if kind == "circle":
        path: Path = Circle(center=center, radius=0.05, **plane)
    elif kind == "rose":
        path = Rose(center=center, amplitude=0.05, **plane)
    else:
        path = Segment(start=center, end=tuple(np.add(center, (0.05, 0.05, 0.0))))
    period = 8.0 if kind == "rose" else 4.0
    return path, TimeLaw(period_s=period, ramp_s=1.0), IKOptions()


def _least_mobile_direction(robot: Robot) -> tuple[float, float, float]:
    """Vertical, unless the tool can never move along some direction (a planar arm): then that one.

    Checked at the rest posture and at a few seeded random configurations, so that a rest
    posture that happens to be singular does not tilt the plane.
    """
    import pinocchio as pin

    data = robot.model.createData()
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    normals = []
    for k in range(6):
        q = robot.q_rest if k == 0 else robot.from_coordinates(rng.uniform(lo, hi))
        jac = pin.computeFrameJacobian(
            robot.model, data, q, robot.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        u, s, _ = np.linalg.svd(jac[:3])
        if s.size == 3 and s[-1] >= 1e-6 * max(s[0], 1e-12):
            return (0.0, 0.0, 1.0)
        normals.append(u[:, -1])
    return tuple(float(x) for x in normals[0])


def make_reference(robot: Robot, kind: str = "circle", duration_s: float = 10.0) -> TaskSpaceReference:
    """The joint reference of a default path (see :func:`default_path`)."""
    path, law, ik = default_path(robot, kind)
    return TaskSpaceReference(robot=robot, path=path, time_law=law, duration_s=duration_s, ik=ik)
