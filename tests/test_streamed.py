"""Metrics accumulated inside the compiled rollout equal compute_metrics on the recorded histories."""

import numpy as np
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.engine.compiled import (
    CompiledRun,
    simulate_compiled_batch,
    streamed_metrics_batch,
    streamed_runs_batch,
)
from sensorless_ctrl.errors import SimulationDivergedError
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.plant import DisturbanceTerm, Step
from sensorless_ctrl.run import Run, plan_run
from sensorless_ctrl.symbolic.export import c_compiler

from .conftest import DATA

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")


def _runs(robot, n=3):
    ref = sc.make_reference(robot, "circle", 0.8)
    out = []
    for i in range(n):
        plant = sc.Plant.from_nominal(
            robot,
            1.0 + 0.03 * i,
            payload=sc.PayloadProfile((0.0, 0.3), (0.0, 0.5)),
            position_noise=sc.MeasurementNoise("uniform", 1e-4),
        )
        q0 = robot.integrate(ref.sample(np.zeros(1)).q[0], np.full(robot.nv, 0.02 * (i + 1)))
        obs, ctl = sc.LevantDifferentiator(robot, 1e-4), sc.SuperTwisting(robot, 1e-4)
        out.append(CompiledRun(plant, obs, ctl, ref, 0.8 - 0.15 * i, q0, np.zeros(robot.nv), seed=i))
    return out


def _close(reference, streamed, rel=1e-12, floor=0.0):
    """Every metric within ``rel`` of the Python one (or ``floor`` absolute, for values of round-off size)."""
    want, got = reference.to_dict(), streamed.to_dict()
    assert want.keys() == got.keys()
    for key, value in want.items():
        a = np.atleast_1d(np.array(value, dtype=float))
        b = np.atleast_1d(np.array(got[key], dtype=float))
        assert np.array_equal(np.isnan(a), np.isnan(b)), key
        ok = np.isnan(a) | (np.abs(a - b) <= np.maximum(rel * np.abs(a), floor))
        assert ok.all(), (key, a, b)


@pytest.mark.parametrize("name", ["catalyst5", "continuous"])
def test_streamed_metrics_are_compute_metrics_single_and_batched(name):
    robot = sc.load_robot(DATA / "arm3_continuous.urdf" if name == "continuous" else name)
    runs = _runs(robot)
    scoring = [(5e-3, 0.3), (2e-3, 0.2), (5e-3, 10.0)]  # the last window is clipped to the run's end
    for lanes in (1, 4) if name == "catalyst5" else (4,):  # single and batched; a batch on the other arm
        results = simulate_compiled_batch(runs, lanes=lanes)
        streamed = streamed_metrics_batch(runs, scoring, lanes=lanes)
        for result, m, (band, settle) in zip(results, streamed, scoring):
            want = compute_metrics(result, band, settle, robot=robot, warn=False)
            # q ⊖ q̂ of a continuous joint comes from two formulas (Pinocchio's difference, the symbolic
            # one on (cos, sin)); its RMS, 3e-5 rad, then agrees to 1e-13 rad (measured), not 1e-12 of it.
            _close(want, m, floor=1e-12 if name == "continuous" else 0.0)
    # the joint metrics of a vector-space arm are sums in numpy's own order: the same bits
    if name == "catalyst5":
        assert np.array_equal(streamed[0].iae, compute_metrics(results[0], 5e-3, 0.3).iae)


def test_a_divergence_is_found_in_the_rollout_with_its_time():
    robot = sc.load_robot("catalyst5")
    runs = _runs(robot, 2)
    histories = simulate_compiled_batch(runs, velocity_bound=0.05, lanes=4)
    streamed = streamed_metrics_batch(runs, [(5e-3, 0.3)] * 2, velocity_bound=0.05, lanes=4)
    for h, s in zip(histories, streamed):
        assert isinstance(h, SimulationDivergedError) and isinstance(s, SimulationDivergedError)
        assert s.time_s == h.time_s and "exceeds the bound 0.05 rad/s" in str(s)


