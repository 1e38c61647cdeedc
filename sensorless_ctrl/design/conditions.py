"""Sufficient conditions for the super-twisting algorithm, the gains that meet them, and a design's margin.

The algorithm, in the form the conditions are stated in,

    ẋ1 = −k1 |x1|^(1/2) sign x1 + x2,    ẋ2 = −k2 sign x1 + δ(t),    |δ| <= C,

is the loop of :mod:`sensorless_ctrl.design.bound` with x1 = σ, x2 = ρ − w, k1 = a, k2 = b and
C the bound on |ρ̇| (x1 and x2 reach zero in finite time under either condition below):

- **Moreno and Osorio** (2012, "Strict Lyapunov functions for the super-twisting algorithm",
  IEEE TAC 57(4), with the perturbation of x1's equation set to zero, δ1 = 0, δ2 = C):
  k1 > 0 and k2 > 3 C + 2 C² / k1². For given (k1, k2) the largest C this admits is the
  positive root of 2 C² / k1² + 3 C − k2 = 0: C* = k1² (√(9 + 8 k2 / k1²) − 3) / 4.
- **Levant** (1993; as in Shtessel, Edwards, Fridman and Levant, *Sliding Mode Control and
  Observation*, 2014, §4.3), with the control's gain on ẋ1 within [Γm, ΓM] (here diag M_p⁻¹ M̂,
  :attr:`~sensorless_ctrl.design.bound.PerturbationBound.gain_range`): Γm k2 > C and
  k1² >= 4 C ΓM (k2 + C) / (Γm² (Γm k2 − C)). The largest C is the root in (0, Γm k2) of
  the quadratic 4 ΓM C² + (4 ΓM k2 + k1² Γm²) C − k1² Γm³ k2 = 0.

Seeber and Horn's necessary and sufficient criterion (2017) is sharper than both; it is
stated through the worst-case trajectory of the algorithm rather than in closed form, and it
is not implemented here.

A design's *margin* on a joint is C* / C: above 1 the condition holds for the bound C with
that factor to spare, below 1 it misses by it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = [
    "CONDITIONS",
    "KAPPA",
    "StaGains",
    "design_gains",
    "levant_tolerance",
    "margins",
    "moreno_osorio_b",
    "moreno_osorio_tolerance",
]

#: The names of the conditions, as :func:`margins` gives them.
CONDITIONS = ("moreno_osorio", "levant")
#: k1 = KAPPA √C of the designed gains (then Moreno–Osorio asks k2 > (3 + 2 / KAPPA²) C).
KAPPA = 2.0


def _positive(name: str, x: Any) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(x, dtype=float))
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InvalidParameterError(name, x, "finite values > 0")
    return arr


def moreno_osorio_b(k1: Any, C: Any) -> np.ndarray:
    """The k2 above which Moreno–Osorio's condition holds: 3 C + 2 C² / k1²."""
    k1 = _positive("k1", k1)
    C = np.atleast_1d(np.asarray(C, dtype=float))
    return np.asarray(3.0 * C + 2.0 * C**2 / k1**2)


def moreno_osorio_tolerance(k1: Any, k2: Any) -> np.ndarray:
    """The largest C with k2 > 3 C + 2 C² / k1² (the supremum; the inequality is strict)."""
    k1, k2 = _positive("k1", k1), _positive("k2", k2)
    return np.asarray(k1**2 * (np.sqrt(9.0 + 8.0 * k2 / k1**2) - 3.0) / 4.0)


def levant_tolerance(k1: Any, k2: Any, gain_min: Any = 1.0, gain_max: Any = 1.0) -> np.ndarray:
    """The largest C meeting Levant's condition with the control's gain within [gain_min, gain_max]."""
    k1, k2 = _positive("k1", k1), _positive("k2", k2)
    gm, gM = _positive("gain_min", gain_min), _positive("gain_max", gain_max)
    if np.any(gm > gM):
        raise InvalidParameterError("gain_min", gain_min, "<= gain_max")
    A = 4.0 * gM
    B = 4.0 * gM * k2 + k1**2 * gm**2
    c0 = -(k1**2) * gm**3 * k2
    return np.asarray((-B + np.sqrt(B * B - 4.0 * A * c0)) / (2.0 * A))


@dataclass(frozen=True)
class StaGains:
    """Super-twisting gains per joint.

    Attributes:
        a: k1 [rad^(1/2)/s^(3/2)].
        b: k2 [rad/s³].
    """

    a: np.ndarray
    b: np.ndarray


def design_gains(C: Any, margin: float = 2.0, kappa: float = KAPPA) -> StaGains:
    """Gains meeting Moreno–Osorio's condition for ``margin`` × C: k1 = κ √(margin C), k2 = (3 + 2/κ²) margin C.

    Their :func:`margins` under Moreno–Osorio is then exactly ``margin`` on every joint.
    """
    C = _positive("C", C)
    if not (np.isfinite(margin) and margin > 0):
        raise InvalidParameterError("margin", margin, "a factor > 0")
    kappa = float(_positive("kappa", kappa)[0])
    Cd = margin * C
    return StaGains(a=kappa * np.sqrt(Cd), b=(3.0 + 2.0 / kappa**2) * Cd)


def margins(a: Any, b: Any, C: Any, gain_min: Any = 1.0, gain_max: Any = 1.0) -> dict[str, np.ndarray]:
    """Per condition (:data:`CONDITIONS`), per joint: C* / C, the factor by which (a, b) meet (>1) or miss (<1) it.

    A joint with C = 0 (nothing perturbs it) meets either condition by any factor: inf.
    """
    C = np.atleast_1d(np.asarray(C, dtype=float))
    if not np.all(np.isfinite(C)) or np.any(C < 0):
        raise InvalidParameterError("C", C.tolist(), "finite values >= 0")
    with np.errstate(divide="ignore"):
        return {
            "moreno_osorio": moreno_osorio_tolerance(a, b) / C,
            "levant": levant_tolerance(a, b, gain_min, gain_max) / C,
        }
