"""Metrics against closed forms."""

import numpy as np
import pytest

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.metrics import convergence_time, iae, ise, itae, total_variation


def test_integrals_of_exponential():
    t = np.linspace(0, 40, 400001)
    e = np.exp(-t)[:, None]
    assert iae(t, e)[0] == pytest.approx(1.0, rel=1e-6)
    assert ise(t, e)[0] == pytest.approx(0.5, rel=1e-6)
    assert itae(t, e)[0] == pytest.approx(1.0, rel=1e-6)
    assert iae(t, -e)[0] == pytest.approx(1.0, rel=1e-6)


def test_convergence_time_of_exponential():
    t = np.linspace(0, 10, 100001)
    e = (0.1 * np.exp(-2 * t))[:, None]
    expected = np.log(0.1 / 1e-3) / 2
    assert convergence_time(t, e, 1e-3)[0] == pytest.approx(expected, abs=2e-4)
    assert np.isnan(convergence_time(t, np.ones((t.size, 1)), 0.5)[0])
    assert convergence_time(t, np.zeros((t.size, 1)), 0.5)[0] == 0.0


def test_total_variation():
    x = np.array([0.0, 1.0, -1.0, 2.0])[:, None]
    assert total_variation(x)[0] == 6.0


def test_bad_shapes():
    with pytest.raises(InvalidParameterError):
        iae(np.zeros(3), np.zeros((4, 1)))
