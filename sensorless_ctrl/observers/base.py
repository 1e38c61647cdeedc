"""The observer contract: joint state estimates from the measurements.

An observer is configured once (robot, sample time, gains) and is then a pure
function of its state: the simulation loop keeps the state and passes it back
at every sample. What it may read is declared by :attr:`Observer.reads`:
``"position"`` (always), ``"velocity_sensor"`` (a noisy velocity measurement),
``"truth"`` (the plant's true state: oracles only).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.registry import Registry
from sensorless_ctrl.robot import Robot

__all__ = ["OBSERVERS", "Observer"]

#: Registry of observers by name.
OBSERVERS: Registry[Observer] = Registry("observer")


class Observer(ABC):
    """Base class of velocity (and position) estimators.

    Args:
        robot: The robot whose joints are observed (only its dimensions and
            configuration space are used).
        dt_s: Sample time Ts [s] at which :meth:`update` is called.
    """

    registered_name: ClassVar[str] = ""
    #: What the observer reads besides the position measurement.
    reads: ClassVar[frozenset[str]] = frozenset({"position"})

    def __init__(self, robot: Robot, dt_s: float) -> None:
        self.robot = robot
        self.dt_s = positive_scalar("dt_s", dt_s)
        self.n = robot.nv

    @abstractmethod
    def start(
        self, y: np.ndarray, y_v: np.ndarray | None, q: np.ndarray, v: np.ndarray
    ) -> tuple[Any, np.ndarray, np.ndarray]:
        """Initial state and estimate from the first sample.

        Args:
            y: Measured configuration [nq].
            y_v: Velocity sensor reading [nv] (None unless ``"velocity_sensor"`` in :attr:`reads`).
            q: True configuration [nq] (meaningful only for oracles).
            v: True velocity [nv] (meaningful only for oracles).

        Returns:
            (state, q_hat [nq], v_hat [nv]).
        """

    @abstractmethod
    def update(
        self, state: Any, y: np.ndarray, y_v: np.ndarray | None, q: np.ndarray, v: np.ndarray
    ) -> tuple[Any, np.ndarray, np.ndarray]:
        """One sample later: new state and estimate. Arguments as in :meth:`start`."""

    def describe(self) -> dict[str, Any]:
        """Parameters, for reports."""
        return {"name": self.registered_name}
