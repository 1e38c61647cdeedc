"""CasADi symbolic primitives: the backend, tracing of the laws, the dynamics, and their export with C code.

CasADi is imported only when this package is. The deployed C controller, an application that
loads a scenario, runs it and builds a package, is :mod:`sensorless_ctrl.deploy` (its names are
still reachable here for one release, with a deprecation warning).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.symbolic.dynamics import (
    DYNAMICS_FUNCTIONS,
    SymbolicModel,
    build_dynamics,
    pinocchio_casadi_available,
)
from sensorless_ctrl.symbolic.export import (
    ExportedFunction,
    c_compiler,
    compile_c,
    describe,
    export_function,
    load_compiled,
)
from sensorless_ctrl.symbolic.trace import TracedLaw, law_name, trace, trace_controller, trace_observer

if TYPE_CHECKING:
    import casadi as ca


__all__ = [
    "DYNAMICS_FUNCTIONS",
    "ExportedFunction",
    "SymbolicModel",
    "TracedLaw",
    "build_dynamics",
    "c_compiler",
    "compile_c",
    "export_law",
    "export_robot",
    "export_scenario",
    "law_name",
    "load_compiled",
    "pinocchio_casadi_available",
    "trace",
    "trace_controller",
    "trace_observer",
]


#: Names that moved to :mod:`sensorless_ctrl.deploy`, kept here for one release.
_MOVED = ("DeployedController", "deploy", "deploy_parts")


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        import warnings

        warnings.warn(
            f"sensorless_ctrl.symbolic.{name} moved to sensorless_ctrl.deploy.{name}; the old name goes in the "
            "next release",
            DeprecationWarning,
            stacklevel=2,
        )
        from sensorless_ctrl import deploy  # deprecated re-export: the one import up the layers

        return getattr(deploy, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def export_robot(
    robot: Robot,
    out_dir: Path,
    what: Sequence[str] = ("dynamics", "controllers"),
    formats: Sequence[str] = ("casadi", "c"),
    dt_s: float = 1e-4,
) -> list[ExportedFunction]:
    """Export a robot's dynamics and/or the control-law steps into ``out_dir`` (which must exist).

    The control laws use their default parameters (the paper's on the Catalyst) at the sample
    time ``dt_s``. A ``README.md`` listing every function's inputs and outputs is written too.
    """
    from sensorless_ctrl.controllers import DisturbanceObserverCTC, SuperTwisting
    from sensorless_ctrl.observers import LevantDifferentiator

    what, formats = _what(what), _formats(formats)
    if isinstance(dt_s, bool) or not (isinstance(dt_s, int | float) and 1e-6 <= dt_s <= 0.1):
        raise InvalidParameterError("dt", dt_s, "a sample time in [1e-6, 0.1] s")
    out_dir = _folder(out_dir)
    functions = []
    if "dynamics" in what:
        dyn = build_dynamics(robot)
        functions += [dyn[name] for name in DYNAMICS_FUNCTIONS]
    if "controllers" in what:
        for law in (LevantDifferentiator(robot, dt_s), SuperTwisting(robot, dt_s), DisturbanceObserverCTC(robot, dt_s)):
            traced = trace(law)
            functions += [traced.start, traced.step]
    title = f"# Exported functions of {robot.name}"
    about = f"Payload at the tool: {robot.payload_kg:g} kg. Control laws sampled at Ts = {dt_s:g} s."
    return _write(functions, out_dir, formats, title, about)


class Buildable(Protocol):
    """What :func:`export_scenario` reads of a scenario (a :class:`~sensorless_ctrl.scenario.Scenario`).

    Its ``build()`` gives the robot, observer and controller, its ``spec`` the names and sample
    time; a protocol, so that these primitives never import the scenario layer above them.
    """

    @property
    def spec(self) -> Any: ...

    def build(self) -> Any: ...


def export_scenario(
    scenario: Buildable,
    out_dir: Path,
    what: Sequence[str] = ("dynamics", "controllers"),
    formats: Sequence[str] = ("casadi", "c"),
) -> list[ExportedFunction]:
    """Export a scenario's own laws (its observer and controller, as it builds them) and/or its robot's dynamics.

    The laws are the scenario's, whatever they are (a plugin's included), with its gains and
    sample time; the dynamics are those of its (nominal) robot. A ``README.md`` lists every
    function's inputs and outputs.

    Raises:
        NotCompilableError: A law calls numpy or Pinocchio directly.
        InvalidParameterError: ``what`` or a format is unknown.
    """
    what, formats = _what(what), _formats(formats)
    built = scenario.build()
    out_dir = _folder(out_dir)
    functions = []
    if "dynamics" in what:
        dyn = build_dynamics(built.robot)
        functions += [dyn[name] for name in DYNAMICS_FUNCTIONS]
    if "controllers" in what:
        for law in (built.observer, built.controller):
            traced = trace(law)
            functions += [traced.start, traced.step]
    spec = scenario.spec
    title = f"# Exported functions of scenario {spec.name!r} ({built.robot.name})"
    about = f"Observer {spec.observer.name!r}, controller {spec.controller.name!r}, sampled at Ts = {spec.Ts_s:g} s."
    return _write(functions, out_dir, formats, title, about)


def export_law(
    part: Observer | Controller, out_dir: Path, formats: Sequence[str] = ("casadi", "c")
) -> list[ExportedFunction]:
    """Export an observer's or a controller's law (any, a user's included) into ``out_dir`` (created if missing).

    The law is traced from its own code (:func:`trace`) into ``NAME_start`` and ``NAME_step``;
    each is written as ``NAME.casadi`` and/or C with its compiled library, checked against the
    CasADi function.

    Raises:
        NotCompilableError: The law's code calls numpy or Pinocchio directly.
        InvalidParameterError: An unknown format, or ``out_dir`` is a file.
    """
    formats = _formats(formats)
    folder = _folder(out_dir)
    traced = trace(part)
    return [export_function(f, folder, formats) for f in (traced.start, traced.step)]


def _what(what: Sequence[str]) -> tuple[str, ...]:
    out = tuple(what)
    if not out or any(w not in ("dynamics", "controllers") for w in out):
        raise InvalidParameterError("what", ",".join(out), "a comma-separated subset of dynamics,controllers")
    return out


def _write(
    functions: Sequence[ca.Function], out_dir: Path, formats: tuple[str, ...], title: str, about: str
) -> list[ExportedFunction]:
    """Export ``functions`` into ``out_dir`` with a ``README.md`` listing each one's inputs and outputs."""
    out = [export_function(f, out_dir, formats) for f in functions]
    lines = [
        title,
        "",
        about,
        "Load a `.casadi` file with `casadi.Function.load(path)`; a `libNAME.so` with `casadi.external(NAME, path)`.",
        "",
    ]
    lines += [describe(f) + "\n" for f in functions]
    (out_dir / "README.md").write_text("\n".join(lines), encoding="utf-8")
    return out


def _formats(formats: Sequence[str]) -> tuple[str, ...]:
    out = (formats,) if isinstance(formats, str) else tuple(formats)
    if not out or any(f not in ("casadi", "c") for f in out):
        raise InvalidParameterError("format", ",".join(map(str, out)), "casadi, c or both")
    return out


def _folder(out_dir: str | Path) -> Path:
    """An existing folder to export into (created if missing); a file there is refused."""
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise InvalidParameterError("out_dir", str(folder), "a folder; this is a file")
    folder.mkdir(parents=True, exist_ok=True)
    return folder
