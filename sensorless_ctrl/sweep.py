"""Monte Carlo robustness sweeps: N runs of one or more scenarios with sampled parameters.

Parameters are sampled by a Latin hypercube (:func:`~sensorless_ctrl.stats.latin_hypercube`, SciPy's, seeded),
which covers each varied range evenly with few runs; run i of every scenario uses the same
sampled values and the same noise seed, so controllers are compared on identical cases.

Each finished run is stored at once (``runs/SCENARIO/run_XXXXX.json``, written atomically), so
a sweep that is interrupted and started again with the same arguments resumes: finished runs
are kept and not redone. A run that fails (diverges, or any error) is recorded with its error.
Runs execute on local worker processes (all cores by default) or, with ``scheduler``, on an
existing Dask distributed cluster (``pip install 'sensorless-ctrl[cluster]'``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import os
import re
import time
import uuid
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._workers import WorkerPool, interruptible, signal_of, worker_count
from sensorless_ctrl.batch import BUILD_CACHE, Member, RecordStore, execute
from sensorless_ctrl.cluster import DaskPool, check_scheduler
from sensorless_ctrl.errors import (
    Interrupted,
    InvalidParameterError,
    ScenarioError,
    SensorlessCtrlError,
)
from sensorless_ctrl.metrics import PER_JOINT, Metrics
from sensorless_ctrl.outputs import LOCK_FILE, lock_folder, remove_partial_files
from sensorless_ctrl.plugins import load_plugins, loaded_plugins
from sensorless_ctrl.progress import Progress, reporter
from sensorless_ctrl.references.task import SPLINE_MODULE
from sensorless_ctrl.scenario import Scenario
from sensorless_ctrl.stats import latin_hypercube

__all__ = ["Variation", "check_scheduler", "parse_vary", "plan_sweep", "run_sweep", "summarize"]

#: A varied key: dotted names, a list's element by its number from 1 (``plant.mass_factors.2``: joint 2).
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(?:\.(?:[A-Za-z_][A-Za-z0-9_]*|[1-9][0-9]*))*$")
#: The former 0-based form ``KEY[i]``, refused with the key it now reads as.
_ZERO_BASED = re.compile(r"\[(\d+)\]")


@dataclass(frozen=True)
class Variation:
    """One varied scenario key.

    Attributes:
        key: Dotted scenario key; a list's element is its number from 1, as joints are numbered,
            e.g. ``plant.mass_factors.2`` (joint 2) or ``plant.payload.masses_kg.2``.
        low: Lower end of the range.
        high: Upper end of the range (> low).
    """

    key: str
    low: float
    high: float


def parse_vary(text: str) -> Variation:
    """Parse ``KEY=LOW:HIGH``."""
    if "=" not in text or ":" not in text.split("=", 1)[1]:
        raise InvalidParameterError("variation", text, "KEY=LOW:HIGH, e.g. plant.payload.masses_kg.2=0:1")
    key, rng = text.split("=", 1)
    lo_text, hi_text = rng.split(":", 1)
    try:
        low, high = float(lo_text), float(hi_text)
    except ValueError:
        raise InvalidParameterError("variation", text, "numbers LOW and HIGH in KEY=LOW:HIGH") from None
    if not (np.isfinite(low) and np.isfinite(high)) or not high > low:
        raise InvalidParameterError("variation", text, "a non-empty range LOW:HIGH with LOW < HIGH")
    key = key.strip()
    if _ZERO_BASED.search(key):
        numbered = _ZERO_BASED.sub(lambda m: f".{int(m.group(1)) + 1}", key)
        raise InvalidParameterError(
            "variation",
            text,
            f"a list's element numbered from 1, as joints are, and written KEY.N: {key} (from 0) is {numbered}",
        )
    if not _KEY.match(key):
        raise InvalidParameterError(
            "variation", text, "a dotted scenario key, a list's element by its number from 1 (KEY.N)"
        )
    return Variation(key, low, high)


def _override(scenario: Scenario, key: str, value: float) -> dict[str, Any]:
    """The override that sets ``key`` to ``value``; raises if the key does not exist or is not a number.

    A key through a list (``plant.mass_factors.2``, ``plant.disturbance.1.amplitude_nm``) overrides
    the whole list, a copy with that one element changed.
    """
    parts = key.split(".")
    node: Any = scenario.data
    first_list: int | None = None
    root: Any = None
    for i, part in enumerate(parts):
        where = ".".join(parts[:i]) or "the scenario"
        if isinstance(node, list):
            if not part.isdigit():
                raise ScenarioError(f"variation {key}: {where!r} is a list; number its elements from 1 ({where}.1)")
            n = int(part)
            if not 1 <= n <= len(node):
                raise ScenarioError(
                    f"variation {key}: {where!r} is not a list with an element {n} (it has elements 1 to "
                    f"{len(node)}: {node!r})"
                )
            if first_list is None:
                first_list, root = i, copy.deepcopy(node)
                node = root
            if i == len(parts) - 1:
                node[n - 1] = _number_at(key, node[n - 1], value)
            else:
                node = node[n - 1]
            continue
        if not isinstance(node, dict) or part not in node:
            if part.isdigit():
                raise ScenarioError(f"variation {key}: {where!r} is not a list (it is {node!r})")
            raise ScenarioError(f"variation {key}: the scenario has no key {'.'.join(parts[: i + 1])!r}")
        if i == len(parts) - 1:
            if first_list is None:
                _number_at(key, node[part], value)
                return {key: value}
            node[part] = _number_at(key, node[part], value)
        else:
            node = node[part]
    assert first_list is not None
    return {".".join(parts[:first_list]): root}


def _number_at(key: str, old: Any, value: float) -> float:
    """``value``, if what ``key`` replaces is a number (raises otherwise)."""
    if isinstance(old, list | dict) or isinstance(old, bool) or old is None:
        hint = "; take one of its elements, numbered from 1 (KEY.1)" if isinstance(old, list) else ""
        raise ScenarioError(f"variation {key}: {key!r} is not a number (it is {old!r}){hint}")
    return value


def plan_sweep(
    scenarios: Sequence[Scenario], n: int, variations: Sequence[Variation], seed: int
) -> list[dict[str, Any]]:
    """The runs of a sweep: for every scenario and i < n, the varied values, the overrides and the seed.

    Raises:
        ScenarioError: A varied key does not exist, or a sampled scenario is invalid.
    """
    if not isinstance(n, int) or n < 1:
        raise InvalidParameterError("n", n, "an integer >= 1")
    if variations:
        unit = latin_hypercube(n, len(variations), np.random.default_rng(seed))
        lows = np.array([v.low for v in variations])
        highs = np.array([v.high for v in variations])
        values = lows + unit * (highs - lows)
    else:
        values = np.zeros((n, 0))
    seeds = np.random.SeedSequence(seed).generate_state(n, dtype=np.uint32)
    plan = []
    for s_idx, scenario in enumerate(scenarios):
        _check_enabled(scenario, variations)
        for i in range(n):
            overrides: dict[str, Any] = {"seed": int(seeds[i])}
            for v, x in zip(variations, values[i]):
                overrides.update(_override(scenario.with_overrides(overrides), v.key, float(x)))
            scenario.with_overrides(overrides)  # validates every sampled scenario up front
            plan.append(
                {
                    "scenario": s_idx,
                    "name": scenario.name,
                    "index": i,
                    "values": {v.key: float(x) for v, x in zip(variations, values[i])},
                    "overrides": overrides,
                }
            )
    return plan


#: Sections whose keys act only when their ``enabled`` is true.
_SWITCHED = ("plant.actuator", "plant.friction", "plant.flexibility")


def _check_enabled(scenario: Scenario, variations: Sequence[Variation]) -> None:
    """Refuse to vary a key of a section the scenario leaves off: the runs would not use the values."""
    varied = {v.key for v in variations}
    for key in varied:
        section = next((s for s in _SWITCHED if key.startswith(s + ".")), None)
        if section is None or key == f"{section}.enabled" or f"{section}.enabled" in varied:
            continue
        table = scenario.data
        for part in section.split("."):
            table = table.get(part, {}) if isinstance(table, dict) else {}
        if not (isinstance(table, dict) and table.get("enabled")):
            raise InvalidParameterError(
                "--vary",
                key,
                f"a key of a section the scenario {scenario.name!r} enables: [{section}] has enabled = false, "
                "so the runs would not use the values (set enabled = true in the file)",
            )


def _run_batch(cases: list[tuple[Any, ...]], lanes: int = 8, plugins: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Run several cases in one task, after importing ``plugins`` (the parent's: a Dask worker has none of them).

    The cases on the compiled engine that share a library advance together, at most ``lanes``
    at a time (:func:`sensorless_ctrl.batch.execute`), the others one by one. A case's record
    does not depend on the batch it ran in.
    """
    from sensorless_ctrl.engine.compiled import simulate_compiled_batch, streamed_metrics_batch

    load_plugins(plugins)
    # Without histories to store, the metrics are accumulated inside the rollout (no outputs kept).
    streamed = not any(len(c) > 2 and c[2] for c in cases)

    def batch(members: list[Member], n_lanes: int) -> Sequence[Any]:
        runs = [m.run for m in members]
        if streamed:
            scoring = [(m.scenario.spec.metrics.band_rad, m.scenario.spec.metrics.t_settle_s) for m in members]
            return streamed_metrics_batch(runs, scoring, lanes=n_lanes)
        return simulate_compiled_batch(runs, lanes=n_lanes)

    def finish(m: Member, out: Any, wall_s: float) -> dict[str, Any]:
        record: dict[str, Any] = {"token": uuid.uuid4().hex, "pid": os.getpid()}
        if isinstance(out, SensorlessCtrlError):
            record.update(metrics=None, error=f"{type(out).__name__}: {out}", diverged=True)
        elif streamed:
            record.update(metrics=out.to_dict(), error="", diverged=False)
        else:
            record.update(metrics=m.scenario.metrics_of(out, warn=False).to_dict(), error="", diverged=False)
            _save_history(out, cases[m.index])
        record["wall_s"] = wall_s
        return record

    def alone(i: int, *_: Any) -> dict[str, Any]:
        return _run_one(*cases[i])  # records its own error, in the usual way

    def fallback(m: Member, error: SensorlessCtrlError, wall_s: float) -> dict[str, Any]:
        # Not compilable, no compiler, or a case the batch cannot take: each case then runs alone,
        # where "auto" falls back to Python and any other error is recorded against its own case.
        return _run_one(*cases[m.index])

    def scenario_of(case: tuple[Any, ...]) -> Scenario:
        return Scenario.from_dict(case[0]).with_overrides(case[1])

    return execute(
        cases,
        scenario_of,
        batch=batch,
        finish=finish,
        alone=alone,
        fallback=fallback,
        batchable=lambda scenario: scenario.spec.engine != "python",  # one lane too: the same streamed metrics
        cap=lanes,
    )


