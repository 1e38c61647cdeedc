"""Task-space paths, time laws, inverse kinematics and the joint references built from them."""

from sensorless_ctrl.references.base import JointReference, JointSamples
from sensorless_ctrl.references.defaults import PAPER_PATHS, default_path, make_reference
from sensorless_ctrl.references.ik import IKOptions, IKSolution, solve_path_ik
from sensorless_ctrl.references.joint import FunctionReference, SinusoidalJointReference
from sensorless_ctrl.references.paths import PATHS, Circle, CustomPath, Path, Rose, Segment, TimeLaw, timed
from sensorless_ctrl.references.task import Feasibility, TaskSpaceReference

__all__ = [
    "PAPER_PATHS",
    "PATHS",
    "Circle",
    "CustomPath",
    "Feasibility",
    "FunctionReference",
    "IKOptions",
    "IKSolution",
    "JointReference",
    "JointSamples",
    "Path",
    "Rose",
    "Segment",
    "SinusoidalJointReference",
    "TaskSpaceReference",
    "TimeLaw",
    "default_path",
    "make_reference",
    "solve_path_ik",
    "timed",
]
