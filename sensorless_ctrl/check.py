"""Can the toolkit serve this arm with its defaults? The ``sensorless-ctrl check`` report.

For a robot (a name or a URDF): the chosen tool frame and the locked joints; the default circle
found by the workspace search, with its limit margin and its peak joint speeds and accelerations
against the model's limits; the default gains scaled from the model; and a short closed-loop run
per controller (a 0.5 kg payload step at mid-run, position noise 1e-4 rad) with its error after
three quarters of the run. The arm is served when the default sensorless loop (super-twisting
with the Levant differentiator) holds max |e| below :data:`SERVED_RAD` there.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError, RobotFileError, SensorlessCtrlError, UnknownNameError

__all__ = ["LOOPS", "SERVED_RAD", "CheckReport", "check_robot"]

#: The largest error the default sensorless loop may keep at the end of the check's run [rad].
SERVED_RAD = 5e-3

#: The closed loops the check runs: (label, observer, controller); the first decides.
LOOPS = (
    ("super_twisting+levant", "levant", "super_twisting"),
    ("do_ctc+velocity_sensor", "velocity_sensor", "do_ctc"),
    ("computed_torque+velocity_sensor", "velocity_sensor", "computed_torque"),
)


@dataclass
class CheckReport:
    """What ``check`` found for one arm.

    Attributes:
        robot: The name or path given.
        served: True when the default sensorless loop holds its error below :data:`SERVED_RAD`.
        reason: Why it is not served ("" when it is).
        rows: (item, value) lines of the report.
        errors_rad: Per loop label, max |e| per joint over the last quarter of the run [rad].
    """

    robot: str
    served: bool = False
    reason: str = ""
    rows: list[tuple[str, str]] = field(default_factory=list)
    errors_rad: dict[str, list[float]] = field(default_factory=dict)

    def table(self) -> str:
        """The report as aligned text."""
        width = max((len(k) for k, _ in self.rows), default=10)
        lines = [f"{k:<{width}}  {v}" for k, v in self.rows]
        lines.append(f"{'verdict':<{width}}  " + ("served" if self.served else f"not served: {self.reason}"))
        return "\n".join(lines)


def _scenario(
    robot: str, tool: str | None, observer: str, controller: str, duration_s: float, engine: str
) -> dict[str, Any]:
    return {
        "duration_s": duration_s,
        "robot": {"name": robot, "tool_frame": tool or ""},
        "engine": engine,
        "plant": {
            "payload": {"times_s": [0.0, duration_s / 2], "masses_kg": [0.0, 0.5]},
            "noise": {"amplitude": 1e-4},
            "velocity_sensor": {"amplitude": 1e-3},
        },
        "reference": {"path": "circle"},
        "observer": {"name": observer},
        "controller": {"name": controller},
    }


#: The shortest check run [s]: the loop needs time to converge before the last quarter is judged.
MIN_DURATION_S = 0.2


def check_robot(
    robot: str,
    tool: str | None = None,
    duration_s: float = 2.0,
    loops: tuple[tuple[str, str, str], ...] = LOOPS,
    engine: str = "python",
) -> CheckReport:
    """Check that an arm is served by the defaults (see the module); never raises for the arm's sake.

    Args:
        robot: A robot name or a URDF path.
        tool: The tool frame (default: the loader's choice).
        duration_s: Length of each run [s].
        loops: (label, observer, controller) of the runs; the first one decides.
        engine: The engine of the runs. The Python engine by default: each loop on an arm not seen
            before would compile a library of its own (several seconds for a 7-joint arm), against
            under 2 s for a 2 s run in Python, and the verdict does not depend on the engine.

    Raises:
        UnknownNameError: ``robot`` is no known robot name (nor a file), or ``tool`` no frame of it.
    """
    from sensorless_ctrl.references.defaults import choose_workspace
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.scenario import Scenario

    if isinstance(duration_s, bool) or not (isinstance(duration_s, int | float) and MIN_DURATION_S <= duration_s):
        raise InvalidParameterError(
            "duration_s", duration_s, f"a run of at least {MIN_DURATION_S:g} s (the payload steps at half of it)"
        )
    report = CheckReport(robot)
    try:
        model = load_robot(robot, tool or None)
    except (UnknownNameError, RobotFileError):  # a typo or a bad path is a mistake, not a verdict on an arm
        raise
    except SensorlessCtrlError as exc:
        report.reason = str(exc)
        return report
    report.rows += [
        ("joints", f"{model.nv} ({', '.join(model.joint_names)})"),
        ("tool frame", model.tool_frame),
        (
            "locked joints",
            f"{len(model.locked_joints)}"
            + (
                f" ({', '.join(model.locked_joints[:6])}" + (", ..." if len(model.locked_joints) > 6 else "") + ")"
                if model.locked_joints
                else ""
            ),
        ),
    ]
    if model.name != "catalyst5":
        try:
            report.rows.append(("default circle", choose_workspace(model, "circle").note))
        except SensorlessCtrlError as exc:
            report.reason = str(exc)
            return report
    from sensorless_ctrl._resources import check_memory
    from sensorless_ctrl.simulate import run_bytes

    samples = round(duration_s / 1e-4)  # the check's loops run at Ts = h = 0.1 ms
    check_memory("duration_s", duration_s, run_bytes(samples, 1, model.nq, model.nv), "a run", "shorten it")
    late_from = 0.75 * duration_s
    cache: dict[str, Any] = {}  # the loops share the robot and the reference (its IK is solved once)
    for label, observer, controller in loops:
        scenario = Scenario.from_dict(_scenario(robot, tool, observer, controller, duration_s, engine))
        try:
            built = scenario.build(cache)
            if label == loops[0][0]:
                _describe_reference(report, built, duration_s)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = scenario.run_built(built)
        except SensorlessCtrlError as exc:
            report.rows.append((label, f"failed: {exc}"))
            if label == loops[0][0]:
                report.reason = f"the default sensorless loop failed: {exc}"
                return report
            continue
        err = np.abs(result.e[result.t_s >= late_from]).max(axis=0)
        report.errors_rad[label] = err.tolist()
        report.rows.append(
            (
                label,
                f"max |e| after {late_from:g} s: {1e3 * err.max():.3g} mrad (joint {int(err.argmax()) + 1}), "
                f"{result.meta['engine']} engine",
            )
        )
    worst = max(report.errors_rad.get(loops[0][0], [np.inf]))
    report.served = worst < SERVED_RAD
    if not report.served:
        report.reason = (
            f"the default sensorless loop keeps {1e3 * worst:.3g} mrad after {late_from:g} s "
            f"(at most {1e3 * SERVED_RAD:g} mrad)"
        )
    return report


def _describe_reference(report: CheckReport, built: Any, duration_s: float) -> None:
    robot = built.robot
    t = np.linspace(0.0, duration_s, 401)
    samples = built.reference.sample(t)
    theta = robot.to_coordinates(samples.q)
    bounded = np.isfinite(robot.lower) & np.isfinite(robot.upper)
    room = np.minimum(theta - robot.lower, robot.upper - theta)[:, bounded]
    speed, acc = np.abs(samples.v).max(axis=0), np.abs(samples.a).max(axis=0)
    vlim, alim = robot.velocity_limit, robot.acceleration_limit
    report.rows += [
        ("limit margin", f"{room.min():.3f} rad" if room.size else "no bounded joint"),
        (
            "peak joint speed",
            f"{speed.max():.3g} rad/s (joint {int(speed.argmax()) + 1}; "
            f"largest share of its limit {np.max(speed / vlim):.0%})",
        ),
        (
            "peak joint acceleration",
            f"{acc.max():.3g} rad/s² (joint {int(acc.argmax()) + 1}"
            + (f"; largest share of its limit {np.max(acc / alim):.0%})" if np.isfinite(alim).any() else ")"),
        ),
    ]
    for part in (built.controller, built.observer):
        for key, value in part.describe().items():
            if key != "name" and isinstance(value, list):
                report.rows.append((f"{part.registered_name} {key}", " ".join(f"{x:.4g}" for x in value)))
