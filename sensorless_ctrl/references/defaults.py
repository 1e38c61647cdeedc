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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

from sensorless_ctrl.errors import UnknownNameError
from sensorless_ctrl.presets import preset, register_preset
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.references.paths import Circle, Path, Rose, Segment, TimeLaw
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.robot import Robot

__all__ = [
    "PAPER_PATHS",
    "PATH_KINDS",
    "SIZES_M",
    "PathKind",
    "WorkspaceChoice",
    "choose_workspace",
    "default_path",
    "make_reference",
    "search_workspace",
]

#: The Catalyst's paper paths: (path, time law, tool axis).
PAPER_PATHS = {
    "circle": (Circle(center=(0.30, 0.0, 0.50), radius=0.06), TimeLaw(period_s=4.0, ramp_s=1.0)),
    "rose": (Rose(center=(0.30, 0.0, 0.50), amplitude=0.07), TimeLaw(period_s=8.0, ramp_s=1.0)),
}
register_preset("catalyst5", "paths", PAPER_PATHS)

#: The path kinds a scenario file can name (each has a default for every robot).
PathKind = Literal["circle", "rose", "segment"]
PATH_KINDS: tuple[str, ...] = get_args(PathKind)


def default_path(robot: Robot, kind: str) -> tuple[Path, TimeLaw, IKOptions]:
    """The default path of a kind for a robot, with its time law and IK options.

    On the Catalyst: the paper's paths with the tool pointing down. Elsewhere: the same shape,
    0.05 m in size (smaller if that does not fit), horizontal (or in the plane of a planar arm),
    with the tool axis free, where a search of the workspace finds it feasible
    (:func:`choose_workspace`).
    """
    if kind not in PATH_KINDS:
        raise UnknownNameError("path", kind, PATH_KINDS)
    paths = preset(robot, "paths", {})
    if kind in paths:
        path, law = paths[kind]
        return path, law, IKOptions(tool_axis=(0.0, 0.0, -1.0))
    choice = choose_workspace(robot, kind)
    return choice.path, choice.time_law, choice.ik


@dataclass(frozen=True)
class WorkspaceChoice:
    """The default path chosen for an arm by :func:`choose_workspace`, and why.

    Attributes:
        path: The path.
        time_law: Its time law.
        ik: IK options (the posture the search found the path from).
        size_m: Radius (circle), petal length (rose) or length (segment) [m].
        manipulability: The tool's positional manipulability at the centre's posture.
        margin_rad: The smallest distance of that posture to a joint limit [rad] (inf if none).
        candidates: Postures tried.
        note: What was chosen, in one line.
    """

    path: Path
    time_law: TimeLaw
    ik: IKOptions
    size_m: float
    manipulability: float
    margin_rad: float
    candidates: int
    note: str


#: Path sizes tried, largest first [m]: an arm that cannot trace one gets the next.
SIZES_M = (0.05, 0.035, 0.025, 0.015, 0.01)


#: Searches already made in this process: an arm's default path is asked for by every scenario
#: built on it (``check`` builds one per loop), and the search costs seconds of IK.
_CHOICES: dict[tuple[Any, ...], WorkspaceChoice] = {}
_CHOICES_KEPT = 64


def choose_workspace(robot: Robot, kind: str, n_candidates: int = 24, seed: int = 0) -> WorkspaceChoice:
    """A feasible default path for any arm (see :func:`search_workspace`), remembered per model content.

    The search is deterministic, so its result is kept for the process, keyed by what it reads:
    the model's content (:attr:`Robot.content_hash`), its rest posture, speed and acceleration
    limits and gravity, the path kind, ``n_candidates`` and ``seed``.
    """
    key = (
        robot.content_hash,
        np.asarray(robot.q_rest, dtype=float).tobytes(),
        np.asarray(robot.velocity_limit, dtype=float).tobytes(),
        np.asarray(robot.acceleration_limit, dtype=float).tobytes(),
        np.asarray(robot.model.gravity.linear, dtype=float).tobytes(),
        kind,
        int(n_candidates),
        int(seed),
    )
    choice = _CHOICES.get(key)
    if choice is None:
        choice = search_workspace(robot, kind, n_candidates, seed)
        if len(_CHOICES) >= _CHOICES_KEPT:
            _CHOICES.pop(next(iter(_CHOICES)))
        _CHOICES[key] = choice
    return choice


