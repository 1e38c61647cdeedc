"""The scenario file's schema: typed pydantic models, their JSON Schema, and their errors in the file's terms.

Built on pydantic v2 rather than msgspec: a scenario is validated once per run, so speed does
not matter, while pydantic's structured errors (type, location, input and limit of every
failure) let the messages name the file's keys exactly, and its JSON Schema generation carries
every field's description, default and range to editors.

Every model forbids unknown keys and is strict: TOML's integers are accepted where numbers are
expected, nothing else is converted (``"10"`` is not a duration, ``1`` is not ``true``).
Defaults are read from the classes that use them (:class:`~sensorless_ctrl.plant.Sinusoid`,
:class:`~sensorless_ctrl.references.ik.IKOptions`, :func:`~sensorless_ctrl.metrics.compute_metrics`,
…), so the file and the API cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal, get_args, get_origin

import annotated_types
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError
from pydantic.fields import FieldInfo
from pydantic.json_schema import GenerateJsonSchema, JsonSchemaValue
from pydantic_core import ErrorDetails, core_schema

from sensorless_ctrl.engine.select import EngineName
from sensorless_ctrl.errors import ScenarioError
from sensorless_ctrl.gains import DEFAULT_INITIAL_ERROR_RAD
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.plant import Actuator, Flexibility, Friction, MeasurementNoise, PayloadProfile, Pulse, Sinusoid
from sensorless_ctrl.references.defaults import PathKind, make_reference
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.references.unwind import Unwinding
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.simulate import simulate

__all__ = [
    "EXPLICIT_SECTIONS",
    "SCHEMA_ID",
    "KeyDoc",
    "ScenarioFile",
    "default_of",
    "describe_keys",
    "json_schema",
    "json_schema_text",
    "scenario_error",
    "validate",
]

#: The tables a scenario file must state, each with its ``name`` (defaults apply only inside them).
EXPLICIT_SECTIONS = ("robot", "observer", "controller")

#: The schema's identifier (``$id``): the file name the documentation publishes it under.
SCHEMA_ID = "scenario.schema.json"


def default_of(owner: Callable[..., Any] | type, name: str) -> Any:
    """The default of ``owner``'s field or parameter ``name`` (tuples become lists, as TOML writes them).

    Raises:
        LookupError: ``owner`` has no such field, or it has no default.
    """
    value: Any = inspect.Parameter.empty
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                value = f.default if f.default is not dataclasses.MISSING else inspect.Parameter.empty
    else:
        parameter = inspect.signature(owner).parameters.get(name)
        if parameter is not None:
            value = parameter.default
    if value is inspect.Parameter.empty:
        raise LookupError(f"{getattr(owner, '__name__', owner)} has no default for {name!r}")
    return list(value) if isinstance(value, tuple) else value


def _shape(value: Any) -> str:
    return "list" if isinstance(value, list) else "number"


# Numbers are finite; TOML's integers are accepted (strict mode's only conversion).
Number = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vector3 = Annotated[list[Number], Field(min_length=3, max_length=3)]
JointNumber = Annotated[int, Field(ge=1)]
#: One value for every joint, or a list (its length is checked against the robot when built).
NumberOrList = Annotated[
    Annotated[Number, Tag("number")] | Annotated[list[Number], Field(min_length=1), Tag("list")], Discriminator(_shape)
]
PositiveOrList = Annotated[
    Annotated[Positive, Tag("number")] | Annotated[list[Positive], Field(min_length=1), Tag("list")],
    Discriminator(_shape),
]
NonNegativeOrList = Annotated[
    Annotated[NonNegative, Tag("number")] | Annotated[list[NonNegative], Field(min_length=1), Tag("list")],
    Discriminator(_shape),
]
#: A stiffness: > 0, or inf (a rigid joint); NaN is refused.
Stiffness = Annotated[float, Field(gt=0, allow_inf_nan=True)]
StiffnessOrList = Annotated[
    Annotated[Stiffness, Tag("number")] | Annotated[list[Stiffness], Field(min_length=1), Tag("list")],
    Discriminator(_shape),
]
_TAGS = ("number", "list")


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, use_attribute_docstrings=False)


class RobotSection(_Table):
    """``[robot]``: the arm."""

    name: str = Field(
        default_of(load_robot, "name_or_path"),
        description="A robot of example-robot-data (e.g. 'ur5', 'panda'), 'catalyst5', or a URDF file's path.",
    )
    tool_frame: str = Field("", description="The tool's frame ('': the robot's default tool frame).")
    model: str = Field(
        "",
        description="The laws' model: a URDF of the same arm whose inertias the observer and controller use instead "
        "of the robot's, e.g. an identified one ('': the robot's; the plant always is the robot).",
    )
    model_armature_kgm2: NonNegativeOrList | None = Field(
        None,
        description="The laws' model's armature per joint [kg·m²], with model (none: the actuator section's "
        "model_knows_armature decides).",
    )


class Payload(_Table):
    """``[plant.payload]``: a point mass at the tool frame, switched at given times."""

    times_s: list[Number] = Field(
        default_of(PayloadProfile, "times_s"), description="Switch times [s], increasing, the first 0."
    )
    masses_kg: list[NonNegative] = Field(
        default_of(PayloadProfile, "masses_kg"), description="Mass from each switch time on [kg]."
    )


class FrictionSection(_Table):
    """``[plant.friction]``: viscous and smoothed Coulomb friction of the true plant."""

    enabled: bool = Field(False, description="Whether the plant has friction.")
    viscous: NonNegativeOrList = Field(
        default_of(Friction, "viscous"), description="Viscous coefficient per joint [N·m·s/rad], or one for all."
    )
    coulomb_nm: NonNegativeOrList = Field(
        default_of(Friction, "coulomb_nm"), description="Coulomb torque per joint [N·m], or one for all."
    )
    smoothing_rad_s: Number = Field(
        default_of(Friction, "smoothing_rad_s"),
        gt=0,
        description="Speed over which Coulomb friction rises (tanh) [rad/s].",
    )
    static_nm: NonNegativeOrList | None = Field(
        None, description="Stribeck: the breakaway torque per joint [N·m] (none: no Stribeck term)."
    )
    stribeck_rad_s: PositiveOrList | None = Field(
        None, description="Stribeck: the speed over which friction falls from static_nm to coulomb_nm [rad/s]."
    )
    bristle_stiffness_nm_rad: PositiveOrList | None = Field(
        None, description="LuGre: the bristles' stiffness σ0 per joint [N·m/rad] (none: a static model)."
    )
    bristle_damping_nms_rad: NonNegativeOrList = Field(
        default_of(Friction, "bristle_damping_nms_rad"),
        description="LuGre: the bristles' damping σ1 per joint [N·m·s/rad].",
    )


class ActuatorSection(_Table):
    """``[plant.actuator]``: the drive between the law's torque and the link's (off: an ideal torque source)."""

    enabled: bool = Field(False, description="Whether the plant has the drive below.")
    armature_kgm2: NonNegativeOrList = Field(
        default_of(Actuator, "armature_kgm2"),
        description="Rotor inertia through the gear (N² J_m) per joint [kg·m²], added to M's diagonal.",
    )
    time_constant_s: NonNegativeOrList = Field(
        default_of(Actuator, "time_constant_s"),
        description="Torque loop as a first-order lag: its time constant per joint [s] (0: no lag).",
    )
    bandwidth_hz: NonNegativeOrList = Field(
        default_of(Actuator, "bandwidth_hz"),
        description="Torque loop as a second-order one instead: its natural frequency per joint [Hz] (0: none).",
    )
    damping: PositiveOrList = Field(
        default_of(Actuator, "damping"), description="The second-order loop's damping ratio per joint."
    )
    delay_samples: int = Field(
        default_of(Actuator, "delay_samples"),
        ge=0,
        strict=True,
        description="Transport delay: the command of sample k is applied from sample k + d (whole samples).",
    )
    peak_torque_nm: PositiveOrList | None = Field(
        None, description="Torque-speed limit: the motor's peak torque at the link per joint [N·m] (none: no limit)."
    )
    no_load_speed_rad_s: PositiveOrList | None = Field(
        None, description="Torque-speed limit: the speed at which the torque falls to zero per joint [rad/s]."
    )
    computation_delay: Number = Field(
        default_of(Actuator, "computation_delay"),
        ge=0,
        lt=1,
        description="A further delay of this fraction of a sample (a whole number of plant steps h_s).",
    )
    model_knows_armature: bool = Field(
        False,
        description="Whether the laws' model has the armature, or a flexible joint's motor inertia "
        "(by default they do not know it).",
    )


class FlexibilitySection(_Table):
    """``[plant.flexibility]``: Spong's flexible joints, motor and link coupled by a spring and a damper."""

    enabled: bool = Field(False, description="Whether the joints are flexible.")
    stiffness_nm_rad: StiffnessOrList = Field(
        1e4, description="The joint's stiffness K per joint [N·m/rad] (inf: rigid, its motor inertia an armature)."
    )
    motor_inertia_kgm2: PositiveOrList = Field(
        0.1, description="The motor's inertia through the gear B = N² J_m per joint [kg·m²]."
    )
    damping_nms_rad: NonNegativeOrList = Field(
        default_of(Flexibility, "damping_nms_rad"), description="The joint's damping D per joint [N·m·s/rad]."
    )
    backlash_rad: NonNegativeOrList = Field(
        default_of(Flexibility, "backlash_rad"),
        description="Half the width of the spring's dead zone per joint [rad] (0: no backlash).",
    )


