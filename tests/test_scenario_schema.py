"""The typed scenario schema: its errors, its defaults, and its JSON Schema checked by a second validator.

The JSON Schema is exported from the same pydantic models that validate files; ``jsonschema``
(an independent implementation of JSON Schema) must then accept and refuse the same files as
the package does, except where JSON cannot express a rule (NaN and infinities, ``2.0`` as an
integer).
"""

from __future__ import annotations

import copy
import math
import pickle
import tomllib
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from sensorless_ctrl import plant as plant_mod
from sensorless_ctrl.errors import ScenarioError
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.references.ik import IKOptions
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.scenario_schema import (
    EXPLICIT_SECTIONS,
    ScenarioFile,
    default_of,
    describe_keys,
    json_schema,
    json_schema_text,
    validate,
)
from tests.test_fuzz_scenarios import ASSIGNMENT, SWAPS, TEXTS, _assignments

DOCS = Path(__file__).resolve().parents[1] / "docs"
SOURCES = sorted(PAPER_SCENARIO_DIR.glob("*.toml"))
VALIDATOR = jsonschema.Draft202012Validator(json_schema())


def _raw(name: str = "gentle_circle_super_twisting.toml") -> dict[str, Any]:
    return tomllib.loads((PAPER_SCENARIO_DIR / name).read_text(encoding="utf-8"))


def test_published_schema_and_page_are_current():
    assert (DOCS / "scenario.schema.json").read_text(encoding="utf-8") == json_schema_text(), (
        "docs/scenario.schema.json is stale: run python docs/gen_scenario.py"
    )
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen_scenario", DOCS / "gen_scenario.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert (DOCS / "scenario.md").read_text(encoding="utf-8") == gen.page(), (
        "docs/scenario.md is stale: run python docs/gen_scenario.py"
    )


def test_schema_is_valid_json_schema_and_documents_every_key():
    jsonschema.Draft202012Validator.check_schema(json_schema())
    keys = {row.key for row in describe_keys()}
    page = (DOCS / "scenario.md").read_text(encoding="utf-8")
    for row in describe_keys():
        assert row.description, f"{row.key} has no description"
        assert f"| `{row.key.rsplit('.', 1)[-1]}` |" in page
    assert "plant.payload.masses_kg" in keys and "[[plant.disturbance]].width_s" in keys


@pytest.mark.parametrize("source", SOURCES, ids=[p.name for p in SOURCES])
def test_every_shipped_file_passes_the_json_schema(source):
    raw = tomllib.loads(source.read_text(encoding="utf-8"))
    assert [e.message for e in VALIDATOR.iter_errors(raw)] == []


#: Bad contents (changes to a shipped file): dotted key → value, and the key path the message must name.
BAD = [
    ({"sed": 1}, "sed"),
    ({"duration_s": "10"}, "duration_s"),
    ({"duration_s": 0.0}, "duration_s"),
    ({"duration_s": True}, "duration_s"),
    ({"h_s": -1e-4}, "h_s"),
    ({"seed": 1.5}, "seed"),
    ({"seed": -3}, "seed"),
    ({"engine": "gpu"}, "engine"),
    ({"robot": 3}, "robot"),
    ({"robot.name": 5}, "robot.name"),
    ({"robot.colour": "red"}, "robot.colour"),
    ({"plant.saturate": "false"}, "plant.saturate"),
    ({"plant.saturate": 1}, "plant.saturate"),
    ({"plant.mass_factors": []}, "plant.mass_factors"),
    ({"plant.mass_factors": [1.0, -1.0]}, "plant.mass_factors"),
    ({"plant.mass_factors": "heavy"}, "plant.mass_factors"),
    ({"plant.payload.times_s": 0.0}, "plant.payload.times_s"),
    ({"plant.payload.masses_kg": [0.0, -0.5]}, "plant.payload.masses_kg"),
    ({"plant.payload.masses_kg": ["a"]}, "plant.payload.masses_kg"),
    ({"plant.friction.viscous": -0.1}, "plant.friction.viscous"),
    ({"plant.friction.smoothing_rad_s": 0.0}, "plant.friction.smoothing_rad_s"),
    ({"plant.noise.kind": "pink"}, "plant.noise.kind"),
    ({"plant.noise.kind": 3}, "plant.noise.kind"),
    ({"plant.noise.amplitude": -1.0}, "plant.noise.amplitude"),
    ({"plant.velocity_sensor.quantization": -1.0}, "plant.velocity_sensor.quantization"),
    ({"plant.disturbance": {}}, "plant.disturbance"),
    ({"plant.disturbance": [{"joints": [1], "amplitude_nm": 1.0}]}, "plant.disturbance.1.kind"),
    ({"plant.disturbance": [{"kind": "step", "joints": [], "amplitude_nm": 1.0}]}, "plant.disturbance.1.joints"),
    ({"plant.disturbance": [{"kind": "step", "joints": [0], "amplitude_nm": 1.0}]}, "plant.disturbance.1.joints"),
    ({"plant.disturbance": [{"kind": "chirp", "joints": [1], "amplitude_nm": 1.0}]}, "plant.disturbance.1.kind"),
    (
        {"plant.disturbance": [{"kind": "pulse", "joints": [1], "amplitude_nm": 1.0, "width_s": 0.0}]},
        "plant.disturbance.1.width_s",
    ),
    ({"plant.disturbance": [{"kind": "pulse", "joints": [1], "amplitude_nm": 1.0, "x": 0}]}, "plant.disturbance.1.x"),
    ({"initial": 3}, "initial"),
    ({"initial.offset_rad": "a"}, "initial.offset_rad"),
    ({"reference.path": "square"}, "reference.path"),
    ({"reference.center": [0.1, 0.2]}, "reference.center"),
    ({"reference.center": [0.1, 0.2, 0.3, 0.4]}, "reference.center"),
    ({"reference.radius": 0.0}, "reference.radius"),
    ({"reference.margin_rad": -0.01}, "reference.margin_rad"),
    ({"reference.unwind_joints": [0]}, "reference.unwind_joints"),
    ({"reference.unwind_limit_fraction": 1.5}, "reference.unwind_limit_fraction"),
    ({"reference.unwind_limit_fraction": 0.0}, "reference.unwind_limit_fraction"),
    ({"reference.free_tool_axis": "yes"}, "reference.free_tool_axis"),
    ({"observer.params": 1}, "observer.params"),
    ({"metrics.band_rad": 0.0}, "metrics.band_rad"),
    ({"metrics.t_settle_s": -1.0}, "metrics.t_settle_s"),
]


