"""Task-space paths for the tool frame: a common contract and the shapes of SPEC §6.

A :class:`Path` maps a path parameter φ [rad] to a position [m] and gives its
first and second derivatives with respect to φ; a :class:`TimeLaw` gives φ(t),
and :func:`timed` combines both into p(t), ṗ(t), p̈(t).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.registry import Registry

__all__ = [
    "PATHS",
    "Circle",
    "CustomPath",
    "Path",
    "Rose",
    "Segment",
    "TimeLaw",
    "timed",
]

#: Registry of path shapes by name.
PATHS: Registry[Path] = Registry("path")


def _vec3(name: str, value: object) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, "three numbers [m]") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InvalidParameterError(name, value, "three finite numbers [m]")
    return arr


def _positive(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, "a number > 0") from None
    if not np.isfinite(x) or x <= 0:
        raise InvalidParameterError(name, value, "a finite number > 0")
    return x


def plane_axes(normal: np.ndarray, x_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal in-plane axes (e1, e2) of the plane with ``normal``, e1 along ``x_axis`` projected."""
    n = normal / np.linalg.norm(normal)
    e1 = x_axis - (x_axis @ n) * n
    norm = np.linalg.norm(e1)
    if norm < 1e-9:
        raise InvalidParameterError("plane_x", x_axis.tolist(), "a direction not parallel to the plane normal")
    e1 = e1 / norm
    return e1, np.cross(n, e1)


class Path(ABC):
    """A 3D path p(φ) of the tool frame's origin."""

    registered_name = ""

    @abstractmethod
    def position(self, phi: np.ndarray) -> np.ndarray:
        """p(φ) [m], shape (N, 3)."""

    @abstractmethod
    def d_position(self, phi: np.ndarray) -> np.ndarray:
        """dp/dφ [m/rad], shape (N, 3)."""

    @abstractmethod
    def dd_position(self, phi: np.ndarray) -> np.ndarray:
        """d²p/dφ² [m/rad²], shape (N, 3)."""

    def describe(self) -> dict[str, object]:
        """Parameters, for reports."""
        return {"name": self.registered_name}


