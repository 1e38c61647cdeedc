"""Seeing the robot move: the Catalyst's visual geometry, animations, and their frames' correctness."""

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from PIL import Image

import sensorless_ctrl as sc
from sensorless_ctrl.animation import MAX_TRIANGLES, TIP_COLOR, Animator, animate, robot_shapes
from sensorless_ctrl.cli import main
from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError, ResultFileError
from sensorless_ctrl.random_arm import random_arm_urdf
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.simulate import SimulationResult

URDF = Path(sc.__file__).parent / "data" / "catalyst5.urdf"


@pytest.fixture(scope="module")
def catalyst():
    return load_robot("catalyst5")


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """0.4 s of the paper's sensorless circle, saved and loaded back."""
    scen = sc.load_scenario(
        Path(sc.__file__).parent / "data" / "scenarios" / "paper_geometry_circle_super_twisting.toml"
    )
    result = scen.with_overrides({"duration_s": 0.4}).run()
    path = tmp_path_factory.mktemp("anim") / "run.npz"
    result.save(path)
    return path, SimulationResult.load(path)


def test_visual_geometry_leaves_the_dynamics_unchanged(catalyst):
    """The model built from the URDF with its <visual> elements removed has the same dynamics."""
    root = ET.parse(URDF).getroot()
    visuals = 0
    for link in root.iter("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
            visuals += 1
    assert visuals >= 6  # base, five links
    bare = pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))
    model = catalyst.model
    assert [model.inertias[j] == bare.inertias[j] for j in range(model.njoints)] == [True] * model.njoints
    d1, d2 = model.createData(), bare.createData()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, v, a = rng.uniform(-1, 1, (3, model.nv))
        np.testing.assert_array_equal(pin.rnea(model, d1, q, v, a), pin.rnea(bare, d2, q, v, a))
        np.testing.assert_array_equal(pin.crba(model, d1, q), pin.crba(bare, d2, q))


def test_catalyst_shapes_follow_the_dh_table(catalyst):
    """The upper arm's cylinder spans joint 2 to joint 3 (a2 = 0.254 m), whatever the configuration."""
    shapes = robot_shapes(catalyst)
    assert len(shapes) == 9
    model, data = catalyst.model, catalyst.model.createData()
    q = np.array([0.4, 0.7, -0.3, 0.5, 1.0])
    pin.framesForwardKinematics(model, data, q)
    link2 = model.getFrameId("link2")
    arm = [s for s in shapes if s.frame_id == link2 and np.ptp(s.vertices[:, 2]) > 0.25]
    assert len(arm) == 1
    pose = data.oMf[link2] * arm[0].placement
    ends = (pose.translation[:, None] + pose.rotation @ np.array([[0, 0, -0.127], [0, 0, 0.127]]).T).T
    joint2, joint3 = data.oMi[model.getJointId("joint2")].translation, data.oMi[model.getJointId("joint3")].translation
    np.testing.assert_allclose(sorted(map(tuple, ends)), sorted([tuple(joint2), tuple(joint3)]), atol=1e-12)


def _tip_pixel(animator, panel):
    """Centroid of the tip marker's pixels in the rendered canvas (x right, y up)."""
    canvas = animator.fig.canvas
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[:, :, :3].astype(int)
    target = np.array([int(TIP_COLOR[i : i + 2], 16) for i in (1, 3, 5)])
    ys, xs = np.nonzero(np.abs(image - target).sum(axis=2) < 60)
    bbox = panel["ax"].get_window_extent()
    inside = (xs >= bbox.x0) & (xs <= bbox.x1) & (image.shape[0] - ys >= bbox.y0) & (image.shape[0] - ys <= bbox.y1)
    assert inside.sum() > 5, "the tip marker is drawn"
    return np.array([xs[inside].mean(), image.shape[0] - ys[inside].mean()])


def _projected(panel, point):
    from mpl_toolkits.mplot3d import proj3d

    ax = panel["ax"]
    x, y, _ = proj3d.proj_transform(*point, ax.get_proj())
    return ax.transData.transform((x, y))


