"""LuGre friction, Spong's flexible joints (with backlash), the computation delay and the measurement delay.

References, independent of the drive's code: SciPy's ``solve_ivp`` (DOP853, rtol 1e-12) on the
same equations written here from Pinocchio's ABA; the ideal plant's own RK4 step
(:meth:`Plant.rk4`) given the expected torque sequence, for the computation delay; the
recorded positions, for the measurement delay.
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
from sensorless_ctrl.engine.compiled import simulate_compiled_batch
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers import VelocitySensor
from sensorless_ctrl.plant import Actuator, Flexibility, Friction, MeasurementNoise
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.symbolic import c_compiler

DATA = Path(__file__).parent / "data"
needs_cc = pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")
H = 1e-4


def _do_ctc(duration_s: float):
    return load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").with_overrides({"duration_s": duration_s})


def _plant_rk4(plant, q0, tau, duration, h, z0):
    """The plant's drive stepped alone under a constant input, from ``z0`` (its continuous state)."""
    ops = NumpyBackend(plant.robot, payload=True)
    p = plant.drive_parameter_map()
    nv = plant.robot.nv
    zero = np.zeros(nv)
    q, v, z = q0.copy(), np.zeros(nv), z0.copy()
    for _ in range(round(duration / h)):
        q, v, z = plant.rk4_drive(ops, q, v, z, tau, zero, zero, zero, 0.0, h, p)
    return q, v, z


