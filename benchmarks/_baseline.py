"""Measure a benchmark side by side against another revision of the package, in one run.

``with worktree(rev) as tree`` checks the revision out into a temporary git worktree (removed
afterwards, even on Ctrl-C); :func:`measure` runs a benchmark's ``--measure`` mode in a child
process whose ``sensorless_ctrl`` is that tree's, and returns the figures it prints as JSON. The
rounds alternate between the trees, and a figure's best over the rounds is kept, so that the
shared machine's load falls on both alike.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def worktree(rev: str) -> Iterator[Path]:
    """A temporary checkout of ``rev`` (a commit, tag or branch of this repository)."""
    tmp = Path(tempfile.mkdtemp(prefix="sc-baseline-"))
    tree = tmp / "tree"
    try:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(tree), rev],
            check=True,
            capture_output=True,
            text=True,
        )
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        sys.exit(f"cannot check out {rev!r}: {exc.stderr.strip()}")
    try:
        yield tree
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def measure(tree: Path, script: Path, args: list[str], env: dict[str, str] | None = None) -> dict:
    """Run ``script --measure ARGS`` with ``tree``'s package first on the path; its JSON output."""
    env = {**os.environ, **(env or {}), "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(script), "--measure", *args], env=env, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        sys.exit(f"the benchmark failed in {tree}:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def best_of(tree_args: dict[str, tuple], rounds: int) -> dict[str, dict[str, float]]:
    """Per tree label, the best (smallest) of each figure over ``rounds`` alternating runs.

    ``tree_args`` maps a label to (tree, script, args) or (tree, script, args, extra environment).
    """
    best: dict[str, dict[str, float]] = {label: {} for label in tree_args}
    for _ in range(rounds):
        for label, spec in tree_args.items():
            for key, value in measure(*spec).items():
                best[label][key] = min(value, best[label].get(key, float("inf")))
    return best
