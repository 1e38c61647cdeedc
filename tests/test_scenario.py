"""Scenario files: the paper's files load, and every kind of bad file is rejected with its message."""

import re
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sensorless_ctrl as sc
from sensorless_ctrl.errors import ScenarioError
from sensorless_ctrl.scenario import (
    PAPER_SCENARIO_DIR,
    Scenario,
    gentle_scenarios,
    load_scenario,
    paper_geometry_scenarios,
)

PAPER = PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"


def paper_dict():
    return tomllib.loads(PAPER.read_text())


def test_the_bundled_scenarios_are_named_for_what_they_are_and_their_former_names_are_refused():
    geometry = paper_geometry_scenarios()
    assert len(geometry) == 4 and all(load_scenario(f).name.startswith("paper-geometry-") for f in geometry)
    assert all(load_scenario(f).name.startswith("gentle-") for f in gentle_scenarios())
    for former, now in (
        ("paper_rose_do_ctc.toml", "gentle_rose_do_ctc.toml"),
        ("repro_circle_super_twisting.toml", "paper_geometry_circle_super_twisting.toml"),
    ):
        assert not (PAPER_SCENARIO_DIR / former).exists() and (PAPER_SCENARIO_DIR / now).exists()
        with pytest.raises(ScenarioError, match=rf"{former} \(.*\) is now {now}"):
            load_scenario(PAPER_SCENARIO_DIR / former)
    with pytest.raises(ScenarioError, match=r"does not exist$"):  # another missing file: no hint
        load_scenario(PAPER_SCENARIO_DIR / "paper_square_do_ctc.toml")


def test_gentle_scenarios_load_and_build():
    files = gentle_scenarios()
    assert {f.name for f in files} == {
        "gentle_circle_super_twisting.toml",
        "gentle_circle_do_ctc.toml",
        "gentle_rose_super_twisting.toml",
        "gentle_rose_do_ctc.toml",
    }
    for f in files:
        scen = load_scenario(f)
        built = scen.build()
        assert built.robot.name == "catalyst5"
        assert built.plant.payload.masses_kg == (0.0, 1.0, 0.5)
        # The reported bound is the sum of the terms' amplitudes (conservative: the two pulses never overlap).
        np.testing.assert_allclose(built.plant.disturbance_bound_nm, [2.3, 3.7, 2.3, 0.7, 0.0])
        tau_d = built.plant.disturbance.evaluate(np.arange(0, 10, 1e-3), 5)
        assert np.all(np.abs(tau_d) <= built.plant.disturbance_bound_nm + 1e-12)
        assert scen.data["duration_s"] == 10.0 and scen.data["h_s"] == 1e-4


def test_initial_offset_respects_limits():
    built = load_scenario(PAPER).build()
    theta0 = built.reference.coordinates(np.zeros(1))[0][0]
    np.testing.assert_allclose(np.abs(built.q0 - theta0), 0.1)
    assert np.all(built.q0 > built.robot.lower) and np.all(built.q0 < built.robot.upper)


def mutate(path, value):
    raw = paper_dict()
    node = raw
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return raw


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        ("plant.payload.masse_kg", [0.0], r"unknown key 'plant.payload.masse_kg'"),
        ("durration_s", 3.0, r"unknown key 'durration_s'"),
        ("duration_s", "ten", r"duration_s = 'ten': expected a finite number"),
        ("duration_s", -1.0, r"duration_s = -1.0 is out of range: allowed is a duration > 0"),
        ("seed", 1.5, r"seed = 1.5: expected an integer"),
        ("plant.saturate", "yes", r"plant.saturate = 'yes': expected true or false"),
        ("plant.noise.kind", "pink", r"plant.noise.kind = 'pink' is out of range"),
        ("plant.payload.masses_kg", [0.0, -1.0, 0.5], r"plant.payload.masses_kg = \[0.0, -1.0, 0.5\] is out of range"),
        ("plant.mass_factors", [1.0, 0.0, 1.0, 1.0, 1.0], r"plant.mass_factors .* is out of range"),
        ("Ts_s", 1.5e-4, r"Ts_s = 0.00015: a whole multiple"),
        ("reference.path", "spiral", r"reference.path = 'spiral' is out of range"),
        ("reference.radius", 0.0, r"reference.radius = 0.0 is out of range"),
        ("observer.name", "kalman", r"observer.name = 'kalman' is not allowed: known observers are"),
        ("controller.params", {"gain": 1.0}, r"unknown key 'controller.params.gain' for controller 'super_twisting'"),
        ("plant", [1, 2], r"plant = \[1, 2\]: expected a table"),
    ],
)
def test_bad_values_rejected_with_full_path(path, value, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(mutate(path, value))


def test_bad_values_found_when_building():
    raw = mutate("controller.params", {"a": [1.0, 2.0]})
    with pytest.raises(ScenarioError, match=r"controller.params.a = .* one value for each of the robot's 5"):
        Scenario.from_dict(raw).build()
    raw = mutate("robot.name", "no_such_robot")
    with pytest.raises(ScenarioError, match="robot.name = 'no_such_robot'"):
        Scenario.from_dict(raw).build()
    raw = mutate("plant.mass_factors", [1.0, 1.0])
    with pytest.raises(ScenarioError, match="mass_factors"):
        Scenario.from_dict(raw).build()
    raw = mutate("reference.center", [0.3, 0.0, 0.3])
    with pytest.raises(ScenarioError, match=r"reference: the path cannot be followed inside the joint limits"):
        Scenario.from_dict(raw).build()


def test_disturbance_tables_checked():
    raw = paper_dict()
    raw["plant"]["disturbance"][0]["kind"] = "noise"
    with pytest.raises(ScenarioError, match=r"plant\.disturbance\.1\.kind = 'noise'"):
        Scenario.from_dict(raw)
    raw = paper_dict()
    raw["plant"]["disturbance"][1]["amplitude_nm"] = [1.0, 2.0]
    with pytest.raises(ScenarioError, match=r"plant\.disturbance\.2\.amplitude_nm"):
        Scenario.from_dict(raw).build()
    raw = paper_dict()
    raw["plant"]["disturbance"][1]["joints"] = [7]
    raw["plant"]["disturbance"][1]["amplitude_nm"] = 1.0
    with pytest.raises(ScenarioError, match="joint numbers from 1 to 5"):
        Scenario.from_dict(raw).build()


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = = 3")
    with pytest.raises(ScenarioError, match="is not valid TOML"):
        load_scenario(bad)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError):
        load_scenario(binary)


