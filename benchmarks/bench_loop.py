"""Speed of the Python simulation loop: a 10 s run at h = Ts = 1e-4 s on the Catalyst, one core.

Prints wall time, µs per step and the realtime factor (simulated / wall time) for
computed torque (true state) and for the sensorless super-twisting controller with
the Levant differentiator, both on the paper's circle, measured side by side.

    python benchmarks/bench_loop.py [--duration 10]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import sensorless_ctrl as sc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    h = 1e-4
    robot = sc.load_robot("catalyst5")
    reference = sc.make_reference(robot, "circle", args.duration)
    plant = sc.Plant.from_nominal(
        robot,
        [1.08, 0.92, 1.06, 0.95, 1.04],
        payload=sc.PayloadProfile.paper(),
        disturbance=sc.paper_disturbance(),
        position_noise=sc.MeasurementNoise("uniform", 1e-4),
    )
    q0 = reference.sample(np.zeros(1)).q[0] + 0.1
    cases = [
        ("computed torque + true state", sc.TrueState(robot, h), sc.ComputedTorque(robot, h)),
        ("super-twisting + Levant (implicit)", sc.LevantDifferentiator(robot, h), sc.SuperTwisting(robot, h)),
        (
            "super-twisting + Levant (explicit)",
            sc.LevantDifferentiator(robot, h, scheme="explicit"),
            sc.SuperTwisting(robot, h),
        ),
        ("DO-CTC + velocity sensor", sc.VelocitySensor(robot, h), sc.DisturbanceObserverCTC(robot, h)),
    ]
    steps = round(args.duration / h)
    print(f"{args.duration:g} s at h = Ts = {h:g} s ({steps} steps), Catalyst-5, paper circle, one process")
    print(f"{'case':<38}{'wall [s]':>10}{'µs/step':>10}{'realtime x':>12}")
    for label, observer, controller in cases:
        start = time.perf_counter()
        sc.simulate(plant, observer, controller, reference, args.duration, h_s=h, q0=q0, v0=np.zeros(5))
        wall = time.perf_counter() - start
        print(f"{label:<38}{wall:10.2f}{1e6 * wall / steps:10.1f}{args.duration / wall:12.2f}")


if __name__ == "__main__":
    main()
