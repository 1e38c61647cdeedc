"""The Catalyst's description, loading robots, perturbed copies."""

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from sensorless_ctrl.errors import InvalidParameterError, RobotLoadError, UnknownNameError
from sensorless_ctrl.robot import BUNDLED_URDF_DIR, load_robot

TABLE1_MASS = [5.47, 2.09, 1.36, 0.006, 0.6]
TABLE1_INERTIA = [0.08822, 0.03370, 0.02193, 0.02193, 0.00000039]
# COM of each link in its joint frame: lc along the link (SPEC §1).
TABLE1_COM = [(0, 0, 0.127), (0.127, 0, 0), (0.127, 0, 0), (0, -0.0254, 0), (0, 0, 0.005)]
LIMITS_DEG = [(-180, 180), (0, 110), (-35, 90), (-110, 110), (-180, 180)]
DH = [(0.254, 0.0, np.pi / 2), (0.0, 0.254, 0.0), (0.0, 0.254, 0.0), (0.0, 0.0, np.pi / 2), (0.0508, 0.0, 0.0)]


def dh_tool_position(q):
    """Standard DH forward kinematics of SPEC §1, written independently of the URDF."""
    T = np.eye(4)
    for qi, (d, a, alpha) in zip(q, DH):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        A = np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
        T = T @ A
    return (T @ np.array([0, 0, 0.01, 1.0]))[:3]


def test_urdf_has_table1_values_exactly():
    model = pin.buildModelFromUrdf(str(BUNDLED_URDF_DIR / "catalyst5.urdf"))
    assert model.nq == 5
    for j in range(5):
        inertia = model.inertias[j + 1]
        assert inertia.mass == TABLE1_MASS[j]
        np.testing.assert_allclose(inertia.lever, TABLE1_COM[j], rtol=0, atol=1e-15)  # to round-off
        # Pinocchio stores the inertia about the COM.
        np.testing.assert_allclose(inertia.inertia, np.eye(3) * TABLE1_INERTIA[j], rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            [model.lowerPositionLimit[j], model.upperPositionLimit[j]], np.radians(LIMITS_DEG[j]), atol=1e-12
        )


def test_urdf_file_in_urdf_folder_is_the_bundled_one():
    from pathlib import Path

    top = Path(__file__).resolve().parents[1] / "urdf" / "catalyst5.urdf"
    assert top.read_text() == (BUNDLED_URDF_DIR / "catalyst5.urdf").read_text()
    ET.parse(top)  # well-formed XML


def test_limits_visible(catalyst):
    np.testing.assert_allclose(catalyst.velocity_limit[:3], 3.67)
    assert np.all(np.isfinite(catalyst.effort_limit)) and np.all(catalyst.effort_limit > 0)
    np.testing.assert_allclose(np.degrees(catalyst.lower), [lo for lo, _ in LIMITS_DEG])
    np.testing.assert_allclose(np.degrees(catalyst.upper), [hi for _, hi in LIMITS_DEG])


def test_tool_frame_matches_dh(catalyst, rng):
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 5)
        np.testing.assert_allclose(catalyst.tool_position(q), dh_tool_position(q), atol=1e-12, rtol=0)
    np.testing.assert_allclose(catalyst.tool_position(np.zeros(5)), [0.508, 0, 0.254 - 0.0608], atol=1e-15)


def test_aba_matches_crba_and_rnea(catalyst, rng):
    model = catalyst.model
    data = model.createData()
    for _ in range(20):
        q, v, tau = rng.uniform(-1, 1, (3, 5))
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.rnea(model, data, q, v, np.zeros(5))
        expected = np.linalg.solve(M, tau - nle)
        np.testing.assert_allclose(pin.aba(model, data, q, v, tau), expected, rtol=1e-9, atol=1e-9)