def _apply(raw: dict[str, Any], change: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(raw)
    for dotted, value in change.items():
        node = out
        *parents, last = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return out


@pytest.mark.parametrize(
    ("change", "key"), BAD, ids=[next(iter(c)) + "=" + repr(next(iter(c.values()))) for c, _ in BAD]
)
def test_bad_content_is_refused_by_both_validators_naming_the_key(change, key):
    raw = _apply(_raw(), change)
    with pytest.raises(ScenarioError) as info:
        validate(raw)
    exc = info.value
    assert exc.key == key, str(exc)
    assert str(exc).startswith((f"{key} = ", f"unknown key {key!r}", f"missing key {key!r}")), str(exc)
    assert isinstance(exc.__cause__, ValidationError)  # the original cause is chained
    if "out of range" in str(exc):  # the allowed range is stated, and is in the message
        assert exc.allowed and exc.allowed in str(exc)
    if not key.endswith(("colour", ".x", "sed")) and "missing" not in str(exc):
        assert repr(exc.value) in str(exc)
    assert list(VALIDATOR.iter_errors(raw)), f"the JSON Schema accepts {change}"


def test_error_lists_every_problem_and_survives_pickling():
    raw = _apply(_raw(), {"duration_s": -1.0, "plant.noise.kind": "pink", "metrics.band_rad": 0.0})
    with pytest.raises(ScenarioError) as info:
        validate(raw)
    text = str(info.value)
    assert text.startswith("duration_s = -1.0 is out of range: allowed is a duration > 0")
    assert "\n  and: plant.noise.kind = 'pink'" in text and "\n  and: metrics.band_rad = 0.0" in text
    back = pickle.loads(pickle.dumps(info.value))
    assert (str(back), back.key, back.value, back.allowed) == (text, "duration_s", -1.0, info.value.allowed)


def test_semantic_errors_chain_their_cause_too():
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(_apply(_raw(), {"Ts_s": 1.5e-4}))
    assert info.value.key == "Ts_s" and info.value.__cause__ is not None


def test_defaults_are_the_domain_classes_defaults():
    """An all-default file builds the same objects as the classes' own defaults (a second route)."""
    spec = ScenarioFile()
    assert spec.reference.margin_rad == IKOptions().margin_rad
    assert spec.plant.noise.model_dump() == {
        "kind": plant_mod.MeasurementNoise().kind,
        "amplitude": plant_mod.MeasurementNoise().amplitude,
        "quantization": plant_mod.MeasurementNoise().quantization,
        "counts_per_rev": None,  # an encoder's resolution: none, the step is quantization
        "gear_ratio": 1.0,
        "delay_samples": plant_mod.MeasurementNoise().delay_samples,
    }
    assert spec.plant.flexibility.model_dump()["enabled"] is False  # rigid joints
    assert spec.plant.actuator.model_dump()["computation_delay"] == plant_mod.Actuator().computation_delay
    assert spec.plant.actuator.model_dump()["enabled"] is False  # an ideal torque source
    assert {k: v for k, v in spec.plant.actuator.model_dump().items() if k in ("armature_kgm2", "delay_samples")} == {
        "armature_kgm2": plant_mod.Actuator().armature_kgm2,
        "delay_samples": plant_mod.Actuator().delay_samples,
    }
    assert spec.metrics.band_rad == default_of(compute_metrics, "band_rad")
    raw = _apply(
        _raw(),
        {
            "plant.disturbance": [
                {"kind": "pulse", "joints": [1, 2], "amplitude_nm": 0.5},
                {"kind": "sinusoid", "joints": [3], "amplitude_nm": 0.2},
            ],
            "plant.friction": {"enabled": True},
        },
    )
    built = Scenario.from_dict(raw).with_overrides({"duration_s": 0.2}).build()
    assert built.plant.disturbance.terms == (
        plant_mod.Pulse(joints=(1, 2), amplitude_nm=0.5),
        plant_mod.Sinusoid(joints=(3,), amplitude_nm=0.2),
    )
    assert built.plant.friction == plant_mod.Friction()
    assert built.plant.position_noise == plant_mod.MeasurementNoise(
        raw["plant"]["noise"]["kind"], raw["plant"]["noise"]["amplitude"]
    )


def test_default_of_refuses_what_has_no_default():
    with pytest.raises(LookupError):
        default_of(plant_mod.Pulse, "joints")
    with pytest.raises(LookupError):
        default_of(compute_metrics, "nosuch")


def test_python_none_means_the_default_and_data_round_trips():
    scenario = load_scenario(SOURCES[0])
    again = Scenario.from_dict(scenario.data)
    assert again.data == scenario.data
    assert Scenario.from_dict({**_raw(), "seed": None}).spec.seed == ScenarioFile().seed
    data = scenario.data
    data["duration_s"] = -5.0  # a copy: the scenario is immutable
    assert scenario.spec.duration_s == load_scenario(SOURCES[0]).spec.duration_s
    with pytest.raises(ValidationError):
        scenario.spec.duration_s = 1.0  # type: ignore[misc]


def test_load_requires_what_the_schema_requires():
    """The schema requires [robot], [observer], [controller] with a name, as load_scenario does."""
    raw = _raw()
    for section in EXPLICIT_SECTIONS:
        bad = copy.deepcopy(raw)
        del bad[section]["name"]
        assert list(VALIDATOR.iter_errors(bad)), section


def _json_expressible(value: Any) -> bool:
    """False for what JSON cannot say: NaN, infinities, and floats that JSON Schema takes as integers."""
    if isinstance(value, float):
        return math.isfinite(value) and not value.is_integer()
    if isinstance(value, dict):
        return all(_json_expressible(v) for v in value.values())
    if isinstance(value, list):
        return all(_json_expressible(v) for v in value)
    return True


@st.composite
def swapped(draw) -> str:
    lines = draw(st.sampled_from(TEXTS)).splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 2))):
        i = draw(st.sampled_from(_assignments("".join(lines))))
        m = ASSIGNMENT.match(lines[i].rstrip("\n"))
        assert m is not None
        lines[i] = m.group(1) + draw(st.sampled_from([*SWAPS, "[1, -1]", "[0.5, 0.5, 0.5]", "0.5", "1"])) + "\n"
    return "".join(lines)


