"""The compiled engine against the Python engine, and its cache."""

import shutil

import numpy as np
import pytest

from sensorless_ctrl.controllers import DisturbanceObserverCTC
from sensorless_ctrl.engine import simulate_compiled
from sensorless_ctrl.engine.compiled import get_engine
from sensorless_ctrl.errors import ScenarioError
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.simulate import simulate
from sensorless_ctrl.symbolic import c_compiler

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")


def both(scenario, **kw):
    b = scenario.build()
    d = scenario.data
    args = (b.plant, b.observer, b.controller, b.reference, d["duration_s"])
    opts = {"h_s": d["h_s"], "Ts_s": d["Ts_s"], "q0": b.q0, "seed": d["seed"], **kw}
    return simulate(*args, **opts), simulate_compiled(*args, **opts, chunk=700)


def paper(name, **overrides):
    return load_scenario(PAPER_SCENARIO_DIR / name).with_overrides({"duration_s": 1.0, **overrides})


def test_do_ctc_agrees_to_1e_8():
    py, comp = both(paper("gentle_circle_do_ctc.toml"))
    assert np.abs(py.q - comp.q).max() < 1e-8
    assert np.abs(py.tau - comp.tau).max() < 1e-6
    np.testing.assert_allclose(comp.controller_state, py.controller_state, atol=1e-8)
    np.testing.assert_array_equal(comp.payload_kg, py.payload_kg)
    np.testing.assert_allclose(comp.tau_d, py.tau_d)
    assert comp.meta["engine"] == "compiled" and py.meta["engine"] == "python"


def test_super_twisting_with_true_state_agrees_to_1e_8():
    py, comp = both(paper("gentle_rose_super_twisting.toml", **{"observer.name": "true_state"}))
    assert np.abs(py.q - comp.q).max() < 1e-8


def test_sensorless_loop_agrees_until_its_own_sensitivity_takes_over():
    """STA + differentiator under noise is sensitive to its initial state at the 1e-15 level.

    The Python engine against itself started 1e-15 rad away drifts as far as the compiled engine
    does from it; before that drift builds up (the first 20 ms) the engines agree to 1e-8.
    """
    scen = paper("gentle_circle_super_twisting.toml")
    py, comp = both(scen)
    b = scen.build()
    d = scen.data
    nudged = simulate(b.plant, b.observer, b.controller, b.reference, d["duration_s"], q0=b.q0 + 1e-15, seed=d["seed"])
    early = py.t_s <= 0.02
    assert np.abs(py.q[early] - comp.q[early]).max() < 1e-8
    self_drift = np.abs(py.q - nudged.q).max()
    engine_drift = np.abs(py.q - comp.q).max()
    assert self_drift > 1e-6  # the loop itself amplifies a 1e-15 perturbation
    assert engine_drift < 10 * self_drift
    # The statistics agree: IAE to a few per cent.
    iae_py = np.trapezoid(np.abs(py.e), py.t_s, axis=0)
    iae_c = np.trapezoid(np.abs(comp.e), comp.t_s, axis=0)
    np.testing.assert_allclose(iae_c, iae_py, rtol=0.05)


def test_ts_multiple_of_h_and_payload_switch_mid_sample():
    scen = paper("gentle_circle_do_ctc.toml", **{"Ts_s": 2e-4, "plant.payload.times_s": [0.0, 0.30015, 0.6]})
    py, comp = both(scen)
    assert np.abs(py.q - comp.q).max() < 1e-8


def test_saturation_and_friction_in_compiled_engine():
    scen = paper(
        "gentle_circle_do_ctc.toml",
        **{
            "plant.saturate": True,
            "plant.friction.enabled": True,
            "plant.friction.viscous": [0.05, 0.05, 0.05, 0.05, 0.0],
            "plant.friction.coulomb_nm": [0.02, 0.02, 0.02, 0.02, 0.0],
            "plant.friction.smoothing_rad_s": 0.05,
        },
    )
    py, comp = both(scen)
    assert np.abs(py.q - comp.q).max() < 1e-8
    assert np.abs(py.tau).max() <= 60.0 + 1e-9


def test_cache_reuses_the_library():
    b = paper("gentle_rose_do_ctc.toml").build()
    first = get_engine(b.plant, b.observer, b.controller, 1e-4, 1)
    again = get_engine(b.plant, b.observer, b.controller, 1e-4, 1)
    assert again.compile_s == 0.0
    assert again.library == first.library
    # The plant's masses are an input: a perturbed plant uses the same library, a new gain does not.
    heavier = get_engine(b.plant.__class__(b.robot.perturbed(1.1)), b.observer, b.controller, 1e-4, 1)
    assert heavier.library == first.library and heavier.compile_s == 0.0
    other = get_engine(b.plant, b.observer, DisturbanceObserverCTC(b.robot, 1e-4, kp=50.0), 1e-4, 1)
    assert other.library != first.library


