"""The drive's cost: µs per run-step of the compiled engine on the ideal plant and with a drive, side by side.

Runs the paper circle (super-twisting + Levant, 10 kHz) on the compiled engine, one run (one
lane) and a batch of 8 at the machine's preferred lanes, for the ideal torque source, a
first-order torque lag with one sample of transport delay, a second-order loop with it, and the
lag with a torque–speed limit and Stribeck friction too, flexible joints (Spong) with the lag
and the delay, LuGre friction, a measurement delay; alternating rounds, best of each (the
machine is shared). Prints µs per run-step and the ratio to the ideal plant (the targets: at most
1.3 with a lag and a delay, 2.5 with flexible joints).
Compilation is done first and reported apart (it is cached on disk).

With ``--bench``, also runs ``sensorless-ctrl bench`` (the whole benchmark, into a temporary
folder, twice: the second on a warm cache) and prints its wall time, the actuator maps' stage
and the ratio of the bench to the bench without that stage (the target: at most 1.25).

    python benchmarks/bench_actuator.py [--duration 2] [--rounds 3] [--bench]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from sensorless_ctrl.engine.compiled import preferred_lanes, simulate_compiled_batch
from sensorless_ctrl.plant import Actuator, Flexibility, Friction, MeasurementNoise
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

DRIVES = {
    "ideal torque source": (None, None),
    "lag 1 ms + delay 1 sample": (Actuator(time_constant_s=1e-3, delay_samples=1), None),
    "2nd-order 300 Hz + delay 1 sample": (Actuator(bandwidth_hz=300.0, damping=0.7, delay_samples=1), None),
    "+ torque-speed limit + Stribeck": (
        Actuator(time_constant_s=1e-3, delay_samples=1, peak_torque_nm=200.0, no_load_speed_rad_s=6.0),
        Friction(viscous=0.3, coulomb_nm=0.8, static_nm=1.2, stribeck_rad_s=0.05),
    ),
    "flexible joints + lag + delay": (
        Actuator(time_constant_s=1e-3, delay_samples=1),
        Flexibility((1e5, 1e5, 5e4, 2e4, float("inf")), (0.1, 0.1, 0.05, 0.01, 1e-6), (200.0, 200.0, 60.0, 10.0, 0.0)),
    ),
    "LuGre friction": (
        None,
        Friction(
            coulomb_nm=(0.8, 0.8, 0.4, 0.1, 1e-4),
            bristle_stiffness_nm_rad=(2e3, 2e3, 1e3, 500.0, 0.05),
            bristle_damping_nms_rad=(1.0, 1.0, 0.3, 0.05, 0.0),
        ),
    ),
    "measurement delay 1 sample": (None, MeasurementNoise("uniform", 1e-4, 0.0, 1)),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run (default 2)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds, best of (default 3)")
    parser.add_argument("--bench", action="store_true", help="also time the whole benchmark and its actuator maps")
    args = parser.parse_args()
    scenario = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": args.duration}
    )
    built = scenario.build()
    spec = scenario.spec
    lanes = preferred_lanes()
    cases = {}
    for name, (actuator, part) in DRIVES.items():
        change = {"actuator": actuator}
        if isinstance(part, Friction):
            change["friction"] = part
        elif isinstance(part, Flexibility):
            change["flexibility"] = part
        elif isinstance(part, MeasurementNoise):
            change["position_noise"] = part
        plant = dataclasses.replace(built.plant, **change)
        run = Run(plant, built.observer, built.controller, built.reference, args.duration, built.q0, None, 1,
                  spec.h_s, spec.Ts_s)  # fmt: skip
        cases[name] = [run], [dataclasses.replace(run, seed=s) for s in range(8)]
    start = time.perf_counter()
    for single, batch in cases.values():  # compile (or load) every library first
        simulate_compiled_batch([dataclasses.replace(single[0], duration_s=0.01)], lanes=1)
        simulate_compiled_batch([dataclasses.replace(r, duration_s=0.01) for r in batch], lanes=lanes)
    print(f"compiled (or loaded from the cache) in {time.perf_counter() - start:.1f} s")
    steps = round(args.duration / spec.h_s)
    best: dict[tuple[str, str], float] = {}
    for _ in range(args.rounds):
        for name, (single, batch) in cases.items():
            for label, runs, width in (("1 run, 1 lane", single, 1), (f"8 runs, {lanes} lanes", batch, lanes)):
                t0 = time.perf_counter()
                simulate_compiled_batch(runs, lanes=width)
                us = 1e6 * (time.perf_counter() - t0) / (steps * len(runs))
                best[(name, label)] = min(us, best.get((name, label), float("inf")))
    labels = ["1 run, 1 lane", f"8 runs, {lanes} lanes"]
    print(
        f"paper circle, super-twisting + Levant, {args.duration:g} s at 10 kHz; µs per run-step, best of {args.rounds}"
    )
    print(f"{'plant':<36}" + "".join(f"{label:>22}" for label in labels) + f"{'ratio':>9}")
    ideal = [best[("ideal torque source", label)] for label in labels]
    for name in DRIVES:
        row = [best[(name, label)] for label in labels]
        ratio = max(r / i for r, i in zip(row, ideal))
        print(f"{name:<36}" + "".join(f"{x:>22.3f}" for x in row) + f"{ratio:>9.2f}")
    print(
        "ratio: the larger of the two columns' ratios to the ideal plant "
        "(targets: <= 1.3 with a lag and a delay, <= 2.5 with flexible joints)"
    )
    if args.bench:
        for attempt in ("run 1 (the cache as found)", "run 2 (a warm cache)"):
            wall, stage = bench_wall()
            print(
                f"bench, {attempt}: {wall:.1f} s, of which the actuator maps {stage:.1f} s: "
                f"{wall / (wall - stage):.2f} x the bench without them (target <= 1.25)"
            )


def bench_wall() -> tuple[float, float]:
    """The whole benchmark's wall time and its actuator maps' stage (from its progress reports) [s]."""
    import tempfile
    from pathlib import Path

    from sensorless_ctrl.study.bench import run_bench

    marks: list[tuple[float, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_bench(Path(tmp) / "bench", progress=lambda fraction, detail: marks.append((time.perf_counter(), detail)))
        wall = time.perf_counter() - start
    before = [t for t, d in marks if "failures" in d]
    during = [t for t, d in marks if "actuator maps" in d]
    stage = (max(during) - max(before)) if before and during else float("nan")
    return wall, stage


if __name__ == "__main__":
    main()