@settings(settings.get_profile("fuzz"), max_examples=300)
@given(swapped())
def test_both_validators_agree_on_fuzzed_files(text):
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return
    try:
        validate(copy.deepcopy(raw))
        ours = True
    except ScenarioError:
        ours = False
    theirs = VALIDATOR.is_valid(raw)
    if ours != theirs:
        # Only what JSON cannot express may differ, and then only toward the schema being looser.
        assert theirs and not ours and not _json_expressible(raw), (ours, theirs)


def test_schema_command_prints_and_writes_the_schema(tmp_path, capsys):
    import json

    from sensorless_ctrl.cli import main

    assert main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json_schema()
    out = tmp_path / "s.json"
    assert main(["schema", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == json_schema_text()
    assert main(["schema", "--out", str(tmp_path)]) == 2  # a folder
    assert "a file path" in capsys.readouterr().err


def test_a_scenario_made_from_a_spec_is_checked_too():
    spec = ScenarioFile.model_validate({**_raw(), "Ts_s": 1.5e-4})  # valid in form, not a multiple of h_s
    with pytest.raises(ScenarioError, match="Ts_s"):
        Scenario(spec)
    with pytest.raises(TypeError, match="ScenarioFile"):
        Scenario(_raw())  # a dict, not a spec
    assert Scenario(ScenarioFile.model_validate(_raw())).data == Scenario.from_dict(_raw()).data
