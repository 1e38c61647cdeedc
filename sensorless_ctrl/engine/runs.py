"""Runs on the compiled engine: one (:func:`run_compiled`), or several sharing a library, B at a time.

The time-varying inputs are those of :func:`sensorless_ctrl.run.prepare_run`, the same arrays
as the Python engine's (:func:`sample_inputs` lays them out for the library); a run's numbers do
not depend on the batch it is computed in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.engine.library import LANES, get_engine, library_key, preferred_lanes
from sensorless_ctrl.engine.rollout import CompiledEngine
from sensorless_ctrl.errors import (
    InvalidParameterError,
    SimulationDivergedError,
)
from sensorless_ctrl.native.plant_part import (
    u_layout,
)
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.result import SimulationResult
from sensorless_ctrl.run import PreparedRun, Run, RunPlan, prepare_run
from sensorless_ctrl.simulate import Recording
from sensorless_ctrl.symbolic.dynamics import model_inertias

__all__ = [
    "CompiledRun",
    "engine_for",
    "initial_states",
    "run_compiled",
    "sample_inputs",
    "simulate_compiled",
    "simulate_compiled_batch",
    "timed_runs",
]


def sample_inputs(prep: PreparedRun, plant: Plant, rows: int | None = None) -> np.ndarray:
    """The sample function's input u for every sample, one row each (see :func:`build_sample_function`).

    Rows past the run's K + 1 samples (``rows`` pads a shorter run of a batch to the longest)
    repeat the last one, with ``first`` = 0; they are never recorded.
    """
    n_samples = prep.K + 1
    m, nv = prep.m, plant.robot.nv
    rows = n_samples if rows is None else rows
    noise_v = prep.noise_v if prep.noise_v is not None else np.zeros((n_samples, nv))
    pay = prep.payload_per_step(plant.payload.masses_kg[0]).reshape(-1, m)
    idx = 2 * m * np.arange(n_samples)[:, None] + np.arange(2 * m + 1)[None, :]
    td = prep.tau_d_half[np.minimum(idx, len(prep.tau_d_half) - 1)].reshape(n_samples, -1)
    first = np.zeros((n_samples, 1))
    first[0] = 1.0
    parts = {"first": first, "t": prep.t[:, None], "noise_q": prep.noise_q, "noise_v": noise_v, "qd": prep.ref.q,
             "dqd": prep.ref.v, "ddqd": prep.ref.a, "payload": pay[:n_samples], "tau_d": td}  # fmt: skip
    layout = u_layout(plant.robot.nq, nv, m)  # the sample function's own order of its inputs
    U = np.empty((rows, max(b for _, b in layout.values())))
    for name, part in parts.items():
        a, b = layout[f"u.{name}"]
        U[:n_samples, a:b] = part
    U[n_samples:] = U[n_samples - 1]
    U[n_samples:, layout["u.first"][0]] = 0.0
    return U


#: One run of a batch: a :class:`~sensorless_ctrl.run.Run` (the name kept for older code).
CompiledRun = Run


def timed_runs(runs: Sequence[Run], h_s: float | None, Ts_s: float | None) -> tuple[list[Run], float]:
    """The runs with the batch's step and sample time (given, or the runs' own, which must agree), and the step.

    Raises:
        InvalidParameterError: Left to the runs, their steps or sample times differ.
    """
    runs = [
        r
        if (h_s is None or r.h_s == h_s) and (Ts_s is None or r.Ts_s == Ts_s)
        else dataclasses.replace(r, h_s=r.h_s if h_s is None else h_s, Ts_s=r.Ts_s if Ts_s is None else Ts_s)
        for r in runs
    ]
    timings = {(r.h_s, r.Ts_s) for r in runs}
    if len(timings) > 1:
        raise InvalidParameterError("runs", sorted(timings, key=str), "one step h_s and sample time Ts_s for a batch")
    return runs, runs[0].h_s


def simulate_compiled(
    plant: Plant,
    observer: Observer,
    controller: Controller,
    reference: JointReference,
    duration_s: float,
    *,
    h_s: float = 1e-4,
    Ts_s: float | None = None,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    seed: int = 0,
    velocity_bound: float = 1e3,
    progress: Callable[[float], None] | None = None,
    chunk: int = 10_000,
) -> SimulationResult:
    """The same run as :func:`sensorless_ctrl.simulate.simulate`, by the compiled engine.

    Arguments are those of :func:`~sensorless_ctrl.simulate.simulate`, plus ``chunk``, the
    number of samples per call of the compiled rollout (between calls: the divergence check and
    the progress report). The result's ``meta["compile_s"]`` says how long the compilation took.
    """
    run = Run(plant, observer, controller, reference, duration_s, q0, v0, seed, h_s, Ts_s)
    return run_compiled(run, velocity_bound=velocity_bound, progress=progress, chunk=chunk)


def run_compiled(
    run: Run,
    *,
    velocity_bound: float = 1e3,
    progress: Callable[[float], None] | None = None,
    chunk: int = 10_000,
) -> SimulationResult:
    """The compiled engine: :func:`simulate_compiled` of a :class:`~sensorless_ctrl.run.Run`."""
    (out,) = simulate_compiled_batch([run], velocity_bound=velocity_bound, progress=progress, chunk=chunk, lanes=1)
    if isinstance(out, SimulationDivergedError):
        raise out
    return out


def simulate_compiled_batch(
    runs: Sequence[Run],
    *,
    h_s: float | None = None,
    Ts_s: float | None = None,
    velocity_bound: float = 1e3,
    progress: Callable[[float], None] | None = None,
    chunk: int = 10_000,
    lanes: int | None = None,
) -> list[SimulationResult | SimulationDivergedError]:
    """Several runs that share one compiled library, advanced ``lanes`` at a time (SIMD across runs).

    The runs may differ in all that is an input of the library (reference, duration, initial
    state, seed, disturbance, payload, the plant's link masses) but not in the laws, their
    gains, the steps or the plant's kinematics. Each run's numbers are those it has alone: a lane
    computes exactly what a single run computes.

    Args:
        runs: The runs.
        h_s: RK4 step [s] of every run (default: the runs' own, which must agree).
        Ts_s: Sample time [s] of every run (default: the runs' own; a run's own default is its observer's).
        velocity_bound: A joint speed above this [rad/s] (or a non-finite state) stops a run.
        progress: Called with the fraction of the batch done.
        chunk: Samples per call of the rollout.
        lanes: Runs advanced together, one of :data:`LANES` (default: the smallest that holds the
            runs, at most :func:`preferred_lanes`); a last, partial group is padded with copies that
            are discarded.

    Returns:
        Per run, its result, or the :class:`SimulationDivergedError` (with the partial result) it met.

    Raises:
        InvalidParameterError: The runs do not share one library, or ``lanes`` is not allowed.
    """
    if not runs:
        return []
    runs, h_s = timed_runs(runs, h_s, Ts_s)
    preps, engine = _batch(runs, lanes)
    lanes = engine.lanes
    chunk = max(1, int(chunk))
    out: list[SimulationResult | SimulationDivergedError] = []
    groups = [list(range(i, min(i + lanes, len(runs)))) for i in range(0, len(runs), lanes)]
    total_samples = sum(p.K + 1 for p in preps)
    done = 0
    for group in groups:
        members = group + [group[-1]] * (lanes - len(group))  # padding lanes repeat the last run

        def report(fraction: float, done: int = done, group: list[int] = group) -> None:
            if progress is not None:
                size = sum(preps[i].K + 1 for i in group)
                progress(min(1.0, (done + fraction * size) / total_samples))

        out += _run_group(
            [runs[i] for i in members], [preps[i] for i in members], engine, h_s, velocity_bound, chunk, report
        )[: len(group)]
        done += sum(preps[i].K + 1 for i in group)
    return out


def _batch(runs: Sequence[Run], lanes: int | None) -> tuple[list[PreparedRun], CompiledEngine]:
    """The runs prepared, and the one library they share at ``lanes`` (default: as many as fit a register).

    Raises:
        InvalidParameterError: The runs do not share one library.
    """
    preps = [prepare_run(r) for r in runs]
    return preps, engine_for(runs, runs[0].h_s, preps[0].m, lanes)


def engine_for(runs: Sequence[Run], h_s: float, m: int, lanes: int | None) -> CompiledEngine:
    """The one library the runs share at ``lanes`` (default: as many as fit a register).

    Raises:
        InvalidParameterError: The runs do not share one library.
    """
    if len({library_key(r.plant, r.observer, r.controller, h_s, m) for r in runs}) > 1:
        raise InvalidParameterError(
            "runs", f"{len(runs)} runs", "runs that differ only in inputs (one compiled library); group them first"
        )
    if lanes is None:
        lanes = next(b for b in LANES if b >= min(len(runs), preferred_lanes()))
    first = runs[0]
    return get_engine(first.plant, first.observer, first.controller, h_s, m, lanes)


def initial_states(engine: CompiledEngine, runs: Sequence[Run], preps: Sequence[PreparedRun | RunPlan]) -> np.ndarray:
    """x0 of each lane, (n_state, B): its initial q and v, its plant's link inertias and drive state (the rest zero)."""
    robot = runs[0].plant.robot
    nq, nv = robot.nq, robot.nv
    x = np.zeros((engine.n_state, engine.lanes))
    a, b = engine.layout["x.plant_inertias"]
    c, d = engine.layout.get("x.plant_drive", (b, b))
    for i, (run, prep) in enumerate(zip(runs, preps)):
        x[:nq, i], x[nq : nq + nv, i] = prep.q0, prep.v0
        x[a:b, i] = model_inertias(run.plant.robot.with_payload(0.0))
        if d > c:
            x[c:d, i] = run.plant.drive_start(prep.q0, run.plant.payload.masses_kg[0])
    return x


def _run_group(
    runs: Sequence[Run],
    preps: Sequence[PreparedRun],
    engine: CompiledEngine,
    h_s: float,
    velocity_bound: float,
    chunk: int,
    report: Callable[[float], None],
) -> list[SimulationResult | SimulationDivergedError]:
    """One rollout of B lanes, chunk by chunk, each lane checked for divergence on its own samples."""
    B = engine.lanes
    robot = runs[0].plant.robot
    nq, nv = robot.nq, robot.nv
    n_samples = [p.K + 1 for p in preps]
    total = max(n_samples)  # the library takes any number of samples: no padding to whole chunks
    n_chunks = -(-total // chunk)
    made: dict[int, np.ndarray] = {}  # (total, n_u) per run; padding lanes repeat a run, made once
    for run, prep in zip(runs, preps):
        if id(prep) not in made:
            made[id(prep)] = sample_inputs(prep, run.plant, total)
    inputs = [made[id(prep)] for prep in preps]
    x = initial_states(engine, runs, preps)
    outs = [np.empty((total, engine.n_out)) for _ in range(B)]  # one contiguous history per lane
    vb2 = velocity_bound**2
    stopped: dict[int, tuple[int, str]] = {}
    for c in range(n_chunks):
        rows = slice(c * chunk, min((c + 1) * chunk, total))
        x, Y = engine.rollout(x, np.stack([u[rows] for u in inputs], axis=2))
        for i in range(B):
            lane = outs[i][rows]
            lane[...] = Y[:, :, i]
            valid = min(lane.shape[0], n_samples[i] - c * chunk)  # a shorter run's extra samples are never checked
            if i in stopped or valid <= 0:
                continue
            vv = lane[:valid, nq : nq + nv]
            bad = ~(np.einsum("ij,ij->i", vv, vv) < vb2) | ~np.isfinite(lane[:valid]).all(axis=1)
            if np.any(bad):
                j = int(np.argmax(bad))
                speed = float(np.sqrt(vv[j] @ vv[j]))
                if np.isfinite(speed) and speed >= velocity_bound:
                    reason = f"|v| = {speed:.3g} rad/s exceeds the bound {velocity_bound:g} rad/s"
                else:
                    reason = "the state or the torque became non-finite"
                stopped[i] = (c * chunk + j, reason)
        report(min(1.0, (c + 1) * chunk / total))
    results: list[SimulationResult | SimulationDivergedError] = []
    for i, (run, prep) in enumerate(zip(runs, preps)):
        k, reason = stopped.get(i, (n_samples[i], ""))
        res = _result(prep, outs[i], min(k, n_samples[i]), engine, run, h_s)
        results.append(SimulationDivergedError(float(prep.t[min(k, prep.K)]), reason, res) if reason else res)
    return results


def _result(
    prep: PreparedRun, outs: np.ndarray, k: int, engine: CompiledEngine, run: Run, h_s: float
) -> SimulationResult:
    L = engine.layout

    def part(name: str) -> np.ndarray:
        a, b = L[name]
        block: np.ndarray = outs[:k, a:b]
        return block

    plant = run.plant
    meta = {
        **prep.meta(plant, run.observer, run.controller, h_s, run.seed, "compiled"),
        "compile_s": engine.compile_s,
        "lanes": engine.lanes,
    }
    names = ("y.q", "y.v", "y.tau", "y.y", "y.q_hat", "y.v_hat", "y.c")
    return Recording(*(part(n) for n in names)).result(k, prep, plant, meta)
