"""C code for a batch of runs at once: one SX function evaluated on B lanes, SIMD across runs.

CasADi's own code generator writes one evaluation per call, and ``map`` over B runs writes a
loop of B calls: the compiler then has nothing to vectorise (measured: 1.0× to 1.05× per core,
see ``benchmarks/bench_sweep.py``). Here the SX function's instruction list (the same list
CasADi's virtual machine runs) is written out once, each instruction as a loop over the B lanes
of a work array ``w[i][B]``. Every lane is one run, so the compiler turns each instruction into
one vector instruction (AVX2: 4 doubles) and a core advances B runs in about the time of one.

The arithmetic of a lane is the same whatever B: the code is compiled with
``-ffp-contract=off`` (no fused multiply-add, whose use could differ between the vector and the
scalar code), so a run's numbers do not depend on the batch it is computed in; a test checks it.

Layout (C order): the state ``x[n_x][B]``, the inputs ``U[n_steps][n_u][B]``, the outputs
``Y[n_steps][n_y][B]``; :func:`generate` writes ``rollout(x0, U, x_end, Y, n_steps)``.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
from collections.abc import Sequence

import casadi as ca

from sensorless_ctrl.errors import InvalidParameterError, NotCompilableError

__all__ = [
    "ACC_SLOTS",
    "COMPILE_FLAGS",
    "ENGINE_COMPILERS",
    "MAX_BANDS",
    "MAX_SWITCHES",
    "MAX_TERMS",
    "NOISE_KINDS",
    "N_PAR",
    "OPT_LEVELS",
    "PAR_ROWS",
    "STREAM_I",
    "STREAM_P",
    "SUPPORTED_OPERATIONS",
    "acc_offsets",
    "compile_flags",
    "compiler_signature",
    "engine_compiler",
    "engine_sources",
    "generate",
    "generate_units",
    "npyrandom_library",
    "opt_level",
    "plant_sources",
    "stream_f_rows",
    "target_isa",
]

#: Flags for the generated code: optimised for this machine, no contraction into FMA (see above).
#: The optimisation level is :func:`opt_level`'s, per lane count.
COMPILE_FLAGS = ("-O2", "-march=native", "-ffp-contract=off", "-fno-math-errno")

#: Optimisation level per lane count, chosen by ``benchmarks/bench_compile.py`` (compile time
#: against µs per run-step, every level giving the same numbers); lane counts not listed use -O2.
OPT_LEVELS = {1: "-O2", 2: "-O2", 4: "-O2", 8: "-O2"}


def opt_level(lanes: int) -> str:
    """The optimisation flag the engine compiles ``lanes`` lanes with (see :data:`OPT_LEVELS`)."""
    return OPT_LEVELS.get(lanes, "-O2")


def target_isa() -> str:
    """The instruction set the engines are built for: ``$SENSORLESS_CTRL_MARCH``, or ``native``.

    Setting it (e.g. ``x86-64-v2``) builds the engines for a generic CPU: a cheap stand-in for
    another machine, used to check that nothing depends on one CPU's last digits.
    """
    value = os.environ.get("SENSORLESS_CTRL_MARCH", "").strip() or "native"
    if not re.fullmatch(r"[A-Za-z0-9_.+-]+", value):
        raise InvalidParameterError("SENSORLESS_CTRL_MARCH", value, "a -march value such as native or x86-64-v2")
    return value


def compile_flags(lanes: int | None = None) -> tuple[str, ...]:
    """:data:`COMPILE_FLAGS` with ``-march`` set by :func:`target_isa` and, given ``lanes``, its :func:`opt_level`."""
    march = f"-march={target_isa()}"
    flags = tuple(march if flag.startswith("-march=") else flag for flag in COMPILE_FLAGS)
    if lanes is not None:
        flags = tuple(opt_level(lanes) if flag.startswith("-O") else flag for flag in flags)
    return flags


#: The compilers the compiled engine builds with when ``$CC`` is not set, the first found on the
#: PATH. Clang's build of the generated rollout ran 25-35 % faster at 8 lanes, and its cold build
#: about 20 % sooner, than GCC's on these machines (``benchmarks/bench_compile.py`` run with
#: ``CC=clang`` and ``CC=gcc``), with the same numbers bit for bit: the arithmetic is IEEE's with
#: no contraction (``-ffp-contract=off``) in both, and the quick study's 535 records and its
#: outputs were identical. Exported code and the deployed package keep ``$CC`` or ``cc``.
ENGINE_COMPILERS = ("clang", "cc")


def engine_compiler() -> str | None:
    """The compiled engine's C compiler: ``$CC`` when set, else the first of :data:`ENGINE_COMPILERS` found."""
    from sensorless_ctrl.symbolic.export import c_compiler

    if os.environ.get("CC"):
        return c_compiler()
    for name in ENGINE_COMPILERS:
        found = shutil.which(name)
        if found:
            return found
    return None


@functools.lru_cache(maxsize=8)
def compiler_signature(cc: str | None) -> str:
    """The compiler in a library's key: its path and the first line of its ``--version``."""
    if cc is None:
        return ""
    try:
        done = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return cc
    return f"{cc} {done.stdout.strip().splitlines()[0] if done.stdout.strip() else ''}"


@functools.lru_cache(maxsize=1)
def npyrandom_library() -> str | None:
    """The path of numpy's static library of its distributions (``numpy/random/lib/libnpyrandom.a``), or None.

    numpy ships it for C code that draws from its generators (numpy's "C API for random"); the
    streamed rollout links it to draw Gaussian noise exactly as ``Generator.normal`` does. It is
    used once a small library linked with it has been built and loaded here (once per process);
    without it, runs with Gaussian noise are fed their noise as arrays.
    """
    import ctypes
    import tempfile

    import numpy as np

    path = os.path.join(os.path.dirname(np.random.__file__), "lib", "libnpyrandom.a")
    cc = engine_compiler()  # the compiler that links it into the rollouts
    if not os.path.isfile(path) or cc is None:
        return None
    probe = "typedef struct bitgen bitgen_t; double random_standard_normal(bitgen_t*);\n"
    probe += "double draw(bitgen_t* g) { return random_standard_normal(g); }\n"
    with tempfile.TemporaryDirectory(prefix="sc-npyrandom-") as tmp:
        src, lib = os.path.join(tmp, "probe.c"), os.path.join(tmp, "libprobe.so")
        with open(src, "w", encoding="utf-8") as fh:
            fh.write(probe)
        cmd = [cc, "-O1", "-fPIC", "-shared", src, path, "-o", lib, "-lm"]
        if subprocess.run(cmd, capture_output=True, check=False).returncode != 0:
            return None
        try:
            ctypes.CDLL(lib)
        except OSError:
            return None
    return path


