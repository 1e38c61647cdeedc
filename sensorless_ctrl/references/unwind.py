"""Unwinding: a revolute joint that must turn through more than its range, kept inside its limits.

A path that encloses the base axis makes the base joint turn through a full
revolution per lap, but a joint with limits ±180° cannot: the paper's circle
"suddenly changes from a value of 180° to −180°" (an instantaneous wrap, which
the real joint cannot follow). The physically realisable version is an
unwinding: when the unwrapped IK angle θ(t) reaches the middle of the
forbidden gap (c* = (lower + upper)/2 + π, i.e. ±180° for limits of ±180°),
the joint swings back by one turn while the path goes on:

    θd(t) = θ(t) − 2π Σ_k s_k S((t − t_k)/T + 1/2),   S(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]

with t_k the crossing times, s_k = ±1 their directions and T the shortest
duration (on a 0.05 s grid) for which |θ̇d| and |θ̈d| stay within a fraction of
the joint's speed and acceleration limits and θd inside its limits (minus the
IK margin). During the unwinding the tool leaves the path (it sweeps once
round the base in the other direction), as the real arm must.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["Unwinding", "unwind_joint"]


@dataclass(frozen=True)
class Unwinding:
    """Which joints to unwind, and how fast.

    Attributes:
        joints: Joint indices (0-based) to unwind; their limits are ignored by the IK.
        limit_fraction: Fraction of the speed and acceleration limits the unwinding may use, in (0, 1].
        max_duration_s: Longest unwinding tried [s].
    """

    joints: tuple[int, ...] = (0,)
    limit_fraction: float = 0.95
    max_duration_s: float = 8.0

    def __post_init__(self) -> None:
        if not self.joints or any(not isinstance(j, int | np.integer) or j < 0 for j in self.joints):
            raise InvalidParameterError("unwind.joints", self.joints, "one or more joint indices >= 0")
        if not 0 < self.limit_fraction <= 1:
            raise InvalidParameterError("unwind.limit_fraction", self.limit_fraction, "a fraction in (0, 1]")
        if not self.max_duration_s > 0:
            raise InvalidParameterError("unwind.max_duration_s", self.max_duration_s, "a duration > 0 [s]")


def _step(t: np.ndarray, center: float, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S, dS/dt, d²S/dt² of the quintic step centred at ``center`` lasting ``duration``."""
    tau = np.clip((t - center) / duration + 0.5, 0.0, 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return s, ds, dds


def unwind_joint(
    t_s: np.ndarray,
    theta: np.ndarray,
    lower: float,
    upper: float,
    velocity_limit: float,
    acceleration_limit: float,
    spec: Unwinding,
    name: str = "joint",
) -> tuple[np.ndarray, list[dict[str, float]]]:
    """One joint's unwrapped angle on a time grid → the unwound angle, and the unwindings made.

    Args:
        t_s: Grid times [s], (N,), evenly spaced.
        theta: Unwrapped angle on the grid [rad], (N,).
        lower: Lower limit, margin included [rad].
        upper: Upper limit, margin included [rad].
        velocity_limit: Speed limit [rad/s].
        acceleration_limit: Acceleration limit [rad/s²].
        spec: How fast the unwinding may be.
        name: Joint name, for errors.

    Returns:
        The unwound angle (N,) and one record per unwinding: ``center_s``, ``duration_s``, ``direction``.

    Raises:
        InvalidParameterError: The joint's range is under 2π minus the motion during an unwinding, so no
            unwinding within the limits exists.
    """
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta, dtype=float)
    switch = 0.5 * (lower + upper) + np.pi  # the middle of the forbidden gap, modulo 2π
    # Turns to remove at the start, so that the start lies inside the limits.
    shift0 = 2 * np.pi * np.round((theta[0] - 0.5 * (lower + upper)) / (2 * np.pi))
    x = theta - shift0
    level = np.floor((x - switch) / (2 * np.pi))  # which copy of the gap the angle has passed
    crossings = np.flatnonzero(np.diff(level) != 0)
    events = [(float(t[k] + (t[k + 1] - t[k]) * 0.5), float(np.sign(level[k + 1] - level[k]))) for k in crossings]
    if not events:
        return x, []
    dt = float(t[1] - t[0])
    vmax, amax = spec.limit_fraction * velocity_limit, spec.limit_fraction * acceleration_limit
    v_path = np.gradient(x, dt)
    a_path = np.gradient(v_path, dt)
    for duration in np.arange(0.1, spec.max_duration_s + 1e-9, 0.05):
        out, v, a = x.copy(), v_path.copy(), a_path.copy()
        for center, direction in events:
            s, ds, dds = _step(t, center, duration)
            out -= 2 * np.pi * direction * s
            v -= 2 * np.pi * direction * ds
            a -= 2 * np.pi * direction * dds
        ok = np.all(np.abs(v) <= vmax) and np.all(np.abs(a) <= amax) and np.all(out >= lower) and np.all(out <= upper)
        if ok:
            return out, [{"center_s": c, "duration_s": float(duration), "direction": d} for c, d in events]
    raise InvalidParameterError(
        f"unwinding of {name}",
        f"{len(events)} turn(s)",
        f"a path whose unwinding fits within {spec.limit_fraction:g} of the speed limit {velocity_limit:g} rad/s, "
        f"the acceleration limit {acceleration_limit:g} rad/s² and the limits [{lower:.3f}, {upper:.3f}] rad "
        f"in at most {spec.max_duration_s:g} s; slow the path down or allow a larger fraction",
    )
