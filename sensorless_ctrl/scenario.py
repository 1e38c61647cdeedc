"""Scenario files (TOML) → typed, validated objects, and the run they describe.

A scenario describes one run completely. Every key is checked: an unknown
key, a wrong type or an out-of-range value raises
:class:`~sensorless_ctrl.errors.ScenarioError` naming the key's full path, the
value and what is allowed. See ``benchmarks/scenarios/`` for complete files.
"""

from __future__ import annotations

import copy
import inspect
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._resources import check_memory
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.engine.select import ENGINES, run_on_engine
from sensorless_ctrl.errors import InvalidParameterError, ScenarioError, SensorlessCtrlError, UnknownNameError
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.plant import (
    Disturbance,
    DisturbanceTerm,
    Friction,
    MeasurementNoise,
    PayloadProfile,
    Plant,
    Pulse,
    Sinusoid,
    Step,
)
from sensorless_ctrl.presets import model_key
from sensorless_ctrl.references.defaults import default_path
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.references.paths import Circle, Rose, Segment, TimeLaw
from sensorless_ctrl.references.paths import Path as TaskPath
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.references.unwind import Unwinding
from sensorless_ctrl.robot import Robot, load_robot
from sensorless_ctrl.simulate import SimulationResult, run_bytes, steps_per_sample

__all__ = ["PAPER_SCENARIO_DIR", "BuiltScenario", "Scenario", "load_scenario", "paper_scenarios"]

#: Folder of the paper's scenario files, shipped with the package.
PAPER_SCENARIO_DIR = Path(__file__).resolve().parent / "data" / "scenarios"

#: The tables a scenario file must state, each with its ``name``.
EXPLICIT_SECTIONS = ("robot", "observer", "controller")


# ------------------------------------------------------------------ schema
@dataclass(frozen=True)
class _Field:
    kind: str  # "float", "int", "str", "bool", "floats", "float_or_floats", "ints", "table", "tables"
    default: Any = None
    required: bool = False
    check: Callable[[Any], bool] | None = None
    allowed: str = ""
    schema: Mapping[str, Any] | None = None  # for tables


def _pos(x: Any) -> bool:
    return np.all(np.asarray(x) > 0)


def _nonneg(x: Any) -> bool:
    return np.all(np.asarray(x) >= 0)


_NOISE = {
    "kind": _Field("str", "uniform", check=lambda x: x in ("uniform", "gaussian"), allowed='"uniform" or "gaussian"'),
    "amplitude": _Field("float", 0.0, check=_nonneg, allowed="a number >= 0"),
    "quantization": _Field("float", 0.0, check=_nonneg, allowed="a number >= 0"),
}

_DISTURBANCE = {
    "kind": _Field(
        "str",
        required=True,
        check=lambda x: x in ("sinusoid", "pulse", "step"),
        allowed='"sinusoid", "pulse" or "step"',
    ),
    "joints": _Field("ints", required=True, check=lambda x: len(x) > 0 and min(x) >= 1, allowed="joint numbers >= 1"),
    "amplitude_nm": _Field("float_or_floats", required=True),
    "frequency_hz": _Field("float", 1.0, check=_pos, allowed="a number > 0"),
    "phase_rad": _Field("float", 0.0),
    "start_s": _Field("float", 0.0, check=_nonneg, allowed="a time >= 0"),
    "width_s": _Field("float", 0.1, check=_pos, allowed="a duration > 0"),
}

