"""Scenario files (TOML) → typed, validated objects, and the run they describe.

A scenario describes one run completely. Every key is checked against the typed schema of
:mod:`sensorless_ctrl.scenario_schema`: an unknown key, a wrong type or an out-of-range value
raises :class:`~sensorless_ctrl.errors.ScenarioError` naming the key's full path, the value and
what is allowed. See ``benchmarks/scenarios/`` for complete files, and ``docs/scenario.md`` for
every key (its JSON Schema is ``docs/scenario.schema.json``).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import inspect
import json
import re
import tomllib
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pinocchio as pin
from pydantic import BaseModel

from sensorless_ctrl._resources import check_memory
from sensorless_ctrl._validate import per_joint
from sensorless_ctrl.controllers.base import CONTROLLERS, Controller
from sensorless_ctrl.engine.select import run_on_engine
from sensorless_ctrl.errors import (
    InvalidParameterError,
    PluginError,
    ScenarioError,
    SensorlessCtrlError,
    SimulationDivergedError,
    UnknownNameError,
)
from sensorless_ctrl.gains import design_gains, scaled_defaults, scaled_parameters, wants_scaled
from sensorless_ctrl.metrics import Chattering, Metrics, compute_metrics
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.plant import (
    Actuator,
    Disturbance,
    DisturbanceTerm,
    Flexibility,
    Friction,
    MeasurementNoise,
    PayloadProfile,
    Plant,
    Pulse,
    Sinusoid,
    Step,
)
from sensorless_ctrl.plugins import load_plugins
from sensorless_ctrl.presets import model_key
from sensorless_ctrl.references.defaults import default_path
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.references.paths import Circle, Rose, Segment, TimeLaw
from sensorless_ctrl.references.paths import Path as TaskPath
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.references.unwind import Unwinding
from sensorless_ctrl.registry import user_parameters
from sensorless_ctrl.result import SimulationResult
from sensorless_ctrl.robot import Robot, load_robot
from sensorless_ctrl.run import Run, run_bytes, steps_per_sample
from sensorless_ctrl.scenario_schema import EXPLICIT_SECTIONS, DisturbanceSection, ScenarioFile, json_schema, validate

__all__ = [
    "PAPER_SCENARIO_DIR",
    "BuiltScenario",
    "Scenario",
    "ScenarioFile",
    "gentle_scenarios",
    "json_schema",
    "load_scenario",
    "paper_geometry_scenarios",
]

T = TypeVar("T")

#: Folder of the paper's scenario files, shipped with the package.
PAPER_SCENARIO_DIR = Path(__file__).resolve().parent / "data" / "scenarios"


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


def _draw_run_figures(result: SimulationResult, fig_dir: Path, only: Sequence[str]) -> dict[str, str]:
    """The run's figures ``only`` (of :attr:`SimulationResult.PLOTS`) into ``fig_dir``: name → file."""
    from sensorless_ctrl import plots

    return {kind: str(plots.save_figure(result.plot(kind), fig_dir / f"{kind}.png")) for kind in only}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario.

    Attributes:
        spec: The validated content, typed, every default filled in.
        source: The file it came from ("" if built in memory).
    """

    spec: ScenarioFile
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.spec, ScenarioFile):
            raise TypeError(f"Scenario(spec=...) takes a ScenarioFile, not {type(self.spec).__name__}: see from_dict")
        self._check_semantics()  # every Scenario is valid, however it was made

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "") -> Scenario:
        """Validate a dictionary (as read from TOML).

        Raises:
            ScenarioError: A key is unknown, or a value has the wrong type or is out of range
                (:func:`~sensorless_ctrl.scenario_schema.validate`); or the values do not fit
                together (a sample time that is not a multiple of the step, an unknown
                controller, a parameter it does not take, ...).
        """
        return cls(spec=validate(dict(raw)), source=source)

    @property
    def data(self) -> dict[str, Any]:
        """The validated content as plain data (a new copy at each call), as a TOML file would hold it."""
        out = self.spec.model_dump()
        if not out["plugins"]:
            del out["plugins"]  # the same data, and so the same keys of stored work, as before plugins existed
        return out

    def write_toml(self, path: str | Path) -> Path:
        """Write this scenario as a scenario file (every key explicit; paths absolute, as loaded).

        :func:`load_scenario` of the file gives this scenario back (the same :attr:`data`).
        """
        import tomli_w

        from sensorless_ctrl.outputs import write_text_atomic

        def plain(value: Any) -> Any:  # TOML has no null: an unset optional key is left out
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items() if v is not None}
            if isinstance(value, list | tuple):
                return [plain(v) for v in value]
            return value

        text = f"# {self.name}: written by sensorless_ctrl (Scenario.write_toml)\n" + tomli_w.dumps(plain(self.data))
        write_text_atomic(Path(path), text)
        return Path(path)

    @property
    def name(self) -> str:
        """The scenario's name."""
        return self.spec.name

    def metrics_of(self, result: SimulationResult, warn: bool = True) -> Metrics:
        """A run's :class:`~sensorless_ctrl.metrics.Metrics` as this scenario scores it (its ``[metrics]`` table).

        The tool-position metrics come with them, on the scenario's robot (loaded once per process).
        """
        m = self.spec.metrics
        return compute_metrics(result, m.band_rad, m.t_settle_s, robot=self.robot(_ROBOTS), warn=warn)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A copy with dotted keys replaced, e.g. ``{"duration_s": 1.0, "plant.payload.masses_kg": [0, 1]}``."""
        raw = self.data
        for dotted, value in overrides.items():
            node = raw
            parts = dotted.split(".")
            model: type[Any] | None = ScenarioFile
            for part in parts[:-1]:
                sub = node.get(part)
                if (model is not None and part not in model.model_fields) or not isinstance(sub, dict):
                    raise ScenarioError(f"unknown key {dotted!r}: {part!r} is not a table of the scenario", key=dotted)
                node = sub
                inner = model.model_fields[part].annotation if model is not None else None
                model = inner if isinstance(inner, type) and issubclass(inner, BaseModel) else None
            if model is not None and parts[-1] not in model.model_fields:
                raise ScenarioError(
                    f"unknown key {dotted!r}; allowed: {', '.join(sorted(model.model_fields))}", key=dotted
                )
            node[parts[-1]] = copy.deepcopy(value)
        return Scenario.from_dict(raw, self.source)

    def _check_semantics(self) -> None:
        spec = self.spec
        if spec.plugins:
            try:
                load_plugins(spec.plugins, Path(self.source).parent if self.source else None)
            except PluginError as exc:
                raise ScenarioError(f"plugins: {exc}", key="plugins", value=spec.plugins) from exc
        try:
            steps_per_sample(spec.h_s, spec.Ts_s)
        except InvalidParameterError as exc:
            raise ScenarioError(
                f"Ts_s = {spec.Ts_s!r}: {exc.allowed}", key="Ts_s", value=spec.Ts_s, allowed=exc.allowed
            ) from exc
        pay = spec.plant.payload
        try:
            PayloadProfile(tuple(pay.times_s), tuple(pay.masses_kg))
        except InvalidParameterError as exc:
            raise ScenarioError(
                f"plant.payload: {exc}", key=f"plant.payload.{exc.name}", value=exc.value, allowed=exc.allowed
            ) from exc
        for section, registry in (("observer", OBSERVERS), ("controller", CONTROLLERS)):
            part = getattr(spec, section)
            if part.name not in registry:
                known = ", ".join(registry.names())
                raise ScenarioError(
                    f"{section}.name = {part.name!r} is not allowed: known {section}s are {known}",
                    key=f"{section}.name",
                    value=part.name,
                    allowed=known,
                )
            allowed = list(user_parameters(registry.get(part.name)))
            for key in part.params:
                if key not in allowed:
                    raise ScenarioError(
                        f"unknown key '{section}.params.{key}' for {section} {part.name!r}; "
                        f"allowed: {', '.join(allowed)}",
                        key=f"{section}.params.{key}",
                        allowed=", ".join(allowed),
                    )

    # ------------------------------------------------------------ building
    def build(
        self, cache: MutableMapping[str, Any] | None = None, progress: Callable[[float], None] | None = None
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
        spec = self.spec
        robot = self.robot(cache)
        # The run's arrays must fit in memory: checked before the reference's IK, the long part.
        K = max(1, round(spec.duration_s / spec.Ts_s))
        m = max(1, round(spec.Ts_s / spec.h_s))
        try:
            check_memory("duration_s", spec.duration_s, run_bytes(K, m, robot.nq, robot.nv), "a run", "or shorten it")
        except InvalidParameterError as exc:
            raise ScenarioError(str(exc), key="duration_s", value=spec.duration_s, allowed=exc.allowed) from exc
        plant = self._build_plant(robot)
        if cache is None:
            reference = self._build_reference(robot, progress)
        else:
            key = repr((spec.robot, spec.reference, spec.duration_s))
            if key not in cache:
                cache[key] = self._build_reference(robot, progress)
            reference = cache[key]
        scaled = self._scaled_defaults(robot, plant, reference, cache)
        actuator = spec.plant.actuator
        law_robot = robot
        if actuator.enabled and actuator.model_knows_armature and plant.flexibility is not None:
            law_robot = robot.with_armature(plant.flexibility.per_joint("motor_inertia_kgm2", robot.nv))
        elif actuator.enabled and actuator.model_knows_armature and plant.actuator is not None:
            law_robot = robot.with_armature(plant.actuator.per_joint("armature_kgm2", robot.nv))
        if spec.robot.model:
            law_robot = self._laws_model(robot, law_robot)
        observer = self._build_part("observer", OBSERVERS, law_robot, scaled)
        controller = self._build_part("controller", CONTROLLERS, law_robot, scaled)
        q0 = self._initial_configuration(robot, reference)
        return BuiltScenario(robot, plant, reference, observer, controller, q0)

    def _laws_model(self, robot: Robot, law_robot: Robot) -> Robot:
        """The laws' robot with the inertias of ``[robot] model`` (a URDF of the same arm) and its armature."""
        section = self.spec.robot
        try:
            other = load_robot(section.model, section.tool_frame or robot.tool_frame)
        except SensorlessCtrlError as exc:
            raise ScenarioError(
                f"robot.model = {section.model!r}: {exc}", key="robot.model", value=section.model
            ) from exc
        if other.joint_names != robot.joint_names:
            raise ScenarioError(
                f"robot.model = {section.model!r} has the joints {list(other.joint_names)}, not the robot's "
                f"{list(robot.joint_names)}: it must describe the same arm",
                key="robot.model",
                value=section.model,
            )
        model = pin.Model(law_robot.model)
        for j in range(1, model.njoints):
            model.inertias[j] = other.model.inertias[j].copy()
        if section.model_armature_kgm2 is not None:
            try:
                model.armature = per_joint("robot.model_armature_kgm2", section.model_armature_kgm2, robot.nv)
            except InvalidParameterError as exc:
                raise ScenarioError(
                    str(exc), key="robot.model_armature_kgm2", value=section.model_armature_kgm2
                ) from exc
        return dataclasses.replace(law_robot, model=model)

    def robot(self, cache: MutableMapping[str, Any] | None = None) -> Robot:
        """The scenario's (nominal) robot; with ``cache`` (see :meth:`build`), loaded once.

        Raises:
            ScenarioError: The robot or its tool frame is unknown, or it cannot be loaded.
        """
        section = self.spec.robot
        key = f"robot:{section!r}"
        robot: Robot | None = None if cache is None else cache.get(key)
        if robot is not None:
            return robot
        try:
            robot = load_robot(section.name, section.tool_frame or None)
        except UnknownNameError as exc:
            field = "tool_frame" if exc.kind == "frame" else "name"
            value = getattr(section, field)
            raise ScenarioError(f"robot.{field} = {value!r}: {exc}", key=f"robot.{field}", value=value) from exc
        except SensorlessCtrlError as exc:
            raise ScenarioError(f"robot.name = {section.name!r}: {exc}", key="robot.name", value=section.name) from exc
        if cache is not None:
            cache[key] = robot
        return robot

    def _scaled_defaults(
        self, robot: Robot, plant: Plant, reference: TaskSpaceReference, cache: MutableMapping[str, Any] | None
    ) -> dict[str, dict[str, Any]]:
        """Gains scaled from the model (:mod:`sensorless_ctrl.gains`) for the parameters the file leaves out.

        Off the Catalyst, which keeps the paper's Tables 2 and 3: super-twisting's a and b,
        computed torque's Kp and Kd, and the differentiator's L, from the payload, the
        disturbance bound and the reference.
        """
        spec = self.spec
        try:
            laws = {"controller": CONTROLLERS.get(spec.controller.name), "observer": OBSERVERS.get(spec.observer.name)}
        except UnknownNameError:
            return {}  # said where the part is built
        given = {"controller": spec.controller.params, "observer": spec.observer.params}
        wants = {section: wants_scaled(law, given[section]) for section, law in laws.items()}
        if not any(wants.values()) or model_key(robot) == "catalyst5":  # the paper's tables stand
            return {}
        payload = plant.payload.max_kg
        offset = float(np.max(np.abs(spec.initial.offset_rad)))
        key = "gains:" + repr(
            (spec.robot, spec.reference, spec.duration_s, payload, plant.disturbance_bound_nm.tolist(), offset)
        )
        gains = None if cache is None else cache.get(key)
        if gains is None:
            gains = design_gains(robot, reference, spec.duration_s, payload, plant.disturbance_bound_nm, offset)
            if cache is not None:
                cache[key] = gains
        return {section: scaled_parameters(laws[section], gains) for section in laws if wants[section]}

    @staticmethod
    def _wrap(where: str, fn: Callable[[], T]) -> T:
        try:
            return fn()
        except ScenarioError:
            raise
        except InvalidParameterError as exc:
            key = f"{where}.{exc.name}"
            raise ScenarioError(
                f"{key} = {exc.value!r} is not allowed: {exc.allowed}", key=key, value=exc.value, allowed=exc.allowed
            ) from exc
        except SensorlessCtrlError as exc:
            raise ScenarioError(f"{where}: {exc}", key=where) from exc

    def _build_plant(self, robot: Robot) -> Plant:
        p = self.spec.plant

        def term(i: int, t: DisturbanceSection) -> DisturbanceTerm:
            where = f"plant.disturbance.{i + 1}"  # numbered from 1, as --vary and the joints are
            amplitude = t.amplitude_nm
            if isinstance(amplitude, list) and len(amplitude) != len(t.joints):
                allowed = f"one amplitude or {len(t.joints)} (one per listed joint)"
                raise ScenarioError(
                    f"{where}.amplitude_nm = {amplitude!r}: expected {allowed}",
                    key=f"{where}.amplitude_nm",
                    value=amplitude,
                    allowed=allowed,
                )
            common: dict[str, Any] = {
                "joints": tuple(t.joints),
                "amplitude_nm": tuple(amplitude) if isinstance(amplitude, list) else amplitude,
            }
            try:
                if t.kind == "sinusoid":
                    return Sinusoid(**common, frequency_hz=t.frequency_hz, phase_rad=t.phase_rad)
                if t.kind == "pulse":
                    return Pulse(**common, start_s=t.start_s, width_s=t.width_s)
                return Step(**common, start_s=t.start_s)
            except InvalidParameterError as exc:  # named after the term's class: say where it is in the file
                key = f"{where}.{exc.name.rsplit('.', 1)[-1]}"
                raise ScenarioError(
                    f"{key} = {exc.value!r} is not allowed: {exc.allowed}",
                    key=key,
                    value=exc.value,
                    allowed=exc.allowed,
                ) from exc

        def make() -> Plant:
            f, a = p.friction, p.actuator
            friction = None
            if f.enabled:
                stribeck = (_tuple(f.static_nm), _tuple(f.stribeck_rad_s))
                lugre = (_tuple(f.bristle_stiffness_nm_rad), _tuple(f.bristle_damping_nms_rad))
                friction = Friction(_tuple(f.viscous), _tuple(f.coulomb_nm), f.smoothing_rad_s, *stribeck, *lugre)
            actuator = _actuator(a)
            terms = tuple(term(i, t) for i, t in enumerate(p.disturbance))
            n, vs = p.noise, p.velocity_sensor
            return Plant.from_nominal(
                robot,
                p.mass_factors,
                payload=PayloadProfile(tuple(p.payload.times_s), tuple(p.payload.masses_kg)),
                disturbance=Disturbance(terms),
                friction=friction,
                saturate=p.saturate,
                position_noise=MeasurementNoise(n.kind, n.amplitude, _position_step(n), n.delay_samples),
                velocity_noise=MeasurementNoise(vs.kind, vs.amplitude, vs.quantization),
                actuator=actuator,
                flexibility=_flexibility(p.flexibility),
            )

        return self._wrap("plant", make)

    def _build_reference(self, robot: Robot, progress: Callable[[float], None] | None = None) -> TaskSpaceReference:
        r = self.spec.reference
        path, law, ik = default_path(robot, r.path)

        def pick(value: Any, default: Any) -> Any:
            return default if value is None else value

        def make() -> TaskSpaceReference:
            task: TaskPath
            if isinstance(path, Segment):
                task = Segment(start=tuple(pick(r.start, path.start)), end=tuple(pick(r.end, path.end)))
            else:
                assert isinstance(path, Circle | Rose)
                planar = {
                    "center": tuple(pick(r.center, path.center)),
                    "plane_normal": tuple(pick(r.plane_normal, path.plane_normal)),
                    "plane_x": tuple(pick(r.plane_x, path.plane_x)),
                }
                if isinstance(path, Circle):
                    task = Circle(**planar, radius=pick(r.radius, path.radius))
                else:
                    task = Rose(**planar, amplitude=pick(r.amplitude, path.amplitude))
            time_law = TimeLaw(pick(r.period_s, law.period_s), pick(r.ramp_s, law.ramp_s), r.laps)
            axis = None if r.free_tool_axis else (_vector3(r.tool_axis) if r.tool_axis else ik.tool_axis)
            posture = ik.posture if r.posture is None else tuple(r.posture)
            options = IKOptions(margin_rad=r.margin_rad, tool_axis=axis, posture=posture)
            unwind = None
            if r.unwind_joints:
                unwind = Unwinding(tuple(j - 1 for j in r.unwind_joints), r.unwind_limit_fraction)
            amplitude = None if r.posture_amplitude is None else tuple(r.posture_amplitude)
            return TaskSpaceReference(
                robot, task, time_law, self.spec.duration_s, options, r.dt_ik_s, unwind, amplitude, progress
            )

        return self._wrap("reference", make)

    def _build_part(
        self, section: str, registry: Any, robot: Robot, defaults: dict[str, dict[str, Any]] | None = None
    ) -> Any:
        part = getattr(self.spec, section)
        cls = registry.get(part.name)
        params = {**(defaults or {}).get(section, {}), **part.params}
        for key, value in params.items():
            if isinstance(value, list):
                params[key] = tuple(value)
        if section == "controller" and "saturate" not in params and "saturate" in inspect.signature(cls).parameters:
            params["saturate"] = self.spec.plant.saturate
        return self._wrap(f"{section}.params", lambda: cls(robot, self.spec.Ts_s, **params))

    def _initial_configuration(self, robot: Robot, reference: TaskSpaceReference) -> np.ndarray:
        offset = self.spec.initial.offset_rad
        theta0 = reference.coordinates(np.zeros(1))[0][0]
        if isinstance(offset, list) and len(offset) != robot.nv:
            allowed = f"one offset or {robot.nv} (one per joint)"
            raise ScenarioError(
                f"initial.offset_rad = {offset!r}: expected {allowed}",
                key="initial.offset_rad",
                value=offset,
                allowed=allowed,
            )
        off = np.broadcast_to(np.asarray(offset, dtype=float), (robot.nv,))
        margin = self.spec.reference.margin_rad
        theta = theta0 + off
        # Flip the sign of an offset that would leave the limits.
        flip = (theta > robot.upper - margin) | (theta < robot.lower + margin)
        theta = np.where(flip, theta0 - off, theta)
        return robot.from_coordinates(theta)

    def run(
        self, progress: Callable[[float], None] | None = None, cache: MutableMapping[str, Any] | None = None
    ) -> SimulationResult:
        """Build (see :meth:`build` for ``cache``) and simulate on the scenario's engine (see :func:`run_on_engine`).

        ``progress`` receives the fraction done: the reference's IK first, then the simulation,
        each weighted by its expected cost.
        """
        build_progress = sim_progress = progress
        if progress is not None:
            share = _ik_share(self.spec)
            build_progress = lambda f: progress(share * f)  # noqa: E731
            sim_progress = lambda f: progress(share + (1.0 - share) * f)  # noqa: E731
        return self.run_built(self.build(cache, build_progress), sim_progress)

    def library_key(self, built: BuiltScenario) -> str | None:
        """The compiled library its parts need (runs with one key batch together); None if they do not compile."""
        from sensorless_ctrl.engine.compiled import library_key
        from sensorless_ctrl.simulate import steps_per_sample

        spec = self.spec
        try:
            return library_key(
                built.plant, built.observer, built.controller, spec.h_s, steps_per_sample(spec.h_s, spec.Ts_s)
            )
        except SensorlessCtrlError:
            return None

    def run_of(self, built: BuiltScenario) -> Run:
        """The :class:`~sensorless_ctrl.run.Run` of parts built by :meth:`build`: its timing, initial state, seed."""
        spec = self.spec
        return Run(
            built.plant,
            built.observer,
            built.controller,
            built.reference,
            spec.duration_s,
            built.q0,
            None,
            spec.seed,
            spec.h_s,
            spec.Ts_s,
        )

    def compiled_run(self, built: BuiltScenario) -> Run:
        """Its parts as one run of a batch (:meth:`run_of`; the name kept for older code)."""
        return self.run_of(built)

    def chattering_of(self, result: SimulationResult) -> Chattering | None:
        """The run's chattering after the scenario's ``[metrics] t_settle_s`` (None when too little is left)."""
        return self.metrics_of(result, warn=False).chattering

    def write_run(
        self, result: SimulationResult, folder: Path, wall_s: float, csv: bool = False, figures: bool = True
    ) -> Metrics:
        """Write a run of this scenario into ``folder`` (which exists): what ``sensorless-ctrl run`` leaves.

        ``result.npz`` (the histories; :meth:`SimulationResult.load` reads it back), ``metrics.json``
        (this scenario's file, the wall time and the metrics), ``figures/`` (one PNG per
        :attr:`SimulationResult.PLOTS`), and with ``csv`` ``result.csv`` (the same histories as text,
        about 1.4 times the npz). Returns the metrics, scored as the scenario's ``[metrics]`` says.
        """
        from sensorless_ctrl import plots
        from sensorless_ctrl.outputs import write_text_atomic

        folder = Path(folder)
        result.save(folder / "result.npz")
        if csv:
            result.save_csv(folder / "result.csv")
        metrics = self.metrics_of(result, warn=False)  # the caller's table says it
        doc: dict[str, Any] = {"scenario": self.data, "wall_s": wall_s, "metrics": metrics.to_dict()}
        chatter = metrics.chattering
        if chatter is not None:
            doc["chattering"] = chatter.to_dict()
        write_text_atomic(folder / "metrics.json", json.dumps(doc, indent=1))
        if figures:
            fig_dir = folder / "figures"
            fig_dir.mkdir(exist_ok=True)
            # Two processes draw the figures side by side (about 0.45 s each).
            plots.draw_forked(_draw_run_figures, (result, fig_dir), [result.PLOTS[0::2], result.PLOTS[1::2]])
        return metrics

    def run_built(self, built: BuiltScenario, progress: Callable[[float], None] | None = None) -> SimulationResult:
        """Simulate parts already built by :meth:`build` (of this scenario) on the scenario's engine."""
        spec = self.spec
        result = run_on_engine(spec.engine, self.run_of(built), progress=progress)
        return result.with_meta(scenario=self.name, path=spec.reference.path)


