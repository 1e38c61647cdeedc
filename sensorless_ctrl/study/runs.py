"""The records of a benchmark's runs, shared by the benchmark and its report.

:class:`BenchCase` is one run to do, :class:`BenchRun` what it gave; :func:`iae_table` prints
a list of them like the paper's Table 4.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sensorless_ctrl.study.paper import DO, STA

if TYPE_CHECKING:  # pragma: no cover
    from sensorless_ctrl.scenario import Scenario

__all__ = ["BenchCase", "BenchRun", "iae_table", "main_runs"]


@dataclass(frozen=True)
class BenchCase:
    """One run of the benchmark.

    Attributes:
        path: "circle" or "rose".
        label: Controller and velocity source, e.g. "super_twisting+levant".
        scenario: The scenario to run.
    """

    path: str
    label: str
    scenario: Scenario


@dataclass
class BenchRun:
    """What a finished run returns to the benchmark.

    Attributes:
        case: The case it ran.
        metrics: Its :class:`~sensorless_ctrl.metrics.Metrics` as a dictionary (empty if it failed).
        wall_s: Wall time [s].
        data_file: Its stored histories ("" if none).
        error: Why it failed ("" if it did not).
        engine: The engine that ran it.
        engine_note: Why it fell back to Python ("" if it did not).
        effort_limit_nm: The robot's effort limits [N·m] (empty if it failed), for the report.
    """

    case: BenchCase
    metrics: dict[str, Any]
    wall_s: float
    data_file: str
    error: str = ""
    engine: str = ""
    engine_note: str = ""
    effort_limit_nm: tuple[float, ...] = ()


def main_runs(runs: Sequence[BenchRun], path: str) -> dict[str, BenchRun]:
    """The paper's two schemes' finished runs on ``path``, by label."""
    return {r.case.label: r for r in runs if r.case.path == path and r.case.label in (STA, DO) and not r.error}


def iae_table(runs: Sequence[BenchRun]) -> str:
    """The per-joint IAE table as plain text, like the paper's Table 4."""
    n = max((len(r.metrics.get("iae", [])) for r in runs), default=5)
    width = max(len(r.case.label) for r in runs) + 2
    head = f"{'path':<7}{'controller':<{width}}" + "".join(f"{'j' + str(j + 1):>9}" for j in range(n))
    lines = [head, "-" * len(head)]
    for r in runs:
        if r.error:
            lines.append(f"{r.case.path:<7}{r.case.label:<{width}}  failed: {r.error[:60]}")
            continue
        lines.append(f"{r.case.path:<7}{r.case.label:<{width}}" + "".join(f"{x:9.4f}" for x in r.metrics["iae"]))
    return "\n".join(lines)
