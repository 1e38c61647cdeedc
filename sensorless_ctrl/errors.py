"""The package's exceptions.

Every mistake a user can make (an unknown name, a value out of range, a file
that does not parse) raises a subclass of :class:`SensorlessCtrlError` whose
message names the offending value, what is allowed and, where there is one,
the fix.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "Interrupted",
    "InvalidParameterError",
    "InverseKinematicsError",
    "MissingDependencyError",
    "NotCompilableError",
    "OutputExistsError",
    "PluginError",
    "ResultFileError",
    "RobotFileError",
    "RobotLoadError",
    "ScenarioError",
    "SensorlessCtrlError",
    "SimulationDivergedError",
    "UndeclaredReadError",
    "UnknownNameError",
    "WorkspaceError",
]


class SensorlessCtrlError(Exception):
    """Base class of every error raised by sensorless_ctrl."""


class InvalidParameterError(SensorlessCtrlError, ValueError):
    """A parameter has a wrong value, type or shape.

    Attributes:
        name: Name of the parameter (a dotted path where it comes from a file).
        value: The rejected value.
        allowed: Human-readable description of what is allowed.
    """

    def __init__(self, name: str, value: Any, allowed: str, hint: str = "") -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        self.hint = hint
        message = f"{name} = {value!r} is not allowed: {allowed}"
        if hint:
            message += f" ({hint})"
        super().__init__(message)


class OutputExistsError(InvalidParameterError):
    """An output (file or folder) already exists and would be replaced without ``--force``.

    The message says so in plain words, ``--out 'DIR' already exists (pass --force to replace it)``,
    and, where the existing output is the command's own finished one, says that too.

    Attributes:
        name: The parameter or flag naming the output.
        value: Its path.
        own: Why the existing output is this command's own finished one ("" if it is not known to be).
    """

    def __init__(self, name: str, value: Any, own: str = "", hint: str = "force=True replaces it") -> None:
        self.own = own
        super().__init__(name, value, "a path where nothing exists yet", hint)
        message = f"{name} {str(value)!r} already exists"
        if own:
            message += f": {own}"
        if hint:
            message += f" ({hint})"
        self.args = (message,)

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self) -> tuple[Any, ...]:  # keep the attributes across processes
        return (OutputExistsError, (self.name, self.value, self.own, self.hint))


class UnknownNameError(SensorlessCtrlError, KeyError):
    """A name (robot, path, observer, controller, frame) is not registered.

    Attributes:
        kind: What was looked up ("robot", "controller", ...).
        name: The unknown name.
        known: The names that exist.
    """

    def __init__(self, kind: str, name: str, known: list[str] | tuple[str, ...]) -> None:
        self.kind = kind
        self.name = name
        self.known = tuple(known)
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(sorted(self.known))}")

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class RobotLoadError(SensorlessCtrlError):
    """A robot description could not be loaded or is not a serial arm."""


class RobotFileError(RobotLoadError):
    """A robot's URDF path is missing, a folder, or not a URDF that parses: a bad argument, not a verdict on an arm."""


class PluginError(SensorlessCtrlError):
    """A plugin (a module that registers laws) is missing or fails to import; the message names it."""


class ScenarioError(SensorlessCtrlError, ValueError):
    """A scenario file is malformed: unknown key, wrong type or bad value.

    Attributes:
        key: The key's full path in the file (e.g. ``plant.disturbance.1.joints``), "" if unknown.
        value: The value refused (None if there is none, e.g. for a missing key).
        allowed: What the key allows, in words ("" if not known).
    """

    def __init__(self, message: str, *, key: str = "", value: Any = None, allowed: str = "") -> None:
        super().__init__(message)
        self.key = key
        self.value = value
        self.allowed = allowed

    def __reduce__(self) -> tuple[Any, ...]:  # keep the attributes across processes
        return (_rebuild_scenario_error, (str(self), self.key, self.value, self.allowed))