def write_diverged(
    scenario: Scenario, exc: SimulationDivergedError, folder: Path, wall_s: float, label: str = "", csv: bool = False
) -> dict[str, Any]:
    """Write what a diverged run simulated into ``folder``, marked diverged: what ``run`` keeps of it.

    ``diverged.json`` (the time, the cause, the last good sample, the fastest joint there), and,
    when the divergence left a history (``exc.result``: the Python engine's and the compiled
    engine's single runs do), what a finished run writes (:meth:`Scenario.write_run`) up to the
    last good sample, its ``meta`` saying ``diverged``. Returns the ``diverged.json`` document.
    """
    from sensorless_ctrl.outputs import write_text_atomic

    folder = Path(folder)
    partial = exc.result
    doc: dict[str, Any] = {
        "diverged": True,
        "cause": str(exc),
        "time_s": float(exc.time_s),
        "samples": 0,
        "scenario": scenario.data,
        "wall_s": wall_s,
    }
    if partial is not None and len(partial.t_s) >= 2:
        partial = partial.with_meta(label=label, diverged=True, diverged_at_s=float(exc.time_s), cause=str(exc))
        scenario.write_run(partial, folder, wall_s, csv=csv)
        written = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        written["diverged"] = {"cause": str(exc), "time_s": float(exc.time_s)}  # its metrics are of a part
        write_text_atomic(folder / "metrics.json", json.dumps(written, indent=1))
        v, e = np.abs(partial.v[-1]), np.abs(partial.e[-1])
        j = int(np.argmax(np.where(np.isfinite(v), v, np.inf)))
        names = partial.joint_names
        doc.update(
            samples=len(partial.t_s),
            last_good_s=float(partial.t_s[-1]),
            fastest_joint={
                "number": j + 1,
                "name": names[j] if j < len(names) else f"j{j + 1}",
                "speed_rad_s": float(v[j]),
                "error_rad": float(e[j]),
            },
        )
    write_text_atomic(folder / "diverged.json", json.dumps(doc, indent=1))
    return doc


