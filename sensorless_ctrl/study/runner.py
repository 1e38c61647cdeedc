"""The study's runs: cases on the paper's geometry, batched on the compiled engine, kept on disk.

A case is one scenario change of a ``paper_geometry_*`` scenario (path, controller label, overrides); its
record holds the metrics, the convergence time per band and the |e| envelope from which every
verdict is recomputed, all accumulated inside the compiled rollout
(:func:`~sensorless_ctrl.engine.compiled.streamed_runs_batch`; the same record as :func:`_record`
makes from the histories, which a test checks). Cases that share one compiled library (same laws
and gains, any noise, seed, masses, offsets, disturbances) advance together in one batched
rollout, as many as the machine's vector registers hold
(:func:`~sensorless_ctrl.engine.compiled.preferred_lanes`; one or two alone); a lane computes
exactly what a single run computes, so a record does not depend on the batch it ran in.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._workers import WorkerPool
from sensorless_ctrl.batch import Member, RecordStore, execute
from sensorless_ctrl.cluster import DaskPool
from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.references.task import SPLINE_MODULE
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.study.paper import DO, DO_LEVANT, STA

__all__ = [
    "BANDS_RAD",
    "COST",
    "ENVELOPE_WINDOW_S",
    "HELD_FROM_S",
    "T_STEADY_S",
    "Runner",
    "base_scenario",
    "case",
    "run_cases",
    "run_cases_costed",
    "unrun_stage",
]

#: Bands of the stored per-band convergence times [rad] (the verdicts use the envelope, at any band).
BANDS_RAD = (1e-3, 2e-3, 3e-3, 4e-3, 5e-3)
T_STEADY_S = 3.0
#: Start of the window whose largest |e| a record keeps (``band_held_after_2s``): DO-CTC's "about 2 s" [s].
HELD_FROM_S = 2.0
#: Window of the stored |e| envelope (max over each window) [s]; the convergence times of the verdicts use it.
ENVELOPE_WINDOW_S = 0.02
_CONTROLLER_FILES = {STA: "super_twisting", DO: "do_ctc", DO_LEVANT: "do_ctc"}


@functools.lru_cache(maxsize=16)
def base_scenario(path: str, label: str) -> Scenario:
    """The paper-geometry scenario of a path and controller label, on the compiled engine (made once per process)."""
    scenario = load_scenario(PAPER_SCENARIO_DIR / f"paper_geometry_{path}_{_CONTROLLER_FILES[label]}.toml")
    changes: dict[str, Any] = {"engine": "compiled", "metrics.t_settle_s": T_STEADY_S}
    if label == DO_LEVANT:
        changes.update({"observer.name": "levant", "observer.params": {}})
    return scenario.with_overrides(changes)


def case(group: str, path: str, label: str, overrides: dict[str, Any], **info: Any) -> dict[str, Any]:
    """One run of the study; its key is the hash of everything that defines it."""
    body = {"group": group, "path": path, "label": label, "overrides": overrides, "info": info}
    key = hashlib.sha256(json.dumps(body, sort_keys=True, default=float).encode()).hexdigest()[:16]
    return {**body, "key": key}


def _record(c: dict[str, Any], result: Any, error: BaseException | None, wall_s: float) -> dict[str, Any]:
    """A case's record from its result (or the error it met): metrics, per-band times, |e| envelope."""
    from sensorless_ctrl.errors import SimulationDivergedError
    from sensorless_ctrl.metrics import compute_metrics, convergence_time

    record: dict[str, Any] = {k: c[k] for k in ("key", "group", "path", "label", "info")}
    record.update(diverged=False, diverged_at_s=None, error="", metrics=None)
    if isinstance(error, SimulationDivergedError):
        record.update(diverged=True, diverged_at_s=float(error.time_s), error=str(error))
    elif error is not None:
        record["error"] = f"{type(error).__name__}: {error}"
    else:
        m = compute_metrics(result, BANDS_RAD[-1], T_STEADY_S).to_dict()
        t, e = result.t_s, result.e
        m["convergence_by_band"] = {
            f"{b:g}": [None if not np.isfinite(x) else float(x) for x in convergence_time(t, e, b)] for b in BANDS_RAD
        }
        after2 = t >= HELD_FROM_S
        m["band_held_after_2s"] = float(np.abs(e[after2]).max()) if after2.any() else None
        m["theta0_d"] = result.qd[0].tolist()
        step = max(1, round(ENVELOPE_WINDOW_S / (t[1] - t[0])))
        n = (len(t) - 1) // step
        window = np.abs(e[1 : 1 + n * step]).reshape(n, step, -1).max(axis=1)  # max |e| over each window
        record["envelope"] = np.vstack([np.abs(e[:1]), window]).round(8).tolist()
        record["envelope_t"] = np.append(t[0], t[step : 1 + n * step : step]).round(6).tolist()
        record["metrics"] = m
    record["wall_s"] = wall_s
    return record


