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
from typing import Any, Literal, get_args

from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError, NotCompilableError
from sensorless_ctrl.simulate import SimulationResult, simulate

__all__ = ["ENGINES", "EngineFallbackWarning", "run_on_engine"]

#: The engines a run may ask for.
#: The engines a run can use: the Python loop, the compiled one, or compiled when every part compiles.
EngineName = Literal["python", "compiled", "auto"]
ENGINES: tuple[str, ...] = get_args(EngineName)


class EngineFallbackWarning(UserWarning):
    """``engine = "auto"`` ran on the Python engine; the message says why."""


def run_on_engine(engine: str, *args: Any, **kwargs: Any) -> SimulationResult:
    """:func:`~sensorless_ctrl.simulate.simulate` on ``engine`` (arguments as for ``simulate``).

    Raises:
        InvalidParameterError: An unknown engine.
        NotCompilableError: ``engine = "compiled"`` and a part does not compile.
    """
    if engine not in ENGINES:
        raise InvalidParameterError("engine", engine, " or ".join(repr(e) for e in ENGINES))
    if engine == "python":
        return simulate(*args, **kwargs)
    from sensorless_ctrl.engine.compiled import simulate_compiled

    if engine == "compiled":
        return simulate_compiled(*args, **kwargs)
    try:
        return simulate_compiled(*args, **kwargs)
    except (NotCompilableError, MissingDependencyError) as exc:
        note = f"ran on the Python engine: {exc}"
        warnings.warn(note, EngineFallbackWarning, stacklevel=2)
        return simulate(*args, **kwargs).with_meta(engine_note=note)
