"""Identification: the regressor against Pinocchio's RNEA, base parameters, estimators, URDF, commands, bad logs."""

import json
import re
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest
import scipy.signal

from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.identify import (
    Log,
    base_parameters,
    consistent,
    derivatives,
    design_excitation,
    least_squares,
    load_log,
    parallel_filter,
    pseudo_inertia,
    regressor,
    robot_parameters,
    urdf_of,
    write_urdf,
)
from sensorless_ctrl.identify.regressor import random_states
from sensorless_ctrl.plant import Friction
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

CLI = [sys.executable, "-m", "sensorless_ctrl.cli"]


@pytest.fixture(scope="module")
def catalyst():
    return load_robot("catalyst5")


@pytest.mark.parametrize("name", ["catalyst5", "double_pendulum_continuous", "ur5"])
def test_the_regressor_times_the_parameters_is_rnea_with_armature_plus_friction(name):
    robot = load_robot(name)
    rng = np.random.default_rng(3)
    nv = robot.nv
    armature = rng.uniform(0.01, 0.1, nv)
    arm = robot.with_armature(armature)
    fv, fc = rng.uniform(0.1, 1.0, nv), rng.uniform(0.1, 1.0, nv)
    friction = Friction(tuple(fv), tuple(fc), 0.02)
    q, v, a = random_states(robot, 20, seed=5)
    Y = regressor(robot, q, v, a, coulomb_smoothing_rad_s=0.02)
    pi = robot_parameters(arm, fv, fc)
    data = arm.model.createData()
    ops = NumpyBackend(arm)
    for k in range(len(q)):
        expected = pin.rnea(arm.model, data, q[k], v[k], a[k]) + friction.torque(v[k], ops)
        np.testing.assert_allclose(
            Y[k * nv : (k + 1) * nv] @ pi, expected, rtol=0, atol=1e-10 * max(1.0, np.abs(expected).max())
        )


def test_base_parameters_reproduce_every_torque_on_fresh_states(catalyst):
    base = base_parameters(catalyst, seed=0)
    q, v, a = random_states(catalyst, 40, seed=11)  # states the base set was not computed from
    Y = regressor(catalyst, q, v, a)
    rng = np.random.default_rng(2)
    for _ in range(3):
        pi = rng.normal(size=Y.shape[1])
        np.testing.assert_allclose(base.columns(Y) @ base.of(pi), Y @ pi, atol=1e-9 * np.abs(Y @ pi).max())
    # the independent columns are a basis: Y_b has full column rank, one column fewer does not span
    assert np.linalg.matrix_rank(base.columns(Y)) == base.rank < Y.shape[1]
    assert np.linalg.matrix_rank(Y) == base.rank
    assert len(base.labels()) == base.rank


def test_ols_on_noise_free_data_recovers_the_base_parameters(catalyst):
    base = base_parameters(catalyst)
    q, v, a = random_states(catalyst, 300, seed=21)
    Y = regressor(catalyst, q, v, a)
    true = robot_parameters(catalyst.with_armature(0.05), 0.3, 0.4)
    fit = least_squares(base.columns(Y), Y @ true, catalyst.nv)
    np.testing.assert_allclose(fit.beta, base.of(true), rtol=1e-8, atol=1e-8 * np.abs(base.of(true)).max())


