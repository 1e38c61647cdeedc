"""Task-space paths, the time law, IK inside the limits and the joint reference."""

import numpy as np
import pytest

from sensorless_ctrl.errors import InvalidParameterError, InverseKinematicsError
from sensorless_ctrl.references.defaults import make_reference
from sensorless_ctrl.references.ik import IKOptions, solve_path_ik_cached
from sensorless_ctrl.references.paths import Circle, CustomPath, Rose, Segment, TimeLaw, timed
from sensorless_ctrl.references.task import TaskSpaceReference
from sensorless_ctrl.robot import load_robot


@pytest.fixture(scope="module")
def references():
    out = {}
    for robot_name in ("catalyst5", "ur5"):
        robot = load_robot(robot_name)
        for kind in ("circle", "rose"):
            out[robot_name, kind] = (robot, make_reference(robot, kind, 10.0))
    return out


@pytest.mark.parametrize("robot_name", ["catalyst5", "ur5"])
@pytest.mark.parametrize("kind", ["circle", "rose"])
def test_forward_kinematics_follows_the_path(references, robot_name, kind, rng):
    robot, ref = references[robot_name, kind]
    t = np.sort(rng.uniform(0, 10, 1000))
    q = ref.sample(t).q
    p = ref.tool_position(t)
    err = np.array([np.linalg.norm(robot.tool_position(qk) - pk) for qk, pk in zip(q, p)])
    assert err.max() < 1e-6


@pytest.mark.parametrize("robot_name", ["catalyst5", "ur5"])
@pytest.mark.parametrize("kind", ["circle", "rose"])
def test_reference_inside_limits_and_consistent(references, robot_name, kind):
    robot, ref = references[robot_name, kind]
    margin = ref.ik.margin_rad
    dt = 1e-4
    t = np.arange(0, 10, dt)
    theta, dtheta, ddtheta = ref.coordinates(t)
    assert np.all(theta >= robot.lower + margin - 1e-9) and np.all(theta <= robot.upper - margin + 1e-9)
    # Derivatives against central finite differences of the reference itself.
    fd1 = (theta[2:] - theta[:-2]) / (2 * dt)
    fd2 = (theta[2:] - 2 * theta[1:-1] + theta[:-2]) / dt**2
    scale1 = np.abs(dtheta).max() + 1e-3
    scale2 = np.abs(ddtheta).max() + 1e-3
    assert np.abs(fd1 - dtheta[1:-1]).max() < 1e-5 * scale1
    assert np.abs(fd2 - ddtheta[1:-1]).max() < 1e-3 * scale2
    # Continuity: no step larger than what the velocity explains.
    steps = np.abs(np.diff(theta, axis=0))
    assert np.all(steps <= dt * np.abs(dtheta).max(axis=0) * 1.001 + 1e-12)
    # Starts at rest.
    np.testing.assert_allclose(dtheta[0], 0, atol=1e-6)
    np.testing.assert_allclose(ddtheta[0], 0, atol=1e-4)


def test_paper_defaults_feasible(references):
    _, ref = references["catalyst5", "circle"]
    feas = ref.feasibility(differentiator_L=np.array([15, 5, 5, 5, 15.0]))
    assert feas.ok
    assert np.all(feas.peak_velocity < 3.67) and np.all(feas.peak_acceleration < 5)
    # Joint 1 never wraps: it stays far from ±180°.
    assert np.abs(ref.coordinates(np.linspace(0, 10, 2001))[0][:, 0]).max() < np.radians(30)
    _, rose = references["catalyst5", "rose"]
    assert rose.feasibility(differentiator_L=np.array([15, 5, 5, 5, 15.0])).ok
    assert "joint1" in feas.table()


def test_tool_points_down_on_the_catalyst(references):
    _, ref = references["catalyst5", "circle"]
    assert ref.solution.axis_error_rad.max() < 1e-6


def test_path_derivatives_match_finite_differences():
    phi = np.linspace(0, 2 * np.pi, 50)
    d = 1e-6
    for path in (
        Circle((0.1, 0.2, 0.3), (0.3, 0.2, 1.0), (1, 0, 0), 0.07),
        Rose(amplitude=0.05),
        Segment((0, 0, 0), (0.1, 0.2, 0.3)),
    ):
        fd1 = (path.position(phi + d) - path.position(phi - d)) / (2 * d)
        fd2 = (path.d_position(phi + d) - path.d_position(phi - d)) / (2 * d)
        np.testing.assert_allclose(path.d_position(phi), fd1, atol=1e-8)
        np.testing.assert_allclose(path.dd_position(phi), fd2, atol=1e-8)
    circle = Circle((0.1, 0.2, 0.3), (0.0, 0.0, 1.0), (1, 0, 0), 0.07)
    np.testing.assert_allclose(np.linalg.norm(circle.position(phi) - [0.1, 0.2, 0.3], axis=1), 0.07)
    rose = Rose((0, 0, 0.5), amplitude=0.05)
    r = np.linalg.norm(rose.position(phi)[:, :2], axis=1)
    np.testing.assert_allclose(r, 0.05 * np.abs(np.cos(2 * phi)), atol=1e-15)


