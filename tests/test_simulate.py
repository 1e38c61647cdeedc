"""The plant and the sampled-data loop."""

import numpy as np
import pinocchio as pin
import pytest

from sensorless_ctrl.controllers import ComputedTorque, PDGravity
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import InvalidParameterError, SimulationDivergedError
from sensorless_ctrl.observers import FiniteDifference, TrueState
from sensorless_ctrl.plant import (
    Disturbance,
    Friction,
    MeasurementNoise,
    PayloadProfile,
    Plant,
    Pulse,
    Sinusoid,
    Step,
    paper_disturbance,
)
from sensorless_ctrl.references.joint import FunctionReference, SinusoidalJointReference
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.simulate import SimulationResult, simulate


class ZeroTorque(Controller):
    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        return None, ops.zeros(self.n)


class Unstable(Controller):
    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        return None, 1e3 * v_hat + 10.0


def constant_reference(robot, q):
    theta = robot.to_coordinates(q)
    n = robot.nv
    return FunctionReference(
        robot, lambda t: np.tile(theta, (t.size, 1)), lambda t: np.zeros((t.size, n)), lambda t: np.zeros((t.size, n))
    )


def test_rk4_conserves_energy_without_gravity(catalyst):
    free = catalyst.copy()
    free.model.gravity = pin.Motion.Zero()
    plant = Plant(free)
    q0 = free.q_rest.copy()
    v0 = np.array([0.8, -0.5, 0.6, 1.0, 2.0])
    res = simulate(
        plant, TrueState(free, 1e-4), ZeroTorque(free, 1e-4), constant_reference(free, q0), 2.0, q0=q0, v0=v0
    )
    model, data = free.model, free.model.createData()

    def energy(q, v):
        return pin.computeKineticEnergy(model, data, q, v)

    # Pinocchio's kinetic energy against ½ vᵀ M v from the mass matrix (CRBA fills its upper triangle).
    for q, v in zip(res.q[::5000], res.v[::5000]):
        upper = pin.crba(model, data, q)
        mass = np.triu(upper) + np.triu(upper, 1).T
        assert energy(q, v) == pytest.approx(0.5 * v @ mass @ v, rel=1e-12)
    e0 = energy(res.q[0], res.v[0])
    drift = max(abs(energy(q, v) - e0) for q, v in zip(res.q[::100], res.v[::100])) / e0
    assert drift < 1e-9
    assert np.abs(res.q[-1] - res.q[0]).max() > 0.5  # it did move


def test_computed_torque_stays_on_reference(catalyst):
    # The only error left is the zero-order hold's (the ideal torque drifts during each 0.1 ms hold);
    # it scales like h |dτ/dt| / Kp, so a stiffer loop and a gentle reference keep it under 1e-6 rad.
    ref = SinusoidalJointReference(catalyst, catalyst.q_rest, 0.1, [1.0, 0.8, 1.2, 0.9, 1.5])
    plant = Plant(catalyst)
    res = simulate(plant, TrueState(catalyst, 1e-4), ComputedTorque(catalyst, 1e-4, 900.0, 60.0), ref, 2.0)
    assert np.abs(res.e).max() < 1e-6


def test_computed_torque_error_follows_closed_form(catalyst):
    kp, kd = 100.0, 20.0  # critically damped: e(t) = e0 (1 + w t) exp(-w t), w = 10
    ref = SinusoidalJointReference(catalyst, catalyst.q_rest, 0.2, 1.0)
    e0 = 0.05
    q0 = ref.sample(np.zeros(1)).q[0] - e0
    res = simulate(
        Plant(catalyst),
        TrueState(catalyst, 1e-4),
        ComputedTorque(catalyst, 1e-4, kp, kd),
        ref,
        2.0,
        q0=q0,
        v0=ref.sample(np.zeros(1)).v[0],
    )
    w = np.sqrt(kp)
    expected = e0 * (1 + w * res.t_s) * np.exp(-w * res.t_s)
    assert np.abs(res.e - expected[:, None]).max() < 0.01 * e0


