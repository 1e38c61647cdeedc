"""The compiled closed-loop engine: one control sample as a CasADi function, written out as C for B runs at once.

One sample of the loop (measurement, observer, controller, saturation, then ``m`` RK4 steps
of the plant with the payload and the disturbance as inputs) is a CasADi function of the
state x = (q, v, the plant's link inertias, observer state, controller state) and of the
sample's inputs (noise, reference, payload per step, disturbance on the half-step grid). It
is traced from the very code the Python engine runs (:func:`build_sample_function`), in two
parts (:func:`build_sample_parts`): the law's and the plant's, whose objects are compiled once
per plant and linked into every law's library.
:mod:`sensorless_ctrl.native.batched_c` writes its instructions out as C that advances B runs
at once (one vector instruction per operation, across runs), with the time loop in C; the
library is compiled with the system compiler and cached on disk by a hash of everything it was
built from, so the second run does not compile again. A run is a few calls of the library (one
per ``chunk`` samples, 10 000 by default), with the divergence check and the progress report
between calls. :func:`simulate_compiled_batch` runs several runs that share a library B at a
time; a run's numbers do not depend on the batch it is computed in.

The time-varying inputs are those of :func:`sensorless_ctrl.simulate.prepare_run`, the same
arrays as the Python engine, drawn from the same seeded generators; a streamed run
(:func:`streamed_runs_batch`) has them made inside the rollout instead, value for value
(:mod:`sensorless_ctrl.engine.feed`).

The engine's parts, one concept each: :mod:`~sensorless_ctrl.engine.rollout` (the library through
ctypes), :mod:`~sensorless_ctrl.engine.library` (tracing, keys, the cache),
:mod:`~sensorless_ctrl.engine.runs` (runs and batches) and :mod:`~sensorless_ctrl.engine.streamed`
(metrics streamed in the rollout); this module gathers their names.
"""

from __future__ import annotations

from sensorless_ctrl.engine.library import (
    LANES,
    SampleParts,
    build_sample_function,
    build_sample_parts,
    get_engine,
    law_signature,
    library_key,
    preferred_lanes,
)
from sensorless_ctrl.engine.rollout import BatchedRollout, CompiledEngine
from sensorless_ctrl.engine.runs import (
    CompiledRun,
    engine_for,
    initial_states,
    run_compiled,
    sample_inputs,
    simulate_compiled,
    simulate_compiled_batch,
    timed_runs,
)
from sensorless_ctrl.engine.streamed import StreamedRun, streamed_metrics_batch, streamed_runs_batch
from sensorless_ctrl.native.plant_part import cache_dir, model_signature
from sensorless_ctrl.run import Run
from sensorless_ctrl.symbolic.dynamics import model_inertias

#: Older names of these (tests and benchmarks reach them).
_BatchedRollout = BatchedRollout
_engine_for = engine_for
_initial_states = initial_states

__all__ = [
    "LANES",
    "BatchedRollout",
    "CompiledEngine",
    "CompiledRun",
    "Run",
    "SampleParts",
    "StreamedRun",
    "build_sample_function",
    "build_sample_parts",
    "cache_dir",
    "engine_for",
    "get_engine",
    "initial_states",
    "law_signature",
    "library_key",
    "model_inertias",
    "model_signature",
    "preferred_lanes",
    "run_compiled",
    "sample_inputs",
    "simulate_compiled",
    "simulate_compiled_batch",
    "streamed_metrics_batch",
    "streamed_runs_batch",
    "timed_runs",
]