#: Instructions per generated C function (see :func:`generate`).
CHUNK = 500


def _op(name: str) -> int:
    return int(getattr(ca, name))


#: Operation → C expression on whole vectors of B lanes (GCC/Clang vector extensions); a, b are
#: the inputs' work entries. Comparisons give masks of -1/0, turned into 1.0/0.0.
_BINARY = {
    "OP_ADD": "{a} + {b}",
    "OP_SUB": "{a} - {b}",
    "OP_MUL": "{a} * {b}",
    "OP_DIV": "{a} / {b}",
    "OP_POW": "v_pow({a}, {b})",
    "OP_CONSTPOW": "v_pow({a}, {b})",
    "OP_LT": "__builtin_convertvector(-({a} < {b}), vd)",
    "OP_LE": "__builtin_convertvector(-({a} <= {b}), vd)",
    "OP_EQ": "__builtin_convertvector(-({a} == {b}), vd)",
    "OP_NE": "__builtin_convertvector(-({a} != {b}), vd)",
    "OP_AND": "__builtin_convertvector(-(({a} != 0.0) & ({b} != 0.0)), vd)",
    "OP_OR": "__builtin_convertvector(-(({a} != 0.0) | ({b} != 0.0)), vd)",
    "OP_IF_ELSE_ZERO": "(vd)((vl)({b}) & ({a} != 0.0))",
    "OP_FMIN": "v_fmin({a}, {b})",
    "OP_FMAX": "v_fmax({a}, {b})",
    "OP_ATAN2": "v_atan2({a}, {b})",
    "OP_COPYSIGN": "v_copysign({a}, {b})",
    "OP_FMOD": "v_fmod({a}, {b})",
    "OP_HYPOT": "v_hypot({a}, {b})",
}
_UNARY = {
    "OP_ASSIGN": "{a}",
    "OP_NEG": "-{a}",
    "OP_SQ": "{a} * {a}",
    "OP_TWICE": "{a} + {a}",
    "OP_INV": "ONE / {a}",
    "OP_SQRT": "v_sqrt({a})",
    "OP_FABS": "v_fabs({a})",
    "OP_FLOOR": "v_floor({a})",
    "OP_CEIL": "v_ceil({a})",
    "OP_EXP": "v_exp({a})",
    "OP_LOG": "v_log({a})",
    "OP_SIN": "v_sin({a})",
    "OP_COS": "v_cos({a})",
    "OP_TAN": "v_tan({a})",
    "OP_ASIN": "v_asin({a})",
    "OP_ACOS": "v_acos({a})",
    "OP_ATAN": "v_atan({a})",
    "OP_SINH": "v_sinh({a})",
    "OP_COSH": "v_cosh({a})",
    "OP_TANH": "v_tanh({a})",
    "OP_NOT": "__builtin_convertvector(-({a} == 0.0), vd)",
    "OP_SIGN": "v_sign({a})",
}
_LANEWISE_1 = (
    "sqrt",
    "fabs",
    "floor",
    "ceil",
    "exp",
    "log",
    "sin",
    "cos",
    "tan",
    "asin",
    "acos",
    "atan",
    "sinh",
    "cosh",
    "tanh",
)
_LANEWISE_2 = ("pow", "fmin", "fmax", "atan2", "copysign", "fmod", "hypot")

#: The SX operations the generator writes (others make :func:`generate` refuse the function).
SUPPORTED_OPERATIONS = tuple(sorted({*_BINARY, *_UNARY, "OP_CONST", "OP_INPUT", "OP_OUTPUT"}))


def _prelude(lanes: int) -> list[str]:
    """Types and lane-wise helpers (a loop of B libm calls, which the compiler vectorises where it can)."""
    lines = [
        f"#define B {lanes}",
        "typedef double vd __attribute__((vector_size(8 * B)));",
        "typedef long long vl __attribute__((vector_size(8 * B)));",
        "static const vd ONE = {" + ", ".join(["1.0"] * lanes) + "};",
    ]
    for f in _LANEWISE_1:
        lines.append(
            f"static inline vd v_{f}(vd a) {{ vd r; for (int i = 0; i < B; ++i) r[i] = {f}(a[i]); return r; }}"
        )
    for f in _LANEWISE_2:
        lines.append(
            f"static inline vd v_{f}(vd a, vd b) {{ vd r; for (int i = 0; i < B; ++i) r[i] = {f}(a[i], b[i]); "
            "return r; }"
        )
    lines.append(
        "static inline vd v_sign(vd a) { vd r; for (int i = 0; i < B; ++i) "
        "r[i] = a[i] < 0.0 ? -1.0 : (a[i] > 0.0 ? 1.0 : a[i]); return r; }"
    )
    return lines


def generate(fn: ca.Function, lanes: int) -> str:
    """C source of ``rollout(x0, U, x_end, Y, n_steps)`` for a sample function ``fn: (x, u) → (x_next, y)``.

    Args:
        fn: An SX function of two dense column inputs (x, u) and two outputs (x_next, y), with
            ``x_next`` the size of ``x``.
        lanes: B, the runs advanced together.

    Raises:
        NotCompilableError: ``fn`` is not an SX function of that form, or uses an operation the
            generator does not write.
    """
    return "\n".join(generate_units(fn, lanes, 1))