def test_the_consistent_estimate_makes_an_inconsistent_ols_physical(catalyst):
    base = base_parameters(catalyst)
    q, v, a = random_states(catalyst, 12, seed=4)  # a few states, noisy torques: too little data for some links
    Y = regressor(catalyst, q, v, a)
    true = robot_parameters(catalyst)
    tau = Y @ true + np.random.default_rng(0).normal(scale=0.05, size=len(Y))
    fit = least_squares(base.columns(Y), tau, catalyst.nv)
    completed = true + np.linalg.pinv(base.K) @ (fit.beta - base.K @ true)  # OLS, completed from CAD
    eig_ols = [np.linalg.eigvalsh(pseudo_inertia(completed[10 * k : 10 * k + 10])).min() for k in range(5)]
    assert min(eig_ols) < -1e-6  # the case is inconsistent
    pi, facts = consistent(Y, tau, catalyst.nv, base, true)
    eig = [np.linalg.eigvalsh(pseudo_inertia(pi[10 * k : 10 * k + 10])).min() for k in range(5)]
    assert facts["status"] == "optimal" and min(eig) >= -1e-7  # PSD to the solver's tolerance
    assert np.all(pi[10 * catalyst.nv :] >= -1e-7)  # friction and armature
    # a pseudo-inertia is PSD exactly when the parameters are a rigid body: a point mass is, a negative mass is not
    point = pin.Inertia(1.0, np.array([0.1, 0.0, 0.0]), np.zeros((3, 3))).toDynamicParameters()
    assert np.linalg.eigvalsh(pseudo_inertia(point)).min() >= -1e-12
    assert np.linalg.eigvalsh(pseudo_inertia(-point)).min() < 0


def test_parallel_filtering_keeps_the_equation_exact(catalyst):
    q, v, a = random_states(catalyst, 400, seed=8)
    Y = regressor(catalyst, q, v, a)
    pi = robot_parameters(catalyst)
    tau = (Y @ pi).reshape(-1, catalyst.nv)
    Yf, tf, step = parallel_filter(Y, tau, catalyst.nv, 1e-3, 20.0)
    np.testing.assert_allclose(Yf @ pi, tf, atol=1e-10 * np.abs(tf).max())
    assert step == 5 and len(tf) == len(np.arange(150, 250, 5)) * catalyst.nv


def test_zero_phase_and_levant_derivatives_of_a_sine_match_the_closed_form(catalyst):
    dt, w = 1e-3, 2 * np.pi * 0.5
    t = np.arange(0, 3, dt)
    theta = 0.3 + 0.5 * np.sin(w * t)[:, None] * np.ones(5)
    log = Log(t, theta, np.zeros((len(t), 5)))
    inner = slice(600, 2400)  # away from the filters' edges and the differentiators' transient
    b, a = scipy.signal.butter(4, 0.04)  # 20 Hz at 1 kHz: the parallel filter the estimates then go through
    for estimator, tol_v, tol_a in (("zero-phase", 1e-3, 2e-2), ("levant", 0.02, 0.15), ("filtering", 0.02, 0.15)):
        d = derivatives(log, catalyst, estimator, cutoff_hz=20.0)
        v, acc = (scipy.signal.filtfilt(b, a, x[:, 0]) for x in (d.v, d.a))
        np.testing.assert_allclose(v[inner], 0.5 * w * np.cos(w * t[inner]), atol=tol_v, err_msg=estimator)
        np.testing.assert_allclose(acc[inner], -0.5 * w * w * np.sin(w * t[inner]), atol=tol_a, err_msg=estimator)
    assert np.allclose(scipy.signal.filtfilt(b, a, theta[:, 0])[inner], theta[inner, 0], atol=1e-4)


def test_an_excitation_stays_inside_its_limits_and_is_periodic(catalyst):
    exc = design_excitation(catalyst, duration_s=8.0, harmonics=3, periods=2, max_iterations=5, starts=2)
    t = np.arange(0, exc.duration_s, 1e-3)
    theta, dtheta, ddtheta = exc.coordinates(t)
    lo, hi, speed, accel = exc.limits
    assert np.all(theta >= lo - 1e-9) and np.all(theta <= hi + 1e-9)
    assert np.all(np.abs(dtheta) <= speed + 1e-9) and np.all(np.abs(ddtheta) <= accel + 1e-9)
    assert exc.margins.ok and exc.condition_number <= exc.start_condition_number * (1 + 1e-9)
    # the closed-form derivatives are the derivatives (central differences), and the period is T
    np.testing.assert_allclose(np.gradient(theta, t, axis=0)[5:-5], dtheta[5:-5], atol=1e-4)
    np.testing.assert_allclose(np.gradient(dtheta, t, axis=0)[5:-5], ddtheta[5:-5], atol=1e-3)
    np.testing.assert_allclose(exc.coordinates(t[:100] + exc.period_s)[0], theta[:100], atol=1e-12)
    np.testing.assert_allclose(exc.reference().sample(t[:50]).v, dtheta[:50])