class Noise(_Table):
    """A measurement's noise: uniform in ±amplitude or Gaussian of that standard deviation, then quantized."""

    kind: Literal["uniform", "gaussian"] = Field(
        default_of(MeasurementNoise, "kind"), description="The noise's distribution."
    )
    amplitude: Number = Field(
        default_of(MeasurementNoise, "amplitude"), ge=0, description="Bound (uniform) or standard deviation (gaussian)."
    )
    quantization: Number = Field(
        default_of(MeasurementNoise, "quantization"), ge=0, description="Quantization step (0: none)."
    )


class PositionNoise(Noise):
    """``[plant.noise]``: the position measurement's noise, and its resolution as a step or an encoder's counts."""

    counts_per_rev: int | None = Field(
        None,
        gt=0,
        strict=True,
        description="An encoder's counts per revolution: the quantization step is 2π / (counts_per_rev × gear_ratio) "
        "(instead of quantization; none: the step is quantization).",
    )
    gear_ratio: Number = Field(
        1.0, gt=0, description="The gear between the encoder and the link (1: on the link side; N: on the motor)."
    )
    delay_samples: int = Field(
        default_of(MeasurementNoise, "delay_samples"),
        ge=0,
        strict=True,
        description="Measurement delay: the reading of sample k is the position of sample k - d (whole samples).",
    )


