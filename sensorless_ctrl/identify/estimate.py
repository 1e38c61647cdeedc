"""Estimators: least squares on the base parameters, and the physically consistent estimate.

Ordinary and weighted least squares estimate the base parameters; the consistent estimate, a
semidefinite program, every standard parameter.

Least squares (Gautier): β̂ = argmin ‖Y_b β − τ‖², with the covariance σ² (Y_bᵀ Y_b)⁻¹ and σ² the
residual's variance; weighted, each joint's rows divided by that joint's residual standard deviation
(from a first, ordinary fit), which evens out joints whose torques differ in scale and noise.

Physically consistent (Wensing, Kim and Slotine, 2017): a link's ten parameters are those of a
rigid body if and only if its pseudo-inertia

    J = [[½ tr(Ī) 1 − Ī, h], [hᵀ, m]]    (Ī: the inertia about the frame's origin, h = m c)

is positive semidefinite, a linear matrix inequality in π. The estimate minimises the weighted
torque residual over every standard parameter under J_i ⪰ 0 for every link, friction and armature
≥ 0, and optional bounds on the masses and the centres of mass; a small penalty on the distance to
the CAD values, scaled per parameter, picks the CAD value along the directions the data does not
inform (the parameters outside the base set); its weight is 10⁻⁴ of the data's weakest identified
direction, so that it never moves what the data determines. CVXPY states it, Clarabel (an
interior-point conic solver) solves it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.identify.regressor import BaseParameters

__all__ = ["LeastSquares", "consistent", "least_squares", "pseudo_inertia"]

#: Weight of the pull toward CAD, relative to the data's weakest identified direction.
CAD_PULL = 1e-4
#: A parameter's scale in the pull toward CAD, by kind, where its CAD value is smaller.
_SCALE_FLOOR = {"m": 0.1, "mc": 0.01, "I": 1e-3, "fv": 0.1, "fc": 0.1, "Ia": 1e-3}


@dataclass(frozen=True)
class LeastSquares:
    """A least-squares estimate of the base parameters.

    Attributes:
        beta: β̂ (r,).
        std: Its standard deviations (r,).
        sigma: The residual's standard deviation per joint (nv,) [N·m].
        weighted: Whether the rows were weighted per joint.
        rows: The equations used.
    """

    beta: np.ndarray
    std: np.ndarray
    sigma: np.ndarray
    weighted: bool
    rows: int

    @property
    def relative_std(self) -> np.ndarray:
        """Std / |β| (inf where β is 0)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            out: np.ndarray = np.where(self.beta != 0, self.std / np.abs(self.beta), np.inf)
        return out


def _per_joint_sigma(residual: np.ndarray, nv: int, dof: int) -> np.ndarray:
    r = residual.reshape(-1, nv)
    scale = np.sqrt(len(residual) / max(1, len(residual) - dof))
    out: np.ndarray = np.sqrt(np.mean(r**2, axis=0)) * scale
    return out