_SCHEMA: dict[str, _Field] = {
    "name": _Field("str", "scenario"),
    "description": _Field("str", ""),
    "duration_s": _Field("float", 10.0, check=_pos, allowed="a duration > 0 [s]"),
    "h_s": _Field("float", 1e-4, check=_pos, allowed="a step > 0 [s]"),
    "Ts_s": _Field("float", 1e-4, check=_pos, allowed="a sample time > 0 [s], a multiple of h_s"),
    "seed": _Field("int", 0, check=lambda x: x >= 0, allowed="an integer >= 0"),
    "engine": _Field(
        "str",
        "python",
        check=lambda x: x in ENGINES,
        allowed='"python", "compiled" or "auto" (compiled when every part compiles, else Python, saying why)',
    ),
    "robot": _Field(
        "table",
        schema={"name": _Field("str", "catalyst5"), "tool_frame": _Field("str", "")},
    ),
    "plant": _Field(
        "table",
        schema={
            "mass_factors": _Field("float_or_floats", 1.0, check=_pos, allowed="factors > 0"),
            "saturate": _Field("bool", False),
            "payload": _Field(
                "table",
                schema={
                    "times_s": _Field("floats", [0.0]),
                    "masses_kg": _Field("floats", [0.0], check=_nonneg, allowed="masses >= 0 [kg]"),
                },
            ),
            "friction": _Field(
                "table",
                schema={
                    "enabled": _Field("bool", False),
                    "viscous": _Field("float_or_floats", 0.0, check=_nonneg, allowed="values >= 0"),
                    "coulomb_nm": _Field("float_or_floats", 0.0, check=_nonneg, allowed="values >= 0"),
                    "smoothing_rad_s": _Field("float", 1e-3, check=_pos, allowed="a number > 0"),
                },
            ),
            "noise": _Field("table", schema=_NOISE),
            "velocity_sensor": _Field("table", schema=_NOISE),
            "disturbance": _Field("tables", schema=_DISTURBANCE),
        },
    ),
    "initial": _Field(
        "table",
        schema={"offset_rad": _Field("float_or_floats", 0.1)},
    ),
    "reference": _Field(
        "table",
        schema={
            "path": _Field(
                "str",
                "circle",
                check=lambda x: x in ("circle", "rose", "segment"),
                allowed='"circle", "rose" or "segment"',
            ),
            "center": _Field("floats", None, check=lambda x: len(x) == 3, allowed="three coordinates [m]"),
            "radius": _Field("float", None, check=_pos, allowed="a radius > 0 [m]"),
            "amplitude": _Field("float", None, check=_pos, allowed="a petal length > 0 [m]"),
            "plane_normal": _Field("floats", None, check=lambda x: len(x) == 3, allowed="a 3-vector"),
            "plane_x": _Field("floats", None, check=lambda x: len(x) == 3, allowed="a 3-vector"),
            "start": _Field("floats", None, check=lambda x: len(x) == 3, allowed="three coordinates [m]"),
            "end": _Field("floats", None, check=lambda x: len(x) == 3, allowed="three coordinates [m]"),
            "period_s": _Field("float", None, check=_pos, allowed="a period > 0 [s]"),
            "ramp_s": _Field("float", None, check=_pos, allowed="a ramp time > 0 [s]"),
            "laps": _Field("float", None, check=_pos, allowed="a number of laps > 0"),
            "tool_axis": _Field("floats", None, check=lambda x: len(x) == 3, allowed="a 3-vector"),
            "free_tool_axis": _Field("bool", False),
            "posture": _Field("floats", None),
            "margin_rad": _Field("float", 0.05, check=_nonneg, allowed="a margin >= 0 [rad]"),
            "dt_ik_s": _Field("float", 0.005, check=_pos, allowed="a step > 0 [s]"),
            "unwind_joints": _Field("ints", [], check=lambda x: all(j >= 1 for j in x), allowed="joint numbers >= 1"),
            "unwind_limit_fraction": _Field(
                "float", 0.95, check=lambda x: 0 < x <= 1, allowed="a fraction of the speed limits in (0, 1]"
            ),
            "posture_amplitude": _Field("floats", None),
        },
    ),
    "observer": _Field(
        "table",
        schema={"name": _Field("str", "levant"), "params": _Field("table", schema=None)},
    ),
    "controller": _Field(
        "table",
        schema={"name": _Field("str", "super_twisting"), "params": _Field("table", schema=None)},
    ),
    "metrics": _Field(
        "table",
        schema={
            "band_rad": _Field("float", 5e-3, check=_pos, allowed="a band > 0 [rad]"),
            "t_settle_s": _Field("float", 2.0, check=_nonneg, allowed="a time >= 0 [s]"),
        },
    ),
}


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _coerce(path: str, value: Any, field: _Field) -> Any:
    kind = field.kind
    if kind == "float":
        if not _is_number(value):
            raise ScenarioError(f"{path} = {value!r}: expected a finite number")
        value = float(value)
    elif kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise ScenarioError(f"{path} = {value!r}: expected an integer")
    elif kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{path} = {value!r}: expected a string")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{path} = {value!r}: expected true or false")
    elif kind in ("floats", "ints"):
        want_int = kind == "ints"
        ok = isinstance(value, list) and all(
            (isinstance(v, int) and not isinstance(v, bool)) if want_int else _is_number(v) for v in value
        )
        if not ok:
            raise ScenarioError(f"{path} = {value!r}: expected a list of {'integers' if want_int else 'numbers'}")
        value = [int(v) if want_int else float(v) for v in value]
    elif kind == "float_or_floats":
        if _is_number(value):
            value = float(value)
        elif isinstance(value, list) and value and all(_is_number(v) for v in value):
            value = [float(v) for v in value]
        else:
            raise ScenarioError(f"{path} = {value!r}: expected a number or a non-empty list of numbers")
    if field.check is not None and value is not None and not field.check(value):
        raise ScenarioError(f"{path} = {value!r} is out of range: allowed is {field.allowed}")
    return value