def _against_solve_ivp(plant, rhs, q0, z0, tau, duration):
    """RK4 at H and H/2 against solve_ivp: the error within twice RK4's Richardson estimate, falling with h."""
    from scipy.integrate import solve_ivp

    nv = plant.robot.nv
    q, _, z = _plant_rk4(plant, q0, tau, duration, H, z0)
    q_half, _, z_half = _plant_rk4(plant, q0, tau, duration, H / 2, z0)
    x0 = np.concatenate([q0, np.zeros(nv), z0])
    x = solve_ivp(rhs, (0.0, duration), x0, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.abs(q - q0).max() > 0.01  # the arm moved
    err, err_half = np.abs(q - x[:nv]).max(), np.abs(q_half - x[:nv]).max()
    richardson = np.abs(q - q_half).max() * 16 / 15
    assert err < 2 * richardson + 1e-12, (err, richardson)
    assert err_half < err or err < 1e-12
    z_ref = x[2 * nv :]  # the drive's state: the same bound (a kink, the backlash's, lowers RK4's order)
    assert np.abs(z - z_ref).max() < 2 * np.abs(z - z_half).max() * 16 / 15 + 1e-12
    return err, z, z_ref


# ------------------------------------------------------------------ LuGre
#: Per arm: (Fv, Fc, Fs, σ0, σ1). The Catalyst's wrist roll (a link inertia of 4e-7 kg·m²) gets
#: friction of its size, or the bristle would be too fast for any plant step.
LUGRE = {
    "arm3_revolute": ((0.02,) * 3, (0.3,) * 3, (0.5,) * 3, (200.0,) * 3, (0.5,) * 3),
    "catalyst5": (
        (0.02, 0.02, 0.01, 0.005, 0.0), (0.3, 0.3, 0.2, 0.05, 1e-4), (0.5, 0.5, 0.3, 0.08, 1.5e-4),
        (200.0, 200.0, 200.0, 100.0, 0.1), (0.5, 0.5, 0.2, 0.05, 0.0),
    ),
}  # fmt: skip


def _arm(name):
    return sc.load_robot(DATA / f"{name}.urdf" if name == "arm3_revolute" else name)


def _swing_torque(robot, q0):
    """0.9 × the gravity torque at q0 and a push of 2 rad/s² on each joint's own inertia: the arm sags and swings."""
    model, data = robot.model, robot.model.createData()
    M = pin.crba(model, data, q0)
    return 0.9 * pin.computeGeneralizedGravity(model, data, q0) + 2.0 * np.diag(M) * np.cos(np.arange(robot.nv))


@pytest.mark.parametrize("arm", ["arm3_revolute", "catalyst5"])
def test_lugre_friction_agrees_with_solve_ivp(arm):
    """ż = q̇ − σ0 |q̇| z / g(q̇), τf = σ0 z + σ1 ż + Fv q̇, with a Stribeck g: a swing through reversals."""
    robot = _arm(arm)
    fv, fc, fs, s0, s1 = (np.asarray(x) for x in LUGRE[arm])
    friction = Friction(
        viscous=tuple(fv), coulomb_nm=tuple(fc), static_nm=tuple(fs), stribeck_rad_s=0.2,
        bristle_stiffness_nm_rad=tuple(s0), bristle_damping_nms_rad=tuple(s1),
    )  # fmt: skip
    plant = sc.Plant(robot=robot, friction=friction)
    nv = robot.nv
    assert plant.drive_layout.lugre and plant.drive_layout.offsets()["continuous"] == (0, nv)
    model, data = robot.model, robot.model.createData()
    q0 = robot.q_rest.copy()
    tau = _swing_torque(robot, q0)

    def rhs(t, x):
        qs, vs, z = x[:nv], x[nv : 2 * nv], x[2 * nv :]
        g = fc + (fs - fc) * np.exp(-((vs / 0.2) ** 2))
        zdot = vs - s0 * np.abs(vs) * z / g
        tf = s0 * z + s1 * zdot + fv * vs
        return np.concatenate([vs, pin.aba(model, data, qs, vs, tau - tf), zdot])

    _, z, _ = _against_solve_ivp(plant, rhs, q0, np.zeros(nv), tau, 0.2)
    assert np.abs(z).max() > 1e-4  # the bristles deflected


def test_lugre_needs_coulomb_friction_on_every_joint():
    robot = sc.load_robot("catalyst5")
    with pytest.raises(InvalidParameterError, match="LuGre") as exc:
        sc.Plant(robot=robot, friction=Friction(coulomb_nm=(1, 1, 0, 1, 1), bristle_stiffness_nm_rad=100.0))
    assert exc.value.name == "friction.coulomb_nm"
    with pytest.raises(InvalidParameterError) as exc:
        Friction(coulomb_nm=1.0, bristle_stiffness_nm_rad=0.0)
    assert exc.value.name == "friction.bristle_stiffness_nm_rad"


# ------------------------------------------------------------------ flexible joints
#: Per arm: (K, D, B) of every joint (the Catalyst's wrist roll a soft spring on a light motor).
FLEX = {
    "arm3_revolute": ((400.0, 300.0, 200.0), (0.5, 0.4, 0.3), (0.05, 0.04, 0.02)),
    "catalyst5": ((400.0, 300.0, 200.0, 50.0, 1e-3), (0.5, 0.4, 0.2, 0.05, 1e-5), (0.05, 0.04, 0.02, 0.01, 1e-6)),
}


@pytest.mark.parametrize("arm", ["arm3_revolute", "catalyst5"])
@pytest.mark.parametrize("backlash", [0.0, 2e-3])
def test_flexible_joints_agree_with_solve_ivp(arm, backlash):
    """Spong's model from Pinocchio's ABA (link) and B θ̈ = τ_m − K φ(δ) − D δ̇ (motor), φ a dead zone with a backlash."""
    robot = _arm(arm)
    K, D, B = (np.asarray(x) for x in FLEX[arm])
    flex = Flexibility(tuple(K), tuple(B), tuple(D), backlash)
    plant = sc.Plant(robot=robot, flexibility=flex)
    model, data = robot.model, robot.model.createData()
    q0, nv = robot.q_rest.copy(), robot.nv
    tau = _swing_torque(robot, q0)
    z0 = plant.drive_start(q0, 0.0)[: 2 * nv]  # the spring holding g(q0), the motor at rest
    g0 = pin.computeGeneralizedGravity(model, data, q0)
    np.testing.assert_allclose(K * (z0[:nv] - backlash * np.sign(g0)), g0, rtol=1e-12, atol=1e-14)

    def rhs(t, x):
        qs, vs, delta, wm = x[:nv], x[nv : 2 * nv], x[2 * nv : 3 * nv], x[3 * nv :]
        phi = np.where(delta > backlash, delta - backlash, np.where(delta < -backlash, delta + backlash, 0.0))
        ts = K * phi + D * (wm - vs)
        return np.concatenate([vs, pin.aba(model, data, qs, vs, ts), wm - vs, (tau - ts) / B])

    _against_solve_ivp(plant, rhs, q0, z0, tau, 0.2)


def test_a_stiff_flexible_joint_tends_to_the_rigid_arm(arm_revolute):
    """K → ∞ with the motor's inertia as an armature: the link follows the rigid arm with that armature."""
    B = 0.02
    q0, nv = arm_revolute.q_rest.copy(), arm_revolute.nv
    tau = 0.4 * np.cos(np.arange(nv))
    rigid = sc.Plant(robot=arm_revolute, actuator=Actuator(armature_kgm2=B))
    ops = NumpyBackend(rigid.robot, payload=True)
    q, v, zero = q0.copy(), np.zeros(nv), np.zeros(nv)
    for _ in range(2000):
        q, v = rigid.rk4(ops, q, v, tau, zero, zero, zero, 0.0, H)
    gaps = []
    for K in (1e4, 1e5):
        flex = sc.Plant(robot=arm_revolute, flexibility=Flexibility(K, B, 2 * np.sqrt(K * B)))
        qf, _, _ = _plant_rk4(flex, q0, tau, 0.2, H, flex.drive_start(q0, 0.0)[: 2 * nv])
        gaps.append(np.abs(qf - q).max())
    assert gaps[1] < gaps[0] / 5, gaps  # about 1/K
    assert gaps[1] < 1e-3


def test_flexible_joints_refuse_an_armature_and_bad_values():
    robot = sc.load_robot("catalyst5")
    with pytest.raises(InvalidParameterError) as exc:
        sc.Plant(robot=robot, actuator=Actuator(armature_kgm2=0.1), flexibility=Flexibility(1e4, 0.1))
    assert exc.value.name == "actuator.armature_kgm2"
    for kwargs, name in (
        ({"stiffness_nm_rad": 0.0, "motor_inertia_kgm2": 0.1}, "flexibility.stiffness_nm_rad"),
        ({"stiffness_nm_rad": 1e4, "motor_inertia_kgm2": -1.0}, "flexibility.motor_inertia_kgm2"),
        ({"stiffness_nm_rad": 1e4, "motor_inertia_kgm2": 0.1, "backlash_rad": -1e-3}, "flexibility.backlash_rad"),
    ):
        with pytest.raises(InvalidParameterError) as exc:
            Flexibility(**kwargs)
        assert exc.value.name == name
    with pytest.raises(InvalidParameterError, match="one value or 5") as exc:
        sc.Plant(robot=robot, flexibility=Flexibility((1e4, 1e4), 0.1))


# ------------------------------------------------------------------ the computation delay
class OpenLoop(sc.Controller):
    """τ(t) = hold + 0.01 sin(2π 70 t): a command known at every sample, whatever the state."""

    scaled_defaults: ClassVar[dict[str, str]] = {}

    def __init__(self, robot, dt_s, hold):
        super().__init__(robot, dt_s)
        self.hold = np.asarray(hold, dtype=float)

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        return state, self.hold + 0.01 * ops.sin(2 * np.pi * 70.0 * t_s + 0.0 * v_hat)


def _open_loop_run(actuator, m=4, duration_s=0.01, **plant_fields):
    built = _do_ctc(duration_s).build()
    plant = dataclasses.replace(built.plant, actuator=actuator, saturate=False, **plant_fields)
    hold = plant.hold_torque(built.q0, plant.payload.masses_kg[0])
    law = OpenLoop(built.robot, m * H, hold)
    observer = VelocitySensor(built.robot, m * H)
    return built, plant, hold, sc.Run(plant, observer, law, built.reference, duration_s, built.q0, None, 1, H, m * H)


@pytest.mark.parametrize(
    ("engine", "d", "f"),
    [("python", 0, 0.25), ("python", 2, 0.5), pytest.param("compiled", 2, 0.5, marks=needs_cc)],
)
def test_a_computation_delay_applies_the_last_command_for_f_of_the_sample(engine, d, f):
    """Against the ideal plant's RK4 given, step by step, the command of d samples before (f m steps) then d − 1."""
    m = 4
    _, plant, hold, run = _open_loop_run(Actuator(delay_samples=d, computation_delay=f), m)
    result = sc.run_on_engine(engine, run)
    cmd = hold + 0.01 * np.sin(2 * np.pi * 70.0 * result.t_s)[:, None]
    ideal = dataclasses.replace(plant, actuator=None)
    ops = NumpyBackend(ideal.robot, payload=True)
    prep = sc.run.prepare_run(run)
    tau_d, pay = prep.tau_d_half, prep.payload_per_step(plant.payload.masses_kg[0])
    q, v = result.q[0].copy(), result.v[0].copy()
    n_before = round(f * m)
    for k in range(len(result.t_s) - 1):
        older = cmd[k - d - 1] if k - d - 1 >= 0 else hold
        newer = cmd[k - d] if k - d >= 0 else hold
        for j in range(m):
            i2 = 2 * (k * m + j)
            tau = older if j < n_before else newer
            q, v = ideal.rk4(ops, q, v, tau, tau_d[i2], tau_d[i2 + 1], tau_d[i2 + 2], pay[k * m + j], H)
        if engine == "python":
            assert np.array_equal(q, result.q[k + 1]), k
        else:
            assert np.abs(q - result.q[k + 1]).max() < 1e-12, k
    assert np.array_equal(result.tau[d:], cmd[: len(cmd) - d])  # the recorded torque: the newer one


def test_a_computation_delay_must_be_whole_plant_steps():
    _, _, _, run = _open_loop_run(Actuator(computation_delay=0.3), m=4)
    with pytest.raises(InvalidParameterError, match=r"1/4") as exc:
        sc.run_on_engine("python", run)
    assert exc.value.name == "actuator.computation_delay"
    for bad in (1.0, -0.1, float("nan"), True):
        with pytest.raises(InvalidParameterError):
            Actuator(computation_delay=bad)


# ------------------------------------------------------------------ the measurement delay
@pytest.mark.parametrize("engine", ["python", pytest.param("compiled", marks=needs_cc)])
def test_a_measurement_delay_reads_the_position_of_d_samples_before(engine):
    d = 3
    noise = MeasurementNoise(delay_samples=d)
    *_, run = _open_loop_run(None, m=1, position_noise=noise)
    result = sc.run_on_engine(engine, run)
    assert np.array_equal(result.y[d:], result.q[:-d])
    assert np.array_equal(result.y[:d], np.tile(result.q[0], (d, 1)))  # at rest before the start
    with pytest.raises(InvalidParameterError) as exc:
        MeasurementNoise(delay_samples=-1)
    assert exc.value.name == "noise.delay_samples"


# ------------------------------------------------------------------ both engines, one library
@needs_cc
@pytest.mark.parametrize("arm", ["catalyst5", "continuous"])
def test_both_engines_step_a_flexible_arm_with_lugre_alike(arm):
    if arm == "catalyst5":
        built = _do_ctc(0.2).build()
    else:
        raw = {
            "duration_s": 0.2,
            "robot": {"name": str(DATA / "arm3_continuous.urdf")},
            "observer": {"name": "velocity_sensor"},
            "controller": {"name": "computed_torque"},
        }
        built = Scenario.from_dict(raw).build()
    plant = dataclasses.replace(
        built.plant,
        actuator=Actuator(time_constant_s=5e-4, delay_samples=1),
        # The Catalyst's wrist roll has a link inertia of 4e-7 kg·m²: rigid there, and a soft LuGre
        # (a lightly damped spring destabilises DO-CTC's high-gain loop: the damping ratio here is about 0.3)
        flexibility=Flexibility(
            (1e5, 1e5, 5e4, 2e4, np.inf)[: built.robot.nv],
            0.05,
            (200.0, 200.0, 100.0, 20.0, 0.0)[: built.robot.nv],
            1e-3,
        ),
        friction=Friction(
            viscous=0.0,
            coulomb_nm=(0.1, 0.1, 0.05, 0.02, 1e-4)[: built.robot.nv],
            bristle_stiffness_nm_rad=(500.0, 500.0, 200.0, 100.0, 0.05)[: built.robot.nv],
            bristle_damping_nms_rad=(0.2, 0.2, 0.05, 0.01, 0.0)[: built.robot.nv],
        ),
        position_noise=MeasurementNoise(delay_samples=1),
    )
    out = {}
    for engine in ("python", "compiled"):
        run = sc.Run(plant, built.observer, built.controller, built.reference, 0.2, built.q0, None, 1, H, H)
        out[engine] = sc.run_on_engine(engine, run, **({"plant_step": "numpy"} if engine == "python" else {}))
    assert np.abs(out["python"].q - out["compiled"].q).max() < 1e-10
    assert np.abs(out["python"].q - out["python"].qd).max() < 0.5  # it tracked
    if arm == "catalyst5":  # the rigid wrist roll carries its motor's inertia as an armature
        assert plant.robot.model.armature[4] == 0.05 and not plant.robot.model.armature[:4].any()


@needs_cc
def test_drive_parameters_are_inputs_of_one_compiled_plant():
    """Two time constants and two stiffnesses: one library, each lane its own values (as two separate runs)."""
    from sensorless_ctrl.native.plant_part import plant_key

    built = _do_ctc(0.05).build()
    damping = (200.0, 200.0, 100.0, 20.0, 0.0)
    plants = [
        dataclasses.replace(
            built.plant,
            actuator=Actuator(time_constant_s=T),
            flexibility=Flexibility((K, K, K, K, np.inf), 0.05, damping),
        )
        for T, K in ((2e-4, 1e5), (1e-3, 3e5))
    ]
    assert plant_key(plants[0], H, 1, 1) == plant_key(plants[1], H, 1, 1)
    runs = [sc.Run(p, built.observer, built.controller, built.reference, 0.05, built.q0, None, 1, H, H) for p in plants]
    batched = simulate_compiled_batch(runs, lanes=2)
    for run, result in zip(runs, batched):
        alone = sc.run_on_engine("python", run, plant_step="numpy")
        assert np.abs(alone.q - result.q).max() < 1e-10
    assert np.abs(batched[0].q - batched[1].q).max() > 1e-6  # the values did differ


# ------------------------------------------------------------------ scenario keys
def test_the_scenario_keys_build_the_drive_models():
    raw = {
        "duration_s": 0.05,
        "plant": {
            "actuator": {"enabled": True, "time_constant_s": 1e-3, "computation_delay": 0.5},
            "flexibility": {"enabled": True, "stiffness_nm_rad": [2e4, 2e4, 1e4, 5e3, 5e3], "motor_inertia_kgm2": 0.05},
            "friction": {"enabled": True, "coulomb_nm": 0.2, "bristle_stiffness_nm_rad": 300.0},
            "noise": {"delay_samples": 2},
        },
    }
    plant = Scenario.from_dict(raw).build().plant
    layout = plant.drive_layout
    assert layout.flexible and layout.lugre and layout.fraction == 0.5 and layout.measurement_delay == 2
    assert plant.flexibility.per_joint("stiffness_nm_rad", 5)[3] == 5e3


@pytest.mark.parametrize(
    ("section", "key", "value", "name"),
    [
        ("flexibility", "stiffness_nm_rad", "0", "plant.flexibility.stiffness_nm_rad"),
        ("flexibility", "stiffness_nm_rad", "[1e4, 1e4]", "plant.flexibility.stiffness_nm_rad"),
        ("actuator", "computation_delay", "1.5", "plant.actuator.computation_delay"),
        ("noise", "delay_samples", "0.5", "plant.noise.delay_samples"),
        ("friction", "bristle_stiffness_nm_rad", "-3", "plant.friction.bristle_stiffness_nm_rad"),
    ],
)
def test_bad_drive_model_keys_say_which_and_write_nothing(tmp_path, capsys, section, key, value, name):
    extra = {"flexibility": "motor_inertia_kgm2 = 0.05\n", "friction": "coulomb_nm = 0.2\n"}.get(section, "")
    enabled = "" if section == "noise" else "enabled = true\n"
    path = tmp_path / "s.toml"
    parts = '[robot]\nname = "catalyst5"\n[observer]\nname = "velocity_sensor"\n[controller]\nname = "do_ctc"\n'
    path.write_text(f"duration_s = 0.05\n{parts}[plant.{section}]\n{enabled}{extra}{key} = {value}\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert name in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_the_flexible_harmonic_drive_example_builds_its_drive_and_runs():
    scenario = load_scenario(Path(__file__).parents[1] / "examples" / "flexible_harmonic_drive.toml")
    built = scenario.with_overrides({"duration_s": 0.05}).build()
    layout = built.plant.drive_layout
    assert layout.flexible == (1.0, 1.0, 1.0, 1.0, 0.0) and layout.lag_mask is not None and layout.delay == 1
    # the rigid wrist roll carries its motor as an armature; the laws know every motor's inertia
    assert built.plant.robot.model.armature.tolist() == [0.0, 0.0, 0.0, 0.0, 0.05]
    assert built.controller.robot.model.armature.tolist() == [0.5, 0.5, 0.3, 0.1, 0.05]
    result = scenario.with_overrides({"duration_s": 0.05, "engine": "python"}).run()
    assert np.all(np.isfinite(result.q))


@needs_cc
def test_the_python_engines_plant_in_c_steps_a_drive_as_pinocchio_does():
    """Lag, delays (transport, computation, measurement), flexible joints and LuGre: plant_step "c" against "numpy"."""
    built = _do_ctc(0.1).with_overrides({"Ts_s": 2 * H}).build()  # two plant steps a sample
    plant = dataclasses.replace(
        built.plant,
        actuator=Actuator(time_constant_s=5e-4, delay_samples=1, computation_delay=0.5),
        flexibility=Flexibility((1e5, 1e5, 5e4, 2e4, np.inf), 0.05, (200.0, 200.0, 100.0, 20.0, 0.0), 1e-3),
        friction=Friction(
            coulomb_nm=(0.1, 0.1, 0.05, 0.02, 1e-4),
            bristle_stiffness_nm_rad=(500.0, 500.0, 200.0, 100.0, 0.05),
            bristle_damping_nms_rad=(0.2, 0.2, 0.05, 0.01, 0.0),
        ),
        position_noise=MeasurementNoise("uniform", 1e-5, 0.0, 1),
    )
    run = sc.Run(plant, built.observer, built.controller, built.reference, 0.1, built.q0, None, 1, H, 2 * H)
    c = sc.run_on_engine("python", run, plant_step="c")
    numpy = sc.run_on_engine("python", run, plant_step="numpy")
    assert c.meta["plant_step"] == "c" and numpy.meta["plant_step"] == "numpy"
    assert np.abs(c.q - numpy.q).max() < 1e-10
    assert np.abs(c.tau - numpy.tau).max() < 1e-8 * np.abs(numpy.tau).max()
