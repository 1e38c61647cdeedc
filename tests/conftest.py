import fcntl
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
    shared = tempfile.mkdtemp(prefix="sensorless-ctrl-test-shared-")
    config.stash[_CACHE_KEY] = (folder, not kept, shared)
    os.environ["SENSORLESS_CTRL_CACHE"] = folder
    os.environ[_SHARED_ENV] = shared


def pytest_unconfigure(config):
    folder, temporary, shared = config.stash.get(_CACHE_KEY, (None, False, None))
    if folder and temporary:
        shutil.rmtree(folder, ignore_errors=True)
    if shared:
        shutil.rmtree(shared, ignore_errors=True)


_SHARED_ENV = "SENSORLESS_CTRL_TEST_SHARED"


def shared_output(name, build):
    """The folder ``name``, built once per test session by ``build(folder)`` and read by every xdist worker.

    For outputs that tests only read (a study, say): the first worker to ask builds it under a lock,
    the others wait for it instead of building their own copy.
    """
    root = Path(os.environ[_SHARED_ENV])
    out = root / name / "out"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / name / "done").exists():
            shutil.rmtree(root / name, ignore_errors=True)
            (root / name).mkdir()
            build(out)
            (root / name / "done").touch()
    return out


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
