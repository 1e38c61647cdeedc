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
    def t_s(self) -> np.ndarray: ...

    @property
    def q(self) -> np.ndarray: ...

    @property
    def v(self) -> np.ndarray: ...

    @property
    def tau(self) -> np.ndarray: ...

    @property
    def q_hat(self) -> np.ndarray: ...

    @property
    def v_hat(self) -> np.ndarray: ...

    @property
    def qd(self) -> np.ndarray: ...

    @property
    def dqd(self) -> np.ndarray: ...

    @property
    def tau_d(self) -> np.ndarray: ...

    @property
    def payload_kg(self) -> np.ndarray: ...

    @property
    def e(self) -> np.ndarray: ...

    @property
    def e_hat_q(self) -> np.ndarray: ...

    @property
    def meta(self) -> Mapping[str, Any]: ...

    @property
    def e_hat_v(self) -> np.ndarray: ...

    @property
    def joint_names(self) -> list[str]: ...
