"""An exact discrete-time homogeneous differentiator (Koch, Reichhartinger, Horn, Fridman 2020).

S. Koch, M. Reichhartinger, M. Horn, L. Fridman, "Discrete-time implementation of homogeneous
differentiators", IEEE Transactions on Automatic Control 65(2) (2020) 757–762; with filtering
stages as in B. Andritsch, M. Horn, S. Koch, H. Niederwieser, M. Wetzlinger, M. Reichhartinger,
"The robust exact differentiator toolbox revisited: filtering and discretization features",
IEEE ICM 2021.

The continuous robust exact differentiator of order m has the error dynamics of a chain of m + 1
integrators whose eigenvalues all sit at s(σ) = −r |σ|^(−1/(m+1)) (homogeneous of degree −1
in the output error σ). The discrete-time differentiator keeps that structure exactly:

* the chain (w1 … w_nf, z0, z1), m = 1 + nf, is propagated by its exact transition matrix
  Φ = exp(A h) (the Taylor matrix, Φ_ij = h^(j−i) / (j−i)!), so that a polynomial signal of
  degree 1 is predicted without error;
* the correction gain is the one that places all m + 1 eigenvalues of the discrete error
  dynamics at ζ = exp(h s(σ)) (the matched image of s), by Ackermann's formula
  λ(ζ) = p(Φ) O⁻¹ e_m with p(x) = (x − ζ)^(m+1) and O the observability matrix of (Φ, e_0ᵀ).
  λ is a polynomial in ζ whose vector coefficients are computed once.

σ = z0 − f without filtering, σ = w1 (the nf-fold integral of z0 − f) with filtering. When σ → 0
the eigenvalues go to 0 (dead-beat), when |σ| is large they approach 1: the gains adapt to the
error as the continuous differentiator's do, and without noise the error on a signal of degree 1
vanishes (to round-off) after convergence.

This toolkit uses the current-estimator form of the same observer: the estimate at sample k
already uses f_k (x̂_k = x̃_k − Φ⁻¹ λ(ζ) σ_k with the prediction x̃_k = Φ x̂_(k−1)); its error
dynamics (I − Φ⁻¹ λ e_0ᵀ) Φ have the same eigenvalues as Φ − λ e_0ᵀ. Between samples the signal
is taken as linear (a first-order hold) in the filtering integrators, so that z0 too is exact on a
ramp (a zero-order hold would leave it half a sample behind).

The default r = (1.1 L)^(1/(m+1)) makes the sign term's gain r^(m+1) Levant's λ0 L with λ0 = 1.1.
"""

from __future__ import annotations

from math import comb, factorial
from typing import Any

import numpy as np

from sensorless_ctrl._validate import integer_in, per_joint
from sensorless_ctrl.backend import Backend, Measurement
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.observers.levant import default_acceleration_bound
from sensorless_ctrl.robot import Robot

__all__ = ["DiscreteHomogeneousDifferentiator", "eigenvalue_gain_coefficients", "taylor_matrix"]

#: |σ| below this is taken as this (ζ = 0 to double precision), to keep |σ|^(−1/(m+1)) finite.
_TINY = 1e-300


def taylor_matrix(size: int, h: float) -> np.ndarray:
    """Φ = exp(A h) of a chain of ``size`` integrators: Φ_ij = h^(j−i) / (j−i)! for j ≥ i."""
    phi = np.zeros((size, size))
    for i in range(size):
        for j in range(i, size):
            phi[i, j] = h ** (j - i) / factorial(j - i)
    return phi


def eigenvalue_gain_coefficients(size: int, h: float) -> np.ndarray:
    """Coefficients C [size, size + 1] of the current-estimator gain Φ⁻¹ λ(ζ) = Σ_d C[:, d] (1 − ζ)^d.

    λ(ζ) places every eigenvalue of Φ − λ e_0ᵀ at ζ (Ackermann's formula). It is expanded in
    powers of u = 1 − ζ, p(Φ) = (Φ − I + u I)^size = Σ_k C(size, k) (Φ − I)^k u^(size−k), where
    Φ − I is nilpotent with small entries: the coefficients carry no cancellation, and the gain,
    which vanishes like u as ζ → 1, is evaluated to full relative accuracy there.
    """
    phi = taylor_matrix(size, h)
    c = np.zeros(size)
    c[0] = 1.0
    observability = np.array([c @ np.linalg.matrix_power(phi, k) for k in range(size)])
    base = np.linalg.solve(observability, np.eye(size)[:, -1])
    phi_inv = taylor_matrix(size, -h)  # exp(−A h)
    nilpotent = phi - np.eye(size)
    coefficients = np.zeros((size, size + 1))
    for k in range(size + 1):
        coefficients[:, size - k] = comb(size, k) * (phi_inv @ np.linalg.matrix_power(nilpotent, k) @ base)
    return coefficients


