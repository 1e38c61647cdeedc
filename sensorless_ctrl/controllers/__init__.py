"""Controllers, registered by name in :data:`CONTROLLERS`."""

from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.controllers.classic import ComputedTorque, PDGravity, SlidingModeBoundaryLayer
from sensorless_ctrl.controllers.do_ctc import DisturbanceObserverCTC
from sensorless_ctrl.controllers.passivity import SlotineLi
from sensorless_ctrl.controllers.super_twisting import SuperTwisting
from sensorless_ctrl.controllers.task_space import OperationalSpace, TaskSpaceController, TaskSpaceSuperTwisting

__all__ = [
    "CONTROLLERS",
    "ComputedTorque",
    "Controller",
    "DisturbanceObserverCTC",
    "OperationalSpace",
    "PDGravity",
    "SlidingModeBoundaryLayer",
    "SlotineLi",
    "SuperTwisting",
    "TaskSpaceController",
    "TaskSpaceSuperTwisting",
]
