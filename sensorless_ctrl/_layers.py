"""The package's layers, from the bottom up: a module imports only from its own layer or those below.

The one list of them: ``tests/test_layers.py`` fails on any import (at the top of a module or
inside a function) that runs up this list, and docs/architecture.md shows it. A name is a
module or a package (every module under it). Within a layer, modules may import one another,
without a cycle.
"""

from __future__ import annotations

#: (layer, what it holds, its modules and packages), from the bottom up.
LAYERS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    (
        "foundation",
        "errors, validation, files written whole, workers, progress, presets, histories, plots, plugins",
        (
            "errors",
            "_validate",
            "_resources",
            "_workers",
            "cluster",
            "_layers",
            "outputs",
            "progress",
            "presets",
            "histories",
            "runinfo",
            "stats",
            "plugins",
            "registry",
            "random_arm",
            "plots",
        ),
    ),
    (
        "model",
        "the robot (Pinocchio), its kinematics, the numeric backend, drawings of the arm",
        ("robot", "kinematics", "backend", "animation"),
    ),
    (
        "parts",
        "the plant, references and IK, metrics, and the symbolic primitives (CasADi dynamics, export)",
        (
            "drive",
            "plant",
            "references",
            "metrics",
            "symbolic.spatial",
            "symbolic.dynamics",
            "symbolic.export",
            "symbolic.backend",
        ),
    ),
    ("design", "gains designed from the model", ("gains",)),
    ("laws", "observers and controllers, written once on the backend", ("observers", "controllers")),
    (
        "compiled parts",
        "laws traced into CasADi and exported, the C toolchain, the plant's compiled part and its cache",
        ("symbolic", "symbolic.trace", "native"),
    ),
    ("runs", "a run's parts and plan, its inputs made before any loop, and its result", ("run", "result")),
    ("python engine", "the loop in Python and its recording", ("simulate",)),
    ("compiled engine", "the compiled rollout, its batches and streamed metrics, engine choice", ("engine",)),
    (
        "composition",
        "scenario files: typed sections, the parts built from them, and many of them run in batches",
        ("scenario_schema", "scenario", "batch"),
    ),
    (
        "applications",
        "commands on scenarios: sweeps, tuning, design, checks, the study and bench (study/), deploy, viewer, CLI",
        (
            "sweep",
            "tuning",
            "design",
            "identify",
            "check",
            "study",
            "bench",
            "deploy",
            "deploy_checks",
            "symbolic.deployment",
            "viewer",
            "cli",
            "",  # the package itself: its public API
        ),
    ),
)

#: Imports up the list that are deprecated re-exports, kept for one release: (importer, imported).
DEPRECATED = (("symbolic", "deploy"), ("symbolic.deployment", "deploy"))
