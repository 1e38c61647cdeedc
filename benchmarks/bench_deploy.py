"""The deployed C controller's execution time per step, against the 100 µs sample time.

Deploys the paper's super-twisting + Levant and DO-CTC scenarios (``sensorless-ctrl deploy``),
builds each package with its portable flags (``-O2``, no ``-march``), checks its replay against
the Python engine's torques, and runs its ``timing`` harness: ``--steps`` calls of ``ctrl_step`` on
the recorded inputs, each timed with ``clock_gettime``. Prints min / median / 99.9th percentile /
max µs per step and the median's share of one core at 10 kHz. The maximum is that of a shared,
non-real-time machine (preemption included); the 99.9th percentile is the figure to plan with.

    python benchmarks/bench_deploy.py [--steps 1000000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from sensorless_ctrl.deploy import AGREEMENT, DEPLOY_FLAGS, deploy, stack_usage, timing
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR
from sensorless_ctrl.symbolic.export import c_compiler

SCENARIOS = {
    "super-twisting + Levant": "paper_geometry_circle_super_twisting.toml",
    "DO-CTC + velocity sensor": "paper_geometry_circle_do_ctc.toml",
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="ctrl_step calls timed per controller")
    parser.add_argument("--record-s", type=float, default=1.0, help="recorded run replayed and timed [s]")
    args = parser.parse_args(argv)
    if c_compiler() is None:
        print("no C compiler: nothing to measure")
        return 1
    print(f"built with {' '.join(DEPLOY_FLAGS)}; {args.steps} steps each, on the recorded {args.record_s:g} s run")
    header = f"{'controller':<26} {'min':>6} {'median':>7} {'99.9 %':>7} {'max':>8}  [µs/step]  core share at 10 kHz"
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-deploy-") as tmp:
        for name, file in SCENARIOS.items():
            package = deploy(PAPER_SCENARIO_DIR / file, Path(tmp) / file, record_s=args.record_s, timing_steps=0)
            rep = package.replay
            agree = "agrees" if rep.first_sample < 0 else f"exceeds {AGREEMENT:g} at sample {rep.first_sample}"
            print(f"{name}: replay of {rep.samples} samples, {rep.relative:.1g} of max |tau| ({agree})")
            stack = stack_usage(package.folder)
            if stack is not None:
                print(f"  ctrl_step stack: {stack.bytes} bytes ({' -> '.join(stack.path)}; plus libm's)")
            rows.append((name, timing(package.folder, args.steps)))
    print(header)
    for name, t in rows:
        print(
            f"{name:<26} {t.min_us:>6.2f} {t.median_us:>7.2f} {t.p999_us:>7.2f} {t.max_us:>8.1f}  "
            f"{'':9}  {100 * t.core_share:.2f} % (deadline {t.Ts_s * 1e6:g} µs)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