def _validate_table(path: str, raw: Any, schema: Mapping[str, _Field]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path or 'the file'} = {raw!r}: expected a table")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        key = unknown[0]
        where = f"{path}.{key}" if path else key
        raise ScenarioError(
            f"unknown key {where!r}; allowed keys{' in ' + path if path else ''}: {', '.join(sorted(schema))}"
        )
    out: dict[str, Any] = {}
    for key, field in schema.items():
        where = f"{path}.{key}" if path else key
        if key not in raw:
            if field.required:
                raise ScenarioError(f"missing key {where!r}")
            if field.kind == "table":
                out[key] = {} if field.schema is None else _validate_table(where, {}, field.schema)
            elif field.kind == "tables":
                out[key] = []
            else:
                out[key] = copy.deepcopy(field.default)
            continue
        value = raw[key]
        if value is None and field.kind not in ("table", "tables"):  # TOML has no null: only from Python
            out[key] = copy.deepcopy(field.default)
            continue
        if field.kind == "table":
            if field.schema is None:
                if not isinstance(value, dict):
                    raise ScenarioError(f"{where} = {value!r}: expected a table")
                out[key] = dict(value)
            else:
                out[key] = _validate_table(where, value, field.schema)
        elif field.kind == "tables":
            if not isinstance(value, list):
                raise ScenarioError(f"{where} = {value!r}: expected an array of tables ([[{where}]])")
            out[key] = [_validate_table(f"{where}[{i}]", item, field.schema or {}) for i, item in enumerate(value)]
        else:
            out[key] = _coerce(where, value, field)
    return out