def _tuple(x: Any) -> Any:
    return tuple(x) if isinstance(x, list) else x


def _position_step(n: Any) -> float:
    """The position's quantization step: ``quantization``, or an encoder's 2π / (counts per revolution × gear)."""
    if n.counts_per_rev is None:
        return float(n.quantization)
    if n.quantization:
        raise ScenarioError(
            "plant.noise.counts_per_rev: give the resolution once, as counts_per_rev or as quantization, not both",
            key="plant.noise.counts_per_rev",
            value=n.counts_per_rev,
            allowed="counts per revolution, with quantization = 0",
        )
    return float(2.0 * np.pi / (n.counts_per_rev * n.gear_ratio))


def _actuator(a: Any) -> Actuator | None:
    """The plant's :class:`~sensorless_ctrl.plant.Actuator` of a ``[plant.actuator]`` section (None when off)."""
    if not a.enabled:
        return None
    return Actuator(
        _tuple(a.armature_kgm2),
        _tuple(a.time_constant_s),
        a.delay_samples,
        _tuple(a.peak_torque_nm),
        _tuple(a.no_load_speed_rad_s),
        _tuple(a.bandwidth_hz),
        _tuple(a.damping),
        a.computation_delay,
    )


def _flexibility(f: Any) -> Flexibility | None:
    """The plant's :class:`~sensorless_ctrl.plant.Flexibility` of a ``[plant.flexibility]`` section (None when off)."""
    if not f.enabled:
        return None
    return Flexibility(
        _tuple(f.stiffness_nm_rad), _tuple(f.motor_inertia_kgm2), _tuple(f.damping_nms_rad), _tuple(f.backlash_rad)
    )


