"""Moved to :mod:`sensorless_ctrl.native.batched_c`; this name is kept for one release."""

from __future__ import annotations

import warnings

from sensorless_ctrl.native.batched_c import *  # noqa: F403 - the moved module's public names

warnings.warn(
    "sensorless_ctrl.engine.batched_c moved to sensorless_ctrl.native.batched_c; the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