# --------------------------------------------------------------- scenario
@dataclass(frozen=True)
class BuiltScenario:
    """The objects a scenario describes, ready to simulate."""

    robot: Robot
    plant: Plant
    reference: TaskSpaceReference
    observer: Observer
    controller: Controller
    q0: np.ndarray


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario.

    Attributes:
        data: The validated content, every default filled in.
        source: The file it came from ("" if built in memory).
    """

    data: dict[str, Any]
    source: str = ""

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "") -> Scenario:
        """Validate a dictionary (as read from TOML)."""
        data = _validate_table("", dict(raw), _SCHEMA)
        scenario = cls(data=data, source=source)
        scenario._check_semantics()
        return scenario

    @property
    def name(self) -> str:
        """The scenario's name."""
        return str(self.data["name"])

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A copy with dotted keys replaced, e.g. ``{"duration_s": 1.0, "plant.payload.masses_kg": [0, 1]}``."""
        raw = copy.deepcopy(self.data)
        for dotted, value in overrides.items():
            node = raw
            parts = dotted.split(".")
            schema: Mapping[str, _Field] | None = _SCHEMA
            for part in parts[:-1]:
                if schema is not None and part not in schema:
                    raise ScenarioError(f"unknown key {dotted!r}: {part!r} is not a table of the scenario")
                sub = node.get(part)
                if not isinstance(sub, dict):
                    raise ScenarioError(f"unknown key {dotted!r}: {part!r} is not a table of the scenario")
                node = sub
                schema = schema[part].schema if schema is not None else None
            if schema is not None and parts[-1] not in schema:
                raise ScenarioError(f"unknown key {dotted!r}; allowed: {', '.join(sorted(schema))}")
            node[parts[-1]] = value
        return Scenario.from_dict(raw, self.source)

    def _check_semantics(self) -> None:
        d = self.data
        try:
            steps_per_sample(d["h_s"], d["Ts_s"])
        except InvalidParameterError as exc:
            raise ScenarioError(f"Ts_s = {d['Ts_s']!r}: {exc.allowed}") from None
        pay = d["plant"]["payload"]
        try:
            PayloadProfile(tuple(pay["times_s"]), tuple(pay["masses_kg"]))
        except InvalidParameterError as exc:
            raise ScenarioError(f"plant.payload: {exc}") from None
        for section, registry in (("observer", OBSERVERS), ("controller", CONTROLLERS)):
            name = d[section]["name"]
            if name not in registry:
                raise ScenarioError(
                    f"{section}.name = {name!r} is not allowed: known {section}s are {', '.join(registry.names())}"
                )
            cls = registry.get(name)
            allowed = [
                p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "robot", "model", "dt_s")
            ]
            for key in d[section]["params"]:
                if key not in allowed:
                    raise ScenarioError(
                        f"unknown key '{section}.params.{key}' for {section} {name!r}; allowed: {', '.join(allowed)}"
                    )

    # ------------------------------------------------------------ building
    def build(
        self, cache: dict[str, Any] | None = None, progress: Callable[[float], None] | None = None
    ) -> BuiltScenario:
        """Construct the robot, plant, reference, observer, controller and initial state.

        Args:
            cache: A dictionary kept between calls (by one process): the robot and the reference,
                whose IK is the costly part, are then built once per robot, reference section and
                duration (robots are never modified, so sharing them is safe).
            progress: Called with the fraction of the reference's IK solved (0 to 1).

        Raises:
            ScenarioError: A value is valid in form but not for this robot (e.g. a list
                of the wrong length), or the reference cannot be followed.
        """
        d = self.data
        robot_key = "robot:" + repr(sorted(d["robot"].items()))
        robot = None if cache is None else cache.get(robot_key)
        if robot is None:
            try:
                robot = load_robot(d["robot"]["name"], d["robot"]["tool_frame"] or None)
            except UnknownNameError as exc:
                key = "tool_frame" if exc.kind == "frame" else "name"
                raise ScenarioError(f"robot.{key} = {d['robot'][key]!r}: {exc}") from None
            except SensorlessCtrlError as exc:
                raise ScenarioError(f"robot.name = {d['robot']['name']!r}: {exc}") from None
            if cache is not None:
                cache[robot_key] = robot
        # The run's arrays must fit in memory: checked before the reference's IK, the long part.
        K = max(1, round(d["duration_s"] / d["Ts_s"]))
        m = max(1, round(d["Ts_s"] / d["h_s"]))
        try:
            check_memory("duration_s", d["duration_s"], run_bytes(K, m, robot.nq, robot.nv), "a run", "or shorten it")
        except InvalidParameterError as exc:
            raise ScenarioError(str(exc)) from None
        plant = self._build_plant(robot)
        if cache is None:
            reference = self._build_reference(robot, progress)
        else:
            key = repr((d["robot"], sorted(d["reference"].items()), d["duration_s"]))
            if key not in cache:
                cache[key] = self._build_reference(robot, progress)
            reference = cache[key]
        Ts = d["Ts_s"]
        scaled = self._scaled_defaults(robot, plant, reference, cache)
        observer = self._build_part("observer", OBSERVERS, robot, Ts, scaled)
        controller = self._build_part("controller", CONTROLLERS, robot, Ts, scaled)
        q0 = self._initial_configuration(robot, reference)
        return BuiltScenario(robot, plant, reference, observer, controller, q0)

    def _scaled_defaults(
        self, robot: Robot, plant: Plant, reference: TaskSpaceReference, cache: dict[str, Any] | None
    ) -> dict[str, dict[str, Any]]:
        """Gains scaled from the model (:mod:`sensorless_ctrl.gains`) for the parameters the file leaves out.

        Off the Catalyst, which keeps the paper's Tables 2 and 3: super-twisting's a and b,
        computed torque's Kp and Kd, and the differentiator's L, from the payload, the
        disturbance bound and the reference.
        """
        d = self.data
        name = d["controller"]["name"]
        wants = {
            "controller": (name == "super_twisting" and not {"a", "b"} & set(d["controller"]["params"]))
            or (name == "computed_torque" and not {"kp", "kd"} & set(d["controller"]["params"]))
            or (name == "do_ctc" and not {"kp", "kv"} & set(d["controller"]["params"])),
            "observer": d["observer"]["name"] == "levant" and "L" not in d["observer"]["params"],
        }
        if not any(wants.values()) or model_key(robot) == "catalyst5":  # the paper's tables stand
            return {}
        from sensorless_ctrl.gains import payload_allowance, scaled_gains

        payload = payload_allowance(plant.payload.max_kg)
        key = "gains:" + repr(
            (
                sorted(d["robot"].items()),
                sorted(d["reference"].items()),
                d["duration_s"],
                payload,
                plant.disturbance_bound_nm.tolist(),
                d["initial"]["offset_rad"],
            )
        )
        gains = None if cache is None else cache.get(key)
        if gains is None:
            t = np.linspace(0.0, d["duration_s"], 201)
            samples = reference.sample(t)
            gains = scaled_gains(
                robot,
                samples.q[::8],
                payload,
                plant.disturbance_bound_nm,
                np.abs(samples.a).max(axis=0),
                np.max(np.abs(d["initial"]["offset_rad"])),
            )
            if cache is not None:
                cache[key] = gains
        out: dict[str, dict[str, Any]] = {}
        if wants["controller"] and name == "super_twisting":
            out["controller"] = {"a": tuple(gains.a.tolist()), "b": tuple(gains.b.tolist())}
        elif wants["controller"]:
            damping = "kv" if name == "do_ctc" else "kd"
            out["controller"] = {"kp": tuple(gains.kp.tolist()), damping: tuple(gains.kd.tolist())}
        if wants["observer"]:
            out["observer"] = {"L": tuple(gains.L.tolist())}
        return out

    def _wrap(self, where: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except InvalidParameterError as exc:
            raise ScenarioError(f"{where}.{exc.name} = {exc.value!r} is not allowed: {exc.allowed}") from None
        except SensorlessCtrlError as exc:
            raise ScenarioError(f"{where}: {exc}") from None

    def _build_plant(self, robot: Robot) -> Plant:
        p = self.data["plant"]

        def term(i: int, t: dict[str, Any]) -> DisturbanceTerm:
            try:
                return make_term(i, t)
            except InvalidParameterError as exc:  # named after the term's class: say where it is in the file
                key = exc.name.rsplit(".", 1)[-1]
                raise ScenarioError(
                    f"plant.disturbance[{i}].{key} = {exc.value!r} is not allowed: {exc.allowed}"
                ) from None

        def make_term(i: int, t: dict[str, Any]) -> DisturbanceTerm:
            common = {"joints": tuple(t["joints"]), "amplitude_nm": t["amplitude_nm"]}
            if isinstance(common["amplitude_nm"], list):
                if len(common["amplitude_nm"]) != len(t["joints"]):
                    raise ScenarioError(
                        f"plant.disturbance[{i}].amplitude_nm = {t['amplitude_nm']!r}: "
                        f"expected one amplitude or {len(t['joints'])} (one per listed joint)"
                    )
                common["amplitude_nm"] = tuple(common["amplitude_nm"])
            if t["kind"] == "sinusoid":
                return Sinusoid(**common, frequency_hz=t["frequency_hz"], phase_rad=t["phase_rad"])
            if t["kind"] == "pulse":
                return Pulse(**common, start_s=t["start_s"], width_s=t["width_s"])
            return Step(**common, start_s=t["start_s"])

        def make() -> Plant:
            friction = None
            if p["friction"]["enabled"]:
                f = p["friction"]
                friction = Friction(f["viscous"], f["coulomb_nm"], f["smoothing_rad_s"])
            terms = tuple(term(i, t) for i, t in enumerate(p["disturbance"]))
            n, vs = p["noise"], p["velocity_sensor"]
            return Plant.from_nominal(
                robot,
                p["mass_factors"],
                payload=PayloadProfile(tuple(p["payload"]["times_s"]), tuple(p["payload"]["masses_kg"])),
                disturbance=Disturbance(terms),
                friction=friction,
                saturate=p["saturate"],
                position_noise=MeasurementNoise(n["kind"], n["amplitude"], n["quantization"]),
                velocity_noise=MeasurementNoise(vs["kind"], vs["amplitude"], vs["quantization"]),
            )

        return self._wrap("plant", make)

    def _build_reference(self, robot: Robot, progress: Callable[[float], None] | None = None) -> TaskSpaceReference:
        r = self.data["reference"]
        path, law, ik = default_path(robot, r["path"])

        def pick(key: str, default: Any) -> Any:
            return default if r[key] is None else r[key]

        def make() -> TaskSpaceReference:
            task: TaskPath
            if r["path"] == "segment":
                base: Any = path
                task = Segment(start=tuple(pick("start", base.start)), end=tuple(pick("end", base.end)))
            else:
                base = path
                planar = {
                    "center": tuple(pick("center", base.center)),
                    "plane_normal": tuple(pick("plane_normal", base.plane_normal)),
                    "plane_x": tuple(pick("plane_x", base.plane_x)),
                }
                if r["path"] == "circle":
                    task = Circle(**planar, radius=pick("radius", base.radius))
                else:
                    task = Rose(**planar, amplitude=pick("amplitude", base.amplitude))
            time_law = TimeLaw(pick("period_s", law.period_s), pick("ramp_s", law.ramp_s), r["laps"])
            axis = None if r["free_tool_axis"] else (tuple(r["tool_axis"]) if r["tool_axis"] else ik.tool_axis)
            posture = ik.posture if r["posture"] is None else tuple(r["posture"])
            options = IKOptions(margin_rad=r["margin_rad"], tool_axis=axis, posture=posture)
            unwind = None
            if r["unwind_joints"]:
                unwind = Unwinding(tuple(j - 1 for j in r["unwind_joints"]), r["unwind_limit_fraction"])
            amplitude = None if r["posture_amplitude"] is None else tuple(r["posture_amplitude"])
            return TaskSpaceReference(
                robot, task, time_law, self.data["duration_s"], options, r["dt_ik_s"], unwind, amplitude, progress
            )

        return self._wrap("reference", make)

    def _build_part(
        self, section: str, registry: Any, robot: Robot, Ts: float, defaults: dict[str, dict[str, Any]] | None = None
    ) -> Any:
        spec = self.data[section]
        cls = registry.get(spec["name"])
        params = {**(defaults or {}).get(section, {}), **spec["params"]}
        for key, value in params.items():
            if isinstance(value, list):
                params[key] = tuple(value)
        if section == "controller" and "saturate" not in params and "saturate" in inspect.signature(cls).parameters:
            params["saturate"] = self.data["plant"]["saturate"]
        return self._wrap(f"{section}.params", lambda: cls(robot, Ts, **params))

    def _initial_configuration(self, robot: Robot, reference: TaskSpaceReference) -> np.ndarray:
        offset = self.data["initial"]["offset_rad"]
        theta0 = reference.coordinates(np.zeros(1))[0][0]
        off = (
            np.broadcast_to(np.asarray(offset, dtype=float), (robot.nv,))
            if np.ndim(offset) == 0 or len(offset) == robot.nv
            else None
        )
        if off is None:
            raise ScenarioError(f"initial.offset_rad = {offset!r}: expected one offset or {robot.nv} (one per joint)")
        margin = self.data["reference"]["margin_rad"]
        theta = theta0 + off
        # Flip the sign of an offset that would leave the limits.
        flip = (theta > robot.upper - margin) | (theta < robot.lower + margin)
        theta = np.where(flip, theta0 - off, theta)
        return robot.from_coordinates(theta)

    def run(
        self, progress: Callable[[float], None] | None = None, cache: dict[str, Any] | None = None
    ) -> SimulationResult:
        """Build (see :meth:`build` for ``cache``) and simulate on the scenario's engine (see :func:`run_on_engine`).

        ``progress`` receives the fraction done: the reference's IK first, then the simulation,
        each weighted by its expected cost.
        """
        d = self.data
        build_progress = sim_progress = progress
        if progress is not None:
            share = _ik_share(d)
            build_progress = lambda f: progress(share * f)  # noqa: E731
            sim_progress = lambda f: progress(share + (1.0 - share) * f)  # noqa: E731
        return self.run_built(self.build(cache, build_progress), sim_progress)

    def run_built(self, built: BuiltScenario, progress: Callable[[float], None] | None = None) -> SimulationResult:
        """Simulate parts already built by :meth:`build` (of this scenario) on the scenario's engine."""
        d = self.data
        result = run_on_engine(
            d["engine"],
            built.plant,
            built.observer,
            built.controller,
            built.reference,
            d["duration_s"],
            h_s=d["h_s"],
            Ts_s=d["Ts_s"],
            q0=built.q0,
            seed=d["seed"],
            progress=progress,
        )
        return result.with_meta(scenario=self.name, path=d["reference"]["path"])


