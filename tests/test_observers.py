"""The Levant differentiators and the baseline velocity estimators."""

import numpy as np
import pytest

from sensorless_ctrl.errors import InvalidParameterError, UndeclaredReadError
from sensorless_ctrl.observers import (
    ArbitraryOrderDifferentiator,
    DirtyDerivative,
    FiniteDifference,
    HighGainObserver,
    LevantDifferentiator,
    TrueState,
    VelocitySensor,
    observer_label,
)
from sensorless_ctrl.robot import load_robot

H = 1e-4


def signal(t):
    return np.sin(t) + 0.5 * np.sin(3 * t), np.cos(t) + 1.5 * np.cos(3 * t)  # |f''| <= 5.5


def run(observer, y, q=None, v=None):
    """Feed measurements y (N, n) to an observer; returns the velocity estimates (N, n)."""
    n = y.shape[1]
    zeros = np.zeros(n)

    def meas(k):
        return observer.measurement(y[k], None, zeros if q is None else q[k], zeros if v is None else v[k])

    ops = observer.ops
    state, _, vh = observer.start(ops, meas(0))
    out = [vh]
    for k in range(1, len(y)):
        state, _, vh = observer.update(ops, state, meas(k))
        out.append(vh)
    return np.array(out)


@pytest.fixture(scope="module")
def robot1():
    """A robot used only for its dimension (5 joints)."""
    return load_robot("catalyst5")


def levant(robot, L, scheme="implicit", lambda0=1.1, lambda1=1.5, h=H):
    return LevantDifferentiator(robot, h, lambda0=lambda0, lambda1=lambda1, L=L, scheme=scheme)


def convergence_time(t, err, bound):
    outside = np.flatnonzero(np.abs(err) > bound)
    return t[outside[-1] + 1] if outside.size else t[0]


@pytest.mark.parametrize("scheme", ["implicit", "explicit"])
def test_velocity_error_reaches_order_Lh(robot1, scheme):
    t = np.arange(0, 4, H)
    f, df = signal(t)
    L = 11.0
    vh = run(levant(robot1, L, scheme), np.tile(f[:, None], 5))
    err = vh[:, 0] - df
    bound = 10 * L * H  # "of order L h"
    t_conv = convergence_time(t, err, bound)
    assert t_conv < 2.0  # reached in finite time, and stays until the end
    assert np.abs(err[t >= t_conv]).max() <= bound


def test_convergence_faster_with_larger_L(robot1):
    t = np.arange(0, 4, H)
    f, df = signal(t)
    times = []
    for L in (8.0, 30.0, 120.0):
        vh = run(levant(robot1, L), np.tile(f[:, None], 5))
        times.append(convergence_time(t, vh[:, 0] - df, 0.01))
    assert times[0] > times[1] > times[2]


def test_velocity_error_grows_like_sqrt_noise(robot1):
    """Levant's bound: |error| ~ sqrt(eps L). The slope of log(error) against log(eps) is 1/2.

    The tolerance (0.35 to 0.65) allows for the discretization term ~L h (1e-3 here, 10 times
    smaller than the smallest noise term) and for the noise realization; a linear filter's error
    would grow with slope 1.
    """
    t = np.arange(0, 3, H)
    f, df = signal(t)
    L = 11.0
    eps = np.array([1e-5, 1e-4, 1e-3])
    errs = []
    rng = np.random.default_rng(7)
    for e in eps:
        y = f[:, None] + rng.uniform(-e, e, (t.size, 5))
        vh = run(levant(robot1, L), y)
        errs.append(np.abs(vh[t > 1.5] - df[t > 1.5, None]).max())
    slope = np.polyfit(np.log(eps), np.log(errs), 1)[0]
    assert errs[0] < errs[1] < errs[2]
    assert 0.35 < slope < 0.65


def test_implicit_scheme_does_not_chatter(robot1):
    t = np.arange(0, 6, H)
    f, df = signal(t)
    y = np.tile(f[:, None], 5)
    paper = {"lambda0": 20.0, "lambda1": 5.0}
    v_exp = run(levant(robot1, 15.0, "explicit", **paper), y)[:, 0]
    v_imp = run(levant(robot1, 15.0, "implicit", **paper), y)[:, 0]
    after = t > 2.0
    tv_true = np.abs(np.diff(df[after])).sum()
    tv_exp = np.abs(np.diff(v_exp[after])).sum()
    tv_imp = np.abs(np.diff(v_imp[after])).sum()
    assert tv_exp > 20 * tv_imp
    assert tv_imp == pytest.approx(tv_true, rel=0.05)
    assert np.abs(v_imp[after] - df[after]).max() < np.abs(v_exp[after] - df[after]).max() / 10


def test_arbitrary_order_estimates_the_second_derivative(robot1):
    t = np.arange(0, 5, H)
    f = 0.5 * t**2 - 0.1 * t**3 + np.sin(2 * t)
    d2f = 1.0 - 0.6 * t - 4 * np.sin(2 * t)  # |f'''| <= 8.6
    obs = ArbitraryOrderDifferentiator(robot1, H, order=2, L=20.0)
    state, _, _ = obs.start(obs.ops, obs.measurement(np.full(5, f[0])))
    acc = []
    for k in range(1, t.size):
        state, _, _ = obs.update(obs.ops, state, obs.measurement(np.full(5, f[k])))
        acc.append(obs.derivatives(state)[1][0])
    acc = np.array(acc)
    late = t[1:] > 3.0
    assert np.abs(acc[late] - d2f[1:][late]).max() < 0.05