def test_the_identified_urdf_loads_with_the_target_inertias(catalyst, tmp_path):
    target = catalyst.perturbed([1.3, 0.8, 1.1, 0.9, 1.2])
    path = write_urdf(urdf_of(catalyst), catalyst, target, tmp_path / "x.urdf")
    back = load_robot(str(path))
    for j in range(1, catalyst.model.njoints):
        np.testing.assert_allclose(
            back.model.inertias[j].toDynamicParameters(), target.model.inertias[j].toDynamicParameters(), atol=1e-9
        )
    assert back.joint_names == catalyst.joint_names


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 6 s excitation recorded on the paper's plant with friction and armature, saved as result.npz."""
    from sensorless_ctrl.identify.validate import record_excitation

    folder = tmp_path_factory.mktemp("ident")
    scenario = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_rose_do_ctc.toml").with_overrides(
        {
            "duration_s": 0.2,
            "plant.friction.enabled": True,
            "plant.friction.viscous": [0.3, 0.5, 0.3, 0.1, 2e-5],
            "plant.friction.coulomb_nm": [0.4, 0.6, 0.4, 0.15, 5e-5],
            "plant.actuator.enabled": True,
            "plant.actuator.armature_kgm2": [0.05, 0.08, 0.04, 0.01, 5e-6],
            "plant.noise.amplitude": 1e-5,
            "plant.payload.masses_kg": [0.0, 0.0, 0.0],
        }
    )
    exc = design_excitation(scenario.robot(), duration_s=6.0, harmonics=4, periods=1, max_iterations=10, starts=4)
    result = record_excitation(scenario, exc, seed=2)
    result.save(folder / "result.npz")
    scenario.write_toml(folder / "scenario.toml")
    return folder, scenario, exc


