"""The compiled closed-loop engine: one control sample as a CasADi function, written out as C for B runs at once.

One sample of the loop (measurement, observer, controller, saturation, then ``m`` RK4 steps
of the plant with the payload and the disturbance as inputs) is a CasADi function of the
state x = (q, v, the plant's link inertias, observer state, controller state) and of the
sample's inputs (noise, reference, payload per step, disturbance on the half-step grid). It
is traced from the very code the Python engine runs (:func:`build_sample_function`), in two
parts (:func:`build_sample_parts`): the law's and the plant's, whose objects are compiled once
per plant and linked into every law's library.
:mod:`sensorless_ctrl.native.batched_c` writes its instructions out as C that advances B runs
at once (one vector instruction per operation, across runs), with the time loop in C; the
library is compiled with the system compiler and cached on disk by a hash of everything it was
built from, so the second run does not compile again. A run is a few calls of the library (one
per ``chunk`` samples, 10 000 by default), with the divergence check and the progress report
between calls. :func:`simulate_compiled_batch` runs several runs that share a library B at a
time; a run's numbers do not depend on the batch it is computed in.

The time-varying inputs are those of :func:`sensorless_ctrl.simulate.prepare_run`, the same
arrays as the Python engine, drawn from the same seeded generators; a streamed run
(:func:`streamed_runs_batch`) has them made inside the rollout instead, value for value
(:mod:`sensorless_ctrl.engine.feed`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import (
    InvalidParameterError,
    NotCompilableError,
    SimulationDivergedError,
)
from sensorless_ctrl.metrics import MIN_WINDOW_S, MIN_WINDOW_SAMPLES, Metrics
from sensorless_ctrl.native.plant_part import (
    build_plant_part,
    build_signature,
    cache_dir,
    code_signature,
    compile_and_link,
    exclusive,
    model_signature,
    plant_key,
    plant_objects,
    plant_signature,
    signature_hash,
    store_plant,
    u_layout,
)
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.outputs import remove_dead_folders
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.result import SimulationResult
from sensorless_ctrl.run import PreparedRun, Run, RunPlan, plan_run, prepare_run
from sensorless_ctrl.simulate import Recording
from sensorless_ctrl.symbolic.dynamics import model_inertias

__all__ = [
    "LANES",
    "CompiledEngine",
    "CompiledRun",
    "Run",
    "SampleParts",
    "StreamedRun",
    "build_sample_function",
    "build_sample_parts",
    "cache_dir",
    "law_signature",
    "library_key",
    "model_signature",
    "preferred_lanes",
    "sample_inputs",
    "simulate_compiled",
    "simulate_compiled_batch",
    "streamed_metrics_batch",
    "streamed_runs_batch",
]


class _BatchedRollout:
    """Calls the generated C rollout of B lanes directly through ctypes, on numpy buffers (no copies)."""

    def __init__(self, library: Path) -> None:
        import ctypes

        self._ct = ctypes
        self.lib = ctypes.CDLL(str(library))
        ll = ctypes.c_longlong
        sizes = [ll(), ll(), ll()]
        self.lib.rollout_sizes(*(ctypes.byref(x) for x in sizes))
        self.n_state, self.n_u, self.n_out = (int(x.value) for x in sizes)
        self.lanes = int(self.lib.rollout_batch())
        dp = ctypes.POINTER(ctypes.c_double)
        self.lib.rollout.argtypes = [dp, dp, dp, dp, ll]
        self.lib.rollout.restype = ctypes.c_int
        self.n_acc = 0
        if hasattr(self.lib, "rollout_metrics"):
            lp = ctypes.POINTER(ll)
            self.lib.rollout_metrics.argtypes = [dp, dp, dp, dp, ll, ctypes.c_int, ll, lp, dp, dp, dp]
            self.lib.rollout_metrics.restype = ctypes.c_int
            self.n_acc = int(self.lib.rollout_acc_size())
        self.streams = hasattr(self.lib, "rollout_stream")
        self.gaussian = self.streams and bool(self.lib.rollout_gaussian())
        if self.streams:
            vp = ctypes.c_void_p
            self.lib.rollout_stream.argtypes = [dp, dp, ll, ll, vp, vp, vp, dp, dp, vp, vp, ll]
            self.lib.rollout_stream.restype = ctypes.c_int

    def __call__(self, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the lanes: x0 (n_state, B), U (steps, n_u, B) → x_end (n_state, B), Y (steps, n_out, B)."""
        dp = self._ct.POINTER(self._ct.c_double)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        U = np.ascontiguousarray(U, dtype=float).reshape(-1, self.n_u, B)
        x_end = np.empty((self.n_state, B))
        Y = np.empty((U.shape[0], self.n_out, B))
        status = self.lib.rollout(
            x0.ctypes.data_as(dp), U.ctypes.data_as(dp), x_end.ctypes.data_as(dp), Y.ctypes.data_as(dp), U.shape[0]
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end, Y

    def with_metrics(
        self,
        x0: np.ndarray,
        U: np.ndarray,
        acc: np.ndarray,
        k0: int,
        n_valid: np.ndarray,
        par: np.ndarray,
        store: bool,
        env: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`__call__`, every lane's metrics accumulated into ``acc`` (n_acc, B) in place.

        ``k0`` is the index of U's first row in the run, ``n_valid`` (B,) each lane's number of
        samples, ``par`` (N_PAR, B) each lane's parameters (:data:`~sensorless_ctrl.native.batched_c.PAR_ROWS`);
        ``env`` (rows, nv, B), if given, receives the max |e| over each envelope window; without
        ``store`` the outputs are not kept (Y is one row).
        """
        ct = self._ct
        dp, lp = ct.POINTER(ct.c_double), ct.POINTER(ct.c_longlong)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        U = np.ascontiguousarray(U, dtype=float).reshape(-1, self.n_u, B)
        x_end = np.empty((self.n_state, B))
        Y = np.empty((U.shape[0] if store else 1, self.n_out, B))
        n_valid = np.ascontiguousarray(n_valid, dtype=np.int64)
        par = np.ascontiguousarray(par, dtype=float)
        status = self.lib.rollout_metrics(
            x0.ctypes.data_as(dp),
            U.ctypes.data_as(dp),
            x_end.ctypes.data_as(dp),
            Y.ctypes.data_as(dp),
            U.shape[0],
            int(store),
            int(k0),
            n_valid.ctypes.data_as(lp),
            par.ctypes.data_as(dp),
            acc.ctypes.data_as(dp),
            None if env is None else env.ctypes.data_as(dp),
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end, Y

    def stream(
        self,
        x0: np.ndarray,
        k0: int,
        n_steps: int,
        lanes: tuple[np.ndarray, np.ndarray, np.ndarray],
        par: np.ndarray,
        acc: np.ndarray,
        env: np.ndarray | None = None,
        history: tuple[np.ndarray, int] | None = None,
    ) -> np.ndarray:
        """Advance the lanes ``n_steps`` samples from sample ``k0``, each sample's inputs made in C.

        ``lanes`` are the lanes' input arrays (P, I, F) of :func:`~sensorless_ctrl.engine.feed.lane_arrays`;
        the metrics accumulate into ``acc`` (as :meth:`with_metrics`); ``history`` (Y, every), if
        given, receives the outputs of the samples whose index is a multiple of ``every``. Returns x_end.
        """
        ct = self._ct
        dp = ct.POINTER(ct.c_double)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        x_end = np.empty((self.n_state, B))
        P, I_, F = lanes
        Y, every = history if history is not None else (None, 1)
        status = self.lib.rollout_stream(
            x0.ctypes.data_as(dp),
            x_end.ctypes.data_as(dp),
            int(k0),
            int(n_steps),
            P.ctypes.data,
            I_.ctypes.data,
            F.ctypes.data,
            np.ascontiguousarray(par, dtype=float).ctypes.data_as(dp),
            acc.ctypes.data_as(dp),
            None if env is None else env.ctypes.data,
            None if Y is None else Y.ctypes.data,
            int(every),
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end


@dataclass(frozen=True, eq=False)
class CompiledEngine:
    """A compiled rollout of B runs at once (B = :attr:`lanes`), any number of samples per call.

    Attributes:
        rollout: The library's rollout: (x0 (n_state, B), U (steps, n_u, B)) → (x_end, Y (steps, n_out, B)).
        n_state: Size of x.
        n_out: Size of one sample's outputs.
        layout: Offsets of the parts of x and of the outputs.
        lanes: B, the runs advanced together.
        library: The shared library.
        compile_s: Seconds spent generating and compiling (0 when it came from the cache).
    """

    rollout: _BatchedRollout
    n_state: int
    n_out: int
    layout: dict[str, tuple[int, int]]
    lanes: int
    library: Path
    compile_s: float


@dataclass(frozen=True)
class SampleParts:
    """One control sample as two CasADi functions, the law's part then the plant's.

    Attributes:
        law: (x, u) → (x_law_next, y_law, tau): the measurement, the observer and the controller;
            ``x_law_next`` is the observer's and the controller's next state (``layout["x.law"]``),
            ``y_law`` the outputs ``layout["y.law"]``, ``tau`` the commanded torque.
        plant: (x_plant, u, tau) → (x_plant_next, y_plant): saturation, then ``m`` RK4 steps;
            ``x_plant`` is (q, v, the link inertias), the first rows of every law's state, and
            ``y_plant`` (q, v, applied τ, e = qd ⊖ q, the tool at q and at qd) the first rows of
            its outputs, so that one compiled plant serves every law.
        layout: Offsets of the parts of x, u and of the outputs.
    """

    law: ca.Function
    plant: ca.Function
    layout: dict[str, tuple[int, int]]


def build_sample_parts(plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int) -> SampleParts:
    """The sample function of :func:`build_sample_function` in its two parts (see :class:`SampleParts`).

    The state x is (q, v, the plant's link inertias, observer state, controller state); the
    inertias (:func:`~sensorless_ctrl.symbolic.dynamics.model_inertias`) are carried unchanged,
    so that one compiled function serves every mass perturbation of the plant.

    Raises:
        NotCompilableError: A part's code does not run on CasADi symbols.
    """
    from sensorless_ctrl.symbolic.backend import CasadiBackend
    from sensorless_ctrl.symbolic.trace import trace_controller, trace_observer

    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    obs, ctl = trace_observer(observer), trace_controller(controller)
    n_o, n_c, n_p = obs.n_state, ctl.n_state, 10 * nv
    n_plant = nq + nv + n_p
    first, t = ca.SX.sym("first"), ca.SX.sym("t")
    noise_q, noise_v = ca.SX.sym("noise_q", nv), ca.SX.sym("noise_v", nv)
    qd, dqd, ddqd = ca.SX.sym("qd", nq), ca.SX.sym("dqd", nv), ca.SX.sym("ddqd", nv)
    payload = ca.SX.sym("payload", m)
    tau_d = ca.SX.sym("tau_d", (2 * m + 1) * nv)
    u = ca.vertcat(first, t, noise_q, noise_v, qd, dqd, ddqd, payload, tau_d)

    # The law: measurement, observer, controller.
    x = ca.SX.sym("x", n_plant + n_o + n_c)
    q, v = x[:nq], x[nq : nq + nv]
    o_state, c_state = x[n_plant : n_plant + n_o], x[n_plant + n_o :]
    law_ops = CasadiBackend(robot, payload=True)
    sensor = "velocity_sensor" in observer.reads
    y, yv = plant.measure(law_ops, q, v, noise_q, noise_v if sensor else None)
    given = {"y": y, "y_v": yv, "q": q, "v": v}
    args = {name: given[name] for name in obs.start.name_in()}
    start = obs.start.call(args)
    update = obs.step.call({**args, "state": o_state})
    o_next = ca.if_else(first, start["state"], update["state_next"]) if n_o else ca.SX.zeros(0)
    qh = ca.if_else(first, start["q_hat"], update["q_hat"])
    vh = ca.if_else(first, start["v_hat"], update["v_hat"])
    c_before = ca.if_else(first, ctl.start(qh, vh), c_state) if n_c else ca.SX.zeros(0)
    c_next, tau_cmd = ctl.step(c_before, t, qh, vh, qd, dqd, ddqd)
    e_hat_q = law_ops.difference(qh, q)  # q ⊖ q̂, for the metrics the rollout accumulates
    law = ca.Function(
        "law",
        [x, u],
        [ca.vertcat(o_next, c_next), ca.vertcat(y, qh, vh, e_hat_q, c_before), tau_cmd],
        ["x", "u"],
        ["x_law_next", "y_law", "tau"],
    )

    plant_fn = build_plant_part(plant, h_s, m)
    n_yp = nq + 3 * nv + 6
    n_y = n_yp + 2 * nq + 2 * nv + n_c
    layout = {
        "x": (0, n_plant + n_o + n_c),
        "x.plant": (0, n_plant),
        "x.q": (0, nq),
        "x.v": (nq, nq + nv),
        "x.plant_inertias": (nq + nv, n_plant),
        "x.law": (n_plant, n_plant + n_o + n_c),
        "x.observer": (n_plant, n_plant + n_o),
        "x.controller": (n_plant + n_o, n_plant + n_o + n_c),
        "y": (0, n_y),
        "y.plant": (0, n_yp),
        "y.q": (0, nq),
        "y.v": (nq, nq + nv),
        "y.tau": (nq + nv, nq + 2 * nv),
        "y.e": (nq + 2 * nv, nq + 3 * nv),
        "y.p": (nq + 3 * nv, nq + 3 * nv + 3),
        "y.pd": (nq + 3 * nv + 3, n_yp),
        "y.law": (n_yp, n_y),
        "y.y": (n_yp, n_yp + nq),
        "y.q_hat": (n_yp + nq, n_yp + 2 * nq),
        "y.v_hat": (n_yp + 2 * nq, n_yp + 2 * nq + nv),
        "y.e_hat_q": (n_yp + 2 * nq + nv, n_yp + 2 * nq + 2 * nv),
        "y.c": (n_yp + 2 * nq + 2 * nv, n_y),
        "u": (0, u.size1()),
        **u_layout(nq, nv, m),
    }
    return SampleParts(law, plant_fn, layout)


def build_sample_function(
    plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int
) -> tuple[ca.Function, dict[str, tuple[int, int]]]:
    """The CasADi function of one control sample: (x, u) → (x_next, outputs), and its layout.

    The state x is (q, v, the plant's link inertias, observer state, controller state); the
    inertias (:func:`~sensorless_ctrl.symbolic.dynamics.model_inertias`) are carried unchanged,
    so that one compiled function serves every mass perturbation of the plant.

    It is the Python engine's sample (:func:`sensorless_ctrl.simulate.sample_function`) traced
    on the CasADi backend: the plant's :meth:`~sensorless_ctrl.plant.Plant.measure`,
    :meth:`~sensorless_ctrl.plant.Plant.applied_torque` and :meth:`~sensorless_ctrl.plant.Plant.rk4`,
    the observer's and the controller's own methods. It is :func:`build_sample_parts`' two
    functions in one; the compiled engine compiles them apart (the plant once for every law).

    Raises:
        NotCompilableError: A part's code does not run on CasADi symbols.
    """
    parts = build_sample_parts(plant, observer, controller, h_s, m)
    layout = parts.layout
    x = ca.SX.sym("x", layout["x"][1])
    u = ca.SX.sym("u", layout["u"][1])
    x_law, y_law, tau = parts.law(x, u)
    x_plant, y_plant = parts.plant(x[: layout["x.plant"][1]], u, tau)
    fn = ca.Function(
        "sample", [x, u], [ca.vertcat(x_plant, x_law), ca.vertcat(y_plant, y_law)], ["x", "u"], ["x_next", "out"]
    )
    return fn, layout


def law_signature(part: Observer | Controller) -> dict[str, Any]:
    """What a compiled law depends on: its class and code, and its parameters.

    The code is that of every method of the class and its bases up to the contract (so that
    editing a user's law, or defining two laws under one name, never reuses a stale library);
    the parameters are the instance's numbers, arrays, strings and tuples of them. A module-level
    function that a method calls is not part of it: after editing one, clear the cache
    (:func:`cache_dir`) or give the law a parameter that changes.
    """
    code = code_signature(type(part), skip=(Observer, Controller))
    params = {}
    for name, value in sorted(vars(part).items()):
        if isinstance(value, np.ndarray):
            params[name] = value.tolist()
        elif isinstance(value, bool | int | float | str | tuple | list) or value is None:
            params[name] = value
    return {"describe": part.describe(), "code": code, "params": params}


def _key(plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int, lanes: int) -> str:
    return signature_hash(
        {
            **build_signature(lanes),
            "plant": plant_signature(plant),
            "observer": law_signature(observer),
            "controller": law_signature(controller),
            "controller_model": model_signature(controller.model),
            "observer_model": model_signature(observer.robot),
            "saturate_ctrl": controller.saturate,
            "dt": [h_s, m, observer.dt_s],
            "npyrandom": _npyrandom(),
        }
    )


@functools.lru_cache(maxsize=1)
def _npyrandom() -> bool:
    from sensorless_ctrl.native.batched_c import npyrandom_library

    return npyrandom_library() is not None


def library_key(plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int) -> str:
    """Runs with the same key share one compiled library (and so can be batched together)."""
    return _key(plant, observer, controller, h_s, m, 1)


#: Libraries already loaded by this process, by cache folder (a sweep's worker loads each once).
_LOADED: dict[str, CompiledEngine] = {}

#: Lane counts a library may have (vector widths); a batch is padded up to the next one.
LANES = (1, 2, 4, 8)


def preferred_lanes() -> int:
    """The lane count that batches use by default: one vector register of doubles of the target ISA.

    Measured by ``benchmarks/bench_compile.py`` on an AVX2 machine (4 doubles per register):
    4 lanes ran at 1.4 µs per run-step and compiled in 3.2 s, 8 lanes at 2.0-2.3 µs and 6.6 s (a
    vector of two registers spills). AVX-512 gives 8, AVX2 4, anything else (SSE, NEON) 2.
    """
    from sensorless_ctrl.native.batched_c import target_isa

    isa = target_isa()
    if isa == "native":
        flags = _cpu_flags()
        return 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    return {"x86-64-v4": 8, "x86-64-v3": 4}.get(isa, 2)


@functools.lru_cache(maxsize=1)
def _cpu_flags() -> frozenset[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def get_engine(
    plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int, lanes: int = 1
) -> CompiledEngine:
    """The compiled rollout of ``lanes`` runs at once for these parts, from the cache or freshly compiled.

    Runs that share a library differ only in what is an input: the reference, the noise, the
    disturbance, the payload and the plant's link inertias.
    """
    if lanes not in LANES:
        raise InvalidParameterError("lanes", lanes, f"one of {', '.join(map(str, LANES))}")
    key = _key(plant, observer, controller, h_s, m, lanes)
    folder = cache_dir() / key
    loaded = _LOADED.get(str(folder))
    if loaded is not None and loaded.library.is_file():
        return loaded
    stored = _load_stored(folder, lanes)
    if stored is not None:
        return stored
    folder.parent.mkdir(parents=True, exist_ok=True)
    # Processes that want the same library at once (a sweep's workers on a cold cache, the test
    # suite's workers) compile it once: the others wait for the first and load what it wrote.
    with exclusive(folder.with_name(folder.name + ".lock")):
        stored = _load_stored(folder, lanes)
        if stored is not None:
            return stored
        return _compile_engine(plant, observer, controller, h_s, m, lanes, folder)


def _load_stored(folder: Path, lanes: int) -> CompiledEngine | None:
    """The library compiled into ``folder`` before (by any process), or None."""
    library, meta_file = folder / "librollout.so", folder / "meta.json"
    if not (library.is_file() and meta_file.is_file()):
        return None
    meta = json.loads(meta_file.read_text())
    layout = {k: tuple(v) for k, v in meta["layout"].items()}
    engine = CompiledEngine(_BatchedRollout(library), meta["n_state"], meta["n_out"], layout, lanes, library, 0.0)
    _LOADED[str(folder)] = engine
    return engine


def _compile_engine(
    plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int, lanes: int, folder: Path
) -> CompiledEngine:
    """Generate and compile the rollout into ``folder`` (see :func:`get_engine`).

    The plant's part (:class:`SampleParts`) is compiled once per plant, steps and lane count, and
    its objects kept in the cache (``plant-<key>``): a new law compiles only its own part and the
    loop, and links the plant's objects in.
    """
    import time

    from sensorless_ctrl.native.batched_c import compile_flags, engine_sources, npyrandom_library, plant_sources

    start = time.perf_counter()
    parts = build_sample_parts(plant, observer, controller, h_s, m)
    cores = os.cpu_count() or 1
    npyrandom = npyrandom_library()
    sources = engine_sources(parts.law, parts.plant, lanes, 1 + cores, parts.layout, npyrandom=npyrandom is not None)
    remove_dead_folders(folder.parent, f"{folder.name}.part-")  # builds of processes killed while compiling
    plant_folder = folder.with_name(f"plant-{plant_key(plant, h_s, m, lanes)}")
    tmp = folder.with_name(folder.name + f".part-{os.getpid()}")
    flags = compile_flags(lanes)
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        files = []
        for i, source in enumerate(sources):
            files.append(tmp / ("rollout.c" if i == 0 else f"rollout_law{i}.c"))
            files[-1].write_text(source, encoding="utf-8")
        stored = plant_objects(plant_folder)
        if stored is None:  # the first law on this plant compiles the plant's part too, beside its own
            with exclusive(plant_folder.with_name(plant_folder.name + ".lock")):
                stored = plant_objects(plant_folder)  # another process may have compiled it meanwhile
                if stored is None:
                    plant_files = []
                    for i, source in enumerate(plant_sources(parts.plant, lanes, cores)):
                        plant_files.append(tmp / f"plant{i}.c")
                        plant_files[-1].write_text(source, encoding="utf-8")
                    compile_and_link(files, plant_files, None, tmp / "librollout.so", flags, controller, npyrandom)
                    store_plant(plant_folder, plant_files)
        if stored is not None:
            compile_and_link(files, [], stored, tmp / "librollout.so", flags, controller, npyrandom)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    library = folder / "librollout.so"
    folder.mkdir(parents=True, exist_ok=True)  # only once there is a library to put in it
    (tmp / "librollout.so").replace(library)
    layout = parts.layout
    n_state, n_out = layout["x"][1], layout["y"][1]
    meta = {"n_state": n_state, "n_u": layout["u"][1], "n_out": n_out, "layout": layout}
    (tmp / "meta.json").write_text(json.dumps(meta))
    for f in files:  # the sources stay beside the library, to read
        f.replace(folder / f.name)
        f.with_suffix(".o").unlink(missing_ok=True)
    (tmp / "meta.json").replace(folder / "meta.json")
    shutil.rmtree(tmp, ignore_errors=True)
    engine = CompiledEngine(
        _BatchedRollout(library), n_state, n_out, layout, lanes, library, time.perf_counter() - start
    )
    _LOADED[str(folder)] = dataclasses.replace(engine, compile_s=0.0)  # later calls find it compiled
    return engine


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


def _timed(runs: Sequence[Run], h_s: float | None, Ts_s: float | None) -> tuple[list[Run], float]:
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
    runs, h_s = _timed(runs, h_s, Ts_s)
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
    return preps, _engine_for(runs, runs[0].h_s, preps[0].m, lanes)


def _engine_for(runs: Sequence[Run], h_s: float, m: int, lanes: int | None) -> CompiledEngine:
    """The one library the runs share at ``lanes`` (default: as many as fit a register).

    Raises:
        InvalidParameterError: The runs do not share one library.
    """
    if len({_key(r.plant, r.observer, r.controller, h_s, m, 1) for r in runs}) > 1:
        raise InvalidParameterError(
            "runs", f"{len(runs)} runs", "runs that differ only in inputs (one compiled library); group them first"
        )
    if lanes is None:
        lanes = next(b for b in LANES if b >= min(len(runs), preferred_lanes()))
    first = runs[0]
    return get_engine(first.plant, first.observer, first.controller, h_s, m, lanes)


def _initial_states(engine: CompiledEngine, runs: Sequence[Run], preps: Sequence[PreparedRun | RunPlan]) -> np.ndarray:
    """x0 of each lane, (n_state, B): its initial q and v, its plant's link inertias (the rest zero)."""
    robot = runs[0].plant.robot
    nq, nv = robot.nq, robot.nv
    x = np.zeros((engine.n_state, engine.lanes))
    a, b = engine.layout["x.plant_inertias"]
    for i, (run, prep) in enumerate(zip(runs, preps)):
        x[:nq, i], x[nq : nq + nv, i] = prep.q0, prep.v0
        x[a:b, i] = model_inertias(run.plant.robot.with_payload(0.0))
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
    x = _initial_states(engine, runs, preps)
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


@dataclass(frozen=True)
class StreamedRun:
    """What :func:`streamed_runs_batch` accumulates for one run.

    Attributes:
        metrics: Its :class:`~sensorless_ctrl.metrics.Metrics`.
        convergence_by_band: Band [rad] → the convergence time per joint at that band [s] (nan: never).
        held_peak: max |e| over the joints and the samples from ``held_from_s`` on [rad] (None: none).
        envelope: max |e| over each envelope window, (windows + 1, nv), the first row |e| at t = 0
            (None without windows).
        envelope_t: The time of each envelope row: t = 0, then each window's last sample [s].
        qd0: The reference configuration at t = 0.
        history: With ``history_every`` = N, the outputs at samples 0, N, 2N, … (the histories'
            rows that :meth:`~sensorless_ctrl.simulate.SimulationResult.decimated` keeps): ``t_s``
            and the sample function's outputs by name (``q``, ``v``, ``tau``, ``y``, ``q_hat``,
            ``v_hat``, ``e``, ``p``, ``pd``, …; see its layout); None without.
    """

    metrics: Metrics
    convergence_by_band: dict[float, list[float]]
    held_peak: float | None
    envelope: np.ndarray | None
    envelope_t: np.ndarray | None
    qd0: np.ndarray
    history: dict[str, np.ndarray] | None = None


def streamed_metrics_batch(
    runs: Sequence[Run],
    scoring: Sequence[tuple[float, float]],
    *,
    h_s: float | None = None,
    Ts_s: float | None = None,
    velocity_bound: float = 1e3,
    chunk: int = 10_000,
    lanes: int | None = None,
) -> list[Metrics | SimulationDivergedError]:
    """The runs' metrics, accumulated inside the compiled rollout: no history is kept.

    The same runs as :func:`simulate_compiled_batch`, scored each as
    :func:`~sensorless_ctrl.metrics.compute_metrics` scores its result (with the robot: the
    tool-position metrics too), but the metrics are summed in the generated C as the loop runs
    (:func:`~sensorless_ctrl.native.batched_c.acc_offsets`), so a run's outputs never leave the
    library: its memory is that of its inputs. A divergence (a speed above the bound, or a
    non-finite output) is detected there too, with its time and joint (the error's ``joint``).

    Args:
        runs: The runs (sharing one library).
        scoring: Per run, (band [rad], t_settle [s]) as :func:`compute_metrics` takes them.
        h_s: RK4 step [s] of every run (default: the runs' own, which must agree).
        Ts_s: Sample time [s] of every run (default: the runs' own).
        velocity_bound: A joint speed above this [rad/s] (or a non-finite output) stops a run.
        chunk: Samples per call of the rollout.
        lanes: Runs advanced together (as for :func:`simulate_compiled_batch`).

    Returns:
        Per run, its :class:`~sensorless_ctrl.metrics.Metrics`, or the
        :class:`SimulationDivergedError` it met (without a partial result).
    """
    outs = streamed_runs_batch(
        runs, scoring, h_s=h_s, Ts_s=Ts_s, velocity_bound=velocity_bound, chunk=chunk, lanes=lanes
    )
    return [o.metrics if isinstance(o, StreamedRun) else o for o in outs]


def streamed_runs_batch(
    runs: Sequence[Run],
    scoring: Sequence[tuple[float, float]],
    *,
    bands: Sequence[float] = (),
    held_from_s: float = float("inf"),
    envelope_s: float = 0.0,
    h_s: float | None = None,
    Ts_s: float | None = None,
    velocity_bound: float = 1e3,
    chunk: int = 10_000,
    lanes: int | None = None,
    history_every: int = 0,
) -> list[StreamedRun | SimulationDivergedError]:
    """:func:`streamed_metrics_batch`, with more accumulated per run (see :class:`StreamedRun`).

    Args:
        runs: The runs (sharing one library).
        scoring: Per run, (band [rad], t_settle [s]).
        bands: More bands [rad] (at most :data:`~sensorless_ctrl.native.batched_c.MAX_BANDS`) to
            give the convergence time at, as :func:`~sensorless_ctrl.metrics.convergence_time`.
        held_from_s: Start of the window of :attr:`StreamedRun.held_peak` [s].
        envelope_s: Length of the envelope's windows [s] (0: no envelope); a window is
            ``round(envelope_s / Ts)`` samples, from the second sample on, whole windows only.
        h_s: RK4 step [s] of every run (default: the runs' own, which must agree).
        Ts_s: Sample time [s] of every run (default: the runs' own).
        velocity_bound: A joint speed above this [rad/s] (or a non-finite output) stops a run.
        chunk: Samples per call of the rollout.
        lanes: Runs advanced together (as for :func:`simulate_compiled_batch`).
        history_every: Keep the outputs of every N-th sample (0: none), :attr:`StreamedRun.history`;
            a run's memory is then that of its kept samples.
    """
    from sensorless_ctrl.native.batched_c import MAX_BANDS, N_PAR, PAR_ROWS, acc_offsets

    runs = list(runs)
    if len(scoring) != len(runs):
        raise InvalidParameterError("scoring", len(scoring), f"one (band, t_settle) per run ({len(runs)})")
    if len(bands) > MAX_BANDS:
        raise InvalidParameterError("bands", list(bands), f"at most {MAX_BANDS} bands")
    every = history_every
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 0:
        raise InvalidParameterError("history_every", every, "a whole number of samples >= 0 (0: no history)")
    every = int(every)
    if not runs:
        return []
    from sensorless_ctrl.engine.feed import LaneFeed, lane_arrays, supported

    runs, h_s = _timed(runs, h_s, Ts_s)
    plans = [plan_run(r) for r in runs]
    engine = _engine_for(runs, h_s, plans[0].m, lanes)
    lanes = engine.lanes
    rollout = engine.rollout
    if not rollout.n_acc:
        raise NotCompilableError(runs[0].controller, "this compiled library has no streamed metrics")
    robot = runs[0].plant.robot
    nv = robot.nv
    off = acc_offsets(nv)
    if rollout.n_acc != max(b for _, b in off.values()):  # a library of another layout: the key missed it
        raise NotCompilableError(runs[0].controller, "the compiled library's accumulators are of another version")
    row = {name: i for i, name in enumerate(PAR_ROWS)}
    out: list[StreamedRun | SimulationDivergedError] = []
    chunk = max(1, int(chunk))
    for g in range(0, len(runs), lanes):
        group = list(range(g, min(g + lanes, len(runs))))
        members = group + [group[-1]] * (lanes - len(group))
        n_samples = np.array([plans[i].K + 1 for i in members], dtype=np.int64)
        total = int(n_samples.max())
        # Inputs made in C, fed a block at a time (engine.feed); runs whose inputs C does not make
        # (a noise or disturbance of one's own, many payload switches) are fed whole-run arrays.
        streams = rollout.streams and all(supported(runs[i].plant, plans[i], rollout.gaussian) for i in group)
        feeds: list[LaneFeed] = []
        made: dict[int, np.ndarray] = {}
        for lane, i in enumerate(members):
            r = runs[i]
            if streams:
                feeds.append(LaneFeed(r.plant, r.reference, plans[i], r.seed, h_s, draws=lane < len(group)))
            elif i not in made:
                prep = prepare_run(r)
                made[i] = sample_inputs(prep, r.plant, total)
        x = _initial_states(engine, [runs[i] for i in members], [plans[i] for i in members])
        par = np.zeros((N_PAR, lanes))
        steps = np.zeros(lanes, dtype=np.int64)
        for lane, i in enumerate(members):
            band, t_settle = scoring[i]
            plan = plans[i]
            par[row["band"], lane] = band
            par[row["start"], lane] = min(t_settle, plan.K * plan.Ts_s)
            par[row["vb2"], lane] = velocity_bound**2
            par[row["held_start"], lane] = held_from_s
            par[row["n_bands"], lane] = len(bands)
            if envelope_s > 0:
                steps[lane] = max(1, round(envelope_s / plan.Ts_s))
                par[row["env_step"], lane] = steps[lane]
                par[row["env_rows"], lane] = plan.K // steps[lane] + 1
            par[len(PAR_ROWS) : len(PAR_ROWS) + len(bands), lane] = bands
        env = None
        if envelope_s > 0:
            env = np.zeros((int(par[row["env_rows"]].max()), nv, lanes))
        acc = np.zeros((rollout.n_acc, lanes))
        acc[off["BAD_K"][0]] = -1.0
        kept: list[np.ndarray] = []  # the outputs of every `every`-th sample, chunk by chunk
        for c in range(0, total, chunk):
            n = min(chunk, total - c)
            if streams:
                for feed in feeds:
                    feed.block(c, c + chunk)
                Y = np.empty((-(-(c + n) // every) - -(-c // every), engine.n_out, lanes)) if every else None
                x = rollout.stream(x, c, n, lane_arrays(feeds), par, acc, env, None if Y is None else (Y, every))
                if Y is not None:
                    kept.append(Y)
            else:
                U = np.stack([made[i][c : c + n] for i in members], axis=2)
                x, Y = rollout.with_metrics(x, U, acc, c, n_samples, par, store=bool(every), env=env)
                if every:
                    kept.append(Y[(c + np.arange(n)) % every == 0])
        history = np.concatenate(kept) if kept else None
        for lane, i in enumerate(group):
            plan = plans[i]
            metrics = _streamed(acc[:, lane], off, plan, par[:, lane], scoring[i][0], velocity_bound)
            if isinstance(metrics, SimulationDivergedError):
                out.append(metrics)
                continue
            envelope = envelope_t = None
            if env is not None:
                n_rows, step = int(par[row["env_rows"], lane]), int(steps[lane])
                envelope = env[:n_rows, :, lane].copy()
                envelope_t = np.append(0.0, np.arange(step, 1 + (n_rows - 1) * step, step) * plan.Ts_s)
            run_out = _extras(acc[:, lane], off, plan, metrics, bands, nv, envelope, envelope_t)
            if history is not None:
                rows = plan.K // every + 1  # samples 0, every, ... up to the run's last
                run_out = dataclasses.replace(run_out, history=_history(history[:rows, :, lane], engine, plan, every))
            out.append(run_out)
    return out


def _history(Y: np.ndarray, engine: CompiledEngine, plan: RunPlan, every: int) -> dict[str, np.ndarray]:
    """The kept samples' outputs by name (the sample function's layout), and their times."""
    out = {"t_s": np.arange(0, plan.K + 1, every) * plan.Ts_s}
    for name, (a, b) in engine.layout.items():
        if name.startswith("y.") and name not in ("y.plant", "y.law"):
            out[name[2:]] = np.ascontiguousarray(Y[:, a:b])
    return out


def _extras(
    acc: np.ndarray,
    off: dict[str, tuple[int, int]],
    plan: RunPlan,
    metrics: Metrics,
    bands: Sequence[float],
    nv: int,
    envelope: np.ndarray | None,
    envelope_t: np.ndarray | None,
) -> StreamedRun:
    def slot(name: str) -> np.ndarray:
        a, b = off[name]
        return acc[a:b]

    t0 = 0.0
    by_band = {}
    for k, band in enumerate(bands):
        part = slice(k * nv, (k + 1) * nv)
        ever, last, conv = slot("BC_EVER")[part], slot("BC_OUT")[part], slot("BC_CONV")[part]
        by_band[float(band)] = np.where(ever == 0.0, t0, np.where(last != 0.0, np.nan, conv)).tolist()
    held = float(slot("K_HELD")[0]) if slot("N_HELD")[0] > 0 else None
    return StreamedRun(metrics, by_band, held, envelope, envelope_t, plan.qd0.copy())


def _streamed(
    acc: np.ndarray, off: dict[str, tuple[int, int]], plan: RunPlan, par: np.ndarray, band: float, bound: float
) -> Metrics | SimulationDivergedError:
    def slot(name: str) -> np.ndarray:
        a, b = off[name]
        return acc[a:b]

    if slot("BAD_K")[0] >= 0:
        k = int(slot("BAD_K")[0])
        j = int(slot("BAD_J")[0])
        # The history path's words; the joint (the fastest, or the first non-finite output) is an attribute.
        reason = (
            f"|v| = {slot('BAD_V')[0]:.3g} rad/s exceeds the bound {bound:g} rad/s"
            if slot("BAD_WHY")[0] == 1.0
            else "the state or the torque became non-finite"
        )
        error = SimulationDivergedError(min(k, plan.K) * plan.Ts_s, reason, None)
        error.joint = j  # type: ignore[attr-defined]  # the fastest joint, or the first bad output
        return error
    n = slot("N_AFTER")[0]
    start = float(par[1])
    conv = np.where(slot("EVER_OUT") == 0.0, 0.0, np.where(slot("OUT_LAST") != 0.0, np.nan, slot("CONV")))
    window_s = float(plan.K * plan.Ts_s - start)
    return Metrics(
        iae=slot("S_IAE").tolist(),
        ise=slot("S_ISE").tolist(),
        itae=slot("S_ITAE").tolist(),
        rms_after=np.sqrt(slot("R_E") / n).tolist(),
        peak_after=slot("K_E").tolist(),
        convergence_time_s=conv.tolist(),
        effort=slot("S_EFF").tolist(),
        tv_tau=slot("S_TV").tolist(),
        peak_tau=slot("K_TAU").tolist(),
        rms_est_q_after=np.sqrt(slot("R_EQ") / n).tolist(),
        rms_est_v_after=np.sqrt(slot("R_EV") / n).tolist(),
        peak_est_v_after=slot("K_EV").tolist(),
        band_rad=float(band),
        t_settle_s=start,
        window_s=window_s,
        window_ok=bool(window_s >= MIN_WINDOW_S and n >= MIN_WINDOW_SAMPLES),
        tool_iae_mm_s=float(slot("T_IAE")[0]),
        tool_rms_after_mm=float(np.sqrt(slot("T_R")[0] / n)),
        tool_peak_after_mm=float(slot("T_K")[0]),
    )
