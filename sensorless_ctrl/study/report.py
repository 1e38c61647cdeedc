"""Outputs of the reproduction study: data files, figures and ``report.md``.

Every number and every cause the report states is read from the study's computed results
(:class:`~sensorless_ctrl.study.core.StudyResult` and the per-run records); nothing is
written in advance. Table 4's figures are printed to the digits that the measured numerical
spread leaves stable.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.metrics import CHATTER_CUTOFF_HZ
from sensorless_ctrl.outputs import atomic_file, write_text_atomic
from sensorless_ctrl.plots import draw_in_parallel
from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, STA

# The study's StudyResult and StudyConfig (sensorless_ctrl.study.core) are passed in; they are
# typed Any here so that this module does not import the study that calls it.
StudyResult = Any
StudyConfig = Any

__all__ = ["DATA_FILES", "PREDICTION_COLUMNS", "study_summary", "write_outputs"]

#: The study's data files a reader keeps beside report.md (docs/study/, benchmarks/check_study.py compare them).
DATA_FILES = (
    "calibration.json",
    "prediction.csv",
    "identification.json",
    "verdicts.json",
    "region.json",
    "sensitivity.csv",
    "failures.json",
    "actuators.json",
)

PREDICTION_COLUMNS = ("joint", "paper_do_ctc", "fitted_do_ctc", "paper_sta", "predicted_sta", "rel_error_sta")


def _json(obj: Any) -> str:
    from sensorless_ctrl.simulate import json_default

    return json.dumps(obj, indent=1, default=json_default, allow_nan=True)


def write_outputs(
    result: StudyResult,
    folder: Path,
    mc: Sequence[dict[str, Any]],
    config: StudyConfig,
    figures: bool = True,
    workers: int | None = None,
) -> None:
    """Write every data file, the figures (unless ``figures`` is false) and report.md of a finished study.

    The figures are drawn on up to ``workers`` processes (default every core).
    """
    write_text_atomic(folder / "calibration.json", _json(result.calibration))
    with atomic_file(folder / "prediction.csv") as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(PREDICTION_COLUMNS)
        for row in result.prediction:
            w.writerow([row["joint"], *(f"{row[c]:.6g}" for c in PREDICTION_COLUMNS[1:])])
    write_text_atomic(
        folder / "identification.json",
        _json({**result.identification, "absolute": result.absolute, "numerical_spread": result.spread}),
    )
    write_text_atomic(
        folder / "verdicts.json",
        _json(
            {
                "identified": {
                    "conditions": result.conditions.get("identified", ""),
                    "drawn": result.conditions.get("ranges", {}).get("identified", {}),
                    "verdicts": result.verdicts,
                },
                "prior": {
                    "conditions": result.conditions.get("prior", ""),
                    "drawn": result.conditions.get("ranges", {}).get("prior", {}),
                    "verdicts": result.prior_verdicts,
                },
                "band_rad": result.band_rad,
                "band_curves": result.curves,
                "torque_ratios": result.torque,
            }
        ),
    )
    write_text_atomic(folder / "region.json", _json(result.region))
    with atomic_file(folder / "sensitivity.csv") as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["factor", "level", "path", "claim", "fraction", "ci_low", "ci_high", "n"])
        for r in result.sensitivity:
            w.writerow(
                [
                    r["factor"],
                    f"{r['level']:.6g}",
                    r["path"],
                    r["claim"],
                    f"{r['fraction']:.6g}",
                    f"{r['ci_low']:.6g}",
                    f"{r['ci_high']:.6g}",
                    r["n"],
                ]
            )
    write_text_atomic(folder / "failures.json", _json(result.failures))
    write_text_atomic(folder / "actuators.json", _json(result.actuators))
    write_text_atomic(
        folder / "montecarlo.json", _json([{k: v for k, v in r.items() if not k.startswith("envelope")} for r in mc])
    )
    import time

    from sensorless_ctrl.study.runner import unrun_stage

    t0, cpu0 = time.perf_counter(), time.process_time()
    drawn = draw_in_parallel(_figures, (result, folder / "figures", mc), FIGURE_GROUPS, workers) if figures else {}
    drawn = {name: drawn[name] for name in FIGURES if name in drawn}  # the report's order, whoever drew them
    if figures:
        result.stages.append(unrun_stage("figures of the study", t0, cpu0))
    write_text_atomic(folder / "stages.json", _json(result.stages))
    write_text_atomic(folder / "report.md", report_text(result, {**drawn, **result.figures}, config, figures))


# ----------------------------------------------------------------- figures
#: The study's figures, in the report's order.
FIGURES = (
    "calibration",
    "verdict_vs_band",
    "identification",
    "region_map",
    "iae_distributions",
    "error_envelopes",
    "stability_map",
    "sensitivity",
    "actuator_map",
)
#: The same in two groups of about equal drawing time, drawn side by side.
FIGURE_GROUPS = (
    ("region_map", "calibration", "verdict_vs_band", "stability_map", "actuator_map"),
    ("iae_distributions", "error_envelopes", "identification", "sensitivity"),
)


def _figures(
    result: StudyResult, fig_dir: Path, mc: Sequence[dict[str, Any]], only: Sequence[str] | None = None
) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from sensorless_ctrl.plots import save_figure
    from sensorless_ctrl.study.paper import CLAIMS, DO, PAPER_TABLE4, PATHS, STA

    fig_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, str] = {}

    def want(name: str) -> bool:
        return only is None or name in only

    def save(name: str, fig: Any) -> None:
        save_figure(fig, fig_dir / f"{name}.png")
        plt.close(fig)
        out[name] = f"figures/{name}.png"

    if want("calibration"):
        cal = result.calibration
        best = cal["hypotheses"][cal["best"]]
        joints = np.arange(1, 6)
        fig, ax = plt.subplots(figsize=(7.5, 3.5))
        width = 0.2
        series = [
            ("paper DO-CTC", PAPER_TABLE4[DO]),
            ("fitted DO-CTC", best["fitted_do_ctc"]),
            ("paper proposed", PAPER_TABLE4[STA]),
            ("predicted proposed", best.get("predicted_sta", [np.nan] * 5)),
        ]
        for k, (label, values) in enumerate(series):
            ax.bar(joints + (k - 1.5) * width, values, width, label=label)
        ax.set_xticks(joints, [f"J{j}" for j in joints])
        ax.set_ylabel(f"IAE [{best['units']}]")
        ax.set_title(f"Table 4: calibration on DO-CTC, prediction of the proposed scheme ({cal['best']})")
        ax.legend(fontsize=7)
        fig.tight_layout()
        save("calibration", fig)

    if want("verdict_vs_band"):
        fig, axes = plt.subplots(1, len(PATHS), figsize=(9, 3.4), squeeze=False)
        for ax, path in zip(axes[0], PATHS):
            for curve in (c for c in result.curves if c["path"] == path):
                pts = curve["points"]
                if not pts:
                    continue
                x = np.array([p["band_rad"] * 1e3 for p in pts])
                y = np.array([p["fraction"] for p in pts])
                ax.plot(x, y, marker="o", ms=2, label=curve["claim"])
                ax.fill_between(x, [p["ci_low"] for p in pts], [p["ci_high"] for p in pts], alpha=0.15, lw=0)
            ax.axvline(result.band_rad * 1e3, color="k", lw=0.8, ls=":")
            ax.axhline(0.5, color="grey", lw=0.6)
            ax.set_xscale("log")
            ax.set_xlabel("convergence band [mrad] (dotted: the verdicts' band)")
            ax.set_ylabel("fraction of runs (95 % CI shaded)")
            ax.set_ylim(-0.05, 1.05)
            ax.set_title(f"{path}, identified conditions")
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        save("verdict_vs_band", fig)

    if want("identification"):
        ident = result.identification
        if ident:
            loss = np.asarray(ident["cell_loss"])
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            im = ax.imshow(np.log10(loss).T, origin="lower", aspect="auto", cmap="viridis_r")
            fig.colorbar(im, ax=ax, label="log10 loss (mean squared log-ratio error)")
            ax.set_xticks(
                range(len(ident["noise_rad"])), [f"{n:g}" for n in ident["noise_rad"]], rotation=45, fontsize=7
            )
            ax.set_yticks(range(len(ident["offset_scale"])), [f"{v:g}" for v in ident["offset_scale"]], fontsize=7)
            bi = ident["noise_rad"].index(ident["best_cell"]["noise_rad"])
            bk = ident["offset_scale"].index(ident["best_cell"]["offset_scale"])
            # an outline, not a filled marker: the best cell's value stays readable
            from matplotlib.patches import Rectangle

            ax.add_patch(Rectangle((bi - 0.5, bk - 0.5), 1, 1, fill=False, edgecolor="red", lw=2, label="best cell"))
            for i in range(loss.shape[0]):
                for k in range(loss.shape[1]):
                    ax.text(i, k, f"{loss[i, k]:.2g}", ha="center", va="center", fontsize=6, color="w")
            ax.set_xlabel("position noise bound [rad]")
            ax.set_ylabel("offset scale (× calibrated offsets)")
            ax.set_title("Unit-free identification: ratio IAE_proposed / IAE_DO-CTC against the paper's", fontsize=8)
            ax.legend(fontsize=7, loc="upper left")
            fig.tight_layout()
            save("identification", fig)

    if want("region_map"):
        cells = result.region.get("cells", []) if result.region else []
        if cells:
            noises, bands = result.region["noise_rad"], result.region["bands_rad"]
            claims = ["all_paper_claims", *[c for c in CLAIMS if c != "steady_state_4_of_5"]]
            fig, axes = plt.subplots(
                len(PATHS), len(claims), figsize=(2.0 * len(claims), 2.2 * len(PATHS) + 0.6), squeeze=False
            )
            code = {"holds": 1.0, "undecided": 0.5, "does not hold": 0.0}
            for i, path in enumerate(PATHS):
                for j, claim in enumerate(claims):
                    grid = np.full((len(noises), len(bands)), np.nan)
                    for c in cells:
                        if c["path"] == path and c["claim"] == claim:
                            grid[noises.index(c["noise_rad"]), bands.index(c["band_rad"])] = code[c["verdict"]]
                    ax = axes[i][j]
                    ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, origin="lower", aspect="auto")
                    ax.set_xticks(range(len(bands)), [f"{b * 1e3:g}" for b in bands], fontsize=5)
                    ax.set_yticks(range(len(noises)), [f"{n:g}" for n in noises], fontsize=5)
                    ax.set_title(f"{path}: {claim}", fontsize=6)
                    if i == len(PATHS) - 1:
                        ax.set_xlabel("band [mrad]", fontsize=6)
                    if j == 0:
                        ax.set_ylabel("noise bound [rad]", fontsize=6)
            fig.suptitle("Where the claims hold (green), fail (red), are undecided (yellow)", fontsize=9)
            fig.tight_layout()
            save("region_map", fig)

    ok = [r for r in mc if r["metrics"] is not None]
    if want("iae_distributions"):
        fig, axes = plt.subplots(len(PATHS), 5, figsize=(13, 5.5), squeeze=False)
        for i, path in enumerate(PATHS):
            for j in range(5):
                ax = axes[i][j]
                data = [
                    [r["metrics"]["iae"][j] for r in ok if r["path"] == path and r["label"] == lab] for lab in (STA, DO)
                ]
                if all(data):
                    ax.boxplot(data)
                ax.set_xticks([1, 2], ["proposed", "DO-CTC"], fontsize=7)
                ax.set_title(f"{path}, J{j + 1}", fontsize=8)
                ax.set_yscale("log")
            axes[i][0].set_ylabel("IAE [rad·s]")
        fig.suptitle(f"IAE over {len(mc) // 4} Monte Carlo conditions per path")
        fig.tight_layout()
        save("iae_distributions", fig)

    if want("error_envelopes"):
        fig, axes = plt.subplots(len(PATHS), 5, figsize=(13, 5.5), squeeze=False, sharex=True)
        for i, path in enumerate(PATHS):
            for lab, color in ((STA, "C0"), (DO, "C1")):
                recs = [r for r in ok if r["path"] == path and r["label"] == lab]
                if not recs:
                    continue
                n = min(len(r["envelope"]) for r in recs)
                env = np.array([r["envelope"][:n] for r in recs])
                t = np.asarray(recs[0]["envelope_t"][:n])
                for j in range(5):
                    ax = axes[i][j]
                    lo, med, hi = np.percentile(np.maximum(env[:, :, j], 1e-9), [5, 50, 95], axis=0)
                    ax.fill_between(t, lo, hi, color=color, alpha=0.25, lw=0)
                    ax.plot(t, med, color=color, lw=0.8, label="proposed" if lab == STA else "DO-CTC")
                    ax.set_yscale("log")
                    ax.set_title(f"{path}, J{j + 1}", fontsize=8)
            axes[i][0].set_ylabel("|e| [rad]: median, 5-95 %")
        for ax in axes[-1]:
            ax.set_xlabel("t [s]")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        save("error_envelopes", fig)

    if want("stability_map"):
        cells = result.failures["map"]
        if cells:
            noises = sorted({c["noise_rad"] for c in cells})
            factors = sorted({c["L_factor"] for c in cells})
            grid = np.full((len(noises), len(factors)), np.nan)
            fig, ax = plt.subplots(figsize=(5, 3.6))
            for c in cells:
                i, j = noises.index(c["noise_rad"]), factors.index(c["L_factor"])
                grid[i, j] = 0.0 if c["diverged"] else 1.0
                text = f"div. {c['diverged_at_s']:.2f} s" if c["diverged"] else "stable"
                ax.text(j, i, text, ha="center", va="center", fontsize=7)
            ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, origin="lower", aspect="auto")
            ax.set_xticks(range(len(factors)), [f"{f:g}" for f in factors])
            ax.set_yticks(range(len(noises)), [f"{n:g}" for n in noises])
            ax.set_xlabel("L / Table 2's L")
            ax.set_ylabel("position noise bound [rad]")
            ax.set_title(f"DO-CTC on the differentiator, rose, {result.failures['duration_s']:g} s", fontsize=9)
            fig.tight_layout()
            save("stability_map", fig)

    if want("actuator_map") and result.actuators.get("drive"):
        save("actuator_map", _actuator_figure(result.actuators))

    if want("sensitivity"):
        rows = [
            r
            for r in result.sensitivity
            if r["factor"] in ("noise_amplitude", "offset_scale") and r["ci_low"] == r["ci_low"]
        ]
        if rows:
            factors = sorted({r["factor"] for r in rows})
            fig, axes = plt.subplots(1, len(factors), figsize=(10, 3.4), squeeze=False)
            for ax, factor in zip(axes[0], factors):
                for claim in ("lower_iae_4_of_5", "converges_first", "steady_state_4_of_5"):
                    for path, ls in zip(PATHS, ("-", "--")):
                        pts = sorted(
                            (r for r in rows if r["factor"] == factor and r["claim"] == claim and r["path"] == path),
                            key=lambda r: r["level"],
                        )
                        if pts:
                            ax.plot(
                                [p["level"] for p in pts],
                                [p["fraction"] for p in pts],
                                ls,
                                marker="o",
                                ms=3,
                                label=f"{claim}, {path}",
                            )
                ax.set_xlabel(
                    factor + (" [rad]" if factor == "noise_amplitude" else " (× the identified offset scale)")
                )
                if factor == "noise_amplitude":
                    ax.set_xscale("log")
                ax.set_ylabel("fraction of runs")
                ax.set_ylim(-0.05, 1.05)
            axes[0][0].legend(fontsize=6)
            fig.tight_layout()
            save("sensitivity", fig)
    return out


# ------------------------------------------------------------------ report
def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _row(cells: Sequence[Any]) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _sig(x: float, digits: int) -> str:
    return f"{x:.{digits}g}"


def report_text(result: StudyResult, figures: dict[str, str], config: StudyConfig, drawn: bool = True) -> str:
    """The report's Markdown; every number in it comes from ``result``."""
    c = result.counts
    lines = [
        "# Reproduction of the paper: its unstated conditions calibrated and identified, verdicts over conditions",
        "",
        f"Generated by `{result.command}` in {result.wall_s:.1f} s ({c.get('runs', 0)} runs: "
        f"{c.get('identification_runs', 0)} for the identification, {c.get('monte_carlo_runs', 0)} Monte Carlo at the "
        f"identified conditions, {c.get('prior_runs', 0)} over the broad prior, {c.get('region_runs', 0)} for the map "
        f"of where the claims hold, {c.get('actuator_runs', 0)} for the actuator maps). Method, degrees of freedom "
        "and limits: docs/reproduction.md.",
        "",
        "## Summary",
        "",
        *_summary_lines(result),
    ]
    lines += ["", *_table4_lines(result), ""]
    lines += result.sections
    lines += ["", "## 1. Calibration on the baseline (DO-CTC, rose)", "", *_calibration_lines(result)]
    lines += [
        "",
        "## 2. Unit-free identification of the noise bound and the offset size",
        "",
        *_identification_lines(result),
    ]
    lines += ["", "## 3. The paper's claims at the identified conditions", ""]
    lines += [f"Conditions: {result.conditions.get('identified', '')}.", "", *_verdict_table(result.verdicts)]
    lines += ["", "### Over a broad prior", "", f"Conditions: {result.conditions.get('prior', '')}.", ""]
    lines += _verdict_table(result.prior_verdicts)
    lines += ["", "## 4. Where the claims hold", "", *_region_lines(result)]
    lines += ["", "## 5. Numerical spread and printed digits", "", *_spread_lines(result)]
    lines += ["", "## 6. Sensitivity", ""]
    lines += _sensitivity_lines(result)
    lines += ["", "## 7. Failure analysis: DO-CTC on the differentiator", ""]
    lines += _failure_lines(result)
    if result.actuators:
        lines += ["", "## 8. The claims on a real actuator", "", *_actuator_lines(result)]
    lines += ["", "## Where the time went", "", *stage_lines(result.stages)]
    lines += ["", "## Figures", ""]
    if not drawn:
        lines += ["None: the figures were not asked for (`--no-figures`).", ""]
    for name, rel in figures.items():
        lines += [f"### {name.replace('_', ' ')}", "", f"![{name}]({rel})", ""]
    return "\n".join(lines) + "\n"


