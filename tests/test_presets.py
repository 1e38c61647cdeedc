"""Presets are found by the model's content: a renamed copy of the Catalyst gets the paper's tables."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sensorless_ctrl.controllers import DisturbanceObserverCTC
from sensorless_ctrl.controllers.do_ctc import PAPER_DOCTC_GAINS
from sensorless_ctrl.observers import LevantDifferentiator
from sensorless_ctrl.observers.levant import PAPER_TABLE2
from sensorless_ctrl.presets import model_key
from sensorless_ctrl.references.defaults import PAPER_PATHS, default_path
from sensorless_ctrl.robot import BUNDLED_URDF_DIR, load_robot

URDF = (BUNDLED_URDF_DIR / "catalyst5.urdf").read_text(encoding="utf-8")


def _renamed(text: str) -> str:
    """The same arm: other robot, link and joint names (the tool frame keeps its name "tool")."""
    text = text.replace('<robot name="catalyst5">', '<robot name="my_arm">')
    for j in range(1, 6):
        text = re.sub(rf'"joint{j}"', f'"axis_{j}"', text)
        text = re.sub(rf'"link{j}"', f'"segment_{j}"', text)
    return text


@pytest.fixture(scope="module")
def copies(tmp_path_factory):
    folder = tmp_path_factory.mktemp("copies")
    renamed = folder / "renamed.urdf"
    renamed.write_text(_renamed(URDF), encoding="utf-8")
    heavier = folder / "heavier.urdf"
    heavier.write_text(_renamed(URDF).replace('<mass value="2.09"/>', '<mass value="2.10"/>'), encoding="utf-8")
    impostor = folder / "impostor.urdf"  # named catalyst5, but another arm
    impostor.write_text(URDF.replace('<mass value="1.36"/>', '<mass value="1.5"/>'), encoding="utf-8")
    return {name: load_robot(folder / f"{name}.urdf") for name in ("renamed", "heavier", "impostor")}


def test_a_renamed_copy_is_the_catalyst(copies, catalyst):
    arm = copies["renamed"]
    assert arm.name == "my_arm" and arm.joint_names[0] == "axis_1"
    assert arm.content_hash == catalyst.content_hash and model_key(arm) == "catalyst5"
    np.testing.assert_array_equal(arm.q_rest, catalyst.q_rest)
    np.testing.assert_array_equal(arm.acceleration_limit, np.full(5, 8.7))
    do = DisturbanceObserverCTC(arm, 1e-4)
    np.testing.assert_array_equal(do.kp, PAPER_DOCTC_GAINS["kp"])
    np.testing.assert_array_equal(do.kv, PAPER_DOCTC_GAINS["kv"])
    levant = LevantDifferentiator(arm, 1e-4)
    reference = LevantDifferentiator(catalyst, 1e-4)
    np.testing.assert_array_equal(levant.L, reference.L)
    np.testing.assert_array_equal(levant.L, PAPER_TABLE2["L"])
    assert default_path(arm, "circle")[0] == PAPER_PATHS["circle"][0]


@pytest.mark.parametrize("name", ["heavier", "impostor"])
def test_another_arm_gets_no_preset_whatever_its_name(copies, catalyst, name):
    arm = copies[name]
    assert arm.content_hash != catalyst.content_hash and model_key(arm) is None
    assert not np.isfinite(arm.acceleration_limit).any()
    do = DisturbanceObserverCTC(arm, 1e-4)
    assert not np.array_equal(do.kp, PAPER_DOCTC_GAINS["kp"])
    assert not np.array_equal(LevantDifferentiator(arm, 1e-4).L, PAPER_TABLE2["L"])


def test_the_hash_ignores_names_but_not_the_tool_frame(catalyst):
    assert load_robot("catalyst5", "link5").content_hash != catalyst.content_hash
    assert model_key(load_robot("ur5")) is None