@dataclass(frozen=True)
class _PlanarPath(Path):
    """A path in a plane through ``center`` with normal ``plane_normal``."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    plane_normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    plane_x: tuple[float, float, float] = (1.0, 0.0, 0.0)
    _axes: tuple[np.ndarray, np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c = _vec3("center", self.center)
        n = _vec3("plane_normal", self.plane_normal)
        if np.linalg.norm(n) < 1e-12:
            raise InvalidParameterError("plane_normal", self.plane_normal, "a non-zero vector")
        e1, e2 = plane_axes(n, _vec3("plane_x", self.plane_x))
        object.__setattr__(self, "_axes", (c, e1, e2))

    def _planar(self, u: np.ndarray, w: np.ndarray, offset: bool) -> np.ndarray:
        c, e1, e2 = self._axes
        out: np.ndarray = np.outer(u, e1) + np.outer(w, e2)
        return out + c if offset else out

    def describe(self) -> dict[str, object]:
        return {
            "name": self.registered_name,
            "center": list(map(float, self.center)),
            "plane_normal": list(map(float, self.plane_normal)),
            "plane_x": list(map(float, self.plane_x)),
        }


@PATHS.register("circle")
@dataclass(frozen=True)
class Circle(_PlanarPath):
    """p(φ) = c + R (cos φ e1 + sin φ e2).

    Attributes:
        radius: R [m], > 0.
    """

    radius: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("radius", self.radius)

    def position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        return self._planar(self.radius * np.cos(phi), self.radius * np.sin(phi), True)

    def d_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        return self._planar(-self.radius * np.sin(phi), self.radius * np.cos(phi), False)

    def dd_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        return self._planar(-self.radius * np.cos(phi), -self.radius * np.sin(phi), False)

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "radius": self.radius}


@PATHS.register("rose")
@dataclass(frozen=True)
class Rose(_PlanarPath):
    """Four-petal rose (rhodonea r = a cos 2φ): p(φ) = c + a cos(2φ)(cos φ e1 + sin φ e2).

    Attributes:
        amplitude: Petal length a [m], > 0.
    """

    amplitude: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("amplitude", self.amplitude)

    def position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        r = self.amplitude * np.cos(2 * phi)
        return self._planar(r * np.cos(phi), r * np.sin(phi), True)

    def d_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        a = self.amplitude
        r, dr = a * np.cos(2 * phi), -2 * a * np.sin(2 * phi)
        return self._planar(dr * np.cos(phi) - r * np.sin(phi), dr * np.sin(phi) + r * np.cos(phi), False)

    def dd_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        a = self.amplitude
        r, dr, ddr = a * np.cos(2 * phi), -2 * a * np.sin(2 * phi), -4 * a * np.cos(2 * phi)
        c, s = np.cos(phi), np.sin(phi)
        return self._planar(ddr * c - 2 * dr * s - r * c, ddr * s + 2 * dr * c - r * s, False)

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "amplitude": self.amplitude}


@PATHS.register("segment")
@dataclass(frozen=True)
class Segment(Path):
    """Back and forth along a straight segment: p(φ) = p0 + (p1 − p0)(1 − cos φ)/2.

    One lap (φ from 0 to 2π) goes from ``start`` to ``end`` and back, at rest at both ends.

    Attributes:
        start: p0 [m].
        end: p1 [m].
    """

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    end: tuple[float, float, float] = (0.1, 0.0, 0.0)

    def __post_init__(self) -> None:
        if np.linalg.norm(_vec3("end", self.end) - _vec3("start", self.start)) <= 0:
            raise InvalidParameterError("end", self.end, "a point different from start")

    def position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        p0, p1 = np.asarray(self.start), np.asarray(self.end)
        out: np.ndarray = p0 + np.outer(0.5 * (1 - np.cos(phi)), p1 - p0)
        return out

    def d_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        return np.outer(0.5 * np.sin(phi), np.asarray(self.end) - np.asarray(self.start))

    def dd_position(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        return np.outer(0.5 * np.cos(phi), np.asarray(self.end) - np.asarray(self.start))

    def describe(self) -> dict[str, object]:
        return {"name": self.registered_name, "start": list(map(float, self.start)), "end": list(map(float, self.end))}


@dataclass(frozen=True, eq=False)
class CustomPath(Path):
    """A user path from three vectorized functions of φ, each returning (N, 3).

    Attributes:
        p: φ → p(φ) [m].
        dp: φ → dp/dφ [m/rad].
        ddp: φ → d²p/dφ² [m/rad²].
        name: Label for reports.
    """

    p: Callable[[np.ndarray], np.ndarray]
    dp: Callable[[np.ndarray], np.ndarray]
    ddp: Callable[[np.ndarray], np.ndarray]
    name: str = "custom"

    def _call(self, fn: Callable[[np.ndarray], np.ndarray], phi: np.ndarray, what: str) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        out = np.asarray(fn(phi), dtype=float)
        if out.shape != (phi.size, 3):
            raise InvalidParameterError(f"{self.name}.{what}", out.shape, f"an array of shape ({phi.size}, 3)")
        return out

    def position(self, phi: np.ndarray) -> np.ndarray:
        return self._call(self.p, phi, "p")

    def d_position(self, phi: np.ndarray) -> np.ndarray:
        return self._call(self.dp, phi, "dp")

    def dd_position(self, phi: np.ndarray) -> np.ndarray:
        return self._call(self.ddp, phi, "ddp")

    def describe(self) -> dict[str, object]:
        return {"name": self.name}


def _smoothstep(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(τ) = ∫s, s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and s'(τ), on τ in [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    big_s = 2.5 * tau**4 - 3.0 * tau**5 + tau**6
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    return big_s, s, ds


@dataclass(frozen=True)
class TimeLaw:
    """φ(t): from rest, the rate blends to 2π/T by the quintic s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ over ``ramp_s``.

    φ̇ and φ̈ are zero at t = 0 (and the jerk too). With ``laps`` set, the law
    slows down symmetrically and stops at rest after exactly ``laps`` laps,
    at t = laps T + ramp.

    Attributes:
        period_s: T, the time of one lap at full rate [s], > 0.
        ramp_s: Duration of the blend from rest [s], > 0.
        laps: Number of laps after which to stop (None: keep going).
    """

    period_s: float = 5.0
    ramp_s: float = 1.0
    laps: float | None = None

    def __post_init__(self) -> None:
        _positive("period_s", self.period_s)
        _positive("ramp_s", self.ramp_s)
        if self.laps is not None:
            _positive("laps", self.laps)
            if self.laps * self.period_s < self.ramp_s:
                raise InvalidParameterError(
                    "laps", self.laps, f"at least ramp_s / period_s = {self.ramp_s / self.period_s:g} laps"
                )

    @property
    def rate_rad_s(self) -> float:
        """Cruise rate 2π/T [rad/s]."""
        return 2 * np.pi / self.period_s

    @property
    def end_s(self) -> float:
        """Time the motion ends [s] (inf without ``laps``)."""
        return np.inf if self.laps is None else self.laps * self.period_s + self.ramp_s

    def __call__(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(φ, φ̇, φ̈) at the times ``t_s`` [s]."""
        t = np.asarray(t_s, dtype=float)
        w, tr = self.rate_rad_s, self.ramp_s
        big_s, s, ds = _smoothstep(t / tr)
        ramp = t < tr
        phi = np.where(ramp, w * tr * big_s, w * (t - 0.5 * tr))
        dphi = np.where(ramp, w * s, w)
        ddphi = np.where(ramp, w / tr * ds, 0.0)
        if self.laps is not None:
            t_end = self.end_s
            phi_end = w * (t_end - tr)
            u = (t_end - t) / tr
            big_s2, s2, ds2 = _smoothstep(u)
            down = t > t_end - tr
            phi = np.where(down, phi_end - w * tr * big_s2, phi)
            dphi = np.where(down, w * s2, dphi)
            ddphi = np.where(down, -w / tr * ds2, ddphi)
            after = t >= t_end
            phi = np.where(after, phi_end, phi)
            dphi = np.where(after, 0.0, dphi)
            ddphi = np.where(after, 0.0, ddphi)
        t0 = t <= 0
        return np.where(t0, 0.0, phi), np.where(t0, 0.0, dphi), np.where(t0, 0.0, ddphi)


def timed(path: Path, law: TimeLaw, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p(t), ṗ(t), p̈(t) of ``path`` under ``law`` [m, m/s, m/s²], each (N, 3)."""
    phi, dphi, ddphi = law(t_s)
    dp = path.d_position(phi)
    p = path.position(phi)
    return p, dp * dphi[:, None], path.dd_position(phi) * (dphi**2)[:, None] + dp * ddphi[:, None]