class DisturbanceSection(_Table):
    """``[[plant.disturbance]]``: one term of the joint torque disturbance (they add up)."""

    kind: Literal["sinusoid", "pulse", "step"] = Field(description="The term's shape.")
    joints: list[JointNumber] = Field(min_length=1, description="Joints it acts on, numbered from 1.")
    amplitude_nm: NumberOrList = Field(description="Amplitude [N·m]: one, or one per listed joint.")
    frequency_hz: Number = Field(default_of(Sinusoid, "frequency_hz"), gt=0, description="Sinusoid: frequency [Hz].")
    phase_rad: Number = Field(default_of(Sinusoid, "phase_rad"), description="Sinusoid: phase [rad].")
    start_s: Number = Field(default_of(Pulse, "start_s"), ge=0, description="Pulse or step: start time [s].")
    width_s: Number = Field(default_of(Pulse, "width_s"), gt=0, description="Pulse: width [s].")


class PlantSection(_Table):
    """``[plant]``: the true robot the controller does not know exactly."""

    mass_factors: PositiveOrList = Field(
        1.0, description="Link masses of the plant = the model's times these: one, or one per joint."
    )
    saturate: bool = Field(False, description="Whether torques are clipped to the robot's effort limits.")
    payload: Payload = Field(default_factory=Payload)
    friction: FrictionSection = Field(default_factory=FrictionSection)
    actuator: ActuatorSection = Field(default_factory=ActuatorSection)
    flexibility: FlexibilitySection = Field(default_factory=FlexibilitySection)
    noise: PositionNoise = Field(
        default_factory=PositionNoise, description="Noise of the position measurement [rad or m]."
    )
    velocity_sensor: Noise = Field(
        default_factory=Noise, description="Noise of the velocity sensor, read only by the 'velocity_sensor' observer."
    )
    disturbance: list[DisturbanceSection] = Field(default_factory=list, description="Torque disturbance terms.")


