"""One law, two backends: every observer and controller, a user's included, evaluated and traced from one source.

The references are independent of the code under test: the compiled sample is checked against the
Python engine's step fed the very same state, the traced functions against the numeric update on
random inputs, and sensorlessness by handing the loop a garbage true velocity.
"""

import importlib.util
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.backend import unflatten_state
from sensorless_ctrl.engine.compiled import build_sample_function, sample_inputs
from sensorless_ctrl.errors import NotCompilableError
from sensorless_ctrl.references.joint import SinusoidalJointReference
from sensorless_ctrl.run import Run
from sensorless_ctrl.simulate import prepare_run, sample_function
from sensorless_ctrl.symbolic import c_compiler, export_law, trace

from .conftest import DATA

H = 1e-4
EXAMPLE = Path(__file__).parents[1] / "examples" / "custom_controller.py"


def _example_module():
    spec = importlib.util.spec_from_file_location("custom_controller_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


IntegralSlidingPD = _example_module().IntegralSlidingPD

OBSERVER_CASES = {
    "levant": lambda r, h: sc.LevantDifferentiator(r, h),
    "levant (explicit)": lambda r, h: sc.LevantDifferentiator(r, h, scheme="explicit"),
    "levant_arbitrary": lambda r, h: sc.ArbitraryOrderDifferentiator(r, h, order=2, L=20.0),
    "finite_difference": lambda r, h: sc.FiniteDifference(r, h),
    "dirty_derivative": lambda r, h: sc.DirtyDerivative(r, h),
    "high_gain": lambda r, h: sc.HighGainObserver(r, h),
    "velocity_sensor": lambda r, h: sc.VelocitySensor(r, h),
    "true_state": lambda r, h: sc.TrueState(r, h),
    "filtering_levant": lambda r, h: sc.FilteringDifferentiator(r, h),
    "filtering_levant (explicit, n=2)": lambda r, h: sc.FilteringDifferentiator(r, h, order=2, scheme="explicit"),
    "filtering_levant (n=2, nf=2)": lambda r, h: sc.FilteringDifferentiator(r, h, order=2, filter_order=2),
    "ore": lambda r, h: sc.OptimalRobustExactDifferentiator(r, h),
    "ore (raw)": lambda r, h: sc.OptimalRobustExactDifferentiator(r, h, output_filter=False),
    "discrete_homogeneous": lambda r, h: sc.DiscreteHomogeneousDifferentiator(r, h, filter_order=1),
    "discrete_homogeneous (n=2)": lambda r, h: sc.DiscreteHomogeneousDifferentiator(r, h, order=2),
}
CONTROLLER_CASES = {
    "super_twisting": lambda r, h: sc.SuperTwisting(r, h, saturate=True),
    "do_ctc": lambda r, h: sc.DisturbanceObserverCTC(r, h),
    "computed_torque": lambda r, h: sc.ComputedTorque(r, h),
    "pd_gravity": lambda r, h: sc.PDGravity(r, h),
    "smc": lambda r, h: sc.SlidingModeBoundaryLayer(r, h),
    "user: IntegralSlidingPD": lambda r, h: IntegralSlidingPD(r, h),
    "slotine_li": lambda r, h: sc.SlotineLi(r, h, saturate=True),
    "operational_space": lambda r, h: sc.OperationalSpace(r, h),
    "task_super_twisting": lambda r, h: sc.TaskSpaceSuperTwisting(r, h),
}
#: The task-space and passivity laws are paired with one observer (every observer is paired with the others).
NEWER = ("slotine_li", "operational_space", "task_super_twisting")


def _builtin(registry):
    """The package's own laws (a plugin a test imported registers in the same registry)."""
    return {n for n in registry.names() if registry.get(n).__module__.startswith("sensorless_ctrl.")}


def test_every_registered_law_is_covered():
    observers = {k.split(" ")[0] for k in OBSERVER_CASES}
    controllers = set(CONTROLLER_CASES)
    assert _builtin(sc.OBSERVERS) <= observers
    assert _builtin(sc.CONTROLLERS) <= controllers


def robots():
    return {"catalyst5": sc.load_robot("catalyst5"), "continuous": sc.load_robot(DATA / "arm3_continuous.urdf")}


ROBOTS = robots()


def loop_parts(robot, observer_name, controller_name, m=1, duration_s=0.004):
    """A demanding plant (mass errors, payload switch mid-sample, quantized noise, friction, saturation)."""
    light = (0.0,)  # no friction on the last (lightest) joint: a stiff term there would need a smaller step
    plant = sc.Plant.from_nominal(
        robot,
        1.07,
        payload=sc.PayloadProfile((0.0, 0.00115), (0.0, 0.8)),
        disturbance=sc.Disturbance((sc.Sinusoid(joints=(1, 2), amplitude_nm=0.4, frequency_hz=30.0),)),
        friction=sc.Friction((0.05,) * (robot.nv - 1) + light, (0.02,) * (robot.nv - 1) + light, 0.05),
        saturate=True,
        position_noise=sc.MeasurementNoise("uniform", 1e-4, 1e-5),
        velocity_noise=sc.MeasurementNoise("gaussian", 1e-3),
    )
    Ts = m * H
    observer = OBSERVER_CASES[observer_name](robot, Ts)
    controller = CONTROLLER_CASES[controller_name](robot, Ts)
    theta0 = robot.to_coordinates(robot.q_rest)
    reference = SinusoidalJointReference(robot, theta0, 0.2, 7.0)
    q0 = robot.from_coordinates(theta0 + 0.05)
    prep = prepare_run(Run(plant, observer, controller, reference, duration_s, q0, None, 3, H, Ts))
    return plant, observer, controller, prep


def pack(layout, kind, **parts):
    """A state or an output vector from its named parts, each where the layout puts it (all of it covered)."""
    out = np.full(layout[kind][1], np.nan)
    for name, value in parts.items():
        a, b = layout[f"{kind}.{name}"]
        out[a:b] = value
    assert not np.isnan(out).any(), f"the layout has more parts of {kind} than {sorted(parts)}"
    return out


def flat(state):
    """A state's vectors one after the other (written here, independently of the package's flatten_state)."""
    if state is None:
        return np.zeros(0)
    if isinstance(state, tuple):
        return np.concatenate([flat(s) for s in state]) if state else np.zeros(0)
    return np.atleast_1d(np.asarray(state, dtype=float))


PAIRS = [(o, c, "catalyst5") for o in OBSERVER_CASES for c in CONTROLLER_CASES if c not in NEWER]
PAIRS += [("levant", c, "catalyst5") for c in NEWER]
PAIRS += [(o, "super_twisting", "continuous") for o in OBSERVER_CASES]
PAIRS += [("levant", c, "continuous") for c in CONTROLLER_CASES if c != "super_twisting"]


@pytest.mark.parametrize(("observer_name", "controller_name", "robot_name"), PAIRS)
def test_compiled_sample_takes_the_python_step(observer_name, controller_name, robot_name):
    """Fed the Python engine's own state at each sample, the compiled sample function takes the same step."""
    robot = ROBOTS[robot_name]
    m = 2 if observer_name == "levant" else 1
    plant, observer, controller, prep = loop_parts(robot, observer_name, controller_name, m=m)
    sample = sample_function(plant, observer, controller, prep, H)
    fn, layout = build_sample_function(plant, observer, controller, H, prep.m)
    U = sample_inputs(prep, plant)
    nq, nv = robot.nq, robot.nv
    a, b = layout["x.observer"]
    n_o, n_c = b - a, layout["x.controller"][1] - layout["x.controller"][0]
    # The plant's link inertias, written here from Pinocchio's own parameters.
    pi = np.concatenate([plant.robot.model.inertias[j].toDynamicParameters() for j in range(1, robot.nv + 1)])
    q, v, ostate, cstate = prep.q0, prep.v0, None, None
    worst = 0.0
    for k in range(prep.K):
        x = pack(layout, "x", q=q, v=v, observer=flat(ostate) if k else np.zeros(n_o),
                 controller=flat(cstate) if k else np.zeros(n_c), plant_inertias=pi)  # fmt: skip
        x_next, out = (np.array(z).ravel() for z in fn(x, U[k]))
        q1, v1, ostate, cstate, tau, y, qh, vh, c_before = sample(k, q, v, ostate, cstate)
        expected_x = pack(layout, "x", q=q1, v=v1, observer=flat(ostate), controller=flat(cstate), plant_inertias=pi)
        # what the rollout's metrics read: qd ⊖ q, q ⊖ q̂ and the tool at q and qd (Pinocchio's own)
        qd_k = prep.ref.q[k]
        p, pd = (_tool(robot, x) for x in (q, qd_k))
        e, e_hat_q = pin.difference(robot.model, q, qd_k), pin.difference(robot.model, qh, q)
        expected_out = pack(layout, "y", q=q, v=v, tau=tau, y=y, q_hat=qh, v_hat=vh, c=c_before, e=e,
                            e_hat_q=e_hat_q, p=p, pd=pd)  # fmt: skip
        scale = np.maximum(1.0, np.abs(expected_x))
        worst = max(worst, (np.abs(x_next - expected_x) / scale).max())
        np.testing.assert_allclose(out, expected_out, rtol=1e-9, atol=1e-9)
        q, v = q1, v1
    assert worst < 1e-9, worst
    assert nq + nv + n_o + n_c + pi.size == fn.size1_in(0)


def _tool(robot, q):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.tool_frame_id].translation.copy()


