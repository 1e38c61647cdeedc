"""The compiled closed-loop engine: one control sample as a CasADi function, rolled out and compiled to C.

One sample of the loop (measurement, observer, controller, saturation, then ``m`` RK4 steps
of the plant with the payload and the disturbance as inputs) is a CasADi function of the
state x = (q, v, observer state, controller state) and of the sample's inputs (noise,
reference, payload per step, disturbance on the half-step grid). ``mapaccum`` rolls it out
over a chunk of samples; the chunk is generated as C, compiled with the system compiler and
cached on disk by a hash of everything it was built from, so the second run does not
compile again. A run is a few calls of the chunk (one per ``chunk`` samples, 10 000 by
default; set ``chunk`` to the number of samples for a single call), with the divergence
check and the progress report between calls.

The time-varying inputs are those of :func:`sensorless_ctrl.simulate.prepare_run`, the same
arrays as the Python engine, drawn from the same seeded generators.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import InvalidParameterError, SimulationDivergedError
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.simulate import SimulationResult, _assemble, prepare_run

__all__ = ["COMPILED_CONTROLLERS", "COMPILED_OBSERVERS", "CompiledEngine", "cache_dir", "simulate_compiled"]

#: Observers the compiled engine supports.
COMPILED_OBSERVERS = ("levant", "velocity_sensor", "true_state", "finite_difference")
#: Controllers the compiled engine supports.
COMPILED_CONTROLLERS = ("super_twisting", "do_ctc", "computed_torque", "pd_gravity")

_VERSION = "2"


def cache_dir() -> Path:
    """Where compiled engines are kept (``$SENSORLESS_CTRL_CACHE`` or ``~/.cache/sensorless_ctrl``)."""
    root = os.environ.get("SENSORLESS_CTRL_CACHE") or Path.home() / ".cache" / "sensorless_ctrl"
    return Path(root) / "engines"


def _model_signature(robot: Robot) -> dict[str, Any]:
    model = robot.model
    return {
        "name": robot.name,
        "tool": robot.tool_frame,
        "joints": [model.joints[j].shortname() for j in range(1, model.njoints)],
        "parents": list(model.parents),
        "placements": [
            np.asarray(model.jointPlacements[j].homogeneous).round(15).tolist() for j in range(model.njoints)
        ],
        "inertias": [
            np.asarray(model.inertias[j].toDynamicParameters()).round(15).tolist() for j in range(model.njoints)
        ],
        "gravity": np.asarray(model.gravity.linear).tolist(),
        "frame": np.asarray(model.frames[robot.tool_frame_id].placement.homogeneous).tolist(),
        "effort": robot.effort_limit.tolist(),
    }


class _CRollout:
    """Calls the generated C rollout directly through ctypes, on numpy buffers (no copies)."""

    def __init__(self, library: Path, n_state: int, n_u: int, n_out: int, chunk: int) -> None:
        import ctypes

        self._ct = ctypes
        self.lib = ctypes.CDLL(str(library))
        ll = ctypes.c_longlong
        sizes = [ll(), ll(), ll(), ll()]
        self.lib.rollout_work(*(ctypes.byref(x) for x in sizes))
        n_arg, n_res, n_iw, n_w = (int(x.value) for x in sizes)
        self._arg = (ctypes.POINTER(ctypes.c_double) * max(n_arg, 2))()
        self._res = (ctypes.POINTER(ctypes.c_double) * max(n_res, 2))()
        self._iw = (ll * max(n_iw, 1))()
        self._w = np.zeros(max(n_w, 1))
        self.n_state, self.n_u, self.n_out, self.chunk = n_state, n_u, n_out, chunk
        self.lib.rollout.restype = ctypes.c_int
        self.lib.rollout_checkout.restype = ctypes.c_int
        self._mem = self.lib.rollout_checkout()

    def __call__(self, x0: np.ndarray, U_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run a chunk: x0 (n_state,), U_rows (chunk, n_u) C-contiguous → x_end, Y_rows (chunk, n_out)."""
        ct = self._ct
        dp = ct.POINTER(ct.c_double)
        x0 = np.ascontiguousarray(x0, dtype=float)
        U_rows = np.ascontiguousarray(U_rows, dtype=float)
        x_end = np.empty(self.n_state)
        Y = np.empty((self.chunk, self.n_out))
        self._arg[0] = x0.ctypes.data_as(dp)
        self._arg[1] = U_rows.ctypes.data_as(dp)
        self._res[0] = x_end.ctypes.data_as(dp)
        self._res[1] = Y.ctypes.data_as(dp)
        status = self.lib.rollout(self._arg, self._res, self._iw, self._w.ctypes.data_as(dp), self._mem)
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end, Y


