"""A standalone C99 controller for the robot: the observer and the controller of a scenario, at a fixed rate.

:func:`deploy` writes a folder that builds with any C99 compiler and needs nothing else (no CasADi,
no heap, fixed-size arrays in one state struct)::

    controller.h  controller.c   the fixed-rate interface (ctrl_init, ctrl_step)
    laws.h  laws.c               the observer's and the controller's equations (CasADi's C code)
    replay.c                     drives ctrl_step with a recorded run, prints max |τ_C − τ_sim|
    timing.c                     ≥ 10⁶ steps on recorded inputs: min / median / 99.9 % / max µs
    recording.bin                a simulated run of the scenario: measurements, references, τ
    Makefile  README.md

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
import subprocess
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError, SensorlessCtrlError
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.run import Run, prepare_run
from sensorless_ctrl.symbolic.backend import CasadiBackend
from sensorless_ctrl.symbolic.export import c_compiler
from sensorless_ctrl.symbolic.trace import law_name, trace_controller, trace_observer

__all__ = [
    "AGREEMENT",
    "DEPLOY_FLAGS",
    "DeployedController",
    "ReplayReport",
    "TimingReport",
    "build_package",
    "deploy",
    "deploy_parts",
    "replay",
    "robot_id",
    "timing",
    "write_recording",
]

#: Compiler flags of the package: portable (no -march), no contraction into FMA.
DEPLOY_FLAGS = ("-O2", "-std=c99", "-ffp-contract=off", "-fno-math-errno")

#: Relative agreement (max |τ_C − τ_sim| over max |τ_sim|) of a replay of the compiled engine's run:
#: the same traced expressions, evaluated in the same order with the same IEEE operations; measured
#: 0.0 on every sample (the bound leaves room for a libm of another machine between build and run).
AGREEMENT = 1e-12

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
    """

    samples: int
    max_abs_nm: float
    max_tau_nm: float
    relative: float
    first_sample: int
    samples_above: int = 0


@dataclass(frozen=True)
class TimingReport:
    """Per-step execution time of ``ctrl_step`` [µs], measured by ``timing``."""

    steps: int
    min_us: float
    median_us: float
    p999_us: float
    max_us: float
    Ts_s: float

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


