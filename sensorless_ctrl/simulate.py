"""The fixed-step sampled-data simulation loop.

The plant is integrated by classical RK4 at step ``h_s``. Every ``Ts_s`` (a
whole multiple of ``h_s``) the position is measured, the observer updates its
estimate, the controller computes a torque, and that torque is held constant
(zero-order hold) until the next sample. Payload switches take effect at the
first integration step that starts at or after the switch time; disturbances
are evaluated at the RK4 stage times.

Everything that does not depend on the state (reference samples, disturbance
on the half-step grid, noise) is computed before the loop.
"""

from __future__ import annotations

import dataclasses
import json
import math
import weakref
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl._resources import check_memory
from sensorless_ctrl._validate import positive_scalar
from sensorless_ctrl.backend import Measurement, NumpyBackend, flatten_state
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import (
    InvalidParameterError,
    NotCompilableError,
    ResultFileError,
    SimulationDivergedError,
)
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.runinfo import RunInfo

__all__ = [
    "PreparedRun",
    "Recording",
    "RunPlan",
    "SimulationResult",
    "disturbance_grid",
    "json_default",
    "noise_generators",
    "plan_run",
    "prepare_run",
    "reference_samples",
    "sample_function",
    "simulate",
    "steps_per_sample",
]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Histories of one run, sampled at the controller's instants ``t_s``.

    Attributes:
        t_s: Sample times [s], (K,).
        q: True configuration, (K, nq).
        v: True velocity [rad/s], (K, nv).
        tau: Applied torque (held from this sample to the next) [N·m], (K, nv).
        y: Position measurement, (K, nq).
        q_hat: Estimated configuration, (K, nq).
        v_hat: Estimated velocity [rad/s], (K, nv).
        qd: Reference configuration, (K, nq).
        dqd: Reference velocity [rad/s], (K, nv).
        ddqd: Reference acceleration [rad/s²], (K, nv).
        tau_d: External disturbance at the sample times [N·m], (K, nv).
        payload_kg: Payload at the sample times [kg], (K,).
        e: Tracking error qd ⊖ q [rad], (K, nv).
        e_hat_q: Position estimation error q ⊖ q_hat [rad], (K, nv).
        controller_state: The controller's state at each sample, before its update, when it is a
            flat array (e.g. the super-twisting integral, Chen's z), (K, n_state); (K, 0) otherwise.
        meta: Names, steps, seed and parameters of the run: a :class:`~sensorless_ctrl.runinfo.RunInfo`,
            immutable (a dictionary given here is converted); :meth:`with_meta` makes a changed copy.
        tool_xyz: The tool's position along ``q`` [m], (K, 3), or None if not computed
            (:meth:`with_tool_path` adds it, so that a stored result draws its task-space path
            without the robot).
        tool_xyz_ref: The tool's position along the reference ``qd`` [m], (K, 3), or None.
    """

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    y: np.ndarray
    q_hat: np.ndarray
    v_hat: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    ddqd: np.ndarray
    tau_d: np.ndarray
    payload_kg: np.ndarray
    e: np.ndarray
    e_hat_q: np.ndarray
    controller_state: np.ndarray
    meta: RunInfo = field(default_factory=RunInfo)
    tool_xyz: np.ndarray | None = None
    tool_xyz_ref: np.ndarray | None = None

    #: The histories a result may lack (computed on demand, e.g. by :meth:`with_tool_path`).
    OPTIONAL = ("tool_xyz", "tool_xyz_ref")

    def __post_init__(self) -> None:
        if not isinstance(self.meta, RunInfo):
            object.__setattr__(self, "meta", RunInfo(self.meta))

    def _arrays(self) -> dict[str, np.ndarray]:
        """Every history the result holds, by name."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name != "meta" and getattr(self, f.name) is not None
        }

    def with_tool_path(self, robot: Any) -> SimulationResult:
        """The same result with :attr:`tool_xyz` and :attr:`tool_xyz_ref` computed on ``robot`` (forward kinematics).

        Raises:
            ResultFileError: ``robot`` is not the robot the result was recorded on.
        """
        from sensorless_ctrl.animation import check_robot, tool_positions

        check_robot(self, robot)
        return dataclasses.replace(
            self, tool_xyz=tool_positions(robot, self.q), tool_xyz_ref=tool_positions(robot, self.qd)
        )

    def with_meta(self, **changes: Any) -> SimulationResult:
        """The same result (its arrays shared, not copied) with entries of ``meta`` set."""
        return dataclasses.replace(self, meta=self.meta.replace(**changes))

    @property
    def e_hat_v(self) -> np.ndarray:
        """Velocity estimation error v − v_hat [rad/s], (K, nv)."""
        error: np.ndarray = self.v - self.v_hat
        return error

    @property
    def joint_names(self) -> list[str]:
        """Names of the joints."""
        return list(self.meta.get("joint_names", [f"j{i + 1}" for i in range(self.v.shape[1])]))

    def metrics(self, band_rad: float = 5e-3, t_settle_s: float = 2.0, robot: Any = None) -> Any:
        """The run's :class:`~sensorless_ctrl.metrics.Metrics`, by :func:`~sensorless_ctrl.metrics.compute_metrics`.

        With ``robot`` (the one it was recorded on) the tool-position metrics are included.
        """
        from sensorless_ctrl.metrics import compute_metrics

        return compute_metrics(self, band_rad, t_settle_s, robot=robot)

    #: The figures :meth:`plot` draws, by name.
    PLOTS = ("joints", "errors", "torques", "estimation", "payload", "disturbance")

    def plot(self, kind: str = "joints", title: str | None = None) -> Any:
        """A matplotlib figure of the run: one of :attr:`PLOTS` (see :mod:`sensorless_ctrl.plots`)."""
        from sensorless_ctrl import plots

        draw = {
            "joints": lambda t: plots.plot_joints([self], t or "Joint angles and references"),
            "errors": lambda t: plots.plot_joint_errors([self], t or "Joint tracking errors"),
            "torques": lambda t: plots.plot_torques([self], t or "Joint torques"),
            "estimation": lambda t: plots.plot_estimation_errors(self, t or "Estimation errors"),
            "payload": lambda t: plots.plot_payload(self, t or "Payload at the tool"),
            "disturbance": lambda t: plots.plot_disturbance(self, t or "External joint torque disturbances"),
        }
        if kind not in draw:
            raise InvalidParameterError("kind", kind, ", ".join(self.PLOTS))
        return draw[kind](title)

    def save_csv(self, path: str | Path) -> Path:
        """Write the histories as CSV (written to a temporary name, then renamed).

        Columns: ``t``, then per joint ``q``, ``v``, ``qd``, ``dqd``, ``q_hat``, ``v_hat``, ``tau``,
        ``tau_d`` and ``e`` (``q1`` … ``qN``; ``q`` has nq columns, the others nv), then ``payload_kg``.
        """
        from sensorless_ctrl.outputs import atomic_file

        keys = ("q", "v", "qd", "dqd", "q_hat", "v_hat", "tau", "tau_d", "e")
        names = ["t"] + [f"{key}{j + 1}" for key in keys for j in range(getattr(self, key).shape[1])] + ["payload_kg"]
        table = np.hstack([self.t_s[:, None], *(getattr(self, key) for key in keys), self.payload_kg[:, None]])
        with atomic_file(path) as tmp:
            np.savetxt(tmp, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
        return Path(path)

    def decimated(self, every: int) -> SimulationResult:
        """Every ``every``-th sample (the first one included); ``meta["decimated_every"]`` says so."""
        every = int(every)
        if every < 1:
            raise InvalidParameterError("every", every, "a whole number of samples >= 1")
        if every == 1:
            return self
        arrays = {name: a[::every] for name, a in self._arrays().items()}
        return SimulationResult(**arrays, meta=self.meta.replace(decimated_every=every * self.meta.decimated_every))

    def save(self, path: str | Path, compress: bool = True) -> Path:
        """Write the result to an ``.npz`` file (written to a temporary name, then renamed).

        Args:
            path: The file.
            compress: Deflate the arrays (about 25 % smaller for noisy histories, and some 30 times
                slower to write).
        """
        from sensorless_ctrl.outputs import atomic_file

        path = Path(path)
        arrays = self._arrays()
        write: Callable[..., None] = np.savez_compressed if compress else np.savez
        with atomic_file(path) as tmp, open(tmp, "wb") as fh:
            write(fh, meta=np.array(json.dumps(self.meta.to_dict(), default=json_default)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save`.

        Raises:
            ResultFileError: The file is missing, truncated, or not a result.
        """
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                head = fh.read(4)
            if head != b"PK\x03\x04":  # every .npz is a zip archive
                text = bool(head) and all(32 <= b < 127 or b in (9, 10, 13) for b in head)
                kind = "a text file (a CSV? a run writes result.npz beside result.csv)" if text else "not one"
                raise ResultFileError(
                    f"{str(path)!r} is not a result file of sensorless_ctrl: a result is an .npz archive, and this is "
                    + kind
                )
            with np.load(path, allow_pickle=False) as data:
                missing = [f.name for f in fields(cls) if f.name not in data.files and f.name not in cls.OPTIONAL]
                if missing:
                    raise ResultFileError(f"{str(path)!r} is not a simulation result: it has no {', '.join(missing)}")
                arrays = {f.name: data[f.name] for f in fields(cls) if f.name != "meta" and f.name in data.files}
                meta = json.loads(str(data["meta"]))
        except FileNotFoundError:
            raise ResultFileError(f"result file {str(path)!r} does not exist") from None
        except IsADirectoryError:
            raise ResultFileError(f"{str(path)!r} is a folder, not a result file (.npz)") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, ResultFileError):
                raise
            message = f"{str(path)!r} is not a readable result file (truncated or damaged .npz: {exc})"
            raise ResultFileError(message) from exc
        _check_loaded(path, arrays, meta)
        return cls(**arrays, meta=meta)

    def animate(self, out: str | Path, robot: Robot | None = None, **options: Any) -> Any:
        """Write an animation of the run (GIF or MP4): see :func:`sensorless_ctrl.animation.animate`."""
        from sensorless_ctrl.animation import animate

        return animate(self, out, robot=robot, **options)


def _check_loaded(path: Path, arrays: Mapping[str, np.ndarray], meta: Any) -> None:
    """A loaded result's histories fit each other: one row per sample time, finite times and states.

    Raises:
        ResultFileError: They do not (the message names the file and the history).
    """
    where = repr(str(path))
    if not isinstance(meta, dict):
        raise ResultFileError(f"{where} is damaged: its metadata is a JSON {type(meta).__name__}, not an object")
    t = np.asarray(arrays["t_s"])
    if t.ndim != 1 or t.size == 0:
        raise ResultFileError(f"{where} is damaged: t_s has shape {t.shape}, not (K,) with K >= 1")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ResultFileError(f"{where} is damaged: its sample times t_s are not finite and increasing")
    k = len(t)
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.ndim == 0 or a.shape[0] != k:
            raise ResultFileError(
                f"{where} is damaged: {name} has {a.shape[0] if a.ndim else 0} rows for {k} sample times"
            )
    q, v = np.asarray(arrays["q"]), np.asarray(arrays["v"])
    if q.ndim != 2 or v.ndim != 2 or q.shape[1] < v.shape[1]:
        raise ResultFileError(f"{where} is damaged: q has shape {q.shape} and v {v.shape}")
    for name in ("q", "qd", "v", "tau"):
        if not np.all(np.isfinite(arrays[name])):
            raise ResultFileError(f"{where} holds non-finite values in {name}: it cannot be drawn or scored")


def json_default(obj: Any) -> Any:
    """JSON for what ``json.dumps`` does not know: arrays as lists, numpy scalars as numbers, the rest as text."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


def steps_per_sample(h_s: float, Ts_s: float) -> int:
    """How many integration steps make one control sample; Ts must be a multiple of h."""
    h_s = positive_scalar("h_s", h_s)
    Ts_s = positive_scalar("Ts_s", Ts_s)
    m = round(Ts_s / h_s)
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


def plan_run(
    plant: Plant,
    observer: Observer,
    controller: Controller,
    reference: JointReference,
    duration_s: float,
    h_s: float,
    Ts_s: float | None,
    q0: np.ndarray | None,
    v0: np.ndarray | None,
) -> RunPlan:
    """Check the parts against each other and plan a run (no input array is made: see :func:`prepare_run`)."""
    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    if Ts_s is None:
        Ts_s = observer.dt_s
    m = steps_per_sample(h_s, Ts_s)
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


def prepare_run(
    plant: Plant,
    observer: Observer,
    controller: Controller,
    reference: JointReference,
    duration_s: float,
    h_s: float,
    Ts_s: float | None,
    q0: np.ndarray | None,
    v0: np.ndarray | None,
    seed: int,
) -> PreparedRun:
    """Check the parts against each other and compute the state-independent inputs of a run."""
    plan = plan_run(plant, observer, controller, reference, duration_s, h_s, Ts_s, q0, v0)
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
            runs of at least :data:`~sensorless_ctrl.engine.plant_step.MIN_STEPS` plant steps where
            a C compiler is found, else from Python (:mod:`sensorless_ctrl.engine.plant_step`).
            The result's ``meta["plant_step"]`` says which ran, and why not C where it could not.

    Returns:
        The :class:`SimulationResult`.

    Raises:
        SimulationDivergedError: The state became non-finite or too fast; the
            error carries the time and the partial result.
        InvalidParameterError: Inconsistent steps or sizes.
    """
    from sensorless_ctrl.engine.plant_step import stepper_or_reason, use_c_plant

    prep = prepare_run(plant, observer, controller, reference, duration_s, h_s, Ts_s, q0, v0, seed)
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
    :class:`~sensorless_ctrl.engine.plant_step.PlantStepper`, the plant's steps run in C.
    """
    ops = NumpyBackend(plant.robot, payload=True)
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
        c_step, c_last = stepper.step, stepper.last_start

    def sample(k: int, q: np.ndarray, v: np.ndarray, ostate: Any, cstate: Any) -> tuple[Any, ...]:
        y, yv = measure(ops, q, v, noise_q[k], None if noise_v is None else noise_v[k])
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
        tau = applied(ops, tau)
        if k * m <= c_last:
            q, v = c_step(q, v, tau, k * m)
        else:
            for j in range(k * m, k * m + m):
                i2 = min(2 * j, last)
                q, v = rk4(ops, q, v, tau, tau_d[i2], tau_d[i2 + 1], tau_d[i2 + 2], pay[j], h_s)
        return q, v, ostate, cstate, tau, y, qh, vh, c_before

    return sample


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
