"""One control sample traced into CasADi, its compiled library's key, and the cache of compiled libraries.

:func:`build_sample_parts` traces the law's part and the plant's part of a sample from the code
the Python engine runs; :func:`library_key` names the library they make (a hash of everything
it is built from); :func:`get_engine` loads it from the cache (``cache_dir()``), compiling it
once, under a lock, where it is not there yet, at one of :data:`LANES` widths.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.engine.rollout import BatchedRollout, CompiledEngine
from sensorless_ctrl.errors import (
    InvalidParameterError,
)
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

__all__ = [
    "LANES",
    "SampleParts",
    "build_sample_function",
    "build_sample_parts",
    "get_engine",
    "law_signature",
    "library_key",
    "preferred_lanes",
]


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
    n_plant = nq + nv + n_p + plant.drive_state_size  # the drive's state (a lag, a delay line) last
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
    xa = x[nq + nv + n_p : n_plant]  # the drive's state: a measurement delay line, if any
    q_seen = plant.measured_configuration(xa, q)
    y, yv = plant.measure(law_ops, q_seen, v, noise_q, noise_v if sensor else None)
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
        "x.plant_inertias": (nq + nv, nq + nv + n_p),
        "x.plant_drive": (nq + nv + n_p, n_plant),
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
    the parameters are the instance's numbers, arrays, strings and tuples of them. The module-level
    constants a method reads, and the code of its own module's functions it calls, are part of the
    code (:func:`~sensorless_ctrl.native.plant_part.code_signature`); a function of another module
    is not: after editing one, clear the cache (:func:`cache_dir`).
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
    engine = CompiledEngine(BatchedRollout(library), meta["n_state"], meta["n_out"], layout, lanes, library, 0.0)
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
        BatchedRollout(library), n_state, n_out, layout, lanes, library, time.perf_counter() - start
    )
    _LOADED[str(folder)] = dataclasses.replace(engine, compile_s=0.0)  # later calls find it compiled
    return engine
