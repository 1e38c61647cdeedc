"""Fuzz the deployed C controller: the recording reader and ctrl_step, 10^6 inputs each, with sanitizers.

Deploys the paper's super-twisting + Levant and DO-CTC scenarios and the 3-joint arm with a
continuous joint, builds each package's libFuzzer targets with clang (AddressSanitizer and
UndefinedBehaviorSanitizer, every report fatal), runs each target for ``--runs`` inputs from a
fixed seed, and prints the inputs executed, the crashes (a failed invariant, a sanitizer report or
a signal), libFuzzer's coverage counters, and the share of the lines and branches of the package's
own C files that the corpus executes (llvm-cov). A crash prints the input's file and the check.

    python benchmarks/fuzz_deploy.py [--runs 1000000] [--seed 1]

The targets' checks are in the package's fuzz_recording.c and fuzz_step.c; ``make fuzz`` in a
package builds them by hand.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from sensorless_ctrl.deploy import deploy
from sensorless_ctrl.deploy_checks import fuzz, fuzz_coverage, has_libfuzzer
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario

DATA = Path(__file__).parents[1] / "tests" / "data"


def _scenarios() -> dict[str, object]:
    arm = Scenario.from_dict(
        {
            "duration_s": 0.2,
            "robot": {"name": str(DATA / "arm3_continuous.urdf")},
            "plant": {"noise": {"amplitude": 1e-4}},
            "reference": {"path": "circle"},
            "observer": {"name": "levant"},
            "controller": {"name": "super_twisting"},
        }
    )
    return {
        "super-twisting + Levant": PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml",
        "DO-CTC + velocity sensor": PAPER_SCENARIO_DIR / "paper_geometry_circle_do_ctc.toml",
        "3-DOF arm, continuous joint": arm,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1_000_000, help="inputs per target and package")
    parser.add_argument("--seed", type=int, default=1, help="libFuzzer's seed")
    args = parser.parse_args(argv)
    if not has_libfuzzer():
        print("clang with libFuzzer is not installed (apt-get install clang): nothing to fuzz")
        return 1
    print(f"{args.runs} inputs per target, seed {args.seed}; ASan + UBSan, every report fatal")
    print(
        f"{'package':<28} {'target':<10} {'inputs':>9} {'crashes':>7} {'edges':>6} {'s':>6}"
        f"   lines / branches covered: controller.c  recording.c  laws.c"
    )
    crashes = 0
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fuzz-deploy-") as tmp:
        for i, (name, scenario) in enumerate(_scenarios().items()):
            folder = deploy(scenario, Path(tmp) / f"pkg{i}", record_s=0.2, timing_steps=0).folder
            for target in ("recording", "step"):
                report = fuzz(folder, target, args.runs, seed=args.seed)
                crashes += report.crashes
                cov = fuzz_coverage(folder, target)

                def share(file: str, cov=cov) -> str:
                    c = cov.get(file)
                    return "  -  " if c is None else f"{100 * c['lines']:.0f} / {100 * c['branches']:.0f} %"

                print(
                    f"{name:<28} {target:<10} {report.inputs:>9} {report.crashes:>7} {report.edges:>6} "
                    f"{report.seconds:>6.1f}   {share('controller.c'):>22}  {share('recording.c'):>11}  "
                    f"{share('laws.c'):>6}"
                )
                if report.crashes:
                    print(report.report)
    print(f"{crashes} crashes; {time.perf_counter() - start:.0f} s in all")
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