@dataclass(frozen=True, eq=False)
class CompiledEngine:
    """A compiled rollout of ``chunk`` control samples.

    Attributes:
        rollout: The CasADi function (loaded from the compiled library): (x0, U) → (X, Y).
        n_state: Size of x.
        n_out: Size of one sample's outputs.
        layout: Offsets of the parts of x and of the outputs.
        chunk: Samples per call.
        library: The shared library.
        compile_s: Seconds spent generating and compiling (0 when it came from the cache).
    """

    rollout: _CRollout
    n_state: int
    n_out: int
    layout: dict[str, tuple[int, int]]
    chunk: int
    library: Path
    compile_s: float


def _observer_parts(observer: Observer, robot: Robot):
    """Symbolic (start, update) of a supported observer; each returns (state, q_hat, v_hat)."""
    from sensorless_ctrl.symbolic.laws import levant_step, sym_difference

    name = observer.registered_name
    nq, nv = robot.nq, robot.nv
    if name == "levant":
        step = levant_step(observer)  # type: ignore[arg-type]

        def start(y, yv, q, v):
            return ca.vertcat(y, ca.SX.zeros(nv)), y, ca.SX.zeros(nv)

        def update(state, y, yv, q, v):
            z0n, z1n = step(state[:nq], state[nq:], y)
            return ca.vertcat(z0n, z1n), z0n, z1n

        return nq + nv, start, update
    if name == "velocity_sensor":
        return 0, (lambda y, yv, q, v: (ca.SX.zeros(0), y, yv)), (lambda s, y, yv, q, v: (s, y, yv))
    if name == "true_state":
        return 0, (lambda y, yv, q, v: (ca.SX.zeros(0), q, v)), (lambda s, y, yv, q, v: (s, q, v))
    if name == "finite_difference":
        ts = observer.dt_s

        def fd_update(s, y, yv, q, v):
            return y, y, sym_difference(robot, s, y) / ts

        return nq, (lambda y, yv, q, v: (y, y, ca.SX.zeros(nv))), fd_update
    raise InvalidParameterError(
        "observer", name, f"one of {', '.join(COMPILED_OBSERVERS)} for the compiled engine", "use engine = 'python'"
    )


def _controller_parts(controller: Controller):
    """Symbolic (size, init, update) of a supported controller; update returns (state, tau)."""
    from sensorless_ctrl.symbolic.dynamics import build_dynamics
    from sensorless_ctrl.symbolic.laws import do_ctc_step, super_twisting_step, sym_difference

    name = controller.registered_name
    robot = controller.model
    nv = robot.nv
    if name == "super_twisting":
        step = super_twisting_step(controller)  # type: ignore[arg-type]
        return nv, (lambda qh, vh: ca.SX.zeros(nv)), (lambda s, qh, vh, qd, dqd, ddqd: step(s, qh, vh, qd, dqd, ddqd))
    if name == "do_ctc":
        step = do_ctc_step(controller)  # type: ignore[arg-type]
        K = ca.DM(controller.K)  # type: ignore[attr-defined]

        def do_update(s, qh, vh, qd, dqd, ddqd):
            z_next, tau, _ = step(s, qh, vh, qd, dqd, ddqd)
            return z_next, tau

        return nv, (lambda qh, vh: -K * vh), do_update
    dyn = build_dynamics(robot)
    kp, kd = ca.DM(controller.kp), ca.DM(controller.kd)  # type: ignore[attr-defined]
    lim = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, 1e300)

    def clip(tau: ca.SX) -> ca.SX:
        return ca.fmin(ca.fmax(tau, -ca.DM(lim)), ca.DM(lim)) if controller.saturate else tau

    if name == "computed_torque":

        def ct_update(s, qh, vh, qd, dqd, ddqd):
            a = ddqd + kd * (dqd - vh) + kp * sym_difference(robot, qh, qd)
            return s, clip(dyn["rnea"](qh, vh, a))

        return 0, (lambda qh, vh: ca.SX.zeros(0)), ct_update
    if name == "pd_gravity":

        def pd_update(s, qh, vh, qd, dqd, ddqd):
            return s, clip(kp * sym_difference(robot, qh, qd) + kd * (dqd - vh) + dyn["gravity"](qh))

        return 0, (lambda qh, vh: ca.SX.zeros(0)), pd_update
    raise InvalidParameterError(
        "controller", name, f"one of {', '.join(COMPILED_CONTROLLERS)} for the compiled engine", "use engine = 'python'"
    )


