"""The paper's claims, judged per pair of runs, and the verdict over many pairs.

This is the one place where a claim is evaluated: the study's Monte Carlo, its region map and the
benchmark all call :func:`claim_outcomes` and :func:`verdict_of`. A verdict is a fraction of
conditions with a Wilson 95 % interval; it is never taken at one condition.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sensorless_ctrl.stats import wilson_interval
from sensorless_ctrl.study.paper import CLAIMS, DO, PATHS, STA

__all__ = [
    "BAND_CLAIMS",
    "CLAIMS",
    "PAPER_CLAIMS",
    "claim_outcomes",
    "convergence_from_envelope",
    "paired",
    "verdict_of",
    "verdicts",
]

#: The claims whose outcome depends on the convergence band.
BAND_CLAIMS = ("converges_first", "converges_by_1_25s", "do_ctc_about_2s")
#: The claims the paper makes (the last of CLAIMS is a finding of ours).
PAPER_CLAIMS = tuple(c for c in CLAIMS if c != "steady_state_4_of_5")


def convergence_from_envelope(rec: dict[str, Any], band: float) -> float:
    """Worst joint's convergence time at ``band`` from the stored |e| envelope (to its window).

    The envelope's first row is |e(0)|; row k > 0 is the largest |e| over the window ending at
    ``envelope_t[k]``: the run has converged at the end of the last window with an excursion.
    """
    env = np.asarray(rec["envelope"])
    t = np.asarray(rec["envelope_t"])
    outside = np.asarray((env > band).any(axis=1))
    if not outside.any():
        return float(t[0])
    if bool(outside[-1]):
        return np.inf
    return float(t[np.flatnonzero(outside)[-1]])


#: The shortest run on which the convergence claims (times up to 2.5 s) can be judged [s].
MIN_TIMED_S = 3.0


def _duration(rec: dict[str, Any]) -> float:
    """The simulated time a record covers (a run that failed covers all it was asked: it counts)."""
    t = rec.get("envelope_t")
    return float(t[-1]) if t else np.inf


def claim_outcomes(sta: dict[str, Any], do: dict[str, Any], band: float, noise_bound: float) -> dict[str, bool | None]:
    """Each claim's outcome (True/False) for one pair of runs under identical conditions.

    A diverged or failed run of a controller counts against that controller's claims
    (it converges never, its IAE is infinite); None where the claim cannot be judged (all but
    the IAE and effort claims on runs shorter than :data:`MIN_TIMED_S`).
    """
    ms, md = sta.get("metrics"), do.get("metrics")
    inf5 = [np.inf] * 5
    iae_s = np.asarray(ms["iae"] if ms else inf5, dtype=float)
    iae_d = np.asarray(md["iae"] if md else inf5, dtype=float)
    t_s = convergence_from_envelope(sta, band) if ms else np.inf
    t_d = convergence_from_envelope(do, band) if md else np.inf
    # The times claimed reach 2.5 s and the steady state is judged after 3 s.
    timed = min(_duration(sta), _duration(do)) >= MIN_TIMED_S - 0.05  # (to the envelope's window)
    out: dict[str, bool | None] = {
        "lower_iae_4_of_5": int(np.sum(iae_s < iae_d)) >= 4,
        "converges_first": bool(t_s < t_d) if timed else None,
        "converges_by_1_25s": bool(t_s <= 1.5) if timed else None,
        "do_ctc_about_2s": bool(1.5 <= t_d <= 2.5) if timed else None,
        "estimation_converges": None
        if not timed
        else bool(ms is not None and max(ms["rms_est_q_after"]) <= 5 * max(noise_bound, 1e-12)),
        "lower_effort": None if not (ms and md) else bool(sum(ms["effort"]) < sum(md["effort"])),
        "steady_state_4_of_5": None
        if not (ms and md and timed)
        else int(np.sum(np.asarray(ms["rms_after"]) < np.asarray(md["rms_after"]))) >= 4,
    }
    return out


def all_paper_claims(outcome: dict[str, bool | None]) -> bool | None:
    """Whether every claim of the paper holds in one pair of runs; None if one cannot be judged."""
    values = [outcome.get(c) for c in PAPER_CLAIMS]
    return None if any(v is None for v in values) else all(values)


def verdict_of(successes: int, n: int) -> dict[str, Any]:
    """Fraction, Wilson interval and the word for it: holds if the interval is above one half."""
    low, high = wilson_interval(successes, n)
    word = "holds" if low >= 0.5 else ("does not hold" if high <= 0.5 else "undecided")
    return {"fraction": successes / n, "ci_low": low, "ci_high": high, "n": n, "successes": successes, "verdict": word}


def paired(records: Sequence[dict[str, Any]]) -> dict[tuple[str, int], dict[str, dict[str, Any]]]:
    """Records by (path, condition index), then by controller label."""
    pairs: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for r in records:
        pairs.setdefault((r["path"], r["info"]["index"]), {})[r["label"]] = r
    return pairs


def outcomes(
    records: Sequence[dict[str, Any]], band: float, noise_of: Callable[[dict[str, Any]], float], path: str
) -> list[dict[str, bool | None]]:
    """The claims' outcomes of every complete pair on ``path``, in condition order."""
    out = []
    for (p, _), pair in sorted(paired(records).items()):
        if p == path and STA in pair and DO in pair:
            outcome = claim_outcomes(pair[STA], pair[DO], band, noise_of(pair[STA]))
            outcome["all_paper_claims"] = all_paper_claims(outcome)
            out.append(outcome)
    return out


def verdicts(
    records: Sequence[dict[str, Any]],
    band: float,
    noise_of: Callable[[dict[str, Any]], float],
    method: str = "",
    together: bool = False,
) -> list[dict[str, Any]]:
    """One verdict per claim and path (and for all the paper's claims together with ``together``)."""
    out = []
    names = [*CLAIMS, "all_paper_claims"] if together else list(CLAIMS)
    for path in PATHS:
        per_claim: dict[str, list[bool]] = {c: [] for c in names}
        for outcome in outcomes(records, band, noise_of, path):
            for c in names:
                v = outcome.get(c)
                if v is not None:
                    per_claim[c].append(bool(v))
        for claim, values in per_claim.items():
            if not values:
                continue
            statement = CLAIMS.get(claim, "all the paper's claims hold together in the same run")
            out.append(
                {
                    "claim": claim,
                    "statement": statement,
                    "path": path,
                    **verdict_of(int(sum(values)), len(values)),
                    "band_rad": band,
                    "method": method,
                }
            )
    return out