@pytest.mark.parametrize("frame", [0, 3, -1])
def test_drawn_tool_tip_is_where_forward_kinematics_puts_it(catalyst, short_run, frame):
    _, result = short_run
    animator = Animator([result, result], catalyst, fps=10)
    frame = frame % len(animator.samples)
    animator.draw(frame)
    k = animator.samples[frame]
    model, data = catalyst.model, catalyst.model.createData()
    pin.forwardKinematics(model, data, result.q[k])
    fk = pin.updateFramePlacement(model, data, model.getFrameId(catalyst.tool_frame)).translation
    for panel in animator.panels:
        drawn = np.array([c[0] for c in panel["tip"].get_data_3d()])
        np.testing.assert_allclose(drawn, fk, atol=1e-12)
    # In the pixels, too (a marker of 6 points is about 8 pixels across at 100 dpi).
    dpi_scale = animator.fig.dpi / 72
    for panel in animator.panels:
        assert np.linalg.norm(_tip_pixel(animator, panel) - _projected(panel, fk)) < 2.0 * dpi_scale
    readout = animator.panels[0]["readout"].get_text()
    assert re.search(rf"t = +{result.t_s[k]:.2f} s", readout)
    # the tool's position error, from Pinocchio's forward kinematics of the reference here
    pin.forwardKinematics(model, data, result.qd[k])
    ref = pin.updateFramePlacement(model, data, model.getFrameId(catalyst.tool_frame)).translation
    assert f"|e tool| = {1e3 * np.linalg.norm(ref - fk):.2g} mm" in readout
    assert f"max|e joint| = {np.abs(result.e[k]).max():.1e} rad" in readout


def test_gif_is_written_decimated_and_small(short_run, tmp_path):
    _, result = short_run
    info = result.animate(tmp_path / "run.gif", fps=10)
    assert info.geometry == "visual" and info.frames == 5  # 0.4 s at 10 fps, both ends
    with Image.open(info.path) as gif:
        assert gif.n_frames == 5
    assert info.bytes < 3e6
    assert [p.name for p in tmp_path.iterdir()] == ["run.gif"]  # nothing staged left


def test_stick_figure_for_a_robot_without_visual_geometry(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(random_arm_urdf(3, n_joints=4))
    robot = load_robot(path)
    assert robot_shapes(robot) == []
    t = np.linspace(0, 0.2, 21)
    q = np.tile(robot.q_rest, (t.size, 1)) + 0.1 * np.sin(t)[:, None]
    zeros = np.zeros((t.size, robot.nv))
    meta = {"robot": robot.name, "joint_names": list(robot.joint_names)}
    arrays = (t, q, zeros, zeros, q, q, zeros, q, zeros, zeros, zeros, np.zeros(t.size), zeros, zeros)
    result = SimulationResult(*arrays, np.zeros((t.size, 0)), meta)
    info = animate(result, tmp_path / "stick.gif", robot=robot)
    assert info.geometry == "stick" and info.path.stat().st_size > 0


def test_meshes_of_an_example_robot_data_arm_are_thinned():
    robot = load_robot("ur5")
    shapes = robot_shapes(robot)
    assert len(shapes) >= 6
    assert max(len(s.faces) for s in shapes) <= 2 * MAX_TRIANGLES


def test_bad_input_is_refused_clearly(catalyst, short_run, tmp_path, monkeypatch):
    path, result = short_run
    with pytest.raises(InvalidParameterError, match="gif or .mp4"):
        animate(result, tmp_path / "run.avi")
    with pytest.raises(ResultFileError, match="another robot"):
        animate(result, tmp_path / "run.gif", robot=load_robot("ur5"))
    truncated = tmp_path / "cut.npz"
    truncated.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(ResultFileError, match="truncated"):
        SimulationResult.load(truncated)
    with pytest.raises(InvalidParameterError, match="fps"):
        animate(result, tmp_path / "run.gif", fps=0)
    from matplotlib import animation as mpl_animation

    monkeypatch.setattr(mpl_animation.writers, "is_available", lambda name: False)
    with pytest.raises(MissingDependencyError, match="ffmpeg"):
        animate(result, tmp_path / "run.mp4")


def test_animate_command(short_run, tmp_path, capsys):
    path, _ = short_run
    out = tmp_path / "a.gif"
    assert main(["animate", str(path), str(path), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out and out.stat().st_size > 0
    assert main(["animate", str(path), "--out", str(out)]) == 2  # exists
    assert "--force" in capsys.readouterr().err
    assert main(["animate", str(path), "--out", str(out), "--force"]) == 0
    assert main(["animate", str(tmp_path / "none.npz"), "--out", str(tmp_path / "b.gif")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_collision_geometry_serves_when_there_is_no_visual_one(tmp_path):
    text = URDF.read_text().replace("<visual>", "<collision>").replace("</visual>", "</collision>")
    text = re.sub(r"<material name=\"\w+\"><color rgba=\"[^\"]+\"/></material>", "", text)
    path = tmp_path / "collision_only.urdf"
    path.write_text(text)
    assert len(robot_shapes(load_robot(path))) == 9
