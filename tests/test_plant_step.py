"""The Python engine's plant in C: the compiled plant part against Plant.rk4 on Pinocchio, and when it is used."""

import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.native.plant_step import MIN_STEPS, plant_stepper, use_c_plant
from sensorless_ctrl.plant import Friction
from sensorless_ctrl.symbolic import c_compiler

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="the plant in C needs a C compiler")


def _plant(robot, **kw):
    return sc.Plant.from_nominal(robot, np.linspace(0.9, 1.1, robot.model.njoints - 1), **kw)


def _check_steps(plant, m, rng, n=40, h=1e-4):
    """n samples of m steps each, from random states, torques and disturbances: C against numpy, per sample."""
    robot = plant.robot
    nv = robot.nv
    stepper = plant_stepper(plant, h, m)
    ops = NumpyBackend(robot, payload=True)
    pay = rng.uniform(0.0, 1.0, n * m)
    tau_d = rng.normal(0.0, 1e-4, (2 * n * m + 1, nv))
    stepper.bind(pay, tau_d)
    worst = 0.0
    for k in range(n):
        # states and torques of a tracking arm: accelerations of a few rad/s² (the Catalyst's wrist
        # roll has so small an inertia that 0.5 N·m more would give it 5e5 rad/s², where RK4 at
        # 1e-4 s is unstable and any two implementations part)
        q = robot.from_coordinates(rng.uniform(-1.0, 1.0, nv))
        v = rng.uniform(-0.5, 0.5, nv)
        tau = pin.rnea(robot.model, robot.model.createData(), q, v, rng.uniform(-5.0, 5.0, nv))
        tau = plant.applied_torque(ops, tau)
        assert stepper.covers(k * m)
        qc, vc = stepper.step(q, v, tau, k * m)
        qn, vn = q, v
        for j in range(k * m, k * m + m):
            qn, vn = plant.rk4(ops, qn, vn, tau, tau_d[2 * j], tau_d[2 * j + 1], tau_d[2 * j + 2], pay[j], h)
        worst = max(worst, np.abs(qc - qn).max(), np.abs(vc - vn).max() * h)
        np.testing.assert_allclose(vc, vn, rtol=0, atol=1e-11 * (1 + np.abs(vn).max()))
    assert not stepper.covers(n * m)  # past the bound arrays: the engine falls back to Python there
    return worst


@needs_cc
@pytest.mark.parametrize("m", [1, 3])
def test_c_steps_are_pinocchios_rk4_with_payload_friction_and_saturation(catalyst, rng, m):
    friction = Friction(viscous=(0.05,) * 4 + (0.0,), coulomb_nm=(0.02,) * 4 + (0.0,), smoothing_rad_s=0.05)
    plant = _plant(catalyst, friction=friction, saturate=True)
    assert _check_steps(plant, m, rng) < 1e-12


@needs_cc
def test_c_steps_on_the_manifold_of_a_continuous_joint(arm_continuous, rng):
    assert arm_continuous.nq == arm_continuous.nv + 1
    assert _check_steps(_plant(arm_continuous), 2, rng) < 1e-12


@needs_cc
def test_a_run_with_its_plant_in_c_is_the_run_on_pinocchio_to_rounding(catalyst):
    ref = sc.make_reference(catalyst, "circle", 0.3)
    plant = _plant(catalyst, payload=sc.PayloadProfile.paper(), disturbance=sc.paper_disturbance())
    runs = {}
    for how in ("c", "numpy"):
        obs, ctl = sc.TrueState(catalyst, 1e-4), sc.ComputedTorque(catalyst, 1e-4)
        runs[how] = sc.simulate(plant, obs, ctl, ref, 0.3, q0=ref.sample(np.zeros(1)).q[0] + 0.05, plant_step=how)
        assert runs[how].meta["plant_step"] == how
    # computed torque with the true state does not amplify rounding: measured 1e-14 rad
    assert np.abs(runs["c"].q - runs["numpy"].q).max() < 1e-11
    np.testing.assert_allclose(runs["c"].tau, runs["numpy"].tau, rtol=0, atol=1e-8)


