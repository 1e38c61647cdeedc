"""The identification model: τ = Y(q, v, a) π, its parameters, and its base set.

Per joint j (a body of the chain), the standard parameters are Pinocchio's ten dynamic
parameters of the link carried by the joint, expressed at the joint's frame:
``m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz`` (the inertia about the frame's origin), and
three drive parameters: the viscous friction ``fv``, the Coulomb friction ``fc`` and the armature
``Ia`` (the rotor inertia through the gear). The columns are Pinocchio's joint torque regressor
(``computeJointTorqueRegressor``), then ``v_j``, ``tanh(v_j / ε)`` and ``a_j`` on joint j's row:

    τ = Y(q, v, a) π_links + diag(v) fv + diag(tanh(v / ε)) fc + diag(a) Ia

The Coulomb term is the plant's (:class:`~sensorless_ctrl.plant.Friction`, smoothed over ε).

Not every parameter is identifiable from joint torques: some never act (the first link's mass
on a vertical axis), others only in combinations. The *base parameters* (Gautier) are found by a
QR decomposition with column pivoting of the regressor stacked on random states: its numerical
rank r, the r independent columns, and K (r × P) with Y π = Y_b (K π) for every π.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot

__all__ = [
    "DRIVE_PARAMETERS",
    "LINK_PARAMETERS",
    "BaseParameters",
    "base_parameters",
    "parameter_names",
    "regressor",
    "robot_parameters",
    "robot_with_parameters",
]

#: A link's ten standard parameters, in Pinocchio's order (``Inertia.toDynamicParameters``).
LINK_PARAMETERS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
#: A joint's drive parameters: viscous and Coulomb friction, armature.
DRIVE_PARAMETERS = ("fv", "fc", "Ia")
#: Default ε of the Coulomb term tanh(v / ε) [rad/s], the plant's default.
COULOMB_SMOOTHING_RAD_S = 1e-3


def parameter_names(robot: Robot) -> list[str]:
    """The names of π: ``JOINT.m`` … ``JOINT.Izz`` joint by joint, then every ``fv``, every ``fc``, every ``Ia``."""
    links = [f"{j}.{p}" for j in robot.joint_names for p in LINK_PARAMETERS]
    drives = [f"{j}.{p}" for p in DRIVE_PARAMETERS for j in robot.joint_names]
    return links + drives


def robot_parameters(robot: Robot, viscous: np.ndarray | float = 0.0, coulomb: np.ndarray | float = 0.0) -> np.ndarray:
    """π of ``robot``: its links' inertias (payload included), the given friction, its model's armature."""
    model = robot.model
    links = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    nv = robot.nv
    fv = np.broadcast_to(np.asarray(viscous, dtype=float), (nv,))
    fc = np.broadcast_to(np.asarray(coulomb, dtype=float), (nv,))
    armature = np.asarray(model.armature, dtype=float).reshape(nv)
    out: np.ndarray = np.concatenate([links, fv, fc, armature])
    return out


def robot_with_parameters(robot: Robot, pi: np.ndarray) -> Robot:
    """A copy of ``robot`` whose links have the inertias of ``pi`` and whose armature is π's ``Ia``.

    Raises:
        InvalidParameterError: ``pi`` has the wrong size, or a link's parameters are not a physical
            inertia (negative mass or an inertia that is not positive semidefinite).
    """
    pi = np.asarray(pi, dtype=float)
    nv = robot.nv
    if pi.shape != (13 * nv,):
        raise InvalidParameterError("pi", pi.shape, f"{13 * nv} parameters (13 per joint)")
    model = pin.Model(robot.model)
    for k in range(nv):
        p = pi[10 * k : 10 * k + 10]
        if p[0] <= 0:
            raise InvalidParameterError(f"{robot.joint_names[k]}.m", float(p[0]), "a mass > 0 [kg]")
        model.inertias[k + 1] = pin.Inertia.FromDynamicParameters(p)
    model.armature = np.maximum(pi[12 * nv :], 0.0)
    return Robot(
        robot.name,
        model,
        robot.tool_frame,
        robot.q_rest,
        payload_kg=0.0,
        source=robot.source,
        locked_joints=robot.locked_joints,
    )


def regressor(
    robot: Robot,
    q: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    coulomb_smoothing_rad_s: float = COULOMB_SMOOTHING_RAD_S,
) -> np.ndarray:
    """Y stacked over samples: (N nv, 13 nv), sample k's joint j on row k nv + j.

    Args:
        robot: The arm (its kinematics; the inertias do not enter the regressor).
        q: Configurations (N, nq).
        v: Velocities (N, nv).
        a: Accelerations (N, nv).
        coulomb_smoothing_rad_s: ε of the Coulomb column tanh(v / ε).
    """
    q, v, a = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, v, a))
    nv, n = robot.nv, len(q)
    model = robot.model
    data = model.createData()
    out = np.zeros((n * nv, 13 * nv))
    for k in range(n):
        out[k * nv : (k + 1) * nv, : 10 * nv] = pin.computeJointTorqueRegressor(model, data, q[k], v[k], a[k])
    rows = np.arange(n * nv)
    joint = rows % nv
    vf, af = v.reshape(-1), a.reshape(-1)
    out[rows, 10 * nv + joint] = vf
    out[rows, 11 * nv + joint] = np.tanh(vf / coulomb_smoothing_rad_s)
    out[rows, 12 * nv + joint] = af
    return out


@dataclass(frozen=True)
class BaseParameters:
    """The base parameter set of an arm.

    Attributes:
        names: The standard parameters' names (:func:`parameter_names`), P of them.
        independent: Indices of the r standard parameters whose columns are independent.
        K: (r, P): the base parameters are β = K π, and Y π = Y[:, independent] β.
        rank: r, the regressor's numerical rank.
        tolerance: The relative tolerance on |R_ii| / |R_00| that set the rank.
    """

    names: tuple[str, ...]
    independent: np.ndarray
    K: np.ndarray
    rank: int
    tolerance: float

    def of(self, pi: np.ndarray) -> np.ndarray:
        """β = K π."""
        out: np.ndarray = self.K @ np.asarray(pi, dtype=float)
        return out

    def columns(self, Y: np.ndarray) -> np.ndarray:
        """Y_b: the columns of a stacked regressor that carry the base parameters."""
        out: np.ndarray = Y[:, self.independent]
        return out

    def labels(self, digits: int = 3) -> list[str]:
        """Each base parameter as its combination of standard ones, e.g. ``j2.Izz + 0.09 j3.m``."""
        out = []
        for i, row in enumerate(self.K):
            lead = self.names[self.independent[i]]
            terms = [
                f"{'+' if c > 0 else '-'} {abs(c):.{digits}g} {self.names[j]}"
                for j, c in enumerate(row)
                if j != self.independent[i] and abs(c) > 1e-9
            ]
            out.append(" ".join([lead, *terms]))
        return out


def random_states(robot: Robot, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random (q, v, a): positions uniform inside the limits (±π where there are none), v and a normal."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    theta = rng.uniform(lo, hi, size=(n, robot.nv))
    q = robot.from_coordinates(theta).reshape(n, robot.nq)
    return q, rng.normal(size=(n, robot.nv)), rng.normal(size=(n, robot.nv))


def base_parameters(
    robot: Robot, samples: int = 200, seed: int = 0, tolerance: float = 1e-8, drive: bool = True
) -> BaseParameters:
    """The base parameters from the regressor on ``samples`` random states (QR with column pivoting).

    Args:
        robot: The arm.
        samples: Random states stacked (each adds nv rows).
        seed: Their seed.
        tolerance: A column is dependent when its |R_ii| is below ``tolerance`` × |R_00| (the
            columns are first scaled to unit norm, so that kilograms and kg·m² compare).
        drive: Include the friction and armature parameters (else they are left out: columns
            of zeros, never identified).
    """
    import scipy.linalg  # here: importing the package (the command line's start) needs no SciPy

    q, v, a = random_states(robot, samples, seed)
    Y = regressor(robot, q, v, a, coulomb_smoothing_rad_s=1.0)
    P = Y.shape[1]
    if not drive:
        Y[:, 10 * robot.nv :] = 0.0
    norms = np.linalg.norm(Y, axis=0)
    # a column at rounding level (a parameter that never acts) is zero, not a direction to scale up
    zero = norms <= 1e-10 * norms.max()
    Y[:, zero] = 0.0
    scale = np.where(zero, 1.0, norms)
    _, R, piv = scipy.linalg.qr(Y / scale, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > tolerance * diag[0]))
    independent, dependent = piv[:rank], piv[rank:]
    # In the scaled columns: Ys[:, dependent] = Ys[:, independent] R1⁻¹ R2; undo the scaling.
    coupling = scipy.linalg.solve_triangular(R[:rank, :rank], R[:rank, rank:])
    K = np.zeros((rank, P))
    K[np.arange(rank), independent] = 1.0
    K[:, dependent] = coupling * scale[dependent][None, :] / scale[independent][:, None]
    K[np.abs(K) < 1e-12] = 0.0
    order = np.argsort(independent)  # in the order of the standard parameters
    return BaseParameters(tuple(parameter_names(robot)), independent[order], K[order], rank, tolerance)