def test_time_law():
    law = TimeLaw(period_s=4.0, ramp_s=1.0)
    t = np.linspace(0, 5, 50001)
    phi, dphi, ddphi = law(t)
    assert phi[0] == 0 and dphi[0] == 0 and ddphi[0] == 0
    np.testing.assert_allclose(dphi[t >= 1.0], 2 * np.pi / 4)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(phi, dt)[1:-1], dphi[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(dphi, dt)[1:-1], ddphi[1:-1], atol=1e-3)
    stop = TimeLaw(period_s=2.0, ramp_s=0.5, laps=2)
    t = np.linspace(0, 6, 60001)
    phi, dphi, ddphi = stop(t)
    assert stop.end_s == pytest.approx(4.5)
    assert phi[-1] == pytest.approx(4 * np.pi)
    assert dphi[-1] == 0 and ddphi[-1] == 0
    np.testing.assert_allclose(np.gradient(phi, t[1] - t[0])[1:-1], dphi[1:-1], atol=1e-6)


def test_stopping_reference_ends_at_rest(catalyst):
    from sensorless_ctrl.references.defaults import PAPER_PATHS

    path, _ = PAPER_PATHS["circle"]
    ref = TaskSpaceReference(catalyst, path, TimeLaw(4.0, 1.0, laps=1), 6.0, IKOptions(tool_axis=(0, 0, -1)))
    _, dtheta, _ = ref.coordinates(np.array([5.0, 5.5, 6.0]))
    np.testing.assert_allclose(dtheta, 0, atol=1e-6)


def test_unreachable_path_names_the_limit(catalyst):
    # Far below the shoulder with the tool down: q2 would need to go below 0.
    path = Circle(center=(0.30, 0.0, 0.30), radius=0.06)
    with pytest.raises(InverseKinematicsError, match=r"joint 'joint\d' needs .* beyond its limit") as info:
        TaskSpaceReference(catalyst, path, TimeLaw(4.0, 1.0), 5.0, IKOptions(tool_axis=(0, 0, -1)))
    assert info.value.joint.startswith("joint")
    assert info.value.time_s >= 0


def test_path_out_of_reach(catalyst):
    path = Circle(center=(2.0, 0.0, 0.5), radius=0.06)
    with pytest.raises(InverseKinematicsError, match="t = 0.0000 s"):
        TaskSpaceReference(catalyst, path, TimeLaw(4.0, 1.0), 5.0)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Circle(radius=0.0), "radius = 0.0"),
        (lambda: Circle(radius=-0.1), "radius = -0.1"),
        (lambda: Rose(amplitude=0.0), "amplitude"),
        (lambda: TimeLaw(period_s=0.0), "period_s"),
        (lambda: TimeLaw(period_s=-1.0), "period_s"),
        (lambda: TimeLaw(ramp_s=0.0), "ramp_s"),
        (lambda: Circle(plane_normal=(0, 0, 0)), "plane_normal"),
        (lambda: Segment((0, 0, 0), (0, 0, 0)), "end"),
        (lambda: IKOptions(margin_rad=-0.1), "margin_rad"),
    ],
)
def test_bad_path_parameters(make, match):
    with pytest.raises(InvalidParameterError, match=match):
        make()


def test_custom_path(catalyst):
    c = np.array([0.30, 0.0, 0.50])

    def p(phi):
        return c + np.outer(np.sin(phi), [0.0, 0.05, 0.0])

    def dp(phi):
        return np.outer(np.cos(phi), [0.0, 0.05, 0.0])

    def ddp(phi):
        return np.outer(-np.sin(phi), [0.0, 0.05, 0.0])

    ref = TaskSpaceReference(catalyst, CustomPath(p, dp, ddp), TimeLaw(4.0, 1.0), 3.0, IKOptions(tool_axis=(0, 0, -1)))
    t = np.linspace(0, 3, 101)
    got = np.array([catalyst.tool_position(q) for q in ref.sample(t).q])
    np.testing.assert_allclose(got, timed(ref.path, ref.time_law, t)[0], atol=1e-6)


