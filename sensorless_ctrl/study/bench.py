"""The paper benchmark: the reproduction study at its reduced size, with runs to look at.

``sensorless-ctrl bench`` is the paper's reproduction: it runs the study of
:mod:`sensorless_ctrl.study` (calibration, unit-free identification, Monte Carlo verdicts, the map
of where the claims hold) at :meth:`~sensorless_ctrl.study.StudyConfig.reduced` size, the same
study as ``reproduce --quick``, so the two give one answer. It adds the runs a person looks at:
both paths × {super-twisting + differentiator, DO-CTC} on the paper's geometry at the identified
conditions (and more with ``--all``), with their histories, figures and animations, and Table 4
from them. These runs state no verdict: the verdicts are the study's, taken over conditions.

Runs go to worker processes (all cores by default). Every run's data is saved
as it completes, in ``.NAME.partial`` beside the output folder, which is renamed
into place only when complete: an interrupted benchmark never leaves a folder
that looks finished, keeps its finished runs, and the same command resumes.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import Any

from sensorless_ctrl._workers import WorkerPool, context, worker_count
from sensorless_ctrl.batch import BUILD_CACHE, RecordStore
from sensorless_ctrl.engine.select import EngineFallbackWarning
from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.outputs import atomic_file, commit_output, prepare_output, write_text_atomic
from sensorless_ctrl.progress import Progress, reporter
from sensorless_ctrl.references.task import SPLINE_MODULE
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.scenario import Scenario
from sensorless_ctrl.simulate import SimulationResult, json_default
from sensorless_ctrl.study.core import StudyConfig, StudyResult
from sensorless_ctrl.study.paper import DO, PATHS, STA
from sensorless_ctrl.study.runs import BenchCase, BenchRun, main_runs

__all__ = [
    "BenchCase",
    "BenchResult",
    "BenchRun",
    "bench_cases",
    "commit_output",
    "finished_runs",
    "prepare_output",
    "run_bench",
    "run_cases",
]

MAIN_LABELS = (STA, DO)


def _variant(
    base: Scenario,
    observer: str | None = None,
    controller: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> Scenario:
    changes: dict[str, Any] = dict(overrides or {})
    if observer is not None:
        changes["observer.name"] = observer
        changes["observer.params"] = {}
    if controller is not None:
        changes["controller.name"] = controller
        changes["controller.params"] = {}
    return base.with_overrides(changes)


def bench_cases(
    study: StudyResult, duration_s: float, include_all: bool = False, engine: str | None = None
) -> list[BenchCase]:
    """The benchmark's runs: the paper's geometry at the study's identified conditions (one seed)."""
    from sensorless_ctrl.study.config import nominal_condition, overrides
    from sensorless_ctrl.study.runner import base_scenario

    point = study.identification["identified"]
    cond = {
        **nominal_condition(study.config.seed),
        "noise_amplitude": point["noise_rad"],
        "offset_scale": point["offset_scale"],
    }
    cases = []
    for path in PATHS:
        sta, do = (
            base_scenario(path, label).with_overrides(overrides(path, label, cond, study.calibration, duration_s))
            for label in MAIN_LABELS
        )
        cases += [BenchCase(path, MAIN_LABELS[0], sta), BenchCase(path, MAIN_LABELS[1], do)]
        if include_all:
            extra = [
                (
                    "super_twisting+levant_explicit",
                    _variant(sta, overrides={"observer.params": {"scheme": "explicit"}}),
                ),
                ("super_twisting+finite_difference", _variant(sta, "finite_difference")),
                ("super_twisting+dirty_derivative", _variant(sta, "dirty_derivative")),
                ("super_twisting+high_gain", _variant(sta, "high_gain")),
                ("super_twisting+true_state (oracle)", _variant(sta, "true_state")),
                ("do_ctc+levant", _variant(do, "levant")),
                ("do_ctc+finite_difference", _variant(do, "finite_difference")),
                (
                    "do_ctc(wo=10)+velocity_sensor",
                    _variant(do, overrides={"controller.params": {"observer_bandwidth_rad_s": 10.0}}),
                ),
                (
                    "do_ctc(wo=250)+velocity_sensor",
                    _variant(do, overrides={"controller.params": {"observer_bandwidth_rad_s": 250.0}}),
                ),
                ("computed_torque+velocity_sensor", _variant(do, controller="computed_torque")),
                ("pd_gravity+velocity_sensor", _variant(do, controller="pd_gravity")),
                ("smc+levant", _variant(sta, controller="smc")),
                ("slotine_li+levant", _variant(sta, controller="slotine_li")),
                ("operational_space+levant", _variant(sta, controller="operational_space")),
                ("task_super_twisting+levant", _variant(sta, controller="task_super_twisting")),
                ("super_twisting+levant@Ts=1ms", _variant(sta, overrides={"Ts_s": 1e-3})),
                ("do_ctc+velocity_sensor@Ts=1ms", _variant(do, overrides={"Ts_s": 1e-3})),
            ]
            cases += [BenchCase(path, label, scen) for label, scen in extra]
    if engine is not None:
        cases = [BenchCase(c.path, c.label, _with_engine(c.scenario, engine)) for c in cases]
    return cases


