from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl.robot import load_robot

DATA = Path(__file__).parent / "data"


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