def test_divergence_raises_with_time_and_partial_result(catalyst):
    plant = Plant(catalyst)
    with pytest.raises(SimulationDivergedError, match="diverged at t = ") as info:
        simulate(
            plant,
            TrueState(catalyst, 1e-4),
            Unstable(catalyst, 1e-4),
            constant_reference(catalyst, catalyst.q_rest),
            5.0,
        )
    err = info.value
    assert 0 < err.time_s < 5.0
    assert isinstance(err.result, SimulationResult)
    assert err.result.t_s[-1] <= err.time_s
    assert np.all(np.isfinite(err.result.q))


def test_ts_must_be_a_multiple_of_h(catalyst):
    with pytest.raises(InvalidParameterError, match="whole multiple"):
        simulate(
            Plant(catalyst),
            TrueState(catalyst, 1.5e-4),
            ZeroTorque(catalyst, 1.5e-4),
            constant_reference(catalyst, catalyst.q_rest),
            0.1,
            h_s=1e-4,
        )


def test_payload_profile_and_validation():
    prof = PayloadProfile.paper()
    np.testing.assert_allclose(prof.mass_at([0.0, 1.99, 2.0, 5.0, 6.0, 9.0]), [0, 0, 1, 1, 0.5, 0.5])
    with pytest.raises(InvalidParameterError, match="payload.masses_kg"):
        PayloadProfile((0.0, 1.0), (0.0, -1.0))
    with pytest.raises(InvalidParameterError, match="strictly increasing"):
        PayloadProfile((0.0, 2.0, 1.0), (0.0, 1.0, 0.0))


def test_payload_switch_in_simulation(catalyst):
    prof = PayloadProfile((0.0, 0.05, 0.1), (0.0, 1.0, 0.0))
    res = simulate(
        Plant(catalyst, payload=prof),
        TrueState(catalyst, 1e-4),
        PDGravity(catalyst, 1e-4),
        constant_reference(catalyst, catalyst.q_rest),
        0.15,
    )
    np.testing.assert_allclose(res.payload_kg, prof.mass_at(res.t_s))


def test_disturbance_terms_and_bound():
    d = Disturbance((Sinusoid((1, 2), (1.0, 2.0), 1.0), Pulse((2,), 0.5, 0.2, 0.1), Step((3,), -0.3, 0.5)))
    t = np.array([0.0, 0.25, 0.35, 0.6])
    tau = d.evaluate(t, 3)
    np.testing.assert_allclose(tau[:, 0], np.sin(2 * np.pi * t))
    np.testing.assert_allclose(tau[:, 1], 2 * np.sin(2 * np.pi * t) + [0, 0.5, 0, 0])
    np.testing.assert_allclose(tau[:, 2], [0, 0, 0, -0.3])
    np.testing.assert_allclose(d.bound(3), [1.0, 2.5, 0.3])
    assert np.all(np.abs(paper_disturbance().evaluate(np.linspace(0, 10, 5001), 5)) <= paper_disturbance().bound(5))
    with pytest.raises(InvalidParameterError, match="joint numbers from 1 to 3"):
        Disturbance((Step((4,), 1.0),)).bound(3)


def test_disturbance_enters_the_dynamics(catalyst):
    # A constant disturbance equal to gravity holds the arm still with zero torque.
    g = pin.computeGeneralizedGravity(catalyst.model, catalyst.model.createData(), catalyst.q_rest)
    d = Disturbance(tuple(Step((j + 1,), -g[j], 0.0) for j in range(5)))
    res = simulate(
        Plant(catalyst, disturbance=d),
        TrueState(catalyst, 1e-4),
        ZeroTorque(catalyst, 1e-4),
        constant_reference(catalyst, catalyst.q_rest),
        0.5,
    )
    assert np.abs(res.q[-1] - res.q[0]).max() < 1e-9
    np.testing.assert_allclose(res.tau_d[0], -g)


