"""How fast ``bench`` and ``sweep`` stop on Ctrl-C and SIGTERM, and that nothing survives them.

For each command and signal, ``--trials`` times: start the command in its own session, wait
until its workers run, signal the parent alone at a seeded random moment, and measure the time
from the signal to the parent's exit and to the last process of its group gone; SIGKILL is
measured too (to the last worker gone: the workers die with their parent). Prints, per row,
the median and worst of both times and how many processes survived (the target: 1 s, none).

    python benchmarks/bench_interrupt.py [--trials 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR

CLI = [sys.executable, "-m", "sensorless_ctrl.cli"]
COMMANDS = {
    "bench": ["bench", "--duration", "2", "--engine", "python", "--no-animation", "--quiet", "--workers", "2"],
    "sweep": [
        "sweep",
        str(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"),
        "--n",
        "8",
        "--duration",
        "1",
        "--engine",
        "python",
        "--workers",
        "2",
        "--quiet",
    ],
}


def group(pgid: int) -> set[int]:
    """Live processes of a process group, from /proc."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] not in ("Z", "X") and int(fields[2]) == pgid:
                out.add(int(entry.name))
    return out


def trial(argv: list[str], sig: int, rng: random.Random, folder: Path) -> tuple[float, float, int] | None:
    """(seconds to the parent's exit, seconds to the group's end, survivors), or None if it finished first."""
    proc = subprocess.Popen(
        [*CLI, *argv, "--out", str(folder / "out")],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    while len(group(proc.pid)) < 2 and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 1.5))
    if proc.poll() is not None:
        return None
    sent = time.perf_counter()
    proc.send_signal(sig)
    proc.wait()
    exited = time.perf_counter() - sent
    deadline = time.perf_counter() + 10
    while group(proc.pid) and time.perf_counter() < deadline:
        time.sleep(0.005)
    gone = time.perf_counter() - sent
    return exited, gone, len(group(proc.pid))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not sys.platform.startswith("linux"):
        sys.exit("this benchmark reads processes from /proc (Linux)")
    rng = random.Random(args.seed)
    print(f"{'command':<8}{'signal':<9}{'trials':>7}{'exit med':>10}{'exit max':>10}{'gone max':>10}{'survivors':>11}")
    worst = 0.0
    for name, argv in COMMANDS.items():
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            rows = []
            for _ in range(args.trials):
                with tempfile.TemporaryDirectory() as tmp:
                    got = trial(argv, sig, rng, Path(tmp))
                if got is not None:
                    rows.append(got)
            if not rows:
                print(f"{name:<8}{sig.name:<9}{0:>7}  (every trial finished before its signal)")
                continue
            exits, gones, survivors = zip(*rows)
            if sig != signal.SIGKILL:
                worst = max(worst, max(gones))
            print(
                f"{name:<8}{sig.name:<9}{len(rows):>7}{statistics.median(exits):>9.3f}s{max(exits):>9.3f}s"
                f"{max(gones):>9.3f}s{sum(survivors):>11}"
            )
    print(f"\nworst time from Ctrl-C or SIGTERM to the last process gone: {worst:.3f} s (target 1 s)")


if __name__ == "__main__":
    main()