class Initial(_Table):
    """``[initial]``: the plant's initial state (at rest)."""

    offset_rad: NumberOrList = Field(
        DEFAULT_INITIAL_ERROR_RAD,
        description="Offset from the reference's start, per joint (one, or one per joint); "
        "an offset that would leave the limits is applied with the other sign.",
    )


class ReferenceSection(_Table):
    """``[reference]``: the task-space path and the IK that turns it into joint references.

    Keys left out take the robot's default path (the paper's on the Catalyst).
    """

    path: PathKind = Field(default_of(make_reference, "kind"), description="The path's kind.")
    center: Vector3 | None = Field(None, description="Circle or rose: center [m], in the base frame.")
    radius: Number | None = Field(None, gt=0, description="Circle: radius [m].")
    amplitude: Number | None = Field(None, gt=0, description="Rose: petal length [m].")
    plane_normal: Vector3 | None = Field(None, description="Circle or rose: normal of the path's plane.")
    plane_x: Vector3 | None = Field(None, description="Circle or rose: the plane's x direction (angle 0).")
    start: Vector3 | None = Field(None, description="Segment: start point [m].")
    end: Vector3 | None = Field(None, description="Segment: end point [m].")
    period_s: Number | None = Field(None, gt=0, description="Time of one lap [s].")
    ramp_s: Number | None = Field(None, gt=0, description="Time to reach full speed from rest [s].")
    laps: Number | None = Field(
        None, gt=0, description="Laps after which the path slows down and stops at rest (none: keep going)."
    )
    tool_axis: Vector3 | None = Field(None, description="Direction the tool's z axis points to (none: the default).")
    free_tool_axis: bool = Field(False, description="Leave the tool's axis free.")
    posture: list[Number] | None = Field(None, description="Rest posture the IK keeps near, in joint coordinates.")
    margin_rad: Number = Field(
        default_of(IKOptions, "margin_rad"), ge=0, description="Distance kept from every joint limit [rad or m]."
    )
    dt_ik_s: Number = Field(
        default_of(TaskSpaceReference, "dt_ik_s"), gt=0, description="Time between IK samples [s] (splined between)."
    )
    unwind_joints: list[JointNumber] = Field(
        default_factory=list,
        description="Joints (from 1) that turn through more than their range and are unwound inside their limits.",
    )
    unwind_limit_fraction: Number = Field(
        default_of(Unwinding, "limit_fraction"),
        gt=0,
        le=1,
        description="Share of the speed and acceleration limits an unwinding may use.",
    )
    posture_amplitude: list[Number] | None = Field(
        None,
        description="Per joint [rad]: the IK's posture target moves as posture + A sin φ(t), moving the joints "
        "the tool leaves free (none: a fixed posture).",
    )


class PartSection(_Table):
    """An observer or a controller: a registered name and its constructor's parameters."""

    name: str = Field(description="The registered name (see `sensorless-ctrl list`).")
    params: dict[str, Any] = Field(
        default_factory=dict, description="Constructor parameters; the ones left out take the defaults."
    )


