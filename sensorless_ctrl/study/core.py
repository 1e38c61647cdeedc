"""The reproduction study: calibrate and identify the paper's unstated conditions, then test its claims.

The paper (SPEC §8–9) does not state its initial state, disturbance amplitudes, noise level or
the units of its Table 4. The study treats them as unknowns:

1. **Calibration** (:mod:`.calibration`): the initial offsets are fitted to the paper's DO-CTC
   row under each reading of the units and of the start; the proposed scheme's row is predicted.
2. **Identification** (:mod:`.identification`): the position-noise bound and a scale on those
   offsets are fitted to the paper's per-joint ratios IAE_proposed / IAE_DO-CTC, which do not
   depend on the units; the units factor is then re-fitted on the DO-CTC row at the identified
   conditions and the proposed row predicted in absolute terms.
3. **Verdicts over conditions** (:mod:`.claims`): each claim on a Monte Carlo that draws the noise
   bound and the offset scale from the identified region (and, separately, from a broad prior),
   with the seeds, link masses (±10 %), disturbance amplitude and payload timing; a verdict is a
   fraction of conditions with a Wilson interval.
4. **Where the claims hold**: a map over noise bound × convergence band, each convergence claim as
   a curve against the band, and the summary sentence computed from the map.
5. **Numerical spread** of the reported figures under 1e-15 rad perturbations of the start, from
   which the report prints only the stable digits; **sensitivity** to the offset scale; **failure
   analysis** of DO-CTC on the differentiator.
6. **On a real actuator** (:mod:`.actuators`): the claims, the chattering of both schemes and
   divergence over a torque loop's bandwidth × transport delay, and over joint stiffness.

Every number the report states is computed here and stored in the output folder. The runs go
through the batched compiled engine (:mod:`.runner`), 8 runs per rollout.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._workers import interruptible, signal_of, worker_count
from sensorless_ctrl.cluster import check_scheduler
from sensorless_ctrl.errors import Interrupted
from sensorless_ctrl.outputs import ResumableFolder, checkpoint, remove_partial_files, write_text_atomic
from sensorless_ctrl.progress import Progress, reporter
from sensorless_ctrl.study.actuators import actuator_cases, actuator_maps
from sensorless_ctrl.study.calibration import HYPOTHESES, calibrate, predict, prediction_cases
from sensorless_ctrl.study.claims import paired, verdict_of, verdicts
from sensorless_ctrl.study.config import (
    StudyConfig,
    draw_conditions,
    noise_of,
    pairs,
)
from sensorless_ctrl.study.estimates import (
    absolute_prediction,
    identification_cases,
    identified_cases,
    identify,
    numerical_spread,
    spread_cases,
)
from sensorless_ctrl.study.paper import CLAIMS, DO, PAPER_TABLE4, PATHS, STA
from sensorless_ctrl.study.region import band_curves, region_cases, region_map
from sensorless_ctrl.study.runner import BANDS_RAD, Runner, base_scenario, unrun_stage
from sensorless_ctrl.study.sensitivity import failure_analysis, failure_cases, offset_sensitivity

__all__ = [
    "CLAIMS",
    "HYPOTHESES",
    "PAPER_TABLE4",
    "StudyConfig",
    "StudyResult",
    "base_scenario",
    "run_study",
    "verdict_of",
]


# ------------------------------------------------------------ the study
@dataclass
class StudyResult:
    """What the study computed (also written to the output folder)."""

    out_dir: Path
    calibration: dict[str, Any]
    prediction: list[dict[str, Any]]
    verdicts: list[dict[str, Any]]
    sensitivity: list[dict[str, Any]]
    failures: dict[str, Any]
    wall_s: float
    counts: dict[str, int] = field(default_factory=dict)
    identification: dict[str, Any] = field(default_factory=dict)
    absolute: dict[str, Any] = field(default_factory=dict)
    spread: dict[str, Any] = field(default_factory=dict)
    prior_verdicts: list[dict[str, Any]] = field(default_factory=list)
    region: dict[str, Any] = field(default_factory=dict)
    curves: list[dict[str, Any]] = field(default_factory=list)
    band_rad: float = 0.0
    conditions: dict[str, Any] = field(default_factory=dict)
    command: str = "sensorless-ctrl reproduce"
    config: Any = None
    #: Report sections and figures added by the benchmark (its runs with histories).
    sections: list[str] = field(default_factory=list)
    figures: dict[str, str] = field(default_factory=dict)
    #: The paper's claims on a real actuator (:func:`~sensorless_ctrl.study.actuators.actuator_maps`).
    actuators: dict[str, Any] = field(default_factory=dict)
    #: Per path, the proposed scheme's torque against DO-CTC's over the Monte Carlo pairs (:func:`torque_ratios`).
    torque: dict[str, Any] = field(default_factory=dict)
    #: Where the time went, stage by stage, as measured (:meth:`~sensorless_ctrl.study.runner.Runner.stage_table`).
    stages: list[dict[str, Any]] = field(default_factory=list)

    def _repr_html_(self) -> str:
        """The verdicts over the identified conditions as a table, each claim in words (Jupyter shows it)."""
        from html import escape

        head = "<tr><th>claim</th><th>path</th><th>verdict</th><th>share of runs [95 % interval]</th><th>runs</th></tr>"
        rows = [head]
        for v in self.verdicts:
            share = f"{v['fraction']:.2f} [{v['ci_low']:.2f}, {v['ci_high']:.2f}]"
            cells = [str(v.get("statement", "")), str(v.get("path", "")), str(v.get("verdict", "")), share]
            tds = "".join(f"<td>{escape(c, quote=False)}</td>" for c in cells)
            rows.append(f"<tr>{tds}<td>{v.get('n', '')}</td></tr>")
        where = escape(str(self.out_dir))
        return f"<p>{escape(self.command)}: {self.wall_s:.0f} s; outputs in {where}</p><table>{''.join(rows)}</table>"


def torque_ratios(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The proposed scheme's torque against DO-CTC's, per path, over the complete condition pairs of ``records``.

    The median (and quartiles) of the proposed scheme's effort ∫τ² dt and total variation of τ, both summed over
    joints, divided by DO-CTC's; and each scheme's median torque chattering above the chattering cutoff
    (amplitude, RMS over joints, and frequency).
    """
    out: dict[str, Any] = {}

    def spread(v: list[float]) -> dict[str, Any]:
        return {"median": float(np.median(v)), "quartiles": [float(np.percentile(v, q)) for q in (25, 75)], "n": len(v)}

    for path in PATHS:
        ratios: dict[str, list[float]] = {"effort": [], "tv_tau": []}
        chatter: dict[str, dict[str, list[float]]] = {STA: {"nm": [], "hz": []}, DO: {"nm": [], "hz": []}}
        for (p, _), pair in sorted(paired(records).items()):
            sta, do = pair.get(STA), pair.get(DO)
            if p != path or not sta or not do or not sta["metrics"] or not do["metrics"]:
                continue
            for key, values in ratios.items():
                den = float(np.sum(do["metrics"][key]))
                if den > 0:
                    values.append(float(np.sum(sta["metrics"][key])) / den)
            for label, rec in ((STA, sta), (DO, do)):
                m = rec["metrics"]
                if m.get("chatter_tau_nm") is not None and m.get("chatter_hz") is not None:
                    chatter[label]["nm"].append(float(np.sqrt(np.mean(np.square(m["chatter_tau_nm"])))))
                    chatter[label]["hz"].append(float(np.median(m["chatter_hz"])))
        if ratios["tv_tau"] and ratios["effort"]:
            entry: dict[str, Any] = {key: spread(v) for key, v in ratios.items()}
            if chatter[STA]["nm"] and chatter[DO]["nm"]:
                entry["chatter"] = {
                    label: {"tau_nm": float(np.median(c["nm"])), "hz": float(np.median(c["hz"]))}
                    for label, c in chatter.items()
                }
            out[path] = entry
    return out