def random_configuration(robot, rng):
    return robot.from_coordinates(rng.uniform(-1.0, 1.0, robot.nv))


def close(a, b, tol=1e-12):
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    assert a.shape == b.shape
    assert np.all(np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))), np.abs(a - b).max()


@pytest.mark.parametrize("robot_name", list(ROBOTS))
@pytest.mark.parametrize("name", list(OBSERVER_CASES))
def test_traced_observer_matches_the_numeric_update(name, robot_name):
    robot = ROBOTS[robot_name]
    observer = OBSERVER_CASES[name](robot, H)
    law = trace(observer)
    rng = np.random.default_rng(7)
    ops = observer.ops
    for _ in range(100):
        y, q = random_configuration(robot, rng), random_configuration(robot, rng)
        yv, v = rng.normal(0, 1, robot.nv), rng.normal(0, 1, robot.nv)
        meas = observer.measurement(y, yv, q, v)
        given = {"y": y, "y_v": yv, "q": q, "v": v}
        s0, qh0, vh0 = observer.start(ops, meas)
        got = law.start.call({n: given[n] for n in law.start.name_in()})
        close(got["state"], flat(s0))
        close(got["q_hat"], qh0)
        close(got["v_hat"], vh0)
        # A random state of the right structure (configurations where the state holds one).
        state_flat = rng.normal(0, 1, law.n_state)
        state = unflatten_state(state_flat, law.state_structure)
        if isinstance(state, tuple):  # every configuration-sized part is a configuration
            state = tuple(random_configuration(robot, rng) if np.size(x) == robot.nq else x for x in state)
        elif state is not None and np.size(state) == robot.nq:
            state = random_configuration(robot, rng)
        s1, qh1, vh1 = observer.update(ops, state, meas)
        got = law.step.call({**{n: given[n] for n in law.start.name_in()}, "state": flat(state)})
        close(got["state_next"], flat(s1))
        close(got["q_hat"], qh1)
        close(got["v_hat"], vh1)


