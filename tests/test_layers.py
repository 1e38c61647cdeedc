"""The layers of sensorless_ctrl._layers hold: no import, at the top or inside a function, runs up the list.

The import-cycle test (test_imports) finds cycles between modules; this one finds a module that
reaches a higher layer (a lazy import included, which hides a cycle at folder level from it), and
cycles between folders.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from sensorless_ctrl._layers import DEPRECATED, LAYERS

from .test_imports import _cycles  # the one cycle finder (Tarjan) of the import tests

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sensorless_ctrl"


def modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        if parts and parts[0] == "_typing":
            continue
        out[".".join(parts)] = path
    return out


def layer_of(name: str) -> int:
    """The layer of a module: that of the longest name in LAYERS that is it or contains it."""
    best, where = -1, None
    for i, (_, _, names) in enumerate(LAYERS):
        for entry in names:
            if (entry == name or (entry and name.startswith(entry + ".")) or entry == "") and len(entry) > best:
                best, where = len(entry), i
    assert where is not None, f"sensorless_ctrl.{name} is in no layer of sensorless_ctrl/_layers.py"
    return where


def imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The package's modules ``name`` imports, anywhere in its file (relative to the package)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets = []
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".") if package else []
                up = up[: len(up) - node.level + 1]
                base = ".".join([*up, base]).strip(".")
                base = f"sensorless_ctrl.{base}".rstrip(".")
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for t in targets:
            if t == "sensorless_ctrl" or t.startswith("sensorless_ctrl."):
                rel = t.removeprefix("sensorless_ctrl").lstrip(".")
                while rel not in known and rel:
                    rel = rel.rpartition(".")[0]
                if rel in known and rel != name:
                    out.add(rel)
    return out


def edges() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(path, name, set(mods)) for name, path in mods.items()}


def _deprecated(a: str, b: str) -> bool:
    return any(a == x and (b == y or b.startswith(y + ".")) for x, y in DEPRECATED)


def test_every_module_is_in_a_layer():
    for name in modules():
        layer_of(name)


def test_no_import_runs_up_the_layers():
    up = []
    for a, targets in edges().items():
        for b in targets:
            if b and not a.startswith(b + ".") and layer_of(b) > layer_of(a) and not _deprecated(a, b):
                up.append(f"sensorless_ctrl.{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})")
    assert up == []


def folder(name: str) -> str:
    return name.split(".")[0]


def test_no_cycle_between_folders():
    """Collapsed to their top-level module or package, the imports form no cycle (deprecated re-exports aside)."""
    graph: dict[str, set[str]] = {}
    for a, targets in edges().items():
        if not a:
            continue  # the package's own __init__ re-exports everything
        for b in targets:
            if b and folder(a) != folder(b) and not _deprecated(a, b):
                graph.setdefault(folder(a), set()).add(folder(b))
                graph.setdefault(folder(b), set())
    assert _cycles(graph) == []


def test_the_checks_find_what_they_look_for():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert layer_of("controllers.super_twisting") > layer_of("gains") > layer_of("references.task")
    assert layer_of("symbolic.trace") > layer_of("controllers") > layer_of("symbolic.dynamics")
    lazy = imports(PACKAGE / "symbolic" / "__init__.py", "symbolic", set(modules()))
    assert "deploy" in lazy  # an import inside a function is found


@pytest.mark.parametrize("layer", [name for name, _, _ in LAYERS])
def test_the_architecture_page_lists_every_layer(layer):
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    row = next((line for line in text.splitlines() if line.startswith(f"| {layer} |")), None)
    assert row is not None, f"docs/architecture.md has no row for the layer {layer!r}"
    names = next(n for name, _, n in LAYERS if name == layer)
    for n in names:
        if n:
            assert f"`{n}`" in row, f"docs/architecture.md's row {layer!r} lacks `{n}`"


@pytest.mark.parametrize(
    ("old", "new", "name"),
    [
        ("sensorless_ctrl.bench", "sensorless_ctrl.study.bench", "run_bench"),
        ("sensorless_ctrl.symbolic.deployment", "sensorless_ctrl.deploy", "deploy_parts"),
        ("sensorless_ctrl.engine.plant_step", "sensorless_ctrl.native.plant_step", "plant_stepper"),
        ("sensorless_ctrl.engine.batched_c", "sensorless_ctrl.native.batched_c", "generate"),
    ],
)
def test_a_moved_module_still_works_for_one_release_and_says_where_it_went(old, new, name):
    import importlib
    import sys

    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        module = importlib.import_module(old)
    assert getattr(module, name) is getattr(importlib.import_module(new), name)


def test_the_symbolic_packages_moved_names_warn():
    import sensorless_ctrl.deploy as deploy
    import sensorless_ctrl.symbolic as symbolic

    with pytest.warns(DeprecationWarning, match="sensorless_ctrl.deploy.deploy"):
        assert symbolic.deploy is deploy.deploy
    with pytest.raises(AttributeError):
        _ = symbolic.no_such_name
