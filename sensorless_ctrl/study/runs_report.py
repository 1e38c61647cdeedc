"""Figures of the benchmark's runs and their part of the reproduction report."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sensorless_ctrl.errors import ResultFileError
from sensorless_ctrl.simulate import SimulationResult
from sensorless_ctrl.study.paper import DO, PATHS, STA
from sensorless_ctrl.study.runs import main_runs

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from sensorless_ctrl.study.runs import BenchRun

__all__ = ["bench_sections", "write_figures"]


def _tool_path(result: SimulationResult, every_s: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The tool's stored positions (reference, tracked) every ``every_s`` seconds.

    Raises:
        ResultFileError: The result was stored without its tool path (see ``with_tool_path``).
    """
    if result.tool_xyz is None or result.tool_xyz_ref is None:
        raise ResultFileError(
            f"the run {result.meta.label or result.meta.scenario!r} was stored without its tool path: run it again"
        )
    t = result.t_s
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    step = max(1, round(every_s / dt))
    return result.tool_xyz_ref[::step], result.tool_xyz[::step]


def write_figures(runs: Sequence[BenchRun], out: Path, workers: int | None = None) -> dict[str, str]:
    """Write the figures of the main runs into ``out/figures``; returns name → relative path.

    One path's figures per process, on up to ``workers`` processes (default every core).
    """
    from sensorless_ctrl import plots

    return plots.draw_in_parallel(_path_figures, (list(runs), out), [(p,) for p in PATHS], workers)


def _path_figures(runs: Sequence[BenchRun], out: Path, only: Sequence[str] | None = None) -> dict[str, str]:
    """The figures of the paths in ``only`` (default all); the circle's include the payload and disturbance."""
    from sensorless_ctrl import plots

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    written: dict[str, str] = {}

    def save(name: str, fig: Figure) -> None:
        plots.save_figure(fig, fig_dir / f"{name}.png")
        written[name] = f"figures/{name}.png"

    for path in PATHS:
        main = main_runs(runs, path)
        if not main or (only is not None and path not in only):
            continue
        results = []
        for label in (STA, DO):
            if label in main:
                results.append(SimulationResult.load(main[label].data_file).with_meta(label=label))
        first = results[0]
        ref_xyz = _tool_path(first)[0]  # the reference's own joint angles, through FK when it ran
        tracked = [(r.meta.label, _tool_path(r)[1]) for r in results]
        save(f"{path}_tool_path", plots.plot_tool_path(ref_xyz, tracked, f"{path}: tool path, reference and tracked"))
        save(f"{path}_joints", plots.plot_joints(results, f"{path}: joint angles and references"))
        save(f"{path}_errors", plots.plot_joint_errors(results, f"{path}: joint tracking errors"))
        save(
            f"{path}_errors_after_1s",
            plots.plot_joint_errors(results, f"{path}: joint tracking errors after 1 s", t_from_s=1.0),
        )
        save(f"{path}_torques", plots.plot_torques(results, f"{path}: joint torques"))
        for res in results:
            if res.meta["label"] == STA:
                save(f"{path}_estimation", plots.plot_estimation_errors(res, f"{path}: Levant differentiator errors"))
        if path == "circle":
            save("payload", plots.plot_payload(first))
            save("disturbance", plots.plot_disturbance(first))
    return written


def _worst(values: Sequence[float | None]) -> float:
    vals = [np.inf if v is None else float(v) for v in values]
    return max(vals)


def _notes(runs: Sequence[BenchRun]) -> list[str]:
    """Failed runs with their reasons, and the sensitivity rows of ``--all``."""
    out: list[str] = []
    failed = [r for r in runs if r.error]
    if failed:
        out += ["", "## Runs that failed", ""]
        for r in failed:
            out.append(f"- {r.case.path}, {r.case.label}: {r.error}.")
        out += [
            "",
            "Which conditions cause or remove a divergence is measured by `sensorless-ctrl reproduce` "
            "(its failure analysis runs the variants).",
        ]
    by = {(r.case.path, r.case.label): r for r in runs if not r.error}
    variants = (
        ("do_ctc(wo=10)+velocity_sensor", "DO-CTC, observer bandwidth ωo = 10 rad/s"),
        ("do_ctc+velocity_sensor", "DO-CTC, ωo = 50 rad/s (default)"),
        ("do_ctc(wo=250)+velocity_sensor", "DO-CTC, ωo = 250 rad/s"),
        ("do_ctc+velocity_sensor@Ts=1ms", "DO-CTC, Ts = 1 ms"),
        ("super_twisting+levant", "super-twisting, Ts = 0.1 ms"),
        ("super_twisting+levant@Ts=1ms", "super-twisting, Ts = 1 ms"),
    )
    if any("@" in label or "(wo=" in label for _, label in by):
        out += [
            "",
            "## Sensitivity: DO-CTC's observer gain and the sample time",
            "",
            "| path | variant | Σ IAE [rad·s] | peak e after t_settle [rad] | effort [N²m²s] |",
            "|---|---|---|---|---|",
        ]
        for path in PATHS:
            for label, what in variants:
                found = by.get((path, label))
                if found is not None:
                    m = found.metrics
                    out.append(
                        f"| {path} | {what} | {sum(m['iae']):.4f} | {max(m['peak_after']):.2e} | "
                        f"{sum(m['effort']):.4g} |"
                    )
    fallbacks = [r for r in runs if r.engine_note]
    if fallbacks:
        out += ["", "## Runs on the Python engine instead of the compiled one", ""]
        out += [f"- {r.case.path}, {r.case.label}: {r.engine_note}." for r in fallbacks]
    constant = _constant_references(runs)
    if constant:
        out += ["", "## Notes", ""]
        for path, joints in constant.items():
            out.append(
                f"- {path}: the reference of joint(s) {', '.join(map(str, joints))} is constant over the run "
                "(peak-to-peak below 1e-9 rad), so their IAE measures only the removal of the initial offset."
            )
    return out