#: The accumulators of the streamed metrics, per lane: slot name → number of entries (nv: one per joint).
#: ``S_*`` are sums, ``P_*`` the previous sample's values (for the trapezoids), ``R_*`` sums of squares
#: over the "after" window, ``K_*`` peaks.
ACC_SLOTS = (
    ("S_IAE", "nv"), ("S_ISE", "nv"), ("S_ITAE", "nv"), ("S_EFF", "nv"), ("S_TV", "nv"),
    ("P_ABS", "nv"), ("P_SQ", "nv"), ("P_TABS", "nv"), ("P_TAU2", "nv"), ("P_TAU", "nv"),
    ("R_E", "nv"), ("K_E", "nv"), ("CONV", "nv"), ("OUT_LAST", "nv"), ("EVER_OUT", "nv"),
    ("K_TAU", "nv"), ("R_EQ", "nv"), ("R_EV", "nv"), ("K_EV", "nv"),
    ("T_IAE", 1), ("T_PREV", 1), ("T_R", 1), ("T_K", 1),
    ("N_AFTER", 1), ("PREV_T", 1), ("BAD_K", 1), ("BAD_J", 1), ("BAD_WHY", 1), ("BAD_V", 1),
    ("BC_CONV", "bands"), ("BC_OUT", "bands"), ("BC_EVER", "bands"), ("K_HELD", 1), ("N_HELD", 1),
    ("HE1", "nv"), ("HE2", "nv"), ("HT1", "nv"), ("HT2", "nv"), ("P_EH", "nv"), ("P_TH", "nv"),
    ("C_E2", "nv"), ("C_T2", "nv"), ("C_DE2", "nv"), ("C_ZC", "nv"), ("C_TV", "nv"),
    ("C_T0", 1), ("C_N", 1),
)  # fmt: skip
#: ``HE*``, ``HT*``: the chattering high-pass's state (error, torque; metrics.chatter_filter),
#: ``P_EH``, ``P_TH`` its previous outputs, ``C_*`` its sums from t_settle on (squares, squared
#: differences, zero crossings, |Δτ|), ``C_T0`` the window's first time, ``C_N`` its samples.
#: Convergence times at up to this many more bands (each nv entries per slot above).
MAX_BANDS = 8
#: The inputs that ``rollout_stream`` makes itself, per lane (see :func:`_stream`): rows of its
#: pointer, integer and real arrays ``P[..][B]``, ``I[..][B]``, ``F[..][B]``. A disturbance of up
#: to MAX_TERMS terms amplitude × shape(t) is summed in C from the terms' shapes; a payload of up
#: to MAX_SWITCHES switches is held in C; the noise is drawn in C from the run's own numpy generators.
MAX_TERMS = 8
MAX_SWITCHES = 16
STREAM_P = ("qd", "dqd", "ddqd", "bitgen_q", "bitgen_v", "grid", *(f"shape{i}" for i in range(MAX_TERMS)))
STREAM_I = ("n_valid", "ref0", "ref_rows", "h0", "h_rows", "n_terms", "q_kind", "v_kind", "n_switches",
            *(f"switch_step{i}" for i in range(MAX_SWITCHES)))  # fmt: skip
#: Noise kinds of ``q_kind``, ``v_kind``: none, uniform (lo + range × U[0, 1)), Gaussian (lo + range × N(0, 1)).
NOISE_KINDS = {"none": 0, "uniform": 1, "gaussian": 2}


def stream_f_rows(nv: int) -> tuple[str, ...]:
    """The rows of ``rollout_stream``'s real array: sample time, noise, payload, switch masses, term amplitudes."""
    return (
        "Ts", "q_lo", "q_range", "v_lo", "v_range", "payload0",
        *(f"switch_mass{i}" for i in range(MAX_SWITCHES)),
        *(f"amp{t}_{j}" for t in range(MAX_TERMS) for j in range(nv)),
    )  # fmt: skip


#: Rows of the per-lane parameters ``par[N_PAR][B]``: band, start of the "after" window, squared speed
#: bound, start of the "held" peak, number of extra bands, envelope window [samples], envelope rows,
#: the chattering high-pass's coefficients (b0, b1, b2, a1, a2) and steady state per unit input (z1,
#: z2), then the extra bands.
PAR_ROWS = ("band", "start", "vb2", "held_start", "n_bands", "env_step", "env_rows",
            "hp_b0", "hp_b1", "hp_b2", "hp_a1", "hp_a2", "hp_z1", "hp_z2")  # fmt: skip
N_PAR = len(PAR_ROWS) + MAX_BANDS


def acc_offsets(nv: int) -> dict[str, tuple[int, int]]:
    """Slot name → (first, end) row of the accumulator array ``acc[rows][B]`` (see :data:`ACC_SLOTS`)."""
    out, row = {}, 0
    for name, size in ACC_SLOTS:
        n = nv if size == "nv" else MAX_BANDS * nv if size == "bands" else int(size)
        out[name] = (row, row + n)
        row += n
    return out


