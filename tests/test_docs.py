"""Every Python code block of the docs and the README runs; the worked example runs and tracks."""

import ast
import os
import re
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sensorless_ctrl as sc

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)


def blocks(page):
    return [b for b in BLOCK.findall(page.read_text(encoding="utf-8")) if "--8<--" not in b]


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p)], ids=lambda p: p.name)
def test_code_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks")
    namespace = {"__name__": "__docs__"}
    for code in blocks(page):
        exec(compile(code, str(page), "exec"), namespace)


def test_worked_example_runs_on_both_engines_and_tracks(capsys):
    namespace = runpy.run_path(str(ROOT / "examples" / "custom_controller.py"))
    results = namespace["main"]()
    custom = results["integral sliding PD"]
    after = custom["python"].t_s > 1.5
    assert abs(custom["python"].e[after]).max() < 0.015  # the custom controller tracks the circle (within 15 mrad)
    assert custom["compiled"].meta["engine"] == "compiled"
    early = custom["python"].t_s <= 0.02
    assert np.abs(custom["python"].q[early] - custom["compiled"].q[early]).max() < 1e-8
    out = capsys.readouterr().out
    assert "IAE per joint" in out and "µs/step (compiled)" in out and "exported IntegralSlidingPD_step" in out
    tree = ast.parse((ROOT / "examples" / "custom_controller.py").read_text())
    law = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "IntegralSlidingPD")
    assert law.end_lineno - law.lineno + 1 < 20  # the law itself is short


def test_cli_page_lists_every_command_and_option():
    from sensorless_ctrl.cli import build_parser

    text = (ROOT / "docs" / "cli.md").read_text()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, cmd in sub.choices.items():
        assert f"## `sensorless-ctrl {name}`" in text, f"docs/cli.md lacks {name}: run python docs/gen_cli.py"
        for action in cmd._actions:
            for opt in action.option_strings:
                assert opt in text, f"docs/cli.md lacks {name} {opt}: run python docs/gen_cli.py"


@pytest.mark.skipif(os.environ.get("SKIP_MKDOCS") == "1", reason="asked to skip")
def test_documentation_builds(tmp_path):
    pytest.importorskip("mkdocs")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "index.html").is_file()


SHELL = re.compile(r"```bash\n(.*?)```", re.DOTALL)

#: Simulated time of the docs' commands in the test [s]: the same commands and options, shorter runs
#: (the full-length runs of bench, sweep and tune are tested in test_cli, test_sweep, test_tuning).
SHORT_S = 0.3
#: Monte Carlo conditions per path of the docs' bench commands in the test (the study at its
#: default size is tested in test_reproduction and test_cli).
SHORT_CONDITIONS = 2
#: Options the docs' bench commands get in the test: no figures or animations (drawing them is
#: two thirds of a short bench's time; test_cli checks every figure of a bench).
BENCH_EXTRA = "--no-figures"
_TIMED = re.compile(r"(sensorless-ctrl\s+(?:bench|run|sweep|tune)\b)")
_STUDY = re.compile(r"(sensorless-ctrl\s+bench\b)")


def shortened(block: str) -> str:
    """``block`` with every simulating command's ``--duration`` set to :data:`SHORT_S` (and bench's
    ``--conditions`` to :data:`SHORT_CONDITIONS`, plus :data:`BENCH_EXTRA`)."""
    out = []
    for line in block.replace("\\\n", " ").splitlines():
        if _TIMED.search(line):
            if re.search(r"--duration\s+\S+", line):
                line = re.sub(r"--duration\s+\S+", f"--duration {SHORT_S:g}", line)
            else:
                line = _TIMED.sub(rf"\1 --duration {SHORT_S:g}", line, count=1)
        if _STUDY.search(line):
            if re.search(r"--conditions\s+\S+", line):
                line = re.sub(r"--conditions\s+\S+", f"--conditions {SHORT_CONDITIONS}", line)
            else:
                line = _STUDY.sub(rf"\1 --conditions {SHORT_CONDITIONS}", line, count=1)
            if BENCH_EXTRA not in line:
                line = _STUDY.sub(rf"\1 {BENCH_EXTRA}", line, count=1)
        out.append(line)
    return "\n".join(out)


