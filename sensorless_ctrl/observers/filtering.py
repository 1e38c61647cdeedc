"""Levant's robust exact filtering differentiator (Levant & Livne 2020), first order by default.

A. Levant and M. Livne, "Robust exact filtering differentiators", European Journal of Control
55 (2020) 33–44. For differentiation order n = 1 and filtering order nf ≥ 1, with the measured
position f, filter states w1 … w_nf, estimates z0 ≈ f and z1 ≈ ḟ, m = 1 + nf and
⌊x⌉^p = |x|^p sign x:

    ẇ1      = −λm L^(1/(m+1))      ⌊w1⌉^(m/(m+1))     + w2
    …
    ẇ_nf    = −λ2 L^(nf/(m+1))     ⌊w1⌉^(2/(m+1))     + z0 − f
    ż0      = −λ1 L^((nf+1)/(m+1)) ⌊w1⌉^(1/(m+1))     + z1
    ż1      = −λ0 L sign(w1)

w1 is the nf-fold integral of z0 − f: the correction terms see the noise integrated, and a noise
of small local average (sampling noise, quantization) is filtered out, while exactness on
signals with |f̈| ≤ L is kept. nf = 0 is the standard first-order differentiator (w1 → z0 − f).
The default gains λ0 … λm are Levant's for the non-recursive form of order m
(:data:`~sensorless_ctrl.observers.levant.NONRECURSIVE_GAINS`: 1.1, 2.12, 2 for nf = 1), which the
paper uses.

Discretizations at the sample time h, in the chain's tangent coordinates y = (w1 … w_nf,
z0 ⊖ f, z1) and with kj the gain and pj = (m − j)/(m + 1) the power of row j:

* ``"explicit"``: forward Euler, y⁺_j = y_j + h (−kj ⌊σ⌉^pj + y_(j+1)), σ = y_0, with the
  Taylor terms Σ_(p≥2) h^p / p! y_(j+p) added among z0 … zn (Livne & Levant, "Proper
  discretization of homogeneous differentiators", Automatica 50, 2014, as in Levant & Livne's
  discrete filtering differentiator; nothing changes for n = 1). Its velocity error is O(h) from
  the sign term's chattering (h λ0 L).
* ``"implicit"`` (default): backward Euler, y⁺_j = y_j + h (−kj ⌊σ⁺⌉^pj + y⁺_(j+1)), with the
  sign set-valued at 0 (the implicit discretization of homogeneous differentiators: Mojallizadeh,
  Brogliato, Acary 2021 for nf = 0; the implicit realizations of filtering differentiators of
  arXiv:1911.09232). Substituting the rows from the last up, σ⁺ = y⁺_0 solves

      σ⁺ + Σ_(j<m) cj ⌊σ⁺⌉^pj + cm ζ = β,   cj = h^(j+1) kj,   β = Σ_i h^i y_i,   ζ ∈ Sign σ⁺,

  that is σ⁺ = 0 and ζ = β / cm when |β| ≤ cm; otherwise σ⁺ = sign(β) s^(m+1) where s > 0 is the
  unique root of the increasing polynomial s^(m+1) + Σ_(j<m) cj s^(m−j) = |β| − cm (closed form
  for m = 1, Newton's method from an upper bound otherwise, which converges monotonically on this
  convex polynomial), and ζ = sign β. No branch is taken on the state: the formulas hold in both
  cases (s = 0 inside), so the compiled engine traces them.

The implicit scheme's accuracy: once σ⁺ = 0, its backward Euler rows make z1 the backward
difference of z0, so without noise its velocity error is the secant's h |f̈| / 2 for every n
(exact on ramps), without chattering; for an error O(h^n) on z1, use the Taylor-matrix
discretization of :mod:`sensorless_ctrl.observers.homogeneous`.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from sensorless_ctrl._validate import integer_in, per_joint
from sensorless_ctrl.backend import Backend, Measurement
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.observers.levant import NONRECURSIVE_GAINS, default_acceleration_bound
from sensorless_ctrl.robot import Robot

__all__ = ["NEWTON_ITERATIONS", "FilteringDifferentiator", "chain_gains", "solve_implicit_chain"]

#: Newton iterations of the implicit step (m ≥ 2): from an upper bound within a factor m + 1 of the
#: factor m + 1 of the root, the error falls below round-off in fewer (tested against np.roots).
NEWTON_ITERATIONS = 8


def chain_gains(gains: tuple[float, ...], L: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """The gains kj = λ(m−j) L^((j+1)/(m+1)) and powers pj = (m − j)/(m + 1) of the rows j = 0 … m."""
    m = len(gains) - 1
    k = [gains[m - j] * L ** ((j + 1) / (m + 1)) for j in range(m + 1)]
    p = [(m - j) / (m + 1) for j in range(m + 1)]
    return k, p


def solve_implicit_chain(ops: Any, beta: Any, c: list[Any], one: Any) -> tuple[Any, Any]:
    """Solve σ + Σ_(j<m) cj ⌊σ⌉^((m−j)/(m+1)) + cm ζ = β, ζ ∈ Sign σ, elementwise.

    Args:
        ops: The backend.
        beta: β, one value per joint.
        c: c0 … cm (> 0), per joint.
        one: A vector of ones (per joint).

    Returns:
        (s, ζ) with σ = sign(β) s^(m+1): s ≥ 0 (0 when |β| ≤ cm) and ζ ∈ [−1, 1].
    """
    m = len(c) - 1
    rest = ops.maximum(ops.abs(beta), c[m]) - c[m]  # |β| − cm, or 0 inside
    zeta = ops.clip(beta / c[m], -one, one)
    if m == 1:  # s² + c0 s = rest
        half = 0.5 * c[0]
        return ops.sqrt(half * half + rest) - half, zeta
    # Terms a_d s^d for d = m+1 (a = 1), m (c0), …, 1 (c(m−1)); root ≤ (rest / a_d)^(1/d) for each d.
    coef = {m + 1: one, **{m - j: c[j] for j in range(m)}}
    s = rest ** (1.0 / (m + 1))
    for d, a in coef.items():
        if d <= m:
            s = ops.minimum(s, (rest / a) ** (1.0 / d))
    for _ in range(NEWTON_ITERATIONS):
        value = -rest
        slope = 0.0 * one
        for d, a in coef.items():
            value = value + a * s**d
            slope = slope + d * a * s ** (d - 1)
        s = ops.maximum(s - value / slope, 0.0 * one)
    return s, zeta


@OBSERVERS.register("filtering_levant")
class FilteringDifferentiator(Observer):
    """Levant & Livne's first-order filtering differentiator, vectorized over joints.

    Args:
        robot: The observed robot.
        dt_s: Sample time h [s].
        filter_order: nf, the number of filtering stages, 0 to 4 (0: the standard first-order
            differentiator in non-recursive form).
        L: Bound of |f̈| per joint [rad/s²] (> 0). Default: the bound the default Levant gains
            imply (:func:`~sensorless_ctrl.observers.levant.default_acceleration_bound`).
        gains: λ0 … λm, m = 1 + nf (default: Levant's non-recursive gains of order m); λ0 > 1.
        scheme: ``"implicit"`` (default) or ``"explicit"``.
        order: n, the differentiation order, 1 to 3 (m = n + nf ≤ 5): z1 … zn estimate the first
            n derivatives (z1 is the velocity estimate; see :meth:`derivatives`), L bounds
            |f^(n+1)|, and the rows follow the same pattern (Levant & Livne's D_(n,nf)).
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        filter_order: int = 1,
        L: float | tuple[float, ...] | None = None,
        gains: tuple[float, ...] | None = None,
        scheme: Literal["implicit", "explicit"] = "implicit",
        order: int = 1,
    ) -> None:
        super().__init__(robot, dt_s)
        self.order = integer_in("order", order, 1, 3)
        self.filter_order = integer_in("filter_order", filter_order, 0, 5 - self.order)
        m = self.filter_order + self.order
        self.L = per_joint("L", default_acceleration_bound(robot) if L is None else L, self.n, positive=True)
        gains = NONRECURSIVE_GAINS[m] if gains is None else tuple(gains)
        if len(gains) != m + 1 or any(not np.isfinite(g) or g <= 0 for g in gains):
            raise InvalidParameterError("gains", gains, f"{m + 1} positive gains λ0 … λ{m}")
        if gains[0] <= 1.0:
            hint = "the sign term's gain λ0 L must exceed the bound L for the differentiator to converge"
            raise InvalidParameterError("gains", gains, "λ0 > 1", hint)
        self.gains = tuple(float(g) for g in gains)
        if scheme not in ("implicit", "explicit"):
            raise InvalidParameterError("scheme", scheme, '"implicit" or "explicit"')
        self.scheme = scheme
        h = self.dt_s
        self._k, self._p = chain_gains(self.gains, self.L)
        self._hk = [h * k for k in self._k]
        self._c = [h ** (j + 1) * k for j, k in enumerate(self._k)]
        self._h = np.full(self.n, h)
        self._one = np.ones(self.n)
        self._taylor = [h**p / math.factorial(p) for p in range(m + 1)]

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        z0 = meas.position
        zeros = tuple(ops.zeros(self.n) for _ in range(self.filter_order + self.order))
        state = zeros[: self.filter_order] + (z0,) + zeros[self.filter_order :]
        return state, z0, state[self.filter_order + 1]

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        nf, m = self.filter_order, self.filter_order + self.order
        f = meas.position
        # The chain in tangent coordinates: (w1 … w_nf, z0 ⊖ f, z1 … zn).
        y = list(state[:nf]) + [ops.difference(f, state[nf])] + list(state[nf + 1 :])
        h = self._h
        if self.scheme == "implicit":
            beta = y[m]
            for i in range(m - 1, -1, -1):
                beta = y[i] + h * beta  # Σ_i h^i y_i, by Horner
            s, zeta = solve_implicit_chain(ops, beta, self._c, self._one)
            sgn = ops.sign(beta)
            new = [None] * (m + 1)
            new[m] = y[m] - self._hk[m] * zeta
            power = s  # s^(m−j), j from m−1 down
            for j in range(m - 1, 0, -1):
                new[j] = y[j] + h * new[j + 1] - self._hk[j] * sgn * power
                power = power * s
            new[0] = sgn * power * s  # σ⁺ = sign(β) s^(m+1) itself (0 exactly inside)
        else:
            sigma = y[0]
            sgn = ops.sign(sigma)
            mag = ops.abs(sigma)
            new = []
            for j in range(m):
                drift = h * y[j + 1]
                for p in range(2, m - j + 1) if j >= nf else ():  # Taylor terms among z0 … zn
                    drift = drift + self._taylor[p] * y[j + p]
                new.append(y[j] + drift - self._hk[j] * mag ** self._p[j] * sgn)
            new.append(y[m] - self._hk[m] * sgn)
        z0 = ops.integrate(f, new[nf])
        return tuple(new[:nf]) + (z0,) + tuple(new[nf + 1 :]), z0, new[nf + 1]

    def derivatives(self, state: tuple[Any, ...]) -> tuple[Any, ...]:
        """The estimates (z1, …, zn): velocity, acceleration, … from a state."""
        return tuple(state[self.filter_order + 1 :])

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "scheme": self.scheme,
            "order": self.order,
            "filter_order": self.filter_order,
            "L": self.L.tolist(),
            "gains": list(self.gains),
        }
