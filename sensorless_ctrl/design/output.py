"""The design's files: ``design.json``, ``designed.toml`` (the scenario with the designed gains) and figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sensorless_ctrl.design.core import Design
from sensorless_ctrl.outputs import write_text_atomic
from sensorless_ctrl.plots import save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["bound_figure", "chattering_figure", "write_design"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def bound_figure(design: Design) -> Figure:
    """Per joint, along the reference: the box's maximum of |ρ| and of |ρ̇| at each sample, and the bounds."""
    plt = _plt()
    b = design.bound
    nv = b.rho.shape[1]
    fig, axes = plt.subplots(nv, 2, sharex=True, figsize=(10, 1.0 + 1.6 * nv), squeeze=False)
    fig.suptitle(f"{design.scenario.spec.name}: the perturbation's bound over the uncertainty box")
    for j in range(nv):
        for k, (series, top, unit) in enumerate(((b.rho, b.rho_max, "rad/s²"), (b.rate, b.rate_max, "rad/s³"))):
            ax = axes[j, k]
            ax.plot(b.t_s, series[:, j], lw=0.8, label="max over the box")
            ax.axhline(top[j], color="C3", lw=0.8, ls="--", label=f"bound (× {b.safety:g})")
            for t in b.uncertainty.jumps_s:
                ax.axvline(t, color="0.7", lw=0.6)
            ax.set_ylabel(f"J{j + 1} |{'ρ' if k == 0 else 'ρ̇'}| [{unit}]", fontsize="small")
    axes[0, 0].legend(fontsize="x-small", loc="upper right")
    axes[-1, 0].set_xlabel("t [s]  (grey: jumps)")
    axes[-1, 1].set_xlabel("t [s]")
    fig.tight_layout()
    figure: Figure = fig
    return figure


def chattering_figure(scan: dict[str, Any]) -> Figure:
    """Predicted (lines) against measured (points) chattering, amplitude and frequency, over the loop's bandwidth."""
    plt = _plt()
    fig, (ax_a, ax_f) = plt.subplots(1, 2, figsize=(10, 4))
    cells = scan["cells"]
    delays = sorted({c["delay_samples"] for c in cells})
    nv = len(cells[0]["measured_error_rad"]) if cells else 0
    for di, d in enumerate(delays):
        row = sorted((c for c in cells if c["delay_samples"] == d), key=lambda c: c["bandwidth_hz"])
        bw = [c["bandwidth_hz"] for c in row]
        for j in range(nv):
            color = f"C{j}"
            style = ("-", "--", ":", "-.")[di % 4]
            label = f"J{j + 1}" if di == 0 else None
            ax_a.plot(bw, [c["predicted_error_rad"][j] for c in row], style, color=color, lw=0.9, label=label)
            ax_a.plot(bw, [c["measured_error_rad"][j] for c in row], "o", color=color, ms=3)
            ax_f.plot(bw, [c["predicted_hz"][j] for c in row], style, color=color, lw=0.9)
            ax_f.plot(bw, [c["measured_hz"][j] for c in row], "o", color=color, ms=3)
    floor = scan["floor"]["error_amplitude_rad"]
    ax_a.axhline(float(np.nanmin(floor)), color="0.5", lw=0.8, ls=":", label="noise floor (lowest joint)")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    bandwidths = sorted({c["bandwidth_hz"] for c in cells})
    for ax in (ax_a, ax_f):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(bandwidths)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("torque-loop bandwidth [Hz]")
    freqs = [f for c in cells for key in ("predicted_hz", "measured_hz") for f in c[key] if f > 0]
    if freqs:
        lo, hi = min(freqs), max(freqs)
        ax_f.set_yticks([f for f in (10, 20, 50, 100, 200, 500, 1000, 2000, 5000) if lo / 1.5 <= f <= hi * 1.5])
    ax_f.yaxis.set_major_formatter(ScalarFormatter())
    ax_f.yaxis.set_minor_formatter(NullFormatter())
    ax_a.set_ylabel("error's chattering amplitude [rad]")
    ax_f.set_ylabel("chattering frequency [Hz]")
    ax_a.legend(fontsize="x-small")
    lines = ", ".join(f"{('solid', 'dashed', 'dotted', 'dash-dot')[i % 4]}: {d}" for i, d in enumerate(delays))
    fig.suptitle(f"predicted (harmonic balance, lines) and measured (points); delay in samples: {lines}")
    fig.tight_layout()
    figure: Figure = fig
    return figure


def write_design(design: Design, folder: Path, scan: dict[str, Any] | None = None) -> dict[str, Path]:
    """``design.json``, ``designed.toml`` and the figures into ``folder`` (created); returns name → path."""
    folder = Path(folder)
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    data = design.describe()
    if scan is not None:
        data["chattering_scan"] = scan
    out = {
        "design.json": write_text_atomic(folder / "design.json", json.dumps(data, indent=2, allow_nan=True) + "\n"),
        "designed.toml": design.designed_scenario().write_toml(folder / "designed.toml"),
        "bound.png": save_figure(bound_figure(design), folder / "figures" / "bound.png"),
    }
    if scan is not None and scan["cells"]:
        out["chattering.png"] = save_figure(chattering_figure(scan), folder / "figures" / "chattering.png")
    return out