def test_which_runs_step_their_plant_in_c(catalyst):
    assert not use_c_plant("numpy", 10 * MIN_STEPS)
    assert use_c_plant("c", 1)
    assert use_c_plant("auto", MIN_STEPS) == (c_compiler() is not None)
    assert not use_c_plant("auto", MIN_STEPS - 1)
    with pytest.raises(InvalidParameterError, match="plant_step"):
        use_c_plant("fortran", 1)
    ref = sc.make_reference(catalyst, "circle", 0.01)
    obs, ctl = sc.TrueState(catalyst, 1e-4), sc.ComputedTorque(catalyst, 1e-4)
    short = sc.simulate(_plant(catalyst), obs, ctl, ref, 0.01)  # 100 steps: "auto" keeps Pinocchio from Python
    assert short.meta["plant_step"] == "numpy"


def test_the_mujoco_benchmark_runs_both_loops(capsys):
    pytest.importorskip("mujoco")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "bench_mujoco.py"
    spec = importlib.util.spec_from_file_location("bench_mujoco", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--duration", "0.05", "--rounds", "1"]) == 0
    out = capsys.readouterr().out
    assert "MuJoCo: mj_fullM + qfrc_bias" in out and out.strip().splitlines()[-1].startswith("ratio (Python engine")
    # the same law on two plants built from one URDF
    diff = float(out.split("largest |q_MuJoCo - q_ours|: ")[1].split(" rad")[0])
    assert diff < 1e-9


@needs_cc
def test_a_continuous_joint_arm_runs_with_its_plant_in_c(arm_continuous):
    ref = sc.make_reference(arm_continuous, "circle", 0.2)
    plant = _plant(arm_continuous, payload=sc.PayloadProfile.paper())
    runs = {}
    for how in ("c", "numpy"):
        obs, ctl = sc.TrueState(arm_continuous, 2e-4), sc.ComputedTorque(arm_continuous, 2e-4)
        runs[how] = sc.simulate(plant, obs, ctl, ref, 0.2, Ts_s=2e-4, plant_step=how)  # m = 2 steps a sample
    assert runs["c"].q.shape[1] == arm_continuous.nq == arm_continuous.nv + 1
    assert np.abs(runs["c"].q - runs["numpy"].q).max() < 1e-11
    # the (cos, sin) pair of the continuous joint stays on the unit circle
    (joint,) = [j for j in arm_continuous.model.joints if j.nq == 2]
    pair = runs["c"].q[:, joint.idx_q : joint.idx_q + 2]
    assert np.abs(np.hypot(*pair.T) - 1.0).max() < 1e-12


class _NumpyOnlyPlant(sc.Plant):
    """A plant whose saturation calls numpy directly: it runs from Python, and cannot be traced."""

    def applied_torque(self, ops, tau):
        return np.asarray(tau, dtype=float).clip(-50.0, 50.0)


def test_a_plant_that_does_not_trace_runs_on_pinocchio_and_says_why(catalyst, monkeypatch):
    import sensorless_ctrl.native.plant_step as plant_step
    from sensorless_ctrl.engine.compiled import library_key
    from sensorless_ctrl.errors import NotCompilableError
    from sensorless_ctrl.native.plant_part import plant_key

    plant = _NumpyOnlyPlant(robot=catalyst.with_payload(0.0))
    base = sc.Plant(robot=catalyst.with_payload(0.0))
    # the subclass's own code is in the keys: it never reuses the base plant's compiled library
    assert plant_key(plant, 1e-4, 1, 1) != plant_key(base, 1e-4, 1, 1)
    laws = sc.TrueState(catalyst, 1e-4), sc.ComputedTorque(catalyst, 1e-4)
    assert library_key(plant, *laws, 1e-4, 1) != library_key(base, *laws, 1e-4, 1)
    ref = sc.make_reference(catalyst, "circle", 0.01)
    obs, ctl = sc.TrueState(catalyst, 1e-4), sc.ComputedTorque(catalyst, 1e-4)
    with pytest.raises(NotCompilableError, match="cannot run in C"):
        sc.simulate(plant, obs, ctl, ref, 0.01, plant_step="c")
    monkeypatch.setattr(plant_step, "MIN_STEPS", 10)  # "auto" wants C for this 100-step run
    result = sc.simulate(plant, obs, ctl, ref, 0.01)
    if c_compiler() is not None:
        assert result.meta["plant_step"] == "numpy" and "_NumpyOnlyPlant" in result.meta["plant_step_note"]
