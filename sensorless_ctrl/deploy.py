"""A standalone C99 controller for the robot: the observer and the controller of a scenario, at a fixed rate.

:func:`deploy` writes a folder that builds with any C99 compiler and needs nothing else (no CasADi,
no heap, fixed-size arrays in one state struct)::

    controller.h  controller.c   the fixed-rate interface (ctrl_init, ctrl_step) and its input checks
    laws.h  laws.c               the observer's and the controller's equations (CasADi's C code)
    recording.h  recording.c     the reader of recording.bin (every field and the length checked)
    replay.c                     drives ctrl_step with a recorded run, prints max |τ_C − τ_sim|
    timing.c                     ≥ 10⁶ steps on recorded inputs: min / median / 99.9 % / max µs
    fuzz_recording.c  fuzz_step.c  libFuzzer targets (make fuzz; :mod:`sensorless_ctrl.deploy_checks`)
    recording.bin                a simulated run of the scenario: measurements, references, τ
    Makefile  README.md  deploy.json

``ctrl_step`` refuses a sample whose measurement or reference is not finite, jumps further than
the joint's speed limit allows, leaves the joint limits, or whose time does not advance; it then
returns fault bits and a safe torque (gravity, hold or zero) and keeps its state (see
:data:`FAULT_BITS` and the package's README, which also states the measured stack and time).

The laws' C code is generated from the same traced laws as the compiled engine
(:mod:`sensorless_ctrl.symbolic.trace`), so every law that compiles deploys, a user's included.
The torque out is the actuators' (clipped at the effort limits when the scenario's plant
saturates), as the simulation applied it.

The package is built with ``-O2 -std=c99 -ffp-contract=off`` and no ``-march``: portable, and
without contraction into FMA, so that it computes what the traced expressions say. Its replay of a
run of the compiled engine (the same traced laws) is exact: measured 0.0 N·m on every sample of 10 s
runs (:data:`AGREEMENT` allows 1e-12 relative). Against the Python engine (Pinocchio's numerics, a
second implementation of the same laws) it agrees to rounding until the first place where a
sliding-mode law turns a rounding difference into another switching value; docs/deploy.md gives
the measurements and the cause.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError, SensorlessCtrlError
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.run import Run, prepare_run
from sensorless_ctrl.symbolic.backend import CasadiBackend
from sensorless_ctrl.symbolic.export import c_compiler
from sensorless_ctrl.symbolic.trace import law_name, trace_controller, trace_observer

__all__ = [
    "AGREEMENT",
    "DEPLOY_FLAGS",
    "FAULT_BITS",
    "SAFE_TORQUES",
    "WARNING_FLAGS",
    "DeployedController",
    "LoopReport",
    "ReplayReport",
    "StackReport",
    "TimingReport",
    "build_package",
    "deploy",
    "deploy_parts",
    "measure_package",
    "replay",
    "robot_id",
    "run_loop",
    "safety_defaults",
    "stack_usage",
    "timing",
    "write_recording",
]

#: Compiler flags of the package: portable (no -march), no contraction into FMA.
DEPLOY_FLAGS = ("-O2", "-std=c99", "-ffp-contract=off", "-fno-math-errno")

#: Relative agreement (max |τ_C − τ_sim| over max |τ_sim|) of a replay of the compiled engine's run:
#: the same traced expressions, evaluated in the same order with the same IEEE operations; measured
#: 0.0 on every sample (the bound leaves room for a libm of another machine between build and run).
AGREEMENT = 1e-12

#: The torque of a sample ``ctrl_step`` refuses, in the order of the C constants ``CTRL_SAFE_*``.
SAFE_TORQUES = ("gravity", "hold", "zero")

#: The fault bits ``ctrl_init`` and ``ctrl_step`` return: (bit, C name, when a sample is refused).
FAULT_BITS = (
    (
        1,
        "CTRL_E_MEASUREMENT",
        "a position (or velocity) measurement is not finite, or a continuous joint's (cos, sin) pair "
        "is off norm 1 by more than `pair_tol`",
    ),
    (
        2,
        "CTRL_E_JUMP",
        "a joint's position moved farther since the last accepted sample than `max_step` × (refused "
        "samples since + 1), or a velocity measurement exceeds `max_speed`",
    ),
    (4, "CTRL_E_REFERENCE", "a reference is not finite, or `q_ref` is outside the joint limits (± `limit_margin`)"),
    (8, "CTRL_E_TIME", "`t` is not finite, or not after the last accepted sample's"),
    (16, "CTRL_E_TORQUE", "the laws gave a torque or a state that is not finite (it is not kept)"),
    (32, "CTRL_E_NOT_READY", "no successful `ctrl_init`, or more than `max_missed` samples refused in a row"),
    (64, "CTRL_E_ARGUMENT", "a `NULL` pointer, or a configuration out of range"),
    (128, "CTRL_E_LAWS", "a law's generated function reported a failure"),
)

#: Warnings the package builds without (``make strict`` adds ``-Werror``; tested with gcc and clang).
WARNING_FLAGS = ("-Wall", "-Wextra", "-Wpedantic")

#: The sanitizers of ``make sanitize`` (``replay-san``, ``timing-san``) and of the fuzzers.
SANITIZE_FLAGS = ("-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined", "-fno-sanitize-recover=all")

#: The C files every package holds as they are (``sensorless_ctrl/data/deploy``); the rest is generated.
STATIC_FILES = ("recording.h", "recording.c", "replay.c", "timing.c", "loop.c", "fuzz_recording.c", "fuzz_step.c")
_STATIC = Path(__file__).parent / "data" / "deploy"

_MAGIC = b"SCREC001"
_NAME_BYTES = 32


def robot_id(plant: Plant) -> int:
    """A 63-bit number that names the robot's kinematics and joints (the recording and the package carry it)."""
    from sensorless_ctrl.engine.compiled import model_signature

    sig = model_signature(plant.robot, inertias=False)
    digest = hashlib.sha256(json.dumps(sig, sort_keys=True, default=str).encode()).digest()
    return int.from_bytes(digest[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


@dataclass(frozen=True)
class ReplayReport:
    """What ``replay`` printed: the package's torques against the recorded ones.

    Attributes:
        samples: Samples replayed.
        max_abs_nm: Largest |τ_C − τ_sim| [N·m].
        max_tau_nm: Largest |τ_sim| [N·m].
        relative: ``max_abs_nm / max_tau_nm``.
        first_sample: First sample where the difference exceeds the tolerance relative (-1: none).
        samples_above: Samples where it does.

    A replay in which ``ctrl_step`` refuses a sample raises instead (see :func:`replay`).
    """

    samples: int
    max_abs_nm: float
    max_tau_nm: float
    relative: float
    first_sample: int
    samples_above: int = 0


@dataclass(frozen=True)
class TimingReport:
    """Per-step execution time of ``ctrl_step`` [µs], measured by ``timing``; its refusals; ``ctrl_state``'s size."""

    steps: int
    min_us: float
    median_us: float
    p999_us: float
    max_us: float
    Ts_s: float
    refused: int = 0
    state_bytes: int = 0

    @property
    def core_share(self) -> float:
        """The median step's share of one core at the sample rate."""
        return self.median_us * 1e-6 / self.Ts_s


@dataclass(frozen=True)
class DeployedController:
    """A written package.

    Attributes:
        folder: Where it is.
        observer: The observer's name.
        controller: The controller's name.
        nq: Configuration size.
        nv: Velocity size (the torque's).
        Ts_s: Sample time [s].
        reads_velocity: ``ctrl_step`` reads a velocity measurement.
        replay: The replay of its recording, once built (None if not built).
    """

    folder: Path
    observer: str
    controller: str
    nq: int
    nv: int
    Ts_s: float
    reads_velocity: bool
    replay: ReplayReport | None = None


def _function(name: str, fn: ca.Function, outputs: list[ca.SX] | None = None) -> ca.Function:
    """``fn`` renamed (its inputs kept), optionally with other output expressions."""
    ins = fn.sx_in()
    outs = fn.call(ins) if outputs is None else outputs
    return ca.Function(name, ins, outs, fn.name_in(), fn.name_out())


def _noise_bound(noise: Any) -> float:
    """The largest error of one reading: the uniform bound, or 6 σ of a Gaussian; plus half the resolution."""
    spread = float(noise.amplitude) * (1.0 if noise.kind == "uniform" else 6.0)
    return spread + 0.5 * float(noise.quantization)


def safety_defaults(
    plant: Plant, Ts_s: float, *, safe_torque: str = "gravity", speed_margin: float = 1.5, max_missed: int = 10
) -> dict[str, Any]:
    """The input checks' defaults for ``plant``'s robot, as the package's ``ctrl_default_config`` holds them.

    A joint's ``max_step`` is ``speed_margin`` × its speed limit × ``Ts_s``, plus twice the position
    sensor's error bound (two readings) and its resolution; ``max_speed`` of a velocity measurement
    is ``speed_margin`` × the speed limit plus twice the velocity sensor's bound. A joint without a
    speed limit is not checked for jumps (0). ``q_ref`` must stay within the joint limits.

    Raises:
        InvalidParameterError: A value out of range (named).
    """
    if safe_torque not in SAFE_TORQUES:
        raise InvalidParameterError("safe_torque", safe_torque, " or ".join(f'"{m}"' for m in SAFE_TORQUES))
    if isinstance(speed_margin, bool) or not (np.isfinite(speed_margin) and speed_margin >= 1):
        raise InvalidParameterError("speed_margin", speed_margin, "a factor >= 1 on the joints' speed limits")
    if isinstance(max_missed, bool) or not isinstance(max_missed, int | np.integer) or max_missed < 0:
        raise InvalidParameterError("max_missed", max_missed, "a whole number of samples >= 0")
    robot = plant.robot
    model = robot.model
    speed = robot.velocity_limit
    position, velocity = plant.position_noise, plant.velocity_noise
    step = [
        float(speed_margin * v * Ts_s + 2 * _noise_bound(position) + float(position.quantization))
        if np.isfinite(v)
        else 0.0
        for v in speed
    ]
    top = [
        float(speed_margin * v + 2 * _noise_bound(velocity) + float(velocity.quantization)) if np.isfinite(v) else 0.0
        for v in speed
    ]
    joints = [model.joints[j] for j in range(1, model.njoints)]
    return {
        "safe_torque": safe_torque,
        "speed_margin": float(speed_margin),
        "max_missed": int(max_missed),
        "max_step": step,
        "max_speed": top,
        "limit_margin": 0.0,
        "pair_tol": 1e-6,
        "idx_q": [int(j.idx_q) for j in joints],
        "pair": [int(j.nq == 2) for j in joints],
        "lower": [float(x) if np.isfinite(x) else None for x in robot.lower],
        "upper": [float(x) if np.isfinite(x) else None for x in robot.upper],
    }


def _gravity(plant: Plant, controller: Controller) -> ca.Function:
    """The safe torque's gravity: the controller's nominal model (else the plant's), within the effort limits."""
    nominal = getattr(controller, "robot", None)
    if not isinstance(nominal, Robot) or (nominal.nq, nominal.nv) != (plant.robot.nq, plant.robot.nv):
        nominal = plant.robot
    q = ca.SX.sym("q", nominal.nq)
    g = CasadiBackend(nominal).gravity(q)
    limit = plant.robot.effort_limit
    g = ca.vertcat(*[ca.fmin(ca.fmax(g[i], -e), e) if np.isfinite(e) else g[i] for i, e in enumerate(limit)])
    return ca.Function("sc_gravity", [q], [g], ["q"], ["g"])


_C_PARAMS = re.compile(r"^(?:static |CASADI_SYMBOL_EXPORT )[^(;]*\b\w+\(([^)]*)\)\s*\{\s*$")


def _quiet_unused(code: str) -> str:
    """CasADi's C with every function's parameters cast to void: it builds under -Wall -Wextra -Werror.

    CasADi gives every generated function the same signature (arg, res, iw, w, mem) whether it
    reads them or not; casting a parameter to void is the C idiom that says "not read here" and
    changes nothing in the compiled code.
    """
    out = []
    for line in code.splitlines(keepends=True):
        out.append(line)
        m = _C_PARAMS.match(line)
        if m and m.group(1).strip() not in ("", "void"):
            names = [re.split(r"[\s*]+", p.strip())[-1] for p in m.group(1).split(",")]
            out.append("  " + " ".join(f"(void){n};" for n in names) + "\n")
    return "".join(out)


def deploy_parts(
    plant: Plant,
    observer: Observer,
    controller: Controller,
    Ts_s: float,
    out_dir: str | Path,
    *,
    safe_torque: str = "gravity",
    speed_margin: float = 1.5,
    max_missed: int = 10,
) -> DeployedController:
    """Write the C sources of ``observer`` + ``controller`` for the robot of ``plant`` into ``out_dir``.

    Args:
        plant: The plant of the simulation: its robot, its sensors' noise (for the input checks'
            defaults) and its effort limits.
        observer: The observer to deploy (of measurements).
        controller: The controller to deploy; its nominal model gives the safe gravity torque.
        Ts_s: The sample time [s] (the laws' own).
        out_dir: The folder to write into.
        safe_torque: The torque of a sample ``ctrl_step`` refuses (:data:`SAFE_TORQUES`):
            "gravity" (the nominal model's, at the last accepted estimate), "hold" (the last
            accepted torque) or "zero"; the C configuration can change it at run time.
        speed_margin: The position jump a sample may show, as a factor on the joint's speed limit
            (see :func:`safety_defaults`).
        max_missed: Refused samples in a row after which ``ctrl_init`` is required.

    Raises:
        NotCompilableError: A law does not trace (its code calls numpy or Pinocchio directly).
        InvalidParameterError: The observer reads the true state, which a robot does not give; a
            safety setting out of range.
    """
    if "truth" in observer.reads:
        raise InvalidParameterError(
            "observer", law_name(observer), "an observer of measurements (it reads the true state, which a robot lacks)"
        )
    for part in (observer, controller):
        if abs(part.dt_s - Ts_s) > 1e-12 * Ts_s:
            raise InvalidParameterError(f"{type(part).__name__}.dt_s", part.dt_s, f"the sample time {Ts_s:g} s")
    safety = safety_defaults(plant, Ts_s, safe_torque=safe_torque, speed_margin=speed_margin, max_missed=max_missed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    obs, ctl = trace_observer(observer), trace_controller(controller)
    velocity = "y_v" in obs.start.name_in()
    step_in = ctl.step.sx_in()
    state_next, tau = ctl.step.call(step_in)
    tau = plant.applied_torque(CasadiBackend(robot), tau)
    functions = [
        _function("sc_obs_start", obs.start),
        _function("sc_obs_step", obs.step),
        _function("sc_ctl_start", ctl.start),
        ca.Function("sc_ctl_step", step_in, [state_next, tau], ctl.step.name_in(), ctl.step.name_out()),
        _gravity(plant, controller),
    ]
    cg = ca.CodeGenerator("laws.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    cg.generate(str(out) + os.sep)
    laws = out / "laws.c"
    laws.write_text(_quiet_unused(laws.read_text(encoding="utf-8")), encoding="utf-8")
    sizes = {
        "SZ_ARG": max(f.sz_arg() for f in functions),
        "SZ_RES": max(f.sz_res() for f in functions),
        "SZ_IW": max(1, max(f.sz_iw() for f in functions)),
        "SZ_W": max(1, max(f.sz_w() for f in functions)),
    }
    ident = robot_id(plant)
    effort = robot.effort_limit
    info: dict[str, Any] = {
        "robot": robot.name,
        "robot_id": ident,
        "nq": nq,
        "nv": nv,
        "n_observer": obs.n_state,
        "n_controller": ctl.n_state,
        "Ts_s": Ts_s,
        "reads_velocity": velocity,
        "observer": law_name(observer),
        "controller": law_name(controller),
        "saturate": bool(plant.saturate),
        "effort_limit": [float(x) if np.isfinite(x) else None for x in effort],
        "joints": list(robot.joint_names),
        "observer_params": _params(observer),
        "controller_params": _params(controller),
        "safety": safety,
        "simulated_drive": _drive_of(plant),
    }
    (out / "controller.h").write_text(_header(info, sizes), encoding="utf-8")
    (out / "controller.c").write_text(_source(info), encoding="utf-8")
    for name in STATIC_FILES:
        shutil.copyfile(_STATIC / name, out / name)
    (out / "Makefile").write_text(_makefile(), encoding="utf-8")
    (out / "deploy.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    (out / "README.md").write_text(_readme(info), encoding="utf-8")
    return DeployedController(out, info["observer"], info["controller"], nq, nv, Ts_s, velocity)


def _drive_of(plant: Plant) -> dict[str, Any]:
    """The drive the simulation put between the torque and the link (none: an ideal torque source)."""
    from dataclasses import asdict as fields_of

    out: dict[str, Any] = {}
    for name in ("actuator", "flexibility", "friction"):
        part = getattr(plant, name, None)
        if part is not None:
            out[name] = json.loads(json.dumps(fields_of(part), default=lambda x: np.asarray(x).tolist()))
    return out


def _params(part: Any) -> dict[str, Any]:
    """Every parameter that went into a law's code: what it describes, and each constructor parameter's value."""
    from sensorless_ctrl.registry import user_parameters

    try:
        described = part.describe()
    except Exception:  # a user's law may not describe itself
        described = {}
    out = {k: v for k, v in described.items() if isinstance(v, (int, float, str, list))}
    for name in user_parameters(type(part)):
        value = getattr(part, name, getattr(part, f"_{name}", None))
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        if name not in out and isinstance(value, (bool, int, float, str, list)):
            out[name] = value
    source = getattr(sys.modules.get(type(part).__module__), "__file__", None)
    out.setdefault("class", f"{type(part).__module__}.{type(part).__qualname__}")
    if source and "sensorless_ctrl" not in Path(source).parts:
        out.setdefault("source", str(Path(source).resolve()))  # a user's law: the file its code came from
    return out


def _c_array(values: list[float] | list[int], fmt: str = "{!r}") -> str:
    return "{" + ", ".join(fmt.format(v) for v in values) + "}"


def _header(info: dict[str, Any], sizes: dict[str, int]) -> str:
    n_o, n_c = max(1, info["n_observer"]), max(1, info["n_controller"])
    name = re.sub(r"[^A-Za-z0-9_]", "_", info["robot"])
    laws = f"{info['observer']} + {info['controller']} on {info['robot']}"
    safe = SAFE_TORQUES.index(info["safety"]["safe_torque"])
    return f"""/* Generated by sensorless_ctrl.deploy: {laws}.
 *
 * A fixed-rate controller: call ctrl_init once with the first measurement, then ctrl_step once per
 * sample, every CTRL_TS_S seconds, starting at the sample of ctrl_init (give it that measurement
 * again). No heap: all the memory is the ctrl_state you pass. Units: rad, rad/s, rad/s^2 (m for
 * prismatic joints), N*m (N); continuous joints are (cos, sin) pairs in q. See README.md.
 *
 * ctrl_step checks its inputs before they reach the laws. A sample it refuses returns the fault
 * bits below (never a NaN torque): tau_out is then the safe torque of the configuration, and the
 * observer's and the controller's states are left as they were, so the next accepted sample goes
 * on from the last accepted one. After more than max_missed refused samples in a row, ctrl_step
 * refuses every sample (CTRL_E_NOT_READY) until ctrl_init is called again.
 */
#ifndef SENSORLESS_CTRL_CONTROLLER_H
#define SENSORLESS_CTRL_CONTROLLER_H

#include <stddef.h>

#define CTRL_NQ {info["nq"]}
#define CTRL_NV {info["nv"]}
#define CTRL_TS_S {info["Ts_s"]!r}
#define CTRL_READS_VELOCITY {int(info["reads_velocity"])}
#define CTRL_ROBOT_ID {info["robot_id"]}LL
#define CTRL_ROBOT_NAME "{name}"
#define CTRL_N_OBSERVER {info["n_observer"]}
#define CTRL_N_CONTROLLER {info["n_controller"]}
#define CTRL_OBS_LEN {n_o} /* the state arrays' lengths (at least 1) */
#define CTRL_CTL_LEN {n_c}

/* What ctrl_init and ctrl_step return: 0, or an OR of these bits. */
#define CTRL_OK 0
#define CTRL_E_MEASUREMENT 1 /* a measurement is not finite, or a continuous joint's (cos, sin) is not of norm 1 */
#define CTRL_E_JUMP 2        /* a position moved farther since the last accepted sample than max_step allows,
                                or a velocity measurement exceeds max_speed */
#define CTRL_E_REFERENCE 4   /* a reference is not finite, or q_ref is outside the joint limits */
#define CTRL_E_TIME 8        /* t is not finite, or not after the last accepted sample's */
#define CTRL_E_TORQUE 16     /* the laws gave a torque or a state that is not finite (not kept) */
#define CTRL_E_NOT_READY 32  /* no successful ctrl_init, or more than max_missed samples refused in a row */
#define CTRL_E_ARGUMENT 64   /* a NULL pointer, or a configuration out of range */
#define CTRL_E_LAWS 128      /* a law's generated function reported a failure */

/* The torque of a refused sample. */
#define CTRL_SAFE_GRAVITY 0 /* the nominal model's gravity at the last accepted estimate, within the effort limits */
#define CTRL_SAFE_HOLD 1    /* the torque of the last accepted sample (zero before the first) */
#define CTRL_SAFE_ZERO 2    /* zero */
#define CTRL_SAFE_DEFAULT {safe}

typedef struct {{
  int safe_torque;           /* CTRL_SAFE_GRAVITY, CTRL_SAFE_HOLD or CTRL_SAFE_ZERO */
  int max_missed;            /* refused samples in a row after which ctrl_init is required (>= 0) */
  double max_step[CTRL_NV];  /* largest change of a joint's position measurement in one sample [rad, m];
                                n missed samples allow (n + 1) times it; 0: not checked */
  double max_speed[CTRL_NV]; /* largest velocity measurement [rad/s, m/s] when CTRL_READS_VELOCITY; 0: not checked */
  double limit_margin;       /* how far q_ref may pass a joint limit [rad, m] (>= 0) */
  double pair_tol;           /* largest |cos^2 + sin^2 - 1| of a continuous joint's pair (> 0) */
}} ctrl_config;

typedef struct {{
  double obs[CTRL_OBS_LEN]; /* observer state */
  double ctl[CTRL_CTL_LEN]; /* controller state */
  double q_hat[CTRL_NQ];
  double v_hat[CTRL_NV];
  double q_last[CTRL_NQ];   /* the last accepted position measurement */
  double tau_last[CTRL_NV]; /* the last accepted torque */
  double t_last;            /* the last accepted sample's time */
  ctrl_config cfg;
  int ready;       /* CTRL_READY_MAGIC after a successful ctrl_init */
  int fresh;       /* 1 between ctrl_init and the first accepted ctrl_step */
  int missed;      /* samples refused in a row */
  int fault_joint; /* the joint the last refusal names (0-based), -1: none */
  long long iw[{sizes["SZ_IW"]}];
  double w[{sizes["SZ_W"]}];
}} ctrl_state;

/* The defaults this package was generated with (see README.md). */
void ctrl_default_config(ctrl_config* c);

/* Start on the first measurement (v_meas0: the velocity measurement when CTRL_READS_VELOCITY, else
 * ignored, may be NULL) with the configuration c (NULL: the defaults). Returns 0, or the fault bits
 * (the state is then not ready: ctrl_step returns CTRL_E_NOT_READY and a zero torque). */
int ctrl_init(ctrl_state* s, const ctrl_config* c, const double* q_meas0, const double* v_meas0);

/* One sample at time t [s]: the measurement, the reference (q_ref [CTRL_NQ], dq_ref and ddq_ref
 * [CTRL_NV]) -> tau_out [CTRL_NV], the torque to apply until the next sample. Returns 0, or the
 * fault bits with the safe torque in tau_out (finite in every case; tau_out NULL: CTRL_E_ARGUMENT). */
int ctrl_step(ctrl_state* s, double t, const double* q_meas, const double* v_meas, const double* q_ref,
              const double* dq_ref, const double* ddq_ref, double* tau_out);

/* The joint (0-based) that the last refusal names, or -1. */
int ctrl_fault_joint(const ctrl_state* s);
/* A phrase for one fault bit; the name of a joint (0-based); the name of a safe-torque mode. */
const char* ctrl_fault_text(int bit);
const char* ctrl_joint_name(int joint);
const char* ctrl_safe_torque_name(int mode);

/* sizeof(ctrl_state), for callers that allocate it elsewhere (a binding, shared memory). */
size_t ctrl_state_size(void);

/* The estimates of the last accepted sample. */
const double* ctrl_q_hat(const ctrl_state* s);
const double* ctrl_v_hat(const ctrl_state* s);

#define CTRL_READY_MAGIC 0x5c7a11
#define CTRL_STALE_MAGIC 0x5c7a1e
#define CTRL_SZ_ARG {sizes["SZ_ARG"]}
#define CTRL_SZ_RES {sizes["SZ_RES"]}

#endif
"""


def _source(info: dict[str, Any]) -> str:
    safety = info["safety"]
    lower = [-1.0 if x is None else x for x in safety["lower"]]
    upper = [1.0 if x is None else x for x in safety["upper"]]
    has_lower = [int(x is not None) for x in safety["lower"]]
    has_upper = [int(x is not None) for x in safety["upper"]]
    names = ", ".join(json.dumps(str(j)) for j in info["joints"])
    v_arg = "  arg[1] = v_meas0;\n" if info["reads_velocity"] else ""
    v_step = "    arg[2] = v_meas;\n" if info["reads_velocity"] else ""
    unused_v = "" if info["reads_velocity"] else "  (void)v;\n"
    return f"""/* Generated by sensorless_ctrl.deploy: the fixed-rate interface around laws.c, with its input checks. */
#include <math.h>
#include <string.h>

#include "controller.h"
#include "laws.h"

static const int IDX_Q[CTRL_NV] = {_c_array(safety["idx_q"])};
static const int PAIR[CTRL_NV] = {_c_array(safety["pair"])}; /* continuous joints: (cos, sin) at IDX_Q */
static const int HAS_LOWER[CTRL_NV] = {_c_array(has_lower)};
static const int HAS_UPPER[CTRL_NV] = {_c_array(has_upper)};
static const double LOWER[CTRL_NV] = {_c_array(lower)};
static const double UPPER[CTRL_NV] = {_c_array(upper)};
static const double MAX_STEP[CTRL_NV] = {_c_array(safety["max_step"])};
static const double MAX_SPEED[CTRL_NV] = {_c_array(safety["max_speed"])};
static const char* const JOINT_NAMES[CTRL_NV] = {{{names}}};

void ctrl_default_config(ctrl_config* c) {{
  memset(c, 0, sizeof(*c));
  c->safe_torque = CTRL_SAFE_DEFAULT;
  c->max_missed = {int(safety["max_missed"])};
  memcpy(c->max_step, MAX_STEP, sizeof(MAX_STEP));
  memcpy(c->max_speed, MAX_SPEED, sizeof(MAX_SPEED));
  c->limit_margin = {float(safety["limit_margin"])!r};
  c->pair_tol = {float(safety["pair_tol"])!r};
}}

static int config_ok(const ctrl_config* c) {{
  int j;
  if (c->safe_torque < CTRL_SAFE_GRAVITY || c->safe_torque > CTRL_SAFE_ZERO || c->max_missed < 0) return 0;
  if (!(c->limit_margin >= 0) || !(c->pair_tol > 0)) return 0; /* NaN fails too */
  for (j = 0; j < CTRL_NV; ++j)
    if (!(c->max_step[j] >= 0) || !(c->max_speed[j] >= 0)) return 0;
  return 1;
}}

static int all_finite(const double* x, int n) {{
  int i;
  for (i = 0; i < n; ++i)
    if (!isfinite(x[i])) return 0;
  return 1;
}}

static void mark(int* joint, int j) {{
  if (*joint < 0) *joint = j;
}}

/* A configuration's joint j is finite and, for a continuous joint, a (cos, sin) pair. */
static int joint_ok(const double* q, int j, double pair_tol) {{
  int i = IDX_Q[j];
  if (!isfinite(q[i])) return 0;
  if (!PAIR[j]) return 1;
  return isfinite(q[i + 1]) && fabs(q[i] * q[i] + q[i + 1] * q[i + 1] - 1.0) <= pair_tol;
}}

/* |b - a| of joint j (on the circle for a continuous joint). */
static double joint_step(const double* a, const double* b, int j) {{
  int i = IDX_Q[j];
  if (PAIR[j]) return fabs(atan2(a[i] * b[i + 1] - a[i + 1] * b[i], a[i] * b[i] + a[i + 1] * b[i + 1]));
  return fabs(b[i] - a[i]);
}}

static int check_measurement(const ctrl_state* s, const double* q, const double* v, int use_last, int* joint) {{
  int j, fault = 0;
  double room = (double)s->missed + 1.0;
  for (j = 0; j < CTRL_NV; ++j)
    if (!joint_ok(q, j, s->cfg.pair_tol)) {{
      mark(joint, j);
      fault |= CTRL_E_MEASUREMENT;
    }}
#if CTRL_READS_VELOCITY
  for (j = 0; j < CTRL_NV; ++j) {{
    if (!isfinite(v[j])) {{
      mark(joint, j);
      fault |= CTRL_E_MEASUREMENT;
    }} else if (s->cfg.max_speed[j] > 0 && fabs(v[j]) > s->cfg.max_speed[j]) {{
      mark(joint, j);
      fault |= CTRL_E_JUMP;
    }}
  }}
#else
{unused_v}#endif
  if (fault & CTRL_E_MEASUREMENT || !use_last) return fault;
  for (j = 0; j < CTRL_NV; ++j)
    if (s->cfg.max_step[j] > 0 && !(joint_step(s->q_last, q, j) <= room * s->cfg.max_step[j])) {{
      mark(joint, j);
      fault |= CTRL_E_JUMP;
    }}
  return fault;
}}

static int check_reference(const ctrl_state* s, const double* q_ref, const double* dq_ref, const double* ddq_ref,
                           int* joint) {{
  int j;
  double m = s->cfg.limit_margin;
  for (j = 0; j < CTRL_NV; ++j) {{
    int i = IDX_Q[j];
    if (!joint_ok(q_ref, j, s->cfg.pair_tol) || !isfinite(dq_ref[j]) || !isfinite(ddq_ref[j]) ||
        (HAS_LOWER[j] && q_ref[i] < LOWER[j] - m) || (HAS_UPPER[j] && q_ref[i] > UPPER[j] + m)) {{
      mark(joint, j);
      return CTRL_E_REFERENCE;
    }}
  }}
  return 0;
}}

static void safe_torque(ctrl_state* s, double* tau) {{
  const double* arg[CTRL_SZ_ARG];
  double* res[CTRL_SZ_RES];
  memset(tau, 0, CTRL_NV * sizeof(double));
  if (s->ready != CTRL_READY_MAGIC && s->ready != CTRL_STALE_MAGIC) return; /* nothing known: zero */
  if (s->cfg.safe_torque == CTRL_SAFE_HOLD) {{
    memcpy(tau, s->tau_last, sizeof(s->tau_last));
  }} else if (s->cfg.safe_torque == CTRL_SAFE_GRAVITY) {{
    arg[0] = s->q_hat;
    res[0] = tau;
    if (sc_gravity(arg, res, s->iw, s->w, 0)) memset(tau, 0, CTRL_NV * sizeof(double));
  }}
  if (!all_finite(tau, CTRL_NV)) memset(tau, 0, CTRL_NV * sizeof(double));
}}

int ctrl_init(ctrl_state* s, const ctrl_config* c, const double* q_meas0, const double* v_meas0) {{
  const double* arg[CTRL_SZ_ARG];
  double* res[CTRL_SZ_RES];
  int fault, joint = -1;
  if (!s) return CTRL_E_ARGUMENT;
  memset(s, 0, sizeof(*s));
  s->fault_joint = -1;
  if (c) s->cfg = *c;
  else ctrl_default_config(&s->cfg);
  if (!config_ok(&s->cfg) || !q_meas0 || (CTRL_READS_VELOCITY && !v_meas0)) return CTRL_E_ARGUMENT;
  fault = check_measurement(s, q_meas0, v_meas0, 0, &joint);
  if (fault) {{
    s->fault_joint = joint;
    return fault;
  }}
  arg[0] = q_meas0;
{v_arg}  res[0] = s->obs;
  res[1] = s->q_hat;
  res[2] = s->v_hat;
  if (sc_obs_start(arg, res, s->iw, s->w, 0)) return CTRL_E_LAWS;
  arg[0] = s->q_hat;
  arg[1] = s->v_hat;
  res[0] = s->ctl;
  if (sc_ctl_start(arg, res, s->iw, s->w, 0)) return CTRL_E_LAWS;
  if (!all_finite(s->obs, CTRL_N_OBSERVER) || !all_finite(s->q_hat, CTRL_NQ) || !all_finite(s->v_hat, CTRL_NV) ||
      !all_finite(s->ctl, CTRL_N_CONTROLLER))
    return CTRL_E_TORQUE;
  memcpy(s->q_last, q_meas0, sizeof(s->q_last));
  s->fresh = 1;
  s->ready = CTRL_READY_MAGIC;
  return 0;
}}

/* The laws on an accepted sample, kept only when everything they give is finite. */
static int advance(ctrl_state* s, double t, const double* q_meas, const double* v_meas, const double* q_ref,
                   const double* dq_ref, const double* ddq_ref, double* tau_out) {{
  const double* arg[CTRL_SZ_ARG];
  double* res[CTRL_SZ_RES];
  double obs_next[CTRL_OBS_LEN], q_hat[CTRL_NQ], v_hat[CTRL_NV], ctl_next[CTRL_CTL_LEN], tau[CTRL_NV] = {{0}};
  memcpy(obs_next, s->obs, sizeof(obs_next));
  memcpy(q_hat, s->q_hat, sizeof(q_hat));
  memcpy(v_hat, s->v_hat, sizeof(v_hat));
  if (!s->fresh) {{ /* the sample of ctrl_init has its estimate already */
    arg[0] = s->obs;
    arg[1] = q_meas;
{v_step}    res[0] = obs_next;
    res[1] = q_hat;
    res[2] = v_hat;
    if (sc_obs_step(arg, res, s->iw, s->w, 0)) return CTRL_E_LAWS;
  }}
  (void)v_meas;
  memcpy(ctl_next, s->ctl, sizeof(ctl_next));
  arg[0] = s->ctl;
  arg[1] = &t;
  arg[2] = q_hat;
  arg[3] = v_hat;
  arg[4] = q_ref;
  arg[5] = dq_ref;
  arg[6] = ddq_ref;
  res[0] = ctl_next;
  res[1] = tau;
  if (sc_ctl_step(arg, res, s->iw, s->w, 0)) return CTRL_E_LAWS;
  if (!all_finite(obs_next, CTRL_N_OBSERVER) || !all_finite(q_hat, CTRL_NQ) || !all_finite(v_hat, CTRL_NV) ||
      !all_finite(ctl_next, CTRL_N_CONTROLLER) || !all_finite(tau, CTRL_NV))
    return CTRL_E_TORQUE;
  memcpy(s->obs, obs_next, sizeof(s->obs));
  memcpy(s->q_hat, q_hat, sizeof(q_hat));
  memcpy(s->v_hat, v_hat, sizeof(v_hat));
  memcpy(s->ctl, ctl_next, sizeof(s->ctl));
  memcpy(s->q_last, q_meas, sizeof(s->q_last));
  memcpy(s->tau_last, tau, sizeof(tau));
  memcpy(tau_out, tau, sizeof(tau));
  s->t_last = t;
  s->fresh = 0;
  return 0;
}}

int ctrl_step(ctrl_state* s, double t, const double* q_meas, const double* v_meas, const double* q_ref,
              const double* dq_ref, const double* ddq_ref, double* tau_out) {{
  int fault = 0, joint = -1;
  if (!tau_out) return CTRL_E_ARGUMENT;
  if (!s) {{
    memset(tau_out, 0, CTRL_NV * sizeof(double));
    return CTRL_E_ARGUMENT | CTRL_E_NOT_READY;
  }}
  if (s->ready != CTRL_READY_MAGIC) {{
    safe_torque(s, tau_out);
    return CTRL_E_NOT_READY;
  }}
  if (!q_meas || !q_ref || !dq_ref || !ddq_ref || (CTRL_READS_VELOCITY && !v_meas)) {{
    fault = CTRL_E_ARGUMENT;
  }} else {{
    if (!isfinite(t) || (!s->fresh && !(t > s->t_last))) fault |= CTRL_E_TIME;
    fault |= check_measurement(s, q_meas, v_meas, 1, &joint);
    fault |= check_reference(s, q_ref, dq_ref, ddq_ref, &joint);
    if (!fault) fault = advance(s, t, q_meas, v_meas, q_ref, dq_ref, ddq_ref, tau_out);
  }}
  s->fault_joint = joint;
  if (!fault) {{
    s->missed = 0;
    return 0;
  }}
  safe_torque(s, tau_out);
  if (++s->missed > s->cfg.max_missed) s->ready = CTRL_STALE_MAGIC;
  return fault;
}}

int ctrl_fault_joint(const ctrl_state* s) {{ return s ? s->fault_joint : -1; }}

const char* ctrl_fault_text(int bit) {{
  switch (bit) {{
    case CTRL_E_MEASUREMENT: return "a measurement is not finite (or a (cos, sin) pair is not of norm 1)";
    case CTRL_E_JUMP: return "a measurement moved farther than the joint's speed limit allows";
    case CTRL_E_REFERENCE: return "a reference is not finite or outside the joint limits";
    case CTRL_E_TIME: return "the time is not finite or not after the last accepted sample's";
    case CTRL_E_TORQUE: return "the laws gave a torque or a state that is not finite";
    case CTRL_E_NOT_READY: return "the controller is not ready (call ctrl_init)";
    case CTRL_E_ARGUMENT: return "a NULL pointer or a configuration out of range";
    case CTRL_E_LAWS: return "a law's function failed";
    default: return "no fault";
  }}
}}

const char* ctrl_joint_name(int joint) {{ return joint >= 0 && joint < CTRL_NV ? JOINT_NAMES[joint] : "none"; }}

const char* ctrl_safe_torque_name(int mode) {{
  if (mode == CTRL_SAFE_GRAVITY) return "gravity";
  if (mode == CTRL_SAFE_HOLD) return "hold";
  return mode == CTRL_SAFE_ZERO ? "zero" : "?";
}}

size_t ctrl_state_size(void) {{ return sizeof(ctrl_state); }}

const double* ctrl_q_hat(const ctrl_state* s) {{ return s->q_hat; }}
const double* ctrl_v_hat(const ctrl_state* s) {{ return s->v_hat; }}
"""


def _makefile() -> str:
    flags, warn, san = " ".join(DEPLOY_FLAGS), " ".join(WARNING_FLAGS), " ".join(SANITIZE_FLAGS)
    return f"""# Generated by sensorless_ctrl.deploy. Portable flags: no -march, no FMA contraction.
CC ?= cc
CFLAGS ?= {flags}
WARN = {warn}
SAN = {san}
FUZZ_CC ?= clang
LIB = controller.c laws.c
HDR = controller.h laws.h recording.h
SOURCES = controller.c laws.c recording.c replay.c timing.c loop.c

all: replay timing loop

%.o: %.c $(HDR)
\t$(CC) $(CFLAGS) $(WARN) -c $< -o $@

replay: replay.o recording.o controller.o laws.o
\t$(CC) $(CFLAGS) -o $@ $^ -lm

timing: timing.o recording.o controller.o laws.o
\t$(CC) $(CFLAGS) -o $@ $^ -lm

# A fixed-rate loop to start from (clock_nanosleep at CTRL_TS_S, overruns counted): ./loop 2
loop: loop.o recording.o controller.o laws.o
\t$(CC) $(CFLAGS) -o $@ $^ -lm

# Warnings as errors (gcc and clang: make strict CC=clang).
strict:
\tfor f in $(SOURCES); do $(CC) $(CFLAGS) $(WARN) -Werror -c $$f -o /dev/null || exit 1; done

# replay and timing with AddressSanitizer and UndefinedBehaviorSanitizer: ./replay-san, ./timing-san
sanitize: replay-san timing-san

replay-san: replay.c recording.c $(LIB) $(HDR)
\t$(CC) -std=c99 -ffp-contract=off -fno-math-errno $(SAN) -o $@ replay.c recording.c $(LIB) -lm

timing-san: timing.c recording.c $(LIB) $(HDR)
\t$(CC) -std=c99 -ffp-contract=off -fno-math-errno $(SAN) -o $@ timing.c recording.c $(LIB) -lm

# libFuzzer targets (clang): ./fuzz-recording -runs=1000000, ./fuzz-step -runs=1000000
fuzz: fuzz-recording fuzz-step

fuzz-recording: fuzz_recording.c recording.c $(LIB) $(HDR)
\t$(FUZZ_CC) -std=c99 -ffp-contract=off $(SAN) -fsanitize=fuzzer -o $@ fuzz_recording.c recording.c $(LIB) -lm

fuzz-step: fuzz_step.c recording.c $(LIB) $(HDR)
\t$(FUZZ_CC) -std=c99 -ffp-contract=off $(SAN) -fsanitize=fuzzer -o $@ fuzz_step.c recording.c $(LIB) -lm

cppcheck:
\tcppcheck --std=c99 --enable=warning,style,performance,portability --error-exitcode=1 --quiet $(SOURCES)

clean:
\trm -f replay timing loop replay-san timing-san fuzz-recording fuzz-step fuzz-*-cov libcontroller.so *.o *.su
\trm -rf fuzz-corpus-* fuzz-crashes-*

.PHONY: all strict sanitize fuzz cppcheck clean
"""


def _readme(info: dict[str, Any], measured: dict[str, Any] | None = None) -> str:
    limits = ", ".join("none" if x is None else f"{x:g}" for x in info["effort_limit"])
    velocity = (
        "`v_meas` is the joint velocity measurement [rad/s] (this observer reads a velocity sensor)."
        if info["reads_velocity"]
        else "`v_meas` is ignored (may be `NULL`): the observer estimates the velocity from positions."
    )
    clipped = f"clipped at the effort limits ({limits})" if info["saturate"] else "not clipped"
    safety = info["safety"]
    drive = ", ".join(info.get("simulated_drive", {})) or "none (an ideal torque source)"
    rows = []
    for j, name in enumerate(info["joints"]):
        lo, hi = safety["lower"][j], safety["upper"][j]
        low, high = ("−∞" if lo is None else f"{lo:.6g}"), ("∞" if hi is None else f"{hi:.6g}")
        span = "continuous" if safety["pair"][j] else f"[{low}, {high}]"
        step = f"{safety['max_step'][j]:.3g}" if safety["max_step"][j] > 0 else "not checked (no speed limit)"
        speed = f"{safety['max_speed'][j]:.3g}" if safety["max_speed"][j] > 0 else "not checked"
        rows.append(f"| {j + 1} `{name}` | {span} | {step} | {speed if info['reads_velocity'] else '—'} |")
    table = "\n".join(rows)
    text = textwrap.dedent(
        f"""\
        # {info["observer"]} + {info["controller"]} on {info["robot"]}, in C

        Generated by `sensorless-ctrl deploy` (`sensorless_ctrl.deploy`). Self-contained C99:
        no CasADi, no heap, fixed-size arrays; all the memory is the `ctrl_state` you pass.

        ## Interface (`controller.h`)

        ```c
        ctrl_state s;
        ctrl_init(&s, NULL, q_meas0, v_meas0);  /* once, at the first sample; NULL: the default configuration */
        /* then once per sample, every CTRL_TS_S = {info["Ts_s"]:g} s, starting at that same sample: */
        int status = ctrl_step(&s, t, q_meas, v_meas, q_ref, dq_ref, ddq_ref, tau_out);
        ```

        - `q_meas`, `q_ref`: joint configuration, {info["nq"]} values [rad, m; a continuous joint is a (cos, sin) pair].
        - `dq_ref` [rad/s], `ddq_ref` [rad/s²]: {info["nv"]} values each.
        - {velocity}
        - `tau_out`: {info["nv"]} joint torques [N·m, N] to hold until the next sample,
          {clipped}, as the simulation applied them.
        - Joints, in order: {", ".join(info["joints"])}.

        The observer's state has {info["n_observer"]} values, the controller's {info["n_controller"]}; their
        parameters are in `deploy.json`.

        ## Bad measurements: what `ctrl_step` checks, and what it returns

        Before a sample reaches the laws, `ctrl_step` checks it. It returns 0, or an OR of fault bits,
        and then writes the **safe torque** to `tau_out` (never a NaN) and leaves the observer's and the
        controller's states as they were: the next accepted sample goes on from the last accepted one.

        {{faults}}

        `ctrl_fault_joint(&s)` names the joint of the last refusal (0-based, -1: none),
        `ctrl_fault_text(bit)` and `ctrl_joint_name(j)` give words for a log.

        **The safe torque** (`ctrl_config.safe_torque`, default `{safety["safe_torque"]}`):
        `CTRL_SAFE_GRAVITY` the nominal model's gravity torque at the last accepted estimate, within
        the effort limits; `CTRL_SAFE_HOLD` the last accepted torque (zero before the first);
        `CTRL_SAFE_ZERO` zero. Before a successful `ctrl_init` the torque is zero.

        **Resuming**: after a refused sample the next valid one is accepted and the laws go on, the
        observer seeing the measurement after the gap. After more than `max_missed`
        (default {safety["max_missed"]}) refused samples in a row, `ctrl_step` refuses every sample
        with `CTRL_E_NOT_READY` (and the safe torque) until `ctrl_init` is called again.

        The defaults (`ctrl_default_config`) are from the robot's description: a position may move by
        {safety["speed_margin"]:g} × the joint's speed limit × CTRL_TS_S in a sample, plus twice the
        sensor's noise bound and its resolution; `q_ref` must stay within the joint limits.

        | joint | limits [rad, m] | max_step [rad, m] | max_speed [rad/s] |
        |---|---|---|---|
        {{table}}

        To change them, fill a `ctrl_config` from `ctrl_default_config` and pass it to `ctrl_init`.

        ## Time, missed samples, saturation, current, gains

        - **`t`** is the sample's time in seconds; the recording's starts at 0 at `ctrl_init`'s
          sample. The laws read it only where a law depends on time; `ctrl_step` requires it to
          increase. The laws' discrete-time equations assume the samples are CTRL_TS_S apart.
        - **Jitter and missed deadlines**: call `ctrl_step` once per sample period. If a step ends
          late, run the next sample at once rather than skipping it (`loop.c` does so and counts
          overruns); a sample you drop is a gap the observer does not know of, and the next
          measurement may then be refused as a jump (`CTRL_E_JUMP`). Jitter within the period does
          not matter to the laws: they see the samples, not the clock.
        - **Saturation**: `tau_out` is {clipped}.
        - **Torque and current**: `tau_out` is the joint-side torque [N·m]. The motor current is
          `tau_out / (N · k_t · η)` for your drive's gear ratio N, torque constant k_t [N·m/A] and
          efficiency η, which the scenario does not hold; what the simulation put between the torque
          and the link (its torque loop, delays, flexible joints, friction; none: an ideal torque
          source) is `simulated_drive` in `deploy.json`: {drive}.
        - **Gains and payload** are compiled in (`deploy.json` lists every parameter the laws were
          generated with); to change them, deploy again. Only the safety configuration
          (`ctrl_config`) is set at run time.

        `loop.c` is a fixed-rate loop to start from: it wakes at absolute times with
        `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, reads the sensors, calls `ctrl_step`,
        writes the torques and counts overruns; `make loop && ./loop 2` runs it for 2 s on the
        recording. Replace its `read_sample` and `write_torques` with the robot's I/O.

        ## Build and check

        ```console
        make                 # replay, timing and loop, with portable flags (CFLAGS, CC to change)
        ./replay             # recording.bin through ctrl_step: the largest |τ_C − τ_sim|; exit 3 if a sample is refused
        ./timing             # 10^6 steps: min / median / 99.9 % / max µs per step
        make strict          # -Wall -Wextra -Wpedantic -Werror (CC=gcc or CC=clang)
        make cppcheck        # cppcheck's warning, style, performance and portability checks
        make sanitize        # replay-san, timing-san: AddressSanitizer + UndefinedBehaviorSanitizer
        make fuzz            # fuzz-recording, fuzz-step: libFuzzer targets (clang)
        ```

        `recording.bin` is a simulated run of the scenario (its measurements, references and
        torques); `replay` refuses a recording of another robot or sample time. To embed the
        controller, compile `controller.c` and `laws.c` with your code.

        ## Measured bounds

        {{measured}}
        """
    )
    faults = "\n".join(
        ["| bit | name | the sample is refused when |", "|---|---|---|"]
        + [f"| {bit} | `{name}` | {when} |" for bit, name, when in FAULT_BITS]
    )
    text = text.replace("{table}", table).replace("{faults}", faults)
    return text.replace("{measured}", _measured_text(measured))


def _measured_text(measured: dict[str, Any] | None) -> str:
    if not measured:
        return (
            "Not measured yet: `sensorless-ctrl deploy` (with a build) states here the stack use of "
            "`ctrl_step` and the timing program's figures."
        )
    lines = []
    stack = measured.get("stack")
    if stack is not None:
        lines.append(
            f"- **Stack**: `ctrl_step` uses at most **{stack['bytes']} bytes** of stack (gcc `-fstack-usage`, "
            f"`-fcallgraph-info` at the package's flags: the deepest call path "
            f"{' → '.join(stack['path'])}), plus what the C library's "
            f"{', '.join(stack['external']) or 'functions'} use"
            f"{'' if stack['bounded'] else ' (a frame of dynamic size: not bounded)'}; `ctrl_init` at most "
            f"{stack['init_bytes']} bytes. The `ctrl_state` is {measured.get('state_bytes', '?')} bytes."
        )
    else:
        lines.append("- **Stack**: not measured (needs gcc's `-fstack-usage -fcallgraph-info=su`).")
    t = measured.get("timing")
    if t is not None:
        lines.append(
            f"- **Time** per `ctrl_step`, {t['steps']} steps on the recorded inputs (`./timing`), on the "
            f"machine that deployed it ({t['machine']}): min {t['min_us']:.2f}, median {t['median_us']:.2f}, "
            f"99.9 % **{t['p999_us']:.2f}**, max **{t['max_us']:.1f}** µs, against the sample time "
            f"{t['Ts_us']:g} µs. The maximum includes the operating system's preemptions: on a real-time "
            f"kernel with the control thread pinned, plan with the 99.9th percentile and measure again."
        )
    return "\n".join(lines)


def write_recording(result: Any, plant: Plant, path: str | Path, velocity: np.ndarray | None = None) -> Path:
    """Write a run as ``recording.bin`` (see the package's ``replay.c`` for the layout).

    Args:
        result: A :class:`~sensorless_ctrl.simulate.SimulationResult` of ``plant``.
        plant: The plant it ran on (names the robot).
        path: The file.
        velocity: The velocity measurements (K, nv) when the observer reads a velocity sensor.
    """
    from sensorless_ctrl.outputs import atomic_file

    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    k = len(result.t_s)
    yv = np.zeros((k, nv)) if velocity is None else np.asarray(velocity, dtype=float).reshape(k, nv)
    rows = np.hstack([result.t_s[:, None], result.y, yv, result.qd, result.dqd, result.ddqd, result.tau])
    ts = float(result.t_s[1] - result.t_s[0]) if k > 1 else float(result.meta.get("Ts_s", 0.0))
    name = robot.name.encode()[: _NAME_BYTES - 1].ljust(_NAME_BYTES, b"\0")
    header = _MAGIC + np.int64(robot_id(plant)).tobytes() + name
    header += np.array([nq, nv, k, int(velocity is not None)], dtype=np.int64).tobytes() + np.float64(ts).tobytes()
    with atomic_file(Path(path)) as tmp:
        tmp.write_bytes(header + np.ascontiguousarray(rows, dtype=np.float64).tobytes())
    return Path(path)


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)


def build_package(folder: str | Path) -> Path:
    """Compile ``replay``, ``timing`` and ``loop`` in a package folder with the C compiler (the Makefile's flags).

    Raises:
        MissingDependencyError: No C compiler.
        SensorlessCtrlError: The compiler failed.
    """
    folder = Path(folder)
    cc = c_compiler()
    if cc is None:
        raise MissingDependencyError("no C compiler found: install one (e.g. apt-get install gcc) or set $CC")
    units = ("laws", "controller", "recording")
    flags = [*DEPLOY_FLAGS, *WARNING_FLAGS]
    steps = [[cc, *flags, "-c", f"{unit}.c", "-o", f"{unit}.o"] for unit in units]
    link = [f"{unit}.o" for unit in units] + ["-lm"]
    steps += [[cc, *flags, "-o", prog, f"{prog}.c", *link] for prog in ("replay", "timing", "loop")]
    try:
        for cmd in steps:
            proc = _run(cmd, folder)
            if proc.returncode != 0:
                what = " ".join(cmd[-3:])
                raise SensorlessCtrlError(f"building {folder} failed ({what}): {proc.stderr.strip()[:2000]}")
    finally:
        for unit in units:
            (folder / f"{unit}.o").unlink(missing_ok=True)
    return folder


def _fields(line: str) -> dict[str, float]:
    words = line.split()
    return {words[i]: float(words[i + 1]) for i in range(0, len(words) - 1, 2)}


def replay(folder: str | Path, recording: str | Path | None = None, tol: float = AGREEMENT) -> ReplayReport:
    """Run the package's ``replay`` on a recording (default: its own ``recording.bin``).

    Raises:
        SensorlessCtrlError: ``replay`` refused the recording (another robot, sample time, a damaged
            file), or ``ctrl_step`` refused one of its samples (a measurement or a reference that
            its checks reject: the message names the first, its fault and its joint).
    """
    folder = Path(folder).resolve()
    rec = Path(recording) if recording is not None else folder / "recording.bin"
    proc = _run([str(folder / "replay"), str(rec.resolve()), repr(float(tol))], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(proc.stderr.strip().removeprefix("error: ") or f"replay exited {proc.returncode}")
    f = _fields(proc.stdout)
    return ReplayReport(
        int(f["samples"]),
        f["max_abs_nm"],
        f["max_tau_nm"],
        f["relative"],
        int(f["first_above"]),
        int(f["above"]),
    )


def timing(folder: str | Path, steps: int = 1_000_000) -> TimingReport:
    """Run the package's ``timing``: ``steps`` calls of ``ctrl_step`` on its recording."""
    folder = Path(folder).resolve()
    proc = _run([str(folder / "timing"), "recording.bin", str(int(steps))], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(proc.stderr.strip().removeprefix("error: ") or f"timing exited {proc.returncode}")
    f = _fields(proc.stdout)
    return TimingReport(
        int(f["steps"]),
        f["min_us"],
        f["median_us"],
        f["p999_us"],
        f["max_us"],
        f["Ts_us"] * 1e-6,
        int(f["refused"]),
        int(f["state_bytes"]),
    )


@dataclass(frozen=True)
class StackReport:
    """``ctrl_step``'s stack at the package's flags.

    Attributes:
        bytes: The largest sum of frames along a call path from ``ctrl_step`` (the package's own code).
        path: That path's functions.
        external: Functions of the C library on the paths (their frames are not counted).
        bounded: No frame of dynamic size and no recursion.
        init_bytes: The same for ``ctrl_init``.
    """

    bytes: int
    path: tuple[str, ...]
    external: tuple[str, ...]
    bounded: bool
    init_bytes: int

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready data (``deploy.json``'s ``measured.stack``)."""
        d = asdict(self)
        d["path"], d["external"] = list(self.path), list(self.external)
        return d


_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"\\n(\d+) bytes \(([a-z,]+)\)")


def stack_usage(folder: str | Path) -> StackReport | None:
    """The stack of ``ctrl_step`` and ``ctrl_init``, from gcc's call graph with frame sizes (None without gcc).

    Compiles ``controller.c`` and ``laws.c`` at the package's flags with ``-fstack-usage
    -fcallgraph-info=su`` and takes the deepest path through the call graph (the static
    functions gcc inlines are in their caller's frame, as in the package's build).
    """
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    folder = Path(folder).resolve()
    frames: dict[str, int] = {}
    dynamic: set[str] = set()
    calls: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory(prefix="sc-stack-") as tmp:
        for unit in ("controller", "laws"):
            cmd = [gcc, *DEPLOY_FLAGS, "-fstack-usage", "-fcallgraph-info=su", "-I", str(folder)]
            proc = _run([*cmd, "-c", str(folder / f"{unit}.c"), "-o", f"{unit}.o"], Path(tmp))
            if proc.returncode != 0:
                return None
            text = (Path(tmp) / f"{unit}.ci").read_text(encoding="utf-8", errors="replace")
            for node, label in _NODE.findall(text):
                title = node.rsplit(":", 1)[-1]  # a static function's title carries its file
                m = _FRAME.search(label)
                if m:
                    frames[title] = int(m.group(1))
                    if m.group(2) != "static":
                        dynamic.add(title)
            for src, dst in _EDGE.findall(text):
                calls.setdefault(src.rsplit(":", 1)[-1], []).append(dst.rsplit(":", 1)[-1])

    def deepest(fn: str, seen: tuple[str, ...]) -> tuple[int, tuple[str, ...], set[str], bool]:
        if fn in seen:  # recursion: no bound
            return 0, (), set(), False
        if fn not in frames:
            return 0, (), {fn}, True
        best, ok = 0, fn not in dynamic
        path: tuple[str, ...] = ()
        ext: set[str] = set()
        for callee in calls.get(fn, []):
            size, sub, e, b = deepest(callee, (*seen, fn))
            ext |= e
            ok = ok and b
            if size > best:
                best, path = size, sub
        return frames[fn] + best, (fn, *path), ext, ok

    if "ctrl_step" not in frames:
        return None
    size, path, external, bounded = deepest("ctrl_step", ())
    init_size, _, init_ext, init_ok = deepest("ctrl_init", ())
    return StackReport(size, path, tuple(sorted(external | init_ext)), bounded and init_ok, init_size)


@dataclass(frozen=True)
class LoopReport:
    """What the package's example loop (``./loop``) printed: its samples at the sample time, overruns, refusals."""

    samples: int
    period_us: float
    overruns: int
    behind: int
    worst_late_us: float
    refused: int


def run_loop(folder: str | Path, seconds: float = 2.0) -> LoopReport:
    """Run the package's fixed-rate example loop (``loop.c``, built by :func:`build_package`) for ``seconds``."""
    folder = Path(folder).resolve()
    proc = _run([str(folder / "loop"), repr(float(seconds)), "recording.bin"], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(proc.stderr.strip().removeprefix("error: ") or f"loop exited {proc.returncode}")
    f = _fields(proc.stdout)
    return LoopReport(
        int(f["samples"]), f["period_us"], int(f["overruns"]), int(f["behind"]), f["worst_late_us"], int(f["refused"])
    )


def measure_package(folder: str | Path, steps: int = 1_000_000) -> dict[str, Any]:
    """Measure a built package's bounds and state them in its README: ``ctrl_step``'s stack and time.

    The stack comes from gcc's ``-fstack-usage -fcallgraph-info`` at the package's flags
    (:func:`stack_usage`; None without gcc), the time from
    ``timing`` over ``steps`` steps on this machine.
    """
    import platform

    folder = Path(folder)
    info = json.loads((folder / "deploy.json").read_text(encoding="utf-8"))
    report = timing(folder, steps)
    stack = stack_usage(folder)
    machine = f"{platform.machine()}, {os.cpu_count()} cores"
    measured: dict[str, Any] = {
        "stack": None if stack is None else stack.as_dict(),
        "state_bytes": report.state_bytes,
        "timing": {
            "steps": report.steps,
            "min_us": report.min_us,
            "median_us": report.median_us,
            "p999_us": report.p999_us,
            "max_us": report.max_us,
            "Ts_us": report.Ts_s * 1e6,
            "machine": machine,
        },
    }
    info["measured"] = measured
    (folder / "deploy.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    (folder / "README.md").write_text(_readme(info, measured), encoding="utf-8")
    return measured


def record_run(run: Run, path: Path, engine: str = "compiled") -> Any:
    """Simulate ``run`` on ``engine`` and write its measurements, references and torques to ``path``."""
    from sensorless_ctrl.engine.select import run_on_engine

    result = run_on_engine(engine, run)
    plant, observer = run.plant, run.observer
    velocity = None
    if "velocity_sensor" in observer.reads:  # the sensor's readings, as the run drew them
        prep = prepare_run(run)  # the inputs the run was given, its sensor noise among them
        ops = NumpyBackend(plant.robot)
        k = len(result.t_s)
        assert prep.noise_v is not None  # drawn for an observer that reads the velocity sensor
        velocity = np.array(
            [
                plant.measure(ops, q, v, nq, nv)[1]
                for q, v, nq, nv in zip(result.q, result.v, prep.noise_q[:k], prep.noise_v[:k])
            ]
        )
    write_recording(result, plant, path, velocity)
    return result


def deploy(
    scenario: Any,
    out_dir: str | Path,
    *,
    record_s: float | None = 1.0,
    engine: str = "compiled",
    build: bool = True,
    force: bool = False,
    safe_torque: str = "gravity",
    speed_margin: float = 1.5,
    max_missed: int = 10,
    timing_steps: int = 1_000_000,
) -> DeployedController:
    """Write, build and verify the C package of a scenario's observer and controller.

    Args:
        scenario: A :class:`~sensorless_ctrl.scenario.Scenario` or the path of a scenario file.
        out_dir: The package's folder (new, or with ``force`` replaced); written whole or not at all.
        record_s: Length of the recorded run [s] (at most the scenario's duration); None: none.
        engine: The engine that records the run: "compiled" (the same traced laws: the replay is
            exact) or "python" (Pinocchio's numerics: the replay agrees until a sliding-mode law
            switches on a rounding difference, see docs/deploy.md).
        build: Compile ``replay`` and ``timing``, replay the recording, and measure the stack and
            the time of ``ctrl_step`` into the package's README (:func:`measure_package`).
        force: Replace an existing folder.
        safe_torque: The torque of a refused sample: "gravity", "hold" or "zero" (see :func:`deploy_parts`).
        speed_margin: The input checks' factor on the joints' speed limits (:func:`safety_defaults`).
        max_missed: Refused samples in a row after which ``ctrl_init`` is required.
        timing_steps: Steps of the timing measurement (0: none).

    Raises:
        ScenarioError: The scenario is not valid.
        NotCompilableError: A law does not trace.
        MissingDependencyError: ``build`` and no C compiler.
        SensorlessCtrlError: The package refuses a sample of its own recorded run (the simulated arm
            moved faster than ``speed_margin`` allows, or its reference leaves the joint limits).
    """
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.scenario import Scenario, load_scenario

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    spec = scenario.spec
    if record_s is not None and not (np.isfinite(record_s) and 0 < record_s):
        raise InvalidParameterError("record_s", record_s, "a duration > 0 s, or None")
    if isinstance(timing_steps, bool) or not isinstance(timing_steps, int | np.integer) or timing_steps < 0:
        raise InvalidParameterError("timing_steps", timing_steps, "a whole number of steps >= 0")
    duration = None if record_s is None else min(float(record_s), spec.duration_s)
    if duration is not None and duration < spec.duration_s:
        scenario = scenario.with_overrides({"duration_s": duration})
        spec = scenario.spec
    built = scenario.build()
    out = Path(out_dir)
    with staged_output(out, force) as tmp:
        package = deploy_parts(
            built.plant,
            built.observer,
            built.controller,
            spec.Ts_s,
            tmp,
            safe_torque=safe_torque,
            speed_margin=speed_margin,
            max_missed=max_missed,
        )
        if duration is not None:
            run = Run(
                built.plant,
                built.observer,
                built.controller,
                built.reference,
                duration,
                built.q0,
                None,
                spec.seed,
                spec.h_s,
                spec.Ts_s,
            )
            record_run(run, tmp / "recording.bin", engine=engine)
        report = None
        if build:
            build_package(tmp)
            if duration is not None:
                try:
                    report = replay(tmp)
                except SensorlessCtrlError as exc:
                    raise SensorlessCtrlError(
                        f"the package refuses its own recorded run: {exc}. If the simulation is right, widen "
                        "the checks (--speed-margin; docs/deploy.md, 'Bad measurements')"
                    ) from None
                if timing_steps:
                    measure_package(tmp, int(timing_steps))
    return DeployedController(
        out, package.observer, package.controller, package.nq, package.nv, package.Ts_s, package.reads_velocity, report
    )
