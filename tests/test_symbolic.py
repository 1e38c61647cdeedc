"""CasADi symbolic dynamics and control laws against Pinocchio and the Python implementation."""

import subprocess
import sys
import zlib

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from sensorless_ctrl.cli import main
from sensorless_ctrl.controllers import DisturbanceObserverCTC, SuperTwisting
from sensorless_ctrl.errors import MissingDependencyError, UnknownNameError
from sensorless_ctrl.observers import LevantDifferentiator, VelocitySensor
from sensorless_ctrl.plant import MeasurementNoise, PayloadProfile, Plant, paper_disturbance
from sensorless_ctrl.references.defaults import make_reference
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.simulate import simulate
from sensorless_ctrl.symbolic import (
    build_dynamics,
    c_compiler,
    export_robot,
    load_compiled,
    pinocchio_casadi_available,
    trace,
)

from .conftest import DATA

ROBOTS = {
    "catalyst5": lambda: load_robot("catalyst5"),
    "catalyst5+1kg": lambda: load_robot("catalyst5").with_payload(1.0),
    "catalyst5 perturbed": lambda: load_robot("catalyst5").perturbed([1.1, 0.9, 1.05, 0.95, 1.0]).with_payload(0.3),
    "ur5": lambda: load_robot("ur5"),
    "panda": lambda: load_robot("panda"),
    "continuous": lambda: load_robot(DATA / "arm3_continuous.urdf"),
}


def numeric(robot, name, q, v, a, tau):
    m, d = robot.model, robot.model.createData()
    if name == "rnea":
        return pin.rnea(m, d, q, v, a)
    if name == "crba":
        M = pin.crba(m, d, q)
        return np.triu(M) + np.triu(M, 1).T
    if name == "coriolis":
        return pin.computeCoriolisMatrix(m, d, q, v)
    if name == "gravity":
        return pin.computeGeneralizedGravity(m, d, q)
    if name == "nle":
        return pin.nonLinearEffects(m, d, q, v)
    if name == "aba":
        return pin.aba(m, d, q, v, tau)
    pin.framesForwardKinematics(m, d, q)
    if name == "fk_tool":
        placement = d.oMf[robot.tool_frame_id]
        return np.concatenate([placement.translation, placement.rotation.ravel(order="F")])
    return pin.computeFrameJacobian(m, d, q, robot.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)


def call(fn, name, q, v, a, tau):
    args = {
        "rnea": (q, v, a),
        "crba": (q,),
        "coriolis": (q, v),
        "gravity": (q,),
        "nle": (q, v),
        "aba": (q, v, tau),
        "fk_tool": (q,),
        "jacobian_tool": (q,),
    }[name]
    out = fn.call([ca.DM(x) for x in args])
    if name == "fk_tool":
        return np.concatenate([np.array(out[0]).ravel(), np.array(out[1]).ravel(order="F")])
    return np.array(out[0]).squeeze()


@pytest.fixture(scope="module")
def symbolic():
    return {key: (make(), build_dynamics(make())) for key, make in ROBOTS.items()}


@pytest.mark.parametrize("key", list(ROBOTS))
@pytest.mark.parametrize("name", ["rnea", "crba", "coriolis", "gravity", "nle", "aba", "fk_tool", "jacobian_tool"])
def test_symbolic_matches_pinocchio(symbolic, key, name):
    robot, sym = symbolic[key]
    rng = np.random.default_rng(zlib.crc32(f"{key}:{name}".encode()))  # hash() of a str changes per process
    fn = sym[name]
    worst = 0.0
    for _ in range(100):
        theta = rng.uniform(-np.pi, np.pi, robot.nv)
        q = robot.from_coordinates(theta)
        v, a, tau = rng.uniform(-2, 2, (3, robot.nv))
        expected = np.asarray(numeric(robot, name, q, v, a, tau)).squeeze()
        got = call(fn, name, q, v, a, tau).reshape(expected.shape)
        worst = max(worst, np.abs(got - expected).max() / max(np.abs(expected).max(), 1e-12))
    assert worst < 1e-10


def test_payload_as_an_input(catalyst):
    sym = build_dynamics(catalyst, payload_input=True)
    rng = np.random.default_rng(3)
    for m in (0.0, 0.4, 1.0):
        loaded = catalyst.with_payload(m)
        for _ in range(10):
            q, v, a, tau = rng.uniform(-1, 1, (4, 5))
            np.testing.assert_allclose(
                np.array(sym["rnea"](q, v, a, m)).ravel(), numeric(loaded, "rnea", q, v, a, tau), rtol=1e-10, atol=1e-12
            )
            np.testing.assert_allclose(
                np.array(sym["aba"](q, v, tau, m)).ravel(), numeric(loaded, "aba", q, v, a, tau), rtol=1e-9, atol=1e-9
            )