def _save_history(result: Any, case: tuple[Any, ...]) -> None:
    """Store a run's histories when the sweep asks for them: ``case`` ends with (file, every)."""
    history = case[2] if len(case) > 2 else None
    if history:
        path, every = history
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        result.decimated(every).save(path, compress=False)


def _run_one(
    scenario_data: dict[str, Any], overrides: dict[str, Any], history: tuple[str, int] | None = None
) -> dict[str, Any]:
    """Run one case (in a worker): the metrics, or the error (and its histories if ``history``)."""
    start = time.perf_counter()
    record: dict[str, Any] = {"token": uuid.uuid4().hex, "pid": os.getpid()}
    try:
        scenario = Scenario.from_dict(scenario_data).with_overrides(overrides)
        result = scenario.run(cache=BUILD_CACHE)
        record["metrics"] = scenario.metrics_of(result, warn=False).to_dict()  # the summary says it once
        _save_history(result, (scenario_data, overrides, history))
        record["error"] = ""
        record["diverged"] = False
    except SensorlessCtrlError as exc:
        record["metrics"] = None
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["diverged"] = type(exc).__name__ == "SimulationDivergedError"
    except Exception as exc:
        record["metrics"] = None
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["diverged"] = False
    record["wall_s"] = time.perf_counter() - start
    return record