class ObserverSection(PartSection):
    """``[observer]``: the velocity estimator."""

    name: str = Field("levant", description="The registered observer's name (see `sensorless-ctrl list`).")


class ControllerSection(PartSection):
    """``[controller]``: the control law."""

    name: str = Field("super_twisting", description="The registered controller's name (see `sensorless-ctrl list`).")


class MetricsSection(_Table):
    """``[metrics]``: how the run is scored."""

    band_rad: Number = Field(
        default_of(compute_metrics, "band_rad"), gt=0, description="Convergence band of the joint errors [rad]."
    )
    t_settle_s: Number = Field(
        default_of(compute_metrics, "t_settle_s"), ge=0, description="Start of the 'after convergence' window [s]."
    )


class ScenarioFile(_Table):
    """A scenario file: one run, completely described."""

    model_config = ConfigDict(title="sensorless_ctrl scenario")

    name: str = Field("scenario", description="The scenario's name, used in labels and folders.")
    description: str = Field("", description="Free text.")
    plugins: list[str] = Field(
        default_factory=list,
        description="Modules that register laws, imported before the laws are looked up: .py files "
        "(relative to the scenario file's folder) or module names.",
    )
    duration_s: Number = Field(default_of(make_reference, "duration_s"), gt=0, description="Simulated time [s].")
    h_s: Number = Field(default_of(simulate, "h_s"), gt=0, description="RK4 step of the plant [s].")
    Ts_s: Number = Field(1e-4, gt=0, description="Sample time of controller and observer [s], a multiple of h_s.")
    seed: int = Field(default_of(simulate, "seed"), ge=0, description="Seed of the measurement noise.")
    engine: EngineName = Field(
        "python",
        description="The loop that runs it: 'auto' is compiled when every part compiles, else Python (saying why).",
    )
    robot: RobotSection = Field(default_factory=RobotSection)
    plant: PlantSection = Field(default_factory=PlantSection)
    initial: Initial = Field(default_factory=Initial)
    reference: ReferenceSection = Field(default_factory=ReferenceSection)
    observer: ObserverSection = Field(default_factory=ObserverSection)
    controller: ControllerSection = Field(default_factory=ControllerSection)
    metrics: MetricsSection = Field(default_factory=MetricsSection)


