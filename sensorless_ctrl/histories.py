"""What the metrics and the plots read of a run: the :class:`RunHistories` protocol.

:class:`~sensorless_ctrl.simulate.SimulationResult` satisfies it; the metrics and the plots
depend on this protocol, not on the simulator, so that a result can compute its own metrics and
draw itself without an import cycle.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

__all__ = ["RunHistories"]


class RunHistories(Protocol):
    """Sampled histories of one run (K samples, nq or nv columns), as recorded by the simulator.

    Every member is read-only: a result is immutable.
    """

    @property
    def t_s(self) -> np.ndarray:
        """Sample times [s], (K,)."""
        ...

    @property
    def q(self) -> np.ndarray:
        """True configuration, (K, nq)."""
        ...

    @property
    def v(self) -> np.ndarray:
        """True velocity [rad/s], (K, nv)."""
        ...

    @property
    def tau(self) -> np.ndarray:
        """Applied torque [N·m], (K, nv)."""
        ...

    @property
    def q_hat(self) -> np.ndarray:
        """Estimated configuration, (K, nq)."""
        ...

    @property
    def v_hat(self) -> np.ndarray:
        """Estimated velocity [rad/s], (K, nv)."""
        ...

    @property
    def qd(self) -> np.ndarray:
        """Reference configuration, (K, nq)."""
        ...

    @property
    def dqd(self) -> np.ndarray:
        """Reference velocity [rad/s], (K, nv)."""
        ...

    @property
    def tau_d(self) -> np.ndarray:
        """External disturbance [N·m], (K, nv)."""
        ...

    @property
    def payload_kg(self) -> np.ndarray:
        """Payload [kg], (K,)."""
        ...

    @property
    def e(self) -> np.ndarray:
        """Tracking error qd ⊖ q [rad], (K, nv)."""
        ...

    @property
    def e_hat_q(self) -> np.ndarray:
        """Position estimation error q ⊖ q_hat [rad], (K, nv)."""
        ...

    @property
    def meta(self) -> Mapping[str, Any]:
        """The run's names, steps, seed and parameters."""
        ...

    @property
    def e_hat_v(self) -> np.ndarray:
        """Velocity estimation error v − v_hat [rad/s], (K, nv)."""
        ...

    @property
    def joint_names(self) -> list[str]:
        """Names of the joints."""
        ...
