"""Excitation trajectories: a periodic Fourier series per joint, well conditioned, inside the limits.

The series of Swevers, Ganseman, Tükel, De Schutter and Van Brussel (1997), optimised for the
condition number of the base regressor inside the joint limits.

Joint j's coordinate, with ω = 2π / T and harmonics l = 1 … K:

    θ_j(t) = θ0_j + Σ_l (a_jl / (ω l)) sin(ω l t) − (b_jl / (ω l)) cos(ω l t)

so that θ̇ and θ̈ are series with the coefficients a, b themselves; the trajectory is periodic with
period T, and data recorded over several periods can be averaged. θ, θ̇ and θ̈ are linear in
(θ0, a, b): the limits, sampled densely over a period, are linear inequality constraints, and
SLSQP (SciPy) minimises the condition number of the column-scaled base regressor on them.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.identify.regressor import BaseParameters, base_parameters, regressor
from sensorless_ctrl.references.joint import FunctionReference
from sensorless_ctrl.robot import Robot

__all__ = ["Excitation", "LimitMargins", "design_excitation", "load_trajectory"]

#: Share of each limit the trajectory may use (the rest is margin for tracking errors).
LIMIT_SHARE = 0.8
#: Limits where the description gives none: speed [rad/s] and acceleration [rad/s²].
DEFAULT_SPEED, DEFAULT_ACCELERATION = 2.0, 8.0


@dataclass(frozen=True)
class LimitMargins:
    """How close the trajectory comes to each limit, per joint: 1 − max |x| / limit (0: at the limit)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @property
    def ok(self) -> bool:
        """Every margin is at least 0 (within float rounding)."""
        return bool(min(self.position.min(), self.velocity.min(), self.acceleration.min()) >= -1e-9)


