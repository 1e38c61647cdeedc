"""The standalone C controller: built portably, it reproduces the torques of a simulated run from its measurements.

Two references:

* the compiled engine's run (the same traced laws, evaluated by another code generator at another
  optimisation level and ``-march``): the replay is held to
  :data:`~sensorless_ctrl.deploy.AGREEMENT`, 1e-12 of the largest torque; measured 0.0 on
  every sample of 10 s runs of the paper's scenarios and on the continuous-joint arm;
* the Python engine's run (Pinocchio's numerics, a second implementation of the laws): it agrees
  to rounding until a sliding-mode law switches on a rounding difference. Measured on this
  machine: never over 10 s of the paper's scenarios (3e-16), from sample 219 on the continuous-joint
  arm (its angle differences go through atan2, whose rounding the Levant differentiator's square
  roots amplify near zero error). The tests hold the first 100 samples to 1e-9 and state the rest.
"""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl.cli import main
from sensorless_ctrl.deploy import (
    AGREEMENT,
    DEPLOY_FLAGS,
    build_package,
    deploy,
    deploy_parts,
    record_run,
    replay,
    timing,
)
from sensorless_ctrl.errors import InvalidParameterError, SensorlessCtrlError
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.symbolic.export import c_compiler

ROOT = Path(__file__).parents[1]
DATA = Path(__file__).parent / "data"

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


def assert_agrees(report, samples):
    assert report.samples == samples
    assert report.relative <= AGREEMENT and report.first_sample == -1, report
    assert report.max_tau_nm > 0.1  # torques that are not all zero were compared


def assert_agrees_with_python_at_first(folder, plant, parts, reference, q0, tmp_path):
    """A Python-engine recording: 1e-9 of the largest torque over the first 100 samples (10 ms)."""
    rec = tmp_path / "python.bin"
    record_run(Run(plant, *parts, reference, 0.3, q0, None, 5, 1e-4, 1e-4), rec, engine="python")
    report = replay(folder, rec, tol=1e-9)
    assert report.first_sample == -1 or report.first_sample >= 100, report
    return report


def assert_standalone(folder: Path):
    for name in ("controller.c", "controller.h", "laws.c", "laws.h"):
        text = (folder / name).read_text()
        assert "casadi.h" not in text and "malloc" not in text and "calloc" not in text, name
    assert "-march" not in (folder / "Makefile").read_text().split("CFLAGS ?=")[1].splitlines()[0]


@pytest.mark.parametrize(
    "scenario",
    ["paper_geometry_circle_super_twisting.toml", "paper_geometry_circle_do_ctc.toml"],
    ids=["super-twisting", "do-ctc"],
)
def test_paper_controllers_replay_the_simulations_torques(scenario, tmp_path):
    package = deploy(PAPER_SCENARIO_DIR / scenario, tmp_path / "pkg", record_s=0.3)
    assert_agrees(package.replay, 3001)
    built = load_scenario(PAPER_SCENARIO_DIR / scenario).with_overrides({"duration_s": 0.3}).build()
    parts = (built.observer, built.controller)
    assert_agrees_with_python_at_first(package.folder, built.plant, parts, built.reference, built.q0, tmp_path)
    assert package.reads_velocity == ("do_ctc" in scenario)  # DO-CTC's observer reads the velocity sensor
    assert_standalone(package.folder)
    assert "ctrl_step" in (package.folder / "README.md").read_text()


def test_continuous_joint_arm_replays(tmp_path):
    raw = {
        "duration_s": 0.3,
        "robot": {"name": str(DATA / "arm3_continuous.urdf")},
        "plant": {"noise": {"amplitude": 1e-4}},
        "reference": {"path": "circle"},
        "observer": {"name": "levant"},
        "controller": {"name": "super_twisting"},
    }
    package = deploy(Scenario.from_dict(raw), tmp_path / "pkg")
    assert package.nq == package.nv + 1  # one continuous joint: a (cos, sin) pair
    assert_agrees(package.replay, 3001)
    built = Scenario.from_dict(raw).build()
    parts = (built.observer, built.controller)
    assert_agrees_with_python_at_first(package.folder, built.plant, parts, built.reference, built.q0, tmp_path)