def _with_engine(scenario: Scenario, engine: str) -> Scenario:
    """The scenario on ``engine`` ("auto" falls back to Python per run, and the run says why)."""
    return scenario.with_overrides({"engine": engine})


# ------------------------------------------------------------- execution
#: The sample time of the histories a benchmark stores in ``runs/`` [s] (metrics use every sample).
STORED_SAMPLE_S = 1e-3

_QUEUE: Any = None


def _init_worker(queue: Any) -> None:
    global _QUEUE
    _QUEUE = queue


def _execute(index: int, case: BenchCase, runs_dir: str, full_histories: bool = False) -> tuple[BenchRun, bytes | None]:
    """Run one case in a worker: simulate, compute the metrics (on every sample); the run and its histories' file.

    The histories are kept every :data:`STORED_SAMPLE_S` unless ``full_histories``. The worker
    writes nothing: its parent writes the file, between its checkpoints, so that a parent killed
    while it waits at one leaves no half-written file behind (a worker dies with its parent).
    """
    last = [0.0]

    def progress(fraction: float) -> None:
        if _QUEUE is not None and (fraction - last[0] >= 0.02 or fraction >= 1.0):
            last[0] = fraction
            _QUEUE.put((index, fraction))

    start = time.perf_counter()
    data_file = str(Path(runs_dir) / f"{case.path}__{_slug(case.label)}.npz")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EngineFallbackWarning)  # the run's meta says it
            result = case.scenario.run(progress, cache=BUILD_CACHE)
    except SensorlessCtrlError as exc:
        partial = getattr(exc, "result", None)
        data = None if partial is None else partial.npz_bytes(compress=False)
        run = BenchRun(case, {}, time.perf_counter() - start, data_file if partial is not None else "", error=str(exc))
        return run, data
    result = result.with_meta(label=case.label)
    wall = time.perf_counter() - start
    metrics = case.scenario.metrics_of(result, warn=False).to_dict()  # on every sample (the CLI notes a short window)
    every = 1 if full_histories else max(1, round(STORED_SAMPLE_S / case.scenario.spec.Ts_s))
    # The tool's path is stored with the histories: the report draws it without the robot.
    stored = result.decimated(every).with_tool_path(case.scenario.robot(BUILD_CACHE))
    run = BenchRun(
        case,
        metrics,
        wall,
        data_file,
        engine=result.meta.engine,
        engine_note=result.meta.engine_note,
        effort_limit_nm=tuple(result.meta["effort_limit_nm"]),
    )
    return run, stored.npz_bytes(compress=False)


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label)


def _identity(case: BenchCase, full_histories: bool) -> dict[str, Any]:
    """What makes a stored run this case's run (compared as JSON)."""
    every = 1 if full_histories else max(1, round(STORED_SAMPLE_S / case.scenario.spec.Ts_s))
    ident = {
        "path": case.path,
        "label": case.label,
        "scenario": case.scenario.data,
        "stored_every": every,
        "stored": ["histories", "tool_path"],  # what the stored files hold (older records lack the tool path)
    }
    plain: dict[str, Any] = json.loads(json.dumps(ident, default=json_default))
    return plain


