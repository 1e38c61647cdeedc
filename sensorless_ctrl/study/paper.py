"""What the paper states: its Table 4, the controller labels it compares, and the claims the study tests."""

from __future__ import annotations

__all__ = ["CLAIMS", "DO", "DO_LEVANT", "PAPER_TABLE4", "PATHS", "STA"]

STA, DO, DO_LEVANT = "super_twisting+levant", "do_ctc+velocity_sensor", "do_ctc+levant"
PATHS = ("circle", "rose")

#: Table 4 of the paper (IAE per joint, rose; units not stated).
PAPER_TABLE4 = {
    STA: (0.1673, 0.4728, 0.3110, 0.4102, 0.7478),
    DO: (0.0756, 0.5701, 0.5405, 0.4599, 1.1516),
}

#: The claims tested per path by the reproduction study: id → statement.
CLAIMS = {
    "lower_iae_4_of_5": "the proposed scheme has the lower IAE on at least four of five joints",
    "converges_first": "the proposed scheme converges before DO-CTC (inside the verdicts' band)",
    "converges_by_1_25s": "the proposed scheme converges by about 1.25 s (at most 1.5 s, inside the verdicts' band)",
    "do_ctc_about_2s": "DO-CTC converges in about 2 s (1.5 to 2.5 s, inside the verdicts' band)",
    "estimation_converges": "the differentiator's position estimate converges to the noise level "
    "(RMS error after 3 s at most 5 times the noise bound on every joint)",
    "lower_effort": "the proposed scheme's lower gains cost less: lower control effort ∫τ² dt summed over joints",
    "steady_state_4_of_5": "(a finding, not a claim of the paper) the proposed scheme has the lower RMS error "
    "after 3 s on at least four of five joints",
}