def build_sample_function(plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int):
    """The CasADi function of one control sample: (x, u) → (x_next, outputs), and its layout."""
    from sensorless_ctrl.symbolic.dynamics import build_dynamics
    from sensorless_ctrl.symbolic.laws import sym_difference, sym_integrate

    robot = plant.robot.with_payload(0.0)
    nq, nv = robot.nq, robot.nv
    n_o, obs_start, obs_update = _observer_parts(observer, robot)
    n_c, ctl_init, ctl_update = _controller_parts(controller)
    aba = build_dynamics(robot, payload_input=True)["aba"]
    x = ca.SX.sym("x", nq + nv + n_o + n_c)
    q, v = x[:nq], x[nq : nq + nv]
    o_state, c_state = x[nq + nv : nq + nv + n_o], x[nq + nv + n_o :]
    first = ca.SX.sym("first")
    noise_q, noise_v = ca.SX.sym("noise_q", nv), ca.SX.sym("noise_v", nv)
    qd, dqd, ddqd = ca.SX.sym("qd", nq), ca.SX.sym("dqd", nv), ca.SX.sym("ddqd", nv)
    payload = ca.SX.sym("payload", m)
    tau_d = ca.SX.sym("tau_d", (2 * m + 1) * nv)
    u = ca.vertcat(first, noise_q, noise_v, qd, dqd, ddqd, payload, tau_d)

    pos_noise, vel_noise = plant.position_noise, plant.velocity_noise

    def quantize(z: ca.SX, step: float) -> ca.SX:
        return z if step == 0 else ca.floor(z / step + 0.5) * step

    # Measurement, as the Python loop takes it.
    if robot.is_vector_space:
        y = quantize(q + noise_q, pos_noise.quantization)
    else:
        neutral = ca.DM(robot.from_coordinates(np.zeros(nv)))
        theta = sym_difference(robot, neutral, sym_integrate(robot, q, noise_q))
        y = sym_integrate(robot, neutral, quantize(theta, pos_noise.quantization))
    yv = quantize(v + noise_v, vel_noise.quantization)
    s0, qh0, vh0 = obs_start(y, yv, q, v)
    s1, qh1, vh1 = obs_update(o_state, y, yv, q, v)
    o_next = ca.if_else(first, s0, s1) if n_o else ca.SX.zeros(0)
    qh = ca.if_else(first, qh0, qh1)
    vh = ca.if_else(first, vh0, vh1)
    c_before = ca.if_else(first, ctl_init(qh, vh), c_state) if n_c else ca.SX.zeros(0)
    c_next, tau = ctl_update(c_before, qh, vh, qd, dqd, ddqd)
    if plant.saturate:
        lim = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, 1e300)
        tau = ca.fmin(ca.fmax(tau, -ca.DM(lim)), ca.DM(lim))

    friction = plant.friction
    fv, fc = friction.coefficients(nv) if friction is not None else (np.zeros(nv), np.zeros(nv))

    def acc(qs: ca.SX, vs: ca.SX, ui: ca.SX, pay: ca.SX) -> ca.SX:
        if friction is not None:
            ui = ui - (ca.DM(fv) * vs + ca.DM(fc) * ca.tanh(vs / friction.smoothing_rad_s))
        return aba(qs, vs, ui, pay)

    h, hh = h_s, 0.5 * h_s
    qk, vk = q, v
    for j in range(m):
        d = [tau_d[(2 * j + i) * nv : (2 * j + i + 1) * nv] for i in range(3)]
        u1, u2, u4 = tau - d[0], tau - d[1], tau - d[2]
        pay = payload[j]
        a1 = acc(qk, vk, u1, pay)
        v2 = vk + hh * a1
        a2 = acc(sym_integrate(robot, qk, hh * vk), v2, u2, pay)
        v3 = vk + hh * a2
        a3 = acc(sym_integrate(robot, qk, hh * v2), v3, u2, pay)
        v4 = vk + h * a3
        a4 = acc(sym_integrate(robot, qk, h * v3), v4, u4, pay)
        qk, vk = (
            sym_integrate(robot, qk, (h / 6.0) * (vk + 2.0 * (v2 + v3) + v4)),
            vk + (h / 6.0) * (a1 + 2.0 * (a2 + a3) + a4),
        )
    x_next = ca.vertcat(qk, vk, o_next, c_next)
    out = ca.vertcat(q, v, tau, y, qh, vh, c_before)
    layout = {
        "x.q": (0, nq),
        "x.v": (nq, nq + nv),
        "y.q": (0, nq),
        "y.v": (nq, nq + nv),
        "y.tau": (nq + nv, nq + 2 * nv),
        "y.y": (nq + 2 * nv, 2 * nq + 2 * nv),
        "y.q_hat": (2 * nq + 2 * nv, 3 * nq + 2 * nv),
        "y.v_hat": (3 * nq + 2 * nv, 3 * nq + 3 * nv),
        "y.c": (3 * nq + 3 * nv, 3 * nq + 3 * nv + n_c),
        "u": (0, u.size1()),
    }
    fn = ca.Function("sample", [x, u], [x_next, out], ["x", "u"], ["x_next", "out"])
    return fn, layout


