"""Long runs in constant memory: the paper circle for 600 s (6e6 steps) on the compiled engine.

A run without histories accumulates its metrics inside the rollout and has each sample's
inputs made there (noise drawn from the run's numpy generators, payload, τd; the reference rows
fed a block at a time: ``sensorless_ctrl.engine.feed``), so its memory does not grow with its
duration. Each measurement runs in a fresh process, which reports its own peak RSS:

1. the streamed compiled run at 6 s, 60 s and 600 s: wall time, µs per step, peak RSS, and the
   RSS growth from 60 s to 600 s (the reference's IK solutions, 5 ms apart, are the only part
   that grows: about 40 bytes per ms);
2. the same 60 s scenario on the Python engine (histories, ``compute_metrics``) against the
   streamed compiled run: every metric side by side, and the largest relative difference.

The IK of each duration is solved once and cached on disk (the first 600 s run spends about a
minute on it; it is reported apart).

    python benchmarks/bench_long_run.py [--durations 6,60,600] [--compare 60]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap

os.environ.setdefault("OMP_NUM_THREADS", "1")

CHILD = textwrap.dedent(
    """
    import json, resource, sys, time
    import numpy as np
    from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
    from sensorless_ctrl.engine.compiled import streamed_metrics_batch
    from sensorless_ctrl.metrics import compute_metrics

    duration, engine = float(sys.argv[1]), sys.argv[2]
    scenario = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": duration, "engine": "compiled" if engine == "streamed" else "python"}
    )
    start = time.perf_counter()
    built = scenario.build()
    build_s = time.perf_counter() - start
    band, settle = scenario.spec.metrics.band_rad, scenario.spec.metrics.t_settle_s
    rss_built = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    if engine == "streamed":
        run = scenario.compiled_run(built)
        streamed_metrics_batch([run], [(band, settle)], h_s=scenario.spec.h_s, Ts_s=scenario.spec.Ts_s, lanes=1)
        start = time.perf_counter()  # the first call compiled (or loaded) the library
        (metrics,) = streamed_metrics_batch(
            [run], [(band, settle)], h_s=scenario.spec.h_s, Ts_s=scenario.spec.Ts_s, lanes=1
        )
    else:
        result = scenario.run_built(built)
        metrics = compute_metrics(result, band, settle, robot=built.robot, warn=False)
    wall = time.perf_counter() - start
    steps = round(duration / scenario.spec.h_s)
    print(json.dumps({
        "build_s": build_s, "wall_s": wall, "us_per_step": 1e6 * wall / steps, "steps": steps,
        "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "rss_built_mb": rss_built / 1024,
        "metrics": metrics.to_dict(),
    }))
    """
)


def measure(duration: float, engine: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(duration), engine], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise SystemExit(f"the {duration:g} s {engine} run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", default="6,60,600", help="durations of the streamed runs [s]")
    parser.add_argument("--compare", type=float, default=60.0, help="duration of the Python-engine comparison [s]")
    args = parser.parse_args()
    durations = [float(x) for x in args.durations.split(",")]
    print("paper circle, super-twisting + Levant, h = Ts = 1e-4 s, one lane, each run in a fresh process")
    print("\n1. streamed compiled runs (metrics accumulated in the rollout, inputs made there)")
    print(f"{'duration':>9} {'steps':>9} {'build [s]':>9} {'run [s]':>8} {'µs/step':>8} {'peak RSS [MB]':>13}")
    rows = {}
    for d in durations:
        r = measure(d, "streamed")
        rows[d] = r
        print(
            f"{d:>8g}s {r['steps']:>9} {r['build_s']:>9.1f} {r['wall_s']:>8.2f} {r['us_per_step']:>8.2f} "
            f"{r['rss_mb']:>13.0f}"
        )
    if len(durations) >= 2:
        a, b = durations[-2], durations[-1]
        growth = rows[b]["rss_mb"] - rows[a]["rss_mb"]
        from sensorless_ctrl.simulate import run_bytes

        histories = run_bytes(round(b / 1e-4), 1, 5, 5) / 1e6
        print(
            f"  peak RSS from {a:g} s to {b:g} s: {growth:+.0f} MB for {b / a:g}x the steps "
            f"({1e3 * growth / (b - a):.1f} MB per 1000 s simulated); the {b:g} s run with histories "
            f"would hold {histories:.0f} MB"
        )
    print(f"\n2. {args.compare:g} s of the same scenario: Python engine (histories) against the streamed compiled run")
    py, st = measure(args.compare, "python"), measure(args.compare, "streamed")
    print(f"  wall: Python {py['wall_s']:.1f} s ({py['us_per_step']:.1f} µs/step), compiled {st['wall_s']:.2f} s")
    worst = 0.0
    print(f"  {'metric':<22} {'Python engine':>40} {'compiled, streamed':>40}")
    for key, want in py["metrics"].items():
        got = st["metrics"][key]
        if not isinstance(want, list) and not isinstance(want, float):
            continue
        w, g = (want if isinstance(want, list) else [want]), (got if isinstance(got, list) else [got])
        for x, y in zip(w, g):
            if x is not None and y is not None and x != 0:
                worst = max(worst, abs(y - x) / abs(x))
        fmt = lambda v: " ".join("—" if x is None else f"{x:.4g}" for x in v)  # noqa: E731
        print(f"  {key:<22} {fmt(w):>40} {fmt(g):>40}")
    print(
        f"  largest relative difference: {worst:.1e} (a sliding-mode loop amplifies the engines' last-bit "
        "differences over a long run; the step-by-step agreement is held by tests/test_laws.py)"
    )


if __name__ == "__main__":
    main()