def search_workspace(robot: Robot, kind: str, n_candidates: int = 24, seed: int = 0) -> WorkspaceChoice:
    """A feasible default path for any arm, found by a seeded search of its workspace.

    Candidate postures (the rest posture and ``n_candidates`` seeded random ones inside the limits)
    are ranked by the tool's positional manipulability times their distance to the joint limits
    (normalised by each joint's range); the path is centred on the tool's position at the best
    postures in turn, in the horizontal plane (in the arm's own plane for a planar arm), and the
    largest size of :data:`SIZES_M` whose IK succeeds inside the limits, from that posture, on a
    coarse grid of the path, is kept. Deterministic for a given seed.

    Raises:
        WorkspaceError: No candidate posture carries any of the sizes.
    """
    import pinocchio as pin

    from sensorless_ctrl.errors import SensorlessCtrlError, WorkspaceError
    from sensorless_ctrl.references.ik import solve_path_ik
    from sensorless_ctrl.references.paths import timed
    from sensorless_ctrl.robot import positional_rank

    rank = positional_rank(robot.model, robot.tool_frame_id)
    if rank < 2:
        moves = "does not move the tool's position" if rank == 0 else "moves the tool along a curve only"
        raise WorkspaceError(
            f"positional rank {rank}: the chain of {robot.name!r} to frame {robot.tool_frame!r} ({robot.nv} "
            f"joint(s)) {moves}, so no {kind} in a plane can be traced (choose a tool frame further out)"
        )
    normal = _least_mobile_direction(robot)
    planar = normal != (0.0, 0.0, 1.0)
    if rank == 2 and not planar:
        raise WorkspaceError(
            f"the tool of {robot.name!r} (frame {robot.tool_frame!r}) moves in {rank} direction(s) at a time"
            + ("" if rank < 2 else ", on a curved surface rather than in a plane")
            + f": no {kind} in a plane can be traced (choose another tool frame, or give the path in a scenario)"
        )
    plane = {"plane_normal": normal, "plane_x": (1.0, 0.0, 0.0) if abs(normal[0]) < 0.9 else (0.0, 1.0, 0.0)}
    period = 8.0 if kind == "rose" else 4.0
    law = TimeLaw(period_s=period, ramp_s=1.0)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    span = np.maximum(hi - lo, 1e-9)
    rng = np.random.default_rng(seed)
    postures = [robot.to_coordinates(robot.q_rest)] + [
        lo + span * (0.15 + 0.7 * rng.random(robot.nv)) for _ in range(n_candidates)
    ]
    data = robot.model.createData()
    scored = []
    for theta in postures:
        q = robot.from_coordinates(theta)
        jac = pin.computeFrameJacobian(
            robot.model, data, q, robot.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        ).reshape(6, robot.nv)  # one joint: Pinocchio gives a vector
        sv = np.linalg.svd(jac[:3], compute_uv=False)
        manip = float(np.prod(sv[:rank])) if sv.size >= rank else 0.0
        bounded = np.isfinite(robot.lower) & np.isfinite(robot.upper)
        dist = np.minimum(theta - lo, hi - theta) / span
        margin = float(np.min(dist[bounded])) if bounded.any() else 0.5
        scored.append((manip * max(margin, 0.0), manip, theta))
    scored.sort(key=lambda item: -item[0])
    t = np.linspace(0.0, law.ramp_s + period, 48)
    last_error = ""
    for size in SIZES_M:
        for _, manip, theta in scored:
            center = _point(robot.tool_position(robot.from_coordinates(theta)))
            path = _shaped(kind, center, size, plane)
            ik = IKOptions(posture=tuple(float(x) for x in theta), max_jump_rad=0.5)
            try:
                p, _, _ = timed(path, law, t)
                solution = solve_path_ik(robot, t, p, ik)
            except SensorlessCtrlError as exc:
                last_error = str(exc)
                continue
            too_much = _beyond_limits(robot, t, solution.theta) or _near_singularity(robot, solution.theta, rank, manip)
            if too_much:
                last_error = too_much
                continue
            bounded = np.isfinite(robot.lower) & np.isfinite(robot.upper)
            margin = (
                float(np.min(np.minimum(theta - robot.lower, robot.upper - theta)[bounded]))
                if bounded.any()
                else np.inf
            )
            where = "in the arm's plane" if planar else "horizontal"
            note = (
                f"{kind} of size {size:g} m {where}, centred at ({center[0]:.3f}, {center[1]:.3f}, {center[2]:.3f}) m, "
                f"from a posture with manipulability {manip:.3g} and {margin:.2f} rad to the nearest limit"
                + ("" if size == SIZES_M[0] else f" (larger ones do not fit: {last_error})")
            )
            return WorkspaceChoice(path, law, IKOptions(posture=ik.posture), size, manip, margin, len(postures), note)
    raise WorkspaceError(
        f"no default {kind} fits the workspace of {robot.name!r}: none of the sizes {', '.join(map(str, SIZES_M))} m "
        f"could be followed from any of {len(postures)} postures (the last reason: {last_error})"
    )


#: The smallest manipulability along the path, as a share of that at the centre's posture.
SINGULARITY_SHARE = 0.2