def _accumulator(layout: dict[str, tuple[int, int]], n_y: int, n_u: int) -> list[str]:
    """C of ``accumulate``: one sample's contribution to every lane's metrics, as numpy computes them.

    Each sum runs sample after sample, as numpy's reductions along the samples axis do, each term
    written as :func:`~sensorless_ctrl.metrics.compute_metrics` writes it (trapezoid terms
    ``d * (y1 + y0) / 2.0``), so that the streamed metrics equal the Python ones (a test holds them
    to 1e-12). The first non-finite output or speed above the bound stops a lane (BAD_K, BAD_J).
    """
    nv = layout["y.e"][1] - layout["y.e"][0]
    off = acc_offsets(nv)
    lines = [f"#define NV {nv}", f"#define NY {n_y}", f"#define NU {n_u}", f"#define NPAR0 {len(PAR_ROWS)}"]
    lines += [f"#define {name} {a}" for name, (a, _) in off.items()]
    lines.append(f"#define N_ACC {sum(b - a for a, b in off.values())}")
    y = {name: layout[name][0] for name in ("y.q", "y.v", "y.tau", "y.v_hat", "y.e", "y.e_hat_q", "y.p", "y.pd")}
    t_col = layout["u.t"][0]
    lines += [
        "#define A(slot, j) acc[((slot) + (j)) * B + i]",
        "static void accumulate(const double* y, const double* u, double* acc, long long k,",
        "                       const long long* n_valid, const double* par, double* env) {",
        "  for (int i = 0; i < B; ++i) {",
        "    if (k >= n_valid[i] || A(BAD_K, 0) >= 0.0) continue;",
        "    const double band = par[i], start = par[B + i], vb2 = par[2 * B + i];",
        "    const double held_start = par[3 * B + i];",
        "    const int n_bands = (int)par[4 * B + i];",
        "    const long long env_step = (long long)par[5 * B + i], env_rows = (long long)par[6 * B + i];",
        "    const long long env_row = env_step <= 0 ? -1 : (k == 0 ? 0 : 1 + (k - 1) / env_step);",
        "    const double hb0 = par[7 * B + i], hb1 = par[8 * B + i], hb2 = par[9 * B + i];",
        "    const double ha1 = par[10 * B + i], ha2 = par[11 * B + i], hz1 = par[12 * B + i], hz2 = par[13 * B + i];",
        f"    const double t = u[{t_col} * B + i];",
        "    double vv = 0.0; int finite = 1, jbad = -1;",
        "    for (int r = 0; r < NY; ++r) if (!isfinite(y[r * B + i])) { finite = 0; if (jbad < 0) jbad = r; }",
        f"    for (int j = 0; j < NV; ++j) vv += y[({y['y.v']} + j) * B + i] * y[({y['y.v']} + j) * B + i];",
        "    if (!finite || !(vv < vb2)) {",
        "      A(BAD_K, 0) = (double)k; A(BAD_WHY, 0) = finite ? 1.0 : 2.0; A(BAD_V, 0) = sqrt(vv);",
        "      int jmax = 0; double vmax = -1.0;",
        f"      for (int j = 0; j < NV; ++j) {{ double w = fabs(y[({y['y.v']} + j) * B + i]);"
        " if (!(w <= vmax)) { vmax = w; jmax = j; } }",
        "      A(BAD_J, 0) = finite ? (double)jmax : (double)jbad;",
        "      continue;",
        "    }",
        "    const int after = t >= start;",
        "    const double d = t - A(PREV_T, 0);",
        "    for (int j = 0; j < NV; ++j) {",
        f"      const double e = y[({y['y.e']} + j) * B + i], a = fabs(e), sq = e * e, ta = t * a;",
        f"      const double tau = y[({y['y.tau']} + j) * B + i], tau2 = tau * tau, tau_prev = A(P_TAU, j);",
        f"      const double eq = y[({y['y.e_hat_q']} + j) * B + i];",
        f"      const double ev = y[({y['y.v']} + j) * B + i] - y[({y['y.v_hat']} + j) * B + i];",
        "      if (k > 0) {",
        "        A(S_IAE, j) = A(S_IAE, j) + d * (a + A(P_ABS, j)) / 2.0;",
        "        A(S_ISE, j) = A(S_ISE, j) + d * (sq + A(P_SQ, j)) / 2.0;",
        "        A(S_ITAE, j) = A(S_ITAE, j) + d * (ta + A(P_TABS, j)) / 2.0;",
        "        A(S_EFF, j) = A(S_EFF, j) + d * (tau2 + A(P_TAU2, j)) / 2.0;",
        "        A(S_TV, j) = A(S_TV, j) + fabs(tau - A(P_TAU, j));",
        "      }",
        "      A(P_ABS, j) = a; A(P_SQ, j) = sq; A(P_TABS, j) = ta; A(P_TAU2, j) = tau2; A(P_TAU, j) = tau;",
        "      if (!(fabs(tau) <= A(K_TAU, j))) A(K_TAU, j) = fabs(tau);",
        "      if (a > band) { A(OUT_LAST, j) = 1.0; A(EVER_OUT, j) = 1.0; }",
        "      else if (A(OUT_LAST, j) != 0.0) { A(OUT_LAST, j) = 0.0; A(CONV, j) = t; }",
        "      if (k == 0) A(CONV, j) = t;",
        "      for (int b = 0; b < n_bands; ++b) {",
        "        const int jb = b * NV + j;",
        "        if (a > par[(NPAR0 + b) * B + i]) { A(BC_OUT, jb) = 1.0; A(BC_EVER, jb) = 1.0; }",
        "        else if (A(BC_OUT, jb) != 0.0) { A(BC_OUT, jb) = 0.0; A(BC_CONV, jb) = t; }",
        "        if (k == 0) A(BC_CONV, jb) = t;",
        "      }",
        "      if (t >= held_start) { if (!(a <= A(K_HELD, 0))) A(K_HELD, 0) = a; }",
        # The chattering high-pass (direct form II transposed, as scipy's lfilter) and its sums.
        "      if (k == 0) { A(HE1, j) = hz1 * e; A(HE2, j) = hz2 * e; A(HT1, j) = hz1 * tau; A(HT2, j) = hz2 * tau; }",
        "      const double eh = A(HE1, j) + hb0 * e, th = A(HT1, j) + hb0 * tau;",
        "      A(HE1, j) = A(HE2, j) + e * hb1 - eh * ha1; A(HE2, j) = e * hb2 - eh * ha2;",
        "      A(HT1, j) = A(HT2, j) + tau * hb1 - th * ha1; A(HT2, j) = tau * hb2 - th * ha2;",
        "      if (after) {",
        "        A(C_E2, j) = A(C_E2, j) + eh * eh; A(C_T2, j) = A(C_T2, j) + th * th;",
        "        if (A(C_N, 0) > 0.0) {",
        "          const double de = eh - A(P_EH, j);",
        "          A(C_DE2, j) = A(C_DE2, j) + de * de;",
        "          if (th * A(P_TH, j) < 0.0) A(C_ZC, j) = A(C_ZC, j) + 1.0;",
        "          A(C_TV, j) = A(C_TV, j) + fabs(tau - tau_prev);",
        "        }",
        "      }",
        "      A(P_EH, j) = eh; A(P_TH, j) = th;",
        "      if (env != 0 && env_row >= 0 && env_row < env_rows) {",
        "        double* cell = &env[(env_row * NV + j) * B + i];",
        "        if (k == 0 || (k - 1) % env_step == 0 || !(a <= *cell)) *cell = a;",
        "      }",
        "      if (after) {",
        "        A(R_E, j) = A(R_E, j) + sq; if (!(a <= A(K_E, j))) A(K_E, j) = a;",
        "        A(R_EQ, j) = A(R_EQ, j) + eq * eq; A(R_EV, j) = A(R_EV, j) + ev * ev;",
        "        if (!(fabs(ev) <= A(K_EV, j))) A(K_EV, j) = fabs(ev);",
        "      }",
        "    }",
        "    double dx = 0.0;",
        "    for (int c = 0; c < 3; ++c) {",
        f"      const double dc = y[({y['y.pd']} + c) * B + i] - y[({y['y.p']} + c) * B + i];",
        "      dx = dx + dc * dc;",
        "    }",
        "    const double ex = 1e3 * sqrt(dx);",
        "    if (k > 0) A(T_IAE, 0) = A(T_IAE, 0) + d * (ex + A(T_PREV, 0)) / 2.0;",
        "    A(T_PREV, 0) = ex;",
        "    if (after) { A(T_R, 0) = A(T_R, 0) + ex * ex; if (!(ex <= A(T_K, 0))) A(T_K, 0) = ex;"
        " A(N_AFTER, 0) = A(N_AFTER, 0) + 1.0; }",
        "    if (t >= held_start) A(N_HELD, 0) = A(N_HELD, 0) + 1.0;",
        "    if (after) { if (A(C_N, 0) == 0.0) A(C_T0, 0) = t; A(C_N, 0) = A(C_N, 0) + 1.0; }",
        "    A(PREV_T, 0) = t;",
        "  }",
        "}",
        "#undef A",
        "",
        "/* rollout with every lane's metrics accumulated (acc[N_ACC][B], zeroed but BAD_K = -1 before the",
        "   first call); Y holds n_steps rows when store, else one row reused. k0: the first row's sample. */",
        "int rollout_metrics(const double* x0, const double* U, double* x_end, double* Y, long long n_steps,",
        "                    int store, long long k0, const long long* n_valid, const double* par, double* acc,",
        "                    double* env) {",
        "  double xa[NX * B], xb[NX * B];",
        "  memcpy(xa, x0, sizeof(xa));",
        "  double* cur = xa;",
        "  double* nxt = xb;",
        "  for (long long k = 0; k < n_steps; ++k) {",
        "    double* yk = store ? Y + k * NY * B : Y;",
        "    sample(cur, U + k * NU * B, nxt, yk);",
        "    accumulate(yk, U + k * NU * B, acc, k0 + k, n_valid, par, env);",
        "    double* t = cur; cur = nxt; nxt = t;",
        "  }",
        "  memcpy(x_end, cur, sizeof(xa));",
        "  return 0;",
        "}",
        "int rollout_acc_size(void) { return N_ACC; }",
    ]
    return lines + _stream(layout, n_y, n_u)


