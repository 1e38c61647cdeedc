"""Figures and the reproduction report of the paper benchmark."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sensorless_ctrl.errors import ResultFileError
from sensorless_ctrl.outputs import write_text_atomic
from sensorless_ctrl.paper import DO, PAPER_TABLE4, PATHS, STA
from sensorless_ctrl.runs import main_runs
from sensorless_ctrl.simulate import SimulationResult

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from sensorless_ctrl.runs import BenchRun

__all__ = ["PAPER_TABLE4", "claims", "write_figures", "write_report"]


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


def write_figures(runs: Sequence[BenchRun], out: Path) -> dict[str, str]:
    """Write the figures of the main runs into ``out/figures``; returns name → relative path."""
    from sensorless_ctrl import plots

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    written: dict[str, str] = {}

    def save(name: str, fig: Figure) -> None:
        plots.save_figure(fig, fig_dir / f"{name}.png")
        written[name] = f"figures/{name}.png"

    for path in PATHS:
        main = main_runs(runs, path)
        if not main:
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


def claims(runs: Sequence[BenchRun]) -> list[tuple[str, str, str]]:
    """The paper's claims (SPEC §8) with our numbers and a verdict: (claim, evidence, verdict)."""
    out = []
    for path in PATHS:
        main = main_runs(runs, path)
        if STA not in main or DO not in main:
            out.append((f"{path}: all claims", "a main run failed or is missing", "cannot be checked"))
            continue
        sta, do = main[STA].metrics, main[DO].metrics
        band = sta["band_rad"]
        t_sta = _worst(sta["convergence_time_s"])
        t_do = _worst(do["convergence_time_s"])
        duration = main[STA].case.scenario.spec.duration_s
        if duration < 2.5:
            verdict = "cannot be checked (run shorter than 2.5 s)"
        elif t_sta <= 1.25 and t_do > t_sta:
            verdict = "holds"
        else:
            verdict = "does not hold"
        out.append(
            (
                f"{path}: precise tracking after about 1.25 s with the proposed scheme, about 2 s with DO-CTC",
                f"time after which every joint's |e| stays below {band:g} rad: proposed {t_sta:.3f} s, "
                f"DO-CTC {t_do:.3f} s",
                verdict,
            )
        )
        lower = [j + 1 for j, (a, b) in enumerate(zip(sta["iae"], do["iae"])) if a < b]
        out.append(
            (
                f"{path}: lower IAE on four of five joints",
                f"the proposed scheme has the lower IAE on joints {lower or 'none'} "
                f"({len(lower)} of {len(sta['iae'])})",
                "holds" if len(lower) >= 4 else "does not hold",
            )
        )
        eq, ev = max(sta["rms_est_q_after"]), max(sta["rms_est_v_after"])
        noise = main[STA].case.scenario.spec.plant.noise.amplitude
        ok = eq <= 5 * max(noise, 1e-6) and ev < 0.1
        out.append(
            (
                f"{path}: the differentiator's estimation errors converge",
                f"after {sta['t_settle_s']:g} s, RMS position error ≤ {eq:.2e} rad (noise bound {noise:g} rad), "
                f"RMS velocity error ≤ {ev:.3g} rad/s, peak {max(sta['peak_est_v_after']):.3g} rad/s",
                "holds (to the noise level)" if ok else "does not hold",
            )
        )
        scenario = main[STA].case.scenario
        limits = np.asarray(main[STA].effort_limit_nm)
        saturates = "saturate" if scenario.spec.plant.saturate else "do not saturate"
        e_sta, e_do = sum(sta["effort"]), sum(do["effort"])
        p_sta, p_do = max(sta["peak_tau"]), max(do["peak_tau"])
        if e_sta < e_do and p_sta < p_do:
            verdict = "holds (lower effort and peak torque)"
        elif e_sta >= e_do and p_sta >= p_do:
            verdict = "does not hold (higher effort and peak torque)"
        else:
            verdict = "partly: " + (
                "lower peak torque, higher effort" if p_sta < p_do else "lower effort, higher peak torque"
            )
        out.append(
            (
                f"{path}: the proposed scheme needs lower gains than DO-CTC",
                "the gains have different units (a, b, c vs Kp, Kv) and cannot be compared directly; "
                f"by what they cost: control effort ∫τ² dt {e_sta:.4g} vs {e_do:.4g} N²m²s, "
                f"peak torque {p_sta:.3g} vs {p_do:.3g} N·m (the robot's effort limits are "
                f"{' '.join(f'{x:g}' for x in limits)} N·m; the scenarios {saturates})",
                verdict,
            )
        )
    return out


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