@pytest.mark.parametrize("robot_name", list(ROBOTS))
@pytest.mark.parametrize("name", list(CONTROLLER_CASES))
def test_traced_controller_matches_the_numeric_update(name, robot_name):
    robot = ROBOTS[robot_name]
    controller = CONTROLLER_CASES[name](robot, H)
    law = trace(controller)
    rng = np.random.default_rng(8)
    ops = controller.ops
    for _ in range(100):
        qh, qd = random_configuration(robot, rng), random_configuration(robot, rng)
        vh, dqd, ddqd = rng.normal(0, 1, (3, robot.nv))
        t = rng.uniform(0, 10)
        s0 = controller.initial_state(ops, qh, vh)
        close(law.start(qh, vh), flat(s0))
        state = rng.normal(0, 1, law.n_state) if law.n_state else None
        s1, tau = controller.update(ops, state, t, qh, vh, qd, dqd, ddqd)
        got = law.step(flat(state), t, qh, vh, qd, dqd, ddqd)
        tol = 1e-12
        if isinstance(controller, sc.TaskSpaceController):
            # A task law solves with Λ⁻¹ = J M⁻¹ Jᵀ, which a random posture can make ill-conditioned:
            # numpy's LAPACK and CasADi's symbolic solve then differ by round-off times its condition.
            J = ops.frame_jacobian(qh)[:3]
            tol *= max(1.0, np.linalg.cond(J @ np.linalg.solve(ops.mass(qh), J.T)))
        close(got[0], flat(s1), tol)
        close(got[1], tau, tol)