@pytest.mark.parametrize("key", ["catalyst5+1kg", "ur5", "panda"])
def test_mdot_minus_2c_is_skew(symbolic, key):
    robot, sym = symbolic[key]
    q, v = ca.SX.sym("q", robot.nq), ca.SX.sym("v", robot.nv)
    M = sym["crba"](q)
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, v), robot.nv, robot.nv)  # CasADi's own derivative
    S = ca.Function("S", [q, v], [Mdot - 2 * sym["coriolis"](q, v)])
    rng = np.random.default_rng(5)
    theta, dtheta = rng.uniform(-1, 1, robot.nv), rng.uniform(-1, 1, robot.nv)
    for _ in range(20):  # along a random trajectory
        theta = theta + 0.05 * dtheta
        dtheta = dtheta + 0.05 * rng.normal(size=robot.nv)
        s = np.array(S(theta, dtheta))
        assert np.abs(s + s.T).max() < 1e-10 * max(1.0, np.abs(s).max())


@pytest.mark.parametrize("key", ["catalyst5+1kg", "ur5", "panda"])
def test_rnea_jacobian_matches_pinocchio_derivatives(symbolic, key):
    robot, sym = symbolic[key]
    q, v, a = ca.SX.sym("q", robot.nq), ca.SX.sym("v", robot.nv), ca.SX.sym("a", robot.nv)
    tau = sym["rnea"](q, v, a)
    D = ca.Function("D", [q, v, a], [ca.jacobian(tau, q), ca.jacobian(tau, v), ca.jacobian(tau, a)])
    rng = np.random.default_rng(9)
    data = robot.model.createData()
    for _ in range(10):
        qq, vv, aa = rng.uniform(-1, 1, (3, robot.nv))
        dq, dv, da = pin.computeRNEADerivatives(robot.model, data, qq, vv, aa)
        da = np.triu(da) + np.triu(da, 1).T
        got = D(qq, vv, aa)
        for g, e in zip(got, (dq, dv, da)):
            np.testing.assert_allclose(np.array(g), e, rtol=1e-10, atol=1e-10)


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_generated_c_and_serialized_files(tmp_path, catalyst):
    out = tmp_path / "exp"
    out.mkdir()
    exported = export_robot(catalyst.with_payload(1.0), out, ("dynamics", "controllers"), ("casadi", "c"))
    names = {e.name for e in exported}
    assert names == {
        "rnea",
        "crba",
        "coriolis",
        "gravity",
        "nle",
        "aba",
        "fk_tool",
        "jacobian_tool",
        "levant_start",
        "levant_step",
        "super_twisting_start",
        "super_twisting_step",
        "do_ctc_start",
        "do_ctc_step",
    }
    sym = build_dynamics(catalyst.with_payload(1.0))
    rng = np.random.default_rng(0)
    q, v, tau = rng.uniform(-1, 1, (3, 5))
    compiled = load_compiled("aba", out / "libaba.so")
    np.testing.assert_allclose(np.array(compiled(q, v, tau)), np.array(sym["aba"](q, v, tau)), rtol=1e-12)
    np.testing.assert_allclose(
        np.array(compiled(q, v, tau)).ravel(), numeric(catalyst.with_payload(1.0), "aba", q, v, None, tau), rtol=1e-10
    )
    # The serialized files load in a fresh process and give the same numbers.
    code = (
        "import casadi, numpy as np, sys; f = casadi.Function.load(sys.argv[1]); "
        "print(repr(np.array(f(np.array([0.1, 0.2, 0.3, -0.4, 0.5]))).ravel().tolist()))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(out / "gravity.casadi")], capture_output=True, text=True, check=True
    )
    values = np.array(eval(proc.stdout))
    np.testing.assert_allclose(values, np.array(sym["gravity"]([0.1, 0.2, 0.3, -0.4, 0.5])).ravel(), rtol=1e-15)
    readme = (out / "README.md").read_text()
    assert "`super_twisting_step`" in readme and "input `q_hat`" in readme


def paper_like_plant(robot):
    return Plant.from_nominal(
        robot,
        [1.08, 0.92, 1.06, 0.95, 1.04],
        payload=PayloadProfile.paper(),
        disturbance=paper_disturbance(),
        position_noise=MeasurementNoise("uniform", 1e-4),
        velocity_noise=MeasurementNoise("uniform", 1e-3),
    )


