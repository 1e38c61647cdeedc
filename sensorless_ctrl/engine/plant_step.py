"""Moved to :mod:`sensorless_ctrl.native.plant_step`; this name is kept for one release."""

from __future__ import annotations

import warnings

from sensorless_ctrl.native.plant_step import *  # noqa: F403 - the moved module's public names

warnings.warn(
    "sensorless_ctrl.engine.plant_step moved to sensorless_ctrl.native.plant_step; the old name goes in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)