def run_study(
    out_dir: str | Path,
    config: StudyConfig | None = None,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = False,
    progress: Progress | None = None,
    extra: Callable[[Path, StudyResult], None] | None = None,
    command: str = "sensorless-ctrl reproduce",
    figures: bool = True,
    scheduler: str | None = None,
) -> StudyResult:
    """Run the whole study into ``out_dir`` (see the module docstring).

    The runs are kept in ``.NAME.partial`` beside ``out_dir`` as they finish; an interrupted study
    started again with the same configuration resumes from them, and the folder is moved into
    place once the report is written. Progress goes to ``progress(fraction, detail)``, or to a
    bar on stderr with ``show_progress``. With ``scheduler`` (a Dask scheduler's address) the runs go
    to that cluster instead of ``workers`` local processes, with the same records; the figures are
    still drawn here. ``extra(folder, result)``, if given, runs after the
    study inside the same folder before it is committed (the benchmark adds its runs, figures
    and report there).

    Raises:
        InvalidParameterError: ``out_dir`` exists and ``force`` is false, ``workers`` < 1, no Dask
            scheduler answers at ``scheduler``, or the configuration does not make a study.
    """
    config = (config or StudyConfig()).validated()
    out_dir = Path(out_dir)
    worker_count(workers, 1)
    workers = (os.cpu_count() or 1) if workers is None else workers
    if scheduler:
        check_scheduler(scheduler)  # before anything is written
    start = time.perf_counter()
    stamp = json.dumps(asdict(config), sort_keys=True)
    folder = ResumableFolder(out_dir, force, name="out_dir", own=lambda d: _own_output(d, stamp))
    with interruptible(), folder:
        work = folder.path
        try:
            if not (work / "config.json").is_file() or (work / "config.json").read_text() != stamp:
                shutil.rmtree(work / "records", ignore_errors=True)  # another configuration's runs
            write_text_atomic(work / "config.json", stamp)
            checkpoint("started")
            bar = reporter("stage", progress, show_progress)
            result = _study(work, out_dir, config, workers, bar, start, extra, command, figures, scheduler)
            checkpoint("outputs-written")
            folder.commit()
        except KeyboardInterrupt as exc:
            raise Interrupted(signal_of(exc), _kept(folder, out_dir)) from None
    return result