class InverseKinematicsError(SensorlessCtrlError):
    """The path cannot be followed inside the joint limits.

    Attributes:
        time_s: Time along the reference [s] at which it failed.
        joint: Name of the joint that hit its limit (or "" for a pure reach failure).
        reach: For a point beyond the arm's reach: its distance from the first joint [m], the
            arm's longest reach from there [m], and that joint's name; else None.
        value: The joint value that was needed [rad or m].
        limit: The limit it would cross [rad or m].
        residual_m: Position residual left at that sample [m].
    """

    def __init__(
        self,
        time_s: float,
        joint: str,
        value: float,
        limit: float,
        residual_m: float,
        detail: str = "",
        reach: tuple[float, float, str] | None = None,
    ) -> None:
        self.time_s = time_s
        self.joint = joint
        self.value = value
        self.limit = limit
        self.residual_m = residual_m
        self.reach = reach
        if reach is not None:
            distance, longest, origin = reach
            message = (
                f"the path is out of the arm's reach at t = {time_s:.4f} s: the point is {distance:.3g} m from "
                f"joint {origin!r}, and the arm reaches at most {longest:.3g} m from it "
                "(move the path's center closer or make it smaller)"
            )
        elif joint and detail.startswith("jump"):
            message = (
                f"the IK solution jumps at t = {time_s:.4f} s: joint {joint!r} goes from {limit:.6g} to {value:.6g} "
                f"in one sample{detail[4:]}"
            )
            detail = ""
        elif joint:
            message = (
                f"the path cannot be followed inside the joint limits at t = {time_s:.4f} s: "
                f"joint {joint!r} needs {value:.6g}, beyond its limit {limit:.6g} (with margin); "
                f"position residual {residual_m:.3g} m"
            )
        else:
            message = (
                f"the path leaves the workspace at t = {time_s:.4f} s: "
                f"position residual {residual_m:.3g} m after the iterations"
            )
        if detail:
            message += f"; {detail}"
        super().__init__(message)


class SimulationDivergedError(SensorlessCtrlError):
    """The simulated state became non-finite or left its sane bound.

    Attributes:
        time_s: Time of the first bad sample [s].
        result: The partial :class:`~sensorless_ctrl.simulate.SimulationResult`
            up to the last good sample.
    """

    def __init__(self, time_s: float, reason: str, result: Any) -> None:
        self.time_s = time_s
        self.result = result
        super().__init__(f"the simulation diverged at t = {time_s:.6g} s: {reason}")


class ResultFileError(SensorlessCtrlError, ValueError):
    """A result file is unreadable (missing, truncated, not a result) or does not fit the robot."""


class MissingDependencyError(SensorlessCtrlError, ImportError):
    """An optional dependency or tool is not installed; the message names the fix."""


class UndeclaredReadError(SensorlessCtrlError, AttributeError):
    """An observer read a part of the measurement it does not declare in its ``reads``.

    Attributes:
        part: What was read ("velocity_sensor" or "truth").
        reads: What the observer declares.
    """

    def __init__(self, part: str, reads: frozenset[str]) -> None:
        self.part = part
        self.reads = frozenset(reads)
        what = "the velocity sensor" if part == "velocity_sensor" else "the plant's true state"
        super().__init__(
            f"the observer read {what}, but its reads = {sorted(self.reads)} does not declare {part!r}; "
            f"add {part!r} to the class's reads (an observer that reads 'truth' is an oracle)"
        )


class NotCompilableError(SensorlessCtrlError):
    """A law cannot be traced by the CasADi backend, so the compiled engine cannot run it.

    Attributes:
        part: The observer, controller or plant that failed.
        reason: Why.
    """

    def __init__(self, part: Any, reason: str) -> None:
        self.part = part
        self.reason = reason
        name = type(part).__name__
        super().__init__(
            f"{name} cannot be compiled: {reason}. Write its arithmetic with the backend passed as `ops` "
            "(ops.sqrt, ops.where, ops.rnea, ops.difference, ...) instead of numpy or Pinocchio calls; "
            "the Python engine runs it as it is"
        )


class WorkspaceError(SensorlessCtrlError):
    """No default path fits a robot's workspace (the message says what was tried)."""


class Interrupted(KeyboardInterrupt):
    """A long command was stopped by a signal (Ctrl-C or SIGTERM) after keeping its finished work.

    A subclass of :class:`KeyboardInterrupt`, so code that already handles Ctrl-C handles it.

    Attributes:
        signum: The signal (``signal.SIGINT`` or ``signal.SIGTERM``).
        kept: What was kept and how to resume, e.g. "kept 3 of 4 finished runs in X; ...".
    """

    def __init__(self, signum: int, kept: str = "") -> None:
        self.signum = int(signum)
        self.kept = kept
        super().__init__(kept or f"interrupted by signal {self.signum}")


def _rebuild_scenario_error(message: str, key: str, value: Any, allowed: str) -> ScenarioError:
    return ScenarioError(message, key=key, value=value, allowed=allowed)
