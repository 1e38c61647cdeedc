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

import os
import re

import casadi as ca

from sensorless_ctrl.errors import InvalidParameterError, NotCompilableError

__all__ = [
    "COMPILE_FLAGS",
    "OPT_LEVELS",
    "SUPPORTED_OPERATIONS",
    "compile_flags",
    "generate",
    "generate_units",
    "opt_level",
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


def generate_units(fn: ca.Function, lanes: int, units: int) -> list[str]:
    """The source of :func:`generate` as ``units`` translation units (≥ 1), to compile side by side.

    The first unit holds ``rollout`` and the loop; the others hold the instruction parts, spread
    evenly. Every statement is the same as in one unit and each value passes through ``w[]`` as a
    double (no contraction across statements), so the library computes the same numbers however
    it is split (``-ffp-contract=off``; no link-time optimisation).
    """
    if not fn.is_a("SXFunction") or fn.n_in() != 2 or fn.n_out() != 2 or fn.size1_out(0) != fn.size1_in(0):
        raise NotCompilableError(fn, "the batched generator takes an SX function (x, u) -> (x_next, y)")
    names = {_op(n): n for n in SUPPORTED_OPERATIONS}
    n_x, n_u, n_y, n_w = fn.size1_in(0), fn.size1_in(1), fn.size1_out(1), fn.sz_w()
    body = []
    for k in range(fn.n_instructions()):
        code = fn.instruction_id(k)
        name = names.get(code)
        if name is None:
            raise NotCompilableError(fn, f"operation {code} is not written by the batched generator")
        ins, outs = fn.instruction_input(k), fn.instruction_output(k)
        if name == "OP_INPUT":
            src = "x" if ins[0] == 0 else "u"
            body.append(f"memcpy(&w[{outs[0]}], {src} + {ins[1] * lanes}, sizeof(vd));")
        elif name == "OP_OUTPUT":
            dst = "xn" if outs[0] == 0 else "y"
            body.append(f"memcpy({dst} + {outs[1] * lanes}, &w[{ins[0]}], sizeof(vd));")
        elif name == "OP_CONST":
            c = repr(float(fn.instruction_constant(k)))
            c = {"inf": "INFINITY", "-inf": "-INFINITY", "nan": "NAN"}.get(c, c)
            body.append(f"w[{outs[0]}] = (vd){{" + ", ".join([c] * lanes) + "};")
        elif name in _UNARY:
            body.append(f"w[{outs[0]}] = " + _UNARY[name].format(a=f"w[{ins[0]}]") + ";")
        else:
            body.append(f"w[{outs[0]}] = " + _BINARY[name].format(a=f"w[{ins[0]}]", b=f"w[{ins[1]}]") + ";")
    # The instructions go into parts of CHUNK each, called in order on one work array: the
    # compiler's time grows faster than the size of a function, so parts compile several times
    # faster than one function of them all, and each instruction computes what it did (every
    # value passes through w[] as a double; no contraction across statements, -ffp-contract=off).
    n_parts = max(1, -(-len(body) // CHUNK))
    units = max(1, min(int(units), n_parts + 1))
    signature = (
        "(vd* restrict w, const double* restrict x, const double* restrict u, double* restrict xn, double* restrict y)"
    )
    parts: list[list[str]] = [[] for _ in range(units)]
    for i in range(n_parts):
        start = i * CHUNK
        unit = 0 if units == 1 else 1 + i * (units - 1) // n_parts
        parts[unit] += [
            f"{'static ' if units == 1 else ''}__attribute__((noinline)) void part{i}{signature} {{",
            "  (void)x; (void)u; (void)xn; (void)y;",
            *("  " + line for line in body[start : start + CHUNK]),
            "}",
        ]
    head = [
        "/* Generated by sensorless_ctrl.engine.batched_c: one sample of B runs, lane-minor. */",
        "#include <math.h>",
        "#include <string.h>",
        *_prelude(lanes),
    ]
    declarations = [] if units == 1 else [f"extern void part{i}{signature};" for i in range(n_parts)]
    main = [
        *head,
        *declarations,
        *parts[0],
        "static void sample(const double* restrict x, const double* restrict u, double* restrict xn,",
        "                   double* restrict y) {",
        f"  vd w[{max(n_w, 1)}];",
        *(f"  part{i}(w, x, u, xn, y);" for i in range(n_parts)),
        "}",
        "",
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
    sources = ["\n".join(main) + "\n"]
    sources += ["\n".join([*head, *unit_parts]) + "\n" for unit_parts in parts[1:] if unit_parts]
    return sources
