"""The observer contract: joint state estimates from the measurements.

An observer is configured once (robot, sample time, gains) and is then a pure
function of its state: the simulation loop keeps the state and passes it back
at every sample. Its :meth:`~Observer.start` and :meth:`~Observer.update` are written once on
the backend ``ops`` (:mod:`sensorless_ctrl.backend`), so that the Python engine evaluates them
and the compiled engine traces them.

What it may read is declared by :attr:`Observer.reads` and is all the
:class:`~sensorless_ctrl.backend.Measurement` it is given contains: ``"position"`` (always),
``"velocity_sensor"`` (a noisy velocity measurement), ``"truth"`` (the plant's true state:
oracles only, labelled so in every table and figure).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.backend import READS, Backend, Measurement, NumpyBackend
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.registry import Registry
from sensorless_ctrl.robot import Robot

__all__ = ["OBSERVERS", "Observer", "observer_label"]

#: Registry of observers by name.
OBSERVERS: Registry[Observer] = Registry("observer")


class Observer(ABC):
    """Base class of velocity (and position) estimators.

    Args:
        robot: The robot whose joints are observed (only its dimensions and
            configuration space are used).
        dt_s: Sample time Ts [s] at which :meth:`update` is called.

    Attributes:
        ops: The numeric backend bound to ``robot``, for evaluating the observer by hand.
    """

    registered_name: ClassVar[str] = ""
    #: What the observer reads: "position", and "velocity_sensor" and/or "truth".
    reads: ClassVar[frozenset[str]] = frozenset({"position"})
    #: The parameters that are model-scaled when all of them are left out, each with the field of
    #: :class:`~sensorless_ctrl.gains.ScaledGains` it takes (see :mod:`sensorless_ctrl.gains`).
    scaled_defaults: ClassVar[Mapping[str, str]] = {}

    def __init__(self, robot: Robot, dt_s: float) -> None:
        bad = set(self.reads) - set(READS)
        if bad or "position" not in self.reads:
            raise InvalidParameterError(
                f"{type(self).__name__}.reads", sorted(self.reads), f"'position' and any of {', '.join(READS[1:])}"
            )
        self.robot = robot
        self.dt_s = positive_scalar("dt_s", dt_s)
        self.n = robot.nv
        self.ops = NumpyBackend(robot)

    @property
    def oracle(self) -> bool:
        """True when the observer reads the plant's true state."""
        return "truth" in self.reads

    @abstractmethod
    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        """Initial state and estimate from the first sample.

        Args:
            ops: The backend to compute with.
            meas: The first measurement (what :attr:`reads` declares, nothing else).

        Returns:
            (state, q_hat [nq], v_hat [nv]).
        """

    @abstractmethod
    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        """One sample later: (new state, q_hat [nq], v_hat [nv]). Arguments as in :meth:`start`."""

    def measurement(self, y: Any, velocity: Any = None, true_q: Any = None, true_v: Any = None) -> Measurement:
        """The measurement this observer is given: the parts it does not declare are dropped."""
        return Measurement(self.reads, y, velocity, true_q, true_v)

    def describe(self) -> dict[str, Any]:
        """Parameters, for reports."""
        return {"name": self.registered_name}


def observer_label(observer: Observer | str) -> str:
    """The observer's name for tables and figures; an oracle says so."""
    if isinstance(observer, str):
        name = observer
        oracle = OBSERVERS.get(name).reads >= {"truth"} if name in OBSERVERS else False
    else:
        name = observer.registered_name or type(observer).__name__
        oracle = observer.oracle
    return f"{name} (oracle)" if oracle else name