def _own_output(folder: Path, stamp: str) -> str:
    """Why ``folder`` is the finished output of a study of this configuration ("" if it is not)."""
    try:
        same = (folder / "config.json").read_text() == stamp and (folder / "report.md").is_file()
    except OSError:
        return ""
    return "it is the finished output of this same study (the same configuration), complete" if same else ""


def _kept(folder: ResumableFolder, out_dir: Path) -> str:
    """What an interrupted study kept, and how to go on; removes a staging folder that holds no run."""
    if folder.committed:
        return f"its output {out_dir} was complete before the signal arrived: nothing to resume"
    remove_partial_files(folder.path)  # a killed worker's half-written file (the workers are stopped)
    # The study's records, and the benchmark's own runs when it is a benchmark (runs/*.json)
    n = sum(len(list((folder.path / sub).glob("*.json"))) for sub in ("records", "runs"))
    if n == 0:
        folder.discard()
        return "no run had finished, so nothing was kept"
    return f"kept {n} finished runs in {folder.path}; the same command again resumes from them"


STAGES = (
    "calibration",
    "prediction",
    "identification",
    "identified",
    "numerical spread",
    "monte carlo",
    "prior",
    "region map",
    "sensitivity",
    "failures",
    "actuator maps",
)


def _study(
    work: Path,
    out_dir: Path,
    config: StudyConfig,
    workers: int,
    bar: Any,
    start: float,
    extra: Callable[[Path, StudyResult], None] | None,
    command: str,
    figures: bool,
    scheduler: str | None = None,
) -> StudyResult:
    def progress(stage: str, fraction: float) -> None:
        i = STAGES.index(stage)
        bar.update(min(1.0, (i + fraction) / (len(STAGES) + (1 if extra else 0))), stage)

    base_noise = base_scenario("rose", STA).spec.plant.noise.amplitude
    with Runner(work, workers, progress, scheduler) as runner:
        calibration = calibrate(runner, config)
        # The stages that need only what is known so far are started together (see Runner.submit):
        # the workers go from one stage's runs to the next while the study analyses the first.
        runner.submit(
            {
                "prediction": prediction_cases(calibration, config),
                "identification": identification_cases(calibration, config),
            }
        )
        prediction = predict(runner, calibration, config)
        ident = identify(runner, calibration, config)
        point = ident["identified"]
        noise_range = tuple(point["noise_range_rad"])
        scale_range = tuple(point["offset_scale_range"])
        prior_range = (min(config.id_scales), max(config.id_scales))
        mc_cases = pairs(
            "montecarlo",
            draw_conditions(config, config.n_monte_carlo, 11, noise_range, scale_range),
            calibration,
            config.duration_s,
        )
        prior_cases = pairs(
            "prior",
            draw_conditions(config, config.n_prior, 13, config.prior_noise, prior_range),
            calibration,
            config.duration_s,
        )
        sens_cases = []
        conds = draw_conditions(config, config.n_sensitivity, 23, noise_range, scale_range)
        for level in config.offset_scales:
            cs = [{**c, "offset_scale": float(level * point["offset_scale"])} for c in conds]
            sens_cases += pairs(f"sensitivity:offset_scale={level:g}", cs, calibration, config.duration_s)
        runner.submit(
            {
                "identified": identified_cases(calibration, ident, config),
                "numerical spread": spread_cases(calibration, ident, config),
                "monte carlo": mc_cases,
                "prior": prior_cases,
                "region map": region_cases(calibration, ident, config),
                "sensitivity": sens_cases,
                "failures": failure_cases(calibration, point, config),
                "actuator maps": actuator_cases(calibration, ident, config)[0],
            }
        )
        absolute = absolute_prediction(runner, calibration, ident, config)
        spread = numerical_spread(runner, calibration, ident, config)
        # The band DO-CTC holds from 2 s on at the identified conditions (its "about 2 s"); runs that
        # end before 2 s have none, and their convergence claims are not judged (claims.MIN_TIMED_S).
        band = float(absolute["rose"].get("band_rad") or calibration["band_rad"] or BANDS_RAD[-1])
        mc = runner.run("monte carlo", mc_cases)
        how = (
            "Monte Carlo over the identified region (noise bound log-uniform in "
            f"{noise_range[0]:.2g}–{noise_range[1]:.2g} rad, "
            f"offset scale log-uniform in {scale_range[0]:.2g}–{scale_range[1]:.2g}), seeds, link masses, disturbance "
            f"amplitude and payload timing; Wilson 95 % interval; band {band * 1e3:.3g} mrad"
        )
        verdict_list = verdicts(mc, band, noise_of(base_noise), how, together=True)
        prior = runner.run("prior", prior_cases)
        prior_how = (
            "Monte Carlo over a broad prior (noise bound log-uniform in "
            f"{config.prior_noise[0]:g}–{config.prior_noise[1]:g} rad, "
            f"offset scale log-uniform in {prior_range[0]:g}–{prior_range[1]:g}); band {band * 1e3:.3g} mrad"
        )
        prior_verdicts = verdicts(prior, band, noise_of(base_noise), prior_how, together=True)
        region = region_map(runner, calibration, ident, config, base_noise)
        curves = band_curves(mc, base_noise, np.geomspace(3e-4, 1e-2, 23))
        sens_records = runner.run("sensitivity", sens_cases)
        sensitivity = offset_sensitivity(mc, sens_records, band, base_noise)
        failures = failure_analysis(runner, calibration, point, config)
        actuators = actuator_maps(runner, calibration, ident, config, band, base_noise)
    result = StudyResult(
        out_dir,
        calibration,
        prediction,
        verdict_list,
        sensitivity,
        failures,
        0.0,
        identification=ident,
        absolute=absolute,
        spread=spread,
        prior_verdicts=prior_verdicts,
        region=region,
        curves=curves,
        band_rad=band,
        conditions={
            "identified": how,
            "prior": prior_how,
            "ranges": {
                "identified": {"noise_rad": list(noise_range), "offset_scale": list(scale_range)},
                "prior": {"noise_rad": list(config.prior_noise), "offset_scale": list(prior_range)},
            },
        },
        command=command + (" --quick" if config.quick and command.endswith("reproduce") else ""),
        config=config,
        actuators=actuators,
        torque=torque_ratios(mc),
        stages=runner.stage_table(),
    )
    result.counts = {
        "monte_carlo_runs": len(mc),
        "prior_runs": len(prior),
        "identification_runs": config.id_seeds * 2 * len(config.id_noise) * len(config.id_scales),
        "region_runs": len(config.region_noise) * config.n_region * 2 * len(PATHS),
        "sensitivity_runs": len(sens_records),
        "actuator_runs": int(actuators["runs"]),
        "runs": len(list((work / "records").glob("*.json"))),
    }
    from sensorless_ctrl.study.report import write_outputs

    if extra is not None:
        t0, cpu0 = time.perf_counter(), time.process_time()
        extra(work, result)
        result.stages.append(unrun_stage("bench: its runs, figures and animations", t0, cpu0))
    result.wall_s = time.perf_counter() - start
    write_outputs(result, work, mc, config, figures, workers)
    bar.close()
    return result
