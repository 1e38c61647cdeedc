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


def _synthetic(t, e, tau, v_err):
    """A result whose errors and torques are given closed forms."""
    from sensorless_ctrl.simulate import SimulationResult

    zeros = np.zeros_like(e)
    v = np.ones_like(e)
    return SimulationResult(
        t_s=t,
        q=zeros,
        v=v,
        tau=tau,
        y=zeros,
        q_hat=zeros,
        v_hat=v - v_err,
        qd=e,
        dqd=zeros,
        ddqd=zeros,
        tau_d=zeros,
        payload_kg=np.zeros(t.size),
        e=e,
        e_hat_q=0.5 * e,
        controller_state=np.zeros((t.size, 0)),
    )


def test_compute_metrics_against_closed_forms():
    """Every metric of a run with e_j = a_j exp(-t/τ_j) and τ_j = A_j sin(ω t), from calculus."""
    from sensorless_ctrl.metrics import compute_metrics

    T, n = 6.0, 600001
    t = np.linspace(0.0, T, n)
    a, time_const = np.array([0.1, -0.2]), np.array([0.5, 1.0])
    amp, w = np.array([2.0, 3.0]), 2 * np.pi  # a whole number of periods in T
    e = a * np.exp(-t[:, None] / time_const)
    tau = amp * np.sin(w * t[:, None])
    v_err = np.cos(t)[:, None] * np.array([1.0, 2.0])
    m = compute_metrics(_synthetic(t, e, tau, v_err), band_rad=1e-3, t_settle_s=2.0)
    decay = 1 - np.exp(-T / time_const)
    np.testing.assert_allclose(m.iae, np.abs(a) * time_const * decay, rtol=1e-8)
    np.testing.assert_allclose(m.ise, a**2 * time_const / 2 * (1 - np.exp(-2 * T / time_const)), rtol=1e-8)
    itae = np.abs(a) * time_const**2 * (1 - np.exp(-T / time_const) * (1 + T / time_const))
    np.testing.assert_allclose(m.itae, itae, rtol=1e-8)
    np.testing.assert_allclose(m.peak_after, np.abs(a) * np.exp(-2.0 / time_const), rtol=1e-8)
    window = T - 2.0  # the mean over the window's samples tends to the integral's mean
    rms = np.sqrt(a**2 * time_const / 2 * (np.exp(-4.0 / time_const) - np.exp(-2 * T / time_const)) / window)
    np.testing.assert_allclose(m.rms_after, rms, rtol=1e-4)
    np.testing.assert_allclose(m.convergence_time_s, time_const * np.log(np.abs(a) / 1e-3), atol=2e-5)
    np.testing.assert_allclose(m.effort, amp**2 * T / 2, rtol=1e-8)
    np.testing.assert_allclose(m.tv_tau, 4 * amp * T, rtol=1e-6)  # 4 A per period
    np.testing.assert_allclose(m.peak_tau, amp, rtol=1e-8)
    np.testing.assert_allclose(m.rms_est_q_after, 0.5 * rms, rtol=1e-4)
    rms_v = np.sqrt((window / 2 + (np.sin(2 * T) - np.sin(4.0)) / 4) / window) * np.array([1.0, 2.0])
    np.testing.assert_allclose(m.rms_est_v_after, rms_v, rtol=1e-4)
    np.testing.assert_allclose(
        m.peak_est_v_after, np.abs(np.cos(np.linspace(2.0, T, 10**6))).max() * np.array([1.0, 2.0]), rtol=1e-6
    )
    assert m.band_rad == 1e-3 and m.t_settle_s == 2.0
    assert compute_metrics(_synthetic(t, e, tau, v_err), t_settle_s=100.0).t_settle_s == T  # clipped to the run


def test_compute_metrics_refuses_a_bad_band():
    from sensorless_ctrl.metrics import compute_metrics

    t = np.linspace(0, 1, 11)
    e = np.zeros((11, 1))
    with pytest.raises(InvalidParameterError, match="band_rad"):
        compute_metrics(_synthetic(t, e, e, e), band_rad=0.0)
    for bad in (float("nan"), float("inf"), -1e-3):
        with pytest.raises(InvalidParameterError, match="band_rad"):
            compute_metrics(_synthetic(t, e, e, e), band_rad=bad)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("-inf"), float("inf"), "2"])
def test_compute_metrics_refuses_a_bad_settling_time(bad):
    """A negative window start would make a window longer than the run look whole; nan had no window at all."""
    from sensorless_ctrl.metrics import compute_metrics

    t = np.linspace(0, 1, 11)
    e = np.zeros((11, 1))
    with pytest.raises(InvalidParameterError, match="t_settle_s") as exc:
        compute_metrics(_synthetic(t, e, e, e), t_settle_s=bad)
    assert "a finite time >= 0" in str(exc.value)


def test_the_chattering_filter_is_scipys_bit_for_bit_and_a_process_that_finds_it_cached_imports_no_scipy_signal(
    tmp_path, monkeypatch
):
    import os
    import subprocess
    import sys

    from scipy.signal import butter, lfilter_zi

    from sensorless_ctrl import metrics

    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path))
    metrics._filter_coefficients.cache_clear()
    b0, a0 = butter(2, 50.0, btype="highpass", fs=1.0 / 1.25e-4)
    for _ in range(2):  # computed and stored, then read back (the in-memory cache cleared in between)
        b, a, zi = metrics.chatter_filter(1.25e-4)
        assert b.tobytes() == np.asarray(b0).tobytes() and a.tobytes() == np.asarray(a0).tobytes()
        assert zi.tobytes() == np.asarray(lfilter_zi(b0, a0)).tobytes()
        metrics._filter_coefficients.cache_clear()
    (stored,) = (tmp_path / "filters").iterdir()
    code = (
        "import sys; from sensorless_ctrl.metrics import chatter_filter; b, a, zi = chatter_filter(1.25e-4); "
        "print('scipy.signal' in sys.modules, b.tobytes().hex())"
    )
    env = {**os.environ, "SENSORLESS_CTRL_CACHE": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    ).stdout.split()
    assert out == ["False", np.asarray(b0).tobytes().hex()]
    stored.write_text("{damaged")  # a damaged entry is computed again, and rewritten
    metrics._filter_coefficients.cache_clear()
    assert metrics.chatter_filter(1.25e-4)[0].tobytes() == np.asarray(b0).tobytes()
    assert stored.read_text().startswith('{"b"')
    metrics._filter_coefficients.cache_clear()
