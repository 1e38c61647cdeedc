"""Check that a refactoring leaves the study's outputs unchanged, bit for bit, on this machine.

    python benchmarks/check_study.py --baseline main~3           # the full study, this tree and another
    python benchmarks/check_study.py --quick --baseline main~3   # reproduce --quick, likewise
    python benchmarks/check_study.py                             # the full study against docs/study/

Runs ``sensorless-ctrl reproduce`` (``--quick``: the reduced study) with this tree's package and
compares its data files (and the report, but for its wall-time lines and its table of where the time
went) with those of the documented study in ``docs/study/`` or, with ``--baseline REV``, with those
of the same command run with that revision's package (a temporary git worktree, removed afterwards).
Prints one line per file: ``same``, ``same, and N lines added`` (a new section, a new key: every
line of the baseline is kept), ``new`` (a file the baseline has not), or ``DIFFERS`` (a line of the
baseline changed or removed), and exits 1 if any differs. The chattering of the loops amplifies
last-bit differences, so the check holds on one machine, not across machines: the documented study
was made by an older build on another machine, and a refactoring is checked with ``--baseline``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from _baseline import worktree

from sensorless_ctrl.study.report import DATA_FILES

ROOT = Path(__file__).resolve().parents[1]
FILES = (*DATA_FILES, "report.md")
#: Lines of the report that hold a wall time (they differ between any two runs).
TIMED = re.compile(r"wall time|\d+(\.\d+)? s\b.*(run|took|wall)|took \d", re.IGNORECASE)


def reproduce(tree: Path, out: Path, quick: bool) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
    # Run from a folder that holds no package: ``python -m`` puts the working folder first on the
    # path, before PYTHONPATH, and a run from the repository's root would import its own tree.
    where = dict(env=env, cwd=out.parent, capture_output=True, text=True)
    probe = subprocess.run([sys.executable, "-c", "import sensorless_ctrl; print(sensorless_ctrl.__file__)"], **where)
    if not Path(probe.stdout.strip()).resolve().is_relative_to(tree.resolve()):
        sys.exit(f"the child imports {probe.stdout.strip() or probe.stderr[-500:]!r}, not {tree}'s package")
    cmd = [sys.executable, "-m", "sensorless_ctrl.cli", "reproduce", "--out", str(out), "--quiet"]
    proc = subprocess.run([*cmd, *(["--quick"] if quick else [])], **where)
    if proc.returncode != 0:
        sys.exit(f"reproduce failed in {tree}:\n{proc.stderr[-2000:]}")


def text_of(path: Path, name: str) -> str:
    text = path.read_text(encoding="utf-8")
    if name == "report.md":  # the documented copy links its figures from docs/
        text = text.replace("](study/figures/", "](figures/")
        text = text.removeprefix("#") if text.startswith("##") else text  # docs/ includes it one level down
        text = re.sub(r"\n## Where the time went\n.*?(?=\n## |\Z)", "\n", text, flags=re.DOTALL)  # measured times
        text = "\n".join(line for line in text.splitlines() if not TIMED.search(line))
    return text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the reduced study (reproduce --quick)")
    parser.add_argument("--baseline", default=None, help="a git revision to compare with (default: docs/study/)")
    args = parser.parse_args()
    if not args.baseline and args.quick:
        parser.error("docs/study/ holds the full study: --quick needs --baseline REV")
    with tempfile.TemporaryDirectory(prefix="sc-check-") as tmp:
        mine = Path(tmp) / "mine"
        print(f"reproducing{' --quick' if args.quick else ''} with this tree ...", flush=True)
        reproduce(ROOT, mine, args.quick)
        if args.baseline:
            theirs = Path(tmp) / "theirs"
            with worktree(args.baseline) as tree:
                print(f"reproducing with {args.baseline} ...", flush=True)
                reproduce(tree, theirs, args.quick)
        else:
            theirs = ROOT / "docs" / "study"
        differ = 0
        for name in FILES:
            if not (theirs / name).is_file():
                print(f"{name:<22} new (the baseline has no such file)")
                continue
            a, b = text_of(mine / name, name), text_of(theirs / name, name)
            if a == b:
                print(f"{name:<22} same")
                continue
            added, removed = _changed_lines(b, a)
            if removed:
                differ += 1
                print(f"{name:<22} DIFFERS: {removed[0][:100]!r} (and {len(removed) - 1} more lines) changed")
            else:
                print(f"{name:<22} same, and {len(added)} lines added")
        print(f"{len(FILES) - differ} of {len(FILES)} files keep every line of {args.baseline or 'docs/study/'}")
    return 1 if differ else 0


def _changed_lines(old: str, new: str) -> tuple[list[str], list[str]]:
    """The lines ``new`` adds to ``old``, and the lines of ``old`` it changes or removes."""
    import difflib

    added, removed = [], []
    for line in difflib.unified_diff(old.splitlines(), new.splitlines(), lineterm="", n=0):
        if line.startswith(("+++", "---", "@@")):
            continue
        (added if line.startswith("+") else removed).append(line[1:])
    return added, removed


if __name__ == "__main__":
    sys.exit(main())