def test_overrides():
    scen = load_scenario(PAPER)
    short = scen.with_overrides({"duration_s": 1.0, "plant.payload.masses_kg": [0.0, 0.2, 0.1]})
    assert short.data["duration_s"] == 1.0
    assert short.data["plant"]["payload"]["masses_kg"] == [0.0, 0.2, 0.1]
    assert scen.data["duration_s"] == 10.0
    with pytest.raises(ScenarioError, match="unknown key 'plant.nope'"):
        scen.with_overrides({"plant.nope": 1})


toml_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=8), children, max_size=3),
    max_leaves=8,
)
keys = st.sampled_from(
    [
        "duration_s",
        "h_s",
        "Ts_s",
        "seed",
        "robot",
        "plant",
        "plant.noise",
        "plant.payload",
        "plant.payload.times_s",
        "plant.mass_factors",
        "plant.disturbance",
        "reference",
        "reference.center",
        "reference.path",
        "observer",
        "observer.params",
        "controller.name",
        "initial.offset_rad",
        "metrics.band_rad",
        "zzz",
    ]
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=keys, value=toml_values)
def test_random_garbage_never_escapes_as_a_traceback(key, value):
    raw = paper_dict()
    node = raw
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    try:
        Scenario.from_dict(raw)
    except ScenarioError as exc:  # the message names the key it refuses
        assert any(p in str(exc) for p in parts), (key, str(exc))


@settings(max_examples=60, deadline=None)
@given(text=st.text(max_size=60))
def test_random_text_files(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("s") / "x.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_scenario(path)
    except ScenarioError as exc:  # the message names the file, or the key it refuses in it
        assert str(path) in str(exc) or re.search(r"[a-z_]+(\.[a-z_]+)* = |unknown key", str(exc)), str(exc)


@pytest.mark.parametrize("value", ["false", "true", 0, 1, 7, float("inf"), [True], None])
def test_a_boolean_is_a_boolean(value):
    """saturate = "false" once switched saturation on: every boolean of a law or the plant is checked."""
    robot = sc.load_robot("catalyst5")
    for make in (
        lambda: sc.SuperTwisting(robot, 1e-4, saturate=value),
        lambda: sc.DisturbanceObserverCTC(robot, 1e-4, saturate=value),
        lambda: sc.Plant(robot, saturate=value),
        lambda: sc.OptimalRobustExactDifferentiator(robot, 1e-4, output_filter=value),
    ):
        with pytest.raises(sc.InvalidParameterError, match="true or false"):
            make()
    if value is not None:  # TOML has no null
        scenario = sc.load_scenario(sc.gentle_scenarios()[0])
        with pytest.raises(sc.ScenarioError, match=r"controller\.params\.saturate = .* true or false"):
            scenario.with_overrides({"controller.params": {"saturate": value}}).build()


def test_a_file_states_its_robot_observer_and_controller(tmp_path):
    """An empty file once ran the default scenario; a DO-CTC file cut before [controller] ran super-twisting."""
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(ScenarioError, match=r"does not state robot\.name.*empty or cut short"):
        load_scenario(empty)
    text = (PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").read_text()
    for section in ("robot", "observer", "controller"):
        cut = tmp_path / f"cut_{section}.toml"
        cut.write_text(text[: text.index(f"[{section}]")])
        with pytest.raises(ScenarioError, match=r"does not state (robot|observer|controller)\.name"):
            load_scenario(cut)
    nameless = tmp_path / "nameless.toml"
    nameless.write_text(text.replace('name = "do_ctc"', ""))
    with pytest.raises(ScenarioError, match=r"does not state controller\.name"):
        load_scenario(nameless)
    assert load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").data["controller"]["name"] == "do_ctc"


def test_a_run_too_large_for_memory_is_refused_before_anything_is_allocated(monkeypatch):
    """--duration 1e9 once tried to allocate 1.46 TiB and died with a traceback."""
    scenario = load_scenario(gentle_scenarios()[0])
    with pytest.raises(ScenarioError, match=r"duration_s = 1e\+?0?9|duration_s = 1000000000\.0 .* fits in memory"):
        scenario.with_overrides({"duration_s": 1e9}).build()
    import sensorless_ctrl._resources as resources

    monkeypatch.setattr(resources, "available_bytes", lambda: 2**20)  # 1 MiB left: even 0.5 s does not fit
    with pytest.raises(ScenarioError, match=r"GiB needed"):
        scenario.with_overrides({"duration_s": 0.5}).build()
    monkeypatch.setattr(resources, "available_bytes", lambda: None)  # a system that does not say: no check
    assert scenario.with_overrides({"duration_s": 0.05}).build().robot.nv == 5


def test_a_sample_time_far_beyond_the_step_is_refused_naming_the_key():
    """Found by the garbage test: Ts_s / h_s overflowed into an OverflowError."""
    with pytest.raises(ScenarioError, match="Ts_s"):
        Scenario.from_dict({"Ts_s": 1.797693134862316e304})