def _constant_references(runs: Sequence[BenchRun]) -> dict[str, list[int]]:
    """Per path, the joints whose reference does not move in the run (read from the saved data)."""
    out = {}
    for path in PATHS:
        main = main_runs(runs, path)
        if not main:
            continue
        run = next(iter(main.values()))
        res = SimulationResult.load(run.data_file)
        ptp = np.ptp(res.qd, axis=0) if res.qd.shape[1] == res.dqd.shape[1] else np.abs(res.dqd).max(axis=0)
        joints = [j + 1 for j, x in enumerate(ptp) if x < 1e-9]
        if joints:
            out[path] = joints
    return out


def bench_sections(
    runs: Sequence[BenchRun], study: Any, notes: Sequence[str] = (), figures_skipped: bool = False
) -> list[str]:
    """The benchmark's part of the study's report: its runs, which state no verdict."""
    from sensorless_ctrl.study.runs import iae_table

    point = study.identification["identified"]
    u = study.absolute.get("rose", {}).get("units_factor")
    lines = [
        "## The benchmark's runs at the identified conditions",
        "",
        f"One run per path and scheme on the paper's geometry at the identified conditions (noise bound "
        f"{point['noise_rad']:.2g} rad, offsets {point['offset_scale']:.2g} × the calibrated ones, the scenario's link "
        f"masses, disturbances and noise seed), {runs[0].case.scenario.spec.duration_s if runs else 0:g} s each, "
        "with histories in runs/, figures and animations. They are there to look at: one condition states no verdict, "
        "so every verdict in this report is the study's, taken over conditions.",
        "",
        "| path | controller | J1 | J2 | J3 | J4 | J5 |" + (f" in the paper's units (× {u:.3g}) |" if u else ""),
        "|---|---|---|---|---|---|---|" + ("---|" if u else ""),
    ]
    for r in runs:
        if r.case.label in (STA, DO) and not r.error:
            cells = " | ".join(f"{v:.4g}" for v in r.metrics["iae"])
            paper = (" | " + " ".join(f"{u * v:.4g}" for v in r.metrics["iae"])) if u else ""
            lines.append(f"| {r.case.path} | {r.case.label} | {cells}{paper} |")
    lines += ["", "IAE in rad·s. Every run:", "", "```", iae_table(runs), "```", ""]
    lines += [
        "| path | controller | conv. time max [s] | RMS e after [rad] max | peak e after [rad] max | "
        "tool IAE [mm·s] | tool RMS after [mm] | tool peak after [mm] | "
        "effort [N²m²s] | TV(τ) [N·m] | wall [s] | engine |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        if r.error:
            error = r.error.replace("|", "\\|")
            lines.append(f"| {r.case.path} | {r.case.label} | failed: {error} | | | | | | | | | |")
            continue
        m = r.metrics
        tool = " | ".join(
            "-" if m.get(k) is None else f"{m[k]:.3g}"
            for k in ("tool_iae_mm_s", "tool_rms_after_mm", "tool_peak_after_mm")
        )
        lines.append(
            f"| {r.case.path} | {r.case.label} | {_worst(m['convergence_time_s']):.3f} | {max(m['rms_after']):.2e} | "
            f"{max(m['peak_after']):.2e} | {tool} | {sum(m['effort']):.4g} | {sum(m['tv_tau']):.4g} | "
            f"{r.wall_s:.1f} | {r.engine or '-'} |"
        )
    ratios = []
    for path in PATHS:
        pair = {r.case.label: r.metrics for r in runs if r.case.path == path and not r.error and r.metrics}
        if STA in pair and DO in pair and sum(pair[DO]["tv_tau"]) > 0 and sum(pair[DO]["effort"]) > 0:
            tv = sum(pair[STA]["tv_tau"]) / sum(pair[DO]["tv_tau"])
            effort = sum(pair[STA]["effort"]) / sum(pair[DO]["effort"])
            ratios.append(f"{path}: TV(τ) {tv:.2g}×, effort {effort:.2g}×")
    if ratios:
        lines += [
            "",
            "TV(τ) = Σ|τ(k+1) − τ(k)| summed over joints counts how much the torque moves, which the effort ∫τ² dt "
            f"averages out; the proposed scheme's against DO-CTC's in these runs: {'; '.join(ratios)} (over the "
            "Monte Carlo, in the summary).",
        ]
    limited = next((r for r in runs if r.effort_limit_nm), None)
    if limited is not None:
        saturates = "saturate" if limited.case.scenario.spec.plant.saturate else "do not saturate"
        peaks = "; ".join(
            f"{r.case.path} {r.case.label} {max(r.metrics['peak_tau']):.3g}" for r in runs if not r.error and r.metrics
        )
        lines += [
            "",
            f"Peak torque [N·m]: {peaks}. The robot's effort limits are "
            f"{' '.join(f'{x:g}' for x in limited.effort_limit_nm)} N·m; the scenarios {saturates}.",
        ]
    lines += _notes(runs)
    if notes:
        lines += ["", *[f"- {note}" for note in notes]]
    if figures_skipped:
        lines += ["", "The benchmark was run without figures (`--no-figures`)."]
    elif not main_runs(runs, PATHS[0]) and not main_runs(runs, PATHS[1]):
        lines += ["", "No run of the two main schemes finished, so there are no figures of the runs."]
    return lines
