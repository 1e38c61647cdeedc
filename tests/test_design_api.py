"""The design API: the dynamics a law may use, task-space control and metrics, plugins, paths, defaults.

Every operation is checked against Pinocchio (its own numerics) or finite differences, on the
Catalyst and on an arm with a continuous joint (nq ≠ nv); the controllers against closed forms of
what they should achieve on the exact model.
"""

import csv
import json
import os
import subprocess
import sys
import textwrap
import warnings
from typing import ClassVar

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.kinematics import frame_positions
from sensorless_ctrl.metrics import ShortWindowWarning, compute_metrics
from sensorless_ctrl.scenario import Scenario, default_parameters, load_scenario
from sensorless_ctrl.symbolic.backend import CasadiBackend

from .conftest import DATA

WORLD = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _configs(robot, n, seed=0):
    m = robot.model
    rng = np.random.default_rng(seed)
    return [pin.integrate(m, pin.neutral(m), rng.uniform(-1.5, 1.5, m.nv)) for _ in range(n)]


@pytest.fixture(scope="module", params=["catalyst5", "continuous", "panda"])
def arm(request):
    return sc.load_robot(DATA / "arm3_continuous.urdf" if request.param == "continuous" else request.param)


# ----------------------------------------------------------------------------- dynamics operations
def test_numpy_operations_are_pinocchios(arm):
    ops, m = sc.NumpyBackend(arm), arm.model
    d = m.createData()
    fid = arm.tool_frame_id
    rng = np.random.default_rng(1)
    for q in _configs(arm, 4):
        v = rng.normal(size=arm.nv)
        M = ops.mass(q)
        assert np.allclose(ops.mass_inverse(q) @ M, np.eye(arm.nv), atol=1e-9)
        assert np.allclose(ops.coriolis(q, v), pin.computeCoriolisMatrix(m, d, q, v), atol=1e-12)
        # C v + g is Pinocchio's nonlinear effects: the matrix is the one of the dynamics
        assert np.allclose(ops.coriolis(q, v) @ v + ops.gravity(q), pin.nonLinearEffects(m, d, q, v), atol=1e-10)
        pin.framesForwardKinematics(m, d, q)
        assert np.allclose(ops.frame_position(q), d.oMf[fid].translation, atol=1e-14)
        assert np.allclose(ops.frame_placement(q)[1], d.oMf[fid].rotation, atol=1e-14)
        pin.computeJointJacobians(m, d, q)
        assert np.allclose(ops.frame_jacobian(q), pin.getFrameJacobian(m, d, fid, WORLD), atol=1e-13)
        pin.forwardKinematics(m, d, q, v, np.zeros(arm.nv))
        classical = pin.getFrameClassicalAcceleration(m, d, fid, WORLD).vector
        assert np.allclose(ops.frame_jdot_v(q, v), classical, atol=1e-12)


def test_jdot_v_is_the_derivative_of_j_v_along_v(arm):
    """J̇v against central finite differences of J(q(t)) v along q(t) = q ⊕ t v (on the manifold)."""
    ops, m = sc.NumpyBackend(arm), arm.model
    rng = np.random.default_rng(2)
    h = 1e-6
    for q in _configs(arm, 3, seed=3):
        v = rng.normal(size=arm.nv)
        ahead, behind = pin.integrate(m, q, h * v), pin.integrate(m, q, -h * v)
        fd = (ops.frame_jacobian(ahead) @ v - ops.frame_jacobian(behind) @ v) / (2 * h)
        scale = 1.0 + np.abs(fd).max()
        assert np.abs(ops.frame_jdot_v(q, v) - fd).max() < 1e-6 * scale


def test_casadi_operations_equal_numpys(arm):
    nb, cb = sc.NumpyBackend(arm), CasadiBackend(arm)
    Q, V = ca.SX.sym("q", arm.nq), ca.SX.sym("v", arm.nv)
    names = [
        ("mass_inverse", (Q,)),
        ("coriolis", (Q, V)),
        ("frame_position", (Q,)),
        ("frame_jacobian", (Q,)),
        ("frame_jdot_v", (Q, V)),
    ]
    rng = np.random.default_rng(4)
    for q in _configs(arm, 3, seed=5):
        v = rng.normal(size=arm.nv)
        for name, syms in names:
            f = ca.Function(name, list(syms), [getattr(cb, name)(*syms)])
            args = (q, v)[: len(syms)]
            ref = getattr(nb, name)(*args)
            got = np.array(f(*args)).reshape(np.shape(ref))
            assert np.abs(got - ref).max() <= 1e-10 * (1.0 + np.abs(ref).max()), name
        _, R = cb.frame_placement(Q)
        _, Rr = nb.frame_placement(q)
        assert np.allclose(np.array(ca.Function("R", [Q], [R])(q)), Rr, atol=1e-13)


