"""Throughput: Monte Carlo sweeps, batched rollouts, the benchmark, and both engines, in one run.

Prints, measured side by side on this machine:

1. a sweep of the paper circle (super-twisting + Levant, 10 s at 10 kHz, payload and J2 mass
   varied) on the compiled engine with 1 and 2 local workers: runs per minute, the time that
   1000 runs would take at that rate (extrapolated from ``--runs``, and said so), and the
   scaling from 1 to 2 workers;
2. batched rollouts: runs per second on one core with 1, 2, 4 and 8 lanes (runs advanced
   together, SIMD across runs), and the speed-up of the best over 1 lane;
3. ``sensorless-ctrl bench`` (the reduced reproduction study, then 4 runs of 10 s with figures,
   animations and report) and ``sensorless-ctrl reproduce --quick`` wall times, each with a cold
   and a warm engine cache;
4. the Python and the compiled engines' µs per step on the same 10 s run.

The one-time compilations are done first and reported apart (they are cached on disk).

    python benchmarks/bench_sweep.py [--runs 48] [--duration 10] [--sections 1,2,3,4]

Sweeps without histories accumulate their metrics inside the rollout, each sample's inputs
made in C (:func:`~sensorless_ctrl.engine.compiled.streamed_metrics_batch`); section 2 prints
that rate beside the bare rollout's, the time a run takes besides the bare rollout, and the
Python part of it (measured on runs of 10 samples).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from sensorless_ctrl.engine.compiled import (
    LANES,
    CompiledRun,
    get_engine,
    sample_inputs,
    simulate_compiled,
    simulate_compiled_batch,
    streamed_metrics_batch,
)
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.simulate import prepare_run, simulate
from sensorless_ctrl.sweep import parse_vary, run_sweep

VARY = ["plant.payload.masses_kg.2=0:1.5", "plant.mass_factors.2=0.9:1.1"]


def best_of(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=48, help="runs per sweep measurement (default 48)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument(
        "--sections", default="1,2,3,4", help="which measurements to make, comma-separated (default all: 1,2,3,4)"
    )
    args = parser.parse_args()
    sections = {int(x) for x in args.sections.split(",") if x.strip()}
    cache = tempfile.mkdtemp(prefix="sc-engine-cache-")
    os.environ["SENSORLESS_CTRL_CACHE"] = cache
    scen = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": args.duration, "engine": "compiled"}
    )
    b, d = scen.build(), scen.data
    steps = round(args.duration / d["h_s"])
    print(f"paper circle, super-twisting + Levant, {args.duration:g} s at h = Ts = {d['h_s']:g} s ({steps} steps)")

    # One-time compilations (one library per lane count), reported apart.
    run = CompiledRun(b.plant, b.observer, b.controller, b.reference, 0.01, b.q0, None, 0)
    for lanes in LANES:
        start = time.perf_counter()
        simulate_compiled_batch([run] * lanes, h_s=d["h_s"], lanes=lanes)
        print(f"  compile, {lanes} lane(s): {time.perf_counter() - start:.2f} s (once; cached on disk)")

    print(f"\n1. sweep of {args.runs} runs, compiled engine, 8 lanes, payload and J2 mass varied")
    vary = [parse_vary(v) for v in VARY]
    rates = {}
    for workers in (1, 2) if 1 in sections else ():
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            run_sweep([scen], Path(tmp) / "s", args.runs, vary, 0, workers, show_progress=False, lanes=8)
            wall = time.perf_counter() - start
        rates[workers] = 60 * args.runs / wall
        print(
            f"  {workers} worker(s): {wall:6.2f} s, {rates[workers]:6.1f} runs/min; "
            f"1000 runs would take {1000 / rates[workers]:.2f} min (extrapolated from {args.runs})"
        )
    if rates:
        print(f"  scaling 1 -> 2 workers: {rates[2] / rates[1]:.2f}x   (targets: >= 250 runs/min, >= 1.8x)")

    print("\n2. batched rollouts, one core: 8 runs of the paper circle (rollout alone; whole runs)")
    runs = [CompiledRun(b.plant, b.observer, b.controller, b.reference, args.duration, b.q0, None, s) for s in range(8)]
    prep = prepare_run(
        Run(b.plant, b.observer, b.controller, b.reference, args.duration, b.q0, None, 0, d["h_s"], d["Ts_s"])
    )
    inputs = sample_inputs(prep, b.plant)
    tiny = [
        CompiledRun(b.plant, b.observer, b.controller, b.reference, 10 * d["Ts_s"], b.q0, None, s) for s in range(8)
    ]
    rollout_rate, run_rate, streamed_rate = {}, {}, {}
    scoring = [(scen.spec.metrics.band_rad, scen.spec.metrics.t_settle_s)] * len(runs)
    for lanes in LANES if 2 in sections else ():
        engine = get_engine(b.plant, b.observer, b.controller, d["h_s"], prep.m, lanes)
        U = np.repeat(inputs[:, :, None], lanes, axis=2)
        x0 = np.zeros((engine.n_state, lanes))
        rollout_wall = best_of(lambda engine=engine, U=U, x0=x0: engine.rollout(x0, U), 2)
        rollout_rate[lanes] = lanes / rollout_wall
        wall = best_of(lambda lanes=lanes: simulate_compiled_batch(runs, h_s=d["h_s"], lanes=lanes), 2)
        run_rate[lanes] = len(runs) / wall
        wall = best_of(lambda lanes=lanes: streamed_metrics_batch(runs, scoring, h_s=d["h_s"], lanes=lanes), 2)
        streamed_rate[lanes] = len(runs) / wall
        # The Python of a streamed run (planning, its lane's inputs, the metrics): runs of 10 samples.
        python_ms = 1e3 * best_of(lambda lanes=lanes: streamed_metrics_batch(tiny, scoring, lanes=lanes), 3) / len(tiny)
        overhead_ms = 1e3 * (1 / streamed_rate[lanes] - 1 / rollout_rate[lanes])
        print(
            f"  {lanes} lane(s): rollout {rollout_rate[lanes]:6.2f} runs/s "
            f"({1e6 / (rollout_rate[lanes] * steps):.3f} µs/run-step); whole runs {run_rate[lanes]:6.2f} runs/s "
            f"with histories, {streamed_rate[lanes]:6.2f} runs/s with the metrics streamed "
            f"({100 * streamed_rate[lanes] / rollout_rate[lanes]:.0f} % of the rollout's rate; {overhead_ms:.1f} ms "
            f"a run besides the bare rollout, of which {python_ms:.2f} ms of Python per run (target <= 3 ms), "
            "the rest the inputs made and the metrics summed in C)"
        )
    if rollout_rate:
        best = max(rollout_rate, key=rollout_rate.get)
        print(
            f"  best rollout: {best} lanes, {rollout_rate[best] / rollout_rate[1]:.2f}x over 1 lane "
            f"(whole runs: {run_rate[best] / run_rate[1]:.2f}x; the rest is Python: inputs, results, metrics); "
            f"on 2 cores the streamed runs would reach {2 * 60 * streamed_rate[best]:.0f} runs/min "
            f"and the rollout alone {2 * 60 * rollout_rate[best]:.0f} (target: 2000)"
        )

    print("\n3. the main job: bench (the reduced study + 4 runs with figures and animations), reproduce --quick")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    for command, target in ((["bench"], 30), (["reproduce", "--quick"], 20)) if 3 in sections else ():
        for label, cache_dir in (
            ("cold engine cache", tempfile.mkdtemp(prefix="sc-cold-")),
            ("warm engine cache", cache),
        ):
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [sys.executable, "-m", "sensorless_ctrl.cli", *command, "--out", f"{tmp}/b", "--quiet"]
                start = time.perf_counter()
                done = subprocess.run(
                    cmd, env={**env, "SENSORLESS_CTRL_CACHE": cache_dir}, check=True, capture_output=True, text=True
                )
                parts = [ln for ln in done.stdout.splitlines() if ln.startswith("time:")]
                print(
                    f"  {' '.join(command)}, {label}: {time.perf_counter() - start:.1f} s wall, process start included"
                    f"   (target <= {target} s){'; ' + parts[0] if parts else ''}"
                )

    if 4 not in sections:
        return
    print("\n4. both engines on the same 10 s run (one core)")
    call = (b.plant, b.observer, b.controller, b.reference, 10.0)
    kw = {"h_s": d["h_s"], "Ts_s": d["Ts_s"], "q0": b.q0, "seed": d["seed"]}
    t_py = best_of(lambda: simulate(*call, **kw), 2)
    t_c = best_of(lambda: simulate_compiled(*call, **kw), 3)
    n = round(10.0 / d["h_s"])
    print(f"  Python engine:   {1e6 * t_py / n:6.2f} µs/step ({10.0 / t_py:.2f}x real time)   (target <= 30)")
    print(f"  compiled engine: {1e6 * t_c / n:6.2f} µs/step ({10.0 / t_c:.1f}x real time)   (target <= 2.5)")


if __name__ == "__main__":
    main()
