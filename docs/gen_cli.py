"""Write docs/cli.md from the command line's own --help (run: python docs/gen_cli.py)."""

import contextlib
import io
import os
from pathlib import Path

from sensorless_ctrl.cli import build_parser

COMMANDS = [
    "run",
    "bench",
    "reproduce",
    "check",
    "list",
    "reference",
    "animate",
    "view",
    "sweep",
    "tune",
    "design",
    "excite",
    "identify",
    "export",
    "deploy",
    "schema",
]


INTERRUPTIONS = [
    "## Exit codes, interruptions and resuming",
    "",
    "| exit code | meaning |",
    "|---|---|",
    "| 0 | done |",
    "| 1 | done, but a run failed (`bench`), every run failed (`sweep`, which prints the first reason), "
    "or the arm is not served (`check`) |",
    "| 2 | a bad argument, scenario file, result file or path (a URDF that is missing or does not parse, "
    "an output that already exists without `--force`): one line says which and what is allowed |",
    "| 130 | stopped by Ctrl-C (SIGINT) |",
    "| 143 | stopped by SIGTERM |",
    "",
    "Ctrl-C and SIGTERM stop a command within a second: its worker processes are killed, not",
    "left to run the queue, and a worker never outlives its parent, even one killed by SIGKILL",
    "(`prctl(PR_SET_PDEATHSIG)` on Linux; elsewhere the workers poll their parent). What was",
    "finished is kept, and the last line says where and how to resume:",
    "",
    "- `bench` and `reproduce` keep each finished run in `.OUT.partial` beside `--out`; the same",
    "  command resumes from it and renames it to `OUT` when the report is written. A record that",
    "  is damaged, or that belongs to other options, is run again.",
    "- `sweep` keeps each finished run in `OUT/runs/`; the same command resumes, and a damaged",
    "  record or `plan.json` is recomputed.",
    "- `run`, `tune`, `design`, `export` and `deploy` build their folder as `.OUT.partial-PID` and remove it on any",
    "  failure: a single run is not worth resuming.",
    "",
    "A folder moves into place with Ctrl-C and SIGTERM held back, so a signal lands before the move",
    "(the staging folder is whole, and the command says what it kept) or after it (the command says",
    "that `OUT` was complete before the signal arrived: nothing to resume). An existing output is",
    "refused in those words, `--out 'OUT' already exists (pass --force to replace it)`, and where it is",
    "the same study's finished output (`bench`, `reproduce`), the message says so.",
    "",
    "Tests land a signal at each named moment of a command deterministically: with",
    "`SENSORLESS_CTRL_PAUSE_AT=NAME` (`started`, `run-stored`, `bench-run-stored`, `outputs-written`,",
    "`committing`, `finished`) the command stops there, writes `$SENSORLESS_CTRL_PAUSE_FILE` if set, and",
    "waits for a signal.",
    "",
    "No command leaves a `.part` file: every file is written under a temporary name and renamed,",
    "and the temporary is removed on failure.",
    "",
]


def help_text(args: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        build_parser().parse_args([*args, "--help"])
    return out.getvalue().rstrip()


def main() -> None:
    os.environ["COLUMNS"] = "100"
    parts = ["# Command line", "", "Every command prints its help with `--help`; this page is generated from it.", ""]
    parts += ["```", help_text([]), "```", ""]
    parts += INTERRUPTIONS
    for cmd in COMMANDS:
        parts += [f"## `sensorless-ctrl {cmd}`", "", "```", help_text([cmd]), "```", ""]
    path = Path(__file__).parent / "cli.md"
    path.write_text("\n".join(parts), encoding="utf-8")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