def test_one_library_serves_every_mass_perturbation():
    """Two plants with different link masses: one compile, and each run matches the Python engine."""
    base = paper("gentle_circle_do_ctc.toml", duration_s=0.3)
    for factors in ([1.0] * 5, [1.2, 0.8, 1.1, 0.9, 1.3]):
        py, comp = both(base.with_overrides({"plant.mass_factors": factors}))
        assert np.abs(py.q - comp.q).max() < 1e-9
    assert comp.meta["compile_s"] == 0.0


def test_every_built_in_part_runs_compiled_and_unknown_engines_are_refused():
    for observer in ("high_gain", "dirty_derivative", "levant_arbitrary"):
        res = paper("gentle_circle_super_twisting.toml", **{"engine": "compiled", "observer.name": observer}).run()
        assert res.meta["engine"] == "compiled"
    res = paper("gentle_circle_super_twisting.toml", **{"engine": "compiled", "controller.name": "smc"}).run()
    assert res.meta["engine"] == "compiled"
    with pytest.raises(ScenarioError, match="engine"):
        paper("gentle_circle_super_twisting.toml", engine="gpu")


def test_scenario_engine_key_runs_compiled():
    res = paper("gentle_circle_do_ctc.toml", engine="compiled", duration_s=0.1).run()
    assert res.meta["engine"] == "compiled"


def other_robot(robot, engine, controller="super_twisting", observer="levant", **reference):
    raw = {
        "duration_s": 1.0,
        "robot": {"name": robot},
        "engine": engine,
        "plant": {
            "mass_factors": 1.05,
            "payload": {"times_s": [0.0, 0.3], "masses_kg": [0.0, 0.5]},
            "noise": {"amplitude": 1e-4},
            "velocity_sensor": {"amplitude": 1e-3},
        },
        "reference": {"path": "circle", **reference},
        "observer": {"name": observer},
        "controller": {"name": controller},
    }
    from sensorless_ctrl.scenario import Scenario

    return Scenario.from_dict(raw).run()


@pytest.mark.parametrize("engine", ["python", "compiled"])
@pytest.mark.parametrize("robot", ["ur5", "panda", "continuous"])
def test_other_robots_on_both_engines(robot, engine):
    from .conftest import DATA

    extra = {}
    if robot == "continuous":
        robot = str(DATA / "arm3_continuous.urdf")
        extra = {"center": [0.0, 0.0, 0.45], "radius": 0.35, "posture": [0.0, 0.6, -1.2]}
    res = other_robot(robot, engine, **extra)
    assert res.meta["engine"] == engine
    assert abs(res.e[-1]).max() < 0.01  # the sensorless controller removes the 0.1 rad offset on any arm
    do = other_robot(robot, engine, "do_ctc", "velocity_sensor", **extra)
    assert abs(do.e[-1]).max() < 0.1