def test_any_frame_by_name_and_an_unknown_one():
    robot = sc.load_robot("catalyst5")
    ops = sc.NumpyBackend(robot)
    m, d = robot.model, robot.model.createData()
    name = m.frames[5].name
    q = robot.q_rest + 0.1
    pin.framesForwardKinematics(m, d, q)
    assert np.allclose(ops.frame_position(q, name), d.oMf[m.getFrameId(name)].translation)
    with pytest.raises(sc.errors.UnknownNameError, match="no_such_frame"):
        ops.frame_position(q, "no_such_frame")
    with pytest.raises(sc.errors.UnknownNameError):
        sc.OperationalSpace(robot, 1e-4, frame="no_such_frame")


def test_frame_positions_of_many_configurations_are_pinocchios(arm):
    m, d = arm.model, arm.model.createData()
    qs = _configs(arm, 40, seed=6)
    ref = []
    for q in qs:
        pin.framesForwardKinematics(m, d, q)
        ref.append(d.oMf[arm.tool_frame_id].translation.copy())
    assert np.abs(frame_positions(arm, np.array(qs)) - np.array(ref)).max() < 1e-14


# ----------------------------------------------------------------------------- the controllers
def _exact_state(robot, seed=7):
    q = _configs(robot, 1, seed=seed)[0]
    rng = np.random.default_rng(seed)
    return q, 0.3 * rng.normal(size=robot.nv)


@pytest.mark.parametrize("name", ["catalyst5", "continuous"])
def test_operational_space_gives_the_task_acceleration_it_asks_for(name):
    """On the exact model, τ makes p̈ = a_x (Pinocchio's ABA, then J q̈ + J̇ v) and, in the null space, q̈ = a₀."""
    robot = sc.load_robot(DATA / "arm3_continuous.urdf" if name == "continuous" else name)
    ctl = sc.OperationalSpace(robot, 1e-4, damping=1e-12)
    ops, m = ctl.ops, robot.model
    d = m.createData()
    q, v = _exact_state(robot)
    qd, dqd = pin.integrate(m, q, 0.02 * np.ones(robot.nv)), v + 0.1
    ddqd = np.linspace(-1, 1, robot.nv)
    _, tau = ctl.update(ops, None, 0.0, q, v, qd, dqd, ddqd)
    qdd = pin.aba(m, d, q, v, tau)
    J = ops.frame_jacobian(q)[:3]
    pd, dpd, ddpd = ctl.task_reference(ops, qd, dqd, ddqd)
    a_x = ddpd + ctl.kd * (dpd - J @ v) + ctl.kp * (pd - ops.frame_position(q))
    p_ddot = J @ qdd + ops.frame_jdot_v(q, v)[:3]
    assert np.abs(p_ddot - a_x).max() < 1e-6 * (1 + np.abs(a_x).max())
    # Orthogonally to the task, in M's metric: q̈ − a₀ lies in the range of M⁻¹ Jᵀ.
    a0 = ddqd + ctl.kd_null * (dqd - v) + ctl.kp_null * pin.difference(m, q, qd)
    MiJt = np.linalg.solve(ops.mass(q), J.T)
    residual = (qdd - a0) - MiJt @ np.linalg.lstsq(MiJt, qdd - a0, rcond=None)[0]
    assert np.abs(residual).max() < 1e-6 * (1 + np.abs(qdd).max())


def test_the_task_reference_is_the_kinematics_of_the_joint_reference():
    robot = sc.load_robot("catalyst5")
    ref = sc.make_reference(robot, "circle", 2.0)
    t = np.linspace(0.5, 1.5, 5)
    s = ref.sample(t)
    ctl = sc.TaskSpaceSuperTwisting(robot, 1e-4)
    h = 1e-5
    for k, tk in enumerate(t):
        pd, dpd, ddpd = ctl.task_reference(ctl.ops, s.q[k], s.v[k], s.a[k])
        assert np.allclose(pd, ctl.ops.frame_position(s.q[k]))
        around = ref.sample(np.array([tk - h, tk + h]))
        p_m, p_p = (ctl.ops.frame_position(x) for x in around.q)
        assert np.allclose(dpd, (p_p - p_m) / (2 * h), atol=1e-6)
        v_m, v_p = (ctl.ops.frame_jacobian(x)[:3] @ y for x, y in zip(around.q, around.v))
        assert np.allclose(ddpd, (v_p - v_m) / (2 * h), atol=1e-4)


