"""Which engine runs a simulation: ``"python"``, ``"compiled"``, or ``"auto"``.

``"auto"`` runs on the compiled engine when every part of the loop compiles (its code is
written on the backend, see :mod:`sensorless_ctrl.backend`) and a C compiler exists, and on the
Python engine otherwise; the result's ``meta["engine_note"]`` then says why, and a
:class:`EngineFallbackWarning` is issued. ``"compiled"`` never falls back: it raises
:class:`~sensorless_ctrl.errors.NotCompilableError` (or
:class:`~sensorless_ctrl.errors.MissingDependencyError` without a compiler).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, Literal, get_args

from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError, NotCompilableError
from sensorless_ctrl.result import SimulationResult
from sensorless_ctrl.run import Run
from sensorless_ctrl.simulate import run_python

__all__ = ["ENGINES", "RUNNERS", "EngineFallbackWarning", "run_on_engine"]

#: The engines a run can use: the Python loop, the compiled one, or compiled when every part compiles.
EngineName = Literal["python", "compiled", "auto"]
ENGINES: tuple[str, ...] = get_args(EngineName)


def _run_compiled(run: Run, **options: Any) -> SimulationResult:
    from sensorless_ctrl.engine.compiled import run_compiled  # CasADi: only when it runs

    return run_compiled(run, **options)


#: The engines by name: each runs a :class:`~sensorless_ctrl.run.Run` with the options
#: ``velocity_bound`` and ``progress`` (and its own: the Python engine's ``plant_step``, the
#: compiled engine's ``chunk``).
RUNNERS: dict[str, Callable[..., SimulationResult]] = {"python": run_python, "compiled": _run_compiled}


class EngineFallbackWarning(UserWarning):
    """``engine = "auto"`` ran on the Python engine; the message says why."""


def run_on_engine(engine: str, run: Any, *args: Any, **options: Any) -> SimulationResult:
    """Run ``run`` (a :class:`~sensorless_ctrl.run.Run`) on ``engine``, with the engine's ``options``.

    For older code, ``run`` may also be a plant followed by the rest of
    :func:`~sensorless_ctrl.simulate.simulate`'s arguments; they make the :class:`Run`.

    Raises:
        InvalidParameterError: An unknown engine.
        NotCompilableError: ``engine = "compiled"`` and a part does not compile.
    """
    if engine not in ENGINES:
        raise InvalidParameterError("engine", engine, " or ".join(repr(e) for e in ENGINES))
    if not isinstance(run, Run):
        run, options = _legacy_run(run, args, options)
    elif args:
        raise TypeError("run_on_engine(engine, run, **options): a Run takes no more positional arguments")
    if engine != "auto":
        return RUNNERS[engine](run, **options)
    compiled = {k: v for k, v in options.items() if k != "plant_step"}
    try:
        return RUNNERS["compiled"](run, **compiled)
    except (NotCompilableError, MissingDependencyError) as exc:
        note = f"ran on the Python engine: {exc}"
        warnings.warn(note, EngineFallbackWarning, stacklevel=2)
        python = {k: v for k, v in options.items() if k != "chunk"}
        return RUNNERS["python"](run, **python).with_meta(engine_note=note)


_RUN_FIELDS = ("plant", "observer", "controller", "reference", "duration_s")
_RUN_OPTIONS = ("q0", "v0", "seed", "h_s", "Ts_s")


def _legacy_run(plant: Any, args: tuple[Any, ...], options: dict[str, Any]) -> tuple[Run, dict[str, Any]]:
    """The :class:`Run` of ``simulate``'s arguments (plant, observer, controller, reference, duration_s, **kw)."""
    rest = dict(options)
    given = dict(zip(_RUN_FIELDS, (plant, *args)))
    given.update({k: rest.pop(k) for k in _RUN_FIELDS if k not in given and k in rest})
    if len(args) >= len(_RUN_FIELDS) or set(given) != set(_RUN_FIELDS):
        raise TypeError("run_on_engine(engine, plant, observer, controller, reference, duration_s, **options)")
    fields = {k: rest.pop(k) for k in _RUN_OPTIONS if k in rest}
    return Run(**given, **fields), rest
