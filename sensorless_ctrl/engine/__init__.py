"""Simulation engines: the Python loop (:func:`sensorless_ctrl.simulate.simulate`) and a compiled one."""

from sensorless_ctrl.engine.compiled import (
    COMPILED_CONTROLLERS,
    COMPILED_OBSERVERS,
    CompiledEngine,
    cache_dir,
    simulate_compiled,
)

__all__ = ["COMPILED_CONTROLLERS", "COMPILED_OBSERVERS", "CompiledEngine", "cache_dir", "simulate_compiled"]
