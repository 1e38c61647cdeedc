import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl.robot import load_robot

DATA = Path(__file__).parent / "data"


def pytest_configure(config):
    """One engine cache for the whole test session, shared by the xdist workers (they inherit it).

    Each law set compiles once per session, cold: a fresh folder, removed at the end, so the suite
    never reads or fills the user's own cache. ``SENSORLESS_CTRL_TEST_CACHE`` names a folder to keep
    between sessions instead (a warm run).
    """
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return  # a worker: the controller has set it
    kept = os.environ.get("SENSORLESS_CTRL_TEST_CACHE")
    folder = kept or tempfile.mkdtemp(prefix="sensorless-ctrl-test-engines-")
    config.stash[_CACHE_KEY] = (folder, not kept)
    os.environ["SENSORLESS_CTRL_CACHE"] = folder


def pytest_unconfigure(config):
    folder, temporary = config.stash.get(_CACHE_KEY, (None, False))
    if folder and temporary:
        shutil.rmtree(folder, ignore_errors=True)


_CACHE_KEY = pytest.StashKey[tuple]()


@pytest.fixture(scope="session")
def catalyst():
    return load_robot("catalyst5")


@pytest.fixture(scope="session")
def arm_continuous():
    return load_robot(DATA / "arm3_continuous.urdf")


@pytest.fixture(scope="session")
def arm_revolute():
    return load_robot(DATA / "arm3_revolute.urdf")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _no_debris(request):
    """No test may leave a ``.part`` file or a ``.partial`` folder in its temporary folder."""
    if "tmp_path" not in request.fixturenames:
        yield
        return
    root = request.getfixturevalue("tmp_path")
    yield
    left = [str(p.relative_to(root)) for p in root.rglob("*") if ".part" in p.name]
    assert not left, f"left behind: {left}"