def _record_streamed(c: dict[str, Any], run: Any, wall_s: float) -> dict[str, Any]:
    """:func:`_record` of a run whose record was accumulated inside the rollout (the same record)."""
    import dataclasses

    record: dict[str, Any] = {k: c[k] for k in ("key", "group", "path", "label", "info")}
    record.update(diverged=False, diverged_at_s=None, error="", metrics=None)
    # compute_metrics without the robot, as _record scores a result: no tool-position metrics
    metrics = dataclasses.replace(run.metrics, tool_iae_mm_s=None, tool_rms_after_mm=None, tool_peak_after_mm=None)
    m = metrics.to_dict()
    m["convergence_by_band"] = {
        f"{b:g}": [None if not np.isfinite(x) else float(x) for x in run.convergence_by_band[b]] for b in BANDS_RAD
    }
    m["band_held_after_2s"] = run.held_peak
    m["theta0_d"] = run.qd0.tolist()
    record["envelope"] = run.envelope.round(8).tolist()
    record["envelope_t"] = run.envelope_t.round(6).tolist()
    record["metrics"] = m
    record["wall_s"] = wall_s
    return record


def _scenario_of(c: dict[str, Any]) -> Scenario:
    return base_scenario(c["path"], c["label"]).with_overrides(c["overrides"])


#: The key of a record's cost in the process that ran it (CPU and rollout seconds, run-steps, lanes),
#: taken off by :meth:`Runner.run` for its stage table: never stored, so records do not change.
COST = "_cost"


