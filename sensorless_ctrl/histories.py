"""What the metrics and the plots read of a run: the :class:`RunHistories` protocol.

:class:`~sensorless_ctrl.simulate.SimulationResult` satisfies it; the metrics and the plots
depend on this protocol, not on the simulator, so that a result can compute its own metrics and
draw itself without an import cycle.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

__all__ = ["RunHistories"]


class RunHistories(Protocol):
    """Sampled histories of one run (K samples, nq or nv columns), as recorded by the simulator."""

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    q_hat: np.ndarray
    v_hat: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    tau_d: np.ndarray
    payload_kg: np.ndarray
    e: np.ndarray
    e_hat_q: np.ndarray
    meta: dict[str, Any]

    @property
    def e_hat_v(self) -> np.ndarray: ...

    @property
    def joint_names(self) -> list[str]: ...
