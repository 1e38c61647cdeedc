"""The 3D replay page: self-contained, and the arm really drawn in a real browser (headless Chromium)."""

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import sensorless_ctrl as sc
from sensorless_ctrl.cli import main
from sensorless_ctrl.errors import MissingDependencyError
from sensorless_ctrl.random_arm import random_arm_urdf
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.simulate import SimulationResult
from sensorless_ctrl.viewer import replay_html, write_html

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = Path(sc.__file__).parent / "data" / "scenarios"
    out = []
    for name in ("paper_geometry_circle_super_twisting.toml", "paper_geometry_circle_do_ctc.toml"):
        result = sc.load_scenario(base / name).with_overrides({"duration_s": 0.5}).run()
        path = tmp_path_factory.mktemp("view") / "result.npz"
        result.save(path)
        out.append((path, SimulationResult.load(path)))
    return out


def test_page_is_self_contained(runs, tmp_path):
    path = write_html([r for _, r in runs], tmp_path / "replay.html")
    page = path.read_text()
    assert "MeshCat.Viewer" in page and page.count("handle_command_bytearray") > 10
    assert not re.search(r"<(script|img|link)[^>]*\b(src|href)=", page)  # nothing fetched: one file
    assert path.stat().st_size < 5e6
    assert [p.name for p in tmp_path.iterdir()] == ["replay.html"]


def test_robot_without_visual_geometry_gets_a_stick_figure(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(random_arm_urdf(3, n_joints=4))
    robot = load_robot(urdf)
    t = np.linspace(0, 0.2, 11)
    q = np.tile(robot.q_rest, (t.size, 1))
    z = np.zeros((t.size, robot.nv))
    meta = {"robot": robot.name, "joint_names": list(robot.joint_names)}
    result = SimulationResult(t, q, z, z, q, q, z, q, z, z, z, np.zeros(t.size), z, z, np.zeros((t.size, 0)), meta)
    with_arm = replay_html(result, robot=robot)
    without = replay_html(result, robot=robot, arm=False)
    assert with_arm.count("handle_command_bytearray") > without.count("handle_command_bytearray")


def test_missing_extra_says_how_to_install(runs, monkeypatch):
    monkeypatch.setitem(sys.modules, "meshcat", None)
    with pytest.raises(MissingDependencyError, match=r"pip install -e '\.\[viz\]'"):
        replay_html(runs[0][1])


def test_view_command_writes_the_page(runs, tmp_path, capsys):
    out = tmp_path / "r.html"
    assert main(["view", str(runs[0][0]), str(runs[1][0]), "--html", str(out)]) == 0
    assert "offline" in capsys.readouterr().out and out.stat().st_size > 0
    assert main(["view", str(runs[0][0]), "--html", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


def _browser():
    found = next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)
    if found is None:
        if os.environ.get("SENSORLESS_CTRL_REQUIRE_BROWSER"):
            pytest.fail("headless Chromium is required here (SENSORLESS_CTRL_REQUIRE_BROWSER) but not installed")
        pytest.skip("no Chromium on this machine (CI installs it: .ci/run)")
    return found


def _screenshot(browser, page: Path, png: Path, profile: Path) -> np.ndarray:
    """Open ``page`` in headless Chromium (software WebGL) and return the screenshot's RGB pixels."""
    args = [
        browser, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", f"--user-data-dir={profile}", "--window-size=800,600",
        "--virtual-time-budget=3000", f"--screenshot={png}", page.as_uri(),
    ]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:  # the browser and its helpers go together
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert png.is_file(), "Chromium wrote no screenshot"
    with Image.open(png) as image:
        return np.asarray(image.convert("RGB")).astype(int)


def test_arm_is_drawn_in_a_real_browser(runs, tmp_path):
    """The page with the arm against the same page without it: the arm's pixels, where the arm stands."""
    browser = _browser()
    result = runs[0][1]
    shots = {}
    for arm in (True, False):
        page = write_html(result, tmp_path / f"arm_{arm}.html", arm=arm)
        shots[arm] = _screenshot(browser, page, tmp_path / f"arm_{arm}.png", tmp_path / f"profile_{arm}")
    diff = np.abs(shots[True] - shots[False]).sum(axis=2) > 60
    ys, xs = np.nonzero(diff)
    height, width = diff.shape
    assert diff.sum() > 0.005 * diff.size, "the arm covers a visible part of the picture"
    # The arm stands at the scene's origin, which the camera looks at: the middle of the picture.
    assert width / 4 < xs.mean() < 3 * width / 4 and height / 5 < ys.mean() < 4 * height / 5
    # Its colours are the URDF's (grey links, blue housings): not the background's.
    blue = (shots[True][..., 2] > shots[True][..., 0] + 40) & diff
    assert blue.sum() > 20