def run_cases(cases: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records of ``cases`` (in a worker or in-process): those sharing a library run batched (:func:`execute`)."""
    records = run_cases_costed(cases)
    for record in records:
        record.pop(COST, None)
    return records


def run_cases_costed(cases: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`run_cases`, each record carrying its share of the batch's cost under :data:`COST`."""
    from sensorless_ctrl.engine.compiled import StreamedRun, streamed_runs_batch

    cpu0 = time.process_time()
    rollout = {"s": 0.0, "lanes": 0, "batches": 0}

    def batch(members: list[Member], lanes: int) -> list[Any]:
        start = time.perf_counter()
        try:
            return _batch(members, lanes)
        finally:
            rollout["s"] += time.perf_counter() - start
            rollout["lanes"] += lanes
            rollout["batches"] += 1

    def _batch(members: list[Member], lanes: int) -> list[Any]:
        runs = [m.run for m in members]
        try:
            # The records are accumulated inside the rollout (metrics, per-band times, envelope): no history.
            return list(
                streamed_runs_batch(
                    runs,
                    [(BANDS_RAD[-1], T_STEADY_S)] * len(runs),
                    bands=BANDS_RAD,
                    held_from_s=HELD_FROM_S,
                    envelope_s=ENVELOPE_WINDOW_S,
                    lanes=lanes,
                )
            )
        except SensorlessCtrlError as exc:  # e.g. no C compiler: every member records why
            return [exc] * len(members)

    def finish(m: Member, out: Any, wall_s: float) -> dict[str, Any]:
        if isinstance(out, StreamedRun):
            return _record_streamed(cases[m.index], out, wall_s)
        return _record(cases[m.index], None, out, wall_s)

    def alone(
        i: int, scenario: Scenario | None, built: Any, error: SensorlessCtrlError | None, wall_s: float
    ) -> dict[str, Any]:
        if error is not None or scenario is None:
            return _record(cases[i], None, error, wall_s)
        start = time.perf_counter() - wall_s
        try:  # parts that do not compile: run alone, so that the record says why it failed
            return _record(cases[i], scenario.run_built(built), None, time.perf_counter() - start)
        except SensorlessCtrlError as exc:
            return _record(cases[i], None, exc, time.perf_counter() - start)

    def fallback(m: Member, error: SensorlessCtrlError, wall_s: float) -> dict[str, Any]:
        return _record(cases[m.index], None, error, wall_s)

    records = execute(cases, _scenario_of, batch=batch, finish=finish, alone=alone, fallback=fallback)
    cpu = time.process_time() - cpu0
    n = max(1, len(records))
    for record, c in zip(records, cases):
        record[COST] = {
            "cpu_s": cpu / n,
            "rollout_s": rollout["s"] / n,
            "run_steps": _run_steps(c),
            "batched": rollout["batches"] > 0,
            "lanes": rollout["lanes"] / max(1, rollout["batches"]),
        }
    return records


def _run_steps(c: dict[str, Any]) -> int:
    """A case's controller samples (duration / Ts), from its overrides and its base scenario (no validation)."""
    spec = base_scenario(c["path"], c["label"]).spec
    over = c["overrides"]
    return max(1, round(float(over.get("duration_s", spec.duration_s)) / float(over.get("Ts_s", spec.Ts_s))))


def _group_key(c: dict[str, Any]) -> str:
    """Cases with equal keys share a compiled library (what is not an input of the engine)."""
    over = c["overrides"]
    drive = [  # an actuator's structure (its values are inputs)
        over.get("plant.actuator.enabled"),
        over.get("plant.actuator.delay_samples"),
        bool(over.get("plant.actuator.time_constant_s")),
        over.get("plant.actuator.model_knows_armature"),
        over.get("plant.flexibility.enabled"),
    ]
    return json.dumps(
        [c["path"], c["label"], over.get("observer.params"), over.get("controller.params"), *drive], sort_keys=True
    )


def unrun_stage(name: str, t0: float, cpu0: float) -> dict[str, Any]:
    """A row of :meth:`Runner.stage_table` for work that is not runs (this process's wall and CPU since t0, cpu0)."""
    return {
        "stage": name,
        "runs": 0,
        "reused": 0,
        "run_steps": 0,
        "batched_share": 0.0,
        "mean_lanes": 0.0,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - cpu0,
        "rollout_s": 0.0,
        "rollout_bound_s": 0.0,
        "ratio": float("inf"),
        "us_per_run_step": 0.0,
    }


class Runner:
    """Runs cases on worker processes (or a Dask cluster), keeps every finished record on disk, and resumes from it.

    :meth:`run` returns a stage's records; :meth:`submit` starts several stages' runs at once
    without waiting, batched together where they share a library, so that the workers go from one
    stage's runs to the next without waiting for the study between them (a later :meth:`run` of
    those cases collects them).

    Args:
        folder: Where the records are kept (``records/``).
        workers: Local worker processes (1: in this process); ignored with ``scheduler``.
        progress: Called with (stage, fraction of its runs finished).
        scheduler: The address of a Dask scheduler to run on (:class:`~sensorless_ctrl.cluster.DaskPool`).
    """

    def __init__(
        self,
        folder: Path,
        workers: int,
        progress: Callable[[str, float], None] | None,
        scheduler: str | None = None,
    ) -> None:
        self.folder = folder
        self.workers = workers
        self.scheduler = scheduler
        self.progress = progress
        self.store = RecordStore(folder / "records")
        self.records_dir = self.store.folder
        self.pool: WorkerPool | DaskPool | None = None
        #: Per stage: runs (run and reused), run-steps, wall, CPU and rollout seconds (:meth:`stage_table`).
        self.stages: dict[str, dict[str, float]] = {}
        self._done: dict[str, dict[str, Any]] = {}  # records finished or read in this session, by key
        self._inflight: dict[Future[Any], list[str]] = {}  # submitted batches: their cases' keys
        self._stage_of: dict[str, str] = {}  # the stage a submitted case is counted in
        self._queued: dict[str, dict[str, Any]] = {}  # submitted cases not yet run (one process: run on demand)

    def _stored(self, key: str) -> dict[str, Any] | None:
        """The finished record of ``key``; None if there is none or it is damaged (it is run again)."""
        return self.store.load(key, lambda record: record.get("key") == key)

    def __enter__(self) -> Runner:
        if self.scheduler:
            self.pool = DaskPool(self.scheduler)
            self.workers = self.pool.workers
        elif self.workers > 1:
            self.pool = WorkerPool(self.workers, preload=(SPLINE_MODULE,))
        return self

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None:  # on an exception the workers are stopped; what is on disk stays
            self.pool.__exit__(*exc)

    def _cost(self, stage: str) -> dict[str, float]:
        return self.stages.setdefault(
            stage,
            {
                "runs": 0,
                "reused": 0,
                "run_steps": 0,
                "wall_s": 0.0,
                "cpu_s": 0.0,
                "rollout_s": 0.0,
                "batched": 0,
                "lane_sum": 0.0,
            },
        )

    def _batches(self, todo: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
        """Batches of at most :func:`preferred_lanes` cases that share a library, about as many per worker.

        The batches go in the order of their first case in ``todo``: stages submitted together
        finish in their order (the first is waited for first), whichever library their runs use.
        """
        groups: dict[str, list[tuple[int, dict[str, Any]]]] = {}
        for i, c in enumerate(todo):
            groups.setdefault(_group_key(c), []).append((i, c))
        from sensorless_ctrl.engine.compiled import preferred_lanes

        size = max(1, min(preferred_lanes(), -(-len(todo) // max(1, self.workers))))
        chunks = [g[i : i + size] for g in groups.values() for i in range(0, len(g), size)]
        return [[c for _, c in chunk] for chunk in sorted(chunks, key=lambda chunk: chunk[0][0])]

    def submit(self, stages: dict[str, Sequence[dict[str, Any]]]) -> None:
        """Start the runs of several stages now, in this order, without waiting for them.

        Stored records are read; the other cases are batched together across the stages (a lane
        computes what a single run does, so a record does not depend on its batch) and queued on
        the workers. Each case's cost is counted in the stage it was first submitted with.
        """
        todo: dict[str, dict[str, Any]] = {}
        for stage, cases in stages.items():
            cost = self._cost(stage)
            for c in cases:
                key = c["key"]
                if key in self._done or key in self._stage_of or key in todo:
                    continue
                record = self._stored(key)
                if record is not None:
                    self._done[key] = record
                    cost["reused"] += 1
                else:
                    todo[key] = c
                    self._stage_of[key] = stage
        if self.pool is None:
            self._queued.update(todo)
            return
        for batch in self._batches(list(todo.values())):
            self._inflight[self.pool.submit(run_cases_costed, batch)] = [c["key"] for c in batch]

    def _store(self, records: list[dict[str, Any]]) -> None:
        for record in records:
            spent = record.pop(COST, None)
            cost = self._cost(self._stage_of.get(record["key"], "unnamed"))
            if spent is not None:
                cost["runs"] += 1
                cost["run_steps"] += spent["run_steps"]
                cost["cpu_s"] += spent["cpu_s"]
                cost["rollout_s"] += spent["rollout_s"]
                cost["batched"] += int(spent["batched"])
                cost["lane_sum"] += spent["lanes"]
            self.store.store(record["key"], record)
            self._done[record["key"]] = record

    def run(self, stage: str, cases: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """The records of ``cases`` (stored ones are read, submitted ones collected, the others run), in their order.

        The stage's wall time is the time spent here: the study waiting for its runs. Runs
        submitted earlier with other stages may have gone on while an earlier stage was waited for.
        """
        start, cpu0 = time.perf_counter(), time.process_time()
        self.submit({stage: cases})
        cost = self._cost(stage)
        keys = list(dict.fromkeys(c["key"] for c in cases))
        missing = [k for k in keys if k not in self._done]

        def report() -> None:
            if self.progress is not None:
                self.progress(stage, 1.0 - len(missing) / max(1, len(keys)))

        report()
        if self.pool is None:
            batches = self._batches([self._queued.pop(k) for k in missing if k in self._queued])
            for batch in batches:
                self._store(run_cases_costed(batch))
                missing = [k for k in missing if k not in self._done]
                report()
        while missing:
            if not self._inflight:  # (cannot happen: every submitted case is stored, queued or running)
                raise RuntimeError(f"stage {stage!r}: {len(missing)} runs neither stored, queued nor running")
            finished, _ = wait(list(self._inflight), timeout=0.2, return_when=FIRST_COMPLETED)
            for fut in finished:
                self._inflight.pop(fut)
                self._store(fut.result())
            missing = [k for k in missing if k not in self._done]
            report()
        cost["wall_s"] += time.perf_counter() - start
        cost["cpu_s"] += time.process_time() - cpu0  # this process's part (in-process runs, reading records)
        return [self._done[c["key"]] for c in cases]

    def stage_table(self) -> list[dict[str, Any]]:
        """Per stage, as measured: runs run and reused, run-steps, wall, CPU and rollout time, and the rollout bound.

        The rollout bound is the stage's rollout time (inside the batched rollouts, summed over the
        processes) divided by the workers: the wall time the stage would take if nothing but its
        rollouts ran, on every worker at once. ``ratio`` is wall time over that bound.
        """
        out = []
        for stage, c in self.stages.items():
            bound = c["rollout_s"] / max(1, self.workers)
            out.append(
                {
                    "stage": stage,
                    "runs": int(c["runs"]),
                    "reused": int(c["reused"]),
                    "run_steps": int(c["run_steps"]),
                    "batched_share": c["batched"] / c["runs"] if c["runs"] else 0.0,
                    "mean_lanes": c["lane_sum"] / c["runs"] if c["runs"] else 0.0,
                    "wall_s": c["wall_s"],
                    "cpu_s": c["cpu_s"],
                    "rollout_s": c["rollout_s"],
                    "rollout_bound_s": bound,
                    "ratio": c["wall_s"] / bound if bound > 0 else float("inf"),
                    "us_per_run_step": 1e6 * c["rollout_s"] / c["run_steps"] if c["run_steps"] else 0.0,
                }
            )
        return out