def stage_lines(stages: Sequence[dict[str, Any]], markdown: bool = True) -> list[str]:
    """The stage table: each stage's runs, run-steps, wall, CPU and rollout time, and its rollout bound.

    Every figure was measured by the run that prints it. The rollout bound of a stage is its
    rollout time (inside the batched compiled rollouts, summed over the processes) divided by the
    workers; wall / bound is how far the stage is from spending its time in the rollout alone.
    """
    head = ["stage", "runs", "reused", "run-steps", "batched", "lanes", "wall [s]", "CPU [s]", "rollout [s]",
            "bound [s]", "wall / bound", "µs / run-step"]  # fmt: skip
    rows = []
    for s in stages:
        ratio = "-" if not np.isfinite(s["ratio"]) else f"{s['ratio']:.2f}"
        rows.append(
            [
                s["stage"],
                s["runs"],
                s["reused"],
                f"{s['run_steps']:.3g}",
                _pct(s["batched_share"]),
                f"{s['mean_lanes']:.1f}",
                f"{s['wall_s']:.1f}",
                f"{s['cpu_s']:.1f}",
                f"{s['rollout_s']:.1f}",
                f"{s['rollout_bound_s']:.1f}",
                ratio,
                f"{s['us_per_run_step']:.2f}",
            ]
        )
    wall = sum(s["wall_s"] for s in stages)
    bound = sum(s["rollout_bound_s"] for s in stages)
    rows.append(["total", sum(s["runs"] for s in stages), sum(s["reused"] for s in stages),
                 f"{sum(s['run_steps'] for s in stages):.3g}", "", "", f"{wall:.1f}",
                 f"{sum(s['cpu_s'] for s in stages):.1f}", f"{sum(s['rollout_s'] for s in stages):.1f}",
                 f"{bound:.1f}", f"{wall / bound:.2f}" if bound > 0 else "-", ""])  # fmt: skip
    if markdown:
        return [
            "Measured by this run. CPU is this process's and its workers'; the rollout bound is the rollout "
            "time divided by the workers (the stage's wall time if it did nothing but its rollouts).",
            "",
            _row(head),
            _row(["---"] * len(head)),
            *[_row(r) for r in rows],
        ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    return [
        "  ".join(str(x).rjust(w) if i else str(x).ljust(w) for i, (x, w) in enumerate(zip(r, widths)))
        for r in [head, *rows]
    ]


def _summary_lines(result: StudyResult) -> list[str]:
    """The summary for a reader of the paper: one paragraph per question, each a quotable sentence or two."""
    out: list[str] = []
    for paragraph in reader_summary(result):
        out += [paragraph, ""]
    return out[:-1]


def _paths_text(by_path: dict[str, dict[str, Any]]) -> str:
    """A claim's verdicts on the paths in words: 'holds on both paths (circle 95 %, rose 97 % of runs)'."""
    words = {v["verdict"] for v in by_path.values()}
    shares = ", ".join(f"{p} {_pct(v['fraction'])}" for p, v in by_path.items())
    if len(words) == 1 and len(by_path) > 1:
        return f"{_BOTH[words.pop()]} ({shares} of runs)"
    return "; ".join(f"{v['verdict']} on the {p} ({_pct(v['fraction'])} of runs)" for p, v in by_path.items())


#: A verdict on every path, in words.
_BOTH = {
    "holds": "holds on both paths",
    "does not hold": "does not hold on either path",
    "undecided": "undecided on both paths",
}


def _capital(text: str) -> str:
    return text[:1].upper() + text[1:]


def _by_claim(verdicts: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for v in verdicts:
        out.setdefault(v["claim"], {})[v["path"]] = v
    return out


def _on_paths(phrases: dict[str, str]) -> str:
    """Per-path phrases joined, or one phrase 'on both paths' when they agree."""
    if len(phrases) > 1 and len(set(phrases.values())) == 1:
        return f"{next(iter(phrases.values()))} on both paths"
    return ", ".join(f"{text} on the {path}" for path, text in phrases.items())


def _band_text(result: StudyResult) -> str:
    """How the convergence verdicts move with the band, from the band curves: where each turns to 'holds'."""
    from sensorless_ctrl.study.claims import BAND_CLAIMS
    from sensorless_ctrl.study.paper import CLAIMS

    parts = []
    for claim in BAND_CLAIMS:
        where: dict[str, str] = {}
        for curve in (c for c in result.curves if c["claim"] == claim and c["points"]):
            to_holds = [ch for ch in curve["changes"] if ch["to"] == "holds"]
            lo_band = curve["points"][0]["band_rad"] * 1e3
            hi_band = curve["points"][-1]["band_rad"] * 1e3
            if all(p["verdict"] == "holds" for p in curve["points"]):
                where[curve["path"]] = f"at every band from {lo_band:.2g} to {hi_band:.2g} mrad"
            elif curve["points"][-1]["verdict"] == "holds" and to_holds:
                a, b = (1e3 * x for x in to_holds[-1]["between_rad"])
                where[curve["path"]] = f"from a band of {a:.2g}–{b:.2g} mrad"
            else:
                where[curve["path"]] = f"at no band up to {hi_band:.2g} mrad"
        if where:
            parts.append(f"'{CLAIMS[claim]}' holds {_on_paths(where)}")
    return "; ".join(parts)


def _claims_by_verdict(verdicts: Sequence[dict[str, Any]], claims: Sequence[str]) -> str:
    """The claims grouped by their verdicts on the paths, in words, each with its share of runs per path."""
    from sensorless_ctrl.study.paper import CLAIMS

    grouped = _by_claim(verdicts)
    groups: dict[str, list[str]] = {}
    for claim in (c for c in claims if c in grouped):
        by_path = grouped[claim]
        shares = ", ".join(f"{p} {_pct(v['fraction'])}" for p, v in by_path.items())
        words = {v["verdict"] for v in by_path.values()}
        if len(words) == 1:
            word = words.pop()
            head = _BOTH[word] if len(by_path) > 1 else word
            head = head[0].upper() + head[1:]
        else:
            head = "Differs between the paths (" + ", ".join(f"{v['verdict']} on the {p}" for p, v in by_path.items())
            head += ")"
        groups.setdefault(head, []).append(f"{CLAIMS[claim]} ({shares} of runs)")
    order = ["Holds", "Does not hold", "Undecided", "Differs"]
    heads = sorted(groups, key=lambda h: next(i for i, o in enumerate(order) if h.startswith(o)))
    return " ".join(f"{h}: {'; '.join(groups[h])}." for h in heads)


def reader_summary(result: StudyResult) -> list[str]:
    """The study's answer in a few paragraphs a referee could quote; every number comes from ``result``."""
    from sensorless_ctrl.study.claims import PAPER_CLAIMS
    from sensorless_ctrl.study.paper import CLAIMS
    from sensorless_ctrl.study.runner import HELD_FROM_S

    ident = result.identification
    point = ident["identified"]
    fit = ident["fit"]["all"]
    lo, hi = point["noise_range_rad"]
    slo, shi = point["offset_scale_range"]
    zero = bool(point["noise_range_includes_zero"])
    errors = np.asarray(fit["rel_error"])
    worst = int(np.argmax(np.abs(errors)))
    paragraphs = [
        "**What was identified.** The paper states neither the bound of its position noise nor its initial offsets. "
        "Fitted to its per-joint IAE ratios proposed / DO-CTC (which do not depend on Table 4's unstated units), the "
        f"noise bound is {point['noise_rad']:.2g} rad (95 % region {'0' if zero else f'{lo:.2g}'}–{hi:.2g} rad"
        + ("; the data cannot tell it from zero" if zero else "")
        + f") and the offsets are {point['offset_scale']:.2g} × the calibrated ones (region {slo:.2g}–{shi:.2g}). "
        f"The fitted ratios miss the paper's by {100 * (np.exp(fit['rms_log_residual']) - 1):.0f} % per joint in RMS "
        f"(worst J{worst + 1}, {100 * errors[worst]:+.0f} %), with {fit['dof']} degrees of freedom left."
    ]
    twenty = ident["within_20_percent"]
    if not twenty["exists"]:
        block = ", ".join(f"J{j}" for j in twenty["blocking_joints"])
        paragraphs[-1] += " No noise bound and offset size put all five ratios within 20 % of the paper's" + (
            f"; leaving out one of {block} lets the other four fit." if block else "."
        )
    band_mrad = result.band_rad * 1e3
    n_do = result.identification.get("seeds", 0)
    paragraphs.append(
        f"**The band.** A scheme converges when its error enters a band of {band_mrad:.3g} mrad on every joint and "
        "stays in it. The paper gives no band: this one is derived from DO-CTC itself, the largest error DO-CTC "
        f"keeps after {HELD_FROM_S:g} s on the rose at the identified conditions (median of {n_do} noise "
        "seeds), so that the paper's 'DO-CTC converges in about 2 s' is the band's definition at that one point "
        "and is tested over "
        "the identified region, not assumed."
    )
    n_mc = result.counts.get("monte_carlo_runs", 0)
    grouped = _by_claim(result.verdicts)
    paragraphs.append(
        f"**What holds.** The paper's claims over {n_mc} Monte Carlo runs across the identified region (a claim "
        "holds when the 95 % interval of its share of runs lies above one half, does not hold when it lies below, "
        "and is undecided otherwise). " + _claims_by_verdict(result.verdicts, PAPER_CLAIMS)
    )
    if "all_paper_claims" in grouped:
        paragraphs[-1] += f" All of them together in the same run: {_paths_text(grouped['all_paper_claims'])}."
    band_text = _band_text(result)
    if band_text:
        paragraphs.append(
            f"**Under which band.** The convergence verdicts depend on the band ({band_mrad:.3g} mrad above): "
            f"{band_text} (section 4, figure verdict_vs_band)."
        )
    if result.region:
        text = result.region["summary"]
        closest = result.region.get("closest")
        if closest and closest["fraction"] < 1.0 and not text.startswith("All the paper's claims hold together on"):
            n = closest["noise_rad"]
            inside = (zero or n >= lo) and n <= hi
            text += (
                f" The map sets the noise bound to each of {', '.join(f'{x:g}' for x in result.region['noise_rad'])}"
                f" rad in turn, independently of the identification: its closest cell (noise {n:g} rad) is where the "
                f"claims fit best, not an estimate of the noise, which the ratios put at {point['noise_rad']:.2g} rad; "
                + (
                    "the cell lies inside the identified 95 % region."
                    if inside
                    else "the cell lies outside the identified 95 % region, so the claims and Table 4 ask for "
                    "different conditions."
                )
            )
        paragraphs.append(f"**Where they hold.** {text}")
    torque = result.torque
    if torque:
        tv = _on_paths({p: f"{v['tv_tau']['median']:.2g}×" for p, v in torque.items()})
        effort = _on_paths({p: f"{v['effort']['median']:.2g}×" for p, v in torque.items()})
        text = (
            "**Torque.** Medians over the Monte Carlo pairs: the proposed scheme's total variation of torque TV(τ) = "
            f"Σ|τ(k+1) − τ(k)| is DO-CTC's {tv}; its effort ∫τ² dt is DO-CTC's {effort}."
        )
        chatter = {p: v["chatter"] for p, v in torque.items() if "chatter" in v}
        if chatter:
            amp = "; ".join(
                f"{c[STA]['tau_nm']:.2g} N·m at {c[STA]['hz']:.0f} Hz against DO-CTC's {c[DO]['tau_nm']:.2g} N·m "
                f"on the {p}"
                for p, c in chatter.items()
            )
            text += (
                f" Above {CHATTER_CUTOFF_HZ:g} Hz the proposed scheme's torque oscillates by {amp} (amplitude, RMS "
                "over joints, median over runs)."
            )
            if all(v["tv_tau"]["median"] > max(1.0, v["effort"]["median"]) for v in torque.values()):
                text += (
                    " The proposed scheme's torque varies far more than it grows: that is its chattering, which "
                    "∫τ² averages out and TV(τ) counts, and which a real drive has to follow (section 8)."
                )
        paragraphs.append(text)
    if "steady_state_4_of_5" in grouped:
        paragraphs.append(
            "**A finding, not a claim of the paper.** "
            + _capital(CLAIMS["steady_state_4_of_5"].split(") ", 1)[-1])
            + f": {_paths_text(grouped['steady_state_4_of_5'])}."
        )
    if result.actuators:
        paragraphs.append(f"**On a real actuator.** {result.actuators['summary']}")
    return paragraphs


def _table4_lines(result: StudyResult) -> list[str]:
    from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, STA

    rose = result.absolute.get("rose", {})
    digits = int(result.spread.get("digits", 4))
    out = ["## Table 4: the paper's rows and ours at the identified conditions (rose)", ""]
    if "ratio" not in rose:
        return [*out, "Not available: a run at the identified conditions failed (identification.json)."]
    u = rose["units_factor"]
    rows_rad = rose["rows_rad_s"]
    out += [
        f"Ours: mean over {result.identification['seeds']} noise seeds at the identified conditions, printed to "
        f"{digits} significant digits: {_digits_clause(result.spread)} (section 5). The units factor re-fitted "
        f"on the DO-CTC row is {u:.3g} (1 reads Table 4 in rad·s, 57.3 in deg·s; nearest: {rose['units_reading']}).",
        "",
        _row(["row", "J1", "J2", "J3", "J4", "J5"]),
        _row(["---"] * 6),
        _row(["paper, proposed", *(f"{v:.4f}" for v in PAPER_TABLE4[STA])]),
        _row(["paper, DO-CTC", *(f"{v:.4f}" for v in PAPER_TABLE4[DO])]),
        _row(["ours, proposed (paper's units)", *(_sig(v, digits) for v in rose["predicted_sta"])]),
        _row(["ours, DO-CTC (paper's units, fitted)", *(_sig(v, digits) for v in rose["fitted_do_ctc"])]),
        _row(["ours, proposed [rad·s]", *(_sig(v, digits) for v in rows_rad[STA]["mean"])]),
        _row(["ours, DO-CTC [rad·s]", *(_sig(v, digits) for v in rows_rad[DO]["mean"])]),
        _row(["paper ratio proposed / DO-CTC", *(f"{v:.3f}" for v in result.identification["paper_ratio"])]),
        _row(["our ratio", *(_sig(v, min(digits, 3)) for v in rose["ratio"])]),
        _row(["ratio error", *(f"{100 * v:+.0f} %" for v in rose["ratio_rel_error"])]),
        _row(["proposed row error", *(f"{100 * v:+.0f} %" for v in rose["rel_error_sta"])]),
    ]
    return out


def _digits_clause(spread: dict[str, Any]) -> str:
    """Whether the printed digits are stable, from the measured spread (digits are never fewer than 2)."""
    worst = float(spread.get("worst_rel_spread", 0.0))
    if worst <= 0 or 2 * worst <= 10.0 ** -int(spread.get("digits", 4)):
        return "the numerical spread leaves them stable"
    return (
        f"the numerical spread ({100 * worst:.1f} % on the worst joint) leaves fewer stable, so the last digit "
        "printed is not reproducible on another machine"
    )


def _calibration_lines(result: StudyResult) -> list[str]:
    cal = result.calibration
    best_name = cal["best"]
    best = cal["hypotheses"][best_name]
    lines = [
        "Per-joint initial offsets fitted to the paper's DO-CTC row under each reading of the units and the start; "
        "offsets are bounded by the joint limits (minus the IK margin). The noise bound is the scenario's here; "
        "section 2 identifies it.",
        "",
        _row(
            [
                "reading",
                "units",
                "start",
                "offsets [rad]",
                "at a limit",
                "fitted DO-CTC",
                "RMS rel. error DO-CTC",
                "predicted proposed",
                "RMS rel. error proposed",
            ]
        ),
        _row(["---"] * 9),
    ]
    for name, fit in cal["hypotheses"].items():
        if "failed" in fit:
            lines.append(_row([name, "", "", "", "", f"failed: {fit['failed']}", "", "", ""]))
            continue
        limits = [j + 1 for j, a in enumerate(fit["offset_at_limit"]) if a]
        pred = fit.get("predicted_sta")
        lines.append(
            _row(
                [
                    f"**{name}**" if name == best_name else name,
                    fit["units"],
                    fit["start"],
                    " ".join(f"{x:+.4f}" for x in fit["offsets_rad"]),
                    ", ".join(f"J{j}" for j in limits) or "none",
                    " ".join(f"{x:.4f}" for x in fit["fitted_do_ctc"]),
                    f"{fit['rms_rel_error']:.3f}",
                    " ".join(f"{x:.4f}" for x in pred) if pred else "failed",
                    f"{fit['rms_rel_error_sta']:.3f}" if pred else "",
                ]
            )
        )
    lines += [
        "",
        f"Best-supported reading (lowest RMS relative error on the DO-CTC row): **{best_name}**; its offsets are the "
        f"ones the identification scales. At the scenario's noise bound it predicts the proposed row with errors "
        + ", ".join(f"J{r['joint']} {100 * r['rel_error_sta']:+.0f} %" for r in result.prediction)
        + " (prediction.csv).",
    ]
    fit_bad = [j + 1 for j, e in enumerate(best["rel_error"]) if abs(e) > 0.1]
    if fit_bad:
        errors = ", ".join(f"{100 * best['rel_error'][j - 1]:+.0f} %" for j in fit_bad)
        lines.append(
            f"- The calibration does not reproduce DO-CTC on joint(s) {', '.join(map(str, fit_bad))} to 10 % "
            f"(relative errors {errors}): " + _why_fit_fails(best, fit_bad)
        )
    worst = [r for r in result.prediction if abs(r["rel_error_sta"]) > 0.5]
    if worst:
        lines.append(
            "- At the scenario's noise bound the prediction misses by more than 50 % on "
            + _why_prediction_fails(result, worst)
        )
    return lines


def _identification_lines(result: StudyResult) -> list[str]:
    ident = result.identification
    out = [
        f"The ratio IAE_proposed / IAE_DO-CTC per joint does not depend on Table 4's units. Grid: noise bound "
        f"{', '.join(f'{n:g}' for n in ident['noise_rad'])} rad × offset scale "
        f"{', '.join(f'{v:g}' for v in ident['offset_scale'])}, "
        f"{ident['seeds']} noise seeds per cell, both controllers, the rose. Loss: {ident['loss_definition']}, "
        "interpolated bilinearly in (log noise, log scale) and minimised on a fine grid; the noise bound 0 sits one "
        "decade below the smallest nonzero bound. 95 % region: Beale's, from the fit's own residual.",
        "",
        _row(["fit on", "dof", "noise bound [rad]", "offset scale", "RMS log residual", "ratio error J1…J5"]),
        _row(["---"] * 6),
    ]
    for name, label in (("all", "J1–J5"), ("j2_j5", "J2–J5")):
        fit = ident["fit"][name]
        region_n, region_s = fit["region_log10_noise"], fit["region_log10_scale"]
        out.append(
            _row(
                [
                    label,
                    fit["dof"],
                    f"{_noise_text(fit['log10_noise'], ident)} (region {_noise_text(region_n[0], ident)}–"
                    f"{_noise_text(region_n[1], ident)})",
                    f"{10 ** fit['log10_scale']:.2g} (region {10 ** region_s[0]:.2g}–{10 ** region_s[1]:.2g})",
                    f"{fit['rms_log_residual']:.3f}",
                    " ".join(f"{100 * e:+.0f} %" for e in fit["rel_error"]),
                ]
            )
        )
    out += ["", "Leave one joint out (fit on four ratios, predict the fifth: the genuine prediction):", ""]
    out += [
        _row(["left out", "fitted noise [rad]", "fitted scale", "predicted ratio", "paper's ratio", "error"]),
        _row(["---"] * 6),
    ]
    for r in ident["leave_one_out"]:
        out.append(
            _row(
                [
                    f"J{r['left_out']}",
                    _noise_text(r["log10_noise"], ident),
                    f"{10 ** r['log10_scale']:.2g}",
                    f"{r['predicted_ratio']:.3f}",
                    f"{r['paper_ratio']:.3f}",
                    f"{100 * r['rel_error']:+.0f} %",
                ]
            )
        )
    twenty = ident["within_20_percent"]
    out.append("")
    if twenty["exists"]:
        out.append(f"A region fits within 20 % on every joint: {100 * twenty['share_of_grid']:.0f} % of the fine grid.")
    else:
        out.append(
            "No region fits within 20 % on every joint. Closest: noise "
            f"{10 ** twenty['closest_log10_noise']:.2g} rad, scale {10 ** twenty['closest_log10_scale']:.2g}, worst "
            f"J{twenty['closest_worst_joint']} at {100 * twenty['closest_worst_rel_error']:.0f} %. Joints within 20 % "
            f"somewhere: {', '.join(f'J{j}' for j in twenty['joints_within_somewhere']) or 'none'}; "
            + (
                f"the joint(s) that prevent a common region: {', '.join(f'J{j}' for j in twenty['blocking_joints'])}."
                if twenty["blocking_joints"]
                else "no single joint's removal makes the other four fit together."
            )
        )
    spread = np.asarray(ident["cell_log_ratio_spread"])
    if (spread >= 0).any():
        out.append(
            f"Seed spread of the per-cell log ratios: median {np.median(spread[spread >= 0]):.3f}, largest "
            f"{spread.max():.3f} (identification.json holds every cell)."
        )
    if ident.get("failed_runs"):
        out.append(f"{len(ident['failed_runs'])} run(s) of the grid failed; their cells have an infinite loss.")
    return out


def _noise_text(log10_value: float, ident: dict[str, Any]) -> str:
    """A noise bound of the identification's log axis; its stand-in for 0 reads as 0."""
    from sensorless_ctrl.study.identification import to_noise

    value = to_noise(log10_value, ident["log10_noise_axis"], ident["noise_rad"])
    return "0" if value == 0.0 else f"{value:.2g}"


def _verdict_table(verdicts: Sequence[dict[str, Any]]) -> list[str]:
    """The paper's claims' verdicts as a table, and this study's finding (not a claim of the paper) after it."""
    claims = [v for v in verdicts if v["claim"] != "steady_state_4_of_5"]
    finding = [v for v in verdicts if v["claim"] == "steady_state_4_of_5"]
    out = _verdict_rows(claims)
    if finding:
        out += ["", "A finding of this study, not a claim of the paper:", "", *_verdict_rows(finding)]
    return out


def _verdict_rows(verdicts: Sequence[dict[str, Any]]) -> list[str]:
    out = [_row(["path", "claim", "verdict", "fraction", "95 % CI", "n"]), _row(["---"] * 6)]
    for v in verdicts:
        out.append(
            _row(
                [
                    v["path"],
                    v["statement"],
                    f"**{v['verdict']}**",
                    _pct(v["fraction"]),
                    f"{_pct(v['ci_low'])}-{_pct(v['ci_high'])}",
                    v["n"],
                ]
            )
        )
    if not verdicts:
        out.append(_row(["", "no pair of runs finished", "", "", "", 0]))
    return out


def _region_lines(result: StudyResult) -> list[str]:
    region = result.region
    out = [
        f"{region['summary']}",
        "",
        f"Map: noise bound {', '.join(f'{n:g}' for n in region['noise_rad'])} rad × band "
        f"{', '.join(f'{b * 1e3:g}' for b in region['bands_rad'])} mrad, offsets drawn log-uniformly over the "
        f"identified scale range {region['offset_scale_range'][0]:.2g}–{region['offset_scale_range'][1]:.2g}; "
        "a claim holds where the lower end of its 95 % interval is at least 50 %, fails where the upper end is at "
        "most 50 % (figure region_map; region.json has every cell).",
        "",
        "All the paper's claims together, per cell (fraction of runs in which every claim holds; verdict):",
        "",
    ]
    bands = region["bands_rad"]
    for path in sorted({c["path"] for c in region["cells"]}):
        out += [
            f"{path}:",
            "",
            _row(["noise [rad] / band [mrad]", *(f"{b * 1e3:g}" for b in bands)]),
            _row(["---"] * (len(bands) + 1)),
        ]
        for noise in region["noise_rad"]:
            cells = {
                c["band_rad"]: c
                for c in region["cells"]
                if c["path"] == path and c["noise_rad"] == noise and c["claim"] == "all_paper_claims"
            }
            out.append(
                _row(
                    [
                        f"{noise:g}",
                        *(f"{_pct(cells[b]['fraction'])} {cells[b]['verdict']}" if b in cells else "" for b in bands),
                    ]
                )
            )
        out.append("")
    out += ["Each convergence claim against the band, at the identified conditions (figure verdict_vs_band):", ""]
    for curve in result.curves:
        if not curve["points"]:
            continue
        changes = "; ".join(
            f"{ch['from']} → {ch['to']} between {ch['between_rad'][0] * 1e3:.2g} and "
            f"{ch['between_rad'][1] * 1e3:.2g} mrad"
            for ch in curve["changes"]
        )
        first = curve["points"][0]
        out.append(
            f"- {curve['path']}, {curve['claim']}: {first['verdict']} at {first['band_rad'] * 1e3:.2g} mrad"
            + (
                f"; {changes}"
                if changes
                else f"; the same verdict up to {curve['points'][-1]['band_rad'] * 1e3:.2g} mrad"
            )
            + "."
        )
    return out


def _spread_lines(result: StudyResult) -> list[str]:
    from sensorless_ctrl.study.paper import DO, STA

    s = result.spread
    if not s:
        return ["Not measured."]
    out = [
        f"The run at the identified conditions, started {s['runs']} times {s['perturbation_rad']:g} rad apart: the "
        f"largest relative change of a joint's IAE is {s['worst_rel_spread']:.1e}; Table 4 is printed to "
        f"{s['digits']} significant digits, and {_digits_clause(s)}.",
        "Per joint, the proposed scheme's spread: "
        + ", ".join(f"J{j + 1} {100 * v:.2g} %" for j, v in enumerate((s.get(STA) or {}).get("rel_spread", [])))
        + "; DO-CTC's: "
        + ", ".join(f"J{j + 1} {v:.1e}" for j, v in enumerate((s.get(DO) or {}).get("rel_spread", [])))
        + ".",
    ]
    row = result.absolute.get("rose", {}).get("rows_rad_s", {}).get(STA)
    if row and result.identification.get("seeds", 0) > 1:
        seed = max(sd / abs(m) for sd, m in zip(row["seed_spread"], row["mean"]) if m)
        word = "larger" if seed > s["worst_rel_spread"] else "smaller"
        out.append(
            f"Across the {result.identification['seeds']} noise seeds at the same conditions, the proposed scheme's "
            f"IAE varies by {seed:.1e} (relative standard deviation, worst joint): {word} than the numerical spread."
        )
    return out


def _why_fit_fails(best: dict[str, Any], joints: Sequence[int]) -> str:
    reasons = []
    for j in joints:
        k = j - 1
        if best["offset_at_limit"][k]:
            reasons.append(f"J{j}'s offset sits at the joint limit, so no offset inside the limits is large enough")
        elif abs(best["offsets_rad"][k]) < 1e-9:
            reasons.append(f"J{j}'s IAE at zero offset already exceeds the paper's")
        else:
            reasons.append(f"J{j} did not converge in {best['iterations']} secant iterations")
    return "; ".join(reasons) + "."


def _why_prediction_fails(result: StudyResult, worst: Sequence[dict[str, Any]]) -> str:
    parts = []
    for r in worst:
        if r["predicted_sta"] < r["paper_sta"]:
            parts.append(f"J{r['joint']}: ours is lower ({r['predicted_sta']:.4f} against {r['paper_sta']:.4f})")
        else:
            parts.append(f"J{r['joint']}: ours is higher ({r['predicted_sta']:.4f} against {r['paper_sta']:.4f})")
    return "; ".join(parts) + "."


def _sensitivity_lines(result: StudyResult) -> list[str]:
    from sensorless_ctrl.study.paper import CLAIMS

    rows = [r for r in result.sensitivity if r["claim"] in CLAIMS]
    out = [_row(["factor", "level", "path", "claim", "fraction", "95 % CI", "n"]), _row(["---"] * 7)]
    for r in rows:
        level = f"{r['level'] * 1e3:.3g} mrad" if r["factor"] == "band_rad" else f"{r['level']:g}"
        out.append(
            _row(
                [
                    r["factor"],
                    level,
                    r["path"],
                    r["claim"],
                    _pct(r["fraction"]),
                    f"{_pct(r['ci_low'])}-{_pct(r['ci_high'])}",
                    r["n"],
                ]
            )
        )
    med = [r for r in result.sensitivity if r["claim"] not in CLAIMS]
    if med:
        out += [
            "",
            "Steady-state accuracy (the differentiator's noise floor):",
            "",
            _row(["factor", "level", "path", "what", "value", "n"]),
            _row(["---"] * 6),
        ]
        for r in med:
            out.append(_row([r["factor"], f"{r['level']:g}", r["path"], r["claim"], f"{r['fraction']:.2e}", r["n"]]))
    return out


def _failure_lines(result: StudyResult) -> list[str]:
    f = result.failures
    out = [
        f"Runs of {f['duration_s']:g} s at the identified conditions (nominal draw), with one change each:",
        "",
        _row(["path", "variant", "outcome", "peak \\|e\\| after 3 s [rad]"]),
        _row(["---"] * 4),
    ]
    for v in f["variants"]:
        if v["diverged"]:
            outcome = f"diverged at {v['diverged_at_s']:.3f} s"
        elif v["error"]:
            outcome = f"failed: {v['error']}"
        else:
            outcome = "stable"
        peak = "" if v["peak_after_3s_rad"] is None else f"{v['peak_after_3s_rad']:.2e}"
        out.append(_row([v["path"], v["variant"], outcome, peak]))
    out.append("")
    for path in sorted({v["path"] for v in f["variants"]}):
        rows = [v for v in f["variants"] if v["path"] == path]
        base = next((v for v in rows if v["variant"] == "as identified"), None)
        if base is None:
            continue
        if base["diverged"]:
            others = [v for v in rows if v["variant"] != "as identified"]
            removers = [v["variant"] for v in others if not v["diverged"] and not v["error"]]
            keepers = [v["variant"] for v in others if v["diverged"]]
            out.append(
                f"- {path}: diverges at {base['diverged_at_s']:.3f} s as identified; "
                + (f"removed by: {', '.join(removers)}" if removers else "no single change removes it")
                + (f"; not removed by: {', '.join(keepers)}" if keepers else "")
                + "."
            )
        else:
            out.append(f"- {path}: stable as identified, for {f['duration_s']:g} s.")
    cells = f["map"]
    if cells:
        stable = sum(1 for c in cells if not c["diverged"])
        out += [
            "",
            f"Stability map (rose): {stable} of {len(cells)} cells of noise bound × L factor stay stable "
            "(figure stability_map).",
        ]
    return out


def study_summary(result: Any) -> str:
    """What ``bench`` and ``reproduce`` print: the identification, Table 4 with the ratio row, the verdicts."""
    lines: list[str] = []

    point = result.identification["identified"]
    fit = result.identification["fit"]["all"]
    lo, hi = point["noise_range_rad"]
    lines.append(
        f"identified (unit-free ratios, {fit['dof']} dof): noise bound {point['noise_rad']:.2g} rad "
        f"(95 % region {'0' if point['noise_range_includes_zero'] else f'{lo:.2g}'}-{hi:.2g}), offset scale "
        f"{point['offset_scale']:.2g} (region {point['offset_scale_range'][0]:.2g}-"
        f"{point['offset_scale_range'][1]:.2g})"
    )
    rose = result.absolute.get("rose", {})
    if "ratio" in rose:
        digits = int(result.spread.get("digits", 4))
        worst = 100 * result.spread.get("worst_rel_spread", 0.0)
        lines.append(
            f"Table 4 (rose; ours in the paper's units, x {rose['units_factor']:.3g}; {digits} digits, numerical "
            f"spread up to {worst:.2g} %)"
        )
        lines.append(f"{'row':<26}" + "".join(f"{'J' + str(j + 1):>9}" for j in range(5)))
        for name, values, fmt in (
            ("paper proposed", PAPER_TABLE4[STA], ".4f"),
            ("paper DO-CTC", PAPER_TABLE4[DO], ".4f"),
            ("ours proposed", rose["predicted_sta"], f".{digits}g"),
            ("ours DO-CTC", rose["fitted_do_ctc"], f".{digits}g"),
            ("ours proposed [rad·s]", rose["rows_rad_s"][STA]["mean"], f".{digits}g"),
            ("ours DO-CTC [rad·s]", rose["rows_rad_s"][DO]["mean"], f".{digits}g"),
            ("paper ratio", result.identification["paper_ratio"], ".3f"),
            ("our ratio", rose["ratio"], f".{min(digits, 3)}g"),
        ):
            lines.append(f"{name:<26}" + "".join(f"{format(v, fmt):>9}" for v in values))
    import textwrap

    for paragraph in reader_summary(result):
        lines += ["", *textwrap.wrap(paragraph.replace("**", ""), width=110)]
    stages = getattr(result, "stages", None)
    if stages:
        lines += [
            "",
            "where the time went (measured; bound = rollout time / workers):",
            *stage_lines(stages, markdown=False),
        ]
    return "\n".join(lines)


# ----------------------------------------------------------------- the actuator maps
def _holds_count(cell: dict[str, Any], path: str) -> tuple[int, int]:
    """(claims of the paper that hold, claims judged) on ``path`` in a cell."""
    from sensorless_ctrl.study.claims import PAPER_CLAIMS

    mine = [v for v in cell["verdicts"] if v["path"] == path and v["claim"] in PAPER_CLAIMS]
    return sum(1 for v in mine if v["verdict"] == "holds"), len(mine)


def _ratio_text(x: Any) -> str:
    return "-" if x is None else f"{x:.2g}"


def _actuator_lines(result: StudyResult) -> list[str]:
    a = result.actuators
    n = a["n_conditions"]
    paths = ", ".join(a["paths"])
    out = [
        f"At the identified conditions ({n} Monte Carlo conditions per cell and path, {paths}; {a['runs']} runs; "
        f"band {a['band_rad'] * 1e3:.3g} mrad). The drive map's torque loop is a first-order lag of bandwidth f "
        "(T_a = 1 / (2π f); 'ideal': none) after d samples of transport delay; the stiffness map's joints 1–4 are "
        f"Spong's flexible joints (damping ratio {a['damping_ratio']:g}, motor inertias "
        f"{', '.join(f'{b:g}' for b in a['motor_inertia_kgm2'])} kg·m², known to the laws; the wrist roll stays "
        "rigid), K = inf the rigid arm with the same motor inertias. Chattering: the tracking error's part above "
        f"{CHATTER_CUTOFF_HZ:g} Hz (√2 RMS, the RMS over joints, the median over runs; docs/actuators.md).",
        "",
        a["summary"],
        "",
    ]
    header = "| torque loop | delay [samples] | " + " | ".join(f"claims holding ({p})" for p in a["paths"])
    header += " | all claims together | chattering e: proposed / DO-CTC [µrad] | ratio | diverged (proposed, DO-CTC) |"
    out += [header, "|" + "---|" * (5 + len(a["paths"]))]
    for c in a["drive"]:
        counts = " | ".join("{} of {}".format(*_holds_count(c, p)) for p in a["paths"])
        together = [v for v in c["verdicts"] if v["claim"] == "all_paper_claims"]
        tog = "; ".join(f"{v['path']} {100 * v['fraction']:.0f} % ({v['verdict']})" for v in together) or "-"
        ch = c["chatter_e_rad"]
        amp = "{} / {}".format(
            "-" if ch["proposed"] is None else f"{1e6 * ch['proposed']:.3g}",
            "-" if ch["do_ctc"] is None else f"{1e6 * ch['do_ctc']:.3g}",
        )
        bw = "ideal" if c["bandwidth_hz"] == 0 else f"{c['bandwidth_hz']:g} Hz"
        div = f"{100 * c['diverged']['proposed']:.0f} %, {100 * c['diverged']['do_ctc']:.0f} %"
        out.append(f"| {bw} | {c['delay_samples']} | {counts} | {tog} | {amp} | {_ratio_text(ch['ratio'])} | {div} |")
    if a["flexible"]:
        out += ["", "| stiffness [N·m/rad] | " + " | ".join(f"claims holding ({p})" for p in a["paths"])]
        out[-1] += " | chattering e: proposed / DO-CTC [µrad] | ratio | diverged (proposed, DO-CTC) |"
        out.append("|" + "---|" * (4 + len(a["paths"])))
        for c in a["flexible"]:
            counts = " | ".join("{} of {}".format(*_holds_count(c, p)) for p in a["paths"])
            ch = c["chatter_e_rad"]
            amp = "{} / {}".format(
                "-" if ch["proposed"] is None else f"{1e6 * ch['proposed']:.3g}",
                "-" if ch["do_ctc"] is None else f"{1e6 * ch['do_ctc']:.3g}",
            )
            k = "inf (rigid)" if not np.isfinite(c["stiffness_nm_rad"]) else f"{c['stiffness_nm_rad']:g}"
            div = f"{100 * c['diverged']['proposed']:.0f} %, {100 * c['diverged']['do_ctc']:.0f} %"
            out.append(f"| {k} | {counts} | {amp} | {_ratio_text(ch['ratio'])} | {div} |")
    out += ["", "Every verdict, interval and chattering figure per cell is in actuators.json."]
    return out


def _actuator_figure(a: dict[str, Any]) -> Any:
    """The drive map (claims holding, chattering ratio) and the stiffness map, one column each."""
    import matplotlib.pyplot as plt

    bws, delays = a["bandwidths_hz"], a["delays_samples"]
    paths = a["paths"]
    fig, axes = plt.subplots(1, len(paths) + 2, figsize=(3.4 * (len(paths) + 2), 3.4), squeeze=False)
    labels = ["ideal" if b == 0 else f"{b:g}" for b in bws]
    for ax, path in zip(axes[0], paths):
        grid = np.full((len(delays), len(bws)), np.nan)
        for c in a["drive"]:
            held, judged = _holds_count(c, path)
            i, j = delays.index(c["delay_samples"]), bws.index(c["bandwidth_hz"])
            grid[i, j] = held / judged if judged else np.nan
            ax.text(j, i, f"{held}/{judged}", ha="center", va="center", fontsize=7)
        ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, origin="lower", aspect="auto")
        ax.set_xticks(range(len(bws)), labels, fontsize=7)
        ax.set_yticks(range(len(delays)), [str(d) for d in delays], fontsize=7)
        ax.set_xlabel("torque-loop bandwidth [Hz]", fontsize=7)
        ax.set_ylabel("transport delay [samples]", fontsize=7)
        ax.set_title(f"{path}: the paper's claims holding", fontsize=8)
    ax = axes[0][len(paths)]
    grid = np.full((len(delays), len(bws)), np.nan)
    for c in a["drive"]:
        r = c["chatter_e_rad"]["ratio"]
        i, j = delays.index(c["delay_samples"]), bws.index(c["bandwidth_hz"])
        if r is not None:
            grid[i, j] = np.log10(r)
            ax.text(j, i, f"{r:.2g}", ha="center", va="center", fontsize=7)
    lim = max(1.0, float(np.nanmax(np.abs(grid)))) if np.isfinite(grid).any() else 1.0
    im = ax.imshow(grid, cmap="coolwarm", vmin=-lim, vmax=lim, origin="lower", aspect="auto")
    fig.colorbar(im, ax=ax, label="log10 ratio")
    ax.set_xticks(range(len(bws)), labels, fontsize=7)
    ax.set_yticks(range(len(delays)), [str(d) for d in delays], fontsize=7)
    ax.set_xlabel("torque-loop bandwidth [Hz]", fontsize=7)
    ax.set_title("chattering of e: proposed / DO-CTC", fontsize=8)
    ax = axes[0][len(paths) + 1]
    flex = a.get("flexible", [])
    if flex:
        ks = [c["stiffness_nm_rad"] for c in flex]
        x = np.arange(len(ks))
        for lab, key, style in (("proposed", "proposed", "o-"), ("DO-CTC", "do_ctc", "s--")):
            y = [np.nan if c["chatter_e_rad"][key] is None else 1e6 * c["chatter_e_rad"][key] for c in flex]
            ax.plot(x, y, style, label=lab)
        ax.set_yscale("log")
        ax.set_xticks(x, ["rigid" if not np.isfinite(k) else f"{k:g}" for k in ks], fontsize=7)
        ax.set_xlabel("joint stiffness K [N·m/rad]", fontsize=7)
        ax.set_ylabel("chattering of e [µrad]", fontsize=7)
        for xi, c in zip(x, flex):
            held = sum(_holds_count(c, p)[0] for p in paths)
            judged = sum(_holds_count(c, p)[1] for p in paths)
            ax.annotate(f"{held}/{judged}", (xi, ax.get_ylim()[0]), fontsize=6, ha="center", va="bottom")
        ax.legend(fontsize=7)
        ax.set_title("flexible joints (claims holding at the bottom)", fontsize=8)
    fig.tight_layout()
    return fig