def test_exported_sensorless_law_reproduces_the_simulation(catalyst):
    """The traced Levant and super-twisting steps, fed the run's measurements, give its estimates and torques."""
    ref = make_reference(catalyst, "circle", 1.0)
    obs, ctl = LevantDifferentiator(catalyst, 1e-4), SuperTwisting(catalyst, 1e-4)
    q0 = ref.sample(np.zeros(1)).q[0] + 0.1
    res = simulate(paper_like_plant(catalyst), obs, ctl, ref, 1.0, q0=q0, v0=np.zeros(5), seed=4)
    lev, sta = trace(obs), trace(ctl)
    z = np.array(lev.start(res.y[0])[0]).ravel()
    w = np.array(sta.start(res.q_hat[0], res.v_hat[0])).ravel()
    worst_tau = worst_est = 0.0
    for k in range(len(res.t_s)):
        if k > 0:
            z, qh, vh = (np.array(x).ravel() for x in lev.step(z, res.y[k]))
        else:
            qh, vh = z[:5], z[5:]
        worst_est = max(worst_est, np.abs(qh - res.q_hat[k]).max(), np.abs(vh - res.v_hat[k]).max())
        w_next, tau = sta.step(w, res.t_s[k], qh, vh, res.qd[k], res.dqd[k], res.ddqd[k])
        worst_tau = max(worst_tau, np.abs(np.array(tau).ravel() - res.tau[k]).max())
        w = np.array(w_next).ravel()
    assert worst_est < 1e-10
    assert worst_tau < 1e-10


def test_exported_do_ctc_reproduces_the_simulation(catalyst):
    ref = make_reference(catalyst, "rose", 1.0)
    ctl = DisturbanceObserverCTC(catalyst, 1e-4)
    q0 = ref.sample(np.zeros(1)).q[0] + 0.1
    res = simulate(
        paper_like_plant(catalyst), VelocitySensor(catalyst, 1e-4), ctl, ref, 1.0, q0=q0, v0=np.zeros(5), seed=4
    )
    law = trace(ctl)
    z = np.array(law.start(res.q_hat[0], res.v_hat[0])).ravel()
    np.testing.assert_allclose(z, res.controller_state[0], rtol=1e-15)
    worst = 0.0
    for k in range(len(res.t_s)):
        z_next, tau = law.step(z, res.t_s[k], res.q_hat[k], res.v_hat[k], res.qd[k], res.dqd[k], res.ddqd[k])
        worst = max(worst, np.abs(np.array(tau).ravel() - res.tau[k]).max() / max(1.0, np.abs(res.tau[k]).max()))
        z = np.array(z_next).ravel()
    assert worst < 1e-10


def test_levant_step_on_continuous_joints(arm_continuous):
    obs = LevantDifferentiator(arm_continuous, 1e-4, L=10.0)
    fn = trace(obs).step
    rng = np.random.default_rng(2)
    z0 = arm_continuous.from_coordinates(np.array([3.1, 0.2, -0.1]))
    z1 = rng.uniform(-1, 1, 3)
    y = arm_continuous.from_coordinates(np.array([-3.1, 0.21, -0.1]))  # across the wrap
    (state, _, _) = obs.update(obs.ops, (z0, z1), obs.measurement(y))
    got = np.array(fn(np.concatenate([z0, z1]), y)[0]).ravel()
    np.testing.assert_allclose(got[: z0.size], state[0], atol=1e-12)
    np.testing.assert_allclose(got[z0.size :], state[1], atol=1e-12)


def test_export_errors(tmp_path, monkeypatch, capsys):
    assert main(["export", "--robot", "no_such_robot", "--out", str(tmp_path / "a")]) == 2
    assert "unknown robot 'no_such_robot'" in capsys.readouterr().err
    with pytest.raises(UnknownNameError, match="unknown frame 'nope'"):
        load_robot("catalyst5", tool_frame="nope")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert main(["export", "--what", "dynamics", "--format", "c", "--out", str(tmp_path / "b")]) == 2
    assert "no C compiler found" in capsys.readouterr().err
    d = tmp_path / "c"
    d.mkdir()
    with pytest.raises(MissingDependencyError, match="no C compiler"):
        export_robot(load_robot(), d, ("dynamics",), ("c",))
    assert main(["export", "--what", "dynamics", "--format", "casadi", "--out", str(tmp_path / "d")]) == 0
    assert (tmp_path / "d" / "rnea.casadi").is_file()
    assert main(["export", "--what", "nothing", "--format", "casadi", "--out", str(tmp_path / "e")]) == 2


@pytest.mark.skipif(not pinocchio_casadi_available(), reason="pinocchio.casadi is not in Pinocchio's pip wheel")
def test_pinocchio_casadi_backend_agrees(catalyst):  # pragma: no cover - conda installs only
    native = build_dynamics(catalyst, backend="native")
    other = build_dynamics(catalyst, backend="pinocchio")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, v, a = rng.uniform(-1, 1, (3, 5))
        np.testing.assert_allclose(np.array(native["rnea"](q, v, a)), np.array(other["rnea"](q, v, a)), rtol=1e-10)
        np.testing.assert_allclose(np.array(native["coriolis"](q, v)), np.array(other["coriolis"](q, v)), rtol=1e-9)


def test_pinocchio_backend_missing_is_a_clear_error(catalyst):
    if pinocchio_casadi_available():
        pytest.skip("pinocchio.casadi is installed")
    with pytest.raises(MissingDependencyError, match="conda-forge"):
        build_dynamics(catalyst, backend="pinocchio")