def test_identify_from_a_recorded_run_writes_its_outputs_and_a_scenario_on_the_identified_model(recorded, tmp_path):
    folder, scenario, _ = recorded
    out = tmp_path / "id"
    proc = subprocess.run(
        [*CLI, "identify", str(folder / "result.npz"), "--robot", "catalyst5", "--out", str(out),
         "--scenario", str(folder / "scenario.toml"), "--validate"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "base parameters" in proc.stdout and "held-out RMS" in proc.stdout
    # the closed loop, side by side: the CAD, identified and exact models' IAE, as validation.md has them
    table = (out / "validation.md").read_text()
    assert all(f"| {name} |" in table for name in ("CAD", "identified", "exact")) and table.strip() in proc.stdout
    found = json.loads((out / "identified.json").read_text())
    assert found["method"] == "consistent" and min(found["pseudo_inertia_min_eigenvalue"]) >= -1e-7
    assert sum(found["base"]["identified"]) >= 5
    for name in ("identified.urdf", "identified_scenario.toml", "report.md", "figures/holdout_torque.png"):
        assert (out / name).is_file(), name
    # the written scenario's laws compute with the identified model; its plant is the scenario's
    again = load_scenario(out / "identified_scenario.toml").build()
    identified = load_robot(str(out / "identified.urdf"))
    law = again.controller.model.model
    for j in range(1, law.njoints):
        np.testing.assert_allclose(
            law.inertias[j].toDynamicParameters(), identified.model.inertias[j].toDynamicParameters()
        )
    np.testing.assert_allclose(law.armature, found["armature_kgm2"])
    plant = scenario.build().plant.robot.model
    np.testing.assert_allclose(
        again.plant.robot.model.inertias[2].toDynamicParameters(), plant.inertias[2].toDynamicParameters()
    )


def test_excite_writes_a_trajectory_inside_the_limits_and_refuses_an_existing_file(tmp_path):
    out = tmp_path / "traj.csv"
    args = [*CLI, "excite", "catalyst5", "--out", str(out), "--duration", "4", "--harmonics", "2", "--periods", "1",
            "--iterations", "3", "--starts", "2"]  # fmt: skip
    proc = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "condition number" in proc.stdout and "every limit met" in proc.stdout
    from sensorless_ctrl.identify import load_trajectory

    t, theta, dtheta, _ = load_trajectory(out, load_robot("catalyst5"))
    assert t[-1] == pytest.approx(4.0) and theta.shape == (4001, 5) and np.abs(dtheta).max() > 0
    again = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert again.returncode == 2 and "already exists (pass --force to replace it)" in again.stderr


def _bad_logs(folder, good):
    t, q, tau = good["t"], good["q"], good["tau"]
    cases = {
        "few": ({"t": t[:50], "q": q[:50], "tau": tau[:50]}, "at least 200 samples"),
        "backwards": ({"t": np.concatenate([t[:300], t[299:300], t[301:]]), "q": q, "tau": tau}, "increasing times"),
        "nan": ({"t": t, "q": np.where(np.arange(len(t))[:, None] == 400, np.nan, q), "tau": tau},
                "q is not finite at sample 400"),
        "joints": ({"t": t, "q": q[:, :4], "tau": tau[:, :4]}, "one per joint"),
        "still": ({"t": t, "q": np.ones_like(q) * 0.3, "tau": tau}, "excites all"),
    }  # fmt: skip
    for name, (arrays, message) in cases.items():
        np.savez(folder / f"{name}.npz", **arrays)
        yield name, message


def test_bad_logs_are_refused_with_what_to_change_and_nothing_written(recorded, tmp_path):
    from sensorless_ctrl.identify import identify

    folder, _, _ = recorded
    robot = load_robot("catalyst5")
    log = load_log(folder / "result.npz", robot)
    good = {"t": log.t_s, "q": log.q, "tau": log.tau}
    for name, message in _bad_logs(tmp_path, good):  # from Python: each refusal says what is wrong
        with pytest.raises(InvalidParameterError, match=re.escape(message)):
            identify(load_log(tmp_path / f"{name}.npz", robot), robot)
    for name in ("backwards", "still"):  # from the command line (one read error, one fit error): one line, no file
        message = dict(_bad_logs(tmp_path, good))[name]
        out = tmp_path / f"out-{name}"
        proc = subprocess.run(
            [*CLI, "identify", str(tmp_path / f"{name}.npz"), "--robot", "catalyst5", "--out", str(out)],
            capture_output=True, text=True, timeout=240,
        )  # fmt: skip
        assert proc.returncode == 2, (name, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr, (name, proc.stderr)
        assert not out.exists() and not list(tmp_path.glob(f".out-{name}*")), name


def test_load_log_reads_a_csv_with_the_documented_columns(tmp_path, catalyst):
    t = np.arange(0, 0.5, 1e-3)
    q = np.column_stack([np.sin(t + j) for j in range(5)])
    tau = np.column_stack([np.cos(t + j) for j in range(5)])
    header = "t," + ",".join(f"q{j}" for j in range(1, 6)) + "," + ",".join(f"tau{j}" for j in range(1, 6))
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack([t, q, tau]), delimiter=",", header=header, comments="")
    log = load_log(path, catalyst)
    np.testing.assert_allclose(log.q, q)
    np.testing.assert_allclose(log.tau, tau)
    wrong = tmp_path / "wrong.csv"
    np.savetxt(wrong, np.column_stack([t, q, tau]), delimiter=",", header=header.replace("tau", "u"), comments="")
    with pytest.raises(InvalidParameterError, match="the columns t,q1,q2"):
        load_log(wrong, catalyst)


def test_an_arm_without_a_urdf_gets_its_parameters_and_a_report_that_says_why(recorded, tmp_path):
    import dataclasses

    from sensorless_ctrl.identify import identify

    folder, scenario, _ = recorded
    robot = dataclasses.replace(load_robot("catalyst5"), source="")  # not loaded from a file
    found = identify(load_log(folder / "result.npz", robot), robot, method="wls", holdout_fraction=0)
    paths = found.write(tmp_path / "x", scenario)
    assert "urdf" not in paths and "scenario" not in paths and found.holdout_rms is None
    text = (tmp_path / "x" / "report.md").read_text()
    assert "No identified URDF" in text and "holdout_torque" not in text
    assert json.loads((tmp_path / "x" / "identified.json").read_text())["method"] == "wls"
