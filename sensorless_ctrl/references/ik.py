"""Inverse kinematics along a path, inside the joint limits.

Why a small solver of our own rather than a library: the joint reference must
reproduce the path to ~1e-10 m at every sample and be a smooth function of
time, which needs each sample's IK converged (not one differential-IK step,
as pink's QP takes), deterministic, and fast enough to solve thousands of
samples in a fraction of a second; the problem is tiny (3 to 6 tasks rows,
n ≤ 7 joints). The method is a prioritized Gauss–Newton iteration, warm-started
from the previous sample so that the solution never changes branch:

1. the tool position (priority 1, solved exactly);
2. optionally the tool axis toward a direction (priority 2, in the null space of 1,
   i.e. with a strictly lower weight);
3. a rest posture (priority 3, in the remaining null space), which resolves any
   redundancy smoothly.

Joint limits (shrunk by a margin) are enforced by locking a joint at its bound
when a step would cross it and solving again with the remaining joints. If the
position cannot be reached that way, :class:`~sensorless_ctrl.errors.InverseKinematicsError`
names the time, the joint, the value it needed and the limit.

All of it works in joint coordinates θ (angles, unwrapped on continuous joints),
so that θ̇ is the joint velocity v.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import InvalidParameterError, InverseKinematicsError
from sensorless_ctrl.robot import Robot

__all__ = ["IKOptions", "IKSolution", "ik_cache_dir", "solve_path_ik", "solve_path_ik_cached"]


@dataclass(frozen=True)
class IKOptions:
    """Options of the path IK.

    Attributes:
        margin_rad: Distance kept from every joint limit [rad or m], >= 0.
        tool_axis: Direction [3] the tool's z axis should point to (None: free), e.g. (0, 0, -1).
        posture: Rest posture in joint coordinates [nv] (None: the robot's ``q_rest``).
        tolerance_m: Position residual at which a sample is solved [m].
        max_iterations: Iterations per sample (the first sample gets ten times more).
        max_jump_rad: Largest change between consecutive samples before it is called a branch jump [rad].
        fail_m: Position residual above which a sample counts as unreachable [m].
        unbounded_joints: Joint indices (0-based) whose limits the IK ignores (joints that are unwound
            afterwards, see :mod:`sensorless_ctrl.references.unwind`).
    """

    margin_rad: float = 0.05
    tool_axis: tuple[float, float, float] | None = None
    posture: tuple[float, ...] | None = None
    tolerance_m: float = 1e-10
    max_iterations: int = 100
    max_jump_rad: float = 0.25
    fail_m: float = 1e-7
    unbounded_joints: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not np.isfinite(self.margin_rad) or self.margin_rad < 0:
            raise InvalidParameterError("margin_rad", self.margin_rad, "a finite number >= 0")
        if self.tool_axis is not None:
            axis = np.asarray(self.tool_axis, dtype=float)
            if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
                raise InvalidParameterError("tool_axis", self.tool_axis, "a non-zero 3-vector, or None")
        if not self.tolerance_m > 0:
            raise InvalidParameterError("tolerance_m", self.tolerance_m, "a number > 0")
        if int(self.max_iterations) < 1:
            raise InvalidParameterError("max_iterations", self.max_iterations, "an integer >= 1")


@dataclass(frozen=True)
class IKSolution:
    """IK along a path.

    Attributes:
        t_s: Sample times [s], (N,).
        theta: Joint coordinates [rad or m], (N, nv).
        residual_m: Position residual per sample [m], (N,).
        axis_error_rad: Angle between the tool axis and its target per sample [rad] (zeros if free).
        iterations: Iterations used per sample, (N,).
        locked: Per sample and joint, True where the joint sat on its (margin-shrunk) limit.
    """

    t_s: np.ndarray
    theta: np.ndarray
    residual_m: np.ndarray
    axis_error_rad: np.ndarray
    iterations: np.ndarray
    locked: np.ndarray


def _reach(robot: Robot, target: np.ndarray) -> tuple[float, float, str]:
    """How far ``target`` is from the first joint's origin, and the longest the arm reaches from there [m].

    The distance between consecutive joint origins (and from the last to the tool frame) does not
    depend on a revolute joint's angle, so their sum bounds the reach; a prismatic joint adds its
    largest travel.
    """
    model = robot.model
    data = model.createData()
    q = robot.q_rest
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    points = [data.oMi[j].translation.copy() for j in range(1, model.njoints)]
    points.append(data.oMf[robot.tool_frame_id].translation.copy())
    longest = float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.shortname().startswith(("JointModelP", "JointModelPrismatic")):
            i = joint.idx_q
            travel = max(abs(model.lowerPositionLimit[i]), abs(model.upperPositionLimit[i]))
            longest += float(travel) if np.isfinite(travel) and travel < 1e10 else np.inf
    distance = float(np.linalg.norm(np.asarray(target, float) - points[0]))
    return distance, longest, model.names[1]


def _pinv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.pinv(a, rcond=1e-6)``, bit for bit, without its wrapping (the IK calls it 25 times a sample).

    The same SVD, cutoff and products as numpy's own pinv, in its order; tested equal on random and
    rank-deficient matrices.
    """
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    large = s > 1e-6 * s.max()
    inverse = np.zeros_like(s)
    np.divide(1.0, s, out=inverse, where=large)
    out: np.ndarray = vt.T @ (inverse[:, None] * u.T)
    return out


def _damped_pinv(a: np.ndarray, damping: float = 1e-4) -> np.ndarray:
    """Damped least-squares inverse aᵀ(a aᵀ + λ² I)⁻¹ (for the lower-priority tasks)."""
    out: np.ndarray = a.T @ np.linalg.inv(a @ a.T + damping**2 * np.eye(a.shape[0]))
    return out


def _bounds(robot: Robot, options: IKOptions) -> tuple[np.ndarray, np.ndarray]:
    """The joint bounds the IK keeps to: the limits less the margin, none on the unbounded joints."""
    nv = robot.nv
    lo = robot.lower + options.margin_rad
    hi = robot.upper - options.margin_rad
    free_joints = [j for j in options.unbounded_joints if 0 <= j < nv]
    if len(free_joints) != len(options.unbounded_joints):
        raise InvalidParameterError("unbounded_joints", options.unbounded_joints, f"joint indices in 0..{nv - 1}")
    lo[free_joints], hi[free_joints] = -np.inf, np.inf
    if np.any(lo > hi):
        j = int(np.argmax(lo > hi))
        raise InvalidParameterError(
            "margin_rad", options.margin_rad, f"less than half the range of joint {robot.joint_names[j]!r}"
        )
    return lo, hi


def _position_task(jac: np.ndarray, error: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first task, the tool position: its step and the projector onto its null space (free joints only)."""
    j1 = jac[:3] * free
    p1 = _pinv(j1)
    null = (np.eye(free.size) - p1 @ j1) * free[None, :] * free[:, None]
    return p1 @ error, null


def _axis_task(
    jac: np.ndarray, z: np.ndarray, axis: np.ndarray, free: np.ndarray, step: np.ndarray, null: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The second task, the tool axis, inside the position task's null space: the step and the null space left."""
    j2 = -pin.skew(z) @ jac[3:] * free
    j2n = j2 @ null
    p2 = _damped_pinv(j2n)
    return step + p2 @ ((axis - z) - j2 @ step), null - p2 @ j2n


def _solve_sample(
    robot: Robot,
    data: pin.Data,
    target: np.ndarray,
    axis: np.ndarray | None,
    posture: np.ndarray,
    theta: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_iter: int,
    tolerance_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Iterate the prioritized tasks (position, tool axis, posture) from ``theta`` for one target.

    A joint whose step would cross a bound is clipped there and locked for the rest of the sample.
    Returns the joint coordinates, the locked joints, the values the locked joints wanted, and
    the number of iterations.
    """
    model, fid = robot.model, robot.tool_frame_id
    nv = robot.nv
    locked = np.zeros(nv, dtype=bool)
    wanted = np.zeros(nv)
    it = 0
    for it in range(max_iter):  # noqa: B007 - the count is returned
        q = robot.from_coordinates(theta)
        pin.computeJointJacobians(model, data, q)
        placement = pin.updateFramePlacement(model, data, fid)
        jac = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).reshape(6, model.nv)
        e1 = target - placement.translation
        err_norm = float(np.linalg.norm(e1))
        free = ~locked
        step, null = _position_task(jac, e1, free)
        if axis is not None:
            step, null = _axis_task(jac, placement.rotation[:, 2], axis, free, step, null)
        step = step + null @ (posture - theta)  # the third task, the posture, in what is left
        largest = np.abs(step).max()
        if largest > 0.2:  # trust region: at most 0.2 rad per iteration
            step *= 0.2 / largest
        new = theta + step
        crossing = free & ((new < lo) | (new > hi))
        if np.any(crossing):
            wanted[crossing] = new[crossing]
            locked |= crossing
            theta = np.clip(new, lo, hi)
            continue
        theta = new
        if err_norm < tolerance_m and np.linalg.norm(step) < 1e-9:
            break
    return theta, locked, wanted, it + 1


def _failure(
    robot: Robot,
    time_s: float,
    target: np.ndarray,
    err_norm: float,
    locked: np.ndarray,
    wanted: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    fail_m: float,
) -> InverseKinematicsError:
    """Why a sample could not be reached: out of the arm's reach, a joint limit, or the workspace."""
    distance, longest, origin = _reach(robot, target)
    if distance > longest + fail_m:
        return InverseKinematicsError(time_s, "", 0.0, 0.0, err_norm, reach=(distance, longest, origin))
    if np.any(locked):
        j = int(np.flatnonzero(locked)[0])
        limit = lo[j] if wanted[j] < lo[j] else hi[j]
        return InverseKinematicsError(time_s, robot.joint_names[j], float(wanted[j]), float(limit), err_norm)
    return InverseKinematicsError(time_s, "", 0.0, 0.0, err_norm)


def _check_jump(
    robot: Robot, time_s: float, theta: np.ndarray, previous: np.ndarray, err_norm: float, max_jump_rad: float
) -> None:
    """Refuse a solution that jumps from the previous sample's: a change of IK branch."""
    jump = np.abs(theta - previous)
    if jump.max() > max_jump_rad:
        j = int(np.argmax(jump))
        raise InverseKinematicsError(
            time_s,
            robot.joint_names[j],
            float(theta[j]),
            float(previous[j]),
            err_norm,
            detail=f"jump: {jump[j]:.3g} rad, a branch change; sample the path more finely or move it "
            "away from a singularity",
        )


def solve_path_ik(
    robot: Robot,
    t_s: np.ndarray,
    positions: np.ndarray,
    options: IKOptions | None = None,
    theta_init: np.ndarray | None = None,
    postures: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> IKSolution:
    """Solve the IK at every sample of a path, warm-started from the previous sample.

    Args:
        robot: The robot.
        t_s: Sample times [s] (for error messages and the result), (N,).
        positions: Tool positions to reach [m], (N, 3).
        options: IK options.
        theta_init: Initial guess for the first sample in joint coordinates (default: the posture).
        postures: A posture target per sample in joint coordinates, (N, nv), replacing the fixed posture
            (it moves the joints that the position and axis tasks leave free, e.g. a wrist roll).
        progress: Called with the fraction of samples solved, about every 1 %.

    Returns:
        The :class:`IKSolution`.

    Raises:
        InverseKinematicsError: A sample cannot be reached inside the limits, or the solution jumps.
    """
    return _solve(robot, t_s, positions, options or IKOptions(), theta_init, postures, progress, None)


def _solve(
    robot: Robot,
    t_s: np.ndarray,
    positions: np.ndarray,
    options: IKOptions,
    theta_init: np.ndarray | None,
    postures: np.ndarray | None,
    progress: Callable[[float], None] | None,
    done: IKSolution | None,
) -> IKSolution:
    """:func:`solve_path_ik`; ``done``: the solution of the first samples (the same inputs), continued.

    Each sample is solved from the one before it alone, so that continuing a solved prefix gives
    the same numbers, bit for bit, as solving the whole path.
    """
    data = robot.model.createData()
    nv = robot.nv
    lo, hi = _bounds(robot, options)
    posture = robot.to_coordinates(robot.q_rest) if options.posture is None else np.asarray(options.posture, float)
    if posture.shape != (nv,):
        raise InvalidParameterError("posture", options.posture, f"{nv} joint coordinates")
    posture = np.clip(posture, lo, hi)
    if postures is not None:
        postures = np.clip(np.asarray(postures, dtype=float), lo, hi)
        if postures.shape != (len(t_s), nv):
            raise InvalidParameterError("postures", postures.shape, f"an array of shape ({len(t_s)}, {nv})")
    axis = (
        None if options.tool_axis is None else np.asarray(options.tool_axis, float) / np.linalg.norm(options.tool_axis)
    )
    start = posture if postures is None else postures[0]
    theta = np.clip(start if theta_init is None else np.asarray(theta_init, float), lo, hi)
    positions = np.asarray(positions, dtype=float)
    n = len(t_s)
    out = np.empty((n, nv))
    residual = np.empty(n)
    axis_err = np.zeros(n)
    iterations = np.zeros(n, dtype=int)
    locked_all = np.zeros((n, nv), dtype=bool)

    first = 0
    if done is not None and len(done.t_s):
        first = len(done.t_s)
        out[:first], residual[:first], axis_err[:first] = done.theta, done.residual_m, done.axis_error_rad
        iterations[:first], locked_all[:first] = done.iterations, done.locked
        theta = np.array(done.theta[-1], dtype=float)
    every = max(1, n // 100)
    for k in range(first, n):
        if progress is not None and k % every == 0:
            progress(k / n)
        target = positions[k]
        if postures is not None:
            posture = postures[k]
        max_iter = options.max_iterations * (10 if k == 0 else 1)
        theta, locked, wanted, iterations[k] = _solve_sample(
            robot, data, target, axis, posture, theta, lo, hi, max_iter, options.tolerance_m
        )
        placement = robot.tool_placement(robot.from_coordinates(theta), data)
        err_norm = float(np.linalg.norm(target - placement.translation))
        if err_norm > options.fail_m:
            raise _failure(robot, float(t_s[k]), target, err_norm, locked, wanted, lo, hi, options.fail_m)
        if k > 0:
            _check_jump(robot, float(t_s[k]), theta, out[k - 1], err_norm, options.max_jump_rad)
        out[k] = theta
        residual[k] = err_norm
        locked_all[k] = locked
        if axis is not None:
            axis_err[k] = float(np.arccos(np.clip(placement.rotation[:, 2] @ axis, -1.0, 1.0)))
    return IKSolution(
        t_s=np.asarray(t_s, float),
        theta=out,
        residual_m=residual,
        axis_error_rad=axis_err,
        iterations=iterations,
        locked=locked_all,
    )


#: Bump when the IK's results change, so that stored solutions of an older IK are not read.
_IK_CACHE_VERSION = "2"


def _ik_key(
    robot: Robot, t_s: np.ndarray, positions: np.ndarray, options: IKOptions, postures: np.ndarray | None
) -> str:
    """What the path IK's result depends on, hashed: the kinematics, limits and options, and the first sample.

    The samples after the first are not hashed: solutions of one path over different durations
    share the key, and a stored one serves every shorter request whose samples it begins with
    (checked sample for sample on reading, :func:`solve_path_ik_cached`).
    """
    import hashlib

    model = robot.model
    h = hashlib.sha256(_IK_CACHE_VERSION.encode())
    for part in (
        robot.name,
        robot.tool_frame,
        repr(options),
        [model.joints[j].shortname() for j in range(1, model.njoints)],
        list(model.parents),
    ):
        h.update(repr(part).encode())
    arrays = [np.asarray(model.jointPlacements[j].homogeneous) for j in range(model.njoints)]
    arrays += [np.asarray(model.frames[robot.tool_frame_id].placement.homogeneous)]
    arrays += [robot.lower, robot.upper, robot.velocity_limit, robot.acceleration_limit, np.asarray(robot.q_rest)]
    arrays += [np.asarray(t_s, dtype=float)[:1], np.asarray(positions, dtype=float)[:1]]
    arrays += [np.zeros(0) if postures is None else np.asarray(postures, dtype=float)[:1]]
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def ik_cache_dir() -> Path:
    """Where path IK solutions are kept (``$SENSORLESS_CTRL_CACHE/ik`` or ``~/.cache/sensorless_ctrl/ik``)."""
    from sensorless_ctrl._resources import cache_root

    return cache_root() / "ik"


def solve_path_ik_cached(
    robot: Robot,
    t_s: np.ndarray,
    positions: np.ndarray,
    options: IKOptions | None = None,
    postures: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> IKSolution:
    """:func:`solve_path_ik`, with its solution kept on disk under a hash of everything it depends on.

    The IK is deterministic, so a stored solution is the one the solver would return: every process
    that builds the same reference (each worker of a study, each command) solves it once per machine.
    And each sample is solved from the one before it alone, so a stored solution of a longer run of
    the same path (the same samples, bit for bit, as far as this one goes) serves this one by its
    first samples, and one of a shorter run is continued rather than solved again. A cache that
    cannot be read or written is skipped; an IK that fails is not stored.
    """
    import os
    import tempfile

    options = options or IKOptions()
    t_s, positions = np.asarray(t_s, dtype=float), np.asarray(positions, dtype=float)
    postures = None if postures is None else np.asarray(postures, dtype=float)
    n = len(t_s)
    key = _ik_key(robot, t_s, positions, options, postures)
    folder = ik_cache_dir()
    prefix: IKSolution | None = None
    for length, stored in _stored_solutions(folder, key):
        m = min(length, n)
        same = np.array_equal(stored["t_s"][:m], t_s[:m]) and np.array_equal(stored["positions"][:m], positions[:m])
        if same and postures is not None:
            same = "postures" in stored and np.array_equal(stored["postures"][:m], postures[:m])
        if not same:
            continue  # another path with the same first sample
        solution = IKSolution(*(np.array(stored[name][:m]) for name in _IK_FIELDS))
        if length >= n:
            if progress is not None:
                progress(1.0)
            return solution
        prefix = solution  # the longest shorter one (they come shortest first)
    solution = _solve(robot, t_s, positions, options, None, postures, progress, prefix)
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part.npz")
        arrays: dict[str, Any] = {name: getattr(solution, name) for name in _IK_FIELDS}
        arrays["positions"] = positions  # the inputs, to check a later request against sample for sample
        if postures is not None:
            arrays["postures"] = postures
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, folder / f"{key}-{n:09d}.npz")
    except OSError:  # a read-only or full disk: the solution is still returned
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return solution


def _stored_solutions(folder: Path, key: str) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """The readable solutions stored under ``key``, shortest first: (samples, arrays)."""
    import zipfile

    found = []
    for file in folder.glob(f"{key}-*.npz"):
        tail = file.stem.rsplit("-", 1)[1]
        if tail.isdigit():
            found.append((int(tail), file))
    for length, file in sorted(found):
        try:
            with np.load(file) as z:
                arrays = {name: np.array(z[name]) for name in z.files}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # damaged, or removed meanwhile
            continue
        if all(name in arrays for name in (*_IK_FIELDS, "positions")) and len(arrays["t_s"]) == length:
            yield length, arrays


_IK_FIELDS = ("t_s", "theta", "residual_m", "axis_error_rad", "iterations", "locked")