def test_the_studys_streamed_records_are_the_records_of_the_histories():
    """The study's runner accumulates its records in the rollout: they equal those _record makes from histories."""
    from sensorless_ctrl.study.paper import DO, STA
    from sensorless_ctrl.study.runner import _record, _scenario_of, case, run_cases

    cases = [
        case("t", "circle", STA, {"duration_s": 3.6, "seed": 4}),
        case("t", "circle", STA, {"duration_s": 3.2, "seed": 5, "plant.noise.amplitude": 3e-5}),
        case("t", "rose", DO, {"duration_s": 3.4, "seed": 6}),
    ]
    streamed = {r["key"]: r for r in run_cases(cases)}
    for c in cases:
        scenario = _scenario_of(c)
        built = scenario.build()
        (result,) = simulate_compiled_batch([scenario.compiled_run(built)], h_s=scenario.spec.h_s, lanes=1)
        want = _record(c, result, None, 0.0)
        got = dict(streamed[c["key"]])
        got["wall_s"] = 0.0
        assert got == want


class _Chirp(DisturbanceTerm):
    """A term of one's own that computes its torque itself: the rollout reads τd from its grid."""

    def __init__(self):
        object.__setattr__(self, "joints", (1, 3))
        object.__setattr__(self, "amplitude_nm", 0.3)

    def shape(self, t_s):
        return np.sin(40.0 * t_s * t_s)

    def evaluate(self, t_s, nv):
        return np.outer(self.shape(np.asarray(t_s, dtype=float)), self.amplitudes(nv)) * 1.0


class _Triangular(sc.MeasurementNoise):
    """A noise of one's own: its samples come from Python, and the rollout is fed whole-run arrays."""

    def sample(self, rng, shape):
        return self.amplitude * (rng.random(shape) - rng.random(shape))


def _rich_runs(robot, disturbance, noise, velocity_noise, n=3):
    """Runs with everything the rollout makes in C: noise, a velocity sensor, payload switches, τd."""
    ref = sc.make_reference(robot, "circle", 0.8)
    out = []
    for i in range(n):
        plant = sc.Plant.from_nominal(
            robot,
            1.0 + 0.05 * i,
            payload=sc.PayloadProfile((0.0, 0.2 + 0.01 * i, 0.45), (0.1, 0.6, 0.0)),
            disturbance=disturbance,
            position_noise=noise,
            velocity_noise=velocity_noise,
        )
        obs, ctl = sc.VelocitySensor(robot, 1e-4), sc.DisturbanceObserverCTC(robot, 1e-4)
        out.append(CompiledRun(plant, obs, ctl, ref, 0.8 - 0.1 * i, seed=10 + i))
    return out


TERMS = sc.Disturbance(
    (sc.Sinusoid(joints=(1, 2), amplitude_nm=0.4, frequency_hz=7.0), Step(joints=(4,), amplitude_nm=0.2, start_s=0.3))
)