def test_generated_parts_compute_what_casadi_computes(tmp_path):
    """A sample function of several generated parts (more instructions than CHUNK) against CasADi's
    own evaluation of it, lane by lane, over 50 steps of its own recursion."""
    import casadi as ca

    from sensorless_ctrl.engine.compiled import _BatchedRollout
    from sensorless_ctrl.native.batched_c import CHUNK, compile_flags, generate
    from sensorless_ctrl.symbolic.export import compile_c

    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    z = x
    for k in range(200):  # a chain of sines, products and divisions: a few thousand instructions
        z = ca.vertcat(
            ca.sin(z[1]) * 0.9 + u[0] * 1e-3, z[2] / (1.5 + ca.cos(z[0])), ca.tanh(z[0] - z[2]) + u[1] * (k % 3)
        )
    fn = ca.Function("f", [x, u], [0.5 * z + 0.5 * x, ca.vertcat(ca.sumsqr(z), ca.fmax(z[0], z[1]))])
    assert fn.n_instructions() > 2 * CHUNK
    source = generate(fn, 4)
    assert source.count("__attribute__((noinline)) void part") == -(-(fn.n_instructions()) // CHUNK)
    (tmp_path / "f.c").write_text(source)
    rollout = _BatchedRollout(compile_c(tmp_path / "f.c", tmp_path / "libf.so", optimize=compile_flags()))
    rng = np.random.default_rng(2)
    x0, U = rng.uniform(-1, 1, (3, 4)), rng.uniform(-1, 1, (50, 2, 4))
    x_end, Y = rollout(x0, U)
    for lane in range(4):
        state = ca.DM(x0[:, lane])
        for k in range(50):
            state, y = fn(state, ca.DM(U[k, :, lane]))
            np.testing.assert_allclose(Y[k, :, lane], np.asarray(y).ravel(), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(x_end[:, lane], np.asarray(state).ravel(), rtol=1e-13, atol=1e-14)


def _compile_in_child(cache, start, queue):
    import os

    os.environ["SENSORLESS_CTRL_CACHE"] = cache
    import sensorless_ctrl as sc
    from sensorless_ctrl.engine.compiled import get_engine

    from .conftest import DATA

    robot = sc.load_robot(DATA / "arm3_revolute.urdf")
    start.wait()
    engine = get_engine(sc.Plant.from_nominal(robot), sc.TrueState(robot, 1e-4), sc.PDGravity(robot, 1e-4), 1e-4, 1)
    queue.put((engine.compile_s, str(engine.library)))


def test_processes_that_want_one_library_at_once_compile_it_once(tmp_path):
    """Two processes ask a cold cache for the same library together: one compiles, the other loads."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    start, queue = ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_compile_in_child, args=(str(tmp_path), start, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    start.set()
    got = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=30)
    assert sorted(s > 0 for s, _ in got) == [False, True], got  # one compile, one load
    assert got[0][1] == got[1][1]
    assert len(list((tmp_path / "engines").glob("*/librollout.so"))) == 1


def test_a_new_law_on_a_compiled_plant_compiles_only_its_own_part(tmp_path, monkeypatch, arm_revolute):
    """The plant's part is compiled once and linked into every law's library; the linked library
    computes what the single function of both parts, compiled as one unit, computes: bit for bit."""
    import sensorless_ctrl as sc
    from sensorless_ctrl.engine.compiled import (
        CompiledRun,
        _BatchedRollout,
        _initial_states,
        build_sample_function,
        sample_inputs,
    )
    from sensorless_ctrl.native.batched_c import compile_flags, generate
    from sensorless_ctrl.references.joint import SinusoidalJointReference
    from sensorless_ctrl.simulate import prepare_run
    from sensorless_ctrl.symbolic.export import compile_c

    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path))
    robot = arm_revolute
    plant = sc.Plant(robot.perturbed(1.2), position_noise=sc.MeasurementNoise("uniform", 1e-4))
    first = get_engine(plant, sc.TrueState(robot, 1e-4), sc.PDGravity(robot, 1e-4), 1e-4, 1, 2)
    plants = [p for p in (tmp_path / "engines").glob("plant-*") if p.is_dir()]
    (plant_folder,) = plants
    objects = sorted(plant_folder.glob("*.o"))
    assert objects and first.compile_s > 0
    stamps = [o.stat().st_mtime_ns for o in objects]
    observer, controller = sc.LevantDifferentiator(robot, 1e-4), sc.SuperTwisting(robot, 1e-4)
    second = get_engine(plant, observer, controller, 1e-4, 1, 2)
    assert second.library != first.library
    assert [o.stat().st_mtime_ns for o in sorted(plant_folder.glob("*.o"))] == stamps  # not compiled again
    assert [p for p in (tmp_path / "engines").glob("plant-*") if p.is_dir()] == plants
    assert not list(second.library.parent.glob("plant*.c"))  # the law's folder holds its own sources only

    fn, layout = build_sample_function(plant, observer, controller, 1e-4, 1)
    assert layout == second.layout
    (tmp_path / "one.c").write_text(generate(fn, 2))
    whole = _BatchedRollout(compile_c(tmp_path / "one.c", tmp_path / "libone.so", optimize=compile_flags(2)))
    theta0 = robot.to_coordinates(robot.q_rest)
    reference = SinusoidalJointReference(robot, theta0, 0.2, 3.0)
    runs = [CompiledRun(plant, observer, controller, reference, 0.05, seed=s) for s in (1, 2)]
    preps = [prepare_run(r) for r in runs]
    x0 = _initial_states(second, runs, preps)
    U = np.stack([sample_inputs(p, plant) for p in preps], axis=2)
    x_split, y_split = second.rollout(x0, U)
    x_one, y_one = whole(x0, U)
    assert np.array_equal(x_split, x_one) and np.array_equal(y_split, y_one)
    assert np.abs(y_one[:, layout["y.tau"][0], :]).max() > 0


@pytest.mark.skipif(not (shutil.which("gcc") and shutil.which("clang")), reason="compares the builds of GCC and Clang")
def test_the_engine_prefers_clang_keys_its_library_by_the_compiler_and_gcc_gives_the_same_bits(tmp_path, monkeypatch):
    """Clang is preferred for speed (docs/scaling.md); the numbers must not depend on which compiler built them."""
    from sensorless_ctrl.native.batched_c import engine_compiler
    from sensorless_ctrl.native.plant_part import build_signature

    scenario = paper("gentle_circle_super_twisting.toml", duration_s=0.05)
    monkeypatch.delenv("CC", raising=False)
    assert engine_compiler() == shutil.which("clang")
    runs = {}
    for cc in ("clang", "gcc"):
        monkeypatch.setenv("CC", cc)
        monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path / cc))
        assert engine_compiler() == shutil.which(cc)
        b = scenario.build()
        d = scenario.data
        runs[cc] = simulate_compiled(
            b.plant, b.observer, b.controller, b.reference, d["duration_s"], h_s=d["h_s"], Ts_s=d["Ts_s"], q0=b.q0
        )
        runs[cc + "-key"] = build_signature(1)["compiler"]
    assert "clang" in runs["clang-key"] and "gcc" in runs["gcc-key"]  # another compiler, another library
    for name in ("q", "v", "tau", "q_hat", "v_hat"):
        assert np.array_equal(getattr(runs["clang"], name), getattr(runs["gcc"], name)), name
