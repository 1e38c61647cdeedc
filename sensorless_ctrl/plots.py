"""Figures of simulation results (matplotlib is imported here only, when a figure is made).

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save_figure`
writes it atomically. Several results on the same axes compare controllers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sensorless_ctrl.histories import RunHistories

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = [
    "MAX_POINTS",
    "envelope",
    "plot_disturbance",
    "plot_estimation_errors",
    "plot_joint_errors",
    "plot_joints",
    "plot_payload",
    "plot_tool_path",
    "plot_torques",
    "save_figure",
]

_STYLES = ["-", "--", ":", "-."]

#: Samples drawn per line at most; longer histories are reduced to their min/max envelope per bin.
MAX_POINTS = 4000


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to at most about ``max_points`` points that keep every bin's min and max.

    A figure is some hundreds of pixels wide, so drawing 100 000 samples per line costs time and
    shows nothing more; the envelope keeps what a reader looks for (peaks, chattering bands).
    """
    n = len(t)
    if n <= max_points:
        return t, y
    bins = max_points // 2
    edges = np.linspace(0, n, bins + 1).astype(int)
    starts, ends = edges[:-1], edges[1:]
    idx = starts[:, None] + np.arange(int((ends - starts).max()))[None, :]  # each bin's samples, padded
    inside = idx < ends[:, None]
    values = np.asarray(y)[np.minimum(idx, n - 1)]
    lo = starts + np.argmin(np.where(inside, values, np.inf), axis=1)
    hi = starts + np.argmax(np.where(inside, values, -np.inf), axis=1)
    pairs = np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1)
    keep = np.ones(pairs.shape, dtype=bool)
    keep[:, 1] = lo != hi
    picked = pairs[keep]
    return t[picked], y[picked]


def _figure(n_rows: int, title: str, height: float = 1.7) -> tuple[Figure, np.ndarray]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_rows, 1, sharex=True, figsize=(8, 1.0 + height * n_rows), squeeze=False)
    fig.suptitle(title)
    return fig, axes[:, 0]


def _label(result: RunHistories) -> str:
    return str(result.meta.get("label") or result.meta.get("controller", {}).get("name", "run"))


def _per_joint(
    results: Sequence[RunHistories],
    values: str,
    ylabel: str,
    title: str,
    reference: str | None = None,
    t_from_s: float = 0.0,
) -> Figure:
    first = results[0]
    n = first.v.shape[1]
    fig, axes = _figure(n, title)
    for j, ax in enumerate(axes):
        if reference is not None:
            ax.plot(*envelope(first.t_s, getattr(first, reference)[:, j]), "k--", lw=1.0, label="reference")
        for i, res in enumerate(results):
            keep = res.t_s >= t_from_s
            t, y = envelope(res.t_s[keep], getattr(res, values)[keep, j])
            ax.plot(t, y, _STYLES[i % 4], lw=1.0, label=_label(res))
        ax.set_ylabel(f"{first.joint_names[j]}\n{ylabel}")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time [s]")
    _margins(fig)
    return fig


def _margins(fig: Figure, left_in: float = 1.0, right_in: float = 0.2, top_in: float = 0.5) -> None:
    """Fixed margins [inch] for a column of time plots: the room tight_layout would find, without its cost.

    (tight_layout measures every tick label, which took about half of a figure's time.)
    """
    for ax in fig.axes:  # short tick labels (a power of ten above the axis), so that the margin holds them
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 4), useOffset=False)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=left_in / w, right=1 - right_in / w, top=1 - top_in / h, bottom=0.55 / h, hspace=0.15, wspace=0.35
    )


def plot_joints(results: Sequence[RunHistories], title: str = "Joint angles and references") -> Figure:
    """Joint positions against the reference (revolute joints in rad)."""
    return _per_joint(results, "q", "[rad]", title, reference="qd")


def plot_joint_errors(
    results: Sequence[RunHistories], title: str = "Joint tracking errors", t_from_s: float = 0.0
) -> Figure:
    """Tracking errors e = qd ⊖ q (from ``t_from_s`` on, to look at the error after convergence)."""
    return _per_joint(results, "e", "e [rad]", title, t_from_s=t_from_s)


def plot_torques(results: Sequence[RunHistories], title: str = "Joint torques") -> Figure:
    """Applied torques."""
    return _per_joint(results, "tau", "τ [N·m]", title)