def test_arbitrary_order_one_matches_first_order(robot1):
    t = np.arange(0, 1, H)
    f, _ = signal(t)
    y = np.tile(f[:, None], 5)
    a = run(ArbitraryOrderDifferentiator(robot1, H, order=1, L=11.0), y)
    b = run(levant(robot1, 11.0, "explicit"), y)
    np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lambda0": 1.0}, "λ0 L must exceed"),
        ({"lambda0": 0.5}, "lambda0"),
        ({"L": 0.0}, "L = 0.0"),
        ({"L": -2.0}, "L = -2.0"),
        ({"lambda1": [1.0, 2.0]}, "one value for each of the robot's 5 joints"),
        ({"scheme": "rk4"}, "scheme"),
    ],
)
def test_differentiator_validation(robot1, kwargs, match):
    with pytest.raises(InvalidParameterError, match=match):
        LevantDifferentiator(robot1, H, **kwargs)


def test_arbitrary_order_validation(robot1):
    with pytest.raises(InvalidParameterError, match="order"):
        ArbitraryOrderDifferentiator(robot1, H, order=6)
    with pytest.raises(InvalidParameterError, match="gains"):
        ArbitraryOrderDifferentiator(robot1, H, order=2, gains=(1.1, 1.5))


def test_paper_table2_is_the_default(robot1):
    obs = LevantDifferentiator(robot1, H)
    assert obs.lambda1.tolist() == [5.0, 15.0, 5.0, 2.5, 5.0]
    assert obs.L.tolist() == [15.0, 5.0, 5.0, 5.0, 15.0]
    assert obs.lambda0.tolist() == [20.0] * 5


@pytest.mark.parametrize(
    "make",
    [
        lambda r: FiniteDifference(r, 1e-3),
        lambda r: DirtyDerivative(r, 1e-3, 200.0),
        lambda r: HighGainObserver(r, 1e-3, 0.01),
    ],
)
def test_linear_estimators_recover_a_ramp(robot1, make):
    t = np.arange(0, 1, 1e-3)
    slope = np.array([0.5, -1.0, 2.0, 0.1, 3.0])
    y = 0.2 + np.outer(t, slope)
    vh = run(make(robot1), y)
    np.testing.assert_allclose(vh[-1], slope, rtol=1e-6)


def test_dirty_derivative_is_a_first_order_filter(robot1):
    # For a sinusoid, the steady-state gain is w / sqrt(w^2 + wc^2) (discretization aside).
    wc, w, dt = 50.0, 20.0, 1e-4
    t = np.arange(0, 2, dt)
    vh = run(DirtyDerivative(robot1, dt, wc), np.tile(np.sin(w * t)[:, None], 5))[:, 0]
    gain = np.abs(vh[t > 1.5]).max() / w
    assert gain == pytest.approx(wc / np.hypot(w, wc), rel=0.01)


def test_sensor_and_oracle(robot1):
    obs = VelocitySensor(robot1, 1e-3)
    _, q, v = obs.update(obs.ops, None, obs.measurement(np.ones(5), np.full(5, 2.0), np.zeros(5), np.zeros(5)))
    assert v.tolist() == [2.0] * 5 and q.tolist() == [1.0] * 5
    assert "velocity_sensor" in obs.reads and not obs.oracle
    oracle = TrueState(robot1, 1e-3)
    _, q, v = oracle.update(oracle.ops, None, oracle.measurement(np.ones(5), None, np.full(5, 3.0), np.full(5, 4.0)))
    assert q.tolist() == [3.0] * 5 and v.tolist() == [4.0] * 5
    assert oracle.oracle and observer_label(oracle) == "true_state (oracle)" == observer_label("true_state")
    assert observer_label(obs) == "velocity_sensor"


def test_measurement_holds_only_what_is_declared(robot1):
    """A differentiator's measurement has no velocity and no true state; reading them is an error."""
    obs = LevantDifferentiator(robot1, 1e-3)
    meas = obs.measurement(np.ones(5), np.full(5, 2.0), np.zeros(5), np.full(5, 9.0))
    assert meas.position.tolist() == [1.0] * 5
    with pytest.raises(UndeclaredReadError, match="does not declare 'velocity_sensor'"):
        _ = meas.velocity
    with pytest.raises(UndeclaredReadError, match="does not declare 'truth'"):
        _ = meas.true_v
    with pytest.raises(UndeclaredReadError, match="truth"):
        _ = VelocitySensor(robot1, 1e-3).measurement(np.ones(5), np.ones(5), np.ones(5), np.ones(5)).true_q


@pytest.mark.parametrize("scheme", ["implicit", "explicit"])
def test_differentiator_on_a_continuous_joint(arm_continuous, arm_revolute, scheme):
    """On the manifold the differentiator gives the same estimate as on unwrapped angles."""
    t = np.arange(0, 2, H)
    theta = np.stack([3.0 + 2.0 * t, 0.1 * np.sin(t), 0.2 * np.cos(t)], axis=1)  # waist crosses +pi
    est = []
    for robot in (arm_continuous, arm_revolute):
        obs = LevantDifferentiator(robot, H, L=10.0, scheme=scheme)
        y = robot.from_coordinates(theta)
        est.append(run(obs, y))
    np.testing.assert_allclose(est[0], est[1], atol=1e-7)