def deploy_parts(
    plant: Plant, observer: Observer, controller: Controller, Ts_s: float, out_dir: str | Path
) -> DeployedController:
    """Write the C sources of ``observer`` + ``controller`` for the robot of ``plant`` into ``out_dir``.

    Raises:
        NotCompilableError: A law does not trace (its code calls numpy or Pinocchio directly).
        InvalidParameterError: The observer reads the true state, which a robot does not give.
    """
    if "truth" in observer.reads:
        raise InvalidParameterError(
            "observer", law_name(observer), "an observer of measurements (it reads the true state, which a robot lacks)"
        )
    for part in (observer, controller):
        if abs(part.dt_s - Ts_s) > 1e-12 * Ts_s:
            raise InvalidParameterError(f"{type(part).__name__}.dt_s", part.dt_s, f"the sample time {Ts_s:g} s")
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
    ]
    cg = ca.CodeGenerator("laws.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    cg.generate(str(out) + os.sep)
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
    }
    (out / "controller.h").write_text(_header(info, sizes), encoding="utf-8")
    (out / "controller.c").write_text(_source(info), encoding="utf-8")
    (out / "replay.c").write_text(_REPLAY, encoding="utf-8")
    (out / "timing.c").write_text(_TIMING, encoding="utf-8")
    (out / "Makefile").write_text(_MAKEFILE.format(flags=" ".join(DEPLOY_FLAGS)), encoding="utf-8")
    (out / "deploy.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    (out / "README.md").write_text(_readme(info), encoding="utf-8")
    return DeployedController(out, info["observer"], info["controller"], nq, nv, Ts_s, velocity)


def _params(part: Any) -> dict[str, Any]:
    try:
        described = part.describe()
    except Exception:  # a user's law may not describe itself
        return {}
    return {k: v for k, v in described.items() if isinstance(v, (int, float, str, list))}


def _header(info: dict[str, Any], sizes: dict[str, int]) -> str:
    n_o, n_c = max(1, info["n_observer"]), max(1, info["n_controller"])
    name = re.sub(r"[^A-Za-z0-9_]", "_", info["robot"])
    laws = f"{info['observer']} + {info['controller']} on {info['robot']}"
    return f"""/* Generated by sensorless_ctrl.deploy: {laws}.
 *
 * A fixed-rate controller: call ctrl_init once with the first measurement, then ctrl_step once per
 * sample, every CTRL_TS_S seconds, starting at the sample of ctrl_init (give it that measurement
 * again). No heap: all the memory is the ctrl_state you pass. Units: rad, rad/s, rad/s^2 (m for
 * prismatic joints), N*m (N); continuous joints are (cos, sin) pairs in q. See README.md.
 */
#ifndef SENSORLESS_CTRL_CONTROLLER_H
#define SENSORLESS_CTRL_CONTROLLER_H

#define CTRL_NQ {info["nq"]}
#define CTRL_NV {info["nv"]}
#define CTRL_TS_S {info["Ts_s"]!r}
#define CTRL_READS_VELOCITY {int(info["reads_velocity"])}
#define CTRL_ROBOT_ID {info["robot_id"]}LL
#define CTRL_ROBOT_NAME "{name}"
#define CTRL_N_OBSERVER {info["n_observer"]}
#define CTRL_N_CONTROLLER {info["n_controller"]}

typedef struct {{
  double obs[{n_o}];   /* observer state */
  double ctl[{n_c}];   /* controller state */
  double q_hat[CTRL_NQ];
  double v_hat[CTRL_NV];
  int fresh;          /* 1 between ctrl_init and the first ctrl_step */
  long long iw[{sizes["SZ_IW"]}];
  double w[{sizes["SZ_W"]}];
}} ctrl_state;

/* Start the observer on the first measurement (v_meas0: the velocity measurement when
 * CTRL_READS_VELOCITY, else ignored, may be NULL). Returns 0, or -1 on failure. */
int ctrl_init(ctrl_state* s, const double* q_meas0, const double* v_meas0);

/* One sample at time t [s]: the measurement, the reference (q_ref [CTRL_NQ], dq_ref and ddq_ref
 * [CTRL_NV]) -> tau_out [CTRL_NV], the torque to apply until the next sample. Returns 0; 1 if a
 * torque is not finite (hold the arm safe); -1 on failure. */
int ctrl_step(ctrl_state* s, double t, const double* q_meas, const double* v_meas, const double* q_ref,
              const double* dq_ref, const double* ddq_ref, double* tau_out);

/* The estimates of the last ctrl_init or ctrl_step. */
const double* ctrl_q_hat(const ctrl_state* s);
const double* ctrl_v_hat(const ctrl_state* s);

#define CTRL_SZ_ARG {sizes["SZ_ARG"]}
#define CTRL_SZ_RES {sizes["SZ_RES"]}

#endif
"""


def _source(info: dict[str, Any]) -> str:
    n_o, n_c = max(1, info["n_observer"]), max(1, info["n_controller"])
    v_arg = "  arg[1] = v_meas0;\n" if info["reads_velocity"] else "  (void)v_meas0;\n"
    v_step = "    arg[2] = v_meas;\n" if info["reads_velocity"] else "    (void)v_meas;\n"
    return f"""/* Generated by sensorless_ctrl.deploy: the fixed-rate interface around laws.c. */
#include <math.h>
#include <string.h>

#include "controller.h"
#include "laws.h"

int ctrl_init(ctrl_state* s, const double* q_meas0, const double* v_meas0) {{
  const double* arg[CTRL_SZ_ARG];
  double* res[CTRL_SZ_RES];
  memset(s, 0, sizeof(*s));
  arg[0] = q_meas0;
{v_arg}  res[0] = s->obs;
  res[1] = s->q_hat;
  res[2] = s->v_hat;
  if (sc_obs_start(arg, res, s->iw, s->w, 0)) return -1;
  arg[0] = s->q_hat;
  arg[1] = s->v_hat;
  res[0] = s->ctl;
  if (sc_ctl_start(arg, res, s->iw, s->w, 0)) return -1;
  s->fresh = 1;
  return 0;
}}

int ctrl_step(ctrl_state* s, double t, const double* q_meas, const double* v_meas, const double* q_ref,
              const double* dq_ref, const double* ddq_ref, double* tau_out) {{
  const double* arg[CTRL_SZ_ARG];
  double* res[CTRL_SZ_RES];
  double obs_next[{n_o}], ctl_next[{n_c}];
  int i;
  if (!s->fresh) {{ /* the sample of ctrl_init has its estimate already */
    arg[0] = s->obs;
    arg[1] = q_meas;
{v_step}    res[0] = obs_next;
    res[1] = s->q_hat;
    res[2] = s->v_hat;
    if (sc_obs_step(arg, res, s->iw, s->w, 0)) return -1;
    memcpy(s->obs, obs_next, sizeof(obs_next));
  }} else {{
    (void)q_meas;
  }}
  s->fresh = 0;
  arg[0] = s->ctl;
  arg[1] = &t;
  arg[2] = s->q_hat;
  arg[3] = s->v_hat;
  arg[4] = q_ref;
  arg[5] = dq_ref;
  arg[6] = ddq_ref;
  res[0] = ctl_next;
  res[1] = tau_out;
  if (sc_ctl_step(arg, res, s->iw, s->w, 0)) return -1;
  memcpy(s->ctl, ctl_next, sizeof(ctl_next));
  for (i = 0; i < CTRL_NV; ++i)
    if (!isfinite(tau_out[i])) return 1;
  return 0;
}}

const double* ctrl_q_hat(const ctrl_state* s) {{ return s->q_hat; }}
const double* ctrl_v_hat(const ctrl_state* s) {{ return s->v_hat; }}
"""


_RECORDING_C = r"""
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "controller.h"

/* recording.bin: "SCREC001", int64 robot id, 32-byte robot name, int64 nq, nv, samples,
 * has_velocity, double Ts; then per sample t, y[nq], y_v[nv], q_ref[nq], dq_ref[nv], ddq_ref[nv],
 * tau_sim[nv] (doubles, this machine's byte order). */
#define ROW (1 + 2 * CTRL_NQ + 4 * CTRL_NV)

static double* load_recording(const char* path, long long* samples) {
  FILE* f = fopen(path, "rb");
  char magic[8], name[33];
  long long id, nq, nv, n, has_v;
  double ts;
  double* rows;
  if (!f) {
    fprintf(stderr, "error: cannot open %s\n", path);
    exit(2);
  }
  memset(name, 0, sizeof(name));
  if (fread(magic, 1, 8, f) != 8 || memcmp(magic, "SCREC001", 8) != 0 || fread(&id, 8, 1, f) != 1 ||
      fread(name, 1, 32, f) != 32 || fread(&nq, 8, 1, f) != 1 || fread(&nv, 8, 1, f) != 1 ||
      fread(&n, 8, 1, f) != 1 || fread(&has_v, 8, 1, f) != 1 || fread(&ts, 8, 1, f) != 1) {
    fprintf(stderr, "error: %s is not a recording of sensorless_ctrl (bad header)\n", path);
    exit(2);
  }
  if (id != CTRL_ROBOT_ID || nq != CTRL_NQ || nv != CTRL_NV) {
    fprintf(stderr,
            "error: %s is a recording of robot '%s' (id %lld, nq = %lld, nv = %lld); this controller is "
            "built for '%s' (id %lld, nq = %d, nv = %d)\n",
            path, name, id, nq, nv, CTRL_ROBOT_NAME, (long long)CTRL_ROBOT_ID, CTRL_NQ, CTRL_NV);
    exit(2);
  }
  if (ts != CTRL_TS_S) {
    fprintf(stderr, "error: %s was sampled every %g s; this controller runs every %g s\n", path, ts, CTRL_TS_S);
    exit(2);
  }
  if (CTRL_READS_VELOCITY && !has_v) {
    fprintf(stderr, "error: %s holds no velocity measurement, which this controller's observer reads\n", path);
    exit(2);
  }
  if (n < 1) {
    fprintf(stderr, "error: %s holds no sample\n", path);
    exit(2);
  }
  rows = (double*)malloc((size_t)n * ROW * sizeof(double)); /* the harness's buffer, not the controller's */
  if (!rows || fread(rows, sizeof(double), (size_t)n * ROW, f) != (size_t)n * ROW) {
    fprintf(stderr, "error: %s is cut short (%lld samples announced)\n", path, n);
    exit(2);
  }
  fclose(f);
  *samples = n;
  return rows;
}

#define T(r) ((r)[0])
#define Y(r) ((r) + 1)
#define YV(r) ((r) + 1 + CTRL_NQ)
#define QR(r) ((r) + 1 + CTRL_NQ + CTRL_NV)
#define DQR(r) ((r) + 1 + 2 * CTRL_NQ + CTRL_NV)
#define DDQR(r) ((r) + 1 + 2 * CTRL_NQ + 2 * CTRL_NV)
#define TAU(r) ((r) + 1 + 2 * CTRL_NQ + 3 * CTRL_NV)
"""

_REPLAY = (
    "/* Generated by sensorless_ctrl.deploy: replay a recorded run through ctrl_step. */\n"
    "#include <math.h>\n"
    + _RECORDING_C
    + r"""
int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : "recording.bin";
  double tol = argc > 2 ? atof(argv[2]) : 1e-12;
  long long n, k, first = -1, above = 0, j;
  double* rows = load_recording(path, &n);
  double* diff = (double*)malloc((size_t)n * sizeof(double)); /* the harness's, not the controller's */
  double tau[CTRL_NV], max_abs = 0.0, max_tau = 0.0;
  int i, status;
  if (!diff) return 1;
  ctrl_state s;
  if (ctrl_init(&s, Y(rows), YV(rows)) != 0) {
    fprintf(stderr, "error: ctrl_init failed\n");
    return 1;
  }
  for (k = 0; k < n; ++k) {
    const double* r = rows + k * ROW;
    status = ctrl_step(&s, T(r), Y(r), YV(r), QR(r), DQR(r), DDQR(r), tau);
    if (status < 0) {
      fprintf(stderr, "error: ctrl_step failed at sample %lld\n", k);
      return 1;
    }
    for (i = 0; i < CTRL_NV; ++i) {
      double d = fabs(tau[i] - TAU(r)[i]);
      if (!(d <= max_abs)) max_abs = d; /* NaN propagates */
      if (fabs(TAU(r)[i]) > max_tau) max_tau = fabs(TAU(r)[i]);
    }
    diff[k] = 0.0;
    for (i = 0; i < CTRL_NV; ++i)
      if (!(fabs(tau[i] - TAU(r)[i]) <= diff[k])) diff[k] = fabs(tau[i] - TAU(r)[i]);
  }
  for (j = 0; j < n; ++j) /* relative to the run's largest torque */
    if (!(diff[j] <= tol * (max_tau > 0 ? max_tau : 1.0))) {
      if (first < 0) first = j;
      ++above;
    }
  printf("samples %lld max_abs_nm %.17g max_tau_nm %.17g relative %.17g first_above %lld above %lld\n", n, max_abs,
         max_tau, max_tau > 0 ? max_abs / max_tau : max_abs, first, above);
  free(diff);
  free(rows);
  return 0;
}
"""
)

_TIMING = (
    "/* Generated by sensorless_ctrl.deploy: ctrl_step's execution time on recorded inputs. */\n"
    "#define _POSIX_C_SOURCE 199309L\n"
    "#include <time.h>\n"
    + _RECORDING_C
    + r"""
#define BIN_NS 10
#define BINS 100000 /* up to 1 ms in 10 ns bins; slower steps are counted in the last */
static long long hist[BINS];

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}

static double quantile(long long steps, double q) {
  long long want = (long long)(q * (double)(steps - 1)), seen = 0;
  int b;
  for (b = 0; b < BINS; ++b) {
    seen += hist[b];
    if (seen > want) return (b + 0.5) * BIN_NS * 1e-3;
  }
  return BINS * BIN_NS * 1e-3;
}

int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : "recording.bin";
  long long steps = argc > 2 ? atoll(argv[2]) : 1000000, n, k, done = 0;
  double* rows = load_recording(path, &n);
  double tau[CTRL_NV], lo = 1e300, hi = 0.0, sink = 0.0;
  ctrl_state s;
  if (steps < 1) steps = 1;
  while (done < steps) { /* the recording over and over, each pass from ctrl_init */
    ctrl_init(&s, Y(rows), YV(rows));
    for (k = 0; k < n && done < steps; ++k, ++done) {
      const double* r = rows + k * ROW;
      double t0 = now_ns(), dt;
      long long b;
      ctrl_step(&s, T(r), Y(r), YV(r), QR(r), DQR(r), DDQR(r), tau);
      dt = now_ns() - t0;
      sink += tau[0];
      b = (long long)(dt / BIN_NS);
      hist[b < BINS ? b : BINS - 1] += 1;
      if (dt < lo) lo = dt;
      if (dt > hi) hi = dt;
    }
  }
  printf("steps %lld min_us %.3f median_us %.3f p999_us %.3f max_us %.3f Ts_us %.3f\n", steps, lo * 1e-3,
         quantile(steps, 0.5), quantile(steps, 0.999), hi * 1e-3, CTRL_TS_S * 1e6);
  free(rows);
  return sink == 12345.678 ? 3 : 0; /* keeps the torques live */
}
"""
)

_MAKEFILE = """# Generated by sensorless_ctrl.deploy. Portable flags: no -march, no FMA contraction.
CC ?= cc
CFLAGS ?= {flags}

all: replay timing

%.o: %.c controller.h laws.h
\t$(CC) $(CFLAGS) -c $< -o $@

replay: replay.o controller.o laws.o
\t$(CC) $(CFLAGS) -o $@ $^ -lm

timing: timing.o controller.o laws.o
\t$(CC) $(CFLAGS) -o $@ $^ -lm

clean:
\trm -f replay timing *.o

.PHONY: all clean
"""


def _readme(info: dict[str, Any]) -> str:
    limits = ", ".join("none" if x is None else f"{x:g}" for x in info["effort_limit"])
    velocity = (
        "`v_meas` is the joint velocity measurement [rad/s] (this observer reads a velocity sensor)."
        if info["reads_velocity"]
        else "`v_meas` is ignored (may be `NULL`): the observer estimates the velocity from positions."
    )
    clipped = f"clipped at the effort limits ({limits})" if info["saturate"] else "not clipped"
    return textwrap.dedent(
        f"""\
        # {info["observer"]} + {info["controller"]} on {info["robot"]}, in C

        Generated by `sensorless-ctrl deploy` (`sensorless_ctrl.deploy`). Self-contained C99:
        no CasADi, no heap, fixed-size arrays; all the memory is the `ctrl_state` you pass.

        ## Interface (`controller.h`)

        ```c
        ctrl_state s;
        ctrl_init(&s, q_meas0, v_meas0);                      /* once, at the first sample */
        /* then once per sample, every CTRL_TS_S = {info["Ts_s"]:g} s, starting at that same sample: */
        ctrl_step(&s, t, q_meas, v_meas, q_ref, dq_ref, ddq_ref, tau_out);
        ```

        - `q_meas`, `q_ref`: joint configuration, {info["nq"]} values [rad, m; a continuous joint is a (cos, sin) pair].
        - `dq_ref` [rad/s], `ddq_ref` [rad/s²]: {info["nv"]} values each.
        - {velocity}
        - `tau_out`: {info["nv"]} joint torques [N·m, N] to hold until the next sample,
          {clipped}, as the simulation applied them.
        - `ctrl_step` returns 0; 1 if a torque is not finite (hold the arm safe); -1 on failure.
        - Joints, in order: {", ".join(info["joints"])}.

        The observer's state has {info["n_observer"]} values, the controller's {info["n_controller"]}; their
        parameters are in `deploy.json`.

        ## Build and check

        ```console
        make                 # replay and timing, with portable flags (CFLAGS, CC to change)
        ./replay             # recording.bin through ctrl_step: the largest |τ_C − τ_sim|
        ./timing             # 10^6 steps: min / median / 99.9 % / max µs per step
        ```

        `recording.bin` is a simulated run of the scenario (its measurements, references and
        torques); `replay` refuses a recording of another robot or sample time. To embed the
        controller, compile `controller.c` and `laws.c` with your code.
        """
    )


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
    """Compile ``replay`` and ``timing`` in a package folder with the system's C compiler (the Makefile's flags).

    Raises:
        MissingDependencyError: No C compiler.
        SensorlessCtrlError: The compiler failed.
    """
    folder = Path(folder)
    cc = c_compiler()
    if cc is None:
        raise MissingDependencyError("no C compiler found: install one (e.g. apt-get install gcc) or set $CC")
    steps = [[cc, *DEPLOY_FLAGS, "-c", f"{unit}.c", "-o", f"{unit}.o"] for unit in ("laws", "controller")]
    link = ["controller.o", "laws.o", "-lm"]
    steps += [[cc, *DEPLOY_FLAGS, "-o", prog, f"{prog}.c", *link] for prog in ("replay", "timing")]
    try:
        for cmd in steps:
            proc = _run(cmd, folder)
            if proc.returncode != 0:
                what = " ".join(cmd[-3:])
                raise SensorlessCtrlError(f"building {folder} failed ({what}): {proc.stderr.strip()[:2000]}")
    finally:
        for unit in ("laws", "controller"):
            (folder / f"{unit}.o").unlink(missing_ok=True)
    return folder


def _fields(line: str) -> dict[str, float]:
    words = line.split()
    return {words[i]: float(words[i + 1]) for i in range(0, len(words) - 1, 2)}


def replay(folder: str | Path, recording: str | Path | None = None, tol: float = AGREEMENT) -> ReplayReport:
    """Run the package's ``replay`` on a recording (default: its own ``recording.bin``).

    Raises:
        SensorlessCtrlError: ``replay`` refused the recording (another robot, sample time, a damaged file).
    """
    folder = Path(folder).resolve()
    rec = Path(recording) if recording is not None else folder / "recording.bin"
    proc = _run([str(folder / "replay"), str(rec.resolve()), repr(float(tol))], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(proc.stderr.strip().removeprefix("error: ") or f"replay exited {proc.returncode}")
    f = _fields(proc.stdout)
    return ReplayReport(int(f["samples"]), f["max_abs_nm"], f["max_tau_nm"], f["relative"], int(f["first_above"]))


def timing(folder: str | Path, steps: int = 1_000_000) -> TimingReport:
    """Run the package's ``timing``: ``steps`` calls of ``ctrl_step`` on its recording."""
    folder = Path(folder).resolve()
    proc = _run([str(folder / "timing"), "recording.bin", str(int(steps))], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(proc.stderr.strip() or f"timing exited {proc.returncode}")
    f = _fields(proc.stdout)
    return TimingReport(int(f["steps"]), f["min_us"], f["median_us"], f["p999_us"], f["max_us"], f["Ts_us"] * 1e-6)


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
) -> DeployedController:
    """Write, build and verify the C package of a scenario's observer and controller.

    Args:
        scenario: A :class:`~sensorless_ctrl.scenario.Scenario` or the path of a scenario file.
        out_dir: The package's folder (new, or with ``force`` replaced); written whole or not at all.
        record_s: Length of the recorded run [s] (at most the scenario's duration); None: none.
        engine: The engine that records the run: "compiled" (the same traced laws: the replay is
            exact) or "python" (Pinocchio's numerics: the replay agrees until a sliding-mode law
            switches on a rounding difference, see docs/deploy.md).
        build: Compile ``replay`` and ``timing`` and replay the recording.
        force: Replace an existing folder.

    Raises:
        ScenarioError: The scenario is not valid.
        NotCompilableError: A law does not trace.
        MissingDependencyError: ``build`` and no C compiler.
    """
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.scenario import Scenario, load_scenario

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    spec = scenario.spec
    if record_s is not None and not (np.isfinite(record_s) and 0 < record_s):
        raise InvalidParameterError("record_s", record_s, "a duration > 0 s, or None")
    duration = None if record_s is None else min(float(record_s), spec.duration_s)
    if duration is not None and duration < spec.duration_s:
        scenario = scenario.with_overrides({"duration_s": duration})
        spec = scenario.spec
    built = scenario.build()
    out = Path(out_dir)
    with staged_output(out, force) as tmp:
        package = deploy_parts(built.plant, built.observer, built.controller, spec.Ts_s, tmp)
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
                report = replay(tmp)
    return DeployedController(
        out, package.observer, package.controller, package.nq, package.nv, package.Ts_s, package.reads_velocity, report
    )
