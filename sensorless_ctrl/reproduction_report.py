"""Outputs of the reproduction study: data files, figures and ``report.md``.

Every number and every cause the report states is read from the study's computed results
(:class:`~sensorless_ctrl.reproduction.StudyResult` and the per-run records); nothing is
written in advance.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.outputs import atomic_file, write_text_atomic

# The study's StudyResult and StudyConfig (sensorless_ctrl.reproduction) are passed in; they are
# typed Any here so that this module does not import the study that calls it.
StudyResult = Any
StudyConfig = Any

__all__ = ["PREDICTION_COLUMNS", "write_outputs"]

PREDICTION_COLUMNS = ("joint", "paper_do_ctc", "fitted_do_ctc", "paper_sta", "predicted_sta", "rel_error_sta")


def _write_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def _json(obj: Any) -> str:
    def default(x: Any) -> Any:
        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
        return str(x)

    return json.dumps(obj, indent=1, default=default, allow_nan=True)


def write_outputs(
    result: StudyResult,
    folder: Path,
    mc: Sequence[dict[str, Any]],
    sens: Sequence[dict[str, Any]],
    config: StudyConfig,
) -> None:
    """Write calibration.json, prediction.csv, verdicts.json, sensitivity.csv, failures.json, figures/, report.md."""
    _write_text(folder / "calibration.json", _json(result.calibration))
    with atomic_file(folder / "prediction.csv") as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(PREDICTION_COLUMNS)
        for row in result.prediction:
            w.writerow([row["joint"], *(f"{row[c]:.6g}" for c in PREDICTION_COLUMNS[1:])])
    _write_text(folder / "verdicts.json", _json(result.verdicts))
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
    _write_text(folder / "failures.json", _json(result.failures))
    _write_text(
        folder / "montecarlo.json", _json([{k: v for k, v in r.items() if not k.startswith("envelope")} for r in mc])
    )
    figures = _figures(result, folder / "figures", mc)
    _write_text(folder / "report.md", report_text(result, figures, config))


# ----------------------------------------------------------------- figures
def _figures(result: StudyResult, fig_dir: Path, mc: Sequence[dict[str, Any]]) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from sensorless_ctrl.paper import DO, PAPER_TABLE4, PATHS, STA
    from sensorless_ctrl.plots import save_figure

    fig_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, str] = {}

    def save(name: str, fig: Any) -> None:
        save_figure(fig, fig_dir / f"{name}.png")
        plt.close(fig)
        out[name] = f"figures/{name}.png"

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

    band_rows = [r for r in result.sensitivity if r["factor"] == "band_rad"]
    fig, axes = plt.subplots(1, len(PATHS), figsize=(9, 3.4), squeeze=False)
    for ax, path in zip(axes[0], PATHS):
        for claim in sorted({r["claim"] for r in band_rows}):
            rows = sorted((r for r in band_rows if r["path"] == path and r["claim"] == claim), key=lambda r: r["level"])
            x = np.array([r["level"] * 1e3 for r in rows])
            y = np.array([r["fraction"] for r in rows])
            err = np.array([[r["fraction"] - r["ci_low"] for r in rows], [r["ci_high"] - r["fraction"] for r in rows]])
            ax.errorbar(x, y, yerr=np.clip(err, 0.0, None), marker="o", ms=3, capsize=2, label=claim)
        ax.axvline(cal["band_rad"] * 1e3, color="k", lw=0.8, ls=":")
        ax.set_xlabel("convergence band [mrad] (dotted: calibrated)")
        ax.set_ylabel("fraction of runs")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(path)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    save("verdict_vs_band", fig)

    ok = [r for r in mc if r["metrics"] is not None]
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
            ax.set_xlabel(factor + (" [rad]" if factor == "noise_amplitude" else " (× calibrated offsets)"))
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


def report_text(result: StudyResult, figures: dict[str, str], config: StudyConfig) -> str:
    """The report's Markdown; every number in it comes from ``result``."""
    from sensorless_ctrl.paper import CLAIMS

    cal = result.calibration
    best_name = cal["best"]
    best = cal["hypotheses"][best_name]
    lines = [
        "# Reproduction study: the paper's geometry, its unstated conditions calibrated, verdicts over conditions",
        "",
        f"Generated by `sensorless-ctrl reproduce`{' --quick' if config.quick else ''} in {result.wall_s:.1f} s "
        f"({result.counts.get('monte_carlo_runs', 0)} Monte Carlo runs, {result.counts.get('sensitivity_runs', 0)} "
        "sensitivity runs). Method and limits: docs/reproduction.md.",
        "",
        "## 1. Calibration on the baseline (DO-CTC, rose)",
        "",
        "Per-joint initial offsets fitted to the paper's DO-CTC row under each reading of the units and the start; "
        "offsets are bounded by the joint limits (minus the IK margin).",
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
    band = cal["band_rad"]
    lines += [
        "",
        f"Best-supported reading (lowest RMS relative error on the DO-CTC row): **{best_name}**. "
        f'The band inside which the fitted DO-CTC stays from 2 s on, the paper\'s "about 2 s": '
        f"**{band * 1e3:.3g} mrad**, used as the convergence band of the verdicts.",
        "",
        "## 2. Prediction of the proposed scheme's Table 4 row",
        "",
        _row(["joint", "paper DO-CTC", "fitted DO-CTC", "paper proposed", "predicted proposed", "relative error"]),
        _row(["---"] * 6),
    ]
    for r in result.prediction:
        lines.append(
            _row(
                [
                    f"J{r['joint']}",
                    f"{r['paper_do_ctc']:.4f}",
                    f"{r['fitted_do_ctc']:.4f}",
                    f"{r['paper_sta']:.4f}",
                    f"{r['predicted_sta']:.4f}",
                    f"{100 * r['rel_error_sta']:+.0f} %",
                ]
            )
        )
    worst = [r for r in result.prediction if abs(r["rel_error_sta"]) > 0.5]
    fit_bad = [j + 1 for j, e in enumerate(best["rel_error"]) if abs(e) > 0.1]
    lines += [""]
    if fit_bad:
        errors = ", ".join(f"{100 * best['rel_error'][j - 1]:+.0f} %" for j in fit_bad)
        lines.append(
            f"- The calibration itself does not reproduce DO-CTC on joint(s) {', '.join(map(str, fit_bad))} to 10 % "
            f"(relative errors {errors}): " + _why_fit_fails(best, fit_bad)
        )
    if worst:
        lines.append(
            "- The prediction misses by more than 50 % on joint(s) "
            + ", ".join(f"J{r['joint']} ({100 * r['rel_error_sta']:+.0f} %)" for r in worst)
            + ". "
            + _why_prediction_fails(result, worst)
        )
    else:
        lines.append("- The prediction is within 50 % of the paper on every joint.")
    lines += ["", "## 3. The paper's claims, over the conditions it leaves open", ""]
    lines += [
        f"Each verdict is the fraction of Monte Carlo conditions in which the claim holds, with a Wilson 95 % "
        f"interval: {config.n_monte_carlo} conditions per path, each run by both controllers (noise seed; link-mass "
        "factors within ±10 %, drawn per condition; offsets 0.5-1.5 × the "
        "calibrated ones; disturbances 0-2 × the scenario's; payload step at 1-3 s). Convergence: inside "
        f"{band * 1e3:.3g} mrad.",
        "",
        _row(["path", "claim", "verdict", "fraction", "95 % CI", "n"]),
        _row(["---"] * 6),
    ]
    for v in result.verdicts:
        lines.append(
            _row(
                [
                    v["path"],
                    CLAIMS[v["claim"]],
                    f"**{v['verdict']}**",
                    _pct(v["fraction"]),
                    f"{_pct(v['ci_low'])}-{_pct(v['ci_high'])}",
                    v["n"],
                ]
            )
        )
    lines += ["", "## 4. Sensitivity", ""]
    lines += _sensitivity_lines(result)
    lines += ["", "## 5. Failure analysis: DO-CTC on the differentiator", ""]
    lines += _failure_lines(result)
    lines += ["", "## Figures", ""]
    for name, rel in figures.items():
        lines += [f"### {name.replace('_', ' ')}", "", f"![{name}]({rel})", ""]
    return "\n".join(lines) + "\n"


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
    from sensorless_ctrl.paper import CLAIMS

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
        f"Runs of {f['duration_s']:g} s under the calibrated conditions (nominal draw), with one change each:",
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
        base = next((v for v in rows if v["variant"] == "as calibrated"), None)
        if base is None:
            continue
        if base["diverged"]:
            others = [v for v in rows if v["variant"] != "as calibrated"]
            removers = [v["variant"] for v in others if not v["diverged"] and not v["error"]]
            keepers = [v["variant"] for v in others if v["diverged"]]
            out.append(
                f"- {path}: diverges at {base['diverged_at_s']:.3f} s as calibrated; "
                + (f"removed by: {', '.join(removers)}" if removers else "no single change removes it")
                + (f"; not removed by: {', '.join(keepers)}" if keepers else "")
                + "."
            )
        else:
            out.append(f"- {path}: stable as calibrated, for {f['duration_s']:g} s.")
    cells = f["map"]
    if cells:
        stable = sum(1 for c in cells if not c["diverged"])
        out += [
            "",
            f"Stability map (rose): {stable} of {len(cells)} cells of noise bound × L factor stay stable "
            "(figure stability_map).",
        ]
    return out