def _loop(robot, controller, observer="true_state", duration=2.0, payload=0.0, engine="python"):
    plant = sc.Plant.from_nominal(robot, 1.0, payload=sc.PayloadProfile((0.0,), (payload,)))
    ref = sc.make_reference(robot, "circle", duration)
    obs = sc.TrueState(robot, 1e-4) if observer == "true_state" else sc.LevantDifferentiator(robot, 1e-4)
    q0 = pin.integrate(robot.model, ref.sample(np.zeros(1)).q[0], 0.02 * np.ones(robot.nv))
    return sc.run_on_engine(engine, plant, obs, controller, ref, duration, q0=q0, v0=np.zeros(robot.nv), seed=1)


@pytest.mark.parametrize("law", ["slotine_li", "operational_space", "task_super_twisting"])
def test_each_new_law_converges_on_the_exact_model(law):
    """Exact model, no payload, disturbance nor noise, sensorless: the tracking error vanishes (Lyapunov for
    Slotine–Li, p̈ = a_x for the task laws) but for the differentiator's discretization error."""
    robot = sc.load_robot("catalyst5")
    ctl = sc.CONTROLLERS.get(law)(robot, 1e-4)
    r = _loop(robot, ctl, "levant", duration=2.5, engine="compiled")
    m = compute_metrics(r, t_settle_s=1.5, robot=robot)
    assert max(m.peak_after) < 1e-4
    assert m.tool_peak_after_mm < 0.05


@pytest.mark.parametrize("law", ["slotine_li", "operational_space", "task_super_twisting"])
def test_each_new_law_runs_sensorless_on_both_engines_alike(law):
    """End to end on the Catalyst (the compiled sample's step is the Python one's on the continuous
    arm too: tests/test_laws.py)."""
    robot = sc.load_robot("catalyst5")
    runs = [_loop(robot, sc.CONTROLLERS.get(law)(robot, 1e-4), "levant", 0.02, 0.5, e) for e in ("python", "compiled")]
    assert runs[1].meta.engine == "compiled"
    # 200 samples of a chattering loop: the engines agree to round-off amplified a little
    assert np.abs(runs[0].q - runs[1].q).max() < 1e-8


def test_new_laws_export(tmp_path):
    from sensorless_ctrl.symbolic import export_law

    robot = sc.load_robot("catalyst5")
    q, v = robot.q_rest + 0.05, np.full(5, 0.1)
    for law in ("slotine_li", "operational_space", "task_super_twisting"):
        ctl = sc.CONTROLLERS.get(law)(robot, 1e-4)
        step = export_law(ctl, tmp_path / law, formats=("casadi",))[1]
        f = ca.Function.load(str(step.casadi_file))
        state = ctl.initial_state(ctl.ops, q, v)
        flat = np.zeros(0) if state is None else state
        args = [flat, 0.0, q, v, q + 0.01, v, np.zeros(5)]
        out = f(*args[: f.n_in()])
        _, tau = ctl.update(ctl.ops, state, 0.0, q, v, q + 0.01, v, np.zeros(5))
        assert np.allclose(np.array(out[-1]).ravel(), tau, rtol=1e-9, atol=1e-9), law


def test_bench_all_has_the_new_laws_and_they_trace():
    from types import SimpleNamespace

    from sensorless_ctrl.study import StudyConfig
    from sensorless_ctrl.study.bench import bench_cases
    from sensorless_ctrl.symbolic import trace

    # The documented study's identification and calibration (docs/study), as bench_cases reads a study.
    docs = DATA.parent.parent / "docs" / "study"
    study = SimpleNamespace(
        identification=json.loads((docs / "identification.json").read_text()),
        calibration=json.loads((docs / "calibration.json").read_text()),
        config=StudyConfig(),
    )
    cases = bench_cases(study, 0.5, include_all=True)
    for law in ("slotine_li", "operational_space", "task_super_twisting"):
        mine = [c for c in cases if c.label == f"{law}+levant"]
        assert len(mine) == 2  # both paths
        built = mine[0].scenario.build()
        assert built.controller.registered_name == law
        trace(built.controller)  # compiles: no fallback to the Python engine


