"""Regenerate the full reproduction study shown in docs/reproduction.md (run: python docs/make_reproduction.py).

Runs ``sensorless-ctrl reproduce`` into a temporary folder, then copies its report, its data files
(not the per-run records) and its figures into ``docs/study/``, with the figure links made relative
to ``docs/`` (the report is included into docs/reproduction.md).
"""

import shutil
import sys
import tempfile
from pathlib import Path

from sensorless_ctrl.cli import main as cli
from sensorless_ctrl.study.report import DATA_FILES

DOCS = Path(__file__).resolve().parent
KEEP = ("report.md", *DATA_FILES)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "study"
        code = cli(["reproduce", "--out", str(out), *sys.argv[1:]])
        if code:
            return code
        target = DOCS / "study"
        if target.exists():
            shutil.rmtree(target)
        (target / "figures").mkdir(parents=True)
        for name in KEEP:
            shutil.copy2(out / name, target / name)
        for fig in (out / "figures").glob("*.png"):
            shutil.copy2(fig, target / "figures" / fig.name)
        report = (target / "report.md").read_text(encoding="utf-8")
        report = report.replace("](figures/", "](study/figures/")
        report = "#" + report if report.startswith("# ") else report  # a section of docs/reproduction.md
        (target / "report.md").write_text(report, encoding="utf-8")
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
