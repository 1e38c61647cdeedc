"""The joint reference contract the simulation loop reads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["JointReference", "JointSamples"]


@dataclass(frozen=True)
class JointSamples:
    """Reference samples at a set of times.

    Attributes:
        t_s: Times [s], shape (N,).
        q: Configurations, shape (N, nq).
        v: Velocities q̇d [rad/s], shape (N, nv).
        a: Accelerations q̈d [rad/s²], shape (N, nv).
    """

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


@runtime_checkable
class JointReference(Protocol):
    """Anything that gives qd, q̇d, q̈d at given times."""

    def sample(self, t_s: np.ndarray) -> JointSamples:
        """Reference at the times ``t_s`` [s]."""
        ...