def _vector3(x: list[float]) -> tuple[float, float, float]:
    a, b, c = x  # three items: checked by the schema
    return (a, b, c)


#: Rough costs for the progress bar's split between IK and simulation [s per sample or step].
_IK_S_PER_SAMPLE = 2e-4
_STEP_S = {"python": 4e-5, "compiled": 3e-6}


def _ik_share(spec: ScenarioFile) -> float:
    """The expected share of a run's wall time spent on its reference's IK (for progress only)."""
    ik = spec.duration_s / spec.reference.dt_ik_s * _IK_S_PER_SAMPLE
    sim = spec.duration_s / spec.h_s * _STEP_S.get(spec.engine, _STEP_S["compiled"])
    return float(ik / (ik + sim)) if ik + sim > 0 else 0.0


def default_parameters(
    robot: Robot,
    law: str,
    payload_kg: float | None = None,
    disturbance_bound_nm: float | Sequence[float] | None = None,
) -> dict[str, tuple[float, ...]]:
    """The model-scaled parameters a scenario file gives the law registered as ``law`` on ``robot``.

    :func:`sensorless_ctrl.gains.scaled_defaults` for the controller or observer of that name:
    the parameters the law declares as model-scaled (``scaled_defaults``), designed for the arm's
    default path, the payload (default: none, which the gains size for 0.5 kg) and the
    disturbance bound (default: none). Empty on the Catalyst, for a law with no scaled
    parameters, or when the default path cannot be built on this arm.

    Raises:
        UnknownNameError: No controller or observer is registered as ``law``.
    """
    cls: type[Controller] | type[Observer] = CONTROLLERS.get(law) if law in CONTROLLERS.names() else OBSERVERS.get(law)
    return scaled_defaults(robot, cls, 0.0 if payload_kg is None else float(payload_kg), disturbance_bound_nm)


