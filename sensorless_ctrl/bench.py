"""The paper benchmark: both paths × {super-twisting + differentiator, DO-CTC}, and more with ``--all``.

Runs go to worker processes (all cores by default). Every run's data is saved
as it completes; the output folder is written under a temporary name and
renamed into place only when complete, so an interrupted benchmark never
leaves a folder that looks finished.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import shutil
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from sensorless_ctrl.engine.select import EngineFallbackWarning
from sensorless_ctrl.errors import InvalidParameterError, SensorlessCtrlError
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.progress import ProgressBar
from sensorless_ctrl.runs import BenchCase, BenchRun
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.simulate import json_default

__all__ = ["BenchCase", "BenchRun", "bench_cases", "prepare_output", "run_bench", "run_cases"]

MAIN_LABELS = ("super_twisting+levant", "do_ctc+velocity_sensor")


def _variant(base: Scenario, observer: str | None = None, controller: str | None = None, **overrides: Any) -> Scenario:
    changes: dict[str, Any] = dict(overrides)
    if observer is not None:
        changes["observer.name"] = observer
        changes["observer.params"] = {}
    if controller is not None:
        changes["controller.name"] = controller
        changes["controller.params"] = {}
    return base.with_overrides(changes)


def bench_cases(
    duration_s: float | None = None, include_all: bool = False, engine: str | None = None
) -> list[BenchCase]:
    """The runs of the benchmark, from the paper's scenario files."""
    cases = []
    for path in ("circle", "rose"):
        sta = load_scenario(PAPER_SCENARIO_DIR / f"paper_{path}_super_twisting.toml")
        do = load_scenario(PAPER_SCENARIO_DIR / f"paper_{path}_do_ctc.toml")
        common: dict[str, Any] = {}
        if duration_s is not None:
            common["duration_s"] = duration_s
        if common:
            sta, do = sta.with_overrides(common), do.with_overrides(common)
        cases += [BenchCase(path, MAIN_LABELS[0], sta), BenchCase(path, MAIN_LABELS[1], do)]
        if include_all:
            extra = [
                ("super_twisting+levant_explicit", _variant(sta, **{"observer.params": {"scheme": "explicit"}})),
                ("super_twisting+finite_difference", _variant(sta, "finite_difference")),
                ("super_twisting+dirty_derivative", _variant(sta, "dirty_derivative")),
                ("super_twisting+high_gain", _variant(sta, "high_gain")),
                ("super_twisting+true_state (oracle)", _variant(sta, "true_state")),
                ("do_ctc+levant", _variant(do, "levant")),
                ("do_ctc+finite_difference", _variant(do, "finite_difference")),
                (
                    "do_ctc(wo=10)+velocity_sensor",
                    _variant(do, **{"controller.params": {"observer_bandwidth_rad_s": 10.0}}),
                ),
                (
                    "do_ctc(wo=250)+velocity_sensor",
                    _variant(do, **{"controller.params": {"observer_bandwidth_rad_s": 250.0}}),
                ),
                ("computed_torque+velocity_sensor", _variant(do, controller="computed_torque")),
                ("pd_gravity+velocity_sensor", _variant(do, controller="pd_gravity")),
                ("smc+levant", _variant(sta, controller="smc")),
                ("super_twisting+levant@Ts=1ms", _variant(sta, **{"Ts_s": 1e-3})),
                ("do_ctc+velocity_sensor@Ts=1ms", _variant(do, **{"Ts_s": 1e-3})),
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
#: What a worker builds once and reuses across its cases (robots, references and their IK).
_BUILD_CACHE: dict[str, Any] = {}


def _init_worker(queue: Any) -> None:
    global _QUEUE
    _QUEUE = queue
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _execute(index: int, case: BenchCase, runs_dir: str, full_histories: bool = False) -> BenchRun:
    """Run one case in a worker: simulate, compute the metrics (on every sample), save the histories.

    The histories are stored every :data:`STORED_SAMPLE_S` unless ``full_histories``.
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
            result = case.scenario.run(progress, cache=_BUILD_CACHE)
    except SensorlessCtrlError as exc:
        partial = getattr(exc, "result", None)
        if partial is not None:
            partial.save(data_file, compress=False)
        return BenchRun(case, {}, time.perf_counter() - start, data_file if partial is not None else "", error=str(exc))
    result.meta["label"] = case.label
    wall = time.perf_counter() - start
    m = case.scenario.data["metrics"]
    metrics = compute_metrics(result, m["band_rad"], m["t_settle_s"]).to_dict()  # on every sample
    every = 1 if full_histories else max(1, round(STORED_SAMPLE_S / case.scenario.data["Ts_s"]))
    result.decimated(every).save(data_file, compress=False)
    engine, note = str(result.meta.get("engine", "")), str(result.meta.get("engine_note", ""))
    return BenchRun(case, metrics, wall, data_file, engine=engine, engine_note=note)


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label)


def run_cases(
    cases: Sequence[BenchCase],
    runs_dir: Path,
    workers: int | None = None,
    show_progress: bool = True,
    full_histories: bool = False,
) -> list[BenchRun]:
    """Run cases on worker processes, with a progress bar; results in the order of ``cases``."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvalidParameterError("workers", workers, "an integer >= 1, or None for every core")
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise InvalidParameterError("workers", workers, "an integer >= 1")
    runs_dir.mkdir(parents=True, exist_ok=True)
    bar = ProgressBar(f"{len(cases)} runs on {min(workers, len(cases))} worker(s)", enabled=show_progress)
    fractions = [0.0] * len(cases)
    out: list[BenchRun | None] = [None] * len(cases)
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    queue = ctx.Queue()
    with ProcessPoolExecutor(
        min(workers, len(cases)), mp_context=ctx, initializer=_init_worker, initargs=(queue,)
    ) as pool:
        futures = {pool.submit(_execute, i, c, str(runs_dir), full_histories): i for i, c in enumerate(cases)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            while not queue.empty():
                i, f = queue.get_nowait()
                fractions[i] = max(fractions[i], f)
            for fut in done:
                i = futures[fut]
                out[i] = fut.result()
                fractions[i] = 1.0
            finished = sum(r is not None for r in out)
            bar.update(sum(fractions) / len(cases), f"{finished}/{len(cases)} done")
    bar.close()
    return [r for r in out if r is not None]


def prepare_output(out_dir: Path, force: bool) -> Path:
    """A fresh temporary folder beside ``out_dir``; refuses an existing ``out_dir`` without ``force``."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise InvalidParameterError(
            "--out", str(out_dir), "a folder that does not exist yet", "pass --force to replace it"
        )
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.with_name(f".{out_dir.name}.partial-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    return tmp


def commit_output(tmp: Path, out_dir: Path) -> None:
    """Move a completed temporary folder into place (replacing ``out_dir`` if it exists)."""
    out_dir = Path(out_dir)
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        out_dir.replace(old)
        tmp.replace(out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.replace(out_dir)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def run_bench(
    out_dir: str | Path,
    duration_s: float | None = None,
    include_all: bool = False,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = True,
    engine: str | None = None,
    full_histories: bool = False,
    animations: bool = True,
    timings: dict[str, float] | None = None,
) -> list[BenchRun]:
    """Run the benchmark and write iae.csv, metrics.json, figures/, runs/ and report.md into ``out_dir``.

    ``engine`` defaults to ``"auto"``: the compiled engine for every case whose parts compile, the
    Python engine (with the reason in the run's record and the report) for the others.
    ``runs/`` holds each run's histories every :data:`STORED_SAMPLE_S` (every sample with
    ``full_histories``); the metrics are computed on every sample either way.
    ``animations`` adds one GIF per path to ``figures/`` (both main controllers side by side);
    ``timings``, if given, receives the wall time of parts of the work ("animations_s").
    """
    from sensorless_ctrl.report import write_animations, write_figures, write_report

    out_dir = Path(out_dir)
    start = time.perf_counter()
    cases = bench_cases(duration_s, include_all, "auto" if engine is None else engine)
    tmp = prepare_output(out_dir, force)
    # An interrupted or failed benchmark leaves only the folder ".NAME.partial-PID", named as such.
    runs = run_cases(cases, tmp / "runs", workers, show_progress, full_histories)
    n = max((len(r.metrics.get("iae", [])) for r in runs), default=5)
    with open(tmp / "iae.csv.part", "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["path", "controller", *[f"j{j + 1}" for j in range(n)]])
        for r in runs:
            if not r.error:
                writer.writerow([r.case.path, r.case.label, *[f"{x:.6g}" for x in r.metrics["iae"]]])
    (tmp / "iae.csv.part").replace(tmp / "iae.csv")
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
                "data": str(Path(r.data_file).relative_to(tmp)) if r.data_file else "",
                "metrics": r.metrics,
            }
            for r in runs
        ]
    }
    _write_atomic(tmp / "metrics.json", json.dumps(metrics, indent=1, default=json_default))
    figures = write_figures(runs, tmp)
    notes: list[str] = []
    if animations:
        started = time.perf_counter()
        gifs, notes = write_animations(runs, tmp, 2 if workers is None else max(1, workers))
        figures = {**gifs, **figures}
        if timings is not None:
            timings["animations_s"] = time.perf_counter() - started
    wall = time.perf_counter() - start
    write_report(runs, tmp, figures, wall, notes)
    commit_output(tmp, out_dir)
    return runs
