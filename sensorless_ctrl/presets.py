"""Presets per robot model, found by the model's content rather than its name.

A preset is a table that applies to one physical arm: the paper's gains (Tables 2 and 3, the
DO-CTC's Kp and Kv), its paths, a rest posture, acceleration limits. Each module registers its
own tables with :func:`register_preset` under a model key (``"catalyst5"``), and each model key
is registered with :func:`register_model` and a loader of its reference description.

:func:`model_key` finds a robot's key from a hash of what defines its dynamics (joint types,
the kinematic tree, joint placements, inertias, limits, and the tool frame's placement), never
from names: a copy of the Catalyst's URDF under another robot or joint names gets its presets,
a Catalyst with one mass changed does not.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np


class Arm(Protocol):
    """What presets read of a robot (a :class:`~sensorless_ctrl.robot.Robot`; no import, no cycle)."""

    @property
    def model(self) -> Any: ...

    @property
    def tool_frame_id(self) -> int: ...

    @property
    def content_hash(self) -> str: ...


__all__ = ["model_hash", "model_key", "preset", "register_model", "register_preset"]

#: Decimal places kept of every number hashed (a URDF gives them to far fewer).
DECIMALS = 9

_MODELS: dict[str, Callable[[], Arm]] = {}
_HASHES: dict[str, str] = {}
_PRESETS: dict[tuple[str, str], Any] = {}


def _numbers(x: Any) -> list[float]:
    a = np.asarray(x, dtype=float).ravel()
    a = np.where(np.isfinite(a) & (np.abs(a) < 1e10), a, np.inf)  # "no limit" in any of its spellings
    return [float(v) for v in np.round(a, DECIMALS)]


def model_hash(robot: Arm) -> str:
    """SHA-256 of the robot's kinematics, inertias, limits and tool frame placement (no names)."""
    model = robot.model
    joints = range(1, model.njoints)
    frame = model.frames[robot.tool_frame_id]
    content = {
        "types": [model.joints[j].shortname() for j in joints],
        "parents": [int(model.parents[j]) for j in joints],
        "placements": [_numbers(model.jointPlacements[j].homogeneous) for j in joints],
        "inertias": [_numbers(model.inertias[j].toDynamicParameters()) for j in joints],
        "limits": [
            _numbers(getattr(model, name))
            for name in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit")
        ],
        "tool": [int(frame.parentJoint), _numbers(frame.placement.homogeneous)],
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def register_model(key: str, load: Callable[[], Arm]) -> None:
    """Register a model key with a loader of its reference description (called once, when first needed)."""
    _MODELS[key] = load
    _HASHES.pop(key, None)


def register_preset(key: str, kind: str, value: Any) -> None:
    """Register the table ``kind`` (e.g. ``"do_ctc"``) of the model ``key``."""
    _PRESETS[(key, kind)] = value


def model_key(robot: Arm) -> str | None:
    """The registered model this robot is (same content), or None."""
    h = robot.content_hash
    for key, load in _MODELS.items():
        if key not in _HASHES:
            _HASHES[key] = load().content_hash
        if _HASHES[key] == h:
            return key
    return None


def preset(robot: Arm, kind: str, default: Any = None) -> Any:
    """The table ``kind`` registered for this robot's model, or ``default``."""
    key = model_key(robot)
    return default if key is None else _PRESETS.get((key, kind), default)