@dataclass(frozen=True)
class Excitation:
    """A periodic excitation trajectory and how well it conditions the identification.

    Attributes:
        robot: The arm it is for.
        period_s: T [s].
        duration_s: The trajectory's length (a whole number of periods) [s].
        center: θ0 per joint [rad].
        a: Velocity sine coefficients (nv, K) [rad/s].
        b: Velocity cosine coefficients (nv, K) [rad/s].
        condition_number: Of the column-scaled base regressor over one period (the optimised value).
        start_condition_number: The same at the first random start (before choosing and optimising).
        limits: (lower, upper, speed, acceleration) limits the trajectory was held within, per joint.
        margins: How close it comes to them.
    """

    robot: Robot
    period_s: float
    duration_s: float
    center: np.ndarray
    a: np.ndarray
    b: np.ndarray
    condition_number: float
    start_condition_number: float
    limits: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    margins: LimitMargins

    def coordinates(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇, θ̈ at the times ``t_s``, each (N, nv)."""
        return _series(np.asarray(t_s, dtype=float), self.period_s, self.center, self.a, self.b)

    def reference(self) -> FunctionReference:
        """The trajectory as a joint reference the loops track (:func:`~sensorless_ctrl.simulate.simulate`)."""
        return FunctionReference(
            self.robot,
            lambda t: self.coordinates(t)[0],
            lambda t: self.coordinates(t)[1],
            lambda t: self.coordinates(t)[2],
        )

    def write_csv(self, path: str | Path, dt_s: float = 1e-3) -> int:
        """Write ``t,q1…qn,v1…vn,a1…an`` (joint coordinates, SI units) every ``dt_s``; returns the rows."""
        t = np.arange(0.0, self.duration_s + dt_s / 2, dt_s)
        theta, dtheta, ddtheta = self.coordinates(t)
        n = self.robot.nv
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["t", *(f"{x}{j + 1}" for x in ("q", "v", "a") for j in range(n))])
            for k in range(len(t)):
                w.writerow([f"{t[k]:.9g}", *(f"{x:.12g}" for x in (*theta[k], *dtheta[k], *ddtheta[k]))])
        tmp.replace(path)
        return len(t)


def _series(
    t: np.ndarray, period: float, center: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = 2 * np.pi / period
    harmonics = np.arange(1, a.shape[1] + 1)
    phase = w * np.outer(t, harmonics)  # (N, K)
    s, c = np.sin(phase), np.cos(phase)
    wl = w * harmonics
    theta = center + s @ (a / wl).T - c @ (b / wl).T
    dtheta = c @ a.T + s @ b.T
    ddtheta = -(s * wl) @ a.T + (c * wl) @ b.T
    return theta, dtheta, ddtheta


def _limits(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    speed = np.where(np.isfinite(robot.velocity_limit), robot.velocity_limit, DEFAULT_SPEED)
    accel = np.where(np.isfinite(robot.acceleration_limit), robot.acceleration_limit, DEFAULT_ACCELERATION)
    return lo, hi, speed, accel


def _margins(
    theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, limits: tuple[np.ndarray, ...]
) -> LimitMargins:
    lo, hi, speed, accel = limits
    half, mid = (hi - lo) / 2, (hi + lo) / 2
    return LimitMargins(
        1 - np.abs(theta - mid).max(axis=0) / half,
        1 - np.abs(dtheta).max(axis=0) / speed,
        1 - np.abs(ddtheta).max(axis=0) / accel,
    )


def _scaled_condition(Yb: np.ndarray) -> float:
    norms = np.linalg.norm(Yb, axis=0)
    if np.any(norms == 0):
        return float("inf")
    s = np.linalg.svd(Yb / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def design_excitation(
    robot: Robot,
    duration_s: float = 20.0,
    harmonics: int = 5,
    periods: int = 2,
    seed: int = 0,
    samples: int = 60,
    max_iterations: int = 40,
    starts: int = 8,
    base: BaseParameters | None = None,
) -> Excitation:
    """An excitation trajectory for ``robot`` within :data:`LIMIT_SHARE` of its limits.

    Args:
        robot: The arm.
        duration_s: Total length [s]; the period is ``duration_s / periods``.
        harmonics: K, the harmonics per joint.
        periods: Periods in the trajectory (data averaged over them).
        seed: Seed of the optimiser's random start.
        samples: Samples per period on which the regressor and the limits are evaluated.
        max_iterations: SLSQP's iterations.
        starts: Random starts; SLSQP refines the best of them.
        base: The base parameter set (default: :func:`base_parameters` of ``robot``).

    Raises:
        InvalidParameterError: A bad duration, harmonics or periods.
    """
    if not (isinstance(duration_s, int | float) and np.isfinite(duration_s) and duration_s > 0):
        raise InvalidParameterError("duration_s", duration_s, "a duration > 0 [s]")
    if isinstance(harmonics, bool) or not isinstance(harmonics, int) or not 1 <= harmonics <= 20:
        raise InvalidParameterError("harmonics", harmonics, "a whole number of harmonics from 1 to 20")
    if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
        raise InvalidParameterError("periods", periods, "a whole number of periods >= 1")
    for name, count in (("starts", starts), ("max_iterations", max_iterations)):
        if isinstance(count, bool) or not isinstance(count, int) or count < (1 if name == "starts" else 0):
            raise InvalidParameterError(
                name, count, "a whole number >= 1" if name == "starts" else "a whole number >= 0"
            )
    base = base or base_parameters(robot)
    n, K = robot.nv, harmonics
    period = float(duration_s) / periods
    limits = _limits(robot)
    lo, hi, speed, accel = limits
    mid, half = (hi + lo) / 2, (hi - lo) / 2
    t = np.linspace(0.0, period, samples, endpoint=False)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return x[:n], x[n : n + n * K].reshape(n, K), x[n + n * K :].reshape(n, K)

    def trajectory(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _series(t, period, *unpack(x))

    def cost(x: np.ndarray) -> float:
        theta, dtheta, ddtheta = trajectory(x)
        Y = regressor(robot, robot.from_coordinates(theta).reshape(len(t), robot.nq), dtheta, ddtheta)
        return float(np.log(min(_scaled_condition(base.columns(Y)), 1e12)))

    # θ, θ̇, θ̈ at the samples are linear in x: their matrices, column by column.
    size = n + 2 * n * K
    maps = [np.zeros((len(t) * n, size)) for _ in range(3)]
    zero = np.zeros(size)
    offset = [m.ravel() for m in trajectory(zero)]  # θ0 = 0, a = b = 0: all zero, kept for clarity
    for i in range(size):
        e = zero.copy()
        e[i] = 1.0
        for m, value, off in zip(maps, trajectory(e), offset):
            m[:, i] = value.ravel() - off
    bound = [
        np.tile(LIMIT_SHARE * half, len(t)),
        np.tile(LIMIT_SHARE * speed, len(t)),
        np.tile(LIMIT_SHARE * accel, len(t)),
    ]
    centre = [np.tile(mid, len(t)), np.zeros(len(t) * n), np.zeros(len(t) * n)]
    # −bound ≤ M x − centre ≤ bound, as G x ≤ h.
    G = np.vstack([np.vstack([m, -m]) for m in maps])
    h = np.concatenate([np.concatenate([b_ + c_, b_ - c_]) for b_, c_ in zip(bound, centre)])

    def slack(x: np.ndarray) -> np.ndarray:
        out: np.ndarray = h - G @ x
        return out

    rng = np.random.default_rng(seed)
    room = h - G[:, :n] @ mid

    def random_start() -> np.ndarray:
        # random coefficients decaying with the harmonic, each joint's scaled to 90 % of its own room
        coef = rng.normal(size=(2, n, K)) / np.arange(1, K + 1)
        x = np.concatenate([mid, coef[0].ravel(), coef[1].ravel()])
        for j in range(n):
            cols = np.concatenate([n + j * K + np.arange(K), n + n * K + j * K + np.arange(K)])
            motion = G[:, cols] @ x[cols]
            x[cols] *= 0.9 * float(np.min(room[motion > 0] / motion[motion > 0]))
        return x

    candidates = [random_start() for _ in range(starts)]
    costs = [cost(x) for x in candidates]
    start = float(np.exp(costs[0]))
    x0 = candidates[int(np.argmin(costs))]
    import scipy.optimize  # here: the command line's help reads LIMIT_SHARE without SciPy's optimisers

    res = scipy.optimize.minimize(
        cost,
        x0,
        method="SLSQP",
        jac="2-point",
        constraints=[{"type": "ineq", "fun": slack, "jac": lambda x: -G}],
        options={"maxiter": max_iterations, "ftol": 1e-6},
    )
    x = res.x if np.all(slack(res.x) >= -1e-9) and res.fun <= cost(x0) else x0
    center, a, b = unpack(x)
    full = np.linspace(0.0, period, 4 * samples, endpoint=False)  # the margins on a finer grid
    margins = _margins(*_series(full, period, center, a, b), limits)
    return Excitation(robot, period, period * periods, center, a, b, float(np.exp(cost(x))), start, limits, margins)


def load_trajectory(path: str | Path, robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a trajectory CSV written by :meth:`Excitation.write_csv`: t, θ, θ̇, θ̈.

    Raises:
        InvalidParameterError: The file is not such a CSV for ``robot``.
    """
    path = Path(path)
    try:
        table = np.genfromtxt(path, delimiter=",", names=True)
    except (OSError, ValueError) as exc:
        raise InvalidParameterError("trajectory", str(path), f"a trajectory CSV ({exc})") from None
    n = robot.nv
    wanted = ["t", *(f"{x}{j + 1}" for x in ("q", "v", "a") for j in range(n))]
    names = list(table.dtype.names or ())
    if names != wanted:
        raise InvalidParameterError("trajectory", str(path), f"the columns {','.join(wanted)} (it has {names})")
    cols = [np.asarray(table[c], dtype=float) for c in wanted]
    t = cols[0]
    return (
        t,
        np.column_stack(cols[1 : 1 + n]),
        np.column_stack(cols[1 + n : 1 + 2 * n]),
        np.column_stack(cols[1 + 2 * n :]),
    )
