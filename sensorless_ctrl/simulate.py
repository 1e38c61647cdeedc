"""The fixed-step sampled-data simulation loop.

The plant is integrated by classical RK4 at step ``h_s``. Every ``Ts_s`` (a
whole multiple of ``h_s``) the position is measured, the observer updates its
estimate, the controller computes a torque, and that torque is held constant
(zero-order hold) until the next sample. Payload switches take effect at the
first integration step that starts at or after the switch time; disturbances
are evaluated at the RK4 stage times.

Everything that does not depend on the state (reference samples, disturbance
on the half-step grid, noise) is computed before the loop.

The run's parts and plan are :mod:`sensorless_ctrl.run`, its result :mod:`sensorless_ctrl.result`;
their names are also importable from here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.backend import Measurement, NumpyBackend, flatten_state
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import (
    InvalidParameterError,
    NotCompilableError,
    SimulationDivergedError,
)
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.result import SimulationResult, json_default
from sensorless_ctrl.run import (
    PreparedRun,
    Run,
    RunPlan,
    disturbance_grid,
    noise_generators,
    plan_run,
    prepare_run,
    reference_samples,
    run_bytes,
    steps_per_sample,
)
from sensorless_ctrl.runinfo import RunInfo

__all__ = [
    "PreparedRun",
    "Recording",
    "Run",
    "RunPlan",
    "SimulationResult",
    "disturbance_grid",
    "json_default",
    "noise_generators",
    "plan_run",
    "prepare_run",
    "reference_samples",
    "run_bytes",
    "run_python",
    "sample_function",
    "simulate",
    "steps_per_sample",
]


def simulate(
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
    plant_step: str = "auto",
) -> SimulationResult:
    """Simulate the closed loop.

    Args:
        plant: The true robot and its environment.
        observer: State estimator, configured for the sample time ``Ts_s``.
        controller: Controller, configured for the sample time ``Ts_s``.
        reference: Joint reference (qd, q̇d, q̈d).
        duration_s: Simulated time [s].
        h_s: RK4 step of the plant [s].
        Ts_s: Sample time of observer and controller [s] (default: the observer's).
        q0: Initial configuration [nq] (default: the reference at t = 0).
        v0: Initial velocity (nv) [rad/s] (default: the reference's at t = 0 when ``q0`` is
            not given, else rest).
        seed: Seed of the measurement noise.
        velocity_bound: A joint speed above this [rad/s] (or a non-finite state) stops the run.
        progress: Called with the fraction done, about a hundred times a run.
        plant_step: How the plant's RK4 steps run: ``"numpy"``, Pinocchio's ABA from Python;
            ``"c"``, the compiled plant part, one C call a sample; ``"auto"`` (default), in C for
            runs of at least :data:`~sensorless_ctrl.native.plant_step.MIN_STEPS` plant steps where
            a C compiler is found, else from Python (:mod:`sensorless_ctrl.native.plant_step`).
            The result's ``meta["plant_step"]`` says which ran, and why not C where it could not.

    Returns:
        The :class:`SimulationResult`.

    Raises:
        SimulationDivergedError: The state became non-finite or too fast; the
            error carries the time and the partial result.
        InvalidParameterError: Inconsistent steps or sizes.
    """
    run = Run(plant, observer, controller, reference, duration_s, q0, v0, seed, h_s, Ts_s)
    return run_python(run, velocity_bound=velocity_bound, progress=progress, plant_step=plant_step)


def run_python(
    run: Run,
    *,
    velocity_bound: float = 1e3,
    progress: Callable[[float], None] | None = None,
    plant_step: str = "auto",
) -> SimulationResult:
    """The Python engine: :func:`simulate` of a :class:`~sensorless_ctrl.run.Run` (options as for ``simulate``)."""
    from sensorless_ctrl.native.plant_step import stepper_or_reason, use_c_plant  # CasADi: only when run

    plant, observer, controller, h_s, seed = run.plant, run.observer, run.controller, run.h_s, run.seed
    prep = prepare_run(run)
    K, t = prep.K, prep.t
    q, v = prep.q0.copy(), prep.v0.copy()
    stepper, why_not = None, ""
    if use_c_plant(plant_step, K * prep.m):
        stepper, why_not = stepper_or_reason(plant, h_s, prep.m)
        if stepper is None and plant_step == "c":
            raise NotCompilableError(plant, f"its plant cannot run in C: {why_not}")
    sample = sample_function(plant, observer, controller, prep, h_s, stepper)
    recording = Recording.allocate(K + 1, plant.robot.nq, plant.robot.nv)
    record = recording.record
    vb2 = velocity_bound**2
    ostate: Any = None
    cstate: Any = None
    report_every = max(1, K // 100)
    meta = prep.meta(plant, observer, controller, h_s, seed, "python")
    meta["plant_step"] = "c" if stepper is not None else "numpy"
    if why_not:
        meta["plant_step_note"] = why_not

    def diverged(k: int, reason: str) -> SimulationDivergedError:
        return SimulationDivergedError(float(t[k]), reason, recording.result(k, prep, plant, meta))

    for k in range(K + 1):
        q_next, v_next, ostate, cstate, tau, y, qh, vh, c_before = sample(k, q, v, ostate, cstate)
        record(k, q, v, tau, y, qh, vh, c_before)
        if not (tau @ tau < 1e300):
            raise diverged(k, "the controller returned a non-finite torque")
        if k == K:
            break
        q, v = q_next, v_next
        if not (v @ v < vb2):  # also catches NaN (q only ever moves by v)
            recording.q[k + 1], recording.v[k + 1] = q, v
            raise diverged(k + 1, f"|v| = {np.sqrt(v @ v):.3g} rad/s exceeds the bound {velocity_bound:g} rad/s")
        if progress is not None and k % report_every == 0:
            progress(k / K)
    if progress is not None:
        progress(1.0)
    return recording.result(K + 1, prep, plant, meta)


#: A control sample: (k, q, v, observer state, controller state) → (q, v, observer state, controller state,
#: tau, y, q_hat, v_hat, controller state before), see :func:`sample_function`.
SampleFunction = Callable[[int, np.ndarray, np.ndarray, Any, Any], tuple[Any, ...]]


def sample_function(
    plant: Plant, observer: Observer, controller: Controller, prep: PreparedRun, h_s: float, stepper: Any = None
) -> SampleFunction:
    """The Python engine's control sample k, on the numpy backend.

    Returns ``sample(k, q, v, observer_state, controller_state)`` →
    ``(q, v, observer_state, controller_state, tau, y, q_hat, v_hat, controller_state_before)``:
    the measurement, the observer, the controller, the actuators, then the plant's ``m`` RK4
    steps to the next sample. At k = 0 the observer starts and the controller takes its
    initial state (the states passed in are ignored). The observer is given only what it
    declares it reads: the true q and v reach it only if it reads ``"truth"``. Given a
    :class:`~sensorless_ctrl.native.plant_step.PlantStepper`, the plant's steps run in C.
    """
    ops = NumpyBackend(plant.robot, payload=True)
    nq, nv = plant.robot.nq, plant.robot.nv
    ops_o, ops_c = observer.ops, controller.ops
    reads = observer.reads
    truth = "truth" in reads
    m = prep.m
    noise_q, noise_v = prep.noise_q, prep.noise_v
    qd, dqd, ddqd, t = prep.ref.q, prep.ref.v, prep.ref.a, prep.t.tolist()
    pay = prep.payload_per_step(plant.payload.masses_kg[0])
    tau_d = prep.tau_d_half
    last = len(tau_d) - 3
    measure, applied, rk4 = plant.measure, plant.applied_torque, plant.rk4
    empty = np.zeros(0)
    c_last = -1  # the last plant step from which the plant runs in C (-1: it does not)
    if stepper is not None:
        stepper.bind(pay, tau_d)
        c_step, c_drive, c_last = stepper.step, stepper.step_drive, stepper.last_start
    drive = plant.steps_drive
    xa: list[Any] = [None]  # the drive's state (a lag, a delay line), carried from sample to sample

    def sample(k: int, q: np.ndarray, v: np.ndarray, ostate: Any, cstate: Any) -> tuple[Any, ...]:
        if drive and k == 0:
            xa[0] = plant.drive_start(q, pay[0])
        q_seen = plant.measured_configuration(xa[0], q) if drive else q
        y, yv = measure(ops, q_seen, v, noise_q[k], None if noise_v is None else noise_v[k])
        meas = Measurement(reads, y, yv, q, v) if truth else Measurement(reads, y, yv)
        if k == 0:
            ostate, qh, vh = observer.start(ops_o, meas)
            cstate = controller.initial_state(ops_c, qh, vh)
        else:
            ostate, qh, vh = observer.update(ops_o, ostate, meas)
        if cstate is None:
            c_before = empty
        else:
            c_before = cstate if type(cstate) is np.ndarray else flatten_state(ops_c, cstate)
        cstate, tau = controller.update(ops_c, cstate, t[k], qh, vh, qd[k], dqd[k], ddqd[k])
        if k == 0:
            _check_outputs(observer, controller, qh, vh, tau, nq, nv)
        if drive:
            if k * m <= c_last:
                q, v, xa[0], tau = c_drive(q, v, xa[0], tau, k * m)
                return q, v, ostate, cstate, tau, y, qh, vh, c_before
            steps = []
            for j in range(k * m, k * m + m):
                i2 = min(2 * j, last)
                steps.append((tau_d[i2], tau_d[i2 + 1], tau_d[i2 + 2], pay[j]))
            q, v, xa[0], tau = plant.drive_sample(ops, q, v, xa[0], tau, steps, h_s)
            return q, v, ostate, cstate, tau, y, qh, vh, c_before
        tau = applied(ops, tau)
        if k * m <= c_last:
            q, v = c_step(q, v, tau, k * m)
        else:
            for j in range(k * m, k * m + m):
                i2 = min(2 * j, last)
                q, v = rk4(ops, q, v, tau, tau_d[i2], tau_d[i2 + 1], tau_d[i2 + 2], pay[j], h_s)
        return q, v, ostate, cstate, tau, y, qh, vh, c_before

    return sample


def _check_outputs(observer: Observer, controller: Controller, qh: Any, vh: Any, tau: Any, nq: int, nv: int) -> None:
    """Refuse a law whose first outputs have the wrong shape (they would fail inside the plant, or broadcast).

    Raises:
        InvalidParameterError: The observer's q̂ is not nq values or v̂ not nv, or the torque not nv.
    """
    for part, what, value, n in (
        (observer, "q_hat", qh, nq),
        (observer, "v_hat", vh, nv),
        (controller, "torque", tau, nv),
    ):
        shape = np.shape(value)
        if shape != (n,):
            name = type(part).__name__
            per = "coordinate" if what == "q_hat" else "joint"
            raise InvalidParameterError(
                f"{name} {what}", f"shape {shape}", f"{n} values, one per {per} of the arm (it returned {shape})"
            )


@dataclass
class Recording:
    """The histories a loop records, one row per sample: both engines fill one, then make the result of it.

    Attributes:
        q, v, tau, y, q_hat, v_hat: As in :class:`SimulationResult`, (K + 1, ·) buffers.
        controller_state: The controller's flat state before each sample's update, (K + 1, n_state);
            (K + 1, 0) until a sample records a non-empty state.
    """

    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    y: np.ndarray
    q_hat: np.ndarray
    v_hat: np.ndarray
    controller_state: np.ndarray

    @classmethod
    def allocate(cls, n: int, nq: int, nv: int) -> Recording:
        """Empty buffers for ``n`` samples."""
        e = np.empty
        return cls(e((n, nq)), e((n, nv)), e((n, nv)), e((n, nq)), e((n, nq)), e((n, nv)), e((n, 0)))

    def record(
        self,
        k: int,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        y: np.ndarray,
        q_hat: np.ndarray,
        v_hat: np.ndarray,
        controller_state: np.ndarray,
    ) -> None:
        """Store sample ``k`` (the Python engine's loop, once a sample)."""
        self.q[k] = q
        self.v[k] = v
        self.tau[k] = tau
        self.y[k] = y
        self.q_hat[k] = q_hat
        self.v_hat[k] = v_hat
        if k == 0 and controller_state.size:  # a flat state is recorded; a structured one is not
            self.controller_state = np.empty((len(self.q), controller_state.size))
        if self.controller_state.shape[1]:
            self.controller_state[k] = controller_state

    def result(self, k: int, prep: PreparedRun, plant: Plant, meta: Mapping[str, Any]) -> SimulationResult:
        """The :class:`SimulationResult` of the first ``k`` recorded samples."""
        robot = plant.robot
        ref, t = prep.ref, prep.t
        qd = ref.q[:k]
        q = self.q[:k]
        if robot.is_vector_space:
            e = qd - q
            e_hat = q - self.q_hat[:k]
        else:
            e = np.array([robot.difference(a, b) for a, b in zip(q, qd)]).reshape(k, robot.nv)
            e_hat = np.array([robot.difference(a, b) for a, b in zip(self.q_hat[:k], q)]).reshape(k, robot.nv)
        full = k == len(t)

        def take(a: np.ndarray) -> np.ndarray:
            # A whole run keeps its arrays as they are (views of the engine's buffers, or read-only
            # shared reference samples); a truncated one copies, so that the rest can be freed.
            return a[:k] if full else a[:k].copy()

        m = prep.m
        return SimulationResult(
            t_s=take(t),
            q=take(q),
            v=take(self.v),
            tau=take(self.tau),
            y=take(self.y),
            q_hat=take(self.q_hat),
            v_hat=take(self.v_hat),
            qd=take(qd),
            dqd=take(ref.v),
            ddqd=take(ref.a),
            tau_d=prep.tau_d_half[: 2 * m * k : 2 * m].copy(),
            payload_kg=take(prep.payload_at_samples(plant.payload.masses_kg[0])),
            e=e,
            e_hat_q=e_hat,
            controller_state=take(self.controller_state),
            meta=RunInfo(meta),
        )