def test_payload_adds_mass_and_gravity_like_a_point_mass(catalyst, rng):
    m = 0.8
    loaded = catalyst.with_payload(m)
    assert loaded.total_mass == pytest.approx(catalyst.total_mass + m, abs=1e-12)
    d0, d1 = catalyst.model.createData(), loaded.model.createData()
    for _ in range(20):
        q = rng.uniform(-1, 1, 5)
        g0 = pin.computeGeneralizedGravity(catalyst.model, d0, q)
        g1 = pin.computeGeneralizedGravity(loaded.model, d1, q)
        J = pin.computeFrameJacobian(catalyst.model, d0, q, catalyst.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        np.testing.assert_allclose(g1 - g0, J.T @ np.array([0, 0, m * 9.81]), atol=1e-12)


def test_payload_adds_to_the_link_and_can_be_removed(catalyst):
    joint = catalyst.model.frames[catalyst.tool_frame_id].parentJoint
    before = catalyst.model.inertias[joint]
    loaded = catalyst.with_payload(1.0)
    after = loaded.model.inertias[joint]
    assert after.mass == pytest.approx(before.mass + 1.0)
    # The link's own rotational inertia is kept (about the new COM it can only grow).
    assert np.all(np.linalg.eigvalsh(after.matrix()[3:, 3:]) >= np.linalg.eigvalsh(before.matrix()[3:, 3:]) - 1e-12)
    back = loaded.with_payload(0.0)
    np.testing.assert_allclose(back.model.inertias[joint].matrix(), before.matrix(), atol=1e-15)
    again = back.with_payload(0.5).with_payload(0.5)
    assert again.total_mass == pytest.approx(catalyst.total_mass + 0.5)
    # The nominal model is never mutated.
    assert catalyst.model.inertias[joint].mass == before.mass


def test_perturbed_scales_masses_and_inertias(catalyst):
    factors = [1.1, 0.9, 1.05, 0.95, 1.0]
    p = catalyst.with_payload(0.3).perturbed(factors)
    for j in range(5):
        a, b = catalyst.model.inertias[j + 1], p.model.inertias[j + 1]
        if j < 4:
            assert b.mass == pytest.approx(a.mass * factors[j])
            np.testing.assert_allclose(b.inertia, a.inertia * factors[j])
            np.testing.assert_allclose(b.lever, a.lever)
    assert p.payload_kg == 0.3
    assert p.with_payload(0).total_mass == pytest.approx(sum(np.array(TABLE1_MASS) * factors))
    assert catalyst.total_mass == pytest.approx(sum(TABLE1_MASS))


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: load_robot("no_such_robot"), UnknownNameError, "unknown robot 'no_such_robot'"),
        (lambda: load_robot("/nonexistent/arm.urdf"), RobotLoadError, "does not exist"),
        (lambda: load_robot("catalyst5", tool_frame="nope"), UnknownNameError, "unknown frame 'nope'"),
        (lambda: load_robot().with_payload(-1.0), InvalidParameterError, "payload_kg = -1.0"),
        (lambda: load_robot().perturbed([1, 1, 0, 1, 1]), InvalidParameterError, "mass_factors"),
        (lambda: load_robot().perturbed([1, 1]), InvalidParameterError, "one per joint"),
    ],
)
def test_bad_inputs_raise_package_errors(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_example_robot_data_arms_load():
    ur5 = load_robot("ur5")
    assert ur5.nv == 6 and ur5.tool_frame == "tool0"
    panda = load_robot("panda")
    assert panda.nv == 7  # fingers locked
    assert not any("finger" in name for name in panda.joint_names)


def test_continuous_joint_robot(arm_continuous):
    assert arm_continuous.nq == 4 and arm_continuous.nv == 3
    assert arm_continuous.continuous.tolist() == [True, False, False]
    theta = np.array([3.0, 0.2, -0.4])
    q = arm_continuous.from_coordinates(theta)
    np.testing.assert_allclose(arm_continuous.to_coordinates(q), theta)
    dq = np.array([0.5, 0.1, 0.0])
    q2 = arm_continuous.integrate(q, dq)
    np.testing.assert_allclose(arm_continuous.difference(q, q2), dq, atol=1e-12)


@pytest.mark.parametrize("name", ["ur5", "xarm7", "bravo7_no_ee", "talos_arm", "double_pendulum_continuous"])
def test_an_example_arm_is_loaded_without_its_meshes_and_is_the_loaders_model(name):
    """The model read without geometry is the one example-robot-data's loader builds: every joint,
    body, frame and limit, its rotor parameters and its reference posture, bit for bit."""
    import example_robot_data as erd
    from example_robot_data.robots_loader import ROBOTS

    from sensorless_ctrl.robot import _erd_model_only

    fast = _erd_model_only(ROBOTS[name])
    assert fast is not None
    model, q0 = fast
    wrapper = erd.load(name)
    want = wrapper.model
    assert list(model.names) == list(want.names) and np.array_equal(q0, wrapper.q0)
    for a, b in zip(model.jointPlacements, want.jointPlacements):
        assert np.array_equal(a.homogeneous, b.homogeneous)
    for a, b in zip(model.inertias, want.inertias):
        assert np.array_equal(a.toDynamicParameters(), b.toDynamicParameters())
    for field in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit", "armature",
                  "rotorInertia", "rotorGearRatio"):  # fmt: skip
        assert np.array_equal(getattr(model, field), getattr(want, field)), field
    assert [f.name for f in model.frames] == [f.name for f in want.frames]
    for a, b in zip(model.frames, want.frames):
        assert np.array_equal(a.placement.homogeneous, b.placement.homogeneous) and a.parentJoint == b.parentJoint


def test_a_loader_that_does_more_is_loaded_whole():
    from example_robot_data.robots_loader import ROBOTS

    from sensorless_ctrl.robot import _erd_model_only

    assert _erd_model_only(ROBOTS["panda_collision"]) is None  # its loader has its own __init__
    robot = load_robot("panda_collision")
    assert robot.nv == 7
