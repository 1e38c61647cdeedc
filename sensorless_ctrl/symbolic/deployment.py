"""Moved to :mod:`sensorless_ctrl.deploy`; this name is kept for one release."""

from __future__ import annotations

import warnings

from sensorless_ctrl.deploy import *  # noqa: F403 - deprecated re-export: the one import up the layers

warnings.warn(
    "sensorless_ctrl.symbolic.deployment moved to sensorless_ctrl.deploy; the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
