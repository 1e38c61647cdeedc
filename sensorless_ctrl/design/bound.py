"""The super-twisting loop's lumped perturbation, bounded over a scenario's uncertainty along its reference.

On the sliding manifold (σ = 0, the estimates exact) the computed-torque super-twisting law
(SPEC §4) leaves, per joint,

    σ̇ = −a |σ|^(1/2) sign σ − w + ρ,    ẇ = b sign σ,
    ρ(t) = M̂(qd)⁻¹ [ τ̂(qd, q̇d, q̈d) − τ_p(qd, q̇d, q̈d) + τd(t) ],

where τ̂ is the laws' inverse dynamics (their nominal model) and τ_p the plant's, both by
RNEA. The plant's link i has its mass and rotational inertia scaled by f_i = 1 + δ_i
(:meth:`~sensorless_ctrl.robot.Robot.perturbed`) and carries a payload m at the tool, so its
inertial parameters, and with them τ_p, are affine in (δ, m) (RNEA is linear in them):

    τ_p = τ_0 + Σ_i δ_i τ_i + m τ_m,

with τ_i = Y_i π_i (Pinocchio's joint-torque regressor Y, block i, times link i's parameters
π_i) and τ_m the regressor times the parameters of a 1 kg point mass at the tool. Then, with
g_i = M̂⁻¹ τ_i and h = M̂⁻¹ τ_m,

    ρ(t; δ, m) = ρ_0(t) − Σ_i δ_i g_i(t) − m h(t) + M̂⁻¹ τd(t),    ρ_0 = M̂⁻¹ (τ̂ − τ_0),

affine in the uncertainty, so its extremes over the box |δ_i| ≤ r, 0 ≤ m ≤ m_max are at
its vertices and are written in closed form per joint: r Σ_i |g_ij| + the payload's side
+ ρ_0. The disturbance, unknown within |τd_k| ≤ D_k and |τ̇d_k| ≤ D'_k, adds Σ_k |M̂⁻¹_jk| D_k to
|ρ_j|, and Σ_k (|M̂⁻¹_jk| D'_k + |d/dt M̂⁻¹_jk| D_k) to |ρ̇_j|. The time derivative of every
other term is taken along the reference by central differences of the sampled series.

What is computed, then: at each sample of the reference (every ``dt_s``), the exact
maximum over the box of |ρ_j| and |ρ̇_j|; the bound is the maximum over the samples times a
safety factor (default 1.2), which covers the sampling of the path and the tracking error
(the runs move about the reference, not on it). Steps of the payload and the disturbance's
pulses and steps are jumps of ρ, not slopes: they are listed (time and size bound), not put
into the bound on ρ̇, which the super-twisting conditions ask for between jumps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.design import DEFAULT_SAFETY
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.plant import Disturbance, Pulse, Sinusoid, Step
from sensorless_ctrl.robot import Robot, point_mass_inertia

__all__ = [
    "PerturbationBound",
    "Uncertainty",
    "bound_along",
    "disturbance_rates",
    "mass_matrix",
    "perturbation_series",
]


@dataclass(frozen=True)
class Uncertainty:
    """The box the bound holds over.

    Attributes:
        mass_spread: r: every link's mass factor within [1 − r, 1 + r], 0 <= r < 1.
        payload_max_kg: The payload within [0, payload_max_kg] [kg].
        disturbance_nm: D_k, the bound of |τd_k| per joint [N·m].
        disturbance_rate_nm_s: D'_k, the bound of |τ̇d_k| between jumps per joint [N·m/s].
        jumps_s: The times at which ρ may jump (payload changes, the disturbance's pulse edges and steps).
        smooth_disturbance_nm: The bound of the disturbance's terms that do not jump (its sinusoids) [N·m]
            (None: all of ``disturbance_nm``).
        initial_payload_kg: The payload from the start (its bound within [0, it] is the continuous part).
    """

    mass_spread: float
    payload_max_kg: float
    disturbance_nm: np.ndarray
    disturbance_rate_nm_s: np.ndarray
    jumps_s: tuple[float, ...] = ()
    smooth_disturbance_nm: np.ndarray | None = None
    initial_payload_kg: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass_spread) and 0.0 <= self.mass_spread < 1.0):
            raise InvalidParameterError("mass_spread", self.mass_spread, "a fraction in [0, 1)")
        if not (np.isfinite(self.payload_max_kg) and self.payload_max_kg >= 0.0):
            raise InvalidParameterError("payload_max_kg", self.payload_max_kg, "a mass >= 0 in kg")
        if self.smooth_disturbance_nm is None:
            object.__setattr__(self, "smooth_disturbance_nm", np.asarray(self.disturbance_nm, dtype=float))
        if not (np.isfinite(self.initial_payload_kg) and 0.0 <= self.initial_payload_kg <= self.payload_max_kg):
            raise InvalidParameterError("initial_payload_kg", self.initial_payload_kg, "a mass in [0, payload_max_kg]")
        for name in ("disturbance_nm", "disturbance_rate_nm_s", "smooth_disturbance_nm"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.ndim != 1 or not np.all(np.isfinite(value)) or np.any(value < 0):
                raise InvalidParameterError(name, getattr(self, name), "finite values >= 0, one per joint")
            object.__setattr__(self, name, value)

    def describe(self) -> dict[str, Any]:
        """As JSON."""
        return {
            "mass_spread": self.mass_spread,
            "payload_max_kg": self.payload_max_kg,
            "disturbance_nm": self.disturbance_nm.tolist(),
            "disturbance_rate_nm_s": self.disturbance_rate_nm_s.tolist(),
            "jumps_s": list(self.jumps_s),
            "smooth_disturbance_nm": np.asarray(self.smooth_disturbance_nm).tolist(),
            "initial_payload_kg": self.initial_payload_kg,
        }


@dataclass(frozen=True)
class PerturbationBound:
    """The perturbation's bound per joint, and its series along the reference.

    Attributes:
        t_s: The reference's sample times [s].
        rho: max over the box of |ρ_j| at each sample [rad/s²], (N, nv).
        rate: max over the box of |ρ̇_j| at each sample [rad/s³], (N, nv).
        rho_max: The bound on |ρ_j|: the samples' maximum times the safety factor [rad/s²].
        rate_max: The bound on |ρ̇_j| between jumps: likewise [rad/s³].
        jump_max: The bound on a jump of ρ_j (a payload change of m_max, a pulse or step) [rad/s²].
        smooth_max: The bound on |ρ_j| without the jumping terms (the mass errors, the disturbance's
            sinusoids, the payload from the start) [rad/s²]: what the integral term picks up from the start.
        safety: The safety factor.
        uncertainty: The box.
        gain_range: (Γ_min, Γ_max) per joint: the extremes over the box's vertices, at some of the
            samples, of the diagonal of M_p⁻¹ M̂ (the control's gain on σ̇: 1 on the nominal model).
    """

    t_s: np.ndarray
    rho: np.ndarray
    rate: np.ndarray
    rho_max: np.ndarray
    rate_max: np.ndarray
    jump_max: np.ndarray
    smooth_max: np.ndarray
    safety: float
    uncertainty: Uncertainty
    gain_range: tuple[np.ndarray, np.ndarray] = field(default=(np.ones(0), np.ones(0)))

    def describe(self) -> dict[str, Any]:
        """As JSON (without the series)."""
        return {
            "method": "closed-form maximum over the uncertainty box's vertices (rho is affine in the link-mass "
            "factors and the payload), at every sample of the reference, times the safety factor",
            "samples": len(self.t_s),
            "dt_s": float(self.t_s[1] - self.t_s[0]) if len(self.t_s) > 1 else 0.0,
            "safety": self.safety,
            "uncertainty": self.uncertainty.describe(),
            "rho_max_rad_s2": self.rho_max.tolist(),
            "rate_max_rad_s3": self.rate_max.tolist(),
            "jump_max_rad_s2": self.jump_max.tolist(),
            "smooth_max_rad_s2": self.smooth_max.tolist(),
            "gain_min": self.gain_range[0].tolist(),
            "gain_max": self.gain_range[1].tolist(),
        }


def disturbance_rates(
    disturbance: Disturbance, nv: int
) -> tuple[np.ndarray, np.ndarray, tuple[float, ...], np.ndarray]:
    """(D, D', jump times, D_smooth): the bound of |τd|, of |τ̇d| between jumps, when it jumps, the sinusoids' bound.

    A sinusoid's slope is at most 2π f times its amplitude; a pulse or a step has no slope but
    jumps (at its edges) by its amplitude.
    """
    rate, smooth = np.zeros(nv), np.zeros(nv)
    jumps: list[float] = []
    for term in disturbance.terms:
        if isinstance(term, Sinusoid):
            rate += 2.0 * np.pi * term.frequency_hz * term.bound(nv)
            smooth += term.bound(nv)
        elif isinstance(term, Pulse):
            jumps += [term.start_s, term.start_s + term.width_s]
        elif isinstance(term, Step):
            jumps.append(term.start_s)
        else:  # a term kind this bound does not know cannot be bounded honestly
            raise InvalidParameterError("disturbance", type(term).__name__, "sinusoid, pulse or step terms")
    return disturbance.bound(nv), rate, tuple(sorted(set(jumps))), smooth


def mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """M(q) by CRBA, made symmetric (Pinocchio fills its upper triangle)."""
    M = np.asarray(pin.crba(model, data, q))
    return np.asarray(np.triu(M) + np.triu(M, 1).T)


def perturbation_series(
    laws: Robot, base: Robot, q: np.ndarray, v: np.ndarray, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ρ_0, g, h, M̂⁻¹) along the samples: shapes (N, nv), (N, links, nv), (N, nv), (N, nv, nv).

    ``laws`` is the controllers' model, ``base`` the plant's at mass factors 1 without payload.
    """
    model, data = laws.model, laws.model.createData()
    bmodel, bdata = base.model, base.model.createData()
    n, nv = len(q), laws.nv
    links = bmodel.njoints - 1
    joint, point = point_mass_inertia(bmodel, base.tool_frame_id, 1.0)
    pi_links = [bmodel.inertias[i].toDynamicParameters() for i in range(1, bmodel.njoints)]
    pi_point = point.toDynamicParameters()
    rho0 = np.empty((n, nv))
    g = np.empty((n, links, nv))
    h = np.empty((n, nv))
    minv = np.empty((n, nv, nv))
    armature = np.asarray(bmodel.armature, dtype=float)
    for k in range(n):
        Mi = np.linalg.inv(mass_matrix(model, data, q[k]))
        Y = pin.computeJointTorqueRegressor(bmodel, bdata, q[k], v[k], a[k])
        tau_i = np.stack([Y[:, 10 * i : 10 * i + 10] @ pi_links[i] for i in range(links)])  # (links, nv)
        tau0 = tau_i.sum(axis=0) + armature * a[k]
        tau_m = Y[:, 10 * (joint - 1) : 10 * joint] @ pi_point
        rho0[k] = Mi @ (pin.rnea(model, data, q[k], v[k], a[k]) - tau0)
        g[k] = tau_i @ Mi.T
        h[k] = Mi @ tau_m
        minv[k] = Mi
    return rho0, g, h, minv


def _gain_range(
    laws: Robot, base: Robot, q: np.ndarray, unc: Uncertainty, samples: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """The extremes of diag(M_p⁻¹ M̂) over the box's vertices at ``samples`` evenly spaced samples."""
    nv = laws.nv
    data = laws.model.createData()
    lo, hi = np.full(nv, np.inf), np.full(nv, -np.inf)
    links = base.model.njoints - 1
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * links, indexing="ij")).reshape(links, -1).T
    if links > 10:  # 2^links vertices: beyond 1024, the extreme ones and the centre
        corners = np.vstack([np.ones(links), -np.ones(links), np.eye(links), -np.eye(links)])
    plants = []
    for m in sorted({0.0, unc.payload_max_kg}):
        for c in corners:
            p = base.perturbed(1.0 + unc.mass_spread * c).with_payload(m)
            plants.append((p.model, p.model.createData()))
    for k in np.linspace(0, len(q) - 1, min(samples, len(q))).astype(int):
        Mhat = mass_matrix(laws.model, data, q[k])
        for model, pdata in plants:
            gain = np.diag(np.linalg.solve(mass_matrix(model, pdata, q[k]), Mhat))
            lo, hi = np.minimum(lo, gain), np.maximum(hi, gain)
    return lo, hi


def bound_along(
    laws: Robot,
    base: Robot,
    t_s: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    uncertainty: Uncertainty,
    safety: float = DEFAULT_SAFETY,
) -> PerturbationBound:
    """The :class:`PerturbationBound` of the box ``uncertainty`` along the samples (t, q, q̇, q̈) of a reference.

    Args:
        laws: The controllers' model (M̂, τ̂).
        base: The plant's model at mass factors 1, without payload.
        t_s: Sample times [s], evenly spaced, at least 3.
        q: The reference's configurations at those times.
        v: Its velocities.
        a: Its accelerations.
        uncertainty: The box.
        safety: The factor (>= 1) on the sampled maximum.
    """
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or len(t_s) < 3 or not np.all(np.diff(t_s) > 0):
        raise InvalidParameterError("t_s", f"{len(t_s)} samples", "at least 3 increasing sample times")
    if not (np.isfinite(safety) and safety >= 1.0):
        raise InvalidParameterError("safety", safety, "a factor >= 1")
    nv = laws.nv
    for name, value in (("disturbance_nm", uncertainty.disturbance_nm), ("rate", uncertainty.disturbance_rate_nm_s)):
        if value.shape != (nv,):
            raise InvalidParameterError(f"uncertainty.{name}", value.tolist(), f"{nv} values, one per joint")
    rho0, g, h, minv = perturbation_series(laws, base, q, v, a)
    r, m = uncertainty.mass_spread, uncertainty.payload_max_kg
    D, Dr = uncertainty.disturbance_nm, uncertainty.disturbance_rate_nm_s

    def extreme(x0: np.ndarray, gi: np.ndarray, hh: np.ndarray, dist: np.ndarray, m: float = m) -> np.ndarray:
        spread = r * np.abs(gi).sum(axis=1) + dist
        pay = -m * hh
        upper = x0 + spread + np.maximum(pay, 0.0)
        lower = x0 - spread + np.minimum(pay, 0.0)
        return np.asarray(np.maximum(np.abs(upper), np.abs(lower)))

    rho = extreme(rho0, g, h, np.abs(minv) @ D)

    def d(x: np.ndarray) -> np.ndarray:  # the one derivative used: along the samples, central differences
        return np.asarray(np.gradient(x, t_s, axis=0))

    rate = extreme(d(rho0), d(g), d(h), np.abs(minv) @ Dr + np.abs(d(minv)) @ D)
    smooth_d = np.abs(minv) @ np.asarray(uncertainty.smooth_disturbance_nm)
    smooth = extreme(rho0, g, h, smooth_d, uncertainty.initial_payload_kg)
    jump = m * np.abs(h).max(axis=0) + (np.abs(minv) @ D).max(axis=0)
    return PerturbationBound(
        t_s=t_s,
        rho=rho,
        rate=rate,
        rho_max=safety * rho.max(axis=0),
        rate_max=safety * rate.max(axis=0),
        jump_max=safety * jump,
        smooth_max=safety * smooth.max(axis=0),
        safety=float(safety),
        uncertainty=uncertainty,
        gain_range=_gain_range(laws, base, q, uncertainty),
    )
