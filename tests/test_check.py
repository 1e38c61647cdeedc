"""Any serial arm out of the box: tool frames, default paths, scaled gains, and ``check``.

The pass criterion is the issue's: the default sensorless loop (super-twisting with the Levant
differentiator, 0.5 kg payload step at 1 s, position noise 1e-4 rad) holds max |e| < 5 mrad
after 1.5 s of a 2 s run. Only that loop runs in the tests (the command runs three).
"""

import warnings

import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.check import LOOPS, SERVED_RAD, check_robot
from sensorless_ctrl.cli import main
from sensorless_ctrl.gains import RECOVERY_S, perturbation_bound, scaled_gains
from sensorless_ctrl.random_arm import random_arm_urdf
from sensorless_ctrl.references.defaults import choose_workspace, search_workspace
from sensorless_ctrl.robot import known_robots, load_robot, positional_rank
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

#: Fixed-base serial arms of example-robot-data besides those ``list`` shows.
OTHER_ARMS = ["baxter", "bravo7_no_ee", "panda_collision", "talos_arm", "tiago_no_hand", "ur5_gripper"]


def served(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return check_robot(name, loops=LOOPS[:1])


@pytest.mark.parametrize("name", known_robots() + OTHER_ARMS)
def test_every_listed_and_example_arm_is_served(name):
    report = served(name)
    assert report.served, report.table()
    assert max(report.errors_rad[LOOPS[0][0]]) < SERVED_RAD


def test_an_arm_that_cannot_trace_a_plane_path_is_rejected_with_the_reason(capsys):
    # asr_twodof: two joints whose tool moves on a sphere, never in a plane.
    assert main(["check", "asr_twodof"]) == 1
    out = capsys.readouterr().out
    assert "not served" in out and "curved surface" in out and "Traceback" not in out
    assert main(["check", "no_such_robot"]) == 2  # a typo is a usage error, not a verdict on an arm
    assert "unknown robot 'no_such_robot'" in capsys.readouterr().err


@pytest.mark.parametrize("seed", range(20))
def test_random_arms_are_served(seed, tmp_path):
    """Each of 20 random arms is served (one test each, so the workers share them).

    Stronger than the ≥ 95 % asked of the defaults: measured, the worst of the 20 keeps 4.0 mrad
    (seed 2) against the 5 mrad bound, a margin far above any machine's last-digit spread. An arm
    that is not served must say why.
    """
    path = tmp_path / f"arm{seed}.urdf"
    path.write_text(random_arm_urdf(seed))
    report = served(str(path))
    assert report.served or report.reason
    assert report.served, report.reason


def test_random_arm_is_deterministic_and_varied():
    assert random_arm_urdf(3) == random_arm_urdf(3)
    assert random_arm_urdf(3) != random_arm_urdf(4)
    sizes = {load_robot_text(random_arm_urdf(s)).nv for s in range(12)}
    assert len(sizes) >= 3 and min(sizes) >= 3 and max(sizes) <= 7


def load_robot_text(text, tmp=[]):  # noqa: B006 - a cache of one folder
    import tempfile
    from pathlib import Path

    if not tmp:
        tmp.append(Path(tempfile.mkdtemp()))
    path = tmp[0] / f"a{abs(hash(text))}.urdf"
    path.write_text(text)
    return load_robot(path)


def _link(name, mass=1.0):
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 0.1"/><mass value="{mass}"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )


def _joint(name, parent, child, axis, xyz="0 0 0.2", kind="revolute"):
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="{axis}"/><limit lower="-2.5" upper="2.5" effort="50" velocity="2"/></joint>'
    )


ARM_WITH_FINGER = (
    '<?xml version="1.0"?><robot name="arm_with_finger"><link name="base"/>'
    + _link("l1")
    + _link("l2")
    + _link("l3")
    + _link("finger", 0.05)
    + '<link name="ee"/>'
    + _joint("j1", "base", "l1", "0 0 1", "0 0 0.1")
    + _joint("j2", "l1", "l2", "0 1 0")
    + _joint("j3", "l2", "l3", "0 1 0")
    + '<joint name="ee_joint" type="fixed"><parent link="l3"/><child link="ee"/><origin xyz="0 0 0.2"/></joint>'
    + _joint("finger_joint", "ee", "finger", "1 0 0", "0 0 0.02")
    + "</robot>"
)


def test_tool_frame_prefers_an_end_effector_and_locks_the_fingers():
    tiago = load_robot("tiago")
    assert tiago.tool_frame == "hand_tool_link"
    assert tiago.nv == 8 and any("hand_index" in j for j in tiago.locked_joints)
    psyonic = load_robot("alex_psyonic_hands")
    assert "Wrist" in psyonic.tool_frame and not any(w in psyonic.tool_frame for w in ("index", "ring", "anchor"))
    # A frame named for the end effector wins over a deeper finger; the finger joint is locked.
    arm = load_robot_text(ARM_WITH_FINGER)
    assert arm.tool_frame == "ee" and arm.locked_joints == ("finger_joint",) and arm.nv == 3
    assert load_robot("tiago", tool_frame="arm_7_link").tool_frame == "arm_7_link"


def test_a_tool_on_the_last_joint_axis_moves_to_the_link_centre_of_mass():
    pendulum = load_robot("double_pendulum")
    assert pendulum.tool_frame == "tool_com"
    assert positional_rank(pendulum.model, pendulum.tool_frame_id) == 2


def test_rest_posture_is_wrapped_into_the_limits():
    kinova = load_robot("kinova")
    theta = kinova.to_coordinates(kinova.q_rest)
    bounded = np.isfinite(kinova.lower)
    assert np.all(theta[bounded] >= kinova.lower[bounded]) and np.all(theta[bounded] <= kinova.upper[bounded])