def _records(runs_dir: Path) -> RecordStore:
    """The benchmark's records: ``runs/PATH__LABEL.json``, beside the run's histories."""
    return RecordStore(
        runs_dir, lambda case: f"{case.path}__{_slug(case.label)}.json", default=json_default, point="bench-run-stored"
    )


def _store_run(run: BenchRun, runs_dir: Path, full_histories: bool) -> None:
    """Keep a finished run: its record beside its histories, written atomically."""
    record = {
        "case": _identity(run.case, full_histories),
        "metrics": run.metrics,
        "wall_s": run.wall_s,
        "data": Path(run.data_file).name if run.data_file else "",
        "error": run.error,
        "engine": run.engine,
        "engine_note": run.engine_note,
        "effort_limit_nm": list(run.effort_limit_nm),
    }
    _records(runs_dir).store(run.case, record)


def _load_run(case: BenchCase, runs_dir: Path, full_histories: bool) -> BenchRun | None:
    """The stored run of ``case``, or None if there is none, it is damaged, or it is another case's."""
    identity = _identity(case, full_histories)
    record = _records(runs_dir).load(case, lambda r: r.get("case") == identity)
    if record is None:
        return None
    try:
        data = runs_dir / record["data"] if record["data"] else None
        if data is not None and not data.is_file():
            return None
        return BenchRun(
            case,
            dict(record["metrics"]),
            float(record["wall_s"]),
            str(data) if data is not None else "",
            error=str(record["error"]),
            engine=str(record["engine"]),
            engine_note=str(record["engine_note"]),
            effort_limit_nm=tuple(float(x) for x in record["effort_limit_nm"]),
        )
    except (OSError, ValueError, KeyError, TypeError):  # missing, truncated or foreign: run it again
        return None


def finished_runs(runs_dir: Path, cases: Sequence[BenchCase], full_histories: bool = False) -> int:
    """How many of ``cases`` have a stored run in ``runs_dir``."""
    return sum(_load_run(c, Path(runs_dir), full_histories) is not None for c in cases)


def _remove_foreign(runs_dir: Path, cases: Sequence[BenchCase]) -> None:
    """Delete the files of runs that are not among ``cases`` (left by a benchmark with other options)."""
    keep = {f"{c.path}__{_slug(c.label)}" for c in cases}
    for f in runs_dir.iterdir():
        if f.is_file() and f.suffix in (".json", ".npz") and f.stem not in keep:
            f.unlink()


def run_cases(
    cases: Sequence[BenchCase],
    runs_dir: Path,
    workers: int | None = None,
    show_progress: bool = False,
    full_histories: bool = False,
    progress: Progress | None = None,
) -> list[BenchRun]:
    """Run cases on worker processes; results in the order of ``cases``.

    Progress goes to ``progress(fraction, detail)``, or to a bar on stderr with ``show_progress``.

    Each finished run is stored in ``runs_dir`` at once (histories and a JSON record). A case
    whose stored run is already there (same scenario and storage) is not run again, so a
    benchmark that was interrupted resumes where it stopped; a damaged record is run again.
    """
    worker_count(workers, 1)  # validates before any work
    runs_dir.mkdir(parents=True, exist_ok=True)
    out: list[BenchRun | None] = [_load_run(c, runs_dir, full_histories) for c in cases]
    _remove_foreign(runs_dir, cases)
    todo = [i for i, r in enumerate(out) if r is None]
    n_workers = worker_count(workers, len(todo))
    already = len(cases) - len(todo)
    title = f"{len(cases)} runs on {n_workers} worker(s)" + (f", {already} already done" if already else "")
    bar = reporter(title, progress, show_progress)
    fractions = [0.0 if r is None else 1.0 for r in out]
    if todo:
        queue = context().Queue()
        with WorkerPool(n_workers, _init_worker, (queue,), preload=(SPLINE_MODULE,)) as pool:
            futures = {pool.submit(_execute, i, cases[i], str(runs_dir), full_histories): i for i in todo}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    i, f = queue.get_nowait()
                    fractions[i] = max(fractions[i], f)
                for fut in done:
                    i = futures[fut]
                    run, data = fut.result()
                    if data is not None:
                        with atomic_file(run.data_file) as tmp:
                            tmp.write_bytes(data)
                    _store_run(run, runs_dir, full_histories)
                    out[i] = run
                    fractions[i] = 1.0
                finished = sum(r is not None for r in out)
                bar.update(sum(fractions) / len(cases), f"{finished}/{len(cases)} done")
    bar.close()
    return [r for r in out if r is not None]


