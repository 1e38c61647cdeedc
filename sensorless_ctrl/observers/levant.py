"""Levant's robust exact differentiators (SPEC §3).

First order, per joint, with measured position α and states z0 ≈ α, z1 ≈ α̇:

    ż0 = −λ1 L^(1/2) |z0 − α|^(1/2) sign(z0 − α) + z1
    ż1 = −λ0 L sign(z0 − α)

(the paper writes the second line as −λ0 L sign(z1 − ż0), the same thing, since
z1 − ż0 = λ1 L^(1/2) |z0 − α|^(1/2) sign(z0 − α)). L bounds |α̈|; λ0 > 1 is
needed so that λ0 L dominates it.

Two discretizations at the sample time h:

* ``"explicit"``: forward Euler, z⁺ = z + h f(z, α⁺); accuracy ~L h² on z0 and
  ~L h on z1, with numerical chattering.
* ``"implicit"``: backward Euler, solved in closed form per joint (Mojallizadeh,
  Brogliato, Acary, IJRNC 31, 2021); no numerical chattering. With k1 = λ1 √L,
  k2 = λ0 L and b = z0 + h z1 − α⁺:

      |b| ≤ h² k2:  σ = 0,  ζ = b / (h² k2)
      otherwise:    s = (−h k1 + √(h² k1² + 4(|b| − h² k2))) / 2,  σ = sign(b) s²,  ζ = sign(b)
      z1⁺ = z1 − h k2 ζ,   z0⁺ = α⁺ + σ

  The two cases are one formula, which is how it is computed (no branch, the same on every
  backend): s = √((h k1 / 2)² + max(|b|, h² k2) − h² k2) − h k1 / 2 is exactly 0 inside
  (√(x²) = x in floating point), so σ = sign(b) s², and ζ = clip(b / (h² k2), −1, 1).

The arbitrary-order differentiator (Levant 2003, recursive form) of order n
estimates the first n derivatives; its default gains are Levant's
λ = 1.1, 1.5, 2, 3, 5, 8 (λ0 on the innermost, sign, term).

On a configuration manifold (continuous joints) the differences z0 − α are
taken with ``pin.difference`` and z0 is moved with ``pin.integrate``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np

from sensorless_ctrl._validate import per_joint
from sensorless_ctrl.backend import Backend, Measurement
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.gains import scaled_defaults
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.presets import preset, register_preset
from sensorless_ctrl.robot import Robot

__all__ = [
    "LEVANT_RECURSIVE_GAINS",
    "NONRECURSIVE_GAINS",
    "PAPER_TABLE2",
    "ArbitraryOrderDifferentiator",
    "LevantDifferentiator",
    "default_acceleration_bound",
]

#: Table 2 of the paper: per-joint λ0, λ1, L of the Catalyst-5.
PAPER_TABLE2 = {
    "lambda0": (20.0, 20.0, 20.0, 20.0, 20.0),
    "lambda1": (5.0, 15.0, 5.0, 2.5, 5.0),
    "L": (15.0, 5.0, 5.0, 5.0, 15.0),
}
register_preset("catalyst5", "levant", PAPER_TABLE2)

#: Default L [rad/s²] off the Catalyst: λ0 L = 330 rad/s², the same order as Table 2's 100 to 300.
DEFAULT_L = 300.0

#: Levant (2003): λ0 … λ5 of the recursive form, suitable for orders n ≤ 5.
LEVANT_RECURSIVE_GAINS = (1.1, 1.5, 2.0, 3.0, 5.0, 8.0)


#: Levant's gains λ0 … λm of the non-recursive form of order m (Levant 2018; Levant & Livne 2020,
#: who use them for the filtering differentiator of differentiation order n and filtering order
#: nf, with m = n + nf).
NONRECURSIVE_GAINS = {
    1: (1.1, 1.5),
    2: (1.1, 2.12, 2.0),
    3: (1.1, 3.06, 4.16, 3.0),
    4: (1.1, 4.57, 9.30, 10.03, 5.0),
    5: (1.1, 6.75, 20.26, 32.24, 23.72, 7.0),
}


def default_acceleration_bound(robot: Robot) -> float | tuple[float, ...]:
    """The bound L of |q̈| [rad/s²] per joint that the default Levant gains imply.

    On the Catalyst, Table 2's sign-term gain λ0 L divided by Levant's standard λ0 = 1.1
    (273, 91, 91, 91, 273 rad/s²); elsewhere :data:`DEFAULT_L`. The other estimators use it by
    default, so that they are compared at the same assumed bound.
    """
    table = preset(robot, "levant")
    if table is not None:
        return tuple(a * b / 1.1 for a, b in zip(table["lambda0"], table["L"], strict=True))
    return DEFAULT_L


def _check_lambda0(lambda0: np.ndarray, raw: Any) -> None:
    if np.any(lambda0 <= 1.0):
        raise InvalidParameterError(
            "lambda0",
            raw,
            "values > 1",
            "the sign term's gain λ0 L must exceed the bound L of |α̈| for the differentiator to converge",
        )


def _default_table(robot: Robot, key: str, fallback: float) -> float | tuple[float, ...]:
    """Table 2 for the Catalyst (found by its model's content), Levant's standard gain elsewhere."""
    table = preset(robot, "levant")
    return fallback if table is None else table[key]


@OBSERVERS.register("levant")
class LevantDifferentiator(Observer):
    """First-order robust exact differentiator, vectorized over joints.

    Args:
        robot: The observed robot.
        dt_s: Sample time h [s].
        lambda0: λ0 per joint (> 1). Default: Table 2 on the Catalyst, 1.1 elsewhere.
        lambda1: λ1 per joint (> 0). Default: Table 2 on the Catalyst, 1.5 elsewhere.
        L: Bound of |α̈| per joint [rad/s²] (> 0). Default: Table 2 on the Catalyst; elsewhere
            the model-scaled L a scenario file gives (:func:`~sensorless_ctrl.gains.scaled_defaults`,
            at least 300 rad/s², which covers the accelerations of a super-twisting controller's
            reaching phase; a smaller L gives less noise but loses track of a fast transient).
        scheme: ``"implicit"`` (default) or ``"explicit"``.
    """

    scaled_defaults: ClassVar[Mapping[str, str]] = {"L": "L"}

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        lambda0: float | tuple[float, ...] | None = None,
        lambda1: float | tuple[float, ...] | None = None,
        L: float | tuple[float, ...] | None = None,
        scheme: Literal["implicit", "explicit"] = "implicit",
    ) -> None:
        super().__init__(robot, dt_s)
        raw0 = _default_table(robot, "lambda0", 1.1) if lambda0 is None else lambda0
        self.lambda0 = per_joint("lambda0", raw0, self.n)
        _check_lambda0(self.lambda0, raw0)
        self.lambda1 = per_joint(
            "lambda1", _default_table(robot, "lambda1", 1.5) if lambda1 is None else lambda1, self.n
        )
        if L is None:  # Table 2 on the Catalyst, else a scenario file's model-scaled L
            L = scaled_defaults(robot, self).get("L", _default_table(robot, "L", DEFAULT_L))
        self.L = per_joint("L", L, self.n, positive=True)
        if scheme not in ("implicit", "explicit"):
            raise InvalidParameterError("scheme", scheme, '"implicit" or "explicit"')
        self.scheme = scheme
        h = self.dt_s
        self.k1 = self.lambda1 * np.sqrt(self.L)
        self.k2 = self.lambda0 * self.L
        self._h2k2 = h * h * self.k2
        self._half_hk1 = 0.5 * h * self.k1
        self._half_hk1_sq = self._half_hk1**2
        self._hk1 = h * self.k1
        self._hk2 = h * self.k2
        self._h = np.full(self.n, h)  # per-joint arrays: numpy is faster on array × array than on scalar × array
        self._one = np.ones(self.n)

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        z0 = meas.position
        z1 = ops.zeros(self.n)
        return (z0, z1), z0, z1

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        z0, z1 = state
        y = meas.position
        h = self._h
        if self.scheme == "implicit":
            b = ops.difference(y, ops.integrate(z0, h * z1))
            s = ops.sqrt(self._half_hk1_sq + (ops.maximum(ops.abs(b), self._h2k2) - self._h2k2)) - self._half_hk1
            sigma = ops.sign(b) * s * s
            zeta = ops.clip(b / self._h2k2, -self._one, self._one)
            z1n = z1 - self._hk2 * zeta
            z0n = ops.integrate(y, sigma)
        else:
            e = ops.difference(y, z0)
            sgn = ops.sign(e)
            dz0 = z1 - self.k1 * ops.sqrt(ops.abs(e)) * sgn
            z1n = z1 - self._hk2 * sgn
            z0n = ops.integrate(z0, h * dz0)
        return (z0n, z1n), z0n, z1n

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "scheme": self.scheme,
            "lambda0": self.lambda0.tolist(),
            "lambda1": self.lambda1.tolist(),
            "L": self.L.tolist(),
        }


@OBSERVERS.register("levant_arbitrary")
class ArbitraryOrderDifferentiator(Observer):
    """Levant's arbitrary-order differentiator (recursive form), explicit Euler.

    For order n, with f the measured position,

        v0 = −λn L^(1/(n+1)) |z0 − f|^(n/(n+1)) sign(z0 − f) + z1
        vi = −λ(n−i) L^(1/(n+1−i)) |zi − v(i−1)|^((n−i)/(n+1−i)) sign(zi − v(i−1)) + z(i+1)
        vn = −λ0 L sign(zn − v(n−1)),     żi = vi.

    z1 estimates the velocity, z2 the acceleration (see :meth:`derivatives`).

    Args:
        robot: The observed robot.
        dt_s: Sample time [s].
        order: n, from 1 to 5.
        L: Bound of |f^(n+1)| per joint (> 0).
        gains: λ0 … λn (default: Levant's 1.1, 1.5, 2, 3, 5, 8); λ0 > 1.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        order: int = 2,
        L: float | tuple[float, ...] = 10.0,
        gains: tuple[float, ...] | None = None,
    ) -> None:
        super().__init__(robot, dt_s)
        if not isinstance(order, int | np.integer) or not 1 <= int(order) <= 5:
            raise InvalidParameterError("order", order, "an integer from 1 to 5")
        self.order = int(order)
        self.L = per_joint("L", L, self.n)
        gains = LEVANT_RECURSIVE_GAINS[: self.order + 1] if gains is None else tuple(gains)
        if len(gains) != self.order + 1 or any(not np.isfinite(g) or g <= 0 for g in gains):
            raise InvalidParameterError("gains", gains, f"{self.order + 1} positive gains λ0 … λ{self.order}")
        _check_lambda0(np.array([gains[0]]), gains)
        self.gains = tuple(float(g) for g in gains)
        n = self.order
        # Row i: gain λ(n−i) L^(1/(n+1−i)) and exponent (n−i)/(n+1−i).
        self._k = [self.gains[n - i] * self.L ** (1.0 / (n + 1 - i)) for i in range(n + 1)]
        self._p = [(n - i) / (n + 1 - i) for i in range(n + 1)]

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        z = (meas.position,) + tuple(ops.zeros(self.n) for _ in range(self.order))
        return z, z[0], z[1]

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        z = state
        n, h = self.order, self.dt_s
        rates = []
        previous = None
        for i in range(n + 1):
            e = ops.difference(meas.position, z[0]) if i == 0 else z[i] - previous
            if i < n:
                rate = -self._k[i] * ops.abs(e) ** self._p[i] * ops.sign(e) + z[i + 1]
            else:
                rate = -self._k[i] * ops.sign(e)
            rates.append(rate)
            previous = rate
        new = (ops.integrate(z[0], h * rates[0]),) + tuple(z[i] + h * rates[i] for i in range(1, n + 1))
        return new, new[0], new[1]

    @staticmethod
    def derivatives(state: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """The estimates (z1, …, zn): velocity, acceleration, … from a state."""
        return tuple(state[1:])

    def describe(self) -> dict[str, Any]:
        return {"name": self.registered_name, "order": self.order, "L": self.L.tolist(), "gains": list(self.gains)}