def test_friction_dissipates(catalyst):
    free = catalyst.copy()
    free.model.gravity = pin.Motion.Zero()
    # No friction on the 6 g wrist roll, whose tiny inertia would make the smoothed Coulomb term stiff.
    plant = Plant(
        free, friction=Friction(viscous=(0.05,) * 4 + (0.0,), coulomb_nm=(0.01,) * 4 + (0.0,), smoothing_rad_s=0.01)
    )
    res = simulate(
        plant,
        TrueState(free, 1e-4),
        ZeroTorque(free, 1e-4),
        constant_reference(free, free.q_rest),
        0.5,
        v0=np.array([1.0, 1.0, 1.0, 1.0, 0.0]),
    )
    data = free.model.createData()
    ek = [pin.computeKineticEnergy(free.model, data, q, v) for q, v in zip(res.q[::500], res.v[::500])]
    assert np.all(np.diff(ek) < 0)


def test_saturation_clips_torque(catalyst):
    plant = Plant(catalyst, saturate=True)
    res = simulate(
        plant,
        TrueState(catalyst, 1e-4),
        ComputedTorque(catalyst, 1e-4, 1e4, 200.0),
        constant_reference(catalyst, catalyst.q_rest + 0.5),
        0.05,
        q0=catalyst.q_rest,
    )
    assert np.all(np.abs(res.tau) <= catalyst.effort_limit + 1e-12)
    assert np.any(np.isclose(np.abs(res.tau), catalyst.effort_limit))


def test_noise_is_seeded_and_bounded(catalyst):
    noise = MeasurementNoise("uniform", 1e-3, quantization=0.0)
    plant = Plant(catalyst, position_noise=noise)
    args = (
        plant,
        FiniteDifference(catalyst, 1e-3),
        ZeroTorque(catalyst, 1e-3),
        constant_reference(catalyst, catalyst.q_rest),
        0.05,
    )
    a = simulate(*args, Ts_s=1e-3, seed=3)
    b = simulate(*args, Ts_s=1e-3, seed=3)
    c = simulate(*args, Ts_s=1e-3, seed=4)
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    assert np.abs(a.y - a.q).max() <= 1e-3
    quant = Plant(catalyst, position_noise=MeasurementNoise("gaussian", 0.0, quantization=1e-3))
    r = simulate(quant, *args[1:], Ts_s=1e-3)
    np.testing.assert_allclose(r.y / 1e-3, np.round(r.y / 1e-3), atol=1e-9)


def test_save_and_load_roundtrip(catalyst, tmp_path):
    res = simulate(
        Plant(catalyst),
        TrueState(catalyst, 1e-4),
        PDGravity(catalyst, 1e-4),
        constant_reference(catalyst, catalyst.q_rest),
        0.01,
    )
    path = res.save(tmp_path / "r.npz")
    back = SimulationResult.load(path)
    np.testing.assert_array_equal(back.q, res.q)
    assert back.meta["controller"]["name"] == "pd_gravity"


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_other_arms_simulate(name):
    robot = load_robot(name)
    ref = SinusoidalJointReference(robot, robot.to_coordinates(robot.q_rest), 0.1, 1.0)
    res = simulate(
        Plant(robot.perturbed(1.05), payload=PayloadProfile.constant(0.5)),
        TrueState(robot, 1e-4),
        ComputedTorque(robot, 1e-4),
        ref,
        0.3,
    )
    assert res.q.shape == (3001, robot.nq)
    assert np.abs(res.e).max() < 0.05