def _near_singularity(robot: Robot, theta: np.ndarray, rank: int, centre: float) -> str:
    """Why the path is too close to a singularity ("" when its manipulability stays a share of the centre's)."""
    import pinocchio as pin

    data = robot.model.createData()
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    worst = np.inf
    for row in theta:
        jac = pin.computeFrameJacobian(robot.model, data, robot.from_coordinates(row), robot.tool_frame_id, frame)
        jac = jac.reshape(6, robot.nv)
        worst = min(worst, float(np.prod(np.linalg.svd(jac[:3], compute_uv=False)[:rank])))
    if worst < SINGULARITY_SHARE * centre:
        return f"the path comes close to a singularity (manipulability {worst:.3g} against {centre:.3g} at its centre)"
    return ""


#: Share of the effort limits the default path may use (the rest is for the payload and the loop).
EFFORT_SHARE = 0.5


def _beyond_limits(robot: Robot, t: np.ndarray, theta: np.ndarray) -> str:
    """Why the joint trajectory asks too much of the arm ("" if it does not).

    Speeds and accelerations (finite differences on the coarse grid) must stay inside the model's
    limits, and the inverse-dynamics torque inside :data:`EFFORT_SHARE` of the effort limits: an
    arm too weak for a path gets a smaller one (or another posture).
    """
    import pinocchio as pin

    v = np.gradient(theta, t, axis=0)
    a = np.gradient(v, t, axis=0)
    speed, acc = np.abs(v).max(axis=0), np.abs(a).max(axis=0)
    if np.any(speed > robot.velocity_limit):
        j = int(np.argmax(speed / robot.velocity_limit))
        return f"joint {j + 1} would need {speed[j]:.3g} rad/s, beyond its {robot.velocity_limit[j]:.3g} rad/s"
    if np.any(acc > robot.acceleration_limit):
        j = int(np.argmax(acc / robot.acceleration_limit))
        return f"joint {j + 1} would need {acc[j]:.3g} rad/s², beyond its {robot.acceleration_limit[j]:.3g} rad/s²"
    data = robot.model.createData()
    effort = np.zeros(robot.nv)
    for k in range(len(t)):
        tau = pin.rnea(robot.model, data, robot.from_coordinates(theta[k]), v[k], a[k])
        effort = np.maximum(effort, np.abs(tau))
    limit = EFFORT_SHARE * robot.effort_limit
    if np.any(effort > limit):
        j = int(np.argmax(effort / limit))
        share = f"{EFFORT_SHARE:.0%} of its {robot.effort_limit[j]:.3g} N·m"
        return f"joint {j + 1} would need {effort[j]:.3g} N·m, beyond {share}"
    return ""


def _point(x: Any) -> tuple[float, float, float]:
    """Three coordinates as floats."""
    a, b, c = (float(v) for v in x)
    return (a, b, c)


def _shaped(kind: str, center: tuple[float, float, float], size: float, plane: dict[str, Any]) -> Path:
    if kind == "circle":
        return Circle(center=center, radius=size, **plane)
    if kind == "rose":
        return Rose(center=center, amplitude=size, **plane)
    x = np.asarray(plane["plane_x"], dtype=float)
    return Segment(start=center, end=_point(np.add(center, size * x)))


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
    columns = []
    for k in range(6):
        q = robot.q_rest if k == 0 else robot.from_coordinates(rng.uniform(lo, hi))
        jac = pin.computeFrameJacobian(
            robot.model, data, q, robot.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        columns.append(jac.reshape(6, robot.nv)[:3])
    # The directions the tool moves along, over all the configurations together: a planar arm's
    # never leave its plane, whose normal is then the one direction they do not span.
    u, s, _ = np.linalg.svd(np.hstack(columns))
    if s.size == 3 and s[-1] >= 1e-6 * max(s[0], 1e-12):
        return (0.0, 0.0, 1.0)
    normal = u[:, -1] if s.size == 3 else np.cross(u[:, 0], u[:, 1])
    return _point(normal)


def make_reference(
    robot: Robot, kind: str = "circle", duration_s: float = 10.0, progress: Callable[[float], None] | None = None
) -> TaskSpaceReference:
    """The joint reference of a default path (see :func:`default_path`).

    This is the reference a scenario file whose ``[reference]`` states only its kind follows
    (the file's defaults of the kind and the duration are this function's), and the design
    conditions of the model-scaled default gains (:func:`~sensorless_ctrl.gains.default_gains`).
    ``progress`` is called with the fraction of its IK solved.
    """
    path, law, ik = default_path(robot, kind)
    return TaskSpaceReference(robot=robot, path=path, time_law=law, duration_s=duration_s, ik=ik, progress=progress)