def plot_estimation_errors(result: RunHistories, title: str = "Differentiator estimation errors") -> Figure:
    """Position and velocity estimation errors of one run, one row per joint, two columns."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    n = result.v.shape[1]
    fig, axes = plt.subplots(n, 2, sharex=True, figsize=(10, 1.0 + 1.7 * n), squeeze=False)
    fig.suptitle(title)
    for j in range(n):
        axes[j, 0].plot(*envelope(result.t_s, result.e_hat_q[:, j]), lw=0.8)
        axes[j, 0].set_ylabel(f"{result.joint_names[j]}\nq − q̂ [rad]")
        axes[j, 1].plot(*envelope(result.t_s, result.e_hat_v[:, j]), lw=0.8, color="C1")
        axes[j, 1].set_ylabel("q̇ − q̂̇ [rad/s]")
        for ax in axes[j]:
            ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    _margins(fig)
    return fig


def plot_payload(result: RunHistories, title: str = "Payload at the tool") -> Figure:
    """The payload profile."""
    fig, axes = _figure(1, title, height=2.5)
    axes[0].step(result.t_s, result.payload_kg, where="post")
    axes[0].set_ylabel("payload [kg]")
    axes[0].set_xlabel("time [s]")
    axes[0].grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def plot_disturbance(result: RunHistories, title: str = "External joint torque disturbances") -> Figure:
    """τd(t) on every joint, on one axis."""
    fig, axes = _figure(1, title, height=3.0)
    for j in range(result.tau_d.shape[1]):
        if np.any(result.tau_d[:, j]):
            axes[0].plot(*envelope(result.t_s, result.tau_d[:, j]), lw=1.0, label=result.joint_names[j])
    axes[0].set_ylabel("τd [N·m]")
    axes[0].set_xlabel("time [s]")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="upper right", fontsize="small")
    else:
        axes[0].text(0.5, 0.5, "no disturbance", transform=axes[0].transAxes, ha="center", va="center")
    axes[0].grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def plot_reference(
    t_s: np.ndarray,
    theta: np.ndarray,
    dtheta: np.ndarray,
    ddtheta: np.ndarray,
    joint_names: Sequence[str],
    title: str = "Joint reference",
) -> Figure:
    """A joint reference: angle, velocity and acceleration per joint, one row per joint."""
    n = theta.shape[1]
    fig, axes = _figure(n, title)
    for j, ax in enumerate(axes):
        ax.plot(*envelope(t_s, theta[:, j]), "k-", lw=1.0, label="θd [rad]")
        ax.plot(*envelope(t_s, dtheta[:, j]), "C0-", lw=0.8, label="θ̇d [rad/s]")
        ax.plot(*envelope(t_s, ddtheta[:, j]), "C1-", lw=0.6, alpha=0.7, label="θ̈d [rad/s²]")
        ax.set_ylabel(joint_names[j])
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small", ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def plot_tool_path(
    reference_xyz: np.ndarray,
    tracked: Sequence[tuple[str, np.ndarray]] = (),
    title: str = "Tool path: reference and tracked",
) -> Figure:
    """The 3D reference path of the tool and the tracked paths [m]."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*reference_xyz.T, "k--", lw=1.2, label="reference")
    for i, (label, xyz) in enumerate(tracked):
        ax.plot(*xyz.T, _STYLES[i % 4], lw=1.0, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize="small")
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write a PNG atomically (temporary name, then rename) and close the figure."""
    import matplotlib.pyplot as plt

    from sensorless_ctrl.outputs import atomic_file

    path = Path(path)
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def draw_in_parallel(
    draw: Callable[..., dict[str, str]],
    args: tuple[Any, ...],
    groups: Sequence[Sequence[str]],
    workers: int | None = None,
) -> dict[str, str]:
    """``draw(*args, only=group)`` for each group of figure names, the groups side by side.

    matplotlib draws on one core, and a report's figures are independent: the first group is
    drawn in this process while forked workers draw the others (at most ``workers`` processes in
    all, default every core). With one core, or ``workers=1``, every group is drawn here, one after
    the other. Returns the union of what the calls return (name → relative path). A worker's error
    is raised here; an interruption stops the workers (:class:`~sensorless_ctrl._workers.WorkerPool`).
    """
    from sensorless_ctrl._workers import WorkerPool

    n = max(1, min(len(groups), workers or os.cpu_count() or 1))
    out: dict[str, str] = {}
    if n == 1:
        for group in groups:
            out.update(draw(*args, only=tuple(group)))
        return out
    shares = [[name for g in groups[i::n] for name in g] for i in range(n)]
    with WorkerPool(n - 1) as pool:
        futures = [pool.submit(draw, *args, only=tuple(share)) for share in shares[1:]]
        out.update(draw(*args, only=tuple(shares[0])))
        for future in futures:
            out.update(future.result())
    return out


def _draw_in_child(parent: int, draw: Callable[..., Any], args: tuple[Any, ...], group: Sequence[str]) -> None:
    from sensorless_ctrl._workers import prepare_child

    prepare_child(parent)
    draw(*args, only=tuple(group))


def draw_forked(draw: Callable[..., Any], args: tuple[Any, ...], groups: Sequence[Sequence[str]]) -> None:
    """:func:`draw_in_parallel` for arguments that cannot be pickled (a run's result, say).

    The first group is drawn here while forked children, which inherit ``args`` instead of receiving
    them, draw the others; children that die with their parent, like the pools' workers. Where the
    platform cannot fork, or on one core, every group is drawn here.

    Raises:
        SensorlessCtrlError: A child failed (its traceback is on stderr).
    """
    from sensorless_ctrl._workers import context
    from sensorless_ctrl.errors import SensorlessCtrlError

    ctx = context()
    if len(groups) < 2 or (os.cpu_count() or 1) < 2 or ctx.get_start_method() != "fork":
        for group in groups:
            draw(*args, only=tuple(group))
        return
    children = [ctx.Process(target=_draw_in_child, args=(os.getpid(), draw, args, g)) for g in groups[1:]]
    for child in children:
        child.start()
    try:
        draw(*args, only=tuple(groups[0]))
    except BaseException:
        for child in children:
            child.kill()
        raise
    finally:
        for child in children:
            child.join()
    failed = [c.exitcode for c in children if c.exitcode != 0]
    if failed:
        raise SensorlessCtrlError(f"a process drawing figures failed (exit code {failed[0]})")
