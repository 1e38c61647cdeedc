"""The drive between a law's torque and the link (plant.Actuator), Stribeck friction, and chattering.

References, each independent of the code under test: MuJoCo (armature and a first-order
``dyntype="filter"`` actuator, the same URDF, torques replayed), SciPy's ``solve_ivp`` at tight
tolerances on the same equations built from Pinocchio's ABA, the closed forms of a first-order
lag's step response and of RK4's stability polynomial, the delay exact by construction, and
Pinocchio's own ABA and RNEA with ``model.armature``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.cli import main
from sensorless_ctrl.errors import InvalidParameterError, ScenarioError
from sensorless_ctrl.metrics import chatter_filter, chattering
from sensorless_ctrl.plant import Actuator, Friction
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.symbolic import c_compiler

DATA = Path(__file__).parent / "data"
needs_cc = pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")
H = 1e-4
ARMATURE = (0.02, 0.03, 0.02, 0.01, 0.005)


def _do_ctc(duration_s: float = 0.3):
    return load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").with_overrides({"duration_s": duration_s})


def _run(plant, built, duration_s, engine, seed=1):
    run = sc.Run(plant, built.observer, built.controller, built.reference, duration_s, built.q0, None, seed, H, H)
    return sc.run_on_engine(engine, run, **({"plant_step": "numpy"} if engine == "python" else {}))


# ------------------------------------------------------------------ an ideal drive
@needs_cc
def test_a_drive_with_nothing_enabled_is_the_ideal_source_bit_for_bit():
    built = _do_ctc(0.05).build()
    off = dataclasses.replace(built.plant, actuator=Actuator())
    assert off.drive is None and off.drive_state_size == 0 and off.robot is built.plant.robot
    for engine in ("python", "compiled"):
        a, b = _run(built.plant, built, 0.05, engine), _run(off, built, 0.05, engine)
        assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau), engine


# ------------------------------------------------------------------ armature
@pytest.mark.parametrize("arm", ["catalyst5", "continuous"])
def test_armature_is_pinocchios_in_the_symbolic_dynamics(arm):
    from sensorless_ctrl.symbolic.dynamics import dynamics_function

    robot = sc.load_robot(DATA / "arm3_continuous.urdf" if arm == "continuous" else arm).with_armature(0.3)
    model, data = robot.model, robot.model.createData()
    assert np.all(model.armature == 0.3)
    rng = np.random.default_rng(0)
    q = pin.randomConfiguration(model) if arm == "continuous" else robot.q_rest
    v, tau, a = rng.normal(size=(3, model.nv))
    np.testing.assert_allclose(
        np.asarray(dynamics_function(robot, "aba")(q, v, tau)).ravel(), pin.aba(model, data, q, v, tau), atol=1e-10
    )
    np.testing.assert_allclose(
        np.asarray(dynamics_function(robot, "rnea")(q, v, a)).ravel(), pin.rnea(model, data, q, v, a), atol=1e-10
    )
    M = pin.crba(sc.load_robot(DATA / "arm3_continuous.urdf" if arm == "continuous" else arm).model, data, q)
    M2 = pin.crba(model, data, q)
    np.testing.assert_allclose(np.diag(np.triu(M2)) - np.diag(np.triu(M)), 0.3, atol=1e-12)  # on M's diagonal


def test_a_fingerprint_tells_an_arm_with_armature_from_one_without():
    robot = sc.load_robot("catalyst5")
    same = robot.with_armature(0.0)
    assert robot.content_hash == same.content_hash  # no armature: the old fingerprint
    assert robot.with_armature(0.01).content_hash != robot.content_hash


def test_the_laws_model_knows_the_armature_only_when_the_scenario_says_so():
    raw = {"duration_s": 0.1, "plant": {"actuator": {"enabled": True, "armature_kgm2": 0.02}}}
    built = Scenario.from_dict(raw).build()
    assert np.all(built.plant.robot.model.armature == 0.02)
    assert np.all(built.controller.robot.model.armature == 0.0)
    raw["plant"]["actuator"]["model_knows_armature"] = True
    known = Scenario.from_dict(raw).build()
    assert np.all(known.controller.robot.model.armature == 0.02)


# ------------------------------------------------------------------ MuJoCo
@pytest.mark.parametrize("arm", ["catalyst5", "arm3_revolute"])
def test_armature_and_a_first_order_lag_agree_with_mujoco(arm):
    """The same URDF in MuJoCo, joint armature and dyntype="filter" actuators, the torques replayed.

    The Catalyst under DO-CTC, the 3-DOF arm under an open-loop torque (its gravity torque at the
    start and a 70 Hz sinusoid). Measured: 1.1e-12 rad over 1 s (largest |Δq|); the bound leaves
    room for another libm.
    """
    mujoco = pytest.importorskip("mujoco")
    from sensorless_ctrl.observers import VelocitySensor
    from sensorless_ctrl.robot import BUNDLED_URDF_DIR

    T = 2e-3
    if arm == "catalyst5":
        urdf, armature_kgm2 = BUNDLED_URDF_DIR / "catalyst5.urdf", ARMATURE
        robot = sc.load_robot("catalyst5")
        plant = sc.Plant(robot=robot, actuator=Actuator(armature_kgm2=armature_kgm2, time_constant_s=T))
        built = _do_ctc(1.0).build()
        result = _run(plant, built, 1.0, "python")
    else:
        urdf, armature_kgm2 = DATA / "arm3_revolute.urdf", (0.02, 0.01, 0.005)
        raw = {"duration_s": 1.0, "robot": {"name": str(urdf)}, "observer": {"name": "velocity_sensor"},
               "controller": {"name": "computed_torque"}}  # fmt: skip
        built = Scenario.from_dict(raw).build()
        plant = sc.Plant(robot=built.robot, actuator=Actuator(armature_kgm2=armature_kgm2, time_constant_s=T))
        hold = plant.hold_torque(built.q0, 0.0) * 0.9  # not quite held: the arm sags and swings
        law = OpenLoop(built.robot, H, hold)
        run = sc.Run(plant, VelocitySensor(built.robot, H), law, built.reference, 1.0, built.q0, None, 1, H, H)
        result = sc.run_on_engine("python", run, plant_step="numpy")
    spec = mujoco.MjSpec.from_file(str(urdf))
    for joint, armature in zip(spec.joints, armature_kgm2):
        joint.armature = armature
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE  # our plant has no joint-limit forces
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE  # nor the URDF's effort limits as a clamp
        act = spec.add_actuator()
        act.target, act.trntype = joint.name, mujoco.mjtTrn.mjTRN_JOINT
        act.dyntype, act.dynprm[0] = mujoco.mjtDyn.mjDYN_FILTER, T
        act.gaintype, act.gainprm[0], act.biastype = mujoco.mjtGain.mjGAIN_FIXED, 1.0, mujoco.mjtBias.mjBIAS_NONE
    model = spec.compile()
    model.opt.timestep, model.opt.integrator = H, mujoco.mjtIntegrator.mjINT_RK4
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = result.q[0], result.v[0]
    data.act[:] = plant.drive_start(result.q[0], 0.0)[: plant.robot.nv]  # τ_a (then the lag's parameters)
    q = np.empty_like(result.q)
    q[0] = data.qpos
    for k in range(len(result.t_s) - 1):
        data.ctrl[:] = result.tau[k]
        mujoco.mj_step(model, data)
        q[k + 1] = data.qpos
    assert np.abs(result.q - result.q[0]).max() > 0.05  # the arm moved
    assert np.abs(q - result.q).max() < 1e-9


# ------------------------------------------------------------------ the lag
def test_a_lag_step_response_is_rk4s_polynomial_of_the_closed_form():
    """T τ̇ = τ_in − τ from τ(0) = 0: RK4 gives τ_in (1 − R(−h/T)^n), R = 1 + z + z²/2 + z³/6 + z⁴/24."""
    robot = sc.load_robot("catalyst5")
    T = np.array([1e-3, 2e-3, 5e-4, 1e-3, 3e-3])
    plant = sc.Plant(robot=robot, actuator=Actuator(time_constant_s=tuple(T)))
    ops = NumpyBackend(plant.robot, payload=True)
    tau_in = np.array([3.0, -2.0, 1.0, 0.5, -0.25])
    q, v, ta, z = robot.q_rest.copy(), np.zeros(5), np.zeros(5), np.zeros(5)
    for _ in range(40):
        q, v, ta = plant.rk4_drive(ops, q, v, ta, tau_in, z, z, z, 0.0, H, plant.drive_parameter_map())
    x = -H / T
    R = 1 + x + x**2 / 2 + x**3 / 6 + x**4 / 24
    np.testing.assert_allclose(ta, tau_in * (1 - R**40), rtol=1e-12)
    np.testing.assert_allclose(ta, tau_in * (1 - np.exp(-40 * H / T)), rtol=1e-6)  # RK4's error at h/T <= 0.2


def test_a_second_order_loop_is_rk4s_matrix_polynomial_of_the_exact_flow():
    """ẍ + 2ζω ẋ + ω² x = ω² τ_in from rest: RK4 is P(hA) applied n times to the error, P = Σ (hA)^k / k!, k <= 4."""
    from scipy.linalg import expm

    robot = sc.load_robot("catalyst5")
    f = np.array([200.0, 500.0, 100.0, 300.0, 800.0])
    zeta = np.array([0.7, 0.3, 1.0, 0.5, 0.9])
    plant = sc.Plant(robot=robot, actuator=Actuator(bandwidth_hz=tuple(f), damping=tuple(zeta)))
    ops = NumpyBackend(plant.robot, payload=True)
    tau_in = np.array([3.0, -2.0, 1.0, 0.5, -0.25])
    q, v, z, d = robot.q_rest.copy(), np.zeros(5), np.zeros(10), np.zeros(5)
    n = 50
    for _ in range(n):
        q, v, z = plant.rk4_drive(ops, q, v, z, tau_in, d, d, d, 0.0, H, plant.drive_parameter_map())
    for j in range(5):
        w = 2 * np.pi * f[j]
        A = np.array([[0.0, 1.0], [-(w**2), -2 * zeta[j] * w]])
        hA = H * A
        P = np.eye(2) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
        e0 = np.array([-tau_in[j], 0.0])  # the error from the steady state (τ_in, 0)
        rk4 = np.linalg.matrix_power(P, n) @ e0 + [tau_in[j], 0.0]
        exact = expm(n * hA) @ e0 + [tau_in[j], 0.0]
        np.testing.assert_allclose([z[j], z[5 + j]], rk4, rtol=1e-10, atol=1e-12 * abs(tau_in[j]) * w)
        np.testing.assert_allclose(z[j], exact[0], rtol=1e-4, atol=1e-6)  # RK4 at h ω <= 0.5


def test_a_lag_on_some_joints_only_passes_the_others_through():
    robot = sc.load_robot("catalyst5")
    plant = sc.Plant(robot=robot, actuator=Actuator(time_constant_s=(1e-3, 0, 0, 0, 0)))
    ops = NumpyBackend(plant.robot, payload=True)
    tau = np.array([5.0, 1.0, 2.0, 3.0, 4.0])
    identity = lambda q, v, u: u  # noqa: E731  (ABA replaced: what reaches the link)
    link, rate = plant._drive_rates(
        ops, identity, robot.q_rest, np.zeros(5), np.zeros(5), tau, np.zeros(5), plant.drive_parameter_map()
    )
    assert np.array_equal(link[1:], tau[1:]) and link[0] == 0.0
    assert np.array_equal(rate, [5e3, 0, 0, 0, 0])  # τ̇_a = (τ_in − τ_a) / T_a on joint 1 only


# ------------------------------------------------------------------ the delay
class OpenLoop(sc.Controller):
    """τ(t) = hold + 0.01 sin(2π 70 t) on every joint: a command known at every sample, whatever the state."""

    scaled_defaults: ClassVar[dict[str, str]] = {}

    def __init__(self, robot, dt_s, hold):
        super().__init__(robot, dt_s)
        self.hold = np.asarray(hold, dtype=float)

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        return state, self.hold + 0.01 * ops.sin(2 * np.pi * 70.0 * t_s + 0.0 * v_hat)


@pytest.mark.parametrize("engine", ["python", pytest.param("compiled", marks=needs_cc)])
def test_a_delay_applies_the_command_of_d_samples_before_bit_for_bit(engine):
    built = _do_ctc(0.01).build()
    d = 3
    plant = dataclasses.replace(built.plant, actuator=Actuator(delay_samples=d), saturate=False)
    hold = plant.hold_torque(built.q0, plant.payload.masses_kg[0])
    law = OpenLoop(built.robot, H, hold)
    run = sc.Run(plant, built.observer, law, built.reference, 0.01, built.q0, None, 1, H, H)
    result = sc.run_on_engine(engine, run)
    commanded = hold + 0.01 * np.sin(2 * np.pi * 70.0 * result.t_s)[:, None]
    assert np.array_equal(result.tau[d:], commanded[:-d])
    assert np.array_equal(result.tau[:d], np.tile(hold, (d, 1)))  # the drive held the arm at rest before


# ------------------------------------------------------------------ both engines
@needs_cc
@pytest.mark.parametrize("arm", ["catalyst5", "continuous"])
def test_both_engines_step_a_drive_alike(arm):
    """A lag, a delay and a torque-speed limit, under a continuous law: measured 5e-15 rad apart over 0.3 s."""
    if arm == "catalyst5":
        built = _do_ctc(0.3).build()
    else:
        raw = {
            "duration_s": 0.3,
            "robot": {"name": str(DATA / "arm3_continuous.urdf")},
            "observer": {"name": "velocity_sensor"},
            "controller": {"name": "computed_torque"},
        }
        built = Scenario.from_dict(raw).build()
    nv = built.robot.nv
    if arm == "catalyst5":  # a first-order loop
        drive = Actuator(time_constant_s=1e-3, delay_samples=2, peak_torque_nm=200.0, no_load_speed_rad_s=4.0)
        size = nv + 2 * nv
    else:  # a second-order one
        drive = Actuator(
            bandwidth_hz=300.0, damping=0.6, delay_samples=2, peak_torque_nm=200.0, no_load_speed_rad_s=4.0
        )
        size = 2 * nv + 2 * nv
    plant = dataclasses.replace(built.plant, actuator=drive)
    python, compiled = _run(plant, built, 0.3, "python"), _run(plant, built, 0.3, "compiled")
    assert compiled.meta.engine == "compiled"
    assert python.meta["plant_step"] == "numpy"
    assert np.abs(python.q - compiled.q).max() < 1e-10
    assert np.abs(python.tau - compiled.tau).max() < 1e-8 * max(1.0, np.abs(python.tau).max())
    assert plant.drive_layout.offsets()["params"][0] == size  # the state, then the parameters


def test_the_speed_limit_is_the_closed_form():
    robot = sc.load_robot("catalyst5")
    plant = sc.Plant(robot=robot, actuator=Actuator(peak_torque_nm=10.0, no_load_speed_rad_s=2.0))
    ops = NumpyBackend(plant.robot, payload=True)
    v = np.array([0.0, 1.0, -1.5, 2.0, -3.0])
    p = {"peak": np.full(5, 10.0), "speed": np.full(5, 2.0)}

    def link(tau: np.ndarray, speed: np.ndarray) -> np.ndarray:  # the torque reaching ABA
        return plant._drive_rates(ops, lambda q, v, u: u, robot.q_rest, speed, None, tau, np.zeros(5), p)[0]

    np.testing.assert_array_equal(link(np.full(5, 100.0), v), [10.0, 5.0, 2.5, 0.0, 0.0])
    assert np.array_equal(link(np.full(5, 1.0), np.zeros(5)), np.ones(5))
    assert np.array_equal(plant.drive_start(robot.q_rest, 0.0), np.concatenate([p["peak"], p["speed"]]))


# ------------------------------------------------------------------ Stribeck against SciPy
def test_stribeck_friction_agrees_with_solve_ivp(arm_revolute):
    """The plant's RK4 at h = 1e-4 s against solve_ivp (DOP853, rtol 1e-12) on M q̈ = τ − h − τf(q̇).

    A constant torque: the arm swings under gravity, its joints reverse through the Stribeck
    region. The difference is RK4's own error at this step: the test holds it to twice its
    Richardson estimate (the same run at h / 2), and checks that the half step comes closer.
    """
    from scipy.integrate import solve_ivp

    friction = Friction(viscous=0.02, coulomb_nm=0.3, smoothing_rad_s=0.05, static_nm=0.5, stribeck_rad_s=0.2)
    plant = sc.Plant(robot=arm_revolute, friction=friction)
    ops = NumpyBackend(plant.robot, payload=True)
    model, data = arm_revolute.model, arm_revolute.model.createData()
    q0, nv = arm_revolute.q_rest.copy(), arm_revolute.nv
    tau = 0.4 * np.cos(np.arange(nv))
    z = np.zeros(nv)
    duration = 0.3

    def rk4(h):
        q, v = q0.copy(), np.zeros(nv)
        for _ in range(round(duration / h)):
            q, v = plant.rk4(ops, q, v, tau, z, z, z, 0.0, h)
        return q, v

    (q, _), (q_half, _) = rk4(H), rk4(H / 2)

    def rhs(t, x):
        qs, vs = x[:nv], x[nv:]
        return np.concatenate([vs, pin.aba(model, data, qs, vs, tau - friction.torque(vs))])

    x = solve_ivp(rhs, (0.0, duration), np.concatenate([q0, z]), method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.abs(q - q0).max() > 0.01
    richardson = np.abs(q - q_half).max() * 16 / 15
    assert np.abs(q - x[:nv]).max() < 2 * richardson + 1e-12
    assert np.abs(q_half - x[:nv]).max() < np.abs(q - x[:nv]).max()  # the error falls with the step


def test_the_stribeck_curve_falls_from_static_to_coulomb():
    f = Friction(coulomb_nm=1.0, smoothing_rad_s=1e-6, static_nm=3.0, stribeck_rad_s=0.1)
    out = f.torque(np.array([1e-4, 0.1, 10.0]))
    np.testing.assert_allclose(out, [3.0 - 2.0 * (1 - np.exp(-1e-6)), 1.0 + 2.0 * np.exp(-1.0), 1.0], rtol=1e-6)


# ------------------------------------------------------------------ bad parameters
@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"time_constant_s": -1e-3}, "actuator.time_constant_s"),
        ({"delay_samples": 1.5}, "actuator.delay_samples"),
        ({"delay_samples": True}, "actuator.delay_samples"),
        ({"armature_kgm2": float("nan")}, "actuator.armature_kgm2"),
        ({"peak_torque_nm": 10.0}, "actuator.no_load_speed_rad_s"),
        ({"peak_torque_nm": 0.0, "no_load_speed_rad_s": 1.0}, "actuator.peak_torque_nm"),
        ({"damping": 0.0}, "actuator.damping"),
        ({"bandwidth_hz": -1.0}, "actuator.bandwidth_hz"),
    ],
)
def test_bad_drive_parameters_name_the_key(kwargs, name):
    with pytest.raises(InvalidParameterError) as exc:
        Actuator(**kwargs)
    assert exc.value.name == name


def test_a_joint_has_one_torque_loop():
    with pytest.raises(InvalidParameterError, match="one loop per joint") as exc:
        sc.Plant(
            robot=sc.load_robot("catalyst5"), actuator=Actuator(time_constant_s=1e-3, bandwidth_hz=(0, 0, 0, 0, 200))
        )
    assert "(joints 5)" in str(exc.value)
    mixed = sc.Plant(
        robot=sc.load_robot("catalyst5"),
        actuator=Actuator(time_constant_s=(1e-3, 0, 0, 0, 0), bandwidth_hz=(0, 100, 0, 0, 0)),
    )
    assert mixed.drive_layout.offsets()["params"] == (5 + 10, 5 + 10 + 5 + 10)  # τ_a, (τ_b, τ̇_b); 1/T, ω², 2ζω


def test_a_parameter_list_of_the_wrong_length_names_the_key():
    with pytest.raises(InvalidParameterError, match="one value or 5"):
        sc.Plant(robot=sc.load_robot("catalyst5"), actuator=Actuator(time_constant_s=(1e-3, 1e-3)))
    with pytest.raises(ScenarioError, match="plant.actuator.time_constant_s"):
        Scenario.from_dict({"plant": {"actuator": {"enabled": True, "time_constant_s": [1e-3, 1e-3]}}}).build()


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("delay_samples", "2.5", "plant.actuator.delay_samples"),
        ("delay_samples", "-1", "plant.actuator.delay_samples"),
        ("time_constant_s", "-0.001", "plant.actuator.time_constant_s"),
        ("peak_torque_nm", "0", "plant.actuator.peak_torque_nm"),
    ],
)
def test_bad_drive_keys_in_a_file_say_which_and_write_nothing(key, value, says, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(f"duration_s = 0.05\n[plant.actuator]\nenabled = true\n{key} = {value}\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


# ------------------------------------------------------------------ chattering
def test_chattering_of_a_known_sinusoid_is_its_amplitude_frequency_and_power():
    t = np.arange(0, 2.0 + H / 2, H)
    n = len(t)
    A, f = 0.5, 1000.0
    tau = np.zeros((n, 2)) + 3.0 + 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None]  # a slow motion, and a constant
    tau[:, 0] += A * np.sin(2 * np.pi * f * t)
    e = np.zeros((n, 2))
    e[:, 1] = 1e-4 * np.sin(2 * np.pi * 200.0 * t)

    class Histories:
        t_s = t

    h = Histories()
    h.e, h.tau = e, tau
    c = chattering(h, t_settle_s=0.5)
    # The high-pass is a 2nd-order Butterworth at 50 Hz (bilinear): it keeps |H(f)| of a sinusoid,
    # H from scipy's freqz (a closed form of the same coefficients); the slow motion is not chattering.
    from scipy.signal import freqz

    b, a, _ = chatter_filter(H)

    def gain(freq):
        return float(np.abs(freqz(b, a, worN=[freq], fs=1 / H)[1][0]))

    assert abs(c.tau_amplitude_nm[0] - A * gain(f)) < 1e-4 * A
    assert abs(c.tau_amplitude_nm[1] - 0.2 * gain(0.5)) < 0.01 * 0.2 * gain(0.5)  # the slow motion: ≈ 0.2 (0.5 / 50)²
    assert abs(c.frequency_hz[0] - f) <= 1.0 / 1.5  # zero crossings: one count over the window
    assert abs(c.e_amplitude_rad[1] - 1e-4 * gain(200.0)) < 1e-4 * 1e-4 and c.e_amplitude_rad[0] == 0.0
    omega = 2 * np.pi * 200.0
    sinc2 = (np.sin(omega * H / 2) / (omega * H / 2)) ** 2  # a difference quotient's gain at that frequency
    expected = (1e-4 * gain(200.0) * omega) ** 2 / 2 * sinc2
    assert abs(c.power_rad2_s2[1] - expected) < 1e-3 * expected
    window = t >= 0.5
    tv = np.abs(np.diff(tau[window, 1])).sum() / (t[window][-1] - t[window][0])
    np.testing.assert_allclose(c.tv_tau_per_s[1], tv, rtol=1e-12)
    h.e_hat_q = h.e_hat_v = np.zeros((n, 2))
    metrics = sc.compute_metrics(h, t_settle_s=0.5, warn=False)  # the same, as a run's metrics
    np.testing.assert_allclose(metrics.chatter_tau_nm, c.tau_amplitude_nm, rtol=1e-12)
    with pytest.raises(InvalidParameterError, match="t_settle_s"):
        chattering(h, t_settle_s=float("nan"))
    with pytest.raises(InvalidParameterError, match="t_settle_s"):
        chattering(h, t_settle_s=5.0)


@needs_cc
def test_a_lagging_drive_makes_the_sensorless_loop_chatter_more():
    """The phenomenon the drive is for: super-twisting on a 2 ms lag and a sample of delay oscillates."""
    scenario = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": 1.0, "engine": "compiled"}
    )
    ideal = scenario.run()
    lagged = scenario.with_overrides(
        {"plant.actuator.enabled": True, "plant.actuator.time_constant_s": 2e-3, "plant.actuator.delay_samples": 1}
    ).run()
    a, b = chattering(ideal, 0.5), chattering(lagged, 0.5)
    assert np.all(np.isfinite(b.e_amplitude_rad))
    assert np.median(np.array(b.e_amplitude_rad) / np.array(a.e_amplitude_rad)) > 1.0


def test_the_harmonic_drive_example_runs_with_its_drive_and_friction():
    scenario = load_scenario(Path(__file__).parents[1] / "examples" / "harmonic_drive_servo.toml")
    built = scenario.with_overrides({"duration_s": 0.05}).build()
    assert built.plant.drive is not None and built.plant.friction.stribeck(5) is not None
    assert np.all(built.plant.robot.model.armature > 0) and np.all(built.controller.robot.model.armature == 0)
    result = scenario.with_overrides({"duration_s": 0.05, "engine": "python"}).run()
    assert np.all(np.isfinite(result.q))


def test_an_encoder_given_as_counts_is_its_quantization_step():
    raw = {"duration_s": 0.05, "plant": {"noise": {"counts_per_rev": 4096, "gear_ratio": 100}}}
    built = Scenario.from_dict(raw).build()
    assert built.plant.position_noise.quantization == 2 * np.pi / (4096 * 100)
    y, _ = built.plant.measure(NumpyBackend(built.plant.robot), built.q0, np.zeros(5), np.zeros(5), None)
    counts = y / built.plant.position_noise.quantization
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # whole counts
    with pytest.raises(ScenarioError, match="not both"):
        Scenario.from_dict({"plant": {"noise": {"counts_per_rev": 4096, "quantization": 1e-4}}}).build()
    with pytest.raises(ScenarioError, match="integer"):
        Scenario.from_dict({"plant": {"noise": {"counts_per_rev": 40.5}}})