def _records(out: Path) -> RecordStore:
    """The sweep's records: ``runs/NN_SCENARIO/run_IIIII.json``, one per case."""
    return RecordStore(
        out / "runs",
        lambda case: f"{case['scenario']:02d}_{_slug(case['name'])}/run_{case['index']:05d}.json",
        indent=1,
        default=float,
    )


def _record_path(out: Path, case: dict[str, Any]) -> Path:
    return _records(out).path(case)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_text(json.dumps(data, indent=1, default=float), encoding="utf-8")
    tmp.replace(path)


def run_sweep(
    scenarios: Sequence[Scenario],
    out_dir: str | Path,
    n: int,
    variations: Sequence[Variation] = (),
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    show_progress: bool = False,
    on_record: Callable[[dict[str, Any]], None] | None = None,
    lanes: int | None = None,
    histories_every: int = 0,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run (or resume) a sweep into ``out_dir`` and write its summary and figures.

    Runs on the compiled engine (``engine = "compiled"`` or ``"auto"``) that share a library are
    advanced ``lanes`` at a time on each core (1, 2, 4 or 8; default the machine's
    :func:`~sensorless_ctrl.engine.compiled.preferred_lanes`; see
    :func:`~sensorless_ctrl.engine.compiled.simulate_compiled_batch`); every run's record is
    the same whatever ``lanes`` and ``workers``. Records hold the metrics; with
    ``histories_every`` = N > 0 each run's histories are stored too, every N samples, beside its
    record (``run_XXXXX.npz``).

    Progress goes to ``progress(fraction, detail)``, or to a bar on stderr with ``show_progress``.

    Returns:
        The summary (also written to ``summary.json``).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError("out_dir", str(out), "a folder (new, or holding this very sweep); this is a file")
    plan = plan_sweep(scenarios, n, variations, seed)
    if lanes is None:
        from sensorless_ctrl.engine.compiled import preferred_lanes

        lanes = preferred_lanes()
    if lanes not in (1, 2, 4, 8):
        raise InvalidParameterError("lanes", lanes, "1, 2, 4 or 8")
    if not isinstance(histories_every, int) or isinstance(histories_every, bool) or histories_every < 0:
        raise InvalidParameterError("histories_every", histories_every, "a whole number of samples >= 0 (0: none)")
    worker_count(workers, 1)
    if scheduler:
        check_scheduler(scheduler)
    request = {
        "scenarios": [s.data for s in scenarios],
        "n": n,
        "vary": [v.__dict__ for v in variations],
        "seed": seed,
    }
    if histories_every:
        samples = min(max(1, round(sc.spec.duration_s / sc.spec.Ts_s)) + 1 for sc in scenarios)
        if histories_every > samples:
            raise InvalidParameterError(
                "histories_every",
                histories_every,
                f"at most the {samples} samples of a run (a larger step stores only a run's first sample)",
            )
    if out.is_dir() and not (out / "plan.json").exists():
        foreign = sorted(p.name for p in out.iterdir() if p.name != LOCK_FILE)
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise InvalidParameterError(
                "out_dir",
                str(out),
                "a new folder, or one holding this very sweep",
                f"it holds other files ({shown}) and no sweep plan",
            )
    out.mkdir(parents=True, exist_ok=True)
    lock = lock_folder(out)
    try:
        with interruptible():
            try:
                return _sweep_locked(
                    out,
                    plan,
                    request,
                    scenarios,
                    variations,
                    workers,
                    scheduler,
                    reporter("runs", progress, show_progress),
                    on_record,
                    lanes,
                    histories_every,
                )
            except KeyboardInterrupt as exc:  # wherever it stopped, the finished runs are on disk
                remove_partial_files(out)
                done = len(_load_records(out, plan))
                kept = f"kept {done} of {len(plan)} finished runs in {out}; the same command again resumes from them"
                raise Interrupted(signal_of(exc), kept) from None
    finally:
        os.close(lock)
        with contextlib.suppress(FileNotFoundError):
            (out / LOCK_FILE).unlink()


def _sweep_locked(
    out: Path,
    plan: list[dict[str, Any]],
    request: dict[str, Any],
    scenarios: Sequence[Scenario],
    variations: Sequence[Variation],
    workers: int | None,
    scheduler: str | None,
    bar: Any,
    on_record: Callable[[dict[str, Any]], None] | None,
    lanes: int,
    histories_every: int,
) -> dict[str, Any]:
    plan_file = out / "plan.json"
    previous = _read_json(plan_file)
    if not isinstance(previous, dict) or "request" not in previous:
        previous = None
    if previous is not None and previous["request"] != json.loads(json.dumps(request, default=float)):
        raise InvalidParameterError(
            "out_dir", str(out), "a new folder, or one holding this very sweep (same scenarios, n, variations and seed)"
        )
    if previous is None:  # new, or damaged (the records say for themselves which runs they are)
        _write_json(plan_file, {"request": request, "plan": plan})
    remove_partial_files(out)
    records = _records(out)
    todo = [c for c in plan if _read_record(out, c, records) is None]
    done = len(plan) - len(todo)
    bar.update(done / len(plan), f"{len(plan)} runs, {done} already done")

    def store(case: dict[str, Any], record: dict[str, Any]) -> None:
        nonlocal done
        record = {**case, **record}
        records.store(case, record)
        done += 1
        bar.update(done / len(plan), f"{done}/{len(plan)}")
        if on_record is not None:
            on_record(record)

    if todo:

        def task(case: dict[str, Any]) -> tuple[Any, ...]:
            history = None
            if histories_every:
                history = (str(_record_path(out, case).with_suffix(".npz")), histories_every)
            return (scenarios[case["scenario"]].data, case["overrides"], history)

        try:
            if scheduler:
                _run_dask(scheduler, todo, store, lanes, task, scenarios)
            else:
                _run_local(scenarios, todo, store, workers, lanes, task)
        finally:
            bar.close()
    bar.close()
    summary = summarize(out, plan, variations)
    _write_json(out / "summary.json", summary)
    _write_summary_csv(out / "summary.csv", summary)
    write_runs_csv(out / "runs.csv", _load_records(out, plan), variations)
    _plots(out, plan, variations)
    return summary


def _batches(
    scenarios: Sequence[Scenario], todo: list[dict[str, Any]], workers: int, lanes: int
) -> list[list[dict[str, Any]]]:
    """Tasks: ``lanes`` compiled cases each (one batched rollout).

    Tasks are smaller when there are too few cases to keep every worker busy; a case on the Python
    engine is a task of its own (it is stored, and so kept, as soon as it ends).
    """
    python = [c for c in todo if scenarios[c["scenario"]].spec.engine == "python"]
    batched = [c for c in todo if scenarios[c["scenario"]].spec.engine != "python"]
    size = max(1, min(lanes, -(-len(batched) // workers)))
    return [batched[i : i + size] for i in range(0, len(batched), size)] + [[c] for c in python]


def _run_local(
    scenarios: Sequence[Scenario],
    todo: list[dict[str, Any]],
    store: Callable[[dict[str, Any], dict[str, Any]], None],
    workers: int | None,
    lanes: int,
    task: Callable[[dict[str, Any]], tuple[Any, ...]],
) -> None:
    n_workers = worker_count(workers, len(todo))
    batches = _batches(scenarios, todo, n_workers, lanes)
    n_workers = min(n_workers, len(batches))
    if n_workers == 1:
        for batch in batches:
            records = _run_batch([task(c) for c in batch], lanes)
            for case, record in zip(batch, records):
                store(case, record)
        return
    with WorkerPool(n_workers, preload=(SPLINE_MODULE,)) as pool:
        _run_on(pool, batches, store, lanes, task)


def _run_dask(
    address: str,
    todo: list[dict[str, Any]],
    store: Callable[[dict[str, Any], dict[str, Any]], None],
    lanes: int,
    task: Callable[[dict[str, Any]], tuple[Any, ...]],
    scenarios: Sequence[Scenario],
) -> None:
    with DaskPool(address) as pool:
        _run_on(pool, _batches(scenarios, todo, pool.workers, lanes), store, lanes, task)


def _run_on(
    pool: WorkerPool | DaskPool,
    batches: list[list[dict[str, Any]]],
    store: Callable[[dict[str, Any], dict[str, Any]], None],
    lanes: int,
    task: Callable[[dict[str, Any]], tuple[Any, ...]],
) -> None:
    """Every batch on ``pool``'s workers, each record stored as its batch ends."""
    plugins = loaded_plugins()
    futures = {pool.submit(_run_batch, [task(c) for c in batch], lanes, plugins): batch for batch in batches}
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
        for fut in finished:
            for case, record in zip(futures[fut], fut.result()):
                store(case, record)


def _read_json(path: Path) -> Any:
    """The JSON in ``path``, or None if it is missing, truncated or not JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _read_record(out: Path, case: dict[str, Any], store: RecordStore | None = None) -> dict[str, Any] | None:
    """The stored record of ``case``; None if there is none or it is damaged or another case's (run it again)."""
    same = json.loads(json.dumps({k: case[k] for k in ("scenario", "index", "overrides")}, default=float))

    def valid(record: dict[str, Any]) -> bool:
        whole = {"metrics", "error", "overrides", "index"} <= record.keys()
        return whole and all(record.get(k) == v for k, v in same.items())

    return (store or _records(out)).load(case, valid)


def _load_records(out: Path, plan: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    store = _records(out)
    return [r for r in (_read_record(out, c, store) for c in plan) if r is not None]


#: The metrics a sweep summarises, in Metrics' order: every per-joint one, and the tool's (one value each).
SUMMARIZED = tuple(f.name for f in dataclasses.fields(Metrics) if f.name.startswith("tool_") or f.name in PER_JOINT)
#: The statistics of each, over a scenario's runs that finished.
STATISTICS = ("mean", "median", "p95", "worst")


def _statistics(values: list[Any]) -> dict[str, Any]:
    """Mean, median, 95th percentile and worst (largest) over runs, per joint.

    Missing values (None: a time never reached, or a metric a run has not) are left out;
    ``missing`` counts them per joint.
    """
    if all(v is None for v in values):
        return {}
    rows = [np.atleast_1d(np.asarray(v if v is not None else np.nan, dtype=float)) for v in values]
    width = max(len(r) for r in rows)
    x = np.array([np.broadcast_to(r, (width,)) for r in rows])
    missing = np.isnan(x).sum(axis=0)
    out: dict[str, Any] = {"missing": missing.tolist()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a joint with no value at all gives nan
        stats = {
            "mean": np.nanmean(x, axis=0),
            "median": np.nanmedian(x, axis=0),
            "p95": np.nanpercentile(x, 95, axis=0),
            "worst": np.nanmax(x, axis=0),
        }
    for name, value in stats.items():
        out[name] = [None if not np.isfinite(v) else float(v) for v in value]
    return out


def summarize(out: Path, plan: Sequence[dict[str, Any]], variations: Sequence[Variation]) -> dict[str, Any]:
    """Per scenario (controller): every metric's mean, median, 95th percentile and worst per joint, failure shares.

    The IAE's statistics are also kept under their first names (``iae_mean`` ...).
    """
    records = _load_records(out, plan)
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_scenario.setdefault(f"{r['scenario']:02d}_{r['name']}", []).append(r)
    summary: dict[str, Any] = {"runs": len(records), "planned": len(plan), "vary": [v.key for v in variations]}
    groups = {}
    for key, recs in sorted(by_scenario.items()):
        recs = sorted(recs, key=lambda r: r["index"])
        ok = [r for r in recs if r["metrics"] is not None]
        iae = np.array([r["metrics"]["iae"] for r in ok]) if ok else np.zeros((0, 0))
        band = [r["metrics"]["band_rad"] for r in ok]
        left = [any(p is None or p > b for p in r["metrics"]["peak_after"]) for r, b in zip(ok, band)]
        entry = {
            # as runs.csv names it: the scenario's position on the command line (from 0) and its name
            "scenario": recs[0]["scenario"],
            "name": recs[0]["name"],
            "runs": len(recs),
            "failed": sum(1 for r in recs if r["metrics"] is None),
            "diverged_share": sum(1 for r in recs if r.get("diverged")) / len(recs),
            "failed_share": sum(1 for r in recs if r["metrics"] is None) / len(recs),
            "left_band_share": (sum(left) / len(recs)) if recs else 0.0,
            # runs whose window after t_settle is too short for its RMS and peak (compute_metrics' warning)
            "short_windows": sum(1 for r in ok if not r["metrics"].get("window_ok", True)),
            "errors": {str(r["index"]): r["error"] for r in recs if r["error"]},
        }
        if iae.size:
            entry.update(
                {
                    "iae_mean": iae.mean(axis=0).tolist(),
                    "iae_median": np.median(iae, axis=0).tolist(),
                    "iae_p95": np.percentile(iae, 95, axis=0).tolist(),
                    "iae_worst": iae.max(axis=0).tolist(),
                }
            )
        if ok:
            entry["metrics"] = {name: _statistics([r["metrics"].get(name) for r in ok]) for name in SUMMARIZED}
        groups[key] = entry
    summary["scenarios"] = groups
    return summary


def write_runs_csv(path: Path, records: Sequence[dict[str, Any]], variations: Sequence[Variation]) -> None:
    """``runs.csv``: one row per run, its sampled parameters and every metric (per joint, and the tool's).

    Columns: scenario, name, index, seed, error, diverged, the sampled values (by key), then
    ``METRIC_jN`` per joint and the tool's metrics; a missing value (a run that failed, a time
    never reached) is an empty cell.
    """
    import csv
    import io

    records = sorted(records, key=lambda r: (r["scenario"], r["index"]))
    n = max((len(r["metrics"]["iae"]) for r in records if r.get("metrics")), default=0)
    metric_cols = []
    for name in SUMMARIZED:
        metric_cols += [name] if name.startswith("tool_") else [f"{name}_j{j + 1}" for j in range(n)]
    keys = [v.key for v in variations]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scenario", "name", "index", "seed", "error", "diverged", *keys, *metric_cols])

    def cell(x: Any) -> str:
        return "" if x is None else format(float(x), ".9g")

    for r in records:
        m = r.get("metrics") or {}
        seed = r.get("overrides", {}).get("seed", "")
        row = [r["scenario"], r["name"], r["index"], seed, r.get("error", ""), bool(r.get("diverged"))]
        row += [cell(r.get("values", {}).get(k)) for k in keys]
        for name in SUMMARIZED:
            value = m.get(name)
            if name.startswith("tool_"):
                row.append(cell(value))
            else:
                values = list(value) if value is not None else [None] * n
                row += [cell(x) for x in values + [None] * (n - len(values))]
        w.writerow(row)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(buf.getvalue(), encoding="utf-8")
    tmp.replace(path)


def _label(name: str, width: int = 16) -> str:
    """A scenario's full name for a figure, wrapped on several lines rather than cut."""
    import textwrap

    return "\n".join(textwrap.wrap(name, width, break_on_hyphens=True, break_long_words=True)) or name


def _write_summary_csv(path: Path, summary: dict[str, Any]) -> None:
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scenario", "name", "statistic", "joint", "value"])  # scenario and name as in runs.csv
    for entry in summary["scenarios"].values():
        label = [entry["scenario"], entry["name"]]
        for stat in ("iae_mean", "iae_median", "iae_p95", "iae_worst"):
            for j, value in enumerate(entry.get(stat, [])):
                w.writerow([*label, stat, f"j{j + 1}", f"{value:.9g}"])
        for name, stats in entry.get("metrics", {}).items():
            if name == "iae" or not stats:
                continue  # the IAE's rows are above
            for stat in STATISTICS:
                values = stats[stat]
                joints = ["tool"] if name.startswith("tool_") else [f"j{j + 1}" for j in range(len(values))]
                for joint, value in zip(joints, values):
                    w.writerow([*label, f"{name}_{stat}", joint, "" if value is None else format(value, ".9g")])
        for stat in ("diverged_share", "failed_share", "left_band_share"):
            w.writerow([*label, stat, "", f"{entry[stat]:.6g}"])
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(buf.getvalue(), encoding="utf-8")
    tmp.replace(path)


def _plots(out: Path, plan: Sequence[dict[str, Any]], variations: Sequence[Variation]) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from sensorless_ctrl.plots import save_figure

    records = [r for r in _load_records(out, plan) if r["metrics"] is not None]
    if not records:
        return
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    names = sorted({f"{r['scenario']:02d}_{r['name']}" for r in records})
    n_joints = len(records[0]["metrics"]["iae"])
    fig, axes = plt.subplots(1, n_joints, figsize=(3 * n_joints, 3.5), squeeze=False)
    for j, ax in enumerate(axes[0]):
        data = [[r["metrics"]["iae"][j] for r in records if f"{r['scenario']:02d}_{r['name']}" == nm] for nm in names]
        ax.boxplot(data)
        ax.set_xticks(range(1, len(names) + 1), [_label(nm[3:]) for nm in names], rotation=30, ha="right", fontsize=7)
        ax.set_title(f"joint {j + 1}")
        ax.set_ylabel("IAE [rad·s]")
    fig.suptitle("IAE distributions over the sweep")
    fig.tight_layout()
    save_figure(fig, fig_dir / "iae_distributions.png")
    for v in variations:
        fig, axes = plt.subplots(1, n_joints, figsize=(3 * n_joints, 3.2), squeeze=False)
        for j, ax in enumerate(axes[0]):
            for nm in names:
                pts = [
                    (r["values"][v.key], r["metrics"]["iae"][j])
                    for r in records
                    if f"{r['scenario']:02d}_{r['name']}" == nm
                ]
                xs, ys = zip(*pts)
                ax.plot(xs, ys, "o", ms=3, label=nm[3:])
            ax.set_xlabel(v.key)
            ax.set_title(f"joint {j + 1}")
            ax.set_ylabel("IAE [rad·s]")
        axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        save_figure(fig, fig_dir / f"iae_vs_{_slug(v.key)}.png")
