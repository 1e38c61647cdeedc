"""Speed of the Python simulation loop: a 10 s run at h = Ts = 1e-4 s on the Catalyst, one core.

Prints wall time, µs per step and the realtime factor (simulated / wall time) for
computed torque (true state) and for the sensorless super-twisting controller with
the Levant differentiator, both on the paper's circle, measured side by side.

With ``--baseline REV`` it measures this tree and the revision REV of the package side by side
(alternating rounds in child processes, best of each) and prints the ratio per case.

The plant runs on Pinocchio from Python by default here (``--plant-step numpy``), the loop every
revision has, so that ``--baseline`` compares like with like; ``--plant-step auto`` measures what
``simulate`` does by default for a run this long (its plant in C), and
``benchmarks/bench_mujoco.py`` sets that against MuJoCo's Python loop.

    python benchmarks/bench_loop.py [--duration 10] [--baseline REV] [--rounds 3] [--plant-step numpy]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import sensorless_ctrl as sc


def cases(robot, h):
    return [
        ("computed torque + true state", sc.TrueState(robot, h), sc.ComputedTorque(robot, h)),
        ("super-twisting + Levant (implicit)", sc.LevantDifferentiator(robot, h), sc.SuperTwisting(robot, h)),
        (
            "super-twisting + Levant (explicit)",
            sc.LevantDifferentiator(robot, h, scheme="explicit"),
            sc.SuperTwisting(robot, h),
        ),
        ("DO-CTC + velocity sensor", sc.VelocitySensor(robot, h), sc.DisturbanceObserverCTC(robot, h)),
    ]


def run(duration: float, plant_step: str = "numpy") -> dict[str, float]:
    """µs per step of each case."""
    import inspect

    options = {"plant_step": plant_step} if "plant_step" in inspect.signature(sc.simulate).parameters else {}
    h = 1e-4
    robot = sc.load_robot("catalyst5")
    reference = sc.make_reference(robot, "circle", duration)
    plant = sc.Plant.from_nominal(
        robot,
        [1.08, 0.92, 1.06, 0.95, 1.04],
        payload=sc.PayloadProfile.paper(),
        disturbance=sc.paper_disturbance(),
        position_noise=sc.MeasurementNoise("uniform", 1e-4),
    )
    q0 = reference.sample(np.zeros(1)).q[0] + 0.1
    steps = round(duration / h)
    out = {}
    for label, observer, controller in cases(robot, h):
        start = time.perf_counter()
        sc.simulate(plant, observer, controller, reference, duration, h_s=h, q0=q0, v0=np.zeros(5), **options)
        out[label] = 1e6 * (time.perf_counter() - start) / steps
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--baseline", help="a git revision to measure side by side with this tree")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds with --baseline (best of)")
    parser.add_argument(
        "--plant-step", choices=("numpy", "auto", "c"), default="numpy", help="how simulate steps the plant"
    )
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(run(args.duration, args.plant_step)))
        return
    steps = round(args.duration / 1e-4)
    print(
        f"{args.duration:g} s at h = Ts = 0.0001 s ({steps} steps), Catalyst-5, paper circle, one process, "
        f"plant_step={args.plant_step}"
    )
    if args.baseline is None:
        print(f"{'case':<38}{'wall [s]':>10}{'µs/step':>10}{'realtime x':>12}")
        for label, us in run(args.duration, args.plant_step).items():
            wall = us * steps * 1e-6
            print(f"{label:<38}{wall:10.2f}{us:10.1f}{args.duration / wall:12.2f}")
        return
    sys.path.insert(0, str(Path(__file__).parent))
    from _baseline import ROOT, best_of, worktree

    script = Path(__file__).resolve()
    with worktree(args.baseline) as tree:
        options = ["--duration", str(args.duration), "--plant-step", args.plant_step]
        trees = {"this tree": (ROOT, script, options)}
        trees[args.baseline] = (tree, script, options)
        best = best_of(trees, args.rounds)
    now, base = best["this tree"], best[args.baseline]
    print(f"best of {args.rounds} alternating rounds; µs/step")
    print(f"{'case':<38}{'this tree':>11}{args.baseline[:10]:>11}{'ratio':>8}{'realtime x':>12}")
    for label in now:
        print(
            f"{label:<38}{now[label]:11.1f}{base[label]:11.1f}{now[label] / base[label]:8.2f}"
            f"{1e6 / (now[label] * 1e4):12.2f}"
        )


if __name__ == "__main__":
    main()