def _stream(layout: dict[str, tuple[int, int]], n_y: int, n_u: int) -> list[str]:
    """C of ``rollout_stream``: :func:`_accumulator`'s rollout, each sample's inputs made in C.

    Per lane and sample, the input row of the sample function is what
    :func:`~sensorless_ctrl.engine.compiled.sample_inputs` writes, value for value: the reference
    rows (from arrays, fed a block at a time), t = k Ts, the noise drawn from the run's numpy
    generators in numpy's own order (``random_standard_normal`` from numpy's ``npyrandom``; a
    uniform as numpy's ``lower + range * next_double``), the payload from its switches, and τd on
    the half-step grid as ``Disturbance.evaluate`` sums it (0.0 + a₁ s₁ + a₂ s₂ …), or from a grid.
    Past its samples a lane repeats its last inputs (it is never scored), drawing no noise.
    """
    nq = layout["u.qd"][1] - layout["u.qd"][0]
    nv = layout["u.noise_q"][1] - layout["u.noise_q"][0]
    m = layout["u.payload"][1] - layout["u.payload"][0]
    col = {
        name: layout[f"u.{name}"][0]
        for name in ("first", "t", "noise_q", "noise_v", "qd", "dqd", "ddqd", "payload", "tau_d")
    }
    p_row = {name: i for i, name in enumerate(STREAM_P)}
    i_row = {name: i for i, name in enumerate(STREAM_I)}
    f_row = {name: i for i, name in enumerate(stream_f_rows(nv))}
    lines = [
        "#include <stdint.h>",
        "typedef struct bitgen { void* state; uint64_t (*next_uint64)(void*); uint32_t (*next_uint32)(void*);",
        "                        double (*next_double)(void*); uint64_t (*next_raw)(void*); } bitgen_t;",
        "#ifdef WITH_NPYRANDOM",
        "double random_standard_normal(bitgen_t* bitgen_state);  /* numpy's own, from libnpyrandom */",
        "int rollout_gaussian(void) { return 1; }",
        "#else",
        "static double random_standard_normal(bitgen_t* b) { (void)b; return NAN; }",
        "int rollout_gaussian(void) { return 0; }",
        "#endif",
        f"#define SNQ {nq}",
        f"#define SM {m}",
        "#define PP(n) P[(n) * B + i]",
        "#define II(n) I[(n) * B + i]",
        "#define FF(n) F[(n) * B + i]",
        "static inline double draw(int kind, bitgen_t* g, double lo, double range) {",
        "  if (kind == 1) return lo + range * g->next_double(g->state);",
        "  if (kind == 2) return lo + range * random_standard_normal(g);",
        "  return 0.0;",
        "}",
        "static void gather(double* restrict ub, long long k, const void* const* P, const long long* I,",
        "                   const double* F) {",
        "  for (int i = 0; i < B; ++i) {",
        f"    const long long last = II({i_row['n_valid']}) - 1;",
        "    const int live = k <= last;",
        "    const long long kc = live ? k : last;",
        f"    long long r = kc - II({i_row['ref0']});",
        f"    if (r > II({i_row['ref_rows']}) - 1) r = II({i_row['ref_rows']}) - 1;",
        "    if (r < 0) r = 0;",
        f"    ub[{col['first']} * B + i] = k == 0 ? 1.0 : 0.0;",
        f"    ub[{col['t']} * B + i] = (double)kc * FF({f_row['Ts']});",
        f"    const double* qd = (const double*)PP({p_row['qd']});",
        f"    const double* dqd = (const double*)PP({p_row['dqd']});",
        f"    const double* ddqd = (const double*)PP({p_row['ddqd']});",
        f"    for (int j = 0; j < SNQ; ++j) ub[({col['qd']} + j) * B + i] = qd[r * SNQ + j];",
        "    for (int j = 0; j < NV; ++j) {",
        f"      ub[({col['dqd']} + j) * B + i] = dqd[r * NV + j];",
        f"      ub[({col['ddqd']} + j) * B + i] = ddqd[r * NV + j];",
        "    }",
        f"    const int qk = live ? (int)II({i_row['q_kind']}) : 0, vk = live ? (int)II({i_row['v_kind']}) : 0;",
        f"    bitgen_t* gq = (bitgen_t*)PP({p_row['bitgen_q']});",
        f"    bitgen_t* gv = (bitgen_t*)PP({p_row['bitgen_v']});",
        "    for (int j = 0; j < NV; ++j)",
        f"      ub[({col['noise_q']} + j) * B + i] = draw(qk, gq, FF({f_row['q_lo']}), FF({f_row['q_range']}));",
        "    for (int j = 0; j < NV; ++j)",
        f"      ub[({col['noise_v']} + j) * B + i] = draw(vk, gv, FF({f_row['v_lo']}), FF({f_row['v_range']}));",
        "    for (int j = 0; j < SM; ++j) {",
        "      const long long step = kc * SM + j;",
        f"      double mass = FF({f_row['payload0']});",
        f"      for (int w = 0; w < (int)II({i_row['n_switches']}); ++w)",
        f"        if (step >= II({i_row['switch_step0']} + w)) mass = FF({f_row['switch_mass0']} + w);",
        f"      ub[({col['payload']} + j) * B + i] = mass;",
        "    }",
        f"    const double* grid = (const double*)PP({p_row['grid']});",
        f"    const int n_terms = (int)II({i_row['n_terms']});",
        "    for (int h = 0; h <= 2 * SM; ++h) {",
        f"      long long rr = 2 * SM * kc + h - II({i_row['h0']});",
        f"      if (rr > II({i_row['h_rows']}) - 1) rr = II({i_row['h_rows']}) - 1;",
        "      if (rr < 0) rr = 0;",
        "      for (int j = 0; j < NV; ++j) {",
        "        double d = grid ? grid[rr * NV + j] : 0.0;",
        "        for (int s = 0; s < n_terms; ++s)",
        f"          d = d + FF({f_row['amp0_0']} + s * NV + j) * ((const double*)PP({p_row['shape0']} + s))[rr];",
        f"        ub[({col['tau_d']} + h * NV + j) * B + i] = d;",
        "      }",
        "    }",
        "  }",
        "}",
        "#undef PP",
        "#undef II",
        "#undef FF",
        "",
        "/* rollout_metrics, each sample's inputs made by gather(); k0 is the first sample's index in the run,",
        "   the blocks' row offsets are in I. Y (when not NULL) receives every `every`-th sample's outputs",
        "   (those whose index is a multiple of it), from the block's first one on. */",
        "int rollout_stream(const double* x0, double* x_end, long long k0, long long n_steps, const void* const* P,",
        "                   const long long* I, const double* F, const double* par, double* acc, double* env,",
        "                   double* Y, long long every) {",
        "  double xa[NX * B], xb[NX * B], ub[NU * B], yb[NY * B];",
        "  memcpy(xa, x0, sizeof(xa));",
        "  double* cur = xa;",
        "  double* nxt = xb;",
        f"  const long long* n_valid = I + {i_row['n_valid']} * B;",
        "  long long stored = 0;",
        "  for (long long kk = 0; kk < n_steps; ++kk) {",
        "    const long long k = k0 + kk;",
        "    gather(ub, k, P, I, F);",
        "    sample(cur, ub, nxt, yb);",
        "    accumulate(yb, ub, acc, k, n_valid, par, env);",
        "    if (Y && k % every == 0) { memcpy(Y + stored * NY * B, yb, sizeof(yb)); ++stored; }",
        "    double* t = cur; cur = nxt; nxt = t;",
        "  }",
        "  memcpy(x_end, cur, sizeof(xa));",
        "  return 0;",
        "}",
    ]
    return lines