def test_sensorless_loop_ignores_the_true_velocity(catalyst):
    """The Levant/super-twisting loop's torque is unchanged when the true velocity it is handed is garbage."""
    plant, observer, controller, prep = loop_parts(catalyst, "levant", "super_twisting", duration_s=0.01)
    sample = sample_function(plant, observer, controller, prep, H)
    rng = np.random.default_rng(0)
    q, v, ostate, cstate = prep.q0, prep.v0, None, None
    for k in range(prep.K):
        garbage = rng.normal(0, 1e3, catalyst.nv)
        honest = sample(k, q, v, ostate, cstate)
        lied = sample(k, q, garbage, ostate, cstate)
        np.testing.assert_array_equal(lied[4], honest[4])  # tau
        np.testing.assert_array_equal(lied[6], honest[6])  # q_hat
        np.testing.assert_array_equal(lied[7], honest[7])  # v_hat
        assert np.abs(lied[1] - honest[1]).max() > 1.0  # the plant itself did move differently
        q, v, ostate, cstate = honest[:4]
    # In the compiled sample the torque does not even depend on the true velocity, symbolically.
    fn, layout = build_sample_function(plant, observer, controller, H, prep.m)
    x, u = ca.SX.sym("x", fn.size1_in(0)), ca.SX.sym("u", fn.size1_in(1))
    _, out = fn(x, u)
    tau = out[layout["y.tau"][0] : layout["y.tau"][1]]
    v_sym = x[layout["x.v"][0] : layout["x.v"][1]]
    q_sym = x[layout["x.q"][0] : layout["x.q"][1]]
    assert not ca.depends_on(tau, v_sym)
    assert ca.depends_on(tau, q_sym)  # through the position measurement
    # The oracle, by contrast, does read it.
    plant, oracle, controller, prep = loop_parts(catalyst, "true_state", "super_twisting")
    fn, layout = build_sample_function(plant, oracle, controller, H, prep.m)
    x, u = ca.SX.sym("x", fn.size1_in(0)), ca.SX.sym("u", fn.size1_in(1))
    _, out = fn(x, u)
    assert ca.depends_on(out[layout["y.tau"][0] : layout["y.tau"][1]], x[layout["x.v"][0] : layout["x.v"][1]])


class RawNumpyPD(sc.Controller):
    """A law that ignores ``ops`` and calls numpy and Pinocchio directly."""

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        a = ddqd + 100.0 * np.subtract(qd, q_hat) + 20.0 * np.subtract(dqd, v_hat)
        return None, pin.rnea(self.model.model, self.model.model.createData(), q_hat, v_hat, a)