def run_bench(
    out_dir: str | Path,
    duration_s: float | None = None,
    include_all: bool = False,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = False,
    engine: str | None = None,
    full_histories: bool = False,
    animations: bool = True,
    timings: dict[str, float] | None = None,
    progress: Progress | None = None,
    figures: bool = True,
    config: StudyConfig | None = None,
    scheduler: str | None = None,
) -> BenchResult:
    """Run the benchmark: the study into ``out_dir``, then its runs with histories, figures and animations.

    The study is ``config`` (default :meth:`StudyConfig.reduced`, the one of ``reproduce --quick``),
    with every run ``duration_s`` long if given. The benchmark's runs are the paper's geometry at
    the identified conditions, on ``engine`` (default ``"auto"``: compiled where the parts compile,
    else Python with the reason in the run's record and the report). ``out_dir`` gets the study's
    files and report plus iae.csv, metrics.json, figures/ and runs/ (histories every
    :data:`STORED_SAMPLE_S`, every sample with ``full_histories``; metrics use every sample).
    ``animations`` adds one GIF per path; ``figures=False`` writes no PNG and no GIF;
    ``timings``, if given, receives the wall time of parts of the work ("study_s", "runs_s",
    "figures_s", "animations_s"). Progress goes to ``progress(fraction, detail)``, or to a bar on
    stderr with ``show_progress``. With ``scheduler`` (a Dask scheduler's address) the study's runs
    go to that cluster (:func:`~sensorless_ctrl.study.run_study`); the benchmark's own few runs,
    whose histories are written into ``out_dir``, and the figures stay on ``workers`` local processes.

    Everything finished is kept in ``.NAME.partial`` beside ``out_dir``; interrupted (Ctrl-C,
    SIGTERM, a crash, or SIGKILL), the same call again resumes from it. The folder becomes
    ``out_dir`` once the report is written.

    Raises:
        Interrupted: Ctrl-C or SIGTERM; its ``kept`` says what was kept and how to resume.
        InvalidParameterError: ``out_dir`` exists (without ``force``) or is a file, another
            benchmark is writing to it, ``workers`` is not an integer >= 1, or ``config`` is bad.
    """
    from sensorless_ctrl.study import run_study

    out_dir = Path(out_dir)
    start = time.perf_counter()
    worker_count(workers, 1)
    config = config or StudyConfig.reduced()
    if duration_s is not None:
        config = dataclasses.replace(
            config, duration_s=duration_s, failure_duration_s=min(config.failure_duration_s, duration_s)
        )
    times = {} if timings is None else timings
    holder: list[BenchRun] = []

    def extra(folder: Path, study: StudyResult) -> None:
        times["study_s"] = time.perf_counter() - start
        cases = bench_cases(study, config.duration_s, include_all, "auto" if engine is None else engine)
        started = time.perf_counter()
        runs = run_cases(cases, folder / "runs", workers, False, full_histories)
        times["runs_s"] = time.perf_counter() - started
        _write_outputs(runs, folder, study, workers, animations and figures, times, figures)
        holder[:] = runs

    study = run_study(
        out_dir,
        config,
        workers,
        force,
        show_progress,
        progress,
        extra=extra,
        command="sensorless-ctrl bench",
        figures=figures,
        scheduler=scheduler,
    )
    # The runs' files now live in out_dir, not in the staging folder they were written to.
    runs = [
        dataclasses.replace(r, data_file=str(out_dir / "runs" / Path(r.data_file).name)) if r.data_file else r
        for r in holder
    ]
    return BenchResult(runs, study)


