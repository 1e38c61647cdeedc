"""The Python and the compiled engines side by side, and sweep throughput with 1 and 2 workers.

Runs the 10 s paper scenario (circle) with both engines in one process and prints wall time,
µs per step and realtime factor for each, the speed ratio, and the one-time compile time. It also
prints the engines' agreement over the full 10 s (DO-CTC: continuous law; the sensorless loop:
against the Python engine's own sensitivity to a 1e-15 rad change of the initial state), and the
throughput of a sweep (runs per minute) with 1 and 2 local workers.

The roofline (``--roofline``, also printed after the rest): the arithmetic operations of one
run-step of the compiled sample, counted from the CasADi functions the C is generated from (the
plant's part, the observer, the controller: every instruction but inputs, outputs and constants),
the batched rollout's µs per run-step at the preferred lanes, the operations per second per core
it achieves, and the core's peak measured by a small C loop of independent vector multiplies and
adds built with the engine's flags: how far the rollout is from the limit on this machine.

With ``--baseline REV`` it measures the two engines' µs per step for this tree and for the
revision REV of the package side by side instead (alternating rounds in child processes, each
tree with its own engine cache, best of each), and prints the ratios.

    python benchmarks/bench_engines.py [--duration 10] [--sweep-runs 8] [--baseline REV] [--rounds 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from sensorless_ctrl.engine import simulate_compiled
from sensorless_ctrl.engine.compiled import get_engine
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.simulate import simulate, steps_per_sample
from sensorless_ctrl.sweep import parse_vary, run_sweep


def timed(fn, *args, repeat=1, **kw):
    """The result and the best wall time of ``repeat`` calls (the machine is shared: the best is the least noisy)."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn(*args, **kw)
        best = min(best, time.perf_counter() - start)
    return out, best


def per_step(duration: float) -> dict[str, float]:
    """µs per step of both engines on both paper controllers (the compiled library built first)."""
    out = {}
    for name in ("gentle_circle_super_twisting.toml", "gentle_circle_do_ctc.toml"):
        scen = load_scenario(PAPER_SCENARIO_DIR / name).with_overrides({"duration_s": duration})
        b, d = scen.build(), scen.data
        call = (b.plant, b.observer, b.controller, b.reference, d["duration_s"])
        kw = {"h_s": d["h_s"], "Ts_s": d["Ts_s"], "q0": b.q0, "seed": d["seed"]}
        steps = round(d["duration_s"] / d["h_s"])
        simulate_compiled(*call, **kw)  # compiles (or loads) the library; the same call in every revision
        label = d["controller"]["name"] + "+" + d["observer"]["name"]
        _, t_py = timed(simulate, *call, **kw)
        _, t_c = timed(simulate_compiled, *call, repeat=3, **kw)
        out[f"{label} [python]"] = 1e6 * t_py / steps
        out[f"{label} [compiled]"] = 1e6 * t_c / steps
    return out


def side_by_side(args: argparse.Namespace) -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _baseline import ROOT, best_of, worktree

    script = Path(__file__).resolve()
    rest = ["--duration", str(args.duration)]
    with worktree(args.baseline) as tree, tempfile.TemporaryDirectory() as caches:
        trees = {
            "this tree": (ROOT, script, rest, {"SENSORLESS_CTRL_CACHE": f"{caches}/now"}),
            args.baseline: (tree, script, rest, {"SENSORLESS_CTRL_CACHE": f"{caches}/base"}),
        }
        best = best_of(trees, args.rounds)
    now, base = best["this tree"], best[args.baseline]
    print(f"paper circle, {args.duration:g} s at h = Ts = 1e-4 s; µs/step, best of {args.rounds} alternating rounds")
    print(f"{'case':<44}{'this tree':>11}{args.baseline[:10]:>11}{'ratio':>8}")
    for label in now:
        print(f"{label:<44}{now[label]:11.2f}{base[label]:11.2f}{now[label] / base[label]:8.2f}")


#: CasADi instructions that move data rather than compute.
_NOT_ARITHMETIC = ("OP_INPUT", "OP_OUTPUT", "OP_CONST", "OP_PARAMETER", "OP_ASSIGN")

