"""The reproduction of the paper, in one package: its claims, runs, calibration, identification and report.

``sensorless-ctrl reproduce`` runs :func:`run_study`; ``sensorless-ctrl bench`` runs the same study
at the reduced size and adds its runs with histories, figures and animations
(:func:`sensorless_ctrl.study.bench.run_bench`). Both judge the claims with :mod:`.claims` and write
their report with :mod:`.report`, so they give one answer.
"""

from sensorless_ctrl.study.claims import CLAIMS, claim_outcomes, verdict_of, verdicts
from sensorless_ctrl.study.core import PAPER_TABLE4, StudyConfig, StudyResult, base_scenario, run_study
from sensorless_ctrl.study.identification import PAPER_RATIO

__all__ = [
    "CLAIMS",
    "PAPER_RATIO",
    "PAPER_TABLE4",
    "StudyConfig",
    "StudyResult",
    "base_scenario",
    "claim_outcomes",
    "run_study",
    "verdict_of",
    "verdicts",
]