#: Rough costs for the progress bar's split between IK and simulation [s per sample or step].
_IK_S_PER_SAMPLE = 2e-4
_STEP_S = {"python": 4e-5, "compiled": 3e-6}


def _ik_share(d: dict[str, Any]) -> float:
    """The expected share of a run's wall time spent on its reference's IK (for progress only)."""
    ik = d["duration_s"] / (d["reference"]["dt_ik_s"] or 0.005) * _IK_S_PER_SAMPLE
    sim = d["duration_s"] / d["h_s"] * _STEP_S.get(d["engine"], _STEP_S["compiled"])
    return float(ik / (ik + sim)) if ik + sim > 0 else 0.0


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: The file is missing, is not TOML, or has a bad key or value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{str(path)!r} is not valid TOML: {exc}") from None
    scenario = Scenario.from_dict(raw, source=str(path))
    # A file states what it runs: an empty file, or one cut short before a table, is refused
    # rather than run with the defaults (defaults apply only inside a stated table).
    for section in EXPLICIT_SECTIONS:
        table = raw.get(section)
        if not isinstance(table, dict) or "name" not in table:
            raise ScenarioError(
                f"{str(path)!r} does not state {section}.name: a scenario file names its "
                f'{", ".join(EXPLICIT_SECTIONS)} explicitly ([{section}] name = "..."); '
                "is the file empty or cut short?"
            )
    if not text.endswith(("\n", "\r")):
        # Nearly every cut at a random byte ends inside a line; a complete text file ends with a
        # line break (editors and TOML writers add it).
        raise ScenarioError(
            f"{str(path)!r} does not end with a line break, as a complete file does: it looks cut short "
            "(if it is complete, end it with a newline)"
        )
    return scenario


def paper_scenarios() -> list[Path]:
    """The paper's scenario files: both paths × both controllers."""
    return sorted(PAPER_SCENARIO_DIR.glob("paper_*.toml"))