def _cpu_signature() -> str:
    """The machine the library is compiled for (it is built with -march=native)."""
    import platform

    text = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    text += line
                if line.startswith("flags"):
                    break
    except OSError:
        pass
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _key(plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int, chunk: int) -> str:
    plant_sig = {
        "model": _model_signature(plant.robot.with_payload(0.0)),
        "saturate": plant.saturate,
        "friction": None
        if plant.friction is None
        else [np.asarray(c).tolist() for c in plant.friction.coefficients(plant.robot.nv)]
        + [plant.friction.smoothing_rad_s],
        "quant": [plant.position_noise.quantization, plant.velocity_noise.quantization],
    }
    sig = {
        "version": _VERSION,
        "casadi": ca.__version__,
        "plant": plant_sig,
        "observer": observer.describe(),
        "controller": controller.describe(),
        "controller_model": _model_signature(controller.model),
        "saturate_ctrl": controller.saturate,
        "dt": [h_s, m, observer.dt_s],
        "chunk": chunk,
        "cpu": _cpu_signature(),
    }
    return hashlib.sha256(json.dumps(sig, sort_keys=True, default=str).encode()).hexdigest()[:24]


def get_engine(
    plant: Plant, observer: Observer, controller: Controller, h_s: float, m: int, chunk: int
) -> CompiledEngine:
    """The compiled rollout for these parts, from the cache or freshly compiled."""
    import time

    from sensorless_ctrl.symbolic.export import compile_c

    key = _key(plant, observer, controller, h_s, m, chunk)
    folder = cache_dir() / key
    library = folder / "librollout.so"
    meta_file = folder / "meta.json"
    if library.is_file() and meta_file.is_file():
        meta = json.loads(meta_file.read_text())
        rollout = _CRollout(library, meta["n_state"], meta["n_u"], meta["n_out"], chunk)
        layout = {k: tuple(v) for k, v in meta["layout"].items()}
        return CompiledEngine(rollout, meta["n_state"], meta["n_out"], layout, chunk, library, 0.0)
    start = time.perf_counter()
    fn, layout = build_sample_function(plant, observer, controller, h_s, m)
    acc = fn.mapaccum("acc", chunk)
    x0, U = ca.MX.sym("x0", fn.size1_in(0)), ca.MX.sym("U", fn.size1_in(1), chunk)
    X, Y = acc(x0, U)
    rollout = ca.Function("rollout", [x0, U], [X[:, -1], Y], ["x0", "U"], ["x_end", "Y"])
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(folder.name + f".part-{os.getpid()}")
    tmp.mkdir(parents=True, exist_ok=True)
    cg = ca.CodeGenerator("rollout.c", {"with_header": False})
    cg.add(rollout)
    cg.generate(str(tmp) + os.sep)
    compile_c(tmp / "rollout.c", tmp / "librollout.so", optimize=("-O3", "-march=native"))
    (tmp / "librollout.so").replace(library)
    meta = {"n_state": fn.size1_in(0), "n_u": fn.size1_in(1), "n_out": fn.size1_out(1), "layout": layout}
    (tmp / "meta.json").write_text(json.dumps(meta))
    (tmp / "meta.json").replace(meta_file)
    (tmp / "rollout.c").replace(folder / "rollout.c")
    tmp.rmdir()
    compiled = _CRollout(library, meta["n_state"], meta["n_u"], meta["n_out"], chunk)
    return CompiledEngine(compiled, meta["n_state"], meta["n_out"], layout, chunk, library, time.perf_counter() - start)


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
    number of samples per call of the compiled rollout. The result's ``meta["compile_s"]``
    says how long the (first) compilation took.
    """
    prep = prepare_run(plant, observer, controller, reference, duration_s, h_s, Ts_s, q0, v0, seed)
    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    K, m = prep.K, prep.m
    chunk = max(1, min(int(chunk), K + 1))
    engine = get_engine(plant, observer, controller, h_s, m, chunk)
    n_samples = K + 1
    n_chunks = -(-n_samples // chunk)
    total = n_chunks * chunk
    # Inputs, one column per sample (padded to whole chunks).
    noise_v = prep.noise_v if prep.noise_v is not None else np.zeros((n_samples, nv))
    pay = prep.payload_per_step(plant.payload.masses_kg[0])
    pay = np.concatenate([pay, np.full(m, pay[-1] if pay.size else plant.payload.masses_kg[0])]).reshape(-1, m)
    idx = 2 * m * np.arange(n_samples)[:, None] + np.arange(2 * m + 1)[None, :]
    td = prep.tau_d_half[np.minimum(idx, len(prep.tau_d_half) - 1)].reshape(n_samples, -1)
    first = np.zeros((n_samples, 1))
    first[0] = 1.0
    parts = [first, prep.noise_q, noise_v, prep.ref.q, prep.ref.v, prep.ref.a, pay[:n_samples], td]
    U = np.empty((total, sum(p.shape[1] for p in parts)))
    col = 0
    for p in parts:
        U[:n_samples, col : col + p.shape[1]] = p
        col += p.shape[1]
    U[n_samples:] = U[n_samples - 1]  # padding to a whole chunk, never recorded
    U[n_samples:, 0] = 0.0
    x = np.zeros(engine.n_state)
    x[:nq], x[nq : nq + nv] = prep.q0, prep.v0
    outs = np.empty((total, engine.n_out))
    vb2 = velocity_bound**2
    done = 0
    for c in range(n_chunks):
        x, Y = engine.rollout(x, U[c * chunk : (c + 1) * chunk])
        outs[c * chunk : (c + 1) * chunk] = Y
        vv = Y[:, nq : nq + nv]
        bad = ~(np.einsum("ij,ij->i", vv, vv) < vb2) | ~np.isfinite(Y).all(axis=1)
        if np.any(bad):
            k = c * chunk + int(np.argmax(bad))
            result = _result(prep, outs, min(k, n_samples), engine, robot, plant, observer, controller, h_s, seed)
            raise SimulationDivergedError(
                float(prep.t[min(k, K)]), "the state left its bound (compiled engine)", result
            )
        done += chunk
        if progress is not None:
            progress(min(1.0, done / n_samples))
    return _result(prep, outs, n_samples, engine, robot, plant, observer, controller, h_s, seed)


def _result(prep, outs, k, engine, robot, plant, observer, controller, h_s, seed):
    L = engine.layout

    def part(name: str) -> np.ndarray:
        a, b = L[name]
        return outs[:k, a:b]

    meta = {**prep.meta(plant, observer, controller, h_s, seed, "compiled"), "compile_s": engine.compile_s}
    Q, V, TAU, Y, QH, VH = (part(n) for n in ("y.q", "y.v", "y.tau", "y.y", "y.q_hat", "y.v_hat"))
    CS = part("y.c")
    pay_steps = prep.payload_per_step(plant.payload.masses_kg[0])
    PAY = np.append(pay_steps[:: prep.m], pay_steps[-1] if pay_steps.size else plant.payload.masses_kg[0])
    for step, mass in prep.switches:  # a switch due exactly at a sample applies to it (as in the Python loop)
        if step % prep.m == 0 and step // prep.m < PAY.size:
            PAY[step // prep.m :] = mass
    return _assemble(k, prep.t, Q, V, TAU, Y, QH, VH, prep.ref, prep.tau_d_half, prep.m, PAY, CS, robot, meta)