#: The arguments of every generated part: its work array, then the arrays of one sample.
_PART_ARGS = (
    "(vd* restrict w, const double* restrict x, const double* restrict u, double* restrict tb,"
    " double* restrict xn, double* restrict y)"
)


#: One statement of a generated body: the work entry it writes (None for an output), the work entries
#: it reads, and its C text, with ``@D`` for the entry written and ``@0``, ``@1`` for those read.
_Stmt = tuple[int | None, tuple[int, ...], str]


def _body(fn: ca.Function, lanes: int, inputs: Sequence[str], outputs: Sequence[tuple[str, int]]) -> list[_Stmt]:
    """One C statement per instruction of ``fn`` (see :data:`_Stmt`; :func:`_parts` writes them out).

    Input i is read from the array ``inputs[i]``, output o written to the array ``outputs[o][0]``
    from its row ``outputs[o][1]`` on (rows of B lanes).

    Raises:
        NotCompilableError: ``fn`` uses an operation the generator does not write.
    """
    names = {_op(n): n for n in SUPPORTED_OPERATIONS}
    body: list[_Stmt] = []
    for k in range(fn.n_instructions()):
        code = fn.instruction_id(k)
        name = names.get(code)
        if name is None:
            raise NotCompilableError(fn, f"operation {code} is not written by the batched generator")
        ins, outs = fn.instruction_input(k), fn.instruction_output(k)
        if name == "OP_INPUT":
            body.append((outs[0], (), f"memcpy(&@D, {inputs[ins[0]]} + {ins[1] * lanes}, sizeof(vd));"))
        elif name == "OP_OUTPUT":
            array, row = outputs[outs[0]]
            body.append((None, (ins[0],), f"memcpy({array} + {(row + outs[1]) * lanes}, &@0, sizeof(vd));"))
        elif name == "OP_CONST":
            c = repr(float(fn.instruction_constant(k)))
            c = {"inf": "INFINITY", "-inf": "-INFINITY", "nan": "NAN"}.get(c, c)
            body.append((outs[0], (), "@D = (vd){" + ", ".join([c] * lanes) + "};"))
        elif name in _UNARY:
            body.append((outs[0], (ins[0],), "@D = " + _UNARY[name].format(a="@0") + ";"))
        else:
            body.append((outs[0], (ins[0], ins[1]), "@D = " + _BINARY[name].format(a="@0", b="@1") + ";"))
    return body