#: Robots the scenarios of this process have scored runs on (robots are never modified: sharing is safe).
_ROBOTS: dict[str, Any] = {}


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: The file is missing, is not TOML, or has a bad key or value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} does not exist{_renamed(path)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc}") from None
    return _parse_scenario(text, str(path))


#: The bundled scenarios' former names: ``paper_*`` were the gentle examples, ``repro_*`` the paper's geometry.
_FORMER = re.compile(r"^(paper|repro)_(circle|rose)_(super_twisting|do_ctc)\.toml$")


def _renamed(path: Path) -> str:
    """The hint for a former name of a bundled scenario ('' for any other file)."""
    match = _FORMER.match(path.name)
    if not match:
        return ""
    kind, rest = match.group(1), f"{match.group(2)}_{match.group(3)}.toml"
    new = f"gentle_{rest}" if kind == "paper" else f"paper_geometry_{rest}"
    what = "the gentle example" if kind == "paper" else "the paper's geometry"
    return (
        f": the bundled scenarios were renamed for what they are, and {path.name} ({what}) is now {new} "
        f"(gentle_*.toml: gentle example paths; paper_geometry_*.toml: the paper's geometry), in {PAPER_SCENARIO_DIR}"
    )


def _is_path(name: str) -> bool:
    """Whether a robot name is a file path (a URDF), not a bundled or example-robot-data name."""
    return name.lower().endswith(".urdf") or "/" in name or "\\" in name


