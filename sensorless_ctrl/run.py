"""A run: its parts (:class:`Run`), checked against each other and planned, and its inputs computed before any loop.

Both engines take a :class:`Run`: :func:`plan_run` checks it (sizes, sample times, the
initial state) and :func:`prepare_run` computes everything that does not depend on the state
(reference samples, the disturbance on the half-step grid, the payload switches, the seeded
noise), so that the Python loop and the compiled rollout see the same inputs.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl._resources import check_memory
from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import (
    InvalidParameterError,
)
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference

__all__ = [
    "PreparedRun",
    "Run",
    "RunPlan",
    "disturbance_grid",
    "noise_generators",
    "plan_run",
    "prepare_run",
    "reference_samples",
    "run_bytes",
    "steps_per_sample",
]


@dataclass(frozen=True, eq=False)
class Run:
    """One closed-loop run: its parts, its timing, its initial state and its seed.

    What every engine takes (:func:`~sensorless_ctrl.simulate.run_python`,
    :func:`~sensorless_ctrl.engine.compiled.simulate_compiled_batch`,
    :func:`~sensorless_ctrl.engine.select.run_on_engine`), what :func:`prepare_run` computes the
    inputs of, and what the deploy recorder records.

    Attributes:
        plant: The true robot and its environment.
        observer: State estimator, configured for the sample time ``Ts_s``.
        controller: Controller, configured for the sample time ``Ts_s``.
        reference: Joint reference (qd, q̇d, q̈d).
        duration_s: Simulated time [s].
        q0: Initial configuration [nq] (default: the reference at t = 0).
        v0: Initial velocity (nv) [rad/s] (default: the reference's at t = 0 when ``q0`` is not
            given, else rest).
        seed: Seed of the measurement noise.
        h_s: RK4 step of the plant [s].
        Ts_s: Sample time of observer and controller [s] (default: the observer's).
    """

    plant: Plant
    observer: Observer
    controller: Controller
    reference: JointReference
    duration_s: float
    q0: np.ndarray | None = None
    v0: np.ndarray | None = None
    seed: int = 0
    h_s: float = 1e-4
    Ts_s: float | None = None

    def plan(self) -> RunPlan:
        """:func:`plan_run` of this run."""
        return plan_run(self)

    def prepare(self) -> PreparedRun:
        """:func:`prepare_run` of this run."""
        return prepare_run(self)


def steps_per_sample(h_s: float, Ts_s: float) -> int:
    """How many integration steps make one control sample; Ts must be a multiple of h."""
    h_s = positive_scalar("h_s", h_s)
    Ts_s = positive_scalar("Ts_s", Ts_s)
    ratio = Ts_s / h_s
    if not ratio < 1e12:  # an overflow (or absurd) ratio: no whole number of steps to round to
        raise InvalidParameterError(
            "Ts_s", Ts_s, f"a whole multiple of the integration step h_s = {h_s:g} s, at most 1e12 steps"
        )
    m = round(ratio)
    if m < 1 or abs(m * h_s - Ts_s) > 1e-9 * Ts_s:
        raise InvalidParameterError(
            "Ts_s", Ts_s, f"a whole multiple of the integration step h_s = {h_s:g} s", "e.g. Ts_s = h_s or 10 * h_s"
        )
    return m


@dataclass(frozen=True, eq=False)
class PreparedRun:
    """Everything of a run that does not depend on the state, computed before the loop.

    Both engines (Python and compiled) use it, so they see the same inputs.

    Attributes:
        K: Number of control samples (K + 1 are recorded, the last one at the end).
        m: Integration steps per control sample.
        Ts_s: Control sample time [s].
        t: Sample times [s], (K + 1,).
        ref: Reference samples at ``t``.
        q0: Initial configuration.
        v0: Initial velocity.
        tau_d_half: Disturbance on the half-step grid, (2 K m + 1, nv).
        noise_q: Position noise per sample, (K + 1, nv).
        noise_v: Velocity sensor noise per sample, or None when the observer does not read it.
        switches: (step index, mass) of each payload switch after the start.
    """

    K: int
    m: int
    Ts_s: float
    t: np.ndarray
    ref: Any
    q0: np.ndarray
    v0: np.ndarray
    tau_d_half: np.ndarray
    noise_q: np.ndarray
    noise_v: np.ndarray | None
    switches: tuple[tuple[int, float], ...]

    def meta(
        self, plant: Plant, observer: Observer, controller: Controller, h_s: float, seed: int, engine: str
    ) -> dict[str, Any]:
        """The description of a run stored in its result's ``meta``."""
        robot = plant.robot
        return {
            "robot": robot.name,
            "robot_source": robot.source,
            "tool_frame": robot.tool_frame,
            "joint_names": list(robot.joint_names),
            "observer": observer.describe(),
            "controller": controller.describe(),
            "h_s": h_s,
            "Ts_s": self.Ts_s,
            "duration_s": self.K * self.Ts_s,
            "seed": seed,
            "disturbance_bound_nm": plant.disturbance_bound_nm.tolist(),
            "effort_limit_nm": robot.effort_limit.tolist(),
            "saturate": bool(plant.saturate),
            "engine": engine,
        }

    def payload_per_step(self, initial_kg: float) -> np.ndarray:
        """Payload [kg] during each integration step, ((K + 1) m,): the last sample's m steps included.

        The run records K + 1 samples; both engines also integrate after the last one (and discard it).
        """
        out = np.full((self.K + 1) * self.m, float(initial_kg))
        for step, mass in self.switches:
            out[step:] = mass
        return out

    def payload_at_samples(self, initial_kg: float) -> np.ndarray:
        """Payload [kg] at each sample, (K + 1,): that of the sample's first integration step."""
        return self.payload_per_step(initial_kg)[:: self.m].copy()


@dataclass(frozen=True, eq=False)
class RunPlan:
    """A run's parts checked against each other, and what of its inputs is not an array.

    Attributes:
        K: Number of control samples (K + 1 are recorded, the last one at the end).
        m: Integration steps per control sample.
        Ts_s: Control sample time [s]; sample k is at t = k Ts.
        q0: Initial configuration.
        v0: Initial velocity.
        qd0: The reference configuration at t = 0.
        switches: (step index, mass) of each payload switch after the start.
        velocity_sensor: Whether the observer reads the velocity sensor (its noise is drawn).
    """

    K: int
    m: int
    Ts_s: float
    q0: np.ndarray
    v0: np.ndarray
    qd0: np.ndarray
    switches: tuple[tuple[int, float], ...]
    velocity_sensor: bool


def plan_run(run: Run) -> RunPlan:
    """Check the parts against each other and plan a run (no input array is made: see :func:`prepare_run`)."""
    plant, observer, controller, reference = run.plant, run.observer, run.controller, run.reference
    duration_s, h_s, Ts_s, q0, v0 = run.duration_s, run.h_s, run.Ts_s, run.q0, run.v0
    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    if Ts_s is None:
        Ts_s = observer.dt_s
    m = steps_per_sample(h_s, Ts_s)
    plant.check_steps(m)
    for part in (observer, controller):
        if abs(part.dt_s - Ts_s) > 1e-12 * Ts_s:
            raise InvalidParameterError(
                f"{type(part).__name__}.dt_s", part.dt_s, f"the loop's sample time Ts_s = {Ts_s:g} s"
            )
        if part.n != nv:
            raise InvalidParameterError(f"{type(part).__name__} size", part.n, f"the plant's {nv} joints")
    duration_s = positive_scalar("duration_s", duration_s)
    K = max(1, round(duration_s / Ts_s))
    span = getattr(reference, "duration_s", None)
    if span is not None and K * Ts_s > span + 0.5 * Ts_s + 1e-12:
        raise InvalidParameterError(
            "duration_s",
            duration_s,
            f"at most the reference's duration, {span:g} s",
            "build the reference for the run's duration; past it, its spline would only extrapolate",
        )
    ref0 = reference.sample(np.zeros(1))
    if ref0.q.shape != (1, nq) or ref0.v.shape != (1, nv):
        raise InvalidParameterError("reference", type(reference).__name__, f"samples of size nq = {nq}, nv = {nv}")
    q = np.array(ref0.q[0] if q0 is None else q0, dtype=float)
    if v0 is None:
        v = np.array(ref0.v[0], dtype=float) if q0 is None else np.zeros(nv)
    else:
        v = np.array(v0, dtype=float)
    if q.shape != (nq,) or v.shape != (nv,):
        raise InvalidParameterError("q0/v0", (q.shape, v.shape), f"shapes ({nq},) and ({nv},)")
    if not np.all(np.isfinite(q)):
        raise InvalidParameterError("q0", q.tolist(), "finite joint coordinates")
    if not np.all(np.isfinite(v)):
        raise InvalidParameterError("v0", v.tolist(), "finite joint velocities")
    if nq != nv and not pin.isNormalized(plant.robot.model, q, 1e-6):
        raise InvalidParameterError(
            "q0",
            q.tolist(),
            "a configuration of the model: each continuous joint's (cos, sin) pair of unit norm",
            "pinocchio.normalize(model, q) gives the nearest one",
        )
    payload = plant.payload
    switches = tuple((math.ceil(ts / h_s - 1e-9), mk) for ts, mk in zip(payload.times_s[1:], payload.masses_kg[1:]))
    sensor = "velocity_sensor" in observer.reads
    return RunPlan(K, m, float(Ts_s), q, v, np.array(ref0.q[0], dtype=float), switches, sensor)


def noise_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The generators of a run's position noise and velocity-sensor noise, from its seed."""
    rng_q, rng_v = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    return rng_q, rng_v


def prepare_run(run: Run) -> PreparedRun:
    """Check the parts against each other and compute the state-independent inputs of a run."""
    plan = plan_run(run)
    plant, reference, duration_s, h_s, seed = run.plant, run.reference, run.duration_s, run.h_s, run.seed
    nq, nv = plant.robot.nq, plant.robot.nv
    K, m = plan.K, plan.m
    t = np.arange(K + 1) * plan.Ts_s
    _check_memory(float(duration_s), K, m, nq, nv)
    ref = reference_samples(reference, t)
    if ref.q.shape != (K + 1, nq) or ref.v.shape != (K + 1, nv):
        raise InvalidParameterError("reference", type(reference).__name__, f"samples of size nq = {nq}, nv = {nv}")
    tau_d_half = disturbance_grid(plant, K * m, h_s)
    rng_q, rng_v = noise_generators(seed)
    noise_q = plant.position_noise.sample(rng_q, (K + 1, nv))
    noise_v = plant.velocity_noise.sample(rng_v, (K + 1, nv)) if plan.velocity_sensor else None
    return PreparedRun(K, m, plan.Ts_s, t, ref, plan.q0, plan.v0, tau_d_half, noise_q, noise_v, plan.switches)


def run_bytes(K: int, m: int, nq: int, nv: int) -> int:
    """The memory a run of K samples and m plant steps per sample holds [bytes] (histories and inputs)."""
    floats = (2 * K * m + 1) * nv + (K + 1) * (4 * nq + 12 * nv)
    return 8 * floats


def _check_memory(duration_s: float, K: int, m: int, nq: int, nv: int) -> None:
    """Refuse a run whose histories cannot fit in the memory available now, before allocating them."""
    check_memory("duration_s", duration_s, run_bytes(K, m, nq, nv), "a run", "or shorten it")


#: Reference samples already computed, per reference object and time grid (a sweep samples one
#: reference for every run). The arrays are read-only: results share them.
_SAMPLES: weakref.WeakKeyDictionary[Any, dict[tuple[int, float], Any]] = weakref.WeakKeyDictionary()
_GRIDS: dict[Any, np.ndarray] = {}


def reference_samples(reference: JointReference, t: np.ndarray) -> Any:
    """The reference's samples at ``t``, shared (read-only) by every run of that reference and grid."""
    key = (len(t), float(t[-1]))
    try:
        per_reference = _SAMPLES.setdefault(reference, {})
    except TypeError:  # not weak-referenceable: sample every time
        return reference.sample(t)
    samples = per_reference.get(key)
    if samples is None:
        samples = reference.sample(t)
        for name in ("q", "v", "a"):
            getattr(samples, name).setflags(write=False)
        if len(per_reference) > 8:
            per_reference.clear()
        per_reference[key] = samples
    return samples


def disturbance_grid(plant: Plant, n_steps: int, h_s: float) -> np.ndarray:
    """τd on the half-step grid (cached per disturbance and grid: every run of a sweep uses the same; read-only)."""
    nv = plant.robot.nv
    try:
        key = (plant.disturbance, n_steps, float(h_s), nv)
        grid = _GRIDS.get(key)
    except TypeError:  # an unhashable disturbance: no cache
        return plant.disturbance.evaluate(np.arange(2 * n_steps + 1) * (h_s / 2), nv)
    if grid is None:
        grid = plant.disturbance.evaluate(np.arange(2 * n_steps + 1) * (h_s / 2), nv)
        grid.setflags(write=False)
        if len(_GRIDS) > 8:
            _GRIDS.clear()
        _GRIDS[key] = grid
    return grid
