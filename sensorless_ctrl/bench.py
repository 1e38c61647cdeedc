"""Moved to :mod:`sensorless_ctrl.study.bench` (the paper's application lives in one package); kept for one release."""

from __future__ import annotations

import warnings

from sensorless_ctrl.study.bench import *  # noqa: F403 - the moved module's public names
from sensorless_ctrl.study.bench import run_bench as run_bench

warnings.warn(
    "sensorless_ctrl.bench moved to sensorless_ctrl.study.bench; the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