def resolve_paths(raw: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The file's contents with every relative path in it made absolute against ``folder``, the file's own.

    The paths of a scenario are the robot's URDF (``robot.name``, when it is a path), the laws'
    model (``robot.model``) and the plugins; stored resolved, a result later finds its robot from any directory.
    """
    out = dict(raw)
    robot = out.get("robot")
    for key in ("name", "model"):  # the robot's URDF and the laws' model's
        if isinstance(robot, dict) and isinstance(robot.get(key), str) and robot[key] and _is_path(robot[key]):
            name = Path(robot[key]).expanduser()
            if not name.is_absolute():
                robot = out["robot"] = {**robot, key: str((folder / name).resolve())}
    plugins = out.get("plugins")
    if isinstance(plugins, list):
        out["plugins"] = [_resolve_plugin(p, folder) for p in plugins]
    return out


def _resolve_plugin(entry: Any, folder: Path) -> Any:
    if not isinstance(entry, str) or not entry.endswith(".py"):
        return entry  # a module name (or a bad value, which validation reports)
    path = Path(entry).expanduser()
    return str(path if path.is_absolute() else (folder / path).resolve())


@functools.lru_cache(maxsize=256)
def _parse_scenario(text: str, source: str) -> Scenario:
    """The scenario of a file's text (parsed once per process and text: a study reads its files often)."""
    path = Path(source)
    text = text.removeprefix("\ufeff")  # a byte-order mark some editors write: not part of the TOML
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{str(path)!r} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(
            f"{str(path)!r} nests arrays or tables too deeply to read (a scenario needs a few levels)"
        ) from None
    raw = resolve_paths(raw, path.parent)
    try:
        scenario = Scenario.from_dict(raw, source=str(path))
    except ScenarioError as exc:  # say which file: a sweep or a benchmark reads several
        raise ScenarioError(f"{path}: {exc}", key=exc.key, value=exc.value, allowed=exc.allowed) from exc
    except RecursionError:
        raise ScenarioError(
            f"{str(path)!r} nests arrays or tables too deeply (a scenario needs a few levels)"
        ) from None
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


def gentle_scenarios() -> list[Path]:
    """The gentle example scenario files (gentle paths, not the paper's geometry): both paths × both controllers."""
    return sorted(PAPER_SCENARIO_DIR.glob("gentle_*.toml"))


def paper_geometry_scenarios() -> list[Path]:
    """The scenario files on the paper's geometry (the study's): both paths × both controllers."""
    return sorted(PAPER_SCENARIO_DIR.glob("paper_geometry_*.toml"))