def test_workspace_choice_is_seeded_and_a_planar_arm_gets_its_plane():
    ur5 = load_robot("ur5")
    a, b = search_workspace(ur5, "circle"), search_workspace(ur5, "circle")  # two searches, not the memo
    assert a.path == b.path and a.size_m == 0.05
    # The remembered choice is the search's, for this model content and nothing else.
    assert choose_workspace(ur5, "circle") == a
    assert choose_workspace(load_robot("ur5"), "circle") is choose_workspace(ur5, "circle")
    assert choose_workspace(ur5, "circle", seed=1) is not choose_workspace(ur5, "circle")
    pendulum = load_robot("double_pendulum")
    choice = choose_workspace(pendulum, "circle")
    normal = np.asarray(choice.path.plane_normal)
    assert abs(abs(normal[0]) - 1.0) < 1e-9  # joints about x: the tool moves in the y-z plane
    assert "in the arm's plane" in choice.note


def test_perturbation_bound_is_the_payload_gravity_through_the_inverse_inertia():
    """Against Pinocchio's ABA (not the CRBA and solve the bound uses): aba(q, 0, g + Δg) = M⁻¹ Δg."""
    ur10 = load_robot("ur10")
    rng = np.random.default_rng(1)
    qs = [ur10.from_coordinates(rng.uniform(-2, 2, 6)) for _ in range(5)]
    bound = perturbation_bound(ur10, qs, 0.5)
    model, data = ur10.model, ur10.model.createData()
    heavy = ur10.with_payload(0.5)
    expected = np.zeros(6)
    for q in qs:
        g = pin.rnea(model, data, q, np.zeros(6), np.zeros(6))
        dg = pin.rnea(heavy.model, heavy.model.createData(), q, np.zeros(6), np.zeros(6)) - g
        expected = np.maximum(expected, np.abs(pin.aba(model, data, q, np.zeros(6), g + dg)))
    np.testing.assert_allclose(bound, expected, rtol=1e-9, atol=1e-12)
    assert bound[3] > 10 * bound[0]  # the UR10's wrist carries it through a small inertia


def test_scaled_gains_floor_at_table_3_and_grow_where_the_perturbation_is_large():
    ur10 = load_robot("ur10")
    q = [ur10.q_rest]
    gains = scaled_gains(ur10, q, 0.5)
    rho = perturbation_bound(ur10, q, 0.5)
    assert np.all(gains.b >= np.maximum(150.0, rho / RECOVERY_S))  # rounded up to two significant digits
    assert np.all(gains.b <= np.maximum(150.0, 1.1 * rho / RECOVERY_S))
    np.testing.assert_allclose(gains.a, 40.0 * np.sqrt(gains.b / 150.0))
    assert np.all(gains.L >= 300.0) and np.all(gains.c == 5.0)
    assert np.all(gains.kp >= np.maximum(100.0, rho / 1e-3)) and np.all(gains.kp <= np.maximum(100.0, 1.1 * rho / 1e-3))
    np.testing.assert_allclose(gains.kd, np.maximum(20.0, 2.0 * np.sqrt(gains.kp)))


def test_computed_torque_defaults_hold_the_payload_on_a_long_arm():
    """Without integral action the error is ρ / Kp: the scaled Kp keeps it near 1 mrad (0.6 rad with Kp = 100)."""
    report = check_robot("ur10", loops=LOOPS[2:] + LOOPS[1:2])
    assert max(report.errors_rad["computed_torque+velocity_sensor"]) < SERVED_RAD, report.table()
    assert max(report.errors_rad["do_ctc+velocity_sensor"]) < SERVED_RAD, report.table()


def test_the_catalyst_keeps_the_paper_gains():
    b = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").build()
    assert b.controller.describe()["a"] == [40.0] * 5 and b.controller.describe()["b"] == [150.0] * 5
    assert b.observer.describe()["L"] == [15.0, 5.0, 5.0, 5.0, 15.0]


def test_check_prints_the_report(capsys):
    assert main(["check", "ur5", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    for item in (
        "tool frame",
        "locked joints",
        "default circle",
        "limit margin",
        "peak joint speed",
        "super_twisting b",
        "levant L",
        "do_ctc+velocity_sensor",
        "verdict",
    ):
        assert item in out
    assert "served" in out.splitlines()[-1]


def test_scenario_tool_frame_key(tmp_path):
    scenario = sc.Scenario.from_dict(
        {"robot": {"name": "tiago", "tool_frame": "arm_7_link"}, "duration_s": 0.05, "reference": {"path": "circle"}}
    )
    assert scenario.build().robot.tool_frame == "arm_7_link"


def test_an_arm_too_weak_for_a_posture_gets_another_or_is_rejected_with_the_torque():
    import re

    def arm(effort):
        return load_robot_text(re.sub(r'effort="[0-9.]+"', f'effort="{effort}"', random_arm_urdf(2)))

    strong = choose_workspace(arm(200.0), "circle")
    weaker = choose_workspace(arm(6.0), "circle")  # holds the path only hanging down
    assert weaker.path.center != strong.path.center
    with pytest.raises(sc.SensorlessCtrlError, match=r"would need .* N·m, beyond 50 % of its 3 N·m|beyond 50%"):
        choose_workspace(arm(3.0), "circle")


def test_nearby_payloads_share_gains_and_so_one_library():
    def controller(payload):
        raw = {
            "robot": {"name": "ur10"},
            "duration_s": 1.0,
            "plant": {"payload": {"times_s": [0.0, 0.5], "masses_kg": [0.0, payload]}},
            "reference": {"path": "circle"},
        }
        return sc.Scenario.from_dict(raw).build().controller.describe()

    assert controller(0.6) == controller(0.9) != controller(1.2)
    assert controller(0.0) == controller(0.5)