class _FileSchema(GenerateJsonSchema):
    """JSON Schema of what a TOML file can hold: an optional key is left out, never null (TOML has no null)."""

    def nullable_schema(self, schema: core_schema.NullableSchema) -> JsonSchemaValue:
        return self.generate_inner(schema["schema"])

    def default_schema(self, schema: core_schema.WithDefaultSchema) -> JsonSchemaValue:
        out = super().default_schema(schema)
        if out.get("default", 0) is None:
            del out["default"]
        return out


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, for editors and other validators.

    Stricter than :func:`validate` in one way, as :func:`~sensorless_ctrl.scenario.load_scenario`
    is: a file must name its robot, observer and controller (:data:`EXPLICIT_SECTIONS`). Looser
    in two that JSON cannot express: it does not refuse NaN or infinite numbers, and it takes
    ``2.0`` as an integer.
    """
    schema = ScenarioFile.model_json_schema(schema_generator=_FileSchema)
    schema["required"] = list(EXPLICIT_SECTIONS)
    for section in EXPLICIT_SECTIONS:
        ref = schema["properties"][section]["$ref"].rsplit("/", 1)[-1]
        schema["$defs"][ref]["required"] = ["name"]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID, **schema}


def json_schema_text() -> str:
    """:func:`json_schema` as the text of a file (sorted keys, 2-space indent, a final newline)."""
    return json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"


@dataclasses.dataclass(frozen=True)
class KeyDoc:
    """One key of the scenario file, for documentation.

    Attributes:
        key: Its full path; an array of tables' items are written ``[[...]]``.
        takes: What it takes, in words ("a finite number", "a list of numbers", ...).
        default: Its default as TOML would write it ("" if required, "—" if the robot's default applies).
        allowed: Its range or choices ("" if any value of its type).
        description: What it means.
    """

    key: str
    takes: str
    default: str
    allowed: str
    description: str


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{}" if not value else "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    return repr(value)


def describe_keys(model: type[BaseModel] = ScenarioFile, prefix: str = "") -> list[KeyDoc]:
    """Every key of the scenario file (or of one of its tables), in the file's order, tables expanded."""
    rows: list[KeyDoc] = []
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        inner = _unwrap(info.annotation)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            rows += describe_keys(inner, key + ".")
            continue
        item = _unwrap(get_args(inner)[0]) if get_origin(inner) is list else None
        if isinstance(item, type) and issubclass(item, BaseModel):
            rows += describe_keys(item, f"[[{key}]].")
            continue
        if info.is_required():
            default = ""
        elif info.default_factory is not None:
            # pydantic types a factory as taking the validated data or nothing; every one here takes nothing.
            default = _toml(info.default_factory())  # type: ignore[call-arg]
        else:
            default = "—" if info.default is None else _toml(info.default)
        constraints = [*info.metadata, *_constraints(info.annotation, [])]
        allowed = _bounds(constraints)
        if get_origin(inner) is Literal:
            allowed = ", ".join(json.dumps(a) for a in get_args(inner))
        lengths = sorted({c.min_length for c in constraints if isinstance(c, annotated_types.MinLen)})
        if lengths == [3] and any(isinstance(c, annotated_types.MaxLen) for c in constraints):
            allowed = "3 items"
        takes = "a string" if get_origin(inner) is Literal else _expected(info, key)
        rows.append(KeyDoc(key, takes, default, allowed, info.description or ""))
    return rows


def _drop_none(raw: Any) -> Any:
    """TOML has no null; from Python, a None value means "the default"."""
    if isinstance(raw, dict):
        return {k: _drop_none(v) for k, v in raw.items() if v is not None}
    if isinstance(raw, list):
        return [_drop_none(v) for v in raw]
    return raw


def validate(raw: Any) -> ScenarioFile:
    """Validate a scenario's content (as read from TOML).

    Raises:
        ScenarioError: The first problem, named by its key's full path, with the value and what
            is allowed (later problems are listed after it); the pydantic error is its cause.
    """
    if not isinstance(raw, dict):
        raise ScenarioError(f"the file = {raw!r}: expected a table", key="", value=raw)
    try:
        return ScenarioFile.model_validate(_drop_none(raw))
    except ValidationError as exc:
        raise scenario_error(exc, raw) from exc


# ------------------------------------------------------------------ errors
def _path(loc: Sequence[str | int]) -> str:
    """A key as the file's user writes it for ``--vary``: dotted, a list's element by its number from 1.

    ``("plant", "disturbance", 0, "joints")`` is ``plant.disturbance.1.joints``, as joints are numbered.
    """
    out = ""
    for part in loc:
        name = str(part + 1) if isinstance(part, int) else part
        out += f".{name}" if out else name
    return out


def _lookup(raw: Any, loc: Sequence[str | int]) -> Any:
    node = raw
    for part in loc:
        node = node[part]
    return node


def _field(loc: Sequence[str | int]) -> tuple[type[BaseModel], FieldInfo | None, int]:
    """The model holding the field at ``loc``, the field (None past the models) and how many loc items name it."""
    model: type[BaseModel] = ScenarioFile
    depth = 0
    info: FieldInfo | None = None
    while depth < len(loc):
        part = loc[depth]
        if not isinstance(part, str) or part not in model.model_fields:
            return model, None, depth
        info = model.model_fields[part]
        depth += 1
        inner = _unwrap(info.annotation)
        if get_origin(inner) is list and depth < len(loc) and isinstance(loc[depth], int):
            item = _unwrap(get_args(inner)[0])
            if isinstance(item, type) and issubclass(item, BaseModel):
                model, depth = item, depth + 1
                continue
        if isinstance(inner, type) and issubclass(inner, BaseModel) and depth < len(loc):
            model = inner
            continue
        return model, info, depth
    return model, info, depth


def _table(loc: Sequence[str | int]) -> type[BaseModel]:
    """The model of the table at ``loc`` (the file itself for an empty ``loc``)."""
    if not loc:
        return ScenarioFile
    model, info, depth = _field(loc)
    if info is None or depth < len(loc) or isinstance(loc[-1], int):
        return model  # past the models, or an item of a list of tables: the model reached
    inner = _unwrap(info.annotation)
    return inner if isinstance(inner, type) and issubclass(inner, BaseModel) else model


def _unwrap(annotation: Any) -> Any:
    """``X | None`` → X; ``Annotated[X, ...]`` → X."""
    while True:
        if get_origin(annotation) is Annotated:
            annotation = get_args(annotation)[0]
            continue
        args = [a for a in get_args(annotation) if a is not type(None)]
        if type(None) in get_args(annotation) and len(args) == 1:
            annotation = args[0]
            continue
        return annotation


def _expected(info: FieldInfo, where: str) -> str:
    """What a field takes, in the file's words."""
    annotation = _unwrap(info.annotation)
    if get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(annotation))
    branches = {_unwrap(a) for a in get_args(annotation)} if get_origin(annotation) is not list else set()
    if float in branches and any(get_origin(b) is list for b in branches):
        return "a number or a non-empty list of numbers"
    if get_origin(annotation) is list:
        item = _unwrap(get_args(annotation)[0])
        if isinstance(item, type) and issubclass(item, BaseModel):
            return f"an array of tables ([[{where}]])"
        words = {int: "a list of integers", str: "a list of strings", bool: "a list of true/false values"}
        return words.get(item, "a list of numbers")
    if (isinstance(annotation, type) and issubclass(annotation, BaseModel)) or get_origin(annotation) is dict:
        return "a table"
    return {float: "a finite number", int: "an integer", str: "a string", bool: "true or false"}.get(
        annotation, str(annotation)
    )