def least_squares(Yb: np.ndarray, tau: np.ndarray, nv: int, weighted: bool = False) -> LeastSquares:
    """OLS (or WLS with ``weighted``) of τ = Y_b β; rows stacked sample by sample, nv per sample.

    Raises:
        InvalidParameterError: Fewer equations than parameters, or a rank-deficient Y_b (the data
            does not excite every base parameter: record a richer trajectory, ``sensorless-ctrl excite``).
    """
    n_rows, r = Yb.shape
    if n_rows <= r:
        raise InvalidParameterError("data", n_rows, f"more equations than the {r} base parameters: record longer")
    s = np.linalg.svd(Yb / np.maximum(np.linalg.norm(Yb, axis=0), 1e-300), compute_uv=False)
    if s[-1] <= 1e-10 * s[0]:
        raise InvalidParameterError(
            "data",
            f"condition number {s[0] / max(s[-1], 1e-300):.3g}",
            f"a trajectory that excites all {r} base parameters (this one leaves {int(np.sum(s <= 1e-10 * s[0]))} "
            "unexcited): move every joint, at several speeds and accelerations (sensorless-ctrl excite designs one)",
        )
    beta, *_ = np.linalg.lstsq(Yb, tau, rcond=None)
    sigma = _per_joint_sigma(tau - Yb @ beta, nv, r)
    if weighted:
        w = np.tile(1.0 / np.maximum(sigma, 1e-12 * max(float(sigma.max()), 1e-300)), n_rows // nv)
        Yw, tw = Yb * w[:, None], tau * w
        beta, *_ = np.linalg.lstsq(Yw, tw, rcond=None)
        rw = tw - Yw @ beta
        cov = (rw @ rw / (n_rows - r)) * np.linalg.inv(Yw.T @ Yw)
        sigma = _per_joint_sigma(tau - Yb @ beta, nv, r)
    else:
        res = tau - Yb @ beta
        cov = (res @ res / (n_rows - r)) * np.linalg.inv(Yb.T @ Yb)
    return LeastSquares(beta, np.sqrt(np.maximum(np.diag(cov), 0.0)), sigma, weighted, n_rows)


def pseudo_inertia(p: np.ndarray) -> np.ndarray:
    """The 4 × 4 pseudo-inertia of a link's ten parameters (Pinocchio's order)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (float(x) for x in p)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    sigma = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    h = np.array([hx, hy, hz])
    out: np.ndarray = np.block([[sigma, h[:, None]], [h[None, :], np.array([[m]])]])
    return out


def _scales(names: tuple[str, ...], prior: np.ndarray) -> np.ndarray:
    out = np.zeros(len(names))
    for i, name in enumerate(names):
        kind = name.rsplit(".", 1)[1]
        floor = _SCALE_FLOOR["mc" if kind.startswith("mc") else "I" if kind.startswith("I") and kind != "Ia" else kind]
        out[i] = max(abs(float(prior[i])), floor)
    return out


def consistent(
    Y: np.ndarray,
    tau: np.ndarray,
    nv: int,
    base: BaseParameters,
    prior: np.ndarray,
    sigma: np.ndarray | None = None,
    mass_range: tuple[float, float] | None = None,
    com_box_m: float | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The physically consistent estimate of every standard parameter.

    Args:
        Y: The full regressor (rows stacked sample by sample), (N nv, 13 nv).
        tau: The torques stacked alike.
        nv: Joints.
        base: The base parameters (their names name π's entries).
        prior: The CAD values of π.
        sigma: Per-joint residual standard deviation to weight the rows with (default: none).
        mass_range: Each link's mass within (low, high) × its CAD mass (default: any mass ≥ 0).
        com_box_m: Each centre of mass within this distance of the CAD one, per axis [m].

    Returns:
        (π, solver facts: status, time, the smallest pseudo-inertia eigenvalue).

    Raises:
        InvalidParameterError: The problem is infeasible (the bounds exclude every consistent model).
    """
    import cvxpy as cp

    P = Y.shape[1]
    if sigma is not None:
        w = np.tile(1.0 / np.maximum(sigma, 1e-12 * max(float(np.max(sigma)), 1e-300)), len(tau) // nv)
        Y, tau = Y * w[:, None], tau * w
    # ‖Y π − τ‖² = ‖R π − c‖² + const, from the QR of [Y τ]: a P × P problem whatever the data's length.
    R_aug: np.ndarray = np.linalg.qr(np.column_stack([Y, tau]), mode="r")  # type: ignore[assignment]  # mode "r": R alone
    R, c = R_aug[:P, :P], R_aug[:P, P]
    scale = _scales(base.names, prior)
    RS = R * scale[None, :]
    # The pull toward CAD is CAD_PULL times the data's weakest identified direction (its smallest
    # singular value above the rank tolerance, squared): negligible wherever the data informs.
    sv = np.linalg.svd(RS, compute_uv=False)
    informed = sv[sv > 1e-8 * sv[0]]
    pull = CAD_PULL * float(informed[-1] ** 2)
    z = cp.Variable(P)  # the scaled distance to CAD: π = prior + scale z
    pi = prior + cp.multiply(scale, z)
    constraints = []
    for k in range(nv):
        p = pi[10 * k : 10 * k + 10]
        m, h = p[0], p[1:4]
        ixx, ixy, iyy, ixz, iyz, izz = (p[4 + i] for i in range(6))
        trace_half = 0.5 * (ixx + iyy + izz)
        sigma_m = cp.bmat(
            [
                [trace_half - ixx, -ixy, -ixz],
                [-ixy, trace_half - iyy, -iyz],
                [-ixz, -iyz, trace_half - izz],
            ]
        )
        J = cp.bmat(
            [
                [sigma_m, cp.reshape(h, (3, 1), order="F")],
                [cp.reshape(h, (1, 3), order="F"), cp.reshape(m, (1, 1), order="F")],
            ]
        )
        constraints.append(0.5 * (J + J.T) >> 0)
        m_cad = float(prior[10 * k])
        if mass_range is not None:
            constraints += [m >= mass_range[0] * m_cad, m <= mass_range[1] * m_cad]
        if com_box_m is not None and m_cad > 0:
            c_cad = prior[10 * k + 1 : 10 * k + 4] / m_cad
            constraints += [h >= m * (c_cad - com_box_m), h <= m * (c_cad + com_box_m)]
    constraints.append(pi[10 * nv :] >= 0)  # friction and armature
    objective = cp.Minimize(cp.sum_squares(RS @ z - (c - R @ prior)) + pull * cp.sum_squares(z))
    problem = cp.Problem(objective, constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise InvalidParameterError("consistent", str(exc), "a solvable consistent identification") from None
    if problem.status not in ("optimal", "optimal_inaccurate") or z.value is None:
        raise InvalidParameterError(
            "bounds",
            problem.status,
            "bounds on the masses and centres of mass that some physically consistent model meets (widen them)",
        )
    estimate = prior + scale * np.asarray(z.value)
    eig = min(float(np.linalg.eigvalsh(pseudo_inertia(estimate[10 * k : 10 * k + 10])).min()) for k in range(nv))
    facts: dict[str, Any] = {
        "status": str(problem.status),
        "solve_s": float(problem.solver_stats.solve_time or 0.0),
        "min_eig": eig,
    }
    out: np.ndarray = np.asarray(estimate, dtype=float)
    return out, facts
