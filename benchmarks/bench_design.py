"""Validation of the super-twisting design (sensorless_ctrl.design): convergence over the box, chattering predicted.

1. A Monte Carlo over the uncertainty box (link-mass factors within ±10 %, the payload's maximum
   scaled within [0, 1], the seed of the noise) on the paper's gentle circle and rose: the share of
   runs that converge (every joint inside the scenario's band from its t_settle on) with (a) the
   designed gains, (b) the paper's (Table 3, and Table 2's L), (c) gains designed for half the
   bound and (d) for a tenth of it (with the designed L). Each run's measured perturbation slope
   is checked against the bound too.
2. The chattering prediction against the measurement over five torque-loop bandwidths and three
   delays (no measurement noise; the floor with it printed beside): the prediction's error in
   amplitude and frequency per joint.

Run: python benchmarks/bench_design.py [--runs N] [--figures DIR]   (N per path and gain set, default 20;
the figures of the circle's bound and chattering into DIR, default bench-design; docs/figures has them)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sensorless_ctrl.batch import BUILD_CACHE
from sensorless_ctrl.design import DEFAULT_BANDWIDTHS_HZ
from sensorless_ctrl.design.conditions import design_gains
from sensorless_ctrl.design.core import design_scenario
from sensorless_ctrl.design.measure import FLOOR_FACTOR, chattering_scan, measured_perturbation
from sensorless_ctrl.design.output import bound_figure, chattering_figure
from sensorless_ctrl.engine.runs import simulate_compiled_batch
from sensorless_ctrl.plots import save_figure
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario


def monte_carlo(path: str, n: int, seed: int) -> None:
    scenario = load_scenario(PAPER_SCENARIO_DIR / f"gentle_{path}_super_twisting.toml")
    start = time.perf_counter()
    design = design_scenario(scenario)
    print(f"{path}: designed in {time.perf_counter() - start:.1f} s")
    sets = {"designed": design.designed_overrides(), "paper": {}}
    for label, share in (("half the bound", 2.0), ("a tenth of it", 10.0)):
        g = design_gains(design.bound.rate_max / share, design.margin)
        sets[label] = {
            "controller.params.a": g.a.tolist(),
            "controller.params.b": g.b.tolist(),
            "observer.params.L": design.designed_L.tolist(),
        }
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(n):
        factors = (1.0 + design.bound.uncertainty.mass_spread * rng.uniform(-1, 1, 5)).round(4).tolist()
        scale = float(rng.uniform(0.0, 1.0))
        masses = [round(m * scale, 4) for m in scenario.spec.plant.payload.masses_kg]
        draws.append({"plant.mass_factors": factors, "plant.payload.masses_kg": masses, "seed": int(rng.integers(1e6))})
    band = scenario.spec.metrics.band_rad
    for name, gains in sets.items():
        runs = [scenario.with_overrides({**gains, **d}) for d in draws]
        built = [s.build(cache=BUILD_CACHE) for s in runs]
        results = simulate_compiled_batch([s.run_of(b) for s, b in zip(runs, built)])
        converged, worst, over, seen = 0, np.zeros(5), 0, np.zeros(5)
        for s, b, r in zip(runs, built, results):
            if isinstance(r, Exception):
                continue
            m = s.metrics_of(r, warn=False)
            peak = np.asarray(m.peak_after)
            worst = np.maximum(worst, peak)
            converged += bool(np.all(peak <= band))
            base = b.robot.with_payload(0.0).with_armature(b.plant.robot.model.armature)
            _, _, rate = measured_perturbation(b.controller.robot, base, r, design.bound.uncertainty.jumps_s)
            over += bool(np.any(np.abs(rate).max(axis=0) > design.bound.rate_max))
            seen = np.maximum(seen, np.abs(rate).max(axis=0) / design.bound.rate_max)
        print(
            f"  {name:<15} converged {converged}/{n} ({converged / n:.0%}); worst |e| after t_settle per joint "
            f"[mrad]: {', '.join(f'{1e3 * w:.2f}' for w in worst)}; runs whose slope exceeds the bound: {over} "
            f"(the largest measured slope / the bound: {', '.join(f'{x:.2f}' for x in seen)})"
        )


def chattering(path: str, figures: str | None = None) -> None:
    scenario = load_scenario(PAPER_SCENARIO_DIR / f"gentle_{path}_super_twisting.toml")
    design = design_scenario(scenario)
    start = time.perf_counter()
    scan = chattering_scan(design, DEFAULT_BANDWIDTHS_HZ, (0, 2, 5))
    took = time.perf_counter() - start
    print(f"chattering on the {path} ({took:.0f} s; the paper's gains; window {scan['window_s']} s)")
    floor = np.asarray(scan["floor"]["error_amplitude_rad"])
    print(f"  noise floor (the scenario's noise, ideal drive) [rad]: {', '.join(f'{x:.1e}' for x in floor)}")
    ideal = np.asarray(scan["ideal_floor"]["error_amplitude_rad"])
    print(f"  the sampling's own (ideal drive, no noise) [rad]: {', '.join(f'{x:.1e}' for x in ideal)}")
    amp_err, f_err, above = [], [], []
    for c in scan["cells"]:
        pe, me = np.asarray(c["predicted_error_rad"]), np.asarray(c["measured_error_rad"])
        pf, mf = np.asarray(c["predicted_hz"]), np.asarray(c["measured_hz"])
        a, f = pe / me - 1.0, pf / mf - 1.0
        amp_err.append(a)
        f_err.append(f)
        above.append(c["above_floor"])
        marks = ["" if x else "~" for x in c["above_floor"]]
        print(
            f"  {c['bandwidth_hz']:>5g} Hz, delay {c['delay_samples']}: amplitude "
            + " ".join(f"{m}{x:+4.0%}" for m, x in zip(marks, a))
            + " | frequency "
            + " ".join(f"{x:+4.0%}" for x in f)
            + f" | measured J1 {me[0]:.1e} rad at {mf[0]:.0f} Hz"
        )
    if figures:
        out = Path(figures)
        out.mkdir(parents=True, exist_ok=True)
        save_figure(bound_figure(design), out / f"design_bound_{path}.png")
        save_figure(chattering_figure(scan), out / f"design_chattering_{path}.png")
        print(f"  figures: {out / f'design_bound_{path}.png'}, {out / f'design_chattering_{path}.png'}")
    A, F, up = np.abs(np.asarray(amp_err)), np.abs(np.asarray(f_err)), np.asarray(above)
    print(
        f"  above {FLOOR_FACTOR:g}x the sampling's chattering ('~': not): {up.sum()} of {up.size} (cell, joint); "
        f"of those, within 30 % in amplitude: {np.mean(A[up] <= 0.3):.0%}, within 20 % in frequency: "
        f"{np.mean(F[up] <= 0.2):.0%}; worst amplitude error per joint: "
        + ", ".join(f"{x:.0%}" for x in np.where(up, A, 0.0).max(axis=0))
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=20, help="Monte Carlo runs per path and gain set")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--figures", default="bench-design", help="folder of the figures (the bound, the chattering)")
    args = parser.parse_args()
    for path in ("circle", "rose"):
        monte_carlo(path, args.runs, args.seed)
    chattering("circle", args.figures)


if __name__ == "__main__":
    main()