@dataclasses.dataclass
class BenchResult(Sequence[BenchRun]):
    """What the benchmark computed: its runs (the sequence itself) and the study it belongs to."""

    runs: list[BenchRun]
    study: StudyResult

    def __len__(self) -> int:
        return len(self.runs)

    def __getitem__(self, i: Any) -> Any:
        return self.runs[i]

    def __iter__(self) -> Iterator[BenchRun]:
        return iter(self.runs)


#: Frames per second of the benchmark's animations (half of the default: the GIFs render in a few seconds).
ANIMATION_FPS = 5.0


def _animate_path(files: list[str], robot_name: str, tool_frame: str | None, labels: list[str], out: str) -> str:
    from sensorless_ctrl.animation import animate

    robot = load_robot(robot_name, tool_frame)
    results = [SimulationResult.load(f) for f in files]
    animate(results, out, robot=robot, titles=labels, fps=ANIMATION_FPS)
    return out


def write_animations(runs: Sequence[BenchRun], out: Path, workers: int = 2) -> tuple[dict[str, str], list[str]]:
    """One GIF per path in ``out/figures``: the arm under both main controllers, side by side.

    The paths are rendered in parallel on up to ``workers`` processes. Returns the GIFs written
    (name → relative path) and, for any that failed, why (the benchmark's results stand without it).
    """
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    jobs = {}
    for path in PATHS:
        main = main_runs(runs, path)
        labels = [label for label in MAIN_LABELS if label in main]
        if not labels:
            continue
        robot = main[labels[0]].case.scenario.spec.robot
        files = [main[label].data_file for label in labels]
        name = f"{path}_animation"
        jobs[name] = (files, robot.name, robot.tool_frame or None, labels, str(fig_dir / f"{name}.gif"))
    written: dict[str, str] = {}
    failed: list[str] = []
    if not jobs:
        return written, failed
    with WorkerPool(max(1, min(workers, len(jobs)))) as pool:
        futures = {name: pool.submit(_animate_path, *args) for name, args in jobs.items()}
        for name, future in futures.items():
            try:
                future.result()
                written[name] = f"figures/{name}.gif"
            except Exception as exc:  # an animation that cannot be drawn leaves the benchmark's results intact
                failed.append(f"{name}.gif was not written: {type(exc).__name__}: {exc}")
    return written, failed


def _write_outputs(
    runs: list[BenchRun],
    folder: Path,
    study: StudyResult,
    workers: int | None,
    animations: bool,
    timings: dict[str, float],
    figures_wanted: bool = True,
) -> None:
    """iae.csv, metrics.json, the figures and animations of finished runs; their part of the report."""
    from sensorless_ctrl.study.runs_report import bench_sections, write_figures

    n = max((len(r.metrics.get("iae", [])) for r in runs), default=5)
    with atomic_file(folder / "iae.csv") as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(["path", "controller", *[f"j{j + 1}" for j in range(n)]])
            for r in runs:
                if not r.error:
                    writer.writerow([r.case.path, r.case.label, *[f"{x:.6g}" for x in r.metrics["iae"]]])
    metrics = {
        "runs": [
            {
                "path": r.case.path,
                "controller": r.case.label,
                "scenario": r.case.scenario.data,
                "wall_s": r.wall_s,
                "engine": r.engine,
                "engine_note": r.engine_note,
                "error": r.error,
                "data": str(Path(r.data_file).relative_to(folder)) if r.data_file else "",
                "metrics": r.metrics,
            }
            for r in runs
        ]
    }
    write_text_atomic(folder / "metrics.json", json.dumps(metrics, indent=1, default=json_default))
    started = time.perf_counter()
    figures = write_figures(runs, folder, workers) if figures_wanted else {}
    timings["figures_s"] = time.perf_counter() - started
    notes: list[str] = []
    if animations:
        started = time.perf_counter()
        gifs, notes = write_animations(runs, folder, 2 if workers is None else max(1, workers))
        figures = {**gifs, **figures}
        timings["animations_s"] = time.perf_counter() - started
    study.figures = figures
    study.sections = bench_sections(runs, study, notes, figures_skipped=not figures_wanted)
