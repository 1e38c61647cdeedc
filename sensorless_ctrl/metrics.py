"""Tracking metrics of SPEC §8, per joint.

All integrals use the trapezoidal rule on the recorded samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.histories import RunHistories

__all__ = [
    "Metrics",
    "compute_metrics",
    "convergence_time",
    "iae",
    "ise",
    "itae",
    "total_variation",
]


def _check(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape[0] != t.shape[0] or t.size < 2:
        raise InvalidParameterError("samples", (t.shape, x.shape), "t of shape (N,), N >= 2, and x of shape (N, ...)")
    return t, x


def iae(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of |e| dt (per column)."""
    t, e = _check(t, e)
    return np.asarray(np.trapezoid(np.abs(e), t, axis=0))


def ise(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of e² dt (per column)."""
    t, e = _check(t, e)
    return np.asarray(np.trapezoid(e * e, t, axis=0))


def itae(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of t |e| dt (per column)."""
    t, e = _check(t, e)
    w = t.reshape((-1,) + (1,) * (e.ndim - 1))
    return np.asarray(np.trapezoid(w * np.abs(e), t, axis=0))


def total_variation(x: np.ndarray) -> np.ndarray:
    """Sum of |x[k+1] − x[k]| (per column): a measure of chattering."""
    x = np.asarray(x, dtype=float)
    return np.asarray(np.abs(np.diff(x, axis=0)).sum(axis=0))


def convergence_time(t: np.ndarray, e: np.ndarray, band: float | np.ndarray) -> np.ndarray:
    """First time after which |e| stays within ``band`` (per column); nan if it is outside at the end."""
    t, e = _check(t, e)
    outside = np.abs(e) > np.asarray(band)
    out = np.empty(e.shape[1:])
    for idx in np.ndindex(out.shape):
        col = outside[(slice(None), *idx)]
        if not col.any():
            out[idx] = t[0]
        elif col[-1]:
            out[idx] = np.nan
        else:
            out[idx] = t[np.flatnonzero(col)[-1] + 1]
    return out


@dataclass(frozen=True)
class Metrics:
    """Per-joint metrics of one run (each a list with one value per joint).

    Attributes:
        iae: ∫|e| dt [rad·s].
        ise: ∫e² dt [rad²·s].
        itae: ∫t|e| dt [rad·s²].
        rms_after: RMS of e for t >= t_settle [rad].
        peak_after: max |e| for t >= t_settle [rad].
        convergence_time_s: First time after which |e| stays within the band [s] (nan: never).
        effort: ∫τ² dt [N²·m²·s].
        tv_tau: Total variation of τ [N·m].
        peak_tau: max |τ| [N·m].
        rms_est_q_after: RMS of the position estimation error for t >= t_settle [rad].
        rms_est_v_after: RMS of the velocity estimation error for t >= t_settle [rad/s].
        peak_est_v_after: max |velocity estimation error| for t >= t_settle [rad/s].
        band_rad: The band used for the convergence time [rad].
        t_settle_s: Start of the "after convergence" window [s].
    """

    iae: list[float]
    ise: list[float]
    itae: list[float]
    rms_after: list[float]
    peak_after: list[float]
    convergence_time_s: list[float]
    effort: list[float]
    tv_tau: list[float]
    peak_tau: list[float]
    rms_est_q_after: list[float]
    rms_est_v_after: list[float]
    peak_est_v_after: list[float]
    band_rad: float
    t_settle_s: float

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (nan becomes None)."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, list):
                out[key] = [None if not np.isfinite(x) else float(x) for x in value]
        return out


def compute_metrics(result: RunHistories, band_rad: float = 5e-3, t_settle_s: float = 2.0) -> Metrics:
    """Every metric of SPEC §8 for a run.

    Args:
        result: A simulation result.
        band_rad: Error band of the convergence time [rad].
        t_settle_s: Start of the window of the "after convergence" metrics [s]
            (clipped to the run's duration).
    """
    if not band_rad > 0:
        raise InvalidParameterError("band_rad", band_rad, "a number > 0 [rad]")
    t, e = result.t_s, result.e
    after = t >= min(t_settle_s, t[-1])
    est_q, est_v = result.e_hat_q[after], result.e_hat_v[after]

    def rms(x: np.ndarray) -> list[float]:
        return [float(r) for r in np.sqrt(np.mean(x * x, axis=0))]

    return Metrics(
        iae=iae(t, e).tolist(),
        ise=ise(t, e).tolist(),
        itae=itae(t, e).tolist(),
        rms_after=rms(e[after]),
        peak_after=np.abs(e[after]).max(axis=0).tolist(),
        convergence_time_s=convergence_time(t, e, band_rad).tolist(),
        effort=ise(t, result.tau).tolist(),
        tv_tau=total_variation(result.tau).tolist(),
        peak_tau=np.abs(result.tau).max(axis=0).tolist(),
        rms_est_q_after=rms(est_q),
        rms_est_v_after=rms(est_v),
        peak_est_v_after=np.abs(est_v).max(axis=0).tolist(),
        band_rad=float(band_rad),
        t_settle_s=float(min(t_settle_s, t[-1])),
    )
