"""The package's import graph: no cycle (counting imports inside functions), no private name reached across modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sensorless_ctrl"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> tuple[dict[str, set[str]], list[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    edges: dict[str, set[str]] = {m: set() for m in modules}
    private = []
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + [base]).strip(".")
                if not base.startswith("sensorless_ctrl"):
                    continue
                for alias in node.names:
                    target = f"{base}.{alias.name}"
                    edges[name].add(target if target in modules else base)
                    if alias.name.startswith("_") and target not in modules:
                        private.append(f"{name} imports {base}.{alias.name}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("sensorless_ctrl"):
                        edges[name].add(alias.name)
    for m in edges:  # a package's __init__ importing its own submodules is not a cycle through them
        edges[m] = {t for t in edges[m] if t in modules and t != m and not (m.startswith(t + ".") and t)}
    return edges, private


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    edges, _ = _graph()
    assert len(edges) > 50
    assert _cycles(edges) == []


def test_the_walker_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_private_name_is_imported_across_modules():
    _, private = _graph()
    assert private == []


def test_every_type_ignore_says_why():
    """A ``# type: ignore`` names its error code and is explained, on its line or the comment line above."""
    import re

    pattern = re.compile(r"#\s*type:\s*ignore(\[[a-z-, ]+\])?(.*)$")
    found = 0
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = path.read_text(encoding="utf-8").splitlines()
        for i, line in enumerate(lines):
            m = pattern.search(line)
            if m is None:
                continue
            found += 1
            where = f"{path.relative_to(PACKAGE.parent)}:{i + 1}"
            assert m.group(1), f"{where}: a type: ignore without an error code"
            explained = m.group(2).strip().startswith("#") or (i > 0 and lines[i - 1].strip().startswith("#"))
            assert explained, f"{where}: a type: ignore without a reason"
    assert found >= 1  # the scan reads the package (it holds a few, each explained)