_PEAK_C = r"""
#include <stddef.h>
/* Independent multiply-adds on arrays that stay in L1 (no FMA: -ffp-contract=off, as the engine). */
double peak(size_t reps) {
  double a[512], b[512];
  for (size_t i = 0; i < 512; ++i) { a[i] = 1.0 + 1e-9 * (double)i; b[i] = 0.5; }
  for (size_t r = 0; r < reps; ++r)
    for (size_t i = 0; i < 512; ++i) a[i] = a[i] * 0.999999999 + b[i];
  double s = 0.0;
  for (size_t i = 0; i < 512; ++i) s += a[i];
  return s;
}
"""


def arithmetic(fn) -> int:
    """The arithmetic operations of a CasADi function (its instructions but data movement)."""
    import casadi as ca

    moving = {getattr(ca, name) for name in _NOT_ARITHMETIC if hasattr(ca, name)}
    return sum(1 for k in range(fn.n_instructions()) if fn.instruction_id(k) not in moving)


def core_peak(seconds: float = 0.5) -> float:
    """Operations per second of one core on :data:`_PEAK_C`, compiled with the engine's flags (best of 3)."""
    import ctypes
    import subprocess

    from sensorless_ctrl.native.batched_c import compile_flags
    from sensorless_ctrl.symbolic.export import c_compiler

    cc = c_compiler()
    if cc is None:
        return float("nan")
    with tempfile.TemporaryDirectory() as tmp:
        src, lib = Path(tmp) / "peak.c", Path(tmp) / "peak.so"
        src.write_text(_PEAK_C)
        subprocess.run([cc, *compile_flags(), "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
        fn = ctypes.CDLL(str(lib)).peak
        fn.restype, fn.argtypes = ctypes.c_double, [ctypes.c_size_t]
        reps = 1000
        while True:
            start = time.perf_counter()
            fn(reps)
            if time.perf_counter() - start > seconds / 5:
                break
            reps *= 4
        best = min(_timed_call(fn, reps) for _ in range(3))
    return 2 * 512 * reps / best


def _timed_call(fn, reps: int) -> float:
    start = time.perf_counter()
    fn(reps)
    return time.perf_counter() - start


def roofline(duration: float = 1.0) -> None:
    """Print the roofline of the compiled rollout on the paper's sensorless circle (see the module's docstring)."""
    from sensorless_ctrl.engine.compiled import preferred_lanes
    from sensorless_ctrl.engine.library import build_sample_parts
    from sensorless_ctrl.engine.streamed import streamed_runs_batch
    from sensorless_ctrl.symbolic.trace import trace_controller, trace_observer

    scen = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml").with_overrides(
        {"duration_s": duration, "engine": "compiled"}
    )
    b, d = scen.build(), scen.data
    m = steps_per_sample(d["h_s"], d["Ts_s"])
    parts = build_sample_parts(b.plant, b.observer, b.controller, d["h_s"], m)
    counts = {
        "plant (measure, saturate, RK4)": arithmetic(parts.plant),
        "observer": arithmetic(trace_observer(b.observer).step),
        "controller": arithmetic(trace_controller(b.controller).step),
    }
    law = arithmetic(parts.law)
    lanes = preferred_lanes()
    runs = [scen.with_overrides({"seed": i}).run_of(scen.with_overrides({"seed": i}).build()) for i in range(lanes)]
    streamed_runs_batch(runs, [(5e-3, 0.5)] * lanes, lanes=lanes)  # compiles (or loads) the library
    steps = round(d["duration_s"] / d["Ts_s"])
    best = min(_timed_batch(streamed_runs_batch, runs, lanes) for _ in range(3))
    us = 1e6 * best / (steps * lanes)
    ops = counts["plant (measure, saturate, RK4)"] + law
    achieved = ops / (us * 1e-6)
    peak = core_peak()
    print(f"\nroofline: the paper's sensorless circle, {lanes} lanes, {duration:g} s runs (best of 3)")
    for name, n in counts.items():
        print(f"  {name:<40}{n:>8} operations per run-step")
    print(f"  {'law part: measure, observer, controller':<40}{law:>8}")
    print(f"  {'total':<40}{ops:>8}")
    print(f"  {'µs per run-step (one core, batched)':<40}{us:>8.3f}")
    print(f"  {'achieved [Gop/s per core]':<40}{achieved / 1e9:>8.2f}")
    print(f"  {'peak of this core [Gop/s]':<40}{peak / 1e9:>8.2f}  (independent vector multiply-adds, engine flags)")
    print(f"  {'achieved / peak':<40}{achieved / peak:>8.1%}")
    print(f"  {'bound of the arithmetic [µs per run-step]':<40}{1e6 * ops / peak:>8.3f}")


def _timed_batch(fn, runs, lanes: int) -> float:
    start = time.perf_counter()
    fn(runs, [(5e-3, 0.5)] * len(runs), lanes=lanes)
    return time.perf_counter() - start


def main() -> None:
    import json
    import os

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--sweep-runs", type=int, default=8)
    parser.add_argument("--baseline", help="a git revision to measure side by side with this tree")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds with --baseline (best of)")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--roofline", action="store_true", help="print the roofline only")
    args = parser.parse_args()
    if args.roofline:
        roofline()
        return
    if args.measure:
        print(json.dumps(per_step(args.duration)))
        return
    if args.baseline is not None:
        side_by_side(args)
        return
    # A fresh cache, so that the one-time compile is measured rather than found.
    os.environ["SENSORLESS_CTRL_CACHE"] = tempfile.mkdtemp(prefix="sc-engine-cache-")
    print(f"paper circle, {args.duration:g} s at h = Ts = 1e-4 s (best of 2 python runs, of 5 compiled runs)")
    print(f"{'case':<44}{'wall [s]':>10}{'µs/step':>10}{'realtime x':>12}")
    for name in ("gentle_circle_super_twisting.toml", "gentle_circle_do_ctc.toml"):
        scen = load_scenario(PAPER_SCENARIO_DIR / name).with_overrides({"duration_s": args.duration})
        b, d = scen.build(), scen.data
        call = (b.plant, b.observer, b.controller, b.reference, d["duration_s"])
        kw = {"h_s": d["h_s"], "Ts_s": d["Ts_s"], "q0": b.q0, "seed": d["seed"]}
        steps = round(d["duration_s"] / d["h_s"])
        m = steps_per_sample(d["h_s"], d["Ts_s"])
        _, compile_wall = timed(get_engine, b.plant, b.observer, b.controller, d["h_s"], m)
        py, t_py = timed(simulate, *call, repeat=2, **kw)
        comp, t_c = timed(simulate_compiled, *call, repeat=5, **kw)
        label = d["controller"]["name"] + "+" + d["observer"]["name"]
        for engine, wall in (("python", t_py), ("compiled", t_c)):
            print(
                f"{label + ' [' + engine + ']':<44}{wall:10.3f}{1e6 * wall / steps:10.2f}{d['duration_s'] / wall:12.1f}"
            )
        print(f"{'  compiled / python speed-up':<44}{t_py / t_c:10.1f}x")
        print(f"{'  one-time compile (not in the times above)':<44}{compile_wall:10.2f} s")
        drift = np.abs(py.q - comp.q).max()
        print(f"{'  max |q_python - q_compiled| [rad]':<44}{drift:10.2e}")
        if d["controller"]["name"] == "super_twisting":
            nudged = simulate(*call, **{**kw, "q0": b.q0 + 1e-15})
            print(f"{'  python vs python(q0 + 1e-15) [rad]':<44}{np.abs(py.q - nudged.q).max():10.2e}")
    scen = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": args.duration, "engine": "compiled"}
    )
    vary = [parse_vary("plant.payload.masses_kg.2=0:1")]
    print(f"sweep of {args.sweep_runs} runs ({args.duration:g} s each, compiled engine, cached library)")
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            _, wall = timed(run_sweep, [scen], Path(tmp) / "s", args.sweep_runs, vary, 0, workers, show_progress=False)
        rates[workers] = 60 * args.sweep_runs / wall
        print(f"  {workers} worker(s): {wall:6.2f} s, {rates[workers]:7.1f} runs/min")
    print(f"  scaling 1 -> 2 workers: {rates[2] / rates[1]:.2f}x")
    roofline()


if __name__ == "__main__":
    main()