def write_report(
    runs: Sequence[BenchRun],
    out: Path,
    figures: dict[str, str],
    wall_s: float,
    notes: Sequence[str] = (),
    figures_skipped: bool = False,
) -> Path:
    """Write ``out/report.md``: Table 4 beside ours, the claims with verdicts, the figures.

    ``figures_skipped`` says the benchmark was asked for no figures (``--no-figures``).
    """
    from sensorless_ctrl.runs import iae_table

    lines = ["# Reproduction report: speed-sensorless super-twisting control of the Catalyst-5", ""]
    lines += [
        "Generated by `sensorless-ctrl bench`. IAE = ∫|e| dt in rad·s over the whole run, e = qd − q",
        "(true joint angles). The paper does not state the units of its Table 4 nor its initial offset,",
        "disturbance and noise levels; ours are in the scenario files (`benchmarks/scenarios/`).",
        "These runs use gentle paths, not the paper's geometry, and one set of conditions: the study that",
        "calibrates the unstated conditions and measures each claim over conditions is `sensorless-ctrl reproduce`.",
        "",
        "## Table 4 of the paper beside ours (IAE per joint)",
        "",
        "| source | path | controller | j1 | j2 | j3 | j4 | j5 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, values in PAPER_TABLE4.items():
        lines.append("| paper | rose | " + label + " | " + " | ".join(f"{v:.4f}" for v in values) + " |")
    for r in runs:
        if r.case.label in (STA, DO) and not r.error:
            lines.append(
                f"| ours | {r.case.path} | {r.case.label} | " + " | ".join(f"{v:.4f}" for v in r.metrics["iae"]) + " |"
            )
    lines += ["", "## The paper's claims", "", "| claim | our numbers | verdict |", "|---|---|---|"]
    for claim, evidence, verdict in claims(runs):
        cells = (c.replace("|", "\\|") for c in (claim, evidence))
        lines.append("| {} | {} | **{}** |".format(*cells, verdict))
    lines += ["", "## Every run", "", "```", iae_table(runs), "```", ""]
    lines += [
        "| path | controller | conv. time max [s] | RMS e after [rad] max | peak e after [rad] max | "
        "effort [N²m²s] | TV(τ) [N·m] | wall [s] | engine |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        if r.error:
            error = r.error.replace("|", "\\|")
            lines.append(f"| {r.case.path} | {r.case.label} | failed: {error} | | | | | | |")
            continue
        m = r.metrics
        lines.append(
            f"| {r.case.path} | {r.case.label} | {_worst(m['convergence_time_s']):.3f} | {max(m['rms_after']):.2e} | "
            f"{max(m['peak_after']):.2e} | {sum(m['effort']):.4g} | {sum(m['tv_tau']):.4g} | {r.wall_s:.1f} | "
            f"{r.engine or '-'} |"
        )
    lines += _notes(runs)
    if notes:
        lines += ["", *[f"- {note}" for note in notes]]
    lines += ["", f"Total wall time of the benchmark: {wall_s:.1f} s.", "", "## Figures", ""]
    if figures_skipped:
        lines += ["None: the benchmark was run without figures (`--no-figures`).", ""]
    elif not figures:
        lines += ["None: no run of the two main schemes finished, so there is nothing to draw.", ""]
    for name, rel in figures.items():
        lines += [f"### {name.replace('_', ' ')}", "", f"![{name}]({rel})", ""]
    return write_text_atomic(out / "report.md", "\n".join(lines))
