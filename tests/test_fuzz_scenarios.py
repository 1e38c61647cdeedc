"""Fuzzed scenario files: mutations of the shipped files, truncations and type swaps.

Every outcome must be a valid scenario or one of the package's own errors, and every accepted
file must run (0.05 s, Python engine) to a result or to the package's own error: never another
exception. The examples are derandomized, so a run is reproducible.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

SOURCES = sorted(PAPER_SCENARIO_DIR.glob("*.toml"))
TEXTS = [p.read_text(encoding="utf-8") for p in SOURCES]
ASSIGNMENT = re.compile(r"^(\s*[A-Za-z_][A-Za-z0-9_]*\s*=\s*)(.+?)(\s*#.*)?$")
#: Values of other types and edge values, swapped in for a key's value.
SWAPS = [
    '"x"',
    '"false"',
    '""',
    "true",
    "false",
    "0",
    "-1",
    "1e9",
    "inf",
    "-inf",
    "nan",
    "[]",
    "[1, 2]",
    '["a"]',
    "[[1]]",
    "{}",
    "{ a = 1 }",
    "2.5",
    "1979-05-27",
]
settings.register_profile("fuzz", derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _assignments(text: str) -> list[int]:
    return [i for i, line in enumerate(text.splitlines()) if ASSIGNMENT.match(line)]


@st.composite
def mutated(draw) -> str:
    text = draw(st.sampled_from(TEXTS))
    kind = draw(st.sampled_from(["swap", "swap2", "truncate", "truncate_line", "drop", "duplicate", "garbage"]))
    lines = text.splitlines(keepends=True)
    if kind in ("swap", "swap2"):
        for _ in range(1 if kind == "swap" else 2):
            i = draw(st.sampled_from(_assignments("".join(lines))))
            m = ASSIGNMENT.match(lines[i].rstrip("\n"))
            assert m is not None
            lines[i] = m.group(1) + draw(st.sampled_from(SWAPS)) + "\n"
        return "".join(lines)
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))]
    if kind == "truncate_line":
        return "".join(lines[: draw(st.integers(0, len(lines)))])
    if kind == "drop":
        del lines[draw(st.integers(0, len(lines) - 1))]
        return "".join(lines)
    if kind == "duplicate":
        i = draw(st.integers(0, len(lines) - 1))
        return "".join(lines[: i + 1] + [lines[i]] + lines[i + 1 :])
    i = draw(st.integers(0, len(text)))
    junk = draw(st.text(alphabet="=[]\"'{},.#\n x0é", min_size=1, max_size=6))
    return text[:i] + junk + text[i:]


def check(text: str, folder: Path) -> str:
    """The outcome for one file: "refused", "ran" or "failed" (the package's error while running).

    Any other exception propagates.
    """
    path = folder / "fuzzed.toml"
    path.write_text(text, encoding="utf-8")
    try:
        scenario = load_scenario(path)
    except SensorlessCtrlError:
        return "refused"
    try:
        scenario.with_overrides({"duration_s": 0.05, "engine": "python"}).run()
    except SensorlessCtrlError:
        return "failed"
    return "ran"


@settings(settings.get_profile("fuzz"), max_examples=160)
@given(mutated())
def test_fuzzed_scenario_files_give_a_scenario_or_the_packages_error(text):
    with tempfile.TemporaryDirectory() as tmp:
        check(text, Path(tmp))  # any exception but the package's own fails the test


@pytest.mark.parametrize("source", SOURCES, ids=[p.name for p in SOURCES])
def test_every_truncation_is_refused_or_loads_the_whole_file(source, tmp_path):
    """Cut at every byte: refused, or exactly the complete scenario (a cut that lost only comments)."""
    raw = source.read_bytes()
    full = load_scenario(source).data
    path = tmp_path / "cut.toml"
    loaded = 0
    for k in range(len(raw)):
        path.write_bytes(raw[:k])
        try:
            data = load_scenario(path).data
        except SensorlessCtrlError:
            continue
        loaded += 1
        assert data == full, f"cut at byte {k} loads a different scenario: {raw[max(0, k - 40) : k]!r}"
    assert loaded < len(raw) // 50
