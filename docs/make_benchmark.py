"""Regenerate docs/benchmark.md, the report of ``sensorless-ctrl bench`` (run: python docs/make_benchmark.py).

Runs ``sensorless-ctrl bench`` (extra arguments are passed on, e.g. ``--all``) into a temporary
folder, then copies its report to ``docs/benchmark.md`` and its PNG figures to
``docs/bench/figures/`` with the links made relative to ``docs/``. The animations stay out of the
docs (``docs/figures/paper_circle.gif`` shows the arm).
"""

import shutil
import sys
import tempfile
from pathlib import Path

from sensorless_ctrl.cli import main as cli

DOCS = Path(__file__).resolve().parent


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench"
        code = cli(["bench", "--out", str(out), "--no-animation", *sys.argv[1:]])
        if code:
            return code
        target = DOCS / "bench"
        if target.exists():
            shutil.rmtree(target)
        (target / "figures").mkdir(parents=True)
        for fig in (out / "figures").glob("*.png"):
            shutil.copy2(fig, target / "figures" / fig.name)
        report = (out / "report.md").read_text(encoding="utf-8").replace("](figures/", "](bench/figures/")
        (DOCS / "benchmark.md").write_text(report, encoding="utf-8")
    print(f"wrote {DOCS / 'benchmark.md'} and {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
