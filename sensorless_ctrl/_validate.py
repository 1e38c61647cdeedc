"""Small validators shared by the observers and controllers."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["boolean", "integer_in", "per_joint", "positive_scalar"]


def per_joint(
    name: str,
    value: float | Sequence[float] | np.ndarray,
    n: int,
    *,
    positive: bool = True,
    minimum: float = 0.0,
    each: str = "",
) -> np.ndarray:
    """A per-joint gain as an array of size ``n`` (a scalar is used for every joint).

    ``each`` names what the ``n`` values are for, when they are not the robot's joints (e.g.
    ``"the 3 task axes (x, y, z)"``).

    Raises:
        InvalidParameterError: Wrong size, non-finite, or not > ``minimum`` (``positive``) /
            not >= ``minimum``.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, f"a number or {n} numbers") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        what = each or f"the robot's {n} joints"
        raise InvalidParameterError(name, value, f"one value for each of {what}, or a scalar")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(name, value, "finite values")
    if positive and np.any(arr <= minimum):
        raise InvalidParameterError(name, value, f"values > {minimum:g}")
    if not positive and np.any(arr < minimum):
        raise InvalidParameterError(name, value, f"values >= {minimum:g}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def positive_scalar(name: str, value: float) -> float:
    """A finite scalar > 0."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, "a number > 0") from None
    if not np.isfinite(x) or x <= 0:
        raise InvalidParameterError(name, value, "a finite number > 0")
    return x


def integer_in(name: str, value: int, low: int, high: int) -> int:
    """An integer (not a boolean) from ``low`` to ``high``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not low <= value <= high:
        raise InvalidParameterError(name, value, f"an integer from {low} to {high}")
    return int(value)


def boolean(name: str, value: bool) -> bool:
    """A boolean: ``True`` or ``False`` only (not "false", 0, 1 or a list, which Python would take as one)."""
    if not isinstance(value, bool | np.bool_):
        raise InvalidParameterError(name, value, "true or false")
    return bool(value)