def _live_in(body: list[_Stmt], starts: Sequence[int]) -> list[set[int]]:
    """For each statement index in ``starts``, the work entries read from there on before they are written."""
    live: set[int] = set()
    out: dict[int, set[int]] = {}
    wanted = set(starts)
    for i in range(len(body) - 1, -1, -1):
        dest, reads, _ = body[i]
        if dest is not None:
            live.discard(dest)
        live.update(reads)
        if i in wanted:
            out[i] = set(live)
    return [out.get(i, set()) for i in starts]  # (from the end on: nothing)


def _render(stmts: list[_Stmt], first: int, live_out: set[int]) -> list[str]:
    """One part's statements on local variables; what later parts read is stored back into ``w[]``.

    A value made and used inside the part stays in a local (the compiler keeps it in a register
    and has no memory to analyse, which halves its work on these long straight-line functions);
    one read from an earlier part comes from ``w[]``. Every statement computes the same double as
    through ``w[]`` (``-ffp-contract=off``: no contraction across statements).
    """
    local: dict[int, str] = {}
    lines = []
    for k, (dest, reads, text) in enumerate(stmts):
        for n, r in enumerate(reads):
            text = text.replace(f"@{n}", local.get(r, f"w[{r}]"))
        if dest is not None:
            name = f"t{first + k}"
            local[dest] = name
            if text.startswith("memcpy(&@D"):
                lines.append(f"vd {name}; " + text.replace("@D", name))
            else:
                lines.append("vd " + text.replace("@D", name))
        else:
            lines.append(text)
    lines += [f"w[{slot}] = {name};" for slot, name in sorted(local.items()) if slot in live_out]
    return lines


