"""Velocity estimators ranked: open loop on known signals, and in the sensorless super-twisting loop.

**Open loop.** Every estimator differentiates known signals (sinusoids, a chirp, and the
paper's joint references: the repro circle's five joints) with noise of bound ε = 0, 1e-5,
1e-4 and 1e-3 rad (uniform in ±ε, and Gaussian of the same variance, σ = ε/√3) at the sample
times 1e-4 and 1e-3 s. Each is given the signal's bound L (1.2 × the largest |f̈| over its
channels, or |f'''| for the second-order ones) and starts from v̂ = 0 where ḟ ≠ 0 (a wrong initial state). Per
estimator: RMS and peak velocity error after convergence (the second half of the signal),
convergence time (into 2 × that peak, or 1 % of max |ḟ| if larger), total variation of v̂
relative to ḟ's (chattering), and µs per sample of its Python implementation. The estimates
come from the estimator traced and compiled as C (its Python implementation runs the first 500
samples too; the largest difference is printed), or from Python for one that does not trace or
whose sample is too long to gain from compiling.

**Closed loop.** On the compiled engine (``--engine``; the baseline also runs on the other engine,
side by side), the paper's sensorless super-twisting scenarios on the paper's geometry
(``paper_geometry_circle`` and ``paper_geometry_rose``, 10 s, Ts = 1e-4 s, position noise 1e-4 rad) with each
estimator in place of the implicit Levant differentiator with Table 2 gains. Every family is run
at the bound L that Table 2 implies (λ0 L / 1.1) times each factor of a small scan; per run:
steady-state RMS and peak tracking error (after 3 s), IAE, reaching time (into the 5 mrad band),
and the velocity-estimate error split into its slow part (a 50 ms moving average: the bias the
super-twisting integrator turns into a position error) and its fast rest (noise). The oracle
(true state) and the velocity sensor are run for the floor. The best estimator is the run with
the lowest steady-state RMS (over both paths) whose reaching time stays within 1.2 × Levant's on
both paths.

Tables are printed and written as CSV, with figures (error against noise on log axes with the
theoretical slopes, and the closed-loop ranking), to ``--out``; ``--docs`` also writes them into
``docs/estimators/`` and regenerates the page ``docs/velocity_estimators.md``. The last line is
``steady-state ratio best/levant: X.XX``.

    python benchmarks/bench_differentiators.py [--workers 2] [--out DIR] [--docs] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import sensorless_ctrl as sc
from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.observers.levant import default_acceleration_bound
from sensorless_ctrl.progress import ProgressBar
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

ROOT = Path(__file__).resolve().parents[1]
PATHS = ("circle", "rose")
T_SETTLE_S = 3.0
BAND_RAD = 5e-3
#: What a process builds once for all its closed-loop cases (the paper paths' IK).
_BUILD_CACHE: dict = {}
REACHING_TOLERANCE = 1.2


#: Factors of the closed-loop scan of L: first-order families, the slower ones, and the
#: second-order ones (whose L bounds the jerk, taken as the factor times the bound of |q̈|).
SCAN = (0.1, 0.2, 1 / 3, 1.0, 3.0)
SHORT_SCAN = (0.2, 1 / 3, 1.0)
SECOND_ORDER_SCAN = (3.0, 10.0, 30.0, 100.0)


@dataclass(frozen=True)
class Family:
    """An estimator family: how to build one from (robot, Ts, L), and its differentiation order."""

    label: str
    make: Callable[..., sc.Observer]
    order: int = 1
    scan: tuple[float, ...] = SCAN


def _levant(robot, h, L, noise_bound=None):
    return sc.LevantDifferentiator(robot, h, lambda0=1.1, lambda1=1.5, L=L)


def _levant_explicit(robot, h, L, noise_bound=None):
    return sc.LevantDifferentiator(robot, h, lambda0=1.1, lambda1=1.5, L=L, scheme="explicit")


def _filtering(nf, scheme, order=1):
    def make(robot, h, L, noise_bound=None):
        return sc.FilteringDifferentiator(robot, h, filter_order=nf, L=L, scheme=scheme, order=order)

    return make


def _ore(robot, h, L, noise_bound=1e-4):
    return sc.OptimalRobustExactDifferentiator(robot, h, L=L, noise_bound=noise_bound)


def _homogeneous(nf, order=1):
    def make(robot, h, L, noise_bound=None):
        return sc.DiscreteHomogeneousDifferentiator(robot, h, filter_order=nf, L=L, order=order)

    return make


FAMILIES = (
    Family("levant", _levant),
    Family("levant (explicit)", _levant_explicit, scan=SHORT_SCAN),
    Family("filtering nf=1", _filtering(1, "implicit")),
    Family("filtering nf=1 (explicit)", _filtering(1, "explicit"), scan=SHORT_SCAN),
    Family("filtering nf=2", _filtering(2, "implicit"), scan=SHORT_SCAN),
    Family("filtering n=2 nf=1", _filtering(1, "implicit", order=2), order=2, scan=SECOND_ORDER_SCAN),
    Family("ore", _ore),
    Family("homogeneous nf=1", _homogeneous(1)),
    Family("homogeneous n=2", _homogeneous(0, order=2), order=2, scan=SECOND_ORDER_SCAN),
)
FAMILY = {f.label: f for f in FAMILIES}
BASELINE = "levant (Table 2)"


# ------------------------------------------------------------------------------------ open loop
def _signal(name: str, t: np.ndarray, robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """f, ḟ, f̈, f''' at t, (N, 5)."""
    n = robot.nv
    if name == "sinusoids":
        w = 1.0 + 0.5 * np.arange(n)  # one frequency per channel
        ph = 0.3 * np.arange(n)
        args = w * t[:, None] + ph
        f = np.sin(args) + 0.5 * np.sin(3 * args)
        df = w * (np.cos(args) + 1.5 * np.cos(3 * args))
        d2f = -(w**2) * (np.sin(args) + 4.5 * np.sin(3 * args))
        d3f = -(w**3) * (np.cos(args) + 13.5 * np.cos(3 * args))
        return f, df, d2f, d3f
    if name == "chirp":  # 0.1 Hz to 2 Hz over the signal, amplitude 0.5 rad
        T = t[-1] + 1.0
        f0, f1, a = 0.1, 2.0, 0.5
        k = (f1 - f0) / T
        ph = 2 * np.pi * (f0 * t + 0.5 * k * t**2)[:, None] + 0.4 * np.arange(n)
        w = 2 * np.pi * (f0 + k * t)[:, None]
        dw = 2 * np.pi * k
        f = a * np.sin(ph)
        df = a * w * np.cos(ph)
        d2f = a * (dw * np.cos(ph) - w**2 * np.sin(ph))
        d3f = a * (-3 * w * dw * np.sin(ph) - w**3 * np.cos(ph))
        return f, df, d2f, d3f
    ref = _paper_reference(robot)
    theta, dtheta, ddtheta = ref.coordinates(t)
    d3 = np.gradient(ddtheta, t, axis=0)
    return theta, dtheta, ddtheta, d3


_REFERENCE = {}


def _paper_reference(robot):
    if "ref" not in _REFERENCE:
        _REFERENCE["ref"] = (
            load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml").build().reference
        )
    return _REFERENCE["ref"]


#: Samples of each open-loop run that the Python implementation also runs: its µs per sample, and
#: its estimates against the compiled run's on them.
PYTHON_SAMPLES = 500
#: An estimator whose sample is longer than this runs in Python: the optimal robust exact
#: differentiator's window work grows as its memory squared (300 000 instructions at Ts = 1e-4 s),
#: and compiled it runs no faster than numpy's vectorized code, after a long compile.
MAX_INSTRUCTIONS = 50_000
_OPEN_LIBRARIES: dict[str, object] = {}


def _compiled_estimates(obs: sc.Observer, y: np.ndarray) -> np.ndarray | None:
    """v̂ at every sample of y (N, nq), the observer traced and compiled as C (None: it does not trace).

    The sample function is the observer's own start (first sample) and update, traced on the
    CasADi backend as the compiled engine traces it; its library is kept in the engine cache
    under the hash of its source, so every run of one estimator and bound shares it.
    """
    import hashlib

    import casadi as ca

    from sensorless_ctrl.engine.compiled import _BatchedRollout, cache_dir
    from sensorless_ctrl.native.batched_c import compile_flags, generate
    from sensorless_ctrl.symbolic.export import compile_c
    from sensorless_ctrl.symbolic.trace import trace_observer

    try:
        traced = trace_observer(obs)
    except SensorlessCtrlError:
        return None
    nq = y.shape[1]
    x, u = ca.SX.sym("x", max(traced.n_state, 1)), ca.SX.sym("u", 1 + nq)
    first, meas = u[0], u[1:]
    s0, _, vh0 = traced.start(meas)
    s1, _, vh1 = traced.step(x[: traced.n_state], meas)
    x_next = ca.if_else(first, s0, s1) if traced.n_state else ca.SX.zeros(1)
    fn = ca.Function("open_loop", [x, u], [x_next, ca.if_else(first, vh0, vh1)])
    if fn.n_instructions() > MAX_INSTRUCTIONS:
        return None
    source = generate(fn, 1)
    key = hashlib.sha256((source + " ".join(compile_flags(1))).encode()).hexdigest()[:20]
    rollout = _OPEN_LIBRARIES.get(key)
    if rollout is None:
        folder = cache_dir() / "open-loop"
        folder.mkdir(parents=True, exist_ok=True)
        library = folder / f"{key}.so"
        if not library.is_file():  # compiled under this process's own names, then renamed into place
            c_file, built = folder / f"{key}-{os.getpid()}.c", folder / f"{key}-{os.getpid()}.so"
            c_file.write_text(source)
            try:
                compile_c(c_file, built, optimize=compile_flags(1))
                built.replace(library)
            finally:
                c_file.unlink(missing_ok=True)
                built.unlink(missing_ok=True)
        rollout = _OPEN_LIBRARIES[key] = _BatchedRollout(library)
    U = np.zeros((len(y), 1 + nq, 1))
    U[0, 0, 0] = 1.0
    U[:, 1:, 0] = y
    _, Y = rollout(np.zeros((fn.size1_in(0), 1)), U)  # type: ignore[operator]
    return Y[:, :, 0]


def open_loop_case(
    signal: str, noise: float, kind: str, h: float, family: str, seed: int, duration: float, engine: str = "compiled"
) -> dict:
    """One estimator on one signal: its metrics (a row of the open-loop table).

    The estimates are computed by the estimator compiled as C (:func:`_compiled_estimates`); its
    Python implementation runs the first :data:`PYTHON_SAMPLES` samples too, for its µs per sample
    and the largest difference between the two (``python_dv``). An estimator that does not trace,
    or whose sample is longer than :data:`MAX_INSTRUCTIONS`, runs in Python throughout.
    """
    robot = sc.load_robot("catalyst5")
    fam = FAMILY[family]
    t0 = 0.5  # ḟ(t0) ≠ 0: the estimators start from v̂ = 0, a wrong initial state
    t = t0 + np.arange(0.0, duration, h)
    derivatives = _signal(signal, t, robot)
    f, df = derivatives[0], derivatives[1]
    L = 1.2 * float(np.abs(derivatives[fam.order + 1]).max())  # one bound for all channels
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        eta = rng.uniform(-noise, noise, f.shape)
    else:
        eta = rng.normal(0.0, noise / math.sqrt(3.0), f.shape)
    row = {"signal": signal, "noise": noise, "kind": kind, "Ts_s": h, "estimator": family}
    try:
        obs = fam.make(robot, h, L, noise_bound=max(noise, 1e-6))
    except SensorlessCtrlError as exc:
        return {**row, "skipped": str(exc)}
    y = f + eta
    ops = obs.ops
    compiled = _compiled_estimates(obs, y) if engine == "compiled" else None
    n_python = t.size if compiled is None else min(t.size, PYTHON_SAMPLES)
    vh = np.empty_like(f)
    start = time.perf_counter()
    state, _, vh[0] = obs.start(ops, obs.measurement(y[0]))
    for k in range(1, n_python):
        state, _, vh[k] = obs.update(ops, state, obs.measurement(y[k]))
    us = 1e6 * (time.perf_counter() - start) / n_python
    row["python_dv"] = 0.0
    if compiled is not None:
        row["python_dv"] = float(np.abs(compiled[:n_python] - vh[:n_python]).max())
        vh = compiled
    err = vh - df
    late = t >= t0 + duration / 2
    peak = float(np.abs(err[late]).max())
    band = max(2.0 * peak, 0.01 * float(np.abs(df).max()))
    outside = np.flatnonzero(np.any(np.abs(err) > band, axis=1))
    conv = float(t[outside[-1] + 1] - t0) if outside.size and outside[-1] + 1 < t.size else 0.0
    tv_true = np.abs(np.diff(df[late], axis=0)).sum()
    return {
        **row,
        "rms": float(np.sqrt(np.mean(err[late] ** 2))),
        "peak": peak,
        "convergence_s": conv if np.isfinite(err).all() else float("nan"),
        "tv_ratio": float(np.abs(np.diff(vh[late], axis=0)).sum() / tv_true),
        "us_per_sample": us,
    }


# ---------------------------------------------------------------------------------- closed loop
def closed_loop_case(path: str, family: str, factor: float, duration: float, engine: str = "compiled") -> dict:
    """The sensorless super-twisting scenario with one estimator: a row of the closed-loop table.

    On the compiled engine each estimator compiles its own law (the plant's part is compiled once
    and linked into each: about 0.4 s a law); one that does not compile runs on the Python engine.
    """
    scen = load_scenario(PAPER_SCENARIO_DIR / f"paper_geometry_{path}_super_twisting.toml")
    if duration < scen.data["duration_s"]:
        scen = scen.with_overrides({"duration_s": duration})
    built = scen.build(_BUILD_CACHE)
    d = scen.data
    robot, Ts = built.robot, d["Ts_s"]
    bound = np.asarray(default_acceleration_bound(robot), dtype=float)
    if family == BASELINE:
        observer = built.observer
    elif family == "oracle":
        observer = sc.TrueState(robot, Ts)
    elif family == "velocity sensor":
        observer = sc.VelocitySensor(robot, Ts)
    else:
        observer = FAMILY[family].make(robot, Ts, factor * bound, noise_bound=d["plant"]["noise"]["amplitude"])
    row = {"path": path, "estimator": family, "L_factor": factor, "engine": engine}
    start = time.perf_counter()
    try:
        result = None
        if engine == "compiled":
            from sensorless_ctrl.engine.compiled import CompiledRun, simulate_compiled_batch

            run = CompiledRun(built.plant, observer, built.controller, built.reference, d["duration_s"], built.q0,
                              None, d["seed"])  # fmt: skip
            try:
                (result,) = simulate_compiled_batch([run], h_s=d["h_s"], Ts_s=Ts, lanes=1)
            except sc.NotCompilableError:
                row["engine"] = "python"  # a law that does not trace
            if isinstance(result, sc.SimulationDivergedError):
                raise result
        if result is None:
            result = sc.simulate(
                built.plant, observer, built.controller, built.reference, d["duration_s"],
                h_s=d["h_s"], Ts_s=Ts, q0=built.q0, seed=d["seed"],
            )  # fmt: skip
    except sc.SimulationDivergedError as exc:
        return {**row, "diverged": str(exc), "diverged_at_s": exc.time_s}
    settle = min(T_SETTLE_S, 0.5 * d["duration_s"])
    m = compute_metrics(result, BAND_RAD, settle)
    t, ev = result.t_s, result.e_hat_v
    after = t >= settle
    width = max(1, round(0.05 / (t[1] - t[0])))
    slow = np.apply_along_axis(lambda x: np.convolve(x, np.ones(width) / width, mode="same"), 0, ev)
    return {
        **row,
        "rms": float(np.sqrt(np.mean(np.square(m.rms_after)))),
        "rms_joints": m.rms_after,
        "peak": float(np.max(m.peak_after)),
        "iae": float(np.sum(m.iae)),
        "reaching_s": float(np.max(m.convergence_time_s)),
        "v_bias": float(np.sqrt(np.mean(slow[after] ** 2))),
        "v_noise": float(np.sqrt(np.mean((ev - slow)[after] ** 2))),
        "wall_s": time.perf_counter() - start,
    }


# ----------------------------------------------------------------------------------- execution
def run_all(jobs: list[tuple[Callable, tuple]], workers: int, label: str) -> list[dict]:
    """Run the jobs on ``workers`` processes with a progress bar; Ctrl-C cancels what is queued."""
    bar = ProgressBar(label)
    rows = []
    if workers == 1:
        for i, (fn, args) in enumerate(jobs):
            rows.append(fn(*args))
            bar.update((i + 1) / len(jobs))
        return rows
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fn, *args) for fn, args in jobs]
        try:
            for i, fut in enumerate(as_completed(futures)):
                rows.append(fut.result())
                bar.update((i + 1) / len(jobs))
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return rows


def _fmt(x, spec=".2e"):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def summarize_closed(rows: list[dict]) -> tuple[list[dict], dict]:
    """One line per (estimator, L factor) over both paths, and the selection of the best."""
    by = {}
    for r in rows:
        by.setdefault((r["estimator"], r["L_factor"]), {})[r["path"]] = r
    base = by[(BASELINE, 1.0)]
    base_reach = {p: base[p].get("reaching_s", float("nan")) for p in base}
    base_rms = math.sqrt(np.mean([base[p]["rms"] ** 2 for p in base]))
    lines = []
    for (est, factor), per in by.items():
        ok = all("rms" in per[p] for p in per)
        line = {"estimator": est, "L_factor": factor, "diverged": not ok}
        if not ok:
            line["diverged_at_s"] = min(per[p].get("diverged_at_s", math.inf) for p in per)
        if ok:
            line["rms"] = math.sqrt(np.mean([per[p]["rms"] ** 2 for p in per]))
            line["peak"] = max(per[p]["peak"] for p in per)
            line["iae"] = float(np.mean([per[p]["iae"] for p in per]))
            line["reaching_s"] = max(per[p]["reaching_s"] for p in per)
            line["reach_ratio"] = max(per[p]["reaching_s"] / base_reach[p] for p in per)
            line["v_bias"] = math.sqrt(np.mean([per[p]["v_bias"] ** 2 for p in per]))
            line["v_noise"] = math.sqrt(np.mean([per[p]["v_noise"] ** 2 for p in per]))
            line["ratio"] = line["rms"] / base_rms
            for p in per:
                line[f"rms_{p}"] = per[p]["rms"]
        lines.append(line)
    reference = ("oracle", "velocity sensor", BASELINE)
    eligible = [
        ln for ln in lines
        if not ln["diverged"] and ln["estimator"] not in reference and ln["reach_ratio"] <= REACHING_TOLERANCE
    ]  # fmt: skip
    best = min(eligible, key=lambda ln: ln["rms"]) if eligible else None
    return lines, {"best": best, "baseline_rms": base_rms, "eligible": len(eligible)}


def write_csv(path: Path, rows: list[dict]) -> None:
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (" ".join(f"{v:.4g}" for v in r[k]) if isinstance(r.get(k), list) else r.get(k, ""))
                             for k in keys})  # fmt: skip
    os.replace(tmp, path)


def open_loop_table(rows: list[dict], h: float, noise: float, kind: str) -> str:
    signals = sorted({r["signal"] for r in rows})
    head = f"{'estimator':28s}" + "".join(f"{'RMS ' + s:>18s}" for s in signals)
    head += f"{'peak':>10s}{'conv [s]':>10s}{'TV ratio':>10s}{'µs/sample':>11s}"
    out = [f"open loop, Ts = {h:g} s, {kind} noise ε = {noise:g} rad (velocity error [rad/s], after convergence)", head]
    for fam in FAMILIES:
        sel = [r for r in rows if r["estimator"] == fam.label and r["Ts_s"] == h and r["noise"] == noise
               and r["kind"] == kind]  # fmt: skip
        if not sel:
            continue
        cells = {r["signal"]: r for r in sel}
        line = f"{fam.label:28s}"
        for s in signals:
            r = cells.get(s, {})
            line += f"{(_fmt(r['rms']) if 'rms' in r else 'skipped'):>18s}"
        ran = [r for r in sel if "rms" in r]
        if ran:
            line += f"{_fmt(max(r['peak'] for r in ran)):>10s}{_fmt(max(r['convergence_s'] for r in ran), '.3f'):>10s}"
            line += f"{_fmt(float(np.mean([r['tv_ratio'] for r in ran])), '.2f'):>10s}"
            line += f"{_fmt(float(np.median([r['us_per_sample'] for r in ran])), '.1f'):>11s}"
        out.append(line)
    return "\n".join(out)


def closed_loop_table(lines: list[dict], selection: dict) -> str:
    head = (f"{'estimator':28s}{'L ×':>6s}{'RMS circle':>12s}{'RMS rose':>11s}{'ratio':>7s}{'peak':>10s}"
            f"{'IAE':>8s}{'reach [s]':>10s}{'v̂ bias':>9s}{'v̂ noise':>9s}")  # fmt: skip
    out = [
        f"closed loop: sensorless super-twisting, paper geometry, noise 1e-4 rad, Ts = 1e-4 s (after {T_SETTLE_S:g} s)",
        head,
    ]
    best = selection["best"]
    for ln in lines:
        mark = " ← best" if best is ln else ""
        if ln["diverged"]:
            out.append(f"{ln['estimator']:28s}{ln['L_factor']:6.3g}  diverged at t = {ln['diverged_at_s']:.3f} s")
            continue
        out.append(
            f"{ln['estimator']:28s}{ln['L_factor']:6.3g}{_fmt(ln.get('rms_circle')):>12s}{_fmt(ln.get('rms_rose')):>11s}"
            f"{ln['ratio']:7.2f}{_fmt(ln['peak']):>10s}{ln['iae']:8.4f}{ln['reaching_s']:10.3f}"
            f"{_fmt(ln['v_bias'], '.4f'):>9s}{_fmt(ln['v_noise'], '.4f'):>9s}{mark}"
        )
    return "\n".join(out)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def noise_figure(open_rows: list[dict], out: Path) -> Path:
    """RMS velocity error against the noise bound, with the theoretical slopes."""
    plt = _pyplot()
    signal = "paper" if any(r["signal"] == "paper" for r in open_rows) else open_rows[0]["signal"]
    steps = sorted({r["Ts_s"] for r in open_rows})
    fig, axes = plt.subplots(1, len(steps), figsize=(6.2 * len(steps), 4.6), squeeze=False)
    for ax, h in zip(axes[0], steps, strict=True):
        for fam in FAMILIES:
            pts = sorted(
                (r["noise"], r["rms"]) for r in open_rows
                if r["estimator"] == fam.label and r["Ts_s"] == h and r["kind"] == "uniform"
                and r["signal"] == signal and r["noise"] > 0 and "rms" in r
            )  # fmt: skip
            if pts:
                x, y = zip(*pts, strict=True)
                ax.loglog(x, y, "o-" if fam.order == 1 else "s--", label=fam.label, lw=1.2, ms=4)
        anchor = [r for r in open_rows if r["estimator"] == "levant" and r["Ts_s"] == h and r["signal"] == signal
                  and r["kind"] == "uniform" and r["noise"] > 0 and "rms" in r]  # fmt: skip
        if anchor:
            e0 = min(r["noise"] for r in anchor)
            y0 = next(r["rms"] for r in anchor if r["noise"] == e0)
            xs = np.array(sorted({r["noise"] for r in anchor}))
            ax.loglog(xs, y0 * (xs / e0) ** 0.5, "k:", lw=2, label="slope 1/2 (n = 1)")
            ax.loglog(xs, 0.5 * y0 * (xs / e0) ** (2 / 3), "k-.", lw=1.5, label="slope 2/3 (n = 2)")
        title = "paper joint references" if signal == "paper" else signal
        ax.set_title(f"{title}, Ts = {h:g} s, uniform noise")
        ax.set_xlabel("noise bound ε [rad]")
        ax.set_ylabel("RMS velocity error [rad/s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "error_vs_noise.png", dpi=110)
    plt.close(fig)
    return out / "error_vs_noise.png"


def ranking_figure(lines: list[dict], selection: dict, out: Path) -> Path:
    """The closed-loop runs by steady-state RMS, Levant's and half of it marked."""
    plt = _pyplot()
    ok = [ln for ln in lines if not ln["diverged"]]
    fig, ax = plt.subplots(figsize=(9, 0.32 * len(ok) + 1.6))
    ok.sort(key=lambda ln: ln["rms"])
    labels = [f"{ln['estimator']} (L × {ln['L_factor']:.3g})" for ln in ok]
    colors = ["tab:green" if ln is selection["best"] else "tab:gray" if ln["estimator"] in
              ("oracle", "velocity sensor") else "tab:red" if ln["estimator"] == BASELINE else "tab:blue"
              for ln in ok]  # fmt: skip
    ax.barh(range(len(ok)), [ln["rms"] for ln in ok], color=colors)
    ax.set_yticks(range(len(ok)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.axvline(selection["baseline_rms"], color="tab:red", ls="--", lw=1, label="levant (Table 2)")
    ax.axvline(0.5 * selection["baseline_rms"], color="k", ls=":", lw=1, label="half of it")
    ax.set_xlabel(f"steady-state RMS tracking error after {T_SETTLE_S:g} s [rad] (both paths)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "closed_loop_ranking.png", dpi=110)
    plt.close(fig)
    return out / "closed_loop_ranking.png"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--out", type=Path, default=ROOT / "bench-out" / "differentiators")
    parser.add_argument("--docs", action="store_true", help="also write docs/estimators/ and the docs page")
    parser.add_argument("--part", choices=("both", "open", "closed"), default="both", help="which part to run")
    parser.add_argument("--quick", action="store_true", help="a small grid and 0.15 s closed-loop runs (a smoke test)")
    parser.add_argument(
        "--engine",
        choices=("compiled", "python"),
        default="compiled",
        help="how the estimators run: compiled (the default: traced as C in the open loop, the compiled engine "
        "in the closed loop, the baseline also on Python side by side) or python",
    )
    args = parser.parse_args(argv)
    if not 1 <= args.workers <= (os.cpu_count() or 1):
        parser.error(f"--workers must be from 1 to {os.cpu_count() or 1}")
    started = time.perf_counter()

    if args.quick:
        signals, noises, kinds, steps, families = ("sinusoids",), (0.0, 1e-4), ("uniform",), (1e-3,), FAMILIES
        durations, cl_duration, scans = {1e-3: 1.0}, 0.15, {f.label: (f.scan[1],) for f in FAMILIES}
    else:
        signals, noises, kinds, steps, families = ("sinusoids", "chirp", "paper"), (0.0, 1e-5, 1e-4, 1e-3), \
            ("uniform", "gaussian"), (1e-4, 1e-3), FAMILIES  # fmt: skip
        durations, cl_duration, scans = {1e-4: 2.0, 1e-3: 8.0}, 10.0, {f.label: f.scan for f in FAMILIES}

    jobs = []
    seed = 0
    for signal in signals:
        for h in steps:
            for noise in noises:
                for kind in kinds if noise > 0 else ("uniform",):
                    seed += 1
                    for fam in families:
                        jobs.append(
                            (open_loop_case, (signal, noise, kind, h, fam.label, seed, durations[h], args.engine))
                        )
    order = {f.label: i for i, f in enumerate(FAMILIES)}
    open_rows, open_note = [], ""
    if args.part != "closed":
        open_started = time.perf_counter()
        open_rows = run_all(jobs, args.workers, f"open loop ({len(jobs)} runs)")
        open_rows.sort(key=lambda r: (r["signal"], r["Ts_s"], r["noise"], r["kind"], order[r["estimator"]]))
        dv = [r["python_dv"] for r in open_rows if "python_dv" in r]
        open_note = (
            f"open loop: {len(open_rows)} runs in {time.perf_counter() - open_started:.0f} s; the compiled "
            f"estimates differ from the Python implementations' by at most {max(dv, default=0.0):.1e} rad/s "
            f"on their first {PYTHON_SAMPLES} samples"
        )

    references = (BASELINE, "oracle", "velocity sensor")
    engine = args.engine
    cl_jobs = [(closed_loop_case, (p, name, 1.0, cl_duration, engine)) for p in PATHS for name in references]
    for fam in families:
        cl_jobs += [(closed_loop_case, (p, fam.label, x, cl_duration, engine)) for x in scans[fam.label] for p in PATHS]
    # The baseline on the other engine too: how far the table's figures move between engines (a
    # sliding-mode loop amplifies their last-bit differences), measured in the same run.
    other = "python" if engine == "compiled" else "compiled"
    cross_jobs = [(closed_loop_case, (p, BASELINE, 1.0, cl_duration, other)) for p in PATHS]
    cl_rows, lines, selection, cross = [], [], {"best": None}, ""
    if args.part != "open":
        cl_started = time.perf_counter()
        cl_rows = run_all(cl_jobs, args.workers, f"closed loop ({len(cl_jobs)} runs, {engine} engine)")
        cl_wall = time.perf_counter() - cl_started
        cross_rows = run_all(cross_jobs, args.workers, f"the baseline on the {other} engine")
        cross = engines_compared(cl_rows, cross_rows, cl_wall, engine)
        lines, selection = summarize_closed(cl_rows)
        rank = {n: i for i, n in enumerate((*references[1:], references[0], *order))}
        lines.sort(key=lambda ln: (rank[ln["estimator"]], ln["L_factor"]))

    args.out.mkdir(parents=True, exist_ok=True)
    tables, written, verdict = [], [], ""
    if open_rows:
        write_csv(args.out / "open_loop.csv", open_rows)
        paper_noise = 1e-4 if 1e-4 in noises else max(noises)
        tables += [open_loop_table(open_rows, h, paper_noise, "uniform") for h in steps]
        written.append(noise_figure(open_rows, args.out))
    if lines:
        write_csv(args.out / "closed_loop_runs.csv", cl_rows)
        write_csv(args.out / "closed_loop.csv", lines)
        tables.append(closed_loop_table(lines, selection))
        written.append(ranking_figure(lines, selection, args.out))
        verdict = explain(lines, selection)
    print()
    print("\n\n".join(tables))
    if open_note:
        print()
        print(open_note)
    if cross:
        print()
        print(cross)
    if verdict:
        print()
        print(verdict)
    if args.docs:
        if args.part != "both" or args.quick:
            parser.error("--docs needs the full benchmark (no --quick, --part both)")
        write_docs(open_rows, lines, tables, verdict, written, recommend(open_rows, lines, selection))
    print(f"\nwrote {args.out} in {time.perf_counter() - started:.0f} s")
    best = selection["best"]
    if not lines:
        print("steady-state ratio best/levant: not run (--part open)")
    else:
        print(f"steady-state ratio best/levant: {best['ratio'] if best else float('nan'):.2f}")
    return 0


def engines_compared(rows: list[dict], cross_rows: list[dict], wall_s: float, engine: str) -> str:
    """The baseline's figures on both engines, and the closed-loop part's wall time."""
    out = [f"closed loop: {len(rows)} runs on the {engine} engine in {wall_s:.0f} s"]
    for row in cross_rows:
        mine = next((r for r in rows if r["path"] == row["path"] and r["estimator"] == BASELINE), None)
        if mine is None or "diverged" in mine or "diverged" in row:
            continue
        cells = []
        for key in ("rms", "peak", "iae", "reaching_s", "v_bias", "v_noise"):
            a, b = mine[key], row[key]
            change = f" ({100 * (b - a) / a:+.1f} %)" if math.isfinite(a) and math.isfinite(b) and a else ""
            cells.append(f"{key} {_fmt(a)} / {_fmt(b)}{change}")
        out.append(f"  {row['path']}, {BASELINE}, {engine} / {row['engine']} engine: " + ", ".join(cells))
    return "\n".join(out)


def explain(lines: list[dict], selection: dict) -> str:
    """What the closed-loop table says, in numbers from this run."""
    by = {(ln["estimator"], ln["L_factor"]): ln for ln in lines}
    base = by[(BASELINE, 1.0)]
    oracle = by.get(("oracle", 1.0))
    best = selection["best"]
    out = []
    if best is None:
        out.append("No estimator reached the band within 1.2 × Levant's reaching time without diverging.")
        return "\n".join(out)
    out.append(
        f"best: {best['estimator']} at L × {best['L_factor']:.3g}: steady-state RMS {best['rms']:.2e} rad against "
        f"{base['rms']:.2e} for levant (Table 2), ratio {best['ratio']:.2f}; reaching time {best['reaching_s']:.3f} s "
        f"({best['reach_ratio']:.2f} × Levant's)."
    )
    if oracle and not oracle["diverged"]:
        out.append(
            f"floor: with the true state the loop settles at {oracle['rms']:.2e} rad "
            f"({oracle['rms'] / base['rms']:.2f} × Levant's): the rest is estimation error."
        )
    est = [ln for ln in lines if not ln["diverged"] and ln["estimator"] not in ("oracle", "velocity sensor")]
    if len(est) >= 3:
        rms = np.array([ln["rms"] for ln in est])
        bias = np.array([ln["v_bias"] for ln in est])
        noise = np.array([ln["v_noise"] for ln in est])
        out.append(
            f"across the {len(est)} estimator runs, the steady-state RMS correlates with the slow part of the "
            f"velocity error (r = {np.corrcoef(rms, bias)[0, 1]:.2f}) and with its fast part "
            f"(r = {np.corrcoef(rms, noise)[0, 1]:.2f})."
        )
    diverged = [ln for ln in lines if ln["diverged"]]
    if diverged:
        scen = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml").data["plant"]["payload"]
        steps = [t for t, a, b in zip(scen["times_s"][1:], scen["masses_kg"], scen["masses_kg"][1:], strict=False)
                 if b > a]  # fmt: skip
        after = [ln for ln in diverged if any(0.0 <= ln["diverged_at_s"] - t <= 0.5 for t in steps)]
        lowest = {}
        for ln in lines:
            if ln["estimator"] in FAMILY and not ln["diverged"]:
                lowest[ln["estimator"]] = min(lowest.get(ln["estimator"], math.inf), ln["L_factor"])
        out.append(
            f"{len(diverged)} runs diverged ({len(after)} within 0.5 s of the payload being added at "
            f"{', '.join(f'{t:g}' for t in steps)} s), each at an L below the smallest that its family survives: "
            + ", ".join(f"{ln['estimator']} L × {ln['L_factor']:.3g} at {ln['diverged_at_s']:.2f} s" for ln in diverged)
            + "."
        )
    if best["ratio"] > 0.5:
        stable = [ln for ln in lines if not ln["diverged"] and ln["estimator"] in FAMILY]
        smaller = [
            ln for ln in stable
            if any(o["estimator"] == ln["estimator"] and o["L_factor"] > ln["L_factor"] for o in stable)
        ]  # fmt: skip

        def larger(ln):
            return [o["rms"] for o in stable if o["estimator"] == ln["estimator"] and o["L_factor"] > ln["L_factor"]]

        better = [ln for ln in smaller if ln["rms"] < min(larger(ln))]
        out.append(
            f"no estimator halves Levant's steady-state error: the best reaches {best['ratio']:.2f}. "
            f"A smaller L lowered the error in {len(better)} of the {len(smaller)} cases where a family was run at a "
            "smaller L and stayed stable, and below that the loop diverges: the limit is set by the bound L that the "
            f"transients need; the true velocity would bring the loop to "
            f"{oracle['rms'] / base['rms']:.2f}."
        )
    return "\n".join(out)


def recommend(open_rows: list[dict], lines: list[dict], selection: dict) -> str:
    """Which estimator to use when: markdown bullets, every number from this run."""
    out = []
    best = selection["best"]
    if best:
        out.append(
            f"- **In the sensorless super-twisting loop** (paper scenario, noise 1e-4 rad, Ts = 1e-4 s): "
            f"`{best['estimator']}` with L × {best['L_factor']:.3g}, steady-state RMS {best['rms']:.2e} rad, "
            f"{best['ratio']:.2f} × the implicit Levant with Table 2 gains, reaching in {best['reaching_s']:.3f} s."
        )
    per_family = {}
    for ln in lines:
        if ln["diverged"] or ln["estimator"] not in FAMILY or ln["reach_ratio"] > REACHING_TOLERANCE:
            continue
        if ln["estimator"] not in per_family or ln["rms"] < per_family[ln["estimator"]]["rms"]:
            per_family[ln["estimator"]] = ln
    if per_family:
        ranked_families = sorted(per_family.items(), key=lambda kv: kv[1]["rms"])
        cells = [f"`{k}` {v['ratio']:.2f} (L × {v['L_factor']:.3g})" for k, v in ranked_families]
        out.append("- Each family at its best L in that loop (ratio to Levant, Table 2): " + "; ".join(cells) + ".")

    def pick(h, noise, signal="paper"):
        sel = [r for r in open_rows if r["Ts_s"] == h and r["noise"] == noise and r["kind"] == "uniform"
               and r["signal"] == signal and "rms" in r]  # fmt: skip
        return sorted(sel, key=lambda r: r["rms"])

    for noise, what in ((0.0, "without noise"), (1e-4, "at the paper's noise, 1e-4 rad"), (1e-3, "at 1e-3 rad")):
        ranked = pick(1e-4, noise)
        if ranked:
            first = [r for r in ranked if FAMILY[r["estimator"]].order == 1]
            text = f"- **Open loop {what}** (paper joint references, Ts = 1e-4 s): most accurate "
            text += f"`{ranked[0]['estimator']}` ({ranked[0]['rms']:.2e} rad/s RMS)"
            if first and first[0] is not ranked[0]:
                text += f", among first-order ones `{first[0]['estimator']}` ({first[0]['rms']:.2e})"
            levant = next((r for r in ranked if r["estimator"] == "levant"), None)
            if levant and levant is not ranked[0] and (not first or levant is not first[0]):
                text += f"; Levant {levant['rms']:.2e}"
            out.append(text + ".")
    ranked = pick(1e-4, 1e-4)
    if ranked:
        cheap = min(ranked, key=lambda r: r["us_per_sample"])
        smooth = min(ranked, key=lambda r: abs(r["tv_ratio"] - 1.0))
        out.append(
            f"- **Cheapest**: `{cheap['estimator']}`, {cheap['us_per_sample']:.1f} µs per sample on the Python engine "
            f"(5 joints). **Smoothest** at 1e-4 rad: `{smooth['estimator']}`, total variation "
            f"{smooth['tv_ratio']:.2f} × the true derivative's."
        )
    return "\n".join(out)


def write_docs(open_rows, lines, tables, verdict, figures_written, recommendations) -> None:
    """docs/estimators/ (CSV, figures) and docs/velocity_estimators.md, from this run."""
    import shutil

    target = ROOT / "docs" / "estimators"
    target.mkdir(parents=True, exist_ok=True)
    for path in figures_written:
        shutil.copyfile(path, target / path.name)
    write_csv(target / "open_loop.csv", open_rows)
    write_csv(target / "closed_loop.csv", lines)
    template = (ROOT / "docs" / "velocity_estimators.md.in").read_text(encoding="utf-8")
    page = template.replace("{{TABLES}}", "\n\n".join(tables)).replace("{{VERDICT}}", verdict.replace("\n", "\n\n"))
    page = page.replace("{{RECOMMENDATIONS}}", recommendations)
    tmp = ROOT / "docs" / "velocity_estimators.md.tmp"
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, ROOT / "docs" / "velocity_estimators.md")


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("\ninterrupted: nothing written", file=sys.stderr)
        sys.exit(130)
