"""The benchmark's report reads only what the runs stored: no robot is loaded, no reference re-solved."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl.robot as robot_mod
from sensorless_ctrl.errors import ResultFileError
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.scenario import Scenario
from sensorless_ctrl.simulate import SimulationResult
from sensorless_ctrl.study import StudyConfig
from sensorless_ctrl.study import runs_report as report
from sensorless_ctrl.study.bench import run_bench


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "b"
    # The smallest study (the tests read its runs, and draw the figures from them).
    tiny = StudyConfig.reduced().with_conditions(2)
    runs = run_bench(out, duration_s=0.3, workers=1, figures=False, config=tiny)
    return out, runs


def test_stored_tool_path_is_the_forward_kinematics_of_the_stored_angles(bench):
    _, runs = bench
    robot = load_robot("catalyst5")
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tool_frame)
    for run in runs:
        result = SimulationResult.load(run.data_file)
        assert result.tool_xyz is not None and result.tool_xyz.shape == (len(result.t_s), 3)
        for k in (0, len(result.t_s) // 2, len(result.t_s) - 1):  # joint placements, then the frame's, by hand
            for q, xyz in ((result.q[k], result.tool_xyz[k]), (result.qd[k], result.tool_xyz_ref[k])):
                pin.forwardKinematics(model, data, q)
                parent = model.frames[frame].parentJoint
                expected = (data.oMi[parent] * model.frames[frame].placement).translation
                np.testing.assert_allclose(xyz, expected, atol=1e-12)
        assert run.effort_limit_nm == tuple(robot.effort_limit)


def test_report_and_figures_need_no_robot_and_no_scenario_build(bench, tmp_path, monkeypatch):
    _, runs = bench
    limits = " ".join(f"{x:g}" for x in load_robot("catalyst5").effort_limit)  # the stored limits are the robot's

    def refuse(*args, **kwargs):
        raise AssertionError("the report loaded a robot or rebuilt a scenario")

    monkeypatch.setattr(robot_mod, "load_robot", refuse)
    monkeypatch.setattr(robot_mod.Robot, "__init__", refuse)
    monkeypatch.setattr(Scenario, "build", refuse)
    monkeypatch.setattr(Scenario, "robot", refuse)
    monkeypatch.setattr(pin, "buildModelFromUrdf", refuse)
    figures = report.write_figures(runs, tmp_path)
    assert {"circle_tool_path", "rose_tool_path", "circle_joints", "payload"} <= set(figures)
    text = "\n".join(report.bench_sections(runs, runs.study))
    assert f"The robot's effort limits are {limits} N·m" in text
    for run in runs:  # every run's IAE row, from the stored metrics
        assert " | ".join(f"{v:.4g}" for v in run.metrics["iae"]) in text


def test_a_result_stored_without_its_tool_path_is_refused_by_name(bench, tmp_path):
    _, runs = bench
    result = SimulationResult.load(runs[0].data_file)
    bare = SimulationResult(
        **{k: v for k, v in result._arrays().items() if k not in SimulationResult.OPTIONAL}, meta=result.meta
    )
    bare.save(tmp_path / "bare.npz")
    again = SimulationResult.load(tmp_path / "bare.npz")
    assert again.tool_xyz is None
    assert np.array_equal(again.q, result.q)
    with pytest.raises(ResultFileError, match="without its tool path"):
        report._tool_path(again)


def test_with_tool_path_refuses_another_robot(bench):
    _, runs = bench
    result = SimulationResult.load(runs[0].data_file)
    with pytest.raises(ResultFileError):
        result.with_tool_path(load_robot("ur5"))


def _broken_animation(*args):
    raise RuntimeError("no display of that kind")


def test_a_failed_animation_is_reported_by_name_and_leaves_the_benchmark_intact(bench, tmp_path, monkeypatch):
    """What run_bench does with its runs' animations: one that cannot be drawn is a note, not a failure."""
    import sensorless_ctrl.study.bench as bench_mod

    _, runs = bench
    monkeypatch.setattr(bench_mod, "_animate_path", _broken_animation)  # the forked workers inherit it
    written, failed = bench_mod.write_animations(runs, tmp_path, workers=1)
    assert written == {} and not list((tmp_path / "figures").glob("*.gif"))
    assert "circle_animation.gif was not written: RuntimeError: no display of that kind" in failed
    text = "\n".join(report.bench_sections(runs, runs.study, failed))
    assert "- circle_animation.gif was not written: RuntimeError: no display of that kind" in text


def _toy_figures(folder, only=None):
    """A toy figure writer for draw_in_parallel: one file per name, with the PID that drew it."""
    import os
    from pathlib import Path

    out = {}
    for name in only:
        if name == "broken":
            raise ValueError("cannot draw broken")
        Path(folder, f"{name}.txt").write_text(str(os.getpid()))
        out[name] = f"figures/{name}.txt"
    return out


@pytest.mark.parametrize("workers", [1, 2])
def test_figures_drawn_side_by_side_are_every_group_once(tmp_path, workers):
    import os

    from sensorless_ctrl.plots import draw_in_parallel

    groups = [("a", "b"), ("c",), ("d", "e")]
    out = draw_in_parallel(_toy_figures, (tmp_path,), groups, workers)
    assert out == {n: f"figures/{n}.txt" for n in "abcde"}
    pids = {(tmp_path / f"{n}.txt").read_text() for n in "abcde"}
    # one process draws everything with one worker; with two, this process and one other
    if workers == 1:
        assert pids == {str(os.getpid())}
    else:
        assert len(pids) == 2 and str(os.getpid()) in pids
    with pytest.raises(ValueError, match="cannot draw broken"):
        draw_in_parallel(_toy_figures, (tmp_path,), [("a",), ("broken",)], workers)


def test_the_study_figure_groups_draw_every_figure_once():
    from sensorless_ctrl.study.report import FIGURE_GROUPS, FIGURES

    drawn = [name for group in FIGURE_GROUPS for name in group]
    assert sorted(drawn) == sorted(FIGURES) and len(set(drawn)) == len(drawn)


def test_figures_drawn_by_a_forked_child_are_written_and_a_childs_failure_is_said(tmp_path):
    """draw_forked hands unpicklable arguments to a forked child; what it draws is written, its failure raised."""
    from sensorless_ctrl.errors import SensorlessCtrlError
    from sensorless_ctrl.plots import draw_forked

    lock = __import__("threading").Lock()  # not picklable: the child must inherit it, not receive it

    def draw(folder, held, only):
        assert held is lock
        for name in only:
            if name == "bad":
                raise ValueError("cannot draw this one")
            (folder / name).write_text(name)

    draw_forked(draw, (tmp_path, lock), [["a", "b"], ["c"]])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c"]
    with pytest.raises(SensorlessCtrlError, match="exit code 1"):
        draw_forked(draw, (tmp_path, lock), [["d"], ["bad"]])
    assert (tmp_path / "d").is_file()
