"""Unit-free identification of the paper's unstated noise bound and offset size.

Table 4's units are not stated, but the per-joint ratio IAE_proposed / IAE_DO-CTC does not depend
on them. On the rose, both controllers are run over a grid of the position-noise bound × a scale
on the calibrated initial offsets, with several noise seeds per cell. The two scalars are fitted to
the paper's five ratios by least squares on log ratios,

    loss(N, S) = mean_j (mean_seeds log r_j(N, S) − log r_j^paper)²,

with the grid's mean log ratios interpolated bilinearly in (log10 N, log10 S). The fit is made on
all five joints and on J2–J5 alone (J1's reference barely moves, so its IAE is mostly the removal
of its offset); a leave-one-joint-out check fits four ratios and predicts the fifth. Two scalars
from five ratios leave 3 degrees of freedom (2 on J2–J5).

The confidence region is the classical one of nonlinear least squares (Beale): the points whose
sum of squares is at most SSR_min (1 + p/(n − p) F(p, n − p; 0.95)), with the residual variance
estimated from the fit itself. It is wide, as five numbers allow; the Monte Carlo at the
identified conditions draws the noise bound and the offset scale log-uniformly over its extent.

The grid's noise bound 0 is placed one decade below the smallest nonzero bound on the log axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sensorless_ctrl.stats import f_quantile
from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, STA

__all__ = ["PAPER_RATIO", "fit_identification", "interpolator"]

#: The paper's per-joint ratio IAE_proposed / IAE_DO-CTC (Table 4, the rose): free of its units.
PAPER_RATIO = np.asarray(PAPER_TABLE4[STA]) / np.asarray(PAPER_TABLE4[DO])
#: Points per axis of the fine grid on which the interpolated loss is minimised.
FINE = 61


def axis_of_noise(noise: Sequence[float]) -> np.ndarray:
    """log10 of the noise bounds, with 0 one decade below the smallest nonzero bound."""
    values = np.asarray(noise, dtype=float)
    nonzero = values[values > 0]
    floor = (nonzero.min() if nonzero.size else 1e-7) / 10.0
    return np.asarray(np.log10(np.where(values > 0, values, floor)))


def interpolator(x: np.ndarray, y: np.ndarray, values: np.ndarray) -> Any:
    """Bilinear interpolation of ``values[i, k, ...]`` on the grid x[i] × y[k], at one point."""

    def at(px: float, py: float) -> np.ndarray:
        return np.asarray(on_grid(x, y, values, np.array([px]), np.array([py]))[0, 0])

    return at


def on_grid(x: np.ndarray, y: np.ndarray, values: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``values[i, k, ...]`` at every point of fx × fy (clamped to the grid)."""

    def weights(axis: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(axis) == 1:
            zero = np.zeros(len(points), dtype=int)
            return zero, zero, np.zeros(len(points))
        i = np.clip(np.searchsorted(axis, points) - 1, 0, len(axis) - 2)
        t = np.clip((points - axis[i]) / (axis[i + 1] - axis[i]), 0.0, 1.0)
        return i, i + 1, t

    i0, i1, tx = weights(np.asarray(x), np.asarray(fx))
    k0, k1, ty = weights(np.asarray(y), np.asarray(fy))
    extra = (None,) * (values.ndim - 2)
    tx = tx[(slice(None), None, *extra)]
    ty = ty[(None, slice(None), *extra)]
    v = np.asarray(values)
    return np.asarray(
        (1 - tx) * (1 - ty) * v[i0][:, k0]
        + tx * (1 - ty) * v[i1][:, k0]
        + (1 - tx) * ty * v[i0][:, k1]
        + tx * ty * v[i1][:, k1]
    )


def _fine_fit(x: np.ndarray, y: np.ndarray, log_r: np.ndarray, joints: Sequence[int]) -> dict[str, Any]:
    """The minimum of the interpolated loss on ``joints`` over a fine grid, and its confidence region."""
    fx = np.linspace(x[0], x[-1], FINE) if len(x) > 1 else np.asarray(x)
    fy = np.linspace(y[0], y[-1], FINE) if len(y) > 1 else np.asarray(y)
    fine = on_grid(x, y, log_r, fx, fy)  # (fx, fy, joint)
    target = np.log(PAPER_RATIO[list(joints)])
    loss = np.mean((fine[:, :, list(joints)] - target) ** 2, axis=2)
    i, k = np.unravel_index(int(np.argmin(loss)), loss.shape)
    n, p = len(joints), 2
    best = float(loss[i, k])
    if n > p:
        factor = 1.0 + p / (n - p) * f_quantile(0.95, p, n - p)
        inside = loss <= best * factor + 1e-15
    else:  # as many unknowns as data: no residual to estimate the spread from
        factor = float("inf")
        inside = np.ones_like(loss, dtype=bool)
    xs, ys = fx[inside.any(axis=1)], fy[inside.any(axis=0)]
    residual = fine[i, k] - np.log(PAPER_RATIO)
    return {
        "joints": [j + 1 for j in joints],
        "dof": n - p,
        "log10_noise": float(fx[i]),
        "log10_scale": float(fy[k]),
        "loss": best,
        "rms_log_residual": float(np.sqrt(best)),
        "ratio": np.exp(fine[i, k]).tolist(),
        "residual_log": residual.tolist(),
        "rel_error": (np.exp(residual) - 1.0).tolist(),
        "region_factor": factor,
        "region_log10_noise": [float(xs.min()), float(xs.max())],
        "region_log10_scale": [float(ys.min()), float(ys.max())],
    }


def fit_identification(
    noise: Sequence[float], scales: Sequence[float], ratios: np.ndarray, rows: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Fit the noise bound and offset scale to the paper's ratios.

    Args:
        noise: The grid's noise bounds [rad] (0 allowed).
        scales: The grid's offset scales (times the calibrated offsets), > 0.
        ratios: Per-seed ratios IAE_proposed / IAE_DO-CTC, shape (noise, scale, seed, joint).
        rows: Per-seed IAE rows [rad·s] of each label, same shape, for the absolute prediction.

    Returns:
        The identification (JSON-ready): per-cell mean ratios and spread, the loss grid, the fits
        on all joints and on J2–J5, the leave-one-joint-out predictions, the 20 % test.
    """
    x = axis_of_noise(noise)
    y = np.log10(np.asarray(scales, dtype=float))
    log_r = np.log(ratios)
    mean_log = log_r.mean(axis=2)  # (noise, scale, joint)
    spread = log_r.std(axis=2, ddof=1) if ratios.shape[2] > 1 else np.full(mean_log.shape, np.nan)
    target = np.log(PAPER_RATIO)
    grid_loss = np.mean((mean_log - target) ** 2, axis=2)
    bi, bk = np.unravel_index(int(np.argmin(grid_loss)), grid_loss.shape)
    fits = {"all": _fine_fit(x, y, mean_log, range(5)), "j2_j5": _fine_fit(x, y, mean_log, range(1, 5))}
    loo = []
    for j in range(5):
        others = [k for k in range(5) if k != j]
        fit = _fine_fit(x, y, mean_log, others)
        loo.append(
            {
                "left_out": j + 1,
                "log10_noise": fit["log10_noise"],
                "log10_scale": fit["log10_scale"],
                "predicted_ratio": fit["ratio"][j],
                "paper_ratio": float(PAPER_RATIO[j]),
                "rel_error": fit["rel_error"][j],
            }
        )
    # Where every joint is within 20 % of the paper's ratio, on the fine grid.
    fx, fy = np.linspace(x[0], x[-1], FINE), np.linspace(y[0], y[-1], FINE)
    err = np.abs(np.exp(on_grid(x, y, mean_log, fx, fy) - target) - 1.0)  # (fx, fy, joint)
    within = err <= 0.2
    every = within.all(axis=2)
    i, k = np.unravel_index(int(np.argmin(err.max(axis=2))), every.shape)
    blockers = [j + 1 for j in range(5) if np.delete(within, j, axis=2).all(axis=2).any() and not every.any()]
    twenty = {
        "exists": bool(every.any()),
        "share_of_grid": float(every.mean()),
        "closest_log10_noise": float(fx[i]),
        "closest_log10_scale": float(fy[k]),
        "closest_worst_rel_error": float(err[i, k].max()),
        "closest_worst_joint": int(np.argmax(err[i, k])) + 1,
        "joints_within_somewhere": [j + 1 for j in range(5) if within[:, :, j].any()],
        "blocking_joints": blockers,
    }
    best = fits["all"]
    rows_at = {
        label: np.exp(interpolator(x, y, np.log(v).mean(axis=2))(best["log10_noise"], best["log10_scale"]))
        for label, v in rows.items()
    }
    return {
        "noise_rad": [float(v) for v in noise],
        "offset_scale": [float(v) for v in scales],
        "log10_noise_axis": x.tolist(),
        "seeds": int(ratios.shape[2]),
        "paper_ratio": PAPER_RATIO.tolist(),
        "loss_definition": "mean over joints of (mean over seeds of log ratio - log paper ratio)^2",
        "cell_ratio": np.exp(mean_log).tolist(),
        "cell_log_ratio_spread": np.nan_to_num(spread, nan=-1.0).tolist(),
        "cell_loss": grid_loss.tolist(),
        "best_cell": {
            "noise_rad": float(noise[int(bi)]),
            "offset_scale": float(scales[int(bk)]),
            "loss": float(grid_loss[bi, bk]),
        },
        "fit": fits,
        "leave_one_out": loo,
        "within_20_percent": twenty,
        "rows_at_fit_rad_s": {k: v.tolist() for k, v in rows_at.items()},
    }


def to_noise(log10_value: float, axis: Sequence[float], noise: Sequence[float]) -> float:
    """A noise bound [rad] from a point of the log axis (the stand-in of 0 reads as 0)."""
    zero = np.asarray(axis)[np.asarray(noise) == 0]
    if zero.size and log10_value <= float(zero[0]) + 1e-12:
        return 0.0
    return float(10.0**log10_value)