# ----------------------------------------------------------------------------- metrics
def test_tool_metrics_are_the_forward_kinematics_error():
    robot = sc.load_robot("catalyst5")
    r = _loop(robot, sc.SuperTwisting(robot, 1e-4), "levant", 0.6, 0.5, "compiled")
    m = compute_metrics(r, t_settle_s=0.05, robot=robot)
    model, data = robot.model, robot.model.createData()
    err = []
    for q, qd in zip(r.q, r.qd):
        pin.framesForwardKinematics(model, data, q)
        p = data.oMf[robot.tool_frame_id].translation.copy()
        pin.framesForwardKinematics(model, data, qd)
        err.append(1e3 * np.linalg.norm(data.oMf[robot.tool_frame_id].translation - p))
    err = np.array(err)
    after = r.t_s >= 0.05
    assert m.tool_iae_mm_s == pytest.approx(np.trapezoid(err, r.t_s), rel=1e-10)
    assert m.tool_peak_after_mm == pytest.approx(err[after].max(), rel=1e-10)
    assert m.tool_rms_after_mm == pytest.approx(np.sqrt(np.mean(err[after] ** 2)), rel=1e-10)
    assert compute_metrics(r).tool_iae_mm_s is None  # without the robot, none


def test_a_short_after_window_is_flagged_and_warned():
    robot = sc.load_robot("catalyst5")
    r = _loop(robot, sc.SuperTwisting(robot, 1e-4), "levant", 0.7, 0.0, "compiled")
    with pytest.warns(ShortWindowWarning, match="window"):
        m = compute_metrics(r)  # t_settle 2 s after a 0.7 s run: one sample
    assert not m.window_ok and m.window_s == 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error", ShortWindowWarning)
        ok = compute_metrics(r, t_settle_s=0.1)
    assert ok.window_ok and ok.window_s == pytest.approx(0.6)
    assert np.array_equal(m.rms_after, m.peak_after)  # what the flag warns of: one sample, RMS = peak


