"""Draw docs/figures/dataflow.png, the data flow of sensorless_ctrl (run: python docs/make_dataflow.py)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

STAGES = [
    ("robot", "load_robot\nURDF or\nexample-robot-data"),
    ("plant", "Plant\nmasses × factors, payload,\nτd(t), friction, noise"),
    ("reference", "TaskSpaceReference\npath + time law + IK\n→ qd, q̇d, q̈d"),
    ("observer", "Observer\nLevant, FD, HGO, sensor\ny → q̂, q̂̇"),
    ("controller", "Controller\nsuper-twisting, DO-CTC, …\n(q̂, q̂̇, ref) → τ"),
    ("loop", "simulate\nRK4 at h, ZOH at Ts\n(python or compiled)"),
    ("metrics", "compute_metrics\nIAE, ISE, ITAE, …"),
    ("outputs", "tables, figures,\nreport.md"),
]


def main() -> None:
    fig, ax = plt.subplots(figsize=(13, 3.2))
    ax.set_xlim(0, len(STAGES) * 1.6)
    ax.set_ylim(0, 2)
    ax.axis("off")
    for i, (title, body) in enumerate(STAGES):
        x = 0.1 + i * 1.6
        ax.add_patch(FancyBboxPatch((x, 0.45), 1.3, 1.1, boxstyle="round,pad=0.05", fc="#e8f0fa", ec="#2b5c8a"))
        ax.text(x + 0.65, 1.35, title, ha="center", va="center", fontsize=10, weight="bold")
        ax.text(x + 0.65, 0.85, body, ha="center", va="center", fontsize=7)
        if i:
            ax.add_patch(FancyArrowPatch((x - 0.25, 1.0), (x - 0.02, 1.0), arrowstyle="-|>", mutation_scale=12))
    ax.text(
        0.1,
        0.1,
        "The controller gets its own model of the robot (nominal); the plant never shares it.",
        fontsize=8,
        style="italic",
    )
    fig.tight_layout()
    out = Path(__file__).parent / "figures" / "dataflow.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