def _example_law():
    spec = importlib.util.spec_from_file_location("custom_controller", ROOT / "examples" / "custom_controller.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)
    spec.loader.exec_module(module)
    return module.IntegralSlidingPD


def test_a_users_law_deploys_and_replays(tmp_path):
    scenario = Scenario.from_dict(
        {
            "duration_s": 0.3,
            "robot": {"name": "catalyst5"},
            "plant": {"noise": {"amplitude": 1e-4}},
            "reference": {"path": "circle"},
            "observer": {"name": "levant"},
            "controller": {"name": "super_twisting"},
        }
    )
    built = scenario.build()
    law = _example_law()(built.robot, scenario.spec.Ts_s)
    folder = tmp_path / "pkg"
    package = deploy_parts(built.plant, built.observer, law, scenario.spec.Ts_s, folder)
    assert package.controller == "IntegralSlidingPD"
    result = record_run(
        Run(built.plant, built.observer, law, built.reference, 0.3, built.q0, None, 3, 1e-4, 1e-4),
        folder / "recording.bin",
    )
    build_package(folder)
    report = replay(folder)
    assert_agrees(report, 3001)
    np.testing.assert_allclose(report.max_tau_nm, np.abs(result.tau).max(), rtol=1e-12)  # the recorded torques
    parts = (built.observer, law)
    assert_agrees_with_python_at_first(folder, built.plant, parts, built.reference, built.q0, tmp_path)
    t = timing(folder, steps=20_000)
    assert t.steps == 20_000 and 0 < t.min_us <= t.median_us <= t.p999_us <= t.max_us
    params = json.loads((folder / "deploy.json").read_text())["controller_params"]
    assert params["c"] == law.c == 12.0 and params["k"] == law.k == 80.0  # every parameter in its code
    assert params["source"] == str((ROOT / "examples" / "custom_controller.py").resolve())


def test_a_recording_of_another_robot_or_sensor_is_refused(tmp_path):
    cat = deploy(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml", tmp_path / "cat", record_s=0.05)
    do = deploy(PAPER_SCENARIO_DIR / "paper_geometry_circle_do_ctc.toml", tmp_path / "do", record_s=0.05)
    other = deploy(
        Scenario.from_dict(
            {
                "duration_s": 0.05,
                "robot": {"name": str(DATA / "arm3_revolute.urdf")},
                "reference": {"path": "circle"},
                "observer": {"name": "levant"},
                "controller": {"name": "super_twisting"},
            }
        ),
        tmp_path / "arm3",
    )
    with pytest.raises(SensorlessCtrlError, match="recording of robot 'arm3.*built for 'catalyst5'"):
        replay(cat.folder, other.folder / "recording.bin")
    with pytest.raises(SensorlessCtrlError, match="holds no velocity measurement"):
        replay(do.folder, cat.folder / "recording.bin")
    damaged = tmp_path / "cut.bin"
    damaged.write_bytes((cat.folder / "recording.bin").read_bytes()[:-8])
    with pytest.raises(SensorlessCtrlError, match="cut short"):
        replay(cat.folder, damaged)
    damaged.write_bytes(b"not a recording at all, but long enough to read a header from it, surely")
    with pytest.raises(SensorlessCtrlError, match="not a recording"):
        replay(cat.folder, damaged)


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_the_makefile_builds_the_package_as_the_python_build_does(tmp_path, capsys):
    out = tmp_path / "pkg"
    argv = ["deploy", str(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml"), "--out", str(out)]
    assert main([*argv, "--record-s", "0.1", "--no-build"]) == 0
    assert not (out / "replay").exists()
    proc = subprocess.run(["make"], cwd=out, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert all(flag in proc.stdout for flag in DEPLOY_FLAGS)
    assert_agrees(replay(out), 1001)
    assert main(argv) == 2 and "pass --force" in capsys.readouterr().err  # an existing folder is kept
    assert main([*argv, "--force", "--record-s", "0.1"]) == 0
    assert "agrees" in capsys.readouterr().out
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no staging folder left


def test_bad_requests_are_refused_clearly(tmp_path, capsys):
    with pytest.raises(InvalidParameterError, match="record_s"):
        deploy(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml", tmp_path / "x", record_s=-1.0)
    truth = Scenario.from_dict(
        {
            "duration_s": 0.05,
            "robot": {"name": "catalyst5"},
            "reference": {"path": "circle"},
            "observer": {"name": "true_state"},
            "controller": {"name": "super_twisting"},
        }
    )
    with pytest.raises(InvalidParameterError, match="reads the true state"):
        deploy(truth, tmp_path / "y")
    assert main(["deploy", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "z")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
