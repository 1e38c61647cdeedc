"""The super-twisting controller, Chen's DO-CTC and the other baselines, in closed loop."""

import numpy as np
import pytest

from sensorless_ctrl.controllers import (
    CONTROLLERS,
    ComputedTorque,
    DisturbanceObserverCTC,
    PDGravity,
    SlidingModeBoundaryLayer,
    SuperTwisting,
)
from sensorless_ctrl.errors import InvalidParameterError, UnknownNameError
from sensorless_ctrl.observers import OBSERVERS, TrueState
from sensorless_ctrl.plant import Disturbance, Plant, Sinusoid, Step
from sensorless_ctrl.references.joint import SinusoidalJointReference
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.simulate import simulate


def sine_reference(robot):
    return SinusoidalJointReference(robot, robot.q_rest, 0.15, [1.0, 0.8, 1.2, 0.9, 1.5])


def test_super_twisting_reaches_the_surface_in_finite_time(catalyst):
    ref = sine_reference(catalyst)
    ctl = SuperTwisting(catalyst, 1e-4)
    q0 = ref.sample(np.zeros(1)).q[0] + 0.05
    res = simulate(Plant(catalyst), TrueState(catalyst, 1e-4), ctl, ref, 2.0, q0=q0, v0=np.zeros(5))
    sigma = ctl.c * res.e + (res.dqd - res.v)
    abs_sigma = np.abs(sigma).max(axis=1)
    assert abs_sigma[0] > 0.1
    reached = np.flatnonzero(abs_sigma > 1e-4)[-1] + 1
    t_reach = res.t_s[reached]
    # The STA's reaching time is bounded; from |σ0| = 0.25 with a = 40, b = 150 it is well under 1 s.
    assert t_reach < 0.5
    # Then σ stays at the discretization level: O(b Ts²) plus the zero-order hold's O(Ts) drift.
    assert abs_sigma[reached:].max() < 1e-4
    # On the surface the error decays like exp(-c t).
    assert np.abs(res.e[-1]).max() < 1e-4


def test_chen_observer_converges_to_a_constant_disturbance(catalyst):
    d = Disturbance((Step((2,), 1.0, 0.2),))
    ctl = DisturbanceObserverCTC(catalyst, 1e-4)
    res = simulate(
        Plant(catalyst, disturbance=d),
        TrueState(catalyst, 1e-4),
        ctl,
        SinusoidalJointReference(catalyst, catalyst.q_rest, 0.05, 0.5),
        1.5,
    )
    d_hat = res.controller_state + ctl.K * res.v_hat
    # The plant is M q̈ + C q̇ + g + τd = τ, so the lumped disturbance is d = −τd.
    late = res.t_s > 0.5
    np.testing.assert_allclose(d_hat[late, 1], -1.0, atol=2e-3)
    np.testing.assert_allclose(np.delete(d_hat[late], 1, axis=1), 0.0, atol=2e-3)
    # Before the step it was zero (d̂(0) = 0).
    assert np.abs(d_hat[res.t_s < 0.2]).max() < 1e-3


def test_chen_observer_follows_a_slow_sinusoid(catalyst):
    amp, f = 0.5, 0.2
    d = Disturbance((Sinusoid((1,), amp, f),))
    ctl = DisturbanceObserverCTC(catalyst, 1e-4, observer_bandwidth_rad_s=50.0)
    res = simulate(
        Plant(catalyst, disturbance=d),
        TrueState(catalyst, 1e-4),
        ctl,
        SinusoidalJointReference(catalyst, catalyst.q_rest, 0.02, 0.5),
        3.0,
    )
    d_hat = res.controller_state[:, 0] + ctl.K[0] * res.v_hat[:, 0]
    late = res.t_s > 1.0
    err = d_hat[late] + res.tau_d[late, 0]
    w = 2 * np.pi * f
    # A first-order observer of bandwidth ~50 rad/s lags by about w / 50 of the amplitude.
    assert np.abs(err).max() < 3 * amp * w / 50
    assert np.corrcoef(d_hat[late], -res.tau_d[late, 0])[0, 1] > 0.999


def test_paper_circle_sensorless_inside_band_after_1_25_s():
    scen = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides({"duration_s": 4.0})
    res = scen.run()
    after = res.t_s >= 1.25
    # Payload steps to 1 kg at 2 s and a torque pulse hits at 3 s: the error stays within 5 mrad.
    assert np.abs(res.e[after]).max() < 5e-3
    assert np.abs(res.e[res.t_s < 0.01]).max() > 0.09  # it started 0.1 rad off


@pytest.mark.parametrize(
    "cls", [SuperTwisting, DisturbanceObserverCTC, ComputedTorque, PDGravity, SlidingModeBoundaryLayer]
)
def test_baselines_track_on_nominal_model(catalyst, cls):
    ref = sine_reference(catalyst)
    res = simulate(Plant(catalyst), TrueState(catalyst, 1e-4), cls(catalyst, 1e-4), ref, 1.5)
    assert np.abs(res.e[res.t_s > 1.0]).max() < 2e-2


@pytest.mark.parametrize(
    ("cls", "kwargs", "match"),
    [
        (SuperTwisting, {"a": -1.0}, "a = -1.0"),
        (SuperTwisting, {"b": 0.0}, "b = 0.0"),
        (SuperTwisting, {"c": [1.0, 2.0]}, "one value for each of the robot's 5 joints"),
        (DisturbanceObserverCTC, {"kp": [1, 2, 3, 4, -5]}, "kp"),
        (DisturbanceObserverCTC, {"observer_bandwidth_rad_s": 0}, "observer_bandwidth_rad_s"),
        (ComputedTorque, {"kd": float("nan")}, "finite"),
        (SlidingModeBoundaryLayer, {"phi": 0.0}, "phi"),
        (PDGravity, {"kp": [1.0] * 6}, "kp"),
    ],
)
def test_gain_validation(catalyst, cls, kwargs, match):
    with pytest.raises(InvalidParameterError, match=match):
        cls(catalyst, 1e-4, **kwargs)


def test_registries():
    assert {"super_twisting", "do_ctc", "computed_torque", "pd_gravity", "smc"} <= set(CONTROLLERS.names())
    assert {
        "levant",
        "levant_arbitrary",
        "finite_difference",
        "dirty_derivative",
        "high_gain",
        "velocity_sensor",
        "true_state",
    } <= set(OBSERVERS.names())
    with pytest.raises(UnknownNameError, match="unknown controller 'pid'"):
        CONTROLLERS.get("pid")


def test_paper_gains_are_defaults(catalyst):
    sta = SuperTwisting(catalyst, 1e-4)
    assert (sta.a.tolist(), sta.b.tolist(), sta.c.tolist()) == ([40.0] * 5, [150.0] * 5, [5.0] * 5)
    do = DisturbanceObserverCTC(catalyst, 1e-4)
    assert do.kp.tolist() == [375, 2375, 2375, 1375, 1125]
    assert do.kv.tolist() == [300, 700, 900, 300, 400]