@OBSERVERS.register("discrete_homogeneous")
class DiscreteHomogeneousDifferentiator(Observer):
    """Koch et al.'s exact discrete-time homogeneous differentiator of first order.

    Args:
        robot: The observed robot.
        dt_s: Sample time h [s].
        filter_order: nf, the number of filtering stages, 0 to 3.
        L: Bound of |f^(n+1)| per joint (> 0), used for the default r. Default: the bound of
            |f̈| the default Levant gains imply
            (:func:`~sensorless_ctrl.observers.levant.default_acceleration_bound`).
        r: The eigenvalue scale r per joint (> 0). Default: (1.1 L)^(1/(m+1)).
        order: n, the differentiation order, 1 to 3: z1 … zn estimate the first n derivatives
            (z1 is the velocity estimate; see :meth:`derivatives`). The chain then has
            m + 1 = n + nf + 1 states, and a polynomial of degree n is tracked exactly.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        filter_order: int = 0,
        L: float | tuple[float, ...] | None = None,
        r: float | tuple[float, ...] | None = None,
        order: int = 1,
    ) -> None:
        super().__init__(robot, dt_s)
        self.filter_order = integer_in("filter_order", filter_order, 0, 3)
        self.order = integer_in("order", order, 1, 3)
        m = self.filter_order + self.order
        self.L = per_joint("L", default_acceleration_bound(robot) if L is None else L, self.n, positive=True)
        self.r = per_joint("r", (1.1 * self.L) ** (1.0 / (m + 1)) if r is None else r, self.n, positive=True)
        h = self.dt_s
        self._phi = taylor_matrix(m + 1, h)
        self._gain = eigenvalue_gain_coefficients(m + 1, h)
        # First-order hold of the signal in the filtering integrators: row nf − p gets h^p p/(p+1)! δ.
        self._hold = [
            h ** (self.filter_order - i) * (self.filter_order - i) / factorial(self.filter_order - i + 1)
            for i in range(self.filter_order)
        ]
        self._hr = h * self.r
        self._power = -1.0 / (m + 1)

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        f = meas.position
        zeros = tuple(ops.zeros(self.n) for _ in range(self.filter_order + self.order))
        state = (f,) + zeros[: self.filter_order] + (f,) + zeros[self.filter_order :]
        return state, f, state[self.filter_order + 2]

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        nf, m = self.filter_order, self.filter_order + self.order
        f_prev, chain = state[0], state[1:]
        f = meas.position
        # The chain in tangent coordinates about the new sample: (w1 … w_nf, z0 ⊖ f, z1 … zn).
        y = list(chain[:nf]) + [ops.difference(f, chain[nf])] + list(chain[nf + 1 :])
        predicted = []
        for i in range(m + 1):
            row = 0.0 * y[m] + y[i]
            for j in range(i + 1, m + 1):
                row = row + self._phi[i, j] * y[j]
            predicted.append(row)
        if nf:
            step = ops.difference(f_prev, f)
            for i in range(nf):
                predicted[i] = predicted[i] + self._hold[i] * step
        sigma = predicted[0]
        # u = 1 − ζ, ζ = exp(h s(σ)) the eigenvalue.
        u = 1.0 - ops.exp(-self._hr * ops.maximum(ops.abs(sigma), _TINY) ** self._power)
        new = []
        for i in range(m + 1):
            gain = self._gain[i, m + 1] + 0.0 * u
            for d in range(m, -1, -1):
                gain = gain * u + self._gain[i, d]
            new.append(predicted[i] - gain * sigma)
        z0 = ops.integrate(f, new[nf])
        return (f,) + tuple(new[:nf]) + (z0,) + tuple(new[nf + 1 :]), z0, new[nf + 1]

    def derivatives(self, state: tuple[Any, ...]) -> tuple[Any, ...]:
        """The estimates (z1, …, zn): velocity, acceleration, … from a state."""
        return tuple(state[self.filter_order + 2 :])

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "order": self.order,
            "filter_order": self.filter_order,
            "L": self.L.tolist(),
            "r": self.r.tolist(),
        }