def test_shortened_commands_keep_their_options():
    block = "sensorless-ctrl tune a.toml --params a,b --duration 1.5 \\\n    --out x --quiet\nsensorless-ctrl list\n"
    first, second = shortened(block).splitlines()
    assert first.split() == "sensorless-ctrl tune a.toml --params a,b --duration 0.3 --out x --quiet".split()
    assert second == "sensorless-ctrl list"
    assert shortened("sensorless-ctrl bench --out b --quiet  # about 35 s") == (
        "sensorless-ctrl bench --no-figures --conditions 2 --duration 0.3 --out b --quiet  # about 35 s"
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "page", [p for p in PAGES if p.name != "README.md" and SHELL.findall(p.read_text())], ids=lambda p: p.name
)
def test_shell_blocks_run(page, tmp_path):
    """The docs' ``bash`` blocks run as they are, with shorter simulated runs (:func:`shortened`).

    ``console`` blocks (installation, the 100 s ``--all`` benchmark, a cluster address) are shown
    only; the README's two set-up commands are what ``.ci/run`` itself does.
    """
    import shutil

    if shutil.which("sensorless-ctrl") is None:
        pytest.skip("the sensorless-ctrl command is not installed")
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks")
    env = {**os.environ, "MPLBACKEND": "Agg"}  # the session's engine cache (conftest.py)
    for block in SHELL.findall(page.read_text(encoding="utf-8")):
        proc = subprocess.run(
            ["bash", "-e", "-c", shortened(block)], cwd=tmp_path, env=env, capture_output=True, text=True, check=False
        )
        assert proc.returncode == 0, f"{page.name}:\n{block}\n{proc.stderr[-2000:]}"


@pytest.mark.parametrize(("script", "law"), [("slotine_li.py", "UserSlotineLi"), ("task_space.py", "UserTaskSpace")])
def test_user_examples_on_the_design_api_run_sensorless_on_both_engines_and_export(script, law, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    namespace = runpy.run_path(str(ROOT / "examples" / script))
    from _compare import run_both_engines

    runs = run_both_engines(namespace[law], duration_s=0.7)
    assert runs["compiled"].meta["engine"] == "compiled"
    early = runs["python"].t_s <= 0.02
    assert np.abs(runs["python"].q[early] - runs["compiled"].q[early]).max() < 1e-8
    robot = sc.load_robot("catalyst5")
    metrics = sc.compute_metrics(runs["python"], t_settle_s=0.2, robot=robot)
    assert metrics.tool_peak_after_mm < 10.0  # the tool tracks the circle within 1 cm (measured: 7.3 and 1.9 mm)
    out = capsys.readouterr().out
    assert "engines' largest |Δq|" in out and f"exported {law}_step" in out and "tool error" in out
    tree = ast.parse((ROOT / "examples" / script).read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == law)
    assert cls.end_lineno - cls.lineno + 1 < 30  # the law itself is short


def test_the_markdown_api_reference_is_current_and_documents_every_public_name():
    """docs/reference/ holds every public module's names with their docstrings, as the code has them now."""
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import gen_api
    finally:
        sys.path.pop(0)
    pages = gen_api.pages()
    stale = [n for n, text in pages.items() if (ROOT / "docs" / "reference" / n).read_text() != text]
    assert stale == [], f"run python docs/gen_api.py: stale {stale}"
    assert {"sensorless_ctrl.result.md", "sensorless_ctrl.errors.md", "sensorless_ctrl.controllers.md"} <= set(pages)
    undocumented = [n for n, text in pages.items() if "(no docstring)" in text]
    assert undocumented == []
    controllers = pages["sensorless_ctrl.controllers.md"]
    assert "## `TaskSpaceSuperTwisting`" in controllers
    result = pages["sensorless_ctrl.result.md"]
    assert "SimulationResult.save(" in result and "SimulationResult.load(" in result and "controller_state" in result
    assert "result: The partial" in pages["sensorless_ctrl.errors.md"]  # SimulationDivergedError.result