def test_continuous_joints_match_revolute(arm_continuous, arm_revolute):
    """The same arm with a continuous waist (nq != nv) moves exactly as with a revolute one."""
    theta0 = np.array([3.0, 0.3, -0.5])  # near +pi: the continuous waist will cross the wrap
    v0 = np.array([2.0, 0.0, 0.0])
    out = []
    for robot in (arm_continuous, arm_revolute):
        res = simulate(
            Plant(robot),
            TrueState(robot, 1e-4),
            ZeroTorque(robot, 1e-4),
            constant_reference(robot, robot.from_coordinates(theta0)),
            0.5,
            q0=robot.from_coordinates(theta0),
            v0=v0,
        )
        out.append(res)
    cont, rev = out
    np.testing.assert_allclose(cont.v, rev.v, atol=1e-9)
    wrapped = np.angle(np.exp(1j * rev.q[:, 0]))
    np.testing.assert_allclose(np.arctan2(cont.q[:, 1], cont.q[:, 0]), wrapped, atol=1e-9)
    assert rev.q[-1, 0] > np.pi  # it did cross the wrap


def test_a_result_computes_its_metrics_plots_itself_and_writes_csv(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from sensorless_ctrl.metrics import compute_metrics
    from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

    scenario = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml")
    result = scenario.with_overrides({"duration_s": 0.2, "engine": "python"}).run()
    assert result.metrics(5e-3, 0.1).to_dict() == compute_metrics(result, 5e-3, 0.1).to_dict()  # nan as None
    for kind in result.PLOTS:
        fig = result.plot(kind)
        assert fig.axes and all(ax.has_data() for ax in fig.axes if ax.get_visible())
    with pytest.raises(InvalidParameterError, match="kind"):
        result.plot("nosuch")
    path = result.save_csv(tmp_path / "r.csv")
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    header = path.read_text().splitlines()[0].split(",")
    np.testing.assert_allclose(table[:, header.index("t")], result.t_s, rtol=1e-8)
    np.testing.assert_allclose(table[:, header.index("q3")], result.q[:, 2], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(table[:, header.index("tau_d2")], result.tau_d[:, 1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(table[:, -1], result.payload_kg, rtol=1e-8)


def test_a_reference_plots_itself():
    import matplotlib

    matplotlib.use("Agg")
    from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

    reference = (
        load_scenario(PAPER_SCENARIO_DIR / "gentle_rose_do_ctc.toml")
        .with_overrides({"duration_s": 1.0})
        .build()
        .reference
    )
    fig = reference.plot()
    assert len(fig.axes) == reference.robot.nv
    line = fig.axes[1].lines[0]  # θd of joint 2, against the reference's own samples
    t, y = line.get_data()
    np.testing.assert_allclose(y, reference.coordinates(np.asarray(t))[0][:, 1], atol=1e-12)
    assert reference.plot(kind="tool").axes
    with pytest.raises(InvalidParameterError, match="kind"):
        reference.plot(kind="nosuch")


def test_run_info_is_immutable_typed_and_survives_a_file(tmp_path):
    from sensorless_ctrl.runinfo import RunInfo
    from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
    from sensorless_ctrl.simulate import SimulationResult

    scenario = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml")
    result = scenario.with_overrides({"duration_s": 0.05, "engine": "python"}).run()
    meta = result.meta
    assert isinstance(meta, RunInfo)
    assert meta.engine == meta["engine"] == "python" and meta.robot == "catalyst5"
    assert meta.joint_names == tuple(result.joint_names) and meta.seed == scenario.data["seed"]
    with pytest.raises(TypeError):
        meta["label"] = "x"  # type: ignore[index]
    with pytest.raises(TypeError):
        meta["controller"]["name"] = "x"  # nested tables are frozen too
    with pytest.raises(AttributeError):
        meta.label = "x"  # type: ignore[misc]
    labelled = result.with_meta(label="mine")
    assert labelled.meta.label == "mine" and result.meta.label == "" and "label" not in result.meta
    assert labelled.q is result.q  # arrays shared, not copied
    back = SimulationResult.load(labelled.save(tmp_path / "r.npz"))
    assert back.meta == labelled.meta and back.meta.to_dict() == labelled.meta.to_dict()
    assert (
        result.decimated(10).meta.decimated_every == 10 and result.decimated(10).decimated(2).meta.decimated_every == 20
    )