def test_continuous_joint_robot_reference(arm_continuous):
    posture = (0.0, 0.6, -1.2)
    center = tuple(arm_continuous.tool_position(arm_continuous.from_coordinates(np.array(posture))))
    # A circle around the waist axis that turns the continuous joint through more than 2π.
    path = Circle(center=(0.0, 0.0, center[2]), radius=float(np.hypot(center[0], center[1])))
    ref = TaskSpaceReference(arm_continuous, path, TimeLaw(2.0, 0.5), 3.0, IKOptions(posture=posture))
    t = np.linspace(0, 3, 301)
    s = ref.sample(t)
    assert s.q.shape == (301, 4)
    got = np.array([arm_continuous.tool_position(q) for q in s.q])
    np.testing.assert_allclose(got, ref.tool_position(t), atol=1e-6)
    assert ref.coordinates(t)[0][-1, 0] > 2 * np.pi  # unwrapped waist angle


def test_the_reference_knows_its_duration():
    """simulate() past the reference once extrapolated its spline silently (q1 = −1322 rad at 5 s)."""
    import sensorless_ctrl as sc

    scenario = sc.load_scenario(sc.gentle_scenarios()[0]).with_overrides({"duration_s": 0.5})
    built = scenario.build()
    message = r"duration_s = 5\.0 .* at most the reference's duration, 0\.5 s"
    with pytest.raises(sc.InvalidParameterError, match=message):
        sc.simulate(built.plant, built.observer, built.controller, built.reference, 5.0, q0=built.q0)
    for t in (0.6, -0.1, float("nan")):
        with pytest.raises(sc.InvalidParameterError, match="times from 0 to the reference's duration"):
            built.reference.sample(np.array([0.0, t]))
    samples = built.reference.sample(np.array([0.0, 0.25, 0.5]))  # the whole span is served
    assert np.all(np.isfinite(samples.q))


def test_a_reference_built_again_reads_its_ik_from_the_cache_bit_for_bit(tmp_path, monkeypatch):
    """The path IK is stored under a hash of all it depends on; the same reference is not solved twice."""
    import sensorless_ctrl.references.ik as ik_mod

    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path))
    robot = load_robot("catalyst5")
    first = make_reference(robot, "circle", duration_s=1.0)
    assert len(list((tmp_path / "ik").glob("*.npz"))) == 1

    def refuse(*args, **kwargs):
        raise AssertionError("solved again")

    monkeypatch.setattr(ik_mod, "_solve", refuse)
    again = make_reference(robot, "circle", duration_s=1.0)
    for name in ("t_s", "theta", "residual_m", "axis_error_rad", "iterations", "locked"):
        assert np.array_equal(getattr(first.solution, name), getattr(again.solution, name)), name
    t = np.linspace(0, 1, 11)
    for a, b in zip(first.coordinates(t), again.coordinates(t)):
        assert np.array_equal(a, b)
    with pytest.raises(AssertionError, match="solved again"):  # another path is another key
        make_reference(robot, "rose", duration_s=1.0)
    (next((tmp_path / "ik").glob("*.npz"))).write_bytes(b"damaged")  # a damaged file is solved again
    monkeypatch.undo()
    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path))
    third = make_reference(robot, "circle", duration_s=1.0)
    assert np.array_equal(third.solution.theta, first.solution.theta)


def test_a_stored_ik_serves_a_shorter_run_of_its_path_and_is_continued_for_a_longer_one(tmp_path, monkeypatch):
    """Each sample is solved from the one before it: a stored solution's first samples are a shorter run's.

    Compared bit for bit with the path solved whole, without the cache; a path that starts at the
    same sample and then differs is solved on its own.
    """
    import sensorless_ctrl.references.ik as ik_mod

    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path))
    robot = load_robot("catalyst5")
    t = np.arange(300) * 2e-3
    p = np.stack([0.36 - 0.03 * (1 - np.cos(2 * t)), 0.03 * np.sin(2 * t), 0.5 - 0.01 * t], axis=1)
    bent = p.copy()
    bent[120:, 2] -= 0.01  # the same start, another path after it
    whole = {n: ik_mod.solve_path_ik(robot, t[:n], p[:n]) for n in (50, 200, 300)}
    whole_bent = ik_mod.solve_path_ik(robot, t[:150], bent[:150])
    calls = []
    solve = ik_mod._solve

    def counted(*args):
        calls.append(0 if args[-1] is None else len(args[-1].t_s))  # the samples continued from
        return solve(*args)

    def same(a, b):
        return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ik_mod._IK_FIELDS)

    monkeypatch.setattr(ik_mod, "_solve", counted)
    mid = solve_path_ik_cached(robot, t[:200], p[:200])
    assert calls == [0] and same(mid, whole[200])
    short = solve_path_ik_cached(robot, t[:50], p[:50])  # served by the first 50 samples: not solved
    assert calls == [0] and same(short, whole[50]) and len(short.t_s) == 50
    long = solve_path_ik_cached(robot, t, p)  # continued from the stored 200
    assert calls == [0, 200] and same(long, whole[300])
    other = solve_path_ik_cached(robot, t[:150], bent[:150])
    assert calls[-1] == 0 and same(other, whole_bent)
    assert len(list((tmp_path / "ik").glob("*.npz"))) == 3