_LIMITS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")
_BOUNDS = (
    (annotated_types.Gt, "gt", ">"),
    (annotated_types.Ge, "ge", ">="),
    (annotated_types.Lt, "lt", "<"),
    (annotated_types.Le, "le", "<="),
)


def _constraints(annotation: Any, found: list[Any]) -> list[Any]:
    """Every constraint object (annotated-types' Gt, MinLen, ...) in an annotation, items' ones included."""
    if get_origin(annotation) is Annotated:
        for item in getattr(annotation, "__metadata__", ()):
            found.extend(item.metadata if isinstance(item, FieldInfo) else [item])
    for arg in get_args(annotation):
        if not isinstance(arg, str | int | float):
            _constraints(arg, found)
    return found


def _bounds(constraints: Sequence[Any]) -> str:
    parts = []
    for cls, attr, op in _BOUNDS:
        for c in constraints:
            if isinstance(c, cls):
                parts.append(f"{op} {_number(getattr(c, attr))}")
    return " and ".join(dict.fromkeys(parts))


def _allowed(error: ErrorDetails, info: FieldInfo, in_list: bool) -> str:
    ctx = error.get("ctx", {})
    kind = error["type"]
    constraints = [*info.metadata, *_constraints(info.annotation, [])]
    if kind in _LIMITS:
        item = _unwrap(info.annotation)
        noun = "values" if in_list else ("an integer" if item is int else _noun(info.description or ""))
        own = info.metadata if not in_list else _constraints(info.annotation, [])
        allowed = f"{noun} {_bounds(own) or _bounds(constraints)}"
    elif kind == "literal_error":
        allowed = str(ctx.get("expected", ""))
    elif kind in ("too_short", "too_long"):
        low = max([c.min_length for c in constraints if isinstance(c, annotated_types.MinLen)], default=0)
        high = min([c.max_length for c in constraints if isinstance(c, annotated_types.MaxLen)], default=None)
        if low == high:
            allowed = f"exactly {low} items"
        elif kind == "too_short":
            allowed = f"at least {low} items" if low > 1 else "a non-empty list"
        else:
            allowed = f"at most {high} items"
    else:
        allowed = error["msg"]
    return f"{allowed} ({_phrase(info.description)})" if info.description else allowed


