"""Identify an arm's dynamics from joint positions and torques: sensorless, physically consistent.

The chain, each step its own module:

1. :mod:`~sensorless_ctrl.identify.excitation`: a periodic Fourier excitation trajectory, optimised
   for the condition number of the base regressor inside the joint limits (``sensorless-ctrl excite``).
2. :mod:`~sensorless_ctrl.identify.data`: a log of positions and torques (a recorded run, a CSV or an
   NPZ), velocities and accelerations from the positions (zero-phase filtering, or the toolkit's
   Levant and filtering differentiators run forward and backward), and the parallel filter.
3. :mod:`~sensorless_ctrl.identify.regressor`: Pinocchio's joint torque regressor with friction and
   armature columns, and the base parameters (QR with column pivoting).
4. :mod:`~sensorless_ctrl.identify.estimate`: OLS, WLS and the physically consistent estimate (every
   link's pseudo-inertia positive semidefinite, an SDP solved by Clarabel through CVXPY).
5. :mod:`~sensorless_ctrl.identify.core`: :func:`identify` and its outputs (``identified.json``, an
   identified URDF, a scenario whose laws use it, a report with figures) (``sensorless-ctrl identify``).

No well-kept Python package puts these together on Pinocchio with friction, armature and
position-only data: FIGAROH (``figaroh``) identifies from measured or finite-difference
velocities and has no consistent estimate; this module uses Pinocchio's regressor and
SciPy/CVXPY for everything else, and compares with FIGAROH where it installs
(``benchmarks/bench_identify.py``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# The regressor is imported at once: its function ``regressor`` shares its module's name, and a
# submodule imported later would otherwise take the package's attribute.
from sensorless_ctrl.identify.regressor import (
    BaseParameters,
    base_parameters,
    parameter_names,
    regressor,
    robot_parameters,
    robot_with_parameters,
)

if TYPE_CHECKING:
    from sensorless_ctrl.identify.core import METHODS, Identification, identify, urdf_of, write_urdf
    from sensorless_ctrl.identify.data import ESTIMATORS, Derivatives, Log, derivatives, load_log, parallel_filter
    from sensorless_ctrl.identify.estimate import LeastSquares, consistent, least_squares, pseudo_inertia
    from sensorless_ctrl.identify.excitation import Excitation, LimitMargins, design_excitation, load_trajectory

__all__ = [
    "ESTIMATORS",
    "METHODS",
    "BaseParameters",
    "Derivatives",
    "Excitation",
    "Identification",
    "LeastSquares",
    "LimitMargins",
    "Log",
    "base_parameters",
    "consistent",
    "derivatives",
    "design_excitation",
    "identify",
    "least_squares",
    "load_log",
    "load_trajectory",
    "parallel_filter",
    "parameter_names",
    "pseudo_inertia",
    "regressor",
    "robot_parameters",
    "robot_with_parameters",
    "urdf_of",
    "write_urdf",
]


#: Where each public name lives: the package imports a module (SciPy, CVXPY) only when a name of it is used,
#: so that ``import sensorless_ctrl.identify.excitation`` (the command line's help) stays light.
_HOME = {
    **dict.fromkeys(("METHODS", "Identification", "identify", "urdf_of", "write_urdf"), "core"),
    **dict.fromkeys(("ESTIMATORS", "Derivatives", "Log", "derivatives", "load_log", "parallel_filter"), "data"),
    **dict.fromkeys(("LeastSquares", "consistent", "least_squares", "pseudo_inertia"), "estimate"),
    **dict.fromkeys(("Excitation", "LimitMargins", "design_excitation", "load_trajectory"), "excitation"),
}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