def test_raw_numpy_law_runs_on_python_and_says_why_it_cannot_compile(catalyst):
    plant = sc.Plant.from_nominal(catalyst)
    obs, ctl = sc.LevantDifferentiator(catalyst, H), RawNumpyPD(catalyst, H)
    ref = SinusoidalJointReference(catalyst, catalyst.q_rest, 0.1, 2.0)
    py = sc.simulate(plant, obs, ctl, ref, 0.05)
    with pytest.raises(NotCompilableError, match=r"RawNumpyPD\.update does not run on CasADi symbols"):
        sc.run_on_engine("compiled", plant, obs, ctl, ref, 0.05)
    with pytest.raises(NotCompilableError, match="RawNumpyPD"):
        trace(ctl)
    with pytest.warns(sc.EngineFallbackWarning, match="ran on the Python engine: RawNumpyPD cannot be compiled"):
        auto = sc.run_on_engine("auto", plant, obs, ctl, ref, 0.05)
    assert auto.meta["engine"] == "python" and "RawNumpyPD" in auto.meta["engine_note"]
    np.testing.assert_array_equal(auto.q, py.q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compiled = sc.run_on_engine("auto", plant, obs, sc.PDGravity(catalyst, H), ref, 0.05)
    assert compiled.meta["engine"] == "compiled" and "engine_note" not in compiled.meta


def test_an_edited_law_is_compiled_again(catalyst, tmp_path, monkeypatch):
    """The engine cache is keyed by a law's code and parameters, not by its (empty) registered name."""
    from sensorless_ctrl.engine.compiled import law_signature

    class A(sc.Controller):
        def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
            return None, 10.0 * ops.difference(q_hat, qd)

    class B(sc.Controller):
        def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
            return None, 20.0 * ops.difference(q_hat, qd)

    assert law_signature(A(catalyst, H)) != law_signature(B(catalyst, H))
    assert law_signature(sc.SuperTwisting(catalyst, H, a=1.0)) != law_signature(sc.SuperTwisting(catalyst, H, a=2.0))
    assert law_signature(sc.SuperTwisting(catalyst, H)) == law_signature(sc.SuperTwisting(catalyst, H))


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_user_law_exports_to_casadi_and_c(catalyst, tmp_path):
    ctl = IntegralSlidingPD(catalyst, H)
    exported = export_law(ctl, tmp_path)
    assert [e.name for e in exported] == ["IntegralSlidingPD_start", "IntegralSlidingPD_step"]
    step_file = ca.Function.load(str(exported[1].casadi_file))
    step_c = ca.external("IntegralSlidingPD_step", str(exported[1].library))
    rng = np.random.default_rng(3)
    for _ in range(100):
        w, qh, vh, qd, dqd, ddqd = rng.normal(0, 1, (6, 5))
        state, tau = ctl.update(ctl.ops, w, 0.0, qh, vh, qd, dqd, ddqd)
        for fn in (step_file, step_c):
            got = fn(w, 0.0, qh, vh, qd, dqd, ddqd)
            close(got[0], state)
            close(got[1], tau)


def test_observer_reads_must_be_declared_properly(catalyst):
    class Bad(sc.Observer):
        reads = frozenset({"position", "accelerometer"})

        def start(self, ops, meas):
            return None, meas.position, ops.zeros(self.n)

        def update(self, ops, state, meas):
            return None, meas.position, ops.zeros(self.n)

    with pytest.raises(sc.InvalidParameterError, match="accelerometer"):
        Bad(catalyst, H)

    class Cheat(sc.Observer):
        """Declares only the position, then reads the true velocity."""

        def start(self, ops, meas):
            return None, meas.position, meas.true_v

        def update(self, ops, state, meas):
            return None, meas.position, meas.true_v

    plant = sc.Plant.from_nominal(catalyst)
    ref = SinusoidalJointReference(catalyst, catalyst.q_rest, 0.1, 2.0)
    with pytest.raises(sc.UndeclaredReadError, match="does not declare 'truth'"):
        sc.simulate(plant, Cheat(catalyst, H), sc.PDGravity(catalyst, H), ref, 0.01)
    with pytest.raises(sc.UndeclaredReadError, match="does not declare 'truth'"):
        trace(Cheat(catalyst, H))


def test_quantization_rounds_halves_up_on_both_backends(catalyst):
    """Ties go up (⌊x / step + ½⌋ step) on numpy and on CasADi alike; the old engines disagreed there."""
    from sensorless_ctrl.symbolic.backend import CasadiBackend

    plant = sc.Plant(catalyst, position_noise=sc.MeasurementNoise("uniform", 0.0, 0.25))
    q = np.array([0.125, -0.125, 0.375, 0.3, -0.6])  # the first three are exact ties
    expected = np.floor(q / 0.25 + 0.5) * 0.25
    assert expected[:3].tolist() == [0.25, 0.0, 0.5]
    y_np, _ = plant.measure(sc.NumpyBackend(catalyst, payload=True), q, np.zeros(5), np.zeros(5), None)
    ops = CasadiBackend(catalyst, payload=True)
    qs = ca.SX.sym("q", 5)
    y_sym, _ = plant.measure(ops, qs, ca.SX.zeros(5), ca.SX.zeros(5), None)
    y_ca = np.array(ca.Function("y", [qs], [y_sym])(q)).ravel()
    np.testing.assert_array_equal(y_np, expected)
    np.testing.assert_array_equal(y_ca, expected)
