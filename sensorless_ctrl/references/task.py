"""Joint references from task-space paths: IK on a grid, then a quintic spline.

The IK (:mod:`sensorless_ctrl.references.ik`) is solved on a grid of
``dt_ik_s``; a quintic interpolating B-spline through the solutions gives
θd(t) and, by differentiating the spline, q̇d and q̈d, which are therefore
exactly consistent with θd. When the time law starts (or ends) at rest, the
spline's first and second derivatives are pinned to zero there. The spline
is evaluated once on the simulation's sample times.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sensorless_ctrl._resources import check_memory
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.references.base import JointSamples
from sensorless_ctrl.references.ik import IKOptions, IKSolution, solve_path_ik_cached
from sensorless_ctrl.references.paths import Path, TimeLaw, timed
from sensorless_ctrl.references.unwind import Unwinding, unwind_joint
from sensorless_ctrl.robot import Robot

__all__ = ["SPLINE_MODULE", "Feasibility", "TaskSpaceReference"]

#: The module of the reference's spline, imported when a path is first built rather than with
#: the package (0.5 s). The pools whose workers run scenarios import it before they fork them
#: (``WorkerPool(preload=...)``), so that the workers share it.
SPLINE_MODULE = "scipy.interpolate"


@dataclass(frozen=True)
class Feasibility:
    """How demanding a joint reference is, per joint.

    Attributes:
        joint_names: Joint names.
        peak_velocity: max |q̇d| [rad/s].
        velocity_limit: The robot's speed limits [rad/s].
        peak_acceleration: max |q̈d| [rad/s²].
        acceleration_limit: The robot's acceleration limits [rad/s²] (inf if none).
        differentiator_L: The differentiator's L per joint [rad/s²], if given.
        min_distance_to_limit: Closest approach to either joint limit [rad].
        max_residual_m: Largest IK position residual on the grid [m].
    """

    joint_names: tuple[str, ...]
    peak_velocity: np.ndarray
    velocity_limit: np.ndarray
    peak_acceleration: np.ndarray
    acceleration_limit: np.ndarray
    differentiator_L: np.ndarray | None
    min_distance_to_limit: np.ndarray
    max_residual_m: float

    @property
    def ok(self) -> bool:
        """True when every peak is within its limit (and below L, when given)."""
        good = np.all(self.peak_velocity <= self.velocity_limit) and np.all(
            self.peak_acceleration <= self.acceleration_limit
        )
        if self.differentiator_L is not None:
            good = good and np.all(self.peak_acceleration < self.differentiator_L)
        return bool(good and np.all(self.min_distance_to_limit >= 0))

    def table(self) -> str:
        """A plain-text table, one row per joint."""
        w = max(10, *(len(n) for n in self.joint_names))
        head = f"{'joint':<{w}} {'|dq|max':>9} {'limit':>7} {'|ddq|max':>9} {'limit':>7} {'L':>6} {'to limit':>9}"
        rows = [head]
        for j, name in enumerate(self.joint_names):
            big_l = "-" if self.differentiator_L is None else f"{self.differentiator_L[j]:.3g}"
            rows.append(
                f"{name:<{w}} {self.peak_velocity[j]:9.3f} {self.velocity_limit[j]:7.3g} "
                f"{self.peak_acceleration[j]:9.3f} {self.acceleration_limit[j]:7.3g} {big_l:>6} "
                f"{self.min_distance_to_limit[j]:9.3f}"
            )
        rows.append(f"max IK residual: {self.max_residual_m:.2e} m; within limits: {'yes' if self.ok else 'NO'}")
        return "\n".join(rows)


@dataclass(frozen=True, eq=False)
class TaskSpaceReference:
    """The joint reference that makes the tool follow ``path`` under ``time_law``.

    Attributes:
        robot: The robot.
        path: The tool path.
        time_law: φ(t).
        duration_s: Time span covered [s], > 0.
        ik: IK options (margin, tool axis, posture).
        dt_ik_s: Grid step of the IK solutions [s], > 0.
        unwind: Joints that turn through more than their range and are unwound inside their limits
            (see :mod:`sensorless_ctrl.references.unwind`); None: none.
        posture_amplitude: Per joint [rad], the IK posture target moves as posture + A sin φ(t), which
            moves the joints the tool position and axis leave free (e.g. a wrist roll); None: fixed posture.
        progress: Called with the fraction of the IK solved while it is built (a long reference
            takes about 0.2 ms per sample); None: silent.
        unwindings: The unwindings made, one record per turn removed (``joint``, ``center_s``, ``duration_s``,
            ``direction``).
    """

    robot: Robot
    path: Path
    time_law: TimeLaw
    duration_s: float
    ik: IKOptions = field(default_factory=IKOptions)
    dt_ik_s: float = 0.005
    unwind: Unwinding | None = None
    posture_amplitude: tuple[float, ...] | None = None
    progress: Callable[[float], None] | None = field(default=None, repr=False, compare=False)
    solution: IKSolution = field(init=False, repr=False)
    unwindings: tuple[dict[str, float], ...] = field(init=False, repr=False, default=())
    #: scipy BSplines of θ and of its first two derivatives.
    _splines: tuple[Any, Any, Any] = field(init=False, repr=False)
    covered_s: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("duration_s", "dt_ik_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value <= 0:
                raise InvalidParameterError(name, value, "a finite number > 0 [s]")
        pad = 8
        n = int(np.ceil(self.duration_s / self.dt_ik_s)) + 1 + pad
        # The IK grid and its solution: positions, configurations and their derivatives per sample.
        need = 8.0 * n * (16 + 8 * self.robot.nq)
        check_memory("duration_s", self.duration_s, need, "a reference", "shorten it or lengthen dt_ik_s")
        t = np.arange(n) * self.dt_ik_s
        # The span that may be sampled: the duration, and half of the IK samples solved past it.
        object.__setattr__(self, "covered_s", float(self.duration_s + 0.5 * pad * self.dt_ik_s))
        p, _, _ = timed(self.path, self.time_law, t)
        ik = self.ik
        if self.unwind is not None:
            ik = dataclasses.replace(
                ik, unbounded_joints=tuple(sorted(set(ik.unbounded_joints) | set(self.unwind.joints)))
            )
        solution = solve_path_ik_cached(self.robot, t, p, ik, postures=self._postures(t), progress=self.progress)
        if self.unwind is not None:
            solution = self._unwound(solution)
        left = [(1, np.zeros(self.robot.nv)), (2, np.zeros(self.robot.nv))]
        if self.time_law.end_s <= t[-1]:
            right = [(1, np.zeros(self.robot.nv)), (2, np.zeros(self.robot.nv))]
        else:
            right = [(1, _one_sided(solution.theta, self.dt_ik_s, 1)), (2, _one_sided(solution.theta, self.dt_ik_s, 2))]
        from scipy.interpolate import make_interp_spline  # SPLINE_MODULE: only where a path is built

        spline = make_interp_spline(t, solution.theta, k=5, bc_type=(left, right))
        object.__setattr__(self, "solution", solution)
        object.__setattr__(self, "_splines", (spline, spline.derivative(1), spline.derivative(2)))
        object.__setattr__(self, "progress", None)  # used while built only: a kept reference holds no callback

    def _postures(self, t: np.ndarray) -> np.ndarray | None:
        if self.posture_amplitude is None:
            return None
        robot = self.robot
        amp = np.asarray(self.posture_amplitude, dtype=float)
        if amp.shape != (robot.nv,) or not np.all(np.isfinite(amp)):
            raise InvalidParameterError("posture_amplitude", self.posture_amplitude, f"{robot.nv} finite angles [rad]")
        base = robot.to_coordinates(robot.q_rest) if self.ik.posture is None else np.asarray(self.ik.posture, float)
        phi, _, _ = self.time_law(t)
        out: np.ndarray = base + np.outer(np.sin(phi), amp)
        return out

    def _unwound(self, solution: IKSolution) -> IKSolution:
        robot, margin, unwind = self.robot, self.ik.margin_rad, self.unwind
        assert unwind is not None  # called only with an unwinding
        theta = solution.theta.copy()
        records = []
        for j in unwind.joints:
            if j >= robot.nv:
                raise InvalidParameterError("unwind.joints", unwind.joints, f"joint indices in 0..{robot.nv - 1}")
            if not np.isfinite(robot.lower[j]) or not np.isfinite(robot.upper[j]):
                continue  # a continuous joint wraps by itself
            theta[:, j], made = unwind_joint(
                solution.t_s,
                theta[:, j],
                robot.lower[j] + margin,
                robot.upper[j] - margin,
                float(robot.velocity_limit[j]),
                float(robot.acceleration_limit[j]),
                unwind,
                robot.joint_names[j],
            )
            records += [{"joint": j, **r} for r in made]
        object.__setattr__(self, "unwindings", tuple(records))
        return dataclasses.replace(solution, theta=theta)

    def coordinates(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θd, θ̇d, θ̈d at the times ``t_s``, each (N, nv).

        Raises:
            InvalidParameterError: A time outside the span the reference was built for, 0 to
                ``duration_s`` (up to the few IK samples solved past it); the spline would extrapolate.
        """
        t = np.asarray(t_s, dtype=float)
        if t.size and (not np.all(np.isfinite(t)) or t.min() < -1e-12 or t.max() > self.covered_s):
            bad = t[~np.isfinite(t) | (t < -1e-12) | (t > self.covered_s)][0]
            raise InvalidParameterError(
                "t_s",
                float(bad),
                f"times from 0 to the reference's duration, {self.duration_s:g} s",
                "build the reference for the run's duration (duration_s)",
            )
        t = np.clip(t, 0.0, None)
        s, ds, dds = self._splines
        return s(t), ds(t), dds(t)

    def sample(self, t_s: np.ndarray) -> JointSamples:
        """Reference at the times ``t_s`` [s]."""
        t = np.asarray(t_s, dtype=float)
        theta, dtheta, ddtheta = self.coordinates(t)
        q = self.robot.from_coordinates(theta).reshape(t.size, self.robot.nq)
        return JointSamples(t_s=t, q=q, v=dtheta, a=ddtheta)

    def plot(self, t_s: np.ndarray | None = None, kind: str = "joints", title: str | None = None) -> Any:
        """A matplotlib figure of the reference.

        Args:
            t_s: Times to draw [s] (default: every 5 ms of its duration).
            kind: ``"joints"`` (angle, velocity and acceleration per joint) or ``"tool"`` (the 3D
                tool path).
            title: The figure's title (default: the path and the robot).
        """
        from sensorless_ctrl import plots

        t = np.arange(0.0, self.duration_s + 1e-12, 0.005) if t_s is None else np.asarray(t_s, dtype=float)
        name = f"{type(self.path).__name__.lower()} on {self.robot.name}"
        if kind == "joints":
            return plots.plot_reference(t, *self.coordinates(t), self.robot.joint_names, title or f"{name}: joints")
        if kind == "tool":
            return plots.plot_tool_path(self.tool_position(t), [], title or name)
        raise InvalidParameterError("kind", kind, '"joints" or "tool"')

    def tool_position(self, t_s: np.ndarray) -> np.ndarray:
        """The path's position p(t) [m], (N, 3)."""
        p, _, _ = timed(self.path, self.time_law, np.asarray(t_s, dtype=float))
        return p

    def write_csv(self, path: str | pathlib.Path, dt_s: float) -> int:
        """Write the reference every ``dt_s`` over its duration to ``path`` (written whole); returns the rows.

        Columns: ``t``, the tool's desired position ``x_d, y_d, z_d`` [m], then the joint coordinates
        ``q1..``, their rates ``dq1..`` and accelerations ``ddq1..`` (what ``sensorless-ctrl reference`` writes).
        """
        from sensorless_ctrl.outputs import atomic_file

        t = np.arange(0.0, self.duration_s + 0.5 * dt_s, dt_s)
        xyz = self.tool_position(t)
        theta, dtheta, ddtheta = self.coordinates(t)
        n = self.robot.nv
        header = ["t", "x_d", "y_d", "z_d"] + [f"q{j + 1}" for j in range(n)] + [f"dq{j + 1}" for j in range(n)]
        header += [f"ddq{j + 1}" for j in range(n)]
        with atomic_file(path) as tmp:
            np.savetxt(
                tmp,
                np.hstack([t[:, None], xyz, theta, dtheta, ddtheta]),
                delimiter=",",
                header=",".join(header),
                comments="",
                fmt="%.12g",
            )
        return len(t)

    def feasibility(self, differentiator_L: np.ndarray | None = None, dt_s: float = 1e-3) -> Feasibility:
        """Peak speeds and accelerations against the limits, and the closest approach to each limit."""
        t = np.arange(0.0, self.duration_s + 0.5 * dt_s, dt_s)
        theta, dtheta, ddtheta = self.coordinates(t)
        robot = self.robot
        dist = np.minimum(theta - robot.lower, robot.upper - theta).min(axis=0)
        return Feasibility(
            joint_names=robot.joint_names,
            peak_velocity=np.abs(dtheta).max(axis=0),
            velocity_limit=robot.velocity_limit,
            peak_acceleration=np.abs(ddtheta).max(axis=0),
            acceleration_limit=robot.acceleration_limit,
            differentiator_L=None if differentiator_L is None else np.asarray(differentiator_L, dtype=float),
            min_distance_to_limit=dist,
            max_residual_m=float(self.solution.residual_m.max()),
        )


def _one_sided(theta: np.ndarray, dt: float, order: int) -> np.ndarray:
    """Fourth-order one-sided (backward) difference at the last sample."""
    y = theta[-5:]
    if order == 1:
        c = np.array([3, -16, 36, -48, 25]) / 12.0
        return np.asarray(c @ y / dt)
    c = np.array([11, -56, 114, -104, 35]) / 12.0
    return np.asarray(c @ y / dt**2)
