"""Simulation engines: the Python loop (:func:`sensorless_ctrl.simulate.simulate`) and a compiled one.

The compiled engine (and so CasADi) is imported when one of its names is first used.
"""

from __future__ import annotations

from typing import Any

from sensorless_ctrl.engine.select import ENGINES, run_on_engine

__all__ = [
    "ENGINES",
    "CompiledEngine",
    "build_sample_function",
    "cache_dir",
    "law_signature",
    "run_on_engine",
    "simulate_compiled",
]

_COMPILED = ("CompiledEngine", "build_sample_function", "cache_dir", "law_signature", "simulate_compiled")


def __getattr__(name: str) -> Any:
    if name in _COMPILED:
        from sensorless_ctrl.engine import compiled

        return getattr(compiled, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
