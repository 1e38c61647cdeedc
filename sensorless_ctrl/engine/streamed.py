"""Runs whose metrics are accumulated inside the compiled rollout: no history leaves the library.

:func:`streamed_runs_batch` (and :func:`streamed_metrics_batch`) make each sample's inputs in C
(:mod:`sensorless_ctrl.engine.feed`), value for value those of ``prepare_run``, and sum the
metrics as the loop runs, so that a run's memory is that of its inputs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.engine.rollout import CompiledEngine
from sensorless_ctrl.engine.runs import engine_for, initial_states, sample_inputs, timed_runs
from sensorless_ctrl.errors import (
    InvalidParameterError,
    NotCompilableError,
    SimulationDivergedError,
)
from sensorless_ctrl.metrics import CHATTER_CUTOFF_HZ, MIN_WINDOW_S, MIN_WINDOW_SAMPLES, Metrics, chatter_filter
from sensorless_ctrl.run import Run, RunPlan, plan_run, prepare_run

__all__ = [
    "StreamedRun",
    "streamed_metrics_batch",
    "streamed_runs_batch",
]


@dataclass(frozen=True)
class StreamedRun:
    """What :func:`streamed_runs_batch` accumulates for one run.

    Attributes:
        metrics: Its :class:`~sensorless_ctrl.metrics.Metrics`.
        convergence_by_band: Band [rad] → the convergence time per joint at that band [s] (nan: never).
        held_peak: max |e| over the joints and the samples from ``held_from_s`` on [rad] (None: none).
        envelope: max |e| over each envelope window, (windows + 1, nv), the first row |e| at t = 0
            (None without windows).
        envelope_t: The time of each envelope row: t = 0, then each window's last sample [s].
        qd0: The reference configuration at t = 0.
        history: With ``history_every`` = N, the outputs at samples 0, N, 2N, … (the histories'
            rows that :meth:`~sensorless_ctrl.simulate.SimulationResult.decimated` keeps): ``t_s``
            and the sample function's outputs by name (``q``, ``v``, ``tau``, ``y``, ``q_hat``,
            ``v_hat``, ``e``, ``p``, ``pd``, …; see its layout); None without.
    """

    metrics: Metrics
    convergence_by_band: dict[float, list[float]]
    held_peak: float | None
    envelope: np.ndarray | None
    envelope_t: np.ndarray | None
    qd0: np.ndarray
    history: dict[str, np.ndarray] | None = None


def streamed_metrics_batch(
    runs: Sequence[Run],
    scoring: Sequence[tuple[float, float]],
    *,
    h_s: float | None = None,
    Ts_s: float | None = None,
    velocity_bound: float = 1e3,
    chunk: int = 10_000,
    lanes: int | None = None,
) -> list[Metrics | SimulationDivergedError]:
    """The runs' metrics, accumulated inside the compiled rollout: no history is kept.

    The same runs as :func:`simulate_compiled_batch`, scored each as
    :func:`~sensorless_ctrl.metrics.compute_metrics` scores its result (with the robot: the
    tool-position metrics too), but the metrics are summed in the generated C as the loop runs
    (:func:`~sensorless_ctrl.native.batched_c.acc_offsets`), so a run's outputs never leave the
    library: its memory is that of its inputs. A divergence (a speed above the bound, or a
    non-finite output) is detected there too, with its time and joint (the error's ``joint``).

    Args:
        runs: The runs (sharing one library).
        scoring: Per run, (band [rad], t_settle [s]) as :func:`compute_metrics` takes them.
        h_s: RK4 step [s] of every run (default: the runs' own, which must agree).
        Ts_s: Sample time [s] of every run (default: the runs' own).
        velocity_bound: A joint speed above this [rad/s] (or a non-finite output) stops a run.
        chunk: Samples per call of the rollout.
        lanes: Runs advanced together (as for :func:`simulate_compiled_batch`).

    Returns:
        Per run, its :class:`~sensorless_ctrl.metrics.Metrics`, or the
        :class:`SimulationDivergedError` it met (without a partial result).
    """
    outs = streamed_runs_batch(
        runs, scoring, h_s=h_s, Ts_s=Ts_s, velocity_bound=velocity_bound, chunk=chunk, lanes=lanes
    )
    return [o.metrics if isinstance(o, StreamedRun) else o for o in outs]


def streamed_runs_batch(
    runs: Sequence[Run],
    scoring: Sequence[tuple[float, float]],
    *,
    bands: Sequence[float] = (),
    held_from_s: float = float("inf"),
    envelope_s: float = 0.0,
    h_s: float | None = None,
    Ts_s: float | None = None,
    velocity_bound: float = 1e3,
    chunk: int = 10_000,
    lanes: int | None = None,
    history_every: int = 0,
) -> list[StreamedRun | SimulationDivergedError]:
    """:func:`streamed_metrics_batch`, with more accumulated per run (see :class:`StreamedRun`).

    Args:
        runs: The runs (sharing one library).
        scoring: Per run, (band [rad], t_settle [s]).
        bands: More bands [rad] (at most :data:`~sensorless_ctrl.native.batched_c.MAX_BANDS`) to
            give the convergence time at, as :func:`~sensorless_ctrl.metrics.convergence_time`.
        held_from_s: Start of the window of :attr:`StreamedRun.held_peak` [s].
        envelope_s: Length of the envelope's windows [s] (0: no envelope); a window is
            ``round(envelope_s / Ts)`` samples, from the second sample on, whole windows only.
        h_s: RK4 step [s] of every run (default: the runs' own, which must agree).
        Ts_s: Sample time [s] of every run (default: the runs' own).
        velocity_bound: A joint speed above this [rad/s] (or a non-finite output) stops a run.
        chunk: Samples per call of the rollout.
        lanes: Runs advanced together (as for :func:`simulate_compiled_batch`).
        history_every: Keep the outputs of every N-th sample (0: none), :attr:`StreamedRun.history`;
            a run's memory is then that of its kept samples.
    """
    from sensorless_ctrl.native.batched_c import MAX_BANDS, N_PAR, PAR_ROWS, acc_offsets

    runs = list(runs)
    if len(scoring) != len(runs):
        raise InvalidParameterError("scoring", len(scoring), f"one (band, t_settle) per run ({len(runs)})")
    if len(bands) > MAX_BANDS:
        raise InvalidParameterError("bands", list(bands), f"at most {MAX_BANDS} bands")
    every = history_every
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 0:
        raise InvalidParameterError("history_every", every, "a whole number of samples >= 0 (0: no history)")
    every = int(every)
    if not runs:
        return []
    from sensorless_ctrl.engine.feed import LaneFeed, lane_arrays, supported

    runs, h_s = timed_runs(runs, h_s, Ts_s)
    plans = [plan_run(r) for r in runs]
    engine = engine_for(runs, h_s, plans[0].m, lanes)
    lanes = engine.lanes
    rollout = engine.rollout
    if not rollout.n_acc:
        raise NotCompilableError(runs[0].controller, "this compiled library has no streamed metrics")
    robot = runs[0].plant.robot
    nv = robot.nv
    off = acc_offsets(nv)
    if rollout.n_acc != max(b for _, b in off.values()):  # a library of another layout: the key missed it
        raise NotCompilableError(runs[0].controller, "the compiled library's accumulators are of another version")
    row = {name: i for i, name in enumerate(PAR_ROWS)}
    out: list[StreamedRun | SimulationDivergedError] = []
    chunk = max(1, int(chunk))
    for g in range(0, len(runs), lanes):
        group = list(range(g, min(g + lanes, len(runs))))
        members = group + [group[-1]] * (lanes - len(group))
        n_samples = np.array([plans[i].K + 1 for i in members], dtype=np.int64)
        total = int(n_samples.max())
        # Inputs made in C, fed a block at a time (engine.feed); runs whose inputs C does not make
        # (a noise or disturbance of one's own, many payload switches) are fed whole-run arrays.
        streams = rollout.streams and all(supported(runs[i].plant, plans[i], rollout.gaussian) for i in group)
        feeds: list[LaneFeed] = []
        made: dict[int, np.ndarray] = {}
        for lane, i in enumerate(members):
            r = runs[i]
            if streams:
                feeds.append(LaneFeed(r.plant, r.reference, plans[i], r.seed, h_s, draws=lane < len(group)))
            elif i not in made:
                prep = prepare_run(r)
                made[i] = sample_inputs(prep, r.plant, total)
        x = initial_states(engine, [runs[i] for i in members], [plans[i] for i in members])
        par = np.zeros((N_PAR, lanes))
        steps = np.zeros(lanes, dtype=np.int64)
        for lane, i in enumerate(members):
            band, t_settle = scoring[i]
            plan = plans[i]
            par[row["band"], lane] = band
            par[row["start"], lane] = min(t_settle, plan.K * plan.Ts_s)
            par[row["vb2"], lane] = velocity_bound**2
            par[row["held_start"], lane] = held_from_s
            par[row["n_bands"], lane] = len(bands)
            if envelope_s > 0:
                steps[lane] = max(1, round(envelope_s / plan.Ts_s))
                par[row["env_step"], lane] = steps[lane]
                par[row["env_rows"], lane] = plan.K // steps[lane] + 1
            hp = chatter_parameters(plan.Ts_s)
            if hp is not None:
                for name, value in zip(("hp_b0", "hp_b1", "hp_b2", "hp_a1", "hp_a2", "hp_z1", "hp_z2"), hp):
                    par[row[name], lane] = value
            par[len(PAR_ROWS) : len(PAR_ROWS) + len(bands), lane] = bands
        env = None
        if envelope_s > 0:
            env = np.zeros((int(par[row["env_rows"]].max()), nv, lanes))
        acc = np.zeros((rollout.n_acc, lanes))
        acc[off["BAD_K"][0]] = -1.0
        kept: list[np.ndarray] = []  # the outputs of every `every`-th sample, chunk by chunk
        for c in range(0, total, chunk):
            n = min(chunk, total - c)
            if streams:
                for feed in feeds:
                    feed.block(c, c + chunk)
                Y = np.empty((-(-(c + n) // every) - -(-c // every), engine.n_out, lanes)) if every else None
                x = rollout.stream(x, c, n, lane_arrays(feeds), par, acc, env, None if Y is None else (Y, every))
                if Y is not None:
                    kept.append(Y)
            else:
                U = np.stack([made[i][c : c + n] for i in members], axis=2)
                x, Y = rollout.with_metrics(x, U, acc, c, n_samples, par, store=bool(every), env=env)
                if every:
                    kept.append(Y[(c + np.arange(n)) % every == 0])
        history = np.concatenate(kept) if kept else None
        for lane, i in enumerate(group):
            plan = plans[i]
            metrics = _streamed(acc[:, lane], off, plan, par[:, lane], scoring[i][0], velocity_bound)
            if isinstance(metrics, SimulationDivergedError):
                out.append(metrics)
                continue
            envelope = envelope_t = None
            if env is not None:
                n_rows, step = int(par[row["env_rows"], lane]), int(steps[lane])
                envelope = env[:n_rows, :, lane].copy()
                envelope_t = np.append(0.0, np.arange(step, 1 + (n_rows - 1) * step, step) * plan.Ts_s)
            run_out = _extras(acc[:, lane], off, plan, metrics, bands, nv, envelope, envelope_t)
            if history is not None:
                rows = plan.K // every + 1  # samples 0, every, ... up to the run's last
                run_out = dataclasses.replace(run_out, history=_history(history[:rows, :, lane], engine, plan, every))
            out.append(run_out)
    return out


def _history(Y: np.ndarray, engine: CompiledEngine, plan: RunPlan, every: int) -> dict[str, np.ndarray]:
    """The kept samples' outputs by name (the sample function's layout), and their times."""
    out = {"t_s": np.arange(0, plan.K + 1, every) * plan.Ts_s}
    for name, (a, b) in engine.layout.items():
        if name.startswith("y.") and name not in ("y.plant", "y.law"):
            out[name[2:]] = np.ascontiguousarray(Y[:, a:b])
    return out


def _extras(
    acc: np.ndarray,
    off: dict[str, tuple[int, int]],
    plan: RunPlan,
    metrics: Metrics,
    bands: Sequence[float],
    nv: int,
    envelope: np.ndarray | None,
    envelope_t: np.ndarray | None,
) -> StreamedRun:
    def slot(name: str) -> np.ndarray:
        a, b = off[name]
        return acc[a:b]

    t0 = 0.0
    by_band = {}
    for k, band in enumerate(bands):
        part = slice(k * nv, (k + 1) * nv)
        ever, last, conv = slot("BC_EVER")[part], slot("BC_OUT")[part], slot("BC_CONV")[part]
        by_band[float(band)] = np.where(ever == 0.0, t0, np.where(last != 0.0, np.nan, conv)).tolist()
    held = float(slot("K_HELD")[0]) if slot("N_HELD")[0] > 0 else None
    return StreamedRun(metrics, by_band, held, envelope, envelope_t, plan.qd0.copy())


def _streamed(
    acc: np.ndarray, off: dict[str, tuple[int, int]], plan: RunPlan, par: np.ndarray, band: float, bound: float
) -> Metrics | SimulationDivergedError:
    def slot(name: str) -> np.ndarray:
        a, b = off[name]
        return acc[a:b]

    if slot("BAD_K")[0] >= 0:
        k = int(slot("BAD_K")[0])
        j = int(slot("BAD_J")[0])
        # The history path's words; the joint (the fastest, or the first non-finite output) is an attribute.
        reason = (
            f"|v| = {slot('BAD_V')[0]:.3g} rad/s exceeds the bound {bound:g} rad/s"
            if slot("BAD_WHY")[0] == 1.0
            else "the state or the torque became non-finite"
        )
        error = SimulationDivergedError(min(k, plan.K) * plan.Ts_s, reason, None)
        error.joint = j  # type: ignore[attr-defined]  # the fastest joint, or the first bad output
        return error
    n = slot("N_AFTER")[0]
    start = float(par[1])
    conv = np.where(slot("EVER_OUT") == 0.0, 0.0, np.where(slot("OUT_LAST") != 0.0, np.nan, slot("CONV")))
    window_s = float(plan.K * plan.Ts_s - start)
    return Metrics(
        iae=slot("S_IAE").tolist(),
        ise=slot("S_ISE").tolist(),
        itae=slot("S_ITAE").tolist(),
        rms_after=np.sqrt(slot("R_E") / n).tolist(),
        peak_after=slot("K_E").tolist(),
        convergence_time_s=conv.tolist(),
        effort=slot("S_EFF").tolist(),
        tv_tau=slot("S_TV").tolist(),
        peak_tau=slot("K_TAU").tolist(),
        rms_est_q_after=np.sqrt(slot("R_EQ") / n).tolist(),
        rms_est_v_after=np.sqrt(slot("R_EV") / n).tolist(),
        peak_est_v_after=slot("K_EV").tolist(),
        band_rad=float(band),
        t_settle_s=start,
        window_s=window_s,
        window_ok=bool(window_s >= MIN_WINDOW_S and n >= MIN_WINDOW_SAMPLES),
        tool_iae_mm_s=float(slot("T_IAE")[0]),
        tool_rms_after_mm=float(np.sqrt(slot("T_R")[0] / n)),
        tool_peak_after_mm=float(slot("T_K")[0]),
        **_chatter(slot, plan),
    )


def chatter_parameters(Ts_s: float) -> tuple[float, ...] | None:
    """The chattering high-pass's (b0, b1, b2, a1, a2, z1, z2) at ``Ts_s`` (None: sampled too slowly for it)."""
    if not 0 < CHATTER_CUTOFF_HZ < 0.45 / Ts_s:
        return None
    b, a, zi = chatter_filter(Ts_s)
    return (float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]), float(zi[0]), float(zi[1]))


def _chatter(slot: Callable[[str], np.ndarray], plan: RunPlan) -> dict[str, Any]:
    """The streamed chattering fields of :class:`Metrics`, as compute_metrics has them."""
    n = float(slot("C_N")[0])
    if n < 3 or chatter_parameters(plan.Ts_s) is None:
        return {}
    span = plan.K * plan.Ts_s - float(slot("C_T0")[0])
    dt = plan.Ts_s
    return {
        "chatter_e_rad": np.sqrt(2.0 * slot("C_E2") / n).tolist(),
        "chatter_tau_nm": np.sqrt(2.0 * slot("C_T2") / n).tolist(),
        "chatter_hz": (slot("C_ZC") / (2.0 * span) if span > 0 else 0.0 * slot("C_ZC")).tolist(),
        "chatter_power_rad2_s2": (slot("C_DE2") / ((n - 1) * dt * dt)).tolist(),
        "chatter_tv_tau_per_s": (slot("C_TV") / span if span > 0 else 0.0 * slot("C_TV")).tolist(),
    }