def test_the_readme_example_has_a_meaningful_window():
    readme = (DATA.parent.parent / "README.md").read_text()
    block = readme.split("## Python", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", ShortWindowWarning)
        exec(compile(block, "README.md", "exec"), {})


# ----------------------------------------------------------------------------- defaults
ARMS = ["ur5", "kinova", "z1", DATA / "arm3_continuous.urdf", DATA / "arm3_revolute.urdf"]


@pytest.mark.parametrize("name", ARMS, ids=lambda a: str(a).rsplit("/", 1)[-1])
def test_python_defaults_are_the_scenario_files(name):
    robot = sc.load_robot(name)
    for law, obs in (("super_twisting", "levant"), ("do_ctc", "velocity_sensor"), ("computed_torque", "levant")):
        built = Scenario.from_dict(
            {"robot": {"name": str(name)}, "observer": {"name": obs}, "controller": {"name": law}}
        ).build()
        py = sc.CONTROLLERS.get(law)(robot, 1e-4)
        for k in ("a", "b", "c", "kp", "kd", "kv"):
            if hasattr(py, k):
                assert np.array_equal(getattr(py, k), getattr(built.controller, k)), (law, k)
        if obs == "levant":
            assert np.array_equal(sc.LevantDifferentiator(robot, 1e-4).L, built.observer.L)
    # off the Catalyst the defaults are the model's, not Table 3 (the scaled floor is Table 3's)
    scaled = default_parameters(robot, "super_twisting")
    assert set(scaled) == {"a", "b"} and min(scaled["b"]) >= 150.0


def test_python_defaults_with_a_payload_match_a_scenario_with_it():
    robot = sc.load_robot("ur5")
    built = Scenario.from_dict(
        {
            "robot": {"name": "ur5"},
            "plant": {"payload": {"times_s": [0, 1], "masses_kg": [0, 2.0]}},
            "observer": {"name": "levant"},
            "controller": {"name": "super_twisting"},
        }
    ).build()
    mine = default_parameters(robot, "super_twisting", payload_kg=2.0)
    assert np.array_equal(mine["b"], built.controller.b) and np.array_equal(mine["a"], built.controller.a)
    assert not np.array_equal(mine["b"], default_parameters(robot, "super_twisting")["b"])


def test_a_law_of_ones_own_declares_scaled_defaults_and_gets_them_on_every_path(monkeypatch):
    """A plugin law's ``scaled_defaults``: the scenario passes them, Python designs the same, the fixed ones stay."""
    from sensorless_ctrl.gains import scaled_defaults

    class ScaledPD(sc.Controller):
        scaled_defaults: ClassVar[dict[str, str]] = {"k": "kp", "d": "kd"}

        def __init__(self, robot, dt_s, k=None, d=None):
            super().__init__(robot, dt_s)
            scaled = scaled_defaults(robot, self) if k is None and d is None else {}
            self.k = np.asarray(scaled.get("k", 1.0) if k is None else k, dtype=float)
            self.d = np.asarray(scaled.get("d", 1.0) if d is None else d, dtype=float)

        def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
            return None, self.k * ops.difference(q_hat, qd) + self.d * (dqd - v_hat) + ops.gravity(q_hat)

    monkeypatch.setitem(sc.CONTROLLERS._items, "scaled_pd_test", ScaledPD)
    robot = sc.load_robot("ur5")
    built = Scenario.from_dict({"robot": {"name": "ur5"}, "controller": {"name": "scaled_pd_test"}}).build()
    reference = sc.ComputedTorque(robot, 1e-4)  # declares {"kp": "kp", "kd": "kd"}: the same design
    assert np.array_equal(built.controller.k, reference.kp) and np.array_equal(built.controller.d, reference.kd)
    assert np.array_equal(ScaledPD(robot, 1e-4).k, built.controller.k)
    assert ScaledPD(robot, 1e-4, k=3.0).d.tolist() == 1.0  # one given: no scaled defaults
    given = Scenario.from_dict(
        {"robot": {"name": "ur5"}, "controller": {"name": "scaled_pd_test", "params": {"k": 7.0}}}
    ).build()
    assert given.controller.k.tolist() == 7.0 and given.controller.d.tolist() == 1.0
    assert scaled_defaults(sc.load_robot("catalyst5"), ScaledPD) == {}  # the paper's tables stand
    with pytest.raises(TypeError, match="scaled_defaults must map"):
        scaled_defaults(robot, type("Bad", (), {"scaled_defaults": {"k": "nonsense"}}))


def test_the_catalyst_keeps_the_papers_tables():
    robot = sc.load_robot("catalyst5")
    st = sc.SuperTwisting(robot, 1e-4)
    assert st.a.tolist() == [40.0] * 5 and st.b.tolist() == [150.0] * 5
    assert default_parameters(robot, "levant") == {}


# ----------------------------------------------------------------------------- scenario files
def test_nested_typos_list_the_keys_of_their_own_table():
    with pytest.raises(sc.errors.ScenarioError) as exc:
        Scenario.from_dict({"plant": {"mass_factor": 1.0}})
    assert "allowed keys in plant: actuator, disturbance, flexibility, friction, mass_factors" in str(exc.value)
    with pytest.raises(sc.errors.ScenarioError) as exc:
        Scenario.from_dict({"plant": {"payload": {"mass_kg": 1.0}}})
    assert "allowed keys in plant.payload: masses_kg, times_s" in str(exc.value)


def _cli(*args, cwd, env=None):
    return subprocess.run(
        [sys.executable, "-m", "sensorless_ctrl.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg", **(env or {})},
        timeout=600,
    )


PLUGIN = """
import sensorless_ctrl as sc

@sc.CONTROLLERS.register("user_pd")
class UserPD(sc.Controller):
    def __init__(self, robot, dt_s, kp=400.0, kd=40.0):
        super().__init__(robot, dt_s)
        self.kp, self.kd = kp, kd

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        a = ddqd + self.kd * (dqd - v_hat) + self.kp * ops.difference(q_hat, qd)
        return None, ops.rnea(q_hat, v_hat, a)
"""


def _project(folder, urdf=True):
    """A user's folder: a plugin file, a URDF beside it and a scenario naming both by relative paths."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "laws").mkdir(exist_ok=True)
    (folder / "laws" / "user_pd.py").write_text(PLUGIN)
    robot = "arm.urdf"
    (folder / robot).write_text((DATA / "arm3_revolute.urdf").read_text())
    (folder / "s.toml").write_text(
        textwrap.dedent(f"""\
            name = "user"
            plugins = ["laws/user_pd.py"]
            duration_s = 0.6
            engine = "compiled"
            [plant.payload]
            times_s = [0.0, 0.3]
            masses_kg = [0.0, 0.5]
            [robot]
            name = "{robot}"
            [observer]
            name = "levant"
            [controller]
            name = "user_pd"
            [metrics]
            t_settle_s = 0.1
            """)
    )
    return folder / "s.toml"


def _main(capsys, *args):
    """The command line in this process (for commands that register no plugin law here): (code, stdout, stderr)."""
    from sensorless_ctrl.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_a_scenario_names_its_plugin_and_urdf_relative_to_itself_and_its_result_finds_the_robot(tmp_path, capsys):
    scenario = _project(tmp_path / "project")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = _cli("run", scenario, "--out", "run-out", cwd=elsewhere)
    assert out.returncode == 0, out.stderr
    metrics = json.loads((elsewhere / "run-out" / "metrics.json").read_text())
    assert metrics["scenario"]["robot"]["name"] == str(tmp_path / "project" / "arm.urdf")  # stored resolved
    assert metrics["scenario"]["plugins"] == [str(tmp_path / "project" / "laws" / "user_pd.py")]
    assert metrics["metrics"]["tool_rms_after_mm"] is not None
    # the result finds its robot later, from yet another folder
    code, _, err = _main(capsys, "animate", elsewhere / "run-out" / "result.npz", "--out", tmp_path / "a.gif",
                         "--max-frames", "5")  # fmt: skip
    assert code == 0, err
    # once the robot has moved, the message says how to give it
    (tmp_path / "project" / "arm.urdf").rename(tmp_path / "project" / "moved.urdf")
    code, _, err = _main(capsys, "animate", elsewhere / "run-out" / "result.npz", "--out", tmp_path / "b.gif")
    assert code != 0 and "--robot" in err and "URDF" in err


def test_plugin_on_the_command_line_list_export_and_errors(tmp_path, capsys, monkeypatch):
    scenario = _project(tmp_path / "p")
    plugin = tmp_path / "p" / "laws" / "user_pd.py"
    listed = _cli("list", "--plugin", plugin, cwd=tmp_path)
    assert listed.returncode == 0 and "user_pd(kp=400.0, kd=40.0)" in listed.stdout
    exported = _cli(
        "export", "--scenario", scenario, "--what", "controllers", "--format", "casadi", "--out", "e", cwd=tmp_path
    )
    assert exported.returncode == 0, exported.stderr
    assert (tmp_path / "e" / "user_pd_step.casadi").is_file() and (tmp_path / "e" / "levant_step.casadi").is_file()
    # the failures register nothing: they run in this process
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.py").write_text("import sensorless_ctrl\nraise RuntimeError('broken on purpose')\n")
    code, _, err = _main(capsys, "list", "--plugin", "bad.py")
    assert code == 2 and "bad.py" in err and "broken on purpose" in err
    code, _, err = _main(capsys, "run", scenario, "--out", "x", "--plugin", "no_such_module_here")
    assert code == 2 and "no_such_module_here" in err and not (tmp_path / "x").exists()
    toml = scenario.read_text().replace("laws/user_pd.py", "laws/absent.py")
    (tmp_path / "p" / "t.toml").write_text(toml)
    code, _, err = _main(capsys, "run", tmp_path / "p" / "t.toml", "--out", "y")
    assert code == 2 and "absent.py" in err and "plugins" in err


def test_a_plugin_scenario_sweeps_on_two_workers(tmp_path):
    scenario = _project(tmp_path / "p")
    out = _cli(
        "sweep", scenario, "--vary", "plant.payload.masses_kg.2=0:1", "--n", "4", "--workers", "2",
        "--out", "sw", cwd=tmp_path / "p",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = list(csv.DictReader((tmp_path / "p" / "sw" / "runs.csv").open()))
    assert len(rows) == 4 and all(r["error"] == "" for r in rows)
    assert {"iae_j1", "peak_after_j3", "tool_rms_after_mm", "convergence_time_s_j2"} <= set(rows[0])
    assert len({r["plant.payload.masses_kg.2"] for r in rows}) == 4
    summary = json.loads((tmp_path / "p" / "sw" / "summary.json").read_text())
    entry = next(iter(summary["scenarios"].values()))
    assert {"rms_after", "tool_peak_after_mm", "tv_tau"} <= set(entry["metrics"])
    iae = np.array([[float(r[f"iae_j{j}"]) for j in (1, 2, 3)] for r in rows])
    assert np.allclose(entry["metrics"]["iae"]["mean"], iae.mean(axis=0), rtol=1e-8)


def test_an_installed_package_registers_laws_through_its_entry_point(tmp_path):
    site = tmp_path / "site"
    (site / "user_laws_pkg").mkdir(parents=True)
    (site / "user_laws_pkg" / "__init__.py").write_text(PLUGIN.replace("user_pd", "entry_pd"))
    dist = site / "user_laws_pkg-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-laws-pkg\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[sensorless_ctrl.plugins]\nlaws = user_laws_pkg\n")
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    listed = _cli("list", cwd=tmp_path, env=env)
    assert listed.returncode == 0 and "entry_pd(kp=400.0, kd=40.0)" in listed.stdout


def test_sweep_figure_labels_are_whole():
    from sensorless_ctrl.sweep import _label

    name = "gentle-circle-super_twisting-levant"
    assert _label(name).replace("\n", "") == name and max(map(len, _label(name).split("\n"))) <= 16


def test_plugins_are_imported_once(tmp_path):
    from sensorless_ctrl.plugins import load_plugin, loaded_plugins

    (tmp_path / "once.py").write_text(PLUGIN.replace("user_pd", "once_pd"))
    key = load_plugin(str(tmp_path / "once.py"))
    assert load_plugin("once.py", tmp_path) == key and loaded_plugins().count(key) == 1
    assert "once_pd" in sc.CONTROLLERS


def test_scenario_file_loads_with_relative_urdf(tmp_path):
    scenario = load_scenario(_project(tmp_path / "q"))
    assert scenario.spec.robot.name == str(tmp_path / "q" / "arm.urdf")


def test_an_arm_without_a_default_path_keeps_the_fixed_defaults_and_is_told_once():
    robot = sc.load_robot("asr_twodof")  # its tool moves on a sphere: no plane path (check says so)
    with pytest.warns(UserWarning, match="default path cannot be built"):
        first = sc.SuperTwisting(robot, 1e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = sc.SuperTwisting(robot, 1e-4)  # the failure is remembered: no second search, no warning
    assert first.a.tolist() == again.a.tolist() == [40.0, 40.0]


@pytest.mark.parametrize("code", [0, 3, "'done'"])
def test_a_plugin_that_ends_the_program_at_import_is_an_error_naming_it(tmp_path, capsys, monkeypatch, code):
    """sys.exit(0) in a plugin made the command exit 0 having done nothing; sys.exit(3), exit 3 with no word."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quits.py").write_text(f"import sys\nsys.exit({code})\n")
    got, _, err = _main(capsys, "list", "--plugin", "quits.py")
    assert got == 2 and "quits.py" in err and "sys.exit" in err and "must not end the program" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_a_folder_given_as_a_plugin_is_named_a_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "laws").mkdir()
    for given in ("laws", "laws/", str(tmp_path / "laws")):
        got, _, err = _main(capsys, "list", "--plugin", given)
        assert got == 2 and "is a folder" in err and "does not exist" not in err, given


def test_a_laws_module_constant_is_part_of_its_compiled_signature(tmp_path):
    """A plugin law reading a module-level constant: editing the constant must not reuse the old library."""
    import importlib.util

    from sensorless_ctrl.engine.library import law_signature
    from sensorless_ctrl.robot import load_robot

    source = """
import numpy as np
import sensorless_ctrl as sc

GAIN = {gain}
OFFSETS = np.array([0.0, {gain}])

def shaped(x):
    return GAIN * x

class ConstantLaw(sc.Controller):
    scaled_defaults = {{}}

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        return state, shaped(qd - q_hat) + 0.0 * OFFSETS.sum()
"""
    signatures = []
    path = tmp_path / "user_law.py"
    for gain in (1.0, 2.0, 1.0):  # the user edits the file between two runs, then edits it back
        path.write_text(source.format(gain=gain))
        spec = importlib.util.spec_from_file_location("user_law", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        signatures.append(law_signature(module.ConstantLaw(load_robot("catalyst5"), 1e-4))["code"])
    assert signatures[0] != signatures[1]  # the constant changed: another library
    assert signatures[0] == signatures[2]  # the same code and constants: the same library
