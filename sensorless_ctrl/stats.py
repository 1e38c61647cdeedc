"""Binomial confidence intervals for the verdicts' fractions.

Wilson's score interval is the default (good coverage at small n and near 0 or 1,
closed form); the Clopper–Pearson ("exact") interval, from the beta quantiles, is
the conservative second method the tests compare it with.
"""

from __future__ import annotations

import math

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["clopper_pearson_interval", "wilson_interval"]


def _check(successes: int, n: int, confidence: float) -> None:
    if not isinstance(n, int) or n < 1:
        raise InvalidParameterError("n", n, "an integer >= 1")
    if not isinstance(successes, int) or not 0 <= successes <= n:
        raise InvalidParameterError("successes", successes, f"an integer in 0..{n}")
    if not 0 < confidence < 1:
        raise InvalidParameterError("confidence", confidence, "a level in (0, 1)")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval (low, high) for a binomial proportion."""
    from scipy.stats import norm

    _check(successes, n, confidence)
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, center - half), min(1.0, center + half)


def clopper_pearson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Clopper–Pearson (exact) interval (low, high)."""
    from scipy.stats import beta

    _check(successes, n, confidence)
    alpha = 1 - confidence
    low = 0.0 if successes == 0 else float(beta.ppf(alpha / 2, successes, n - successes + 1))
    high = 1.0 if successes == n else float(beta.ppf(1 - alpha / 2, successes + 1, n - successes))
    return low, high
