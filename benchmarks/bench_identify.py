"""Identification end to end on simulated arms: excitation, log, estimates, held-out torques, closed loop.

Run: python benchmarks/bench_identify.py [--quick]

On the Catalyst-5 (the paper's geometry, its plant's link masses perturbed as in the scenario
files, viscous and Coulomb friction and armature on every joint, position noise 1e-5 rad and a
20-bit encoder's quantization, positions and torques only) and on the UR5 (the same kind of plant):

1. ``design_excitation``: its condition number and the limits' margins;
2. the excitation tracked on the plant (``record_excitation``, 20 s at 1 kHz);
3. ``identify`` by OLS, WLS and the consistent SDP, with the zero-phase and the Levant estimators:
   the base parameters the data identifies (relative std under 5 %) against the plant's, the
   held-out torque RMS against the noise floor (the plant's true parameters on the same filtered
   held-out data), every link's smallest pseudo-inertia eigenvalue, the time taken;
4. on the Catalyst, the paper's DO-CTC rose with its laws on the CAD, the identified and the
   plant's exact model: IAE per joint side by side;
5. FIGAROH's derivative pipeline (PyPI ``figaroh``) on the same log, if it imports here (it is said when it does not).

Targets (issue: identification): identified base parameters within 5 % of the plant's, held-out
RMS within 1.5 × the noise floor, every link consistent, the identified model's closed-loop IAE
within 10 % of the exact model's on every joint, 20 s at 1 kHz identified in under 10 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sensorless_ctrl.identify import design_excitation, identify, load_log, regressor, robot_parameters
from sensorless_ctrl.identify.data import derivatives, parallel_filter
from sensorless_ctrl.identify.validate import closed_loop, record_excitation, validation_table
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

#: Per arm: the scenario, and the plant's friction and armature (per joint, scaled to the links).
ARMS = {
    "catalyst5": {
        "scenario": PAPER_SCENARIO_DIR / "paper_geometry_rose_do_ctc.toml",
        "overrides": {},
        "viscous": [0.3, 0.5, 0.3, 0.1, 2e-5],
        "coulomb_nm": [0.4, 0.6, 0.4, 0.15, 5e-5],
        "armature_kgm2": [0.05, 0.08, 0.04, 0.01, 5e-6],
    },
    "ur5": {
        "scenario": PAPER_SCENARIO_DIR / "gentle_rose_do_ctc.toml",
        "overrides": {"robot.name": "ur5", "plant.mass_factors": [1.08, 0.92, 1.06, 0.95, 1.04, 0.97]},
        "viscous": [2.0, 2.0, 1.5, 0.5, 0.5, 0.5],
        "coulomb_nm": [3.0, 3.0, 2.0, 0.8, 0.8, 0.8],
        "armature_kgm2": [0.3, 0.3, 0.2, 0.05, 0.05, 0.05],
    },
}


def plant_scenario(arm: str) -> object:
    spec = ARMS[arm]
    over = {
        **spec["overrides"],
        "plant.friction.enabled": True,
        "plant.friction.viscous": spec["viscous"],
        "plant.friction.coulomb_nm": spec["coulomb_nm"],
        "plant.actuator.enabled": True,
        "plant.actuator.armature_kgm2": spec["armature_kgm2"],
        "plant.noise.amplitude": 1e-5,
        "plant.noise.quantization": 2 * np.pi / 2**20,
        "plant.payload.times_s": [0.0],
        "plant.payload.masses_kg": [0.0],
        "plant.disturbance": [],
    }
    return load_scenario(spec["scenario"]).with_overrides(over)


def bench_arm(arm: str, duration: float, validate: bool, out: Path) -> dict[str, object]:
    spec = ARMS[arm]
    scenario = plant_scenario(arm)
    built = scenario.build()
    robot, plant = built.robot, built.plant
    t0 = time.perf_counter()
    exc = design_excitation(robot, duration_s=duration, periods=2)
    t_design = time.perf_counter() - t0
    m = exc.margins
    print(
        f"\n{arm}: excitation cond {exc.condition_number:.3g} (first random start {exc.start_condition_number:.3g}), "
        f"{t_design:.1f} s; smallest margins position {m.position.min():.0%}, speed {m.velocity.min():.0%}, "
        f"acceleration {m.acceleration.min():.0%}"
    )
    result = record_excitation(scenario, exc, seed=1)
    path = out / f"{arm}.npz"
    result.save(path)
    log = load_log(path, robot)
    true = robot_parameters(plant.robot, spec["viscous"], spec["coulomb_nm"])
    print(
        f"  log: {len(log.t_s)} samples at {1 / log.dt_s:g} Hz of y and tau; "
        f"max tracking error {np.abs(result.e).max():.2g} rad"
    )
    print(
        f"  {'method':<11}{'estimator':<11}{'identified':>11}{'worst err':>10}{'held-out/floor':>15}"
        f"{'min eig':>10}{'time':>7}"
    )
    best = None
    for estimator in ("zero-phase", "levant", "filtering"):
        for method in ("ols", "wls", "consistent"):
            ident = identify(log, robot, method=method, estimator=estimator)
            bt = ident.base.of(true)
            good = ident.identified & (np.abs(bt) > 0)
            rel = np.abs(ident.beta - bt)[good] / np.abs(bt)[good]
            # the noise floor: the plant's own parameters on the same filtered held-out data
            held = log.slice(log.t_s[0] + 0.75 * (log.t_s[-1] + log.dt_s - log.t_s[0]), log.t_s[-1] + log.dt_s)
            d = derivatives(held, robot, estimator, cutoff_hz=ident.cutoff_hz)
            Yh, th, _ = parallel_filter(regressor(robot, d.q, d.v, d.a), held.tau, robot.nv, held.dt_s, ident.cutoff_hz)
            floor = np.sqrt(np.mean((th - Yh @ true).reshape(-1, robot.nv) ** 2, axis=0))
            ratio = np.max(ident.holdout_rms / floor)
            eig = ident.min_pseudo_inertia_eigenvalues().min()
            print(
                f"  {method:<11}{estimator:<11}{int(good.sum()):>5} of {ident.base.rank:<3}{rel.max():>9.1%}"
                f"{ratio:>15.2f}{eig:>10.2g}{ident.wall_s:>6.1f}s"
            )
            if method == "consistent" and estimator == "zero-phase":
                best = ident
    assert best is not None
    summary: dict[str, object] = {"ident": best}
    if validate:
        folder = out / arm
        best.write(folder, scenario)
        table = closed_loop(
            scenario.with_overrides({"engine": "compiled"}),
            folder / "identified.urdf",
            best.pi[12 * robot.nv :].tolist(),
        )
        print("  " + validation_table(table).replace("\n", "\n  "))
        worst = float(np.max(np.abs(table["identified"] / table["exact"] - 1)))
        print(
            f"  closed loop: the identified model's IAE within {worst:.1%} of the exact model's on every joint "
            "(target 10 %)"
        )
    return summary


def figaroh_comparison(arm: str, out: Path) -> str:
    """FIGAROH's derivative pipeline (its zero-phase low-pass and finite differences) on the same log.

    What is compared is the derivatives: FIGAROH's low_pass_filter_data and
    calculate_first_second_order_differentiation, at the same 20 Hz cut-off, against this toolkit's
    zero-phase estimate; both then go through this toolkit's regressor and WLS (FIGAROH's own
    identification needs a robot configuration file per arm, which this script does not write).
    """
    try:
        from figaroh.identification.identification_tools import (
            calculate_first_second_order_differentiation,
            low_pass_filter_data,
        )
    except Exception as exc:  # any import failure is reported, not raised
        return f"FIGAROH does not import here ({type(exc).__name__}: {exc}); no comparison"
    from sensorless_ctrl.identify import base_parameters, least_squares

    spec = ARMS[arm]
    scenario = plant_scenario(arm)
    built = scenario.build()
    robot, plant = built.robot, built.plant
    log = load_log(out / f"{arm}.npz", robot)
    true = robot_parameters(plant.robot, spec["viscous"], spec["coulomb_nm"])
    base = base_parameters(robot)
    dt, fc = log.dt_s, 20.0
    cfg = {"ts": dt, "cut_off_frequency_butterworth": 4 * fc}  # FIGAROH's Wn = ts × cut-off / 2: 20 Hz
    start = time.perf_counter()
    q = low_pass_filter_data(log.q, cfg)
    tau = low_pass_filter_data(log.tau, cfg)
    q, v, a = calculate_first_second_order_differentiation(robot.model, q, cfg)
    Y, t, _ = parallel_filter(regressor(robot, q, v, a), tau[: len(q)], robot.nv, dt, fc)
    fit = least_squares(base.columns(Y), t, robot.nv, weighted=True)
    wall = time.perf_counter() - start
    bt = base.of(true)
    good = (fit.relative_std < 0.05) & (np.abs(bt) > 0)
    worst = float(np.max(np.abs(fit.beta - bt)[good] / np.abs(bt)[good]))
    return (
        f"FIGAROH's derivatives (its filtfilt and finite differences) on the {arm}'s log, then this regressor and "
        f"WLS: {int(good.sum())} of {base.rank} base parameters identified, the worst within {worst:.1%} "
        f"({wall:.1f} s); this toolkit's zero-phase estimate: the table above"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the Catalyst only, 10 s, no closed loop")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        bench_arm("catalyst5", 10.0 if args.quick else 20.0, not args.quick, out)
        if not args.quick:
            bench_arm("ur5", 20.0, False, out)
        print("\n" + figaroh_comparison("catalyst5", out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