#: What a number is called, by its unit.
_NOUNS = {"s": "a duration", "m": "a length", "rad": "an angle", "kg": "a mass", "Hz": "a frequency"}


def _noun(description: str) -> str:
    """The noun for a number: "a duration" if its description gives the unit [s], and so on; else "a number"."""
    unit = re.search(r"\[([^\]]+)\]", description)
    return _NOUNS.get(unit.group(1), "a number") if unit else "a number"


def _phrase(description: str) -> str:
    """A field's description as a parenthesis: "Simulated time [s]." → "simulated time [s]"."""
    text = description.rstrip(".")
    return text[0].lower() + text[1:] if len(text) > 1 and text[1].islower() else text


def _number(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _message(error: ErrorDetails, raw: Any) -> tuple[str, str, Any, str]:
    """(message, key path, value, allowed) of one pydantic error."""
    loc = [p for p in error["loc"] if p not in _TAGS]
    kind = error["type"]
    if kind == "extra_forbidden":
        model = _table(loc[:-1])
        parent = _path(loc[:-1])
        allowed = ", ".join(sorted(model.model_fields))
        where = _path(loc)
        return (
            f"unknown key {where!r}; allowed keys{' in ' + parent if parent else ''}: {allowed}",
            where,
            None,
            allowed,
        )
    model, info, depth = _field(loc)
    where = _path(loc[:depth]) if info is not None else _path(loc)
    if kind == "missing":
        return f"missing key {where!r}", where, None, ""
    if info is None:
        return f"{where}: {error['msg']}", where, error.get("input"), ""
    value = _lookup(raw, loc[:depth])
    expected = _expected(info, where)
    if kind == "literal_error" and not isinstance(value, str):
        kind = "string_type"
    if (
        kind in _LIMITS
        or kind == "literal_error"
        or (kind in ("too_short", "too_long") and "number or" not in expected)
    ):
        allowed = _allowed(error, info, depth < len(loc))
        return f"{where} = {value!r} is out of range: allowed is {allowed}", where, value, allowed
    return f"{where} = {value!r}: expected {expected}", where, value, expected


def scenario_error(exc: ValidationError, raw: Any) -> ScenarioError:
    """A :class:`ScenarioError` in the file's terms for a pydantic ``ValidationError`` of :class:`ScenarioFile`."""
    messages: list[tuple[str, str, Any, str]] = []
    seen: set[str] = set()
    for error in exc.errors():
        try:
            message = _message(error, raw)
        except (KeyError, IndexError, TypeError):  # a location this translation does not know: pydantic's words
            where = _path([p for p in error["loc"] if p not in _TAGS])
            message = (f"{where}: {error['msg']}", where, error.get("input"), "")
        if message[0] not in seen:  # a list's items can repeat one message
            seen.add(message[0])
            messages.append(message)
    first, key, value, allowed = messages[0]
    shown = messages[1:MAX_MESSAGES]
    more = "".join(f"\n  and: {_short(m[0])}" for m in shown)
    if len(messages) > MAX_MESSAGES:
        more += f"\n  and {len(messages) - MAX_MESSAGES} more problems of the same file (fix these first)"
    return ScenarioError(_short(first) + more, key=key, value=value, allowed=allowed)


#: The problems of one file a message lists (a file of thousands of unknown keys says how many more).
MAX_MESSAGES = 10


def _short(message: str, limit: int = 400) -> str:
    """One problem's line, cut at ``limit`` characters (a value of megabytes is not printed whole)."""
    return message if len(message) <= limit else message[: limit - 25] + f" … ({len(message)} characters)"
