"""The statistics of the study and the sweeps: binomial intervals, F quantiles, Latin hypercubes.

Wilson's score interval is the default for the verdicts' fractions (good coverage at small n
and near 0 or 1, closed form); the Clopper–Pearson ("exact") interval, from the beta
quantiles, is the conservative second method the tests compare it with.

The quantiles come from ``scipy.special`` (``ndtri``, ``fdtri``: the functions behind
``scipy.stats.norm.ppf`` and ``scipy.stats.f.ppf``, the same bits), and the Latin hypercube
is written out here (:func:`latin_hypercube`, SciPy's algorithm, checked bit for bit against
``scipy.stats.qmc.LatinHypercube`` in the tests): importing ``scipy.stats`` takes about 1 s
on these machines, against 0.25 s for ``scipy.special``, and every study and sweep process
needs nothing else from it.
"""

from __future__ import annotations

import math

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["clopper_pearson_interval", "f_quantile", "latin_hypercube", "wilson_interval"]


def _check(successes: int, n: int, confidence: float) -> None:
    if not isinstance(n, int) or n < 1:
        raise InvalidParameterError("n", n, "an integer >= 1")
    if not isinstance(successes, int) or not 0 <= successes <= n:
        raise InvalidParameterError("successes", successes, f"an integer in 0..{n}")
    if not 0 < confidence < 1:
        raise InvalidParameterError("confidence", confidence, "a level in (0, 1)")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval (low, high) for a binomial proportion."""
    from scipy.special import ndtri

    _check(successes, n, confidence)
    z = float(ndtri(0.5 + confidence / 2))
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


def f_quantile(q: float, dfn: float, dfd: float) -> float:
    """The ``q`` quantile of Fisher's F distribution with (``dfn``, ``dfd``) degrees of freedom."""
    from scipy.special import fdtri

    if not 0 < q < 1:
        raise InvalidParameterError("q", q, "a probability in (0, 1)")
    if not (dfn > 0 and dfd > 0):
        raise InvalidParameterError("degrees of freedom", (dfn, dfd), "two numbers > 0")
    return float(fdtri(dfn, dfd, q))


def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points of a randomised Latin hypercube in [0, 1)^d, drawn from ``rng``.

    Each of the ``d`` coordinates puts one point in each of the ``n`` strata [k/n, (k+1)/n),
    uniformly inside it; the strata are matched at random across coordinates. The draws are
    SciPy's (``scipy.stats.qmc.LatinHypercube(d, rng=rng).random(n)``, scrambled, no
    optimisation): from the first child spawned off ``rng`` (``rng.spawn(1)``, as SciPy's
    engine does), the uniforms first, then one shuffle per coordinate, so that the same
    generator gives the same points bit for bit.
    """
    if not isinstance(n, int | np.integer) or n < 1:
        raise InvalidParameterError("n", n, "an integer >= 1")
    if not isinstance(d, int | np.integer) or d < 1:
        raise InvalidParameterError("d", d, "an integer >= 1")
    (child,) = rng.spawn(1)
    jitter = child.uniform(size=(n, d))
    strata = np.tile(np.arange(1, n + 1), (d, 1))
    for i in range(d):
        child.shuffle(strata[i, :])
    out: np.ndarray = (strata.T - jitter) / n
    return out