def _parts(body: list[_Stmt], prefix: str, units: int, static: bool) -> list[list[str]]:
    """The statements in functions ``{prefix}{i}`` of :data:`CHUNK` each, spread evenly over ``units`` units.

    The compiler's time grows faster than the size of a function, so parts compile several times
    faster than one function of them all; values pass from one part to the next through w[] as
    doubles (:func:`_render`), so each statement computes what it did in one function.
    """
    n_parts = max(1, -(-len(body) // CHUNK))
    starts = [i * CHUNK for i in range(n_parts)]
    live = _live_in(body, [*starts[1:], len(body)])
    out: list[list[str]] = [[] for _ in range(units)]
    for i in range(n_parts):
        unit = i * units // n_parts
        stmts = body[i * CHUNK : (i + 1) * CHUNK]
        out[unit] += [
            f"{'static ' if static else ''}__attribute__((noinline)) void {prefix}{i}{_PART_ARGS} {{",
            "  (void)x; (void)u; (void)tb; (void)xn; (void)y;",
            *("  " + line for line in _render(stmts, i * CHUNK, live[i])),
            "}",
        ]
    return out


def _n_parts(fn: ca.Function) -> int:
    return max(1, -(-fn.n_instructions() // CHUNK))


def _head(lanes: int) -> list[str]:
    return [
        "/* Generated by sensorless_ctrl.native.batched_c: one sample of B runs, lane-minor. */",
        "#include <math.h>",
        "#include <string.h>",
        *_prelude(lanes),
    ]


def _loop(n_x: int, n_u: int, n_y: int) -> list[str]:
    return [
        "int rollout_batch(void) { return B; }",
        f"int rollout_sizes(long long* nx, long long* nu, long long* ny) {{ *nx = {n_x}; *nu = {n_u}; "
        f"*ny = {n_y}; return 0; }}",
        "",
        "int rollout(const double* x0, const double* U, double* x_end, double* Y, long long n_steps) {",
        f"  double xa[{n_x} * B], xb[{n_x} * B];",
        "  memcpy(xa, x0, sizeof(xa));",
        "  double* cur = xa;",
        "  double* nxt = xb;",
        "  for (long long k = 0; k < n_steps; ++k) {",
        f"    sample(cur, U + k * {n_u} * B, nxt, Y + k * {n_y} * B);",
        "    double* t = cur; cur = nxt; nxt = t;",
        "  }",
        "  memcpy(x_end, cur, sizeof(xa));",
        "  return 0;",
        "}",
    ]


def generate_units(
    fn: ca.Function, lanes: int, units: int, metrics: dict[str, tuple[int, int]] | None = None
) -> list[str]:
    """The source of :func:`generate` as ``units`` translation units (≥ 1), to compile side by side.

    The first unit holds ``rollout`` and the loop (and, given the sample function's ``metrics``
    layout, ``rollout_metrics``, which accumulates the metrics as it goes: :func:`_accumulator`);
    the others hold the instruction parts, spread evenly. Every statement is the same as in one
    unit and each value is a double, in a local or in ``w[]`` (no contraction across statements), so
    the library computes the same numbers however it is split (``-ffp-contract=off``; no link-time optimisation).
    """
    if not fn.is_a("SXFunction") or fn.n_in() != 2 or fn.n_out() != 2 or fn.size1_out(0) != fn.size1_in(0):
        raise NotCompilableError(fn, "the batched generator takes an SX function (x, u) -> (x_next, y)")
    n_x, n_u, n_y = fn.size1_in(0), fn.size1_in(1), fn.size1_out(1)
    body = _body(fn, lanes, ("x", "u"), (("xn", 0), ("y", 0)))
    n_parts = _n_parts(fn)
    units = max(1, min(int(units), n_parts + 1))
    parts: list[list[str]] = (
        [[]] + _parts(body, "part", units - 1, False) if units > 1 else _parts(body, "part", 1, True)
    )
    declarations = [] if units == 1 else [f"extern void part{i}{_PART_ARGS};" for i in range(n_parts)]
    main = [
        *_head(lanes),
        *declarations,
        *parts[0],
        "static void sample(const double* restrict x, const double* restrict u, double* restrict xn,",
        "                   double* restrict y) {",
        f"  vd w[{max(fn.sz_w(), 1)}];",
        *(f"  part{i}(w, x, u, 0, xn, y);" for i in range(n_parts)),
        "}",
        "",
        *_loop(n_x, n_u, n_y),
    ]
    if metrics is not None:
        main += [f"#define NX {n_x}", *_accumulator(metrics, n_y, n_u)]
    sources = ["\n".join(main) + "\n"]
    sources += ["\n".join([*_head(lanes), *unit_parts]) + "\n" for unit_parts in parts[1:] if unit_parts]
    return sources


def plant_sources(plant: ca.Function, lanes: int, units: int) -> list[str]:
    """The plant's part of the sample (:func:`engine_sources`) as ``units`` translation units.

    ``plant: (x_plant, u, tau) → (x_plant_next, y_plant)`` reads the first rows of the state
    and writes the first rows of the next state and of the outputs: the rows every law's layout
    gives the plant, so that one compiled plant serves every law. The first unit defines
    ``plant_sample(x, u, tb, xn, y)``.
    """
    if not plant.is_a("SXFunction") or plant.n_in() != 3 or plant.n_out() != 2:
        raise NotCompilableError(plant, "the plant's part is an SX function (x, u, tau) -> (x_next, y)")
    body = _body(plant, lanes, ("x", "u", "tb"), (("xn", 0), ("y", 0)))
    n_parts = _n_parts(plant)
    units = max(1, min(int(units), n_parts))
    parts = _parts(body, "plant_part", units, False)
    sample = [
        *(f"extern void plant_part{i}{_PART_ARGS};" for i in range(n_parts)),
        "void plant_sample(const double* restrict x, const double* restrict u, double* restrict tb,",
        "                  double* restrict xn, double* restrict y) {",
        f"  vd w[{max(plant.sz_w(), 1)}];",
        *(f"  plant_part{i}(w, x, u, tb, xn, y);" for i in range(n_parts)),
        "}",
    ]
    parts[0] += sample
    return ["\n".join([*_head(lanes), *unit]) + "\n" for unit in parts if unit]


def engine_sources(
    law: ca.Function,
    plant: ca.Function,
    lanes: int,
    units: int,
    layout: dict[str, tuple[int, int]],
    metrics: bool = True,
    npyrandom: bool = False,
) -> list[str]:
    """The law's part of the sample, the loop and the metrics, as ``units`` translation units (≥ 1).

    A sample is the law's part, ``law: (x, u) → (x_law_next, y_law, tau)`` (measurement,
    observer, controller), then the plant's (:func:`plant_sources`, compiled on its own and
    linked in): the torque passes from one to the other through a buffer of doubles, so the
    sample computes what the single function of both computes, bit for bit. The first unit
    holds ``rollout``, ``rollout_metrics`` and the loop; the law's parts are spread over the
    others when it is large. With ``npyrandom`` the library is to be linked with
    :func:`npyrandom_library` (its streamed rollout draws Gaussian noise).
    """
    if not law.is_a("SXFunction") or law.n_in() != 2 or law.n_out() != 3:
        raise NotCompilableError(law, "the law's part is an SX function (x, u) -> (x_law_next, y_law, tau)")
    n_x, n_u = layout["x"][1], layout["u"][1]
    n_y = layout["y"][1]
    x_law, y_law = layout["x.law"][0], layout["y.law"][0]
    body = _body(law, lanes, ("x", "u"), (("xn", x_law), ("y", y_law), ("tb", 0)))
    n_parts = _n_parts(law)
    units = max(1, min(int(units), 1 + n_parts)) if n_parts > 2 else 1
    parts: list[list[str]] = (
        [[]] + _parts(body, "law_part", units - 1, False) if units > 1 else _parts(body, "law_part", 1, True)
    )
    declarations = [] if units == 1 else [f"extern void law_part{i}{_PART_ARGS};" for i in range(n_parts)]
    n_tau = law.size1_out(2)
    main = [
        *(["#define WITH_NPYRANDOM 1"] if npyrandom else []),
        *_head(lanes),
        *declarations,
        "extern void plant_sample(const double* restrict x, const double* restrict u, double* restrict tb,",
        "                         double* restrict xn, double* restrict y);",
        *parts[0],
        "static void sample(const double* restrict x, const double* restrict u, double* restrict xn,",
        "                   double* restrict y) {",
        f"  double tb[{max(n_tau, 1)} * B];",
        "  {",
        f"    vd w[{max(law.sz_w(), 1)}];",
        *(f"    law_part{i}(w, x, u, tb, xn, y);" for i in range(n_parts)),
        "  }",
        "  plant_sample(x, u, tb, xn, y);",
        "}",
        "",
        *_loop(n_x, n_u, n_y),
    ]
    if metrics:
        main += [f"#define NX {n_x}", *_accumulator(layout, n_y, n_u)]
    sources = ["\n".join(main) + "\n"]
    sources += ["\n".join([*_head(lanes), *unit_parts]) + "\n" for unit_parts in parts[1:] if unit_parts]
    return sources