@pytest.mark.parametrize(
    ("what", "disturbance", "noise"),
    [
        ("terms", TERMS, sc.MeasurementNoise("uniform", 1e-4)),
        ("grid", sc.Disturbance((_Chirp(),)), sc.MeasurementNoise("gaussian", 3e-5, 1e-5)),
        ("python noise", TERMS, _Triangular("uniform", 1e-4)),
    ],
)
def test_inputs_made_in_the_rollout_are_the_whole_run_arrays(what, disturbance, noise, monkeypatch):
    """Streamed with its inputs made in C (whole-run reference rows, then blocks of 700 samples), a
    run's metrics are those of its histories, whose inputs are prepare_run's arrays: the same bits."""
    from sensorless_ctrl.engine import feed
    from sensorless_ctrl.engine.compiled import _engine_for

    robot = sc.load_robot("catalyst5")
    runs = _rich_runs(robot, disturbance, noise, sc.MeasurementNoise("gaussian", 1e-3))
    engine = _engine_for(runs, 1e-4, 1, 4)
    assert engine.rollout.streams and engine.rollout.gaussian  # numpy's npyrandom is linked in
    r = runs[0]
    plan = plan_run(Run(r.plant, r.observer, r.controller, r.reference, 0.8))
    assert feed.supported(runs[0].plant, plan, True) == (what != "python noise")
    scoring = [(5e-3, 0.3)] * len(runs)
    histories = simulate_compiled_batch(runs, lanes=4)
    want = [compute_metrics(r, 5e-3, 0.3, robot=robot, warn=False).to_dict() for r in histories]
    whole = streamed_metrics_batch(runs, scoring, lanes=4)
    monkeypatch.setattr(feed, "WHOLE_SAMPLES", 1000)  # longer runs are fed a block at a time
    blocks = streamed_metrics_batch(runs, scoring, lanes=4, chunk=700)
    for w, a, b in zip(want, whole, blocks):
        _close(sc.Metrics(**w), a)
        assert a.to_dict() == b.to_dict()


@pytest.mark.parametrize("python_noise", [False, True], ids=["inputs in C", "whole-run arrays"])
def test_decimated_histories_of_a_streamed_run_are_the_histories_rows(python_noise):
    """history_every = N keeps the outputs of samples 0, N, 2N, …: the rows that decimated(N) keeps."""
    robot = sc.load_robot("catalyst5")
    noise = _Triangular("uniform", 1e-4) if python_noise else sc.MeasurementNoise("uniform", 1e-4)
    runs = _rich_runs(robot, TERMS, noise, sc.MeasurementNoise("gaussian", 1e-3), n=2)
    histories = simulate_compiled_batch(runs, lanes=2)
    streamed = streamed_runs_batch(runs, [(5e-3, 0.3)] * 2, lanes=2, chunk=333, history_every=40)
    for result, run in zip(histories, streamed):
        want = result.decimated(40)
        got = run.history
        assert len(got["t_s"]) == len(want.t_s) == -(-len(result.t_s) // 40)
        for name in ("t_s", "q", "v", "tau", "y", "q_hat", "v_hat"):
            assert np.array_equal(got[name], getattr(want, name)), name
        assert np.array_equal(got["e"], want.e)
    with pytest.raises(sc.InvalidParameterError, match="history_every"):
        streamed_runs_batch(runs, [(5e-3, 0.3)] * 2, history_every=-1)


def test_inputs_made_in_the_rollout_with_several_plant_steps_a_sample(monkeypatch):
    """Ts = 4 h: the payload switches inside a sample and τd is read on each step's half-step rows."""
    from sensorless_ctrl.engine import feed

    robot = sc.load_robot("catalyst5")
    ref = sc.make_reference(robot, "circle", 0.6)
    runs = []
    for i in range(2):
        plant = sc.Plant.from_nominal(
            robot,
            payload=sc.PayloadProfile((0.0, 0.20005 + 1e-4 * i), (0.0, 0.7)),  # mid-sample switches
            disturbance=TERMS,
            position_noise=sc.MeasurementNoise("uniform", 1e-4),
        )
        obs, ctl = sc.LevantDifferentiator(robot, 4e-4), sc.SuperTwisting(robot, 4e-4)
        runs.append(CompiledRun(plant, obs, ctl, ref, 0.6 - 0.1 * i, seed=3 + i))
    histories = simulate_compiled_batch(runs, lanes=2)
    want = [compute_metrics(r, 5e-3, 0.2, robot=robot, warn=False) for r in histories]
    whole = streamed_metrics_batch(runs, [(5e-3, 0.2)] * 2, lanes=2)
    monkeypatch.setattr(feed, "WHOLE_SAMPLES", 100)
    blocks = streamed_metrics_batch(runs, [(5e-3, 0.2)] * 2, lanes=2, chunk=77)
    for w, a, b in zip(want, whole, blocks):
        _close(w, a)
        assert a.to_dict() == b.to_dict()
