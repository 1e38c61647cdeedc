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

from collections.abc import Callable
from typing import Any, Protocol


class Arm(Protocol):
    """What presets read of a robot (a :class:`~sensorless_ctrl.robot.Robot`; no import, no cycle)."""

    @property
    def model(self) -> Any: ...

    @property
    def tool_frame_id(self) -> int: ...

    @property
    def content_hash(self) -> str: ...


__all__ = ["model_hash", "model_key", "preset", "register_model", "register_preset"]

_MODELS: dict[str, Callable[[], Arm]] = {}
_HASHES: dict[str, str] = {}
_PRESETS: dict[tuple[str, str], Any] = {}


def model_hash(robot: Arm) -> str:
    """The robot's :attr:`~sensorless_ctrl.robot.Robot.content_hash` (the fingerprint is in robot.py)."""
    return robot.content_hash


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
