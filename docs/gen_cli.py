"""Write docs/cli.md from the command line's own --help (run: python docs/gen_cli.py)."""

import contextlib
import io
import os
from pathlib import Path

from sensorless_ctrl.cli import build_parser

COMMANDS = ["run", "bench", "reproduce", "check", "list", "reference", "animate", "view", "sweep", "tune", "export"]


def help_text(args: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        build_parser().parse_args([*args, "--help"])
    return out.getvalue().rstrip()


def main() -> None:
    os.environ["COLUMNS"] = "100"
    parts = ["# Command line", "", "Every command prints its help with `--help`; this page is generated from it.", ""]
    parts += ["```", help_text([]), "```", ""]
    for cmd in COMMANDS:
        parts += [f"## `sensorless-ctrl {cmd}`", "", "```", help_text([cmd]), "```", ""]
    path = Path(__file__).parent / "cli.md"
    path.write_text("\n".join(parts), encoding="utf-8")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
