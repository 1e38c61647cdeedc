"""The ``sensorless-ctrl`` command line: each parser beside its handler; the handlers delegate to the library."""

from __future__ import annotations

import argparse
import inspect
import json
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sensorless_ctrl._workers import interruptible, signal_of
from sensorless_ctrl.engine.select import ENGINES
from sensorless_ctrl.errors import InvalidParameterError, OutputExistsError, SensorlessCtrlError
from sensorless_ctrl.metrics import CHATTER_CUTOFF_HZ, MIN_WINDOW_S, MIN_WINDOW_SAMPLES
from sensorless_ctrl.outputs import checkpoint
from sensorless_ctrl.progress import ProgressBar
from sensorless_ctrl.references.defaults import PATH_KINDS

if TYPE_CHECKING:  # pragma: no cover
    pass

__all__ = ["main"]


# ------------------------------------------------------------ argument types
def _float_arg(minimum: float, strict: bool) -> Callable[[str], float]:
    """An argparse type: a number > minimum (``strict``) or >= minimum."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (value > minimum if strict else value >= minimum):
            raise argparse.ArgumentTypeError(f"{text!r} must be {'>' if strict else '>='} {minimum:g}")
        return value

    return parse


def _workers(text: str) -> int | None:
    """An argparse type: ``auto`` (every core, and never more workers than runs) or 1 to the core count."""
    cores = os.cpu_count() or 1
    if text.strip().lower() == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 1 <= value <= cores:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 'auto' or a whole number from 1 to {cores} (the cores)")
    return value


_positive_float = _float_arg(0.0, strict=True)


def _positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 1")
    return value


_nonnegative_float = _float_arg(0.0, strict=False)


def _nonnegative_int(text: str) -> int:
    """An argparse type: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 0")
    return value


def _add_plugin(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="FILE|MODULE",
        help="import a module that registers laws (a .py file or a module name; repeat for several)",
    )


def _add_run(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="simulate one scenario file",
        description="Simulate one scenario (TOML) file: OUT/result.npz (the histories), metrics.json, "
        "figures/*.png, and with --csv result.csv. A run that diverges keeps what it simulated up to the last good "
        "sample (the same files, marked diverged) and OUT/diverged.json (when, why, the fastest joint), and exits 2.",
    )
    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument("--duration", type=_positive_float, help="override the scenario's duration [s]")
    p.add_argument("--engine", choices=ENGINES, help="override the scenario's engine (auto: compiled if it compiles)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--csv", action="store_true", help="also write result.csv (the histories as text)")
    p.add_argument("--no-figures", action="store_true", help="do not draw figures/*.png (about 2 s of a run)")
    p.add_argument(
        "--csv-every",
        type=_positive_int,
        default=1,
        help="with --csv, every N-th sample only (default 1: all; the npz keeps them all)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_plugin(p)
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from sensorless_ctrl.engine.select import EngineFallbackWarning
    from sensorless_ctrl.errors import SimulationDivergedError
    from sensorless_ctrl.observers import observer_label
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.progress import bar_listener, compile_notices
    from sensorless_ctrl.scenario import load_scenario, write_diverged

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_overrides({"duration_s": args.duration})
    if args.engine is not None:
        scenario = scenario.with_overrides({"engine": args.engine})
    out = Path(args.out)
    bar = ProgressBar(f"run {scenario.name}", enabled=not args.quiet)
    start = time.perf_counter()
    label = f"{scenario.spec.controller.name}+{observer_label(scenario.spec.observer.name)}"
    # One run: nothing of it is worth keeping if it fails, so no staging folder is left behind; a
    # run that diverges keeps what it simulated up to the divergence, marked so, and exits 2.
    diverged: dict[str, Any] | None = None
    with staged_output(out, args.force) as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EngineFallbackWarning)  # said below, from the result
            try:
                with compile_notices(bar_listener(bar)):
                    result = scenario.run(bar.update)
            except SimulationDivergedError as exc:
                bar.close()
                diverged = write_diverged(scenario, exc, tmp, time.perf_counter() - start, label, args.csv)
        if diverged is None:
            bar.close()
            wall = time.perf_counter() - start
            if result.meta.get("engine_note"):
                print(f"note: {scenario.name} {result.meta['engine_note']}", file=sys.stderr)
            if result.meta.get("plant_step_note"):
                note = result.meta["plant_step_note"]
                why = f"its plant ran on Pinocchio from Python, not in C: {note}"
                print(f"note: {scenario.name}: {why}", file=sys.stderr)
            result = result.with_meta(label=label)
            metrics = scenario.write_run(result, tmp, wall, figures=not args.no_figures)
            if args.csv:
                result.decimated(args.csv_every).save_csv(tmp / "result.csv")
    if diverged is not None:
        print(f"sensorless-ctrl: error: {diverged['cause']}", file=sys.stderr)
        fastest = diverged.get("fastest_joint")
        if fastest is not None:
            print(
                f"  the fastest joint at the last good sample (t = {diverged['last_good_s']:.6g} s): joint "
                f"{fastest['number']} ({fastest['name']}), |v| = {fastest['speed_rad_s']:.3g} rad/s, "
                f"|e| = {fastest['error_rad']:.3g} rad",
                file=sys.stderr,
            )
        kept = "its history up to then, its figures and diverged.json" if diverged["samples"] else "diverged.json"
        print(f"  kept in {out}: {kept}", file=sys.stderr)
        return 2
    print(metrics.table(result.joint_names))
    chatter = scenario.chattering_of(result)
    if chatter is not None:
        print(
            f"chattering after t_settle (the part above {chatter.cutoff_hz:g} Hz): e "
            + ", ".join(f"{1e3 * x:.3g}" for x in chatter.e_amplitude_rad)
            + " mrad; tau "
            + ", ".join(f"{x:.3g}" for x in chatter.tau_amplitude_nm)
            + " N·m; at "
            + ", ".join(f"{x:.3g}" for x in chatter.frequency_hz)
            + " Hz"
        )
    engine = f"{result.meta.get('engine', '')} engine" + (
        ", plant in C" if result.meta.get("plant_step") == "c" else ""
    )
    print(f"wall time {wall:.2f} s for {result.t_s[-1]:.2f} s simulated ({engine}); results in {out}")
    return 0


def _add_bench(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="the paper's reproduction (the study of reproduce --quick) with runs, figures and animations",
        description="The paper's reproduction: the study of `reproduce --quick` (calibration, unit-free "
        "identification of the noise bound and offset size, verdicts over conditions, where the claims hold), plus "
        "both paths × {super-twisting + differentiator, DO-CTC} at the identified conditions, with histories, "
        "figures and animations. Finished runs are kept in .OUT.partial as they end; interrupted (Ctrl-C, SIGTERM, "
        "a crash), the same command resumes from them.",
    )
    p.add_argument("--out", default="bench-out", help="output folder (default: bench-out)")
    p.add_argument(
        "--duration",
        type=_positive_float,
        help="override the duration of every run [s] (below 3 s the convergence claims cannot be judged)",
    )
    p.add_argument(
        "--all", action="store_true", help="add runs of every other controller, velocity estimator and Ts = 1 ms"
    )
    p.add_argument("--full-histories", action="store_true", help="store every sample in runs/ (default: every 1 ms)")
    p.add_argument("--no-animation", action="store_true", help="skip the animations (one GIF per path)")
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="tables, metrics, runs and report only: no PNG figures and no animations (the figures take most of a "
        "short benchmark's time)",
    )
    p.add_argument(
        "--conditions",
        type=_positive_int,
        help="Monte Carlo conditions per path (default: 24, as reproduce --quick); the prior, the map and the "
        "scans scale with it",
    )
    p.add_argument("--workers", type=_workers, default=None, help="worker processes: 1 to the cores, or auto (default)")
    p.add_argument(
        "--scheduler",
        default=None,
        help="address of a Dask scheduler, e.g. tcp://host:8786: the study's runs go to that cluster (same records)",
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        help="simulation engine (default: auto, the compiled engine for every case that compiles, else Python)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_plugin(p)
    p.set_defaults(func=_cmd_bench)


def _both_executors(args: argparse.Namespace) -> bool:
    """Whether ``--workers`` and ``--scheduler`` are both given (said on stderr): the command then exits 2."""
    if args.workers is not None and args.scheduler:
        print("sensorless-ctrl: error: give --workers or --scheduler, not both", file=sys.stderr)
        return True
    return False


def _cmd_bench(args: argparse.Namespace) -> int:
    from sensorless_ctrl.study import StudyConfig
    from sensorless_ctrl.study.bench import run_bench
    from sensorless_ctrl.study.report import study_summary
    from sensorless_ctrl.study.runs import iae_table

    if _both_executors(args):
        return 2
    start = time.perf_counter()
    timings: dict[str, float] = {}
    bar = ProgressBar("bench", enabled=not args.quiet)
    bench = run_bench(
        args.out,
        args.duration,
        args.all,
        args.workers,
        args.force,
        progress=bar.update,
        engine=args.engine,
        full_histories=args.full_histories,
        animations=not (args.no_animation or args.no_figures),
        timings=timings,
        figures=not args.no_figures,
        config=None if args.conditions is None else StudyConfig.reduced().with_conditions(args.conditions),
        scheduler=args.scheduler,
    )
    checkpoint("finished")
    bar.close()
    print(study_summary(bench.study))
    print("\nthe benchmark's runs at the identified conditions (IAE [rad·s]; no verdict at one condition):")
    print(iae_table(bench.runs))
    for r in bench.runs:
        if r.engine_note:
            print(f"note: {r.case.path}, {r.case.label} {r.engine_note}")
    short = [r for r in bench.runs if r.metrics and not r.metrics.get("window_ok", True)]
    if short:
        print(
            f"note: {len(short)} of the benchmark's {len(bench.runs)} runs have a window after t_settle shorter than "
            f"{MIN_WINDOW_S:g} s or {MIN_WINDOW_SAMPLES} samples: their RMS and peak after it say little "
            "(run longer: --duration)"
        )
    parts = [f"{k[:-2]} {v:.1f} s" for k, v in timings.items() if k.endswith("_s")]
    if parts:
        print(
            "time: "
            + ", ".join(parts)
            + (" (skip the animations with --no-animation)" if "animations_s" in timings else "")
        )
    print(f"\nreport: {Path(args.out) / 'report.md'}")
    print(f"bench wall time: {time.perf_counter() - start:.1f} s")
    return 1 if any(r.error for r in bench.runs) else 0


def _add_reproduce(sub: Any) -> None:
    p = sub.add_parser(
        "reproduce",
        help="the reproduction study of the paper",
        description="Calibrate the paper's unstated offsets on DO-CTC, identify the noise bound and offset size "
        "from the paper's unit-free IAE ratios, predict the proposed scheme's Table 4 row, test each claim over a "
        "Monte Carlo of conditions, map where the claims hold, with numerical spread, sensitivity and failure "
        "analysis.",
    )
    p.add_argument("--out", default="reproduce-out", help="output folder (default: reproduce-out)")
    p.add_argument("--quick", action="store_true", help="the reduced study (fewer runs; the one bench runs)")
    p.add_argument(
        "--conditions",
        type=_positive_int,
        help="Monte Carlo conditions per path (default: 100, 24 with --quick); the prior, the map and the "
        "scans scale with it",
    )
    p.add_argument("--workers", type=_workers, default=None, help="worker processes: 1 to the cores, or auto (default)")
    p.add_argument(
        "--scheduler",
        default=None,
        help="address of a Dask scheduler, e.g. tcp://host:8786: the study's runs go to that cluster (same records)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from sensorless_ctrl.study import StudyConfig, run_study
    from sensorless_ctrl.study.report import study_summary

    if _both_executors(args):
        return 2
    start = time.perf_counter()
    config = StudyConfig.reduced() if args.quick else StudyConfig()
    if args.conditions is not None:
        config = config.with_conditions(args.conditions)
    bar = ProgressBar("reproduce", enabled=not args.quiet)
    result = run_study(args.out, config, args.workers, args.force, progress=bar.update, scheduler=args.scheduler)
    checkpoint("finished")
    bar.close()
    print(study_summary(result))
    print(f"\nreport: {Path(args.out) / 'report.md'}")
    print(f"reproduce wall time: {time.perf_counter() - start:.1f} s")
    return 0


def _add_list(sub: Any) -> None:
    p = sub.add_parser("list", help="robots, paths, observers and controllers", description="List what is registered.")
    _add_plugin(p)
    p.set_defaults(func=_cmd_list)


def _signature(cls: type) -> str:
    from sensorless_ctrl.registry import user_parameters

    params = []
    for name, p in user_parameters(cls).items():
        default = "" if p.default is inspect.Parameter.empty else f"={p.default!r}"
        params.append(f"{name}{default}")
    return ", ".join(params)


def _cmd_list(args: argparse.Namespace) -> int:
    from sensorless_ctrl.controllers import CONTROLLERS
    from sensorless_ctrl.observers import OBSERVERS
    from sensorless_ctrl.references.paths import PATHS
    from sensorless_ctrl.robot import known_robots

    print("robots (or any URDF path):")
    for name in known_robots():
        print(f"  {name}")
    print("paths:")
    for name in PATHS.names():
        print(f"  {name}({_signature(PATHS.get(name))})")
    print("observers:")
    for name in OBSERVERS.names():
        print(f"  {name}({_signature(OBSERVERS.get(name))})")
    print("controllers:")
    for name in CONTROLLERS.names():
        print(f"  {name}({_signature(CONTROLLERS.get(name))})")
    return 0


def _add_reference(sub: Any) -> None:
    p = sub.add_parser(
        "reference", help="write a joint reference to CSV", description="IK of a default path to a joint reference CSV."
    )
    p.add_argument("--path", choices=PATH_KINDS, required=True)
    p.add_argument("--robot", default="catalyst5", help="robot name or URDF path (default: catalyst5)")
    p.add_argument("--tool", default=None, help="tool frame (default: an end-effector frame of the model)")
    p.add_argument("--duration", type=_positive_float, default=10.0, help="duration [s] (default 10)")
    p.add_argument("--dt", type=_positive_float, default=1e-3, help="sample step of the CSV [s] (default 1e-3)")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--plot", action="store_true", help="also write figures of the path and joint references")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_reference)


def _cmd_reference(args: argparse.Namespace) -> int:
    from sensorless_ctrl.references.defaults import make_reference
    from sensorless_ctrl.robot import load_robot

    out = Path(args.out)
    if out.is_dir():  # checked before the IK, not after it
        raise InvalidParameterError("--out", str(out), "a file name; this is a folder")
    if args.dt > 0.5 * args.duration:
        half = 0.5 * args.duration
        raise InvalidParameterError("--dt", args.dt, f"at most half the duration, {half:g} s (3 samples)")
    out.parent.mkdir(parents=True, exist_ok=True)
    robot = load_robot(args.robot, args.tool)
    bar = ProgressBar(f"reference {args.path}: IK", enabled=not args.quiet)
    ref = make_reference(robot, args.path, args.duration, bar.update)
    bar.close()
    rows = ref.write_csv(out, args.dt)
    print(ref.feasibility().table())
    print(f"wrote {rows} samples to {out}")
    if args.plot:
        import numpy as np

        from sensorless_ctrl import plots

        t = np.arange(0.0, args.duration + 0.5 * args.dt, args.dt)
        fig_path = out.with_suffix(".png")
        joints_path = fig_path.with_name(fig_path.stem + "_joints.png")
        plots.save_figure(ref.plot(t, "joints", f"{args.path} on {robot.name}: joint references"), joints_path)
        plots.save_figure(ref.plot(t, "tool", f"{args.path} on {robot.name}"), fig_path)
        print(f"figures: {fig_path} and {joints_path}")
    return 0


def _results_and_robot(args: argparse.Namespace) -> tuple[list[Any], Any]:
    """The results named on the command line and the robot to draw them on, each checked against it.

    The robot is ``--robot`` (with ``--tool``), else the one the first result names (with
    ``--tool`` if given); a result of another robot is refused with its file named.
    """
    from sensorless_ctrl.animation import check_robot, robot_for
    from sensorless_ctrl.errors import ResultFileError
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.simulate import SimulationResult

    results = [SimulationResult.load(path) for path in args.results]
    if args.robot:
        robot = load_robot(args.robot, args.tool)
    else:
        try:
            robot = robot_for(results[0], args.tool)
        except ResultFileError as exc:
            raise ResultFileError(f"{args.results[0]}: {exc}") from None
    for path, result in zip(args.results, results):
        try:
            check_robot(result, robot)
        except ResultFileError as exc:
            raise ResultFileError(f"{path}: {exc}") from None
    return results, robot


def _add_animate(sub: Any) -> None:
    p = sub.add_parser(
        "animate",
        help="animate saved runs (GIF or MP4)",
        description="Animate one saved run (result.npz of `run`), or several side by side: the arm, the reference "
        "path, the traced tool path and a time and error readout.",
    )
    p.add_argument("results", nargs="+", help="result .npz files (several: side by side, same robot and times)")
    p.add_argument("--out", required=True, help="the animation: .gif (pillow) or .mp4 (needs ffmpeg)")
    p.add_argument("--fps", type=_positive_float, default=10.0, help="frames per second (default 10, real time)")
    p.add_argument("--max-frames", type=int, default=150, help="at most this many frames (default 150)")
    p.add_argument("--robot", default=None, help="robot name or URDF (default: the one the result names)")
    p.add_argument("--tool", default=None, help="tool frame (of --robot, or of the result's robot)")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=_cmd_animate)


def _cmd_animate(args: argparse.Namespace) -> int:
    from sensorless_ctrl.animation import animate

    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise InvalidParameterError("--out", str(out), "a file name ending in .gif or .mp4")
    if out.is_dir():
        raise InvalidParameterError("--out", str(out), "a file, not a folder")
    if out.exists() and not args.force:
        raise OutputExistsError("--out", str(out), hint="pass --force to replace it")
    results, robot = _results_and_robot(args)
    info = animate(results, out, robot=robot, fps=args.fps, max_frames=args.max_frames)
    print(
        f"wrote {info.path}: {info.frames} frames at {info.fps:g} fps, {info.bytes / 1e6:.2f} MB, "
        f"{info.geometry} geometry, in {info.seconds:.1f} s"
    )
    return 0


def _add_view(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="replay saved runs in the browser (3D, needs .[viz])",
        description="Replay saved runs in a 3D viewer in the browser (MeshCat's): served from this process on "
        "localhost until Ctrl-C, or written with --html as one self-contained page. Needs pip install -e '.[viz]'.",
    )
    p.add_argument("results", nargs="+", help="result .npz files (several: side by side)")
    p.add_argument("--html", default=None, help="write the replay to this .html file instead of serving it")
    p.add_argument("--fps", type=_positive_float, default=30.0, help="frames per second of the replay (default 30)")
    p.add_argument("--port", type=int, default=0, help="port to serve on (default: any free one)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser, only print the address")
    p.add_argument("--robot", default=None, help="robot name or URDF (default: the one the result names)")
    p.add_argument("--tool", default=None, help="tool frame (of --robot, or of the result's robot)")
    p.add_argument("--force", action="store_true", help="replace an existing --html file")
    p.set_defaults(func=_cmd_view)


def _cmd_view(args: argparse.Namespace) -> int:
    from sensorless_ctrl.viewer import replay_html, serve, write_html

    if args.html and Path(args.html).suffix.lower() not in (".html", ".htm"):
        raise InvalidParameterError("--html", args.html, "a file name ending in .html")
    if not 0 <= args.port <= 65535:
        raise InvalidParameterError("--port", args.port, "a TCP port in 0-65535 (0: any free one)")
    results, robot = _results_and_robot(args)
    if args.html:
        out = Path(args.html)
        if out.exists() and not args.force:
            raise OutputExistsError("--html", str(out), hint="pass --force to replace it")
        path = write_html(results, out, robot=robot, fps=args.fps)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): open it in any browser, offline")
        return 0
    serve(replay_html(results, robot=robot, fps=args.fps), port=args.port, open_browser=not args.no_browser)
    return 0


def _add_check(sub: Any) -> None:
    p = sub.add_parser(
        "check",
        help="can the defaults serve this arm?",
        description="Tool frame, locked joints, default path, scaled gains and a short closed-loop run per "
        "controller for one arm; exits 1 when the default sensorless loop does not hold its error below 5 mrad.",
    )
    p.add_argument("robot", help="robot name or URDF path")
    p.add_argument("--tool", default=None, help="tool frame (default: an end-effector frame of the model)")
    p.add_argument("--duration", type=_positive_float, default=2.0, help="length of each run [s] (default 2)")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="python",
        help="engine of the runs (default python: short runs of a new arm cost less than compiling them)",
    )
    _add_plugin(p)
    p.set_defaults(func=_cmd_check)


def _cmd_check(args: argparse.Namespace) -> int:
    from sensorless_ctrl.check import check_robot

    report = check_robot(args.robot, args.tool, args.duration, engine=args.engine)
    print(report.table())
    return 0 if report.served else 1


def _add_sweep(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="Monte Carlo robustness sweep",
        description="N runs of one or more scenarios with parameters sampled by a Latin hypercube; "
        "resumes an interrupted sweep in the same --out.",
    )
    p.add_argument("scenario", nargs="+", help="scenario file(s); every one runs on the same sampled cases")
    p.add_argument("--n", type=int, required=True, help="runs per scenario")
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=LOW:HIGH",
        help="a scenario key to vary, e.g. plant.payload.masses_kg.2=0:1 (repeatable)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling and of the runs' noise")
    p.add_argument("--workers", type=_workers, default=None, help="local processes: 1 to the cores, or auto (default)")
    p.add_argument("--scheduler", default=None, help="address of a Dask scheduler, e.g. tcp://host:8786")
    p.add_argument(
        "--lanes",
        type=int,
        choices=[1, 2, 4, 8],
        default=None,
        help="compiled runs advanced together per core, SIMD across runs (default: one vector register, "
        "4 with AVX2; results do not depend on it)",
    )
    p.add_argument(
        "--histories",
        type=int,
        default=0,
        metavar="N",
        help="also store each run's histories, every N samples, beside its record (default 0: metrics only)",
    )
    p.add_argument("--duration", type=_positive_float, help="override every scenario's duration [s]")
    p.add_argument("--engine", choices=ENGINES, help="override every scenario's engine (auto: compiled if it compiles)")
    p.add_argument("--out", required=True, help="output folder (an existing one of the same sweep is resumed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_plugin(p)
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sensorless_ctrl.scenario import load_scenario
    from sensorless_ctrl.sweep import parse_vary, run_sweep

    scenarios = [load_scenario(p) for p in args.scenario]
    overrides = {}
    if args.duration is not None:
        overrides["duration_s"] = args.duration
    if args.engine is not None:
        overrides["engine"] = args.engine
    if overrides:
        scenarios = [s.with_overrides(overrides) for s in scenarios]
    variations = [parse_vary(v) for v in args.vary]
    if _both_executors(args):
        return 2
    start = time.perf_counter()
    bar = ProgressBar("sweep", enabled=not args.quiet)
    summary = run_sweep(
        scenarios,
        args.out,
        args.n,
        variations,
        args.seed,
        args.workers,
        args.scheduler,
        progress=bar.update,
        lanes=args.lanes,
        histories_every=args.histories,
    )
    bar.close()
    for key, entry in summary["scenarios"].items():
        print(
            f"{key}: {entry['runs']} runs, failed {entry['failed_share']:.0%}, left band {entry['left_band_share']:.0%}"
        )
        for stat in ("iae_mean", "iae_median", "iae_p95", "iae_worst"):
            if stat in entry:
                print(f"  {stat:<11}" + "".join(f"{x:10.4f}" for x in entry[stat]))
    print(f"sweep wall time {time.perf_counter() - start:.1f} s; summary in {Path(args.out) / 'summary.json'}")
    for key, entry in summary["scenarios"].items():
        if entry.get("short_windows"):
            print(
                f"note: {key}: {entry['short_windows']} of {entry['runs']} runs have a window after t_settle "
                f"shorter than {MIN_WINDOW_S:g} s or {MIN_WINDOW_SAMPLES} samples: their RMS and peak after it say "
                "little (run longer, or lower [metrics] t_settle_s)",
                file=sys.stderr,
            )
    entries = list(summary["scenarios"].values())
    errors = [(key, e["errors"]) for key, e in summary["scenarios"].items() if e.get("errors")]
    if entries and all(e["failed_share"] == 1.0 for e in entries):
        key, first = errors[0] if errors else ("", {})
        index, reason = next(iter(first.items()), ("?", "no reason recorded"))
        print(f"sensorless-ctrl: error: every run failed; the first ({key}, run {index}): {reason}", file=sys.stderr)
        return 1
    return 0


def _add_tune(sub: Any) -> None:
    p = sub.add_parser(
        "tune",
        help="tune controller gains",
        description="Minimise IAE + w·effort (+ w_c·chattering) over a few payload/disturbance cases "
        "(bounded Nelder-Mead; each gain set evaluated once). Writes best.json, history.csv, objective.png, "
        "table.md and tuned.toml: the scenario file with the tuned gains, for run, sweep or deploy.",
    )
    p.add_argument("scenario", help="scenario file whose controller is tuned")
    p.add_argument("--params", required=True, help="comma-separated gains, e.g. a,b,c or kp,observer.L")
    p.add_argument("--budget", type=int, required=True, help="number of objective evaluations")
    p.add_argument(
        "--bounds",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="bounds of a gain (default: a decade either side of the start)",
    )
    p.add_argument("--effort-weight", type=_nonnegative_float, default=1e-5, help="weight of ∫τ² dt (default 1e-5)")
    p.add_argument(
        "--chatter-weight",
        type=_nonnegative_float,
        default=0.0,
        help=f"weight of the chattering (amplitude of e above {CHATTER_CUTOFF_HZ:g} Hz × the window after t_settle; "
        "default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the cases' noise and the initial simplex")
    p.add_argument("--duration", type=_positive_float, help="override the scenario's duration [s]")
    p.add_argument("--single-case", action="store_true", help="tune on the scenario alone (no robust cases)")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        help="override the scenario's engine (compiled: about 10x faster on the paper's circle; auto: compiled if "
        "it compiles)",
    )
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_plugin(p)
    p.set_defaults(func=_cmd_tune)


def _cmd_tune(args: argparse.Namespace) -> int:
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.scenario import load_scenario
    from sensorless_ctrl.tuning import default_cases, table_text, tune, write_tuning

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_overrides({"duration_s": args.duration})
    if args.engine is not None:
        scenario = scenario.with_overrides({"engine": args.engine})
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    bounds = {}
    for text in args.bounds:
        name, _, rng = text.partition("=")
        lo, _, hi = rng.partition(":")
        try:
            bounds[name.strip()] = (float(lo), float(hi))
        except ValueError:
            print(f"sensorless-ctrl: error: --bounds {text!r}: expected NAME=LOW:HIGH", file=sys.stderr)
            return 2
    cases = [scenario] if args.single_case else default_cases(scenario)
    out = Path(args.out)
    bar = ProgressBar(f"tune {','.join(params)}", enabled=not args.quiet)
    with staged_output(out, args.force) as tmp:
        result = tune(
            scenario,
            params,
            args.budget,
            cases,
            bounds,
            args.effort_weight,
            args.seed,
            progress=lambda i, v: bar.update(i / args.budget, f"objective {v:.5g}"),
            chatter_weight=args.chatter_weight,
        )
        bar.close()
        write_tuning(result, tmp, scenario)
    print(f"start gains {result.start}: objective {result.start_objective:.6g}")
    print(f"best gains  {result.best}: objective {result.best_objective:.6g}")
    print(table_text(result))
    print(f"results in {out}; the scenario with the tuned gains: {out / 'tuned.toml'}")
    return 0


def _add_excite(sub: Any) -> None:
    from sensorless_ctrl.identify.excitation import LIMIT_SHARE

    p = sub.add_parser(
        "excite",
        help="an excitation trajectory for identification",
        description="Design a periodic Fourier excitation trajectory (Swevers 1997) for ROBOT, optimised for the "
        f"condition number of the base regressor within {100 * LIMIT_SHARE:g} %% of the joint position, speed and "
        "acceleration limits; "
        "writes t,q1..qn,v1..vn,a1..an (joint coordinates, SI). Prints the condition number and each limit's margin.",
    )
    p.add_argument("robot", help="a robot name (sensorless-ctrl list) or a URDF path")
    p.add_argument("--out", required=True, help="the trajectory CSV (must not exist unless --force)")
    p.add_argument("--duration", type=_positive_float, default=20.0, help="length [s] (default 20)")
    p.add_argument("--periods", type=int, default=2, help="periods in it (default 2: data averaged over them)")
    p.add_argument("--harmonics", type=int, default=5, help="harmonics per joint (default 5)")
    p.add_argument("--dt", type=_positive_float, default=1e-3, help="sample time of the CSV [s] (default 1e-3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the optimiser's random starts")
    p.add_argument("--starts", type=int, default=8, help="random starts; the optimiser refines the best (default 8)")
    p.add_argument("--iterations", type=int, default=40, help="the optimiser's iterations (default 40)")
    p.add_argument("--tool-frame", default="", help="the tool frame (default: the robot's)")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=_cmd_excite)


def _cmd_excite(args: argparse.Namespace) -> int:
    from sensorless_ctrl.errors import OutputExistsError
    from sensorless_ctrl.identify import design_excitation
    from sensorless_ctrl.robot import load_robot

    out = Path(args.out)
    if out.exists() and not args.force:
        raise OutputExistsError("--out", str(out), hint="pass --force to replace it")
    robot = load_robot(args.robot, args.tool_frame or None)
    exc = design_excitation(
        robot,
        args.duration,
        args.harmonics,
        args.periods,
        args.seed,
        max_iterations=args.iterations,
        starts=args.starts,
    )
    lo, hi, speed, accel = exc.limits
    rows = exc.write_csv(out, args.dt)
    print(
        f"excitation of {robot.name}: {args.harmonics} harmonics, period {exc.period_s:g} s × {args.periods}; "
        f"condition number of the scaled base regressor {exc.condition_number:.3g} (first random start "
        f"{exc.start_condition_number:.3g})"
    )
    print(
        f"{'joint':>5} {'range [rad]':>17} {'margin':>7} {'speed limit':>11} {'margin':>7} "
        f"{'accel limit':>11} {'margin':>7}"
    )
    m = exc.margins
    for j in range(robot.nv):
        print(
            f"{j + 1:>5} {lo[j]:>8.3g}..{hi[j]:<7.3g} {100 * m.position[j]:>6.0f}% {speed[j]:>11.3g} "
            f"{100 * m.velocity[j]:>6.0f}% {accel[j]:>11.3g} {100 * m.acceleration[j]:>6.0f}%"
        )
    print(f"wrote {out} ({rows} rows); every limit {'met' if m.ok else 'NOT met'}")
    return 0 if m.ok else 1


def _add_identify(sub: Any) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the dynamics from positions and torques",
        description="Identify a robot's inertial, friction and armature parameters from a log of joint positions "
        "and torques: a result.npz of this toolkit (its measured positions y and torques), a CSV with the columns "
        "t,q1..qn,tau1..taun[,v1..vn], or an NPZ of t, q, tau[, v]. Velocities and accelerations come from the "
        "positions. Writes identified.json, identified.urdf, a report with figures and, with --scenario, a scenario "
        "whose laws use the identified model.",
    )
    p.add_argument("data", help="the log (.npz or .csv)")
    p.add_argument("--robot", required=True, help="the robot's name or URDF (its CAD inertias are the prior)")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument(
        "--method", choices=("ols", "wls", "consistent"), default="consistent", help="estimator (default consistent)"
    )
    p.add_argument(
        "--estimator",
        choices=("zero-phase", "levant", "filtering"),
        default="zero-phase",
        help="velocities and accelerations from the positions (default zero-phase)",
    )
    p.add_argument(
        "--cutoff", type=_positive_float, default=20.0, help="the parallel filter's cut-off [Hz] (default 20)"
    )
    p.add_argument(
        "--holdout", type=float, default=0.25, help="the last share of the log kept to test on (default 0.25)"
    )
    p.add_argument("--mass-range", metavar="LOW:HIGH", help="consistent: link masses within LOW..HIGH × CAD")
    p.add_argument("--com-box", type=_positive_float, help="consistent: centres of mass within this of CAD [m]")
    p.add_argument("--scenario", help="a scenario file: written again with its laws on the identified model")
    p.add_argument("--validate", action="store_true", help="with --scenario: run it on the CAD and identified models")
    p.add_argument("--tool-frame", default="", help="the tool frame (default: the robot's)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=_cmd_identify)


def _cmd_identify(args: argparse.Namespace) -> int:
    from sensorless_ctrl.errors import InvalidParameterError
    from sensorless_ctrl.identify import identify, load_log
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.scenario import load_scenario

    robot = load_robot(args.robot, args.tool_frame or None)
    mass_range = None
    if args.mass_range:
        lo, _, hi = args.mass_range.partition(":")
        try:
            mass_range = (float(lo), float(hi))
        except ValueError:
            raise InvalidParameterError("--mass-range", args.mass_range, "LOW:HIGH factors, e.g. 0.5:2") from None
    scenario = load_scenario(args.scenario) if args.scenario else None
    if args.validate and scenario is None:
        raise InvalidParameterError("--validate", True, "a --scenario to validate on")
    log = load_log(args.data, robot)
    out = Path(args.out)
    with staged_output(out, args.force) as tmp:
        ident = identify(
            log,
            robot,
            args.method,
            args.estimator,
            args.cutoff,
            args.holdout,
            mass_range=mass_range,
            com_box_m=args.com_box,
        )
        ident.write(tmp, scenario)
        if args.validate and scenario is not None:
            from sensorless_ctrl.identify.validate import closed_loop, validation_table

            table = closed_loop(scenario, tmp / "identified.urdf", ident.pi[12 * robot.nv :].tolist())
            (tmp / "validation.md").write_text(validation_table(table) + "\n", encoding="utf-8")
    n_id = int(ident.identified.sum())
    print(
        f"identified {robot.name} ({args.method}, {args.estimator}): {ident.base.rank} base parameters, {n_id} with a "
        f"relative std under 5 %; {ident.fit.rows} equations; {ident.wall_s:.1f} s"
    )
    held = ident.holdout_rms
    print("joint  residual std [N·m]  held-out RMS [N·m]  pseudo-inertia min eig")
    eig = ident.min_pseudo_inertia_eigenvalues()
    for j in range(robot.nv):
        h = "-" if held is None else f"{held[j]:.3g}"
        print(f"{j + 1:>5}  {ident.fit.sigma[j]:>18.3g}  {h:>18}  {eig[j]:>22.3g}")
    if args.validate and scenario is not None:
        print((out / "validation.md").read_text(encoding="utf-8").rstrip())
    print(f"results in {out}")
    return 0


def _add_export(sub: Any) -> None:
    p = sub.add_parser(
        "export",
        help="CasADi export of the dynamics and control laws",
        description="Write CasADi functions (.casadi) and/or compiled C (.c, .so) of a robot's dynamics and laws.",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="export this scenario's own observer and controller (plugin laws included), with its robot, "
        "gains and sample time, instead of the paper's laws on --robot",
    )
    p.add_argument("--robot", default="catalyst5", help="robot name or URDF path (default: catalyst5)")
    p.add_argument("--payload", type=_nonnegative_float, default=0.0, help="payload at the tool [kg]")
    p.add_argument("--what", default="dynamics,controllers", help="dynamics, controllers or both (comma-separated)")
    p.add_argument("--format", choices=["casadi", "c", "both"], default="both")
    p.add_argument("--dt", type=_positive_float, default=1e-4, help="sample time of the control laws [s]")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    _add_plugin(p)
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.symbolic import export_robot

    formats = ("casadi", "c") if args.format == "both" else (args.format,)
    what = [w.strip() for w in args.what.split(",") if w.strip()]
    out = Path(args.out)
    if args.scenario:
        from sensorless_ctrl.scenario import load_scenario
        from sensorless_ctrl.symbolic import export_scenario

        scenario = load_scenario(args.scenario)
        with staged_output(out, args.force) as tmp:
            exported = export_scenario(scenario, tmp, what, formats)
    else:
        robot = load_robot(args.robot)
        if args.payload:
            robot = robot.with_payload(args.payload)
        with staged_output(out, args.force) as tmp:
            exported = export_robot(robot, tmp, what, formats, args.dt)
    for e in exported:
        files = [p.name for p in (e.casadi_file, e.c_file, e.library) if p is not None]
        print(f"{e.name:<22} {' '.join(files)}")
    print(f"wrote {len(exported)} functions to {out} (see {out / 'README.md'})")
    return 0


def _add_deploy(sub: Any) -> None:
    p = sub.add_parser(
        "deploy",
        help="a standalone C controller for the robot",
        description="Write a self-contained C99 package of a scenario's observer and controller (ctrl_init, "
        "ctrl_step at the sample time; no CasADi, no heap), with a recorded run, a replay harness that "
        "checks it reproduces the simulation's torques, a timing harness, a Makefile and a README.",
    )
    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument("--record-s", type=_positive_float, default=1.0, help="length of the recorded run [s] (default 1)")
    p.add_argument("--no-recording", action="store_true", help="write the sources only, no recorded run")
    p.add_argument(
        "--engine",
        choices=["compiled", "python"],
        default="compiled",
        help="engine that records the run (default compiled: the same traced laws, so the replay is exact; "
        "python: Pinocchio's numerics)",
    )
    p.add_argument("--no-build", action="store_true", help="do not compile and replay (no C compiler needed)")
    p.add_argument(
        "--safe-torque",
        choices=["gravity", "hold", "zero"],
        default="gravity",
        help="the torque ctrl_step returns on a sample it refuses (a NaN, a jump, a reference outside the limits): "
        "the nominal model's gravity at the last accepted estimate (default), the last accepted torque, or zero",
    )
    p.add_argument(
        "--speed-margin",
        type=_positive_float,
        default=1.5,
        help="a position may move by this factor x the joint's speed limit in one sample, plus the sensor's noise "
        "(default 1.5; >= 1)",
    )
    p.add_argument(
        "--max-missed",
        type=_nonnegative_int,
        default=10,
        help="refused samples in a row after which ctrl_step requires ctrl_init again (default 10)",
    )
    p.add_argument(
        "--timing-steps",
        type=_nonnegative_int,
        default=1_000_000,
        help="steps of the timing measurement stated in the package's README (default 1000000; 0: none)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    _add_plugin(p)
    p.set_defaults(func=_cmd_deploy)


def _cmd_deploy(args: argparse.Namespace) -> int:
    from sensorless_ctrl.deploy import AGREEMENT, deploy

    start = time.perf_counter()
    package = deploy(
        args.scenario,
        args.out,
        record_s=None if args.no_recording else args.record_s,
        engine=args.engine,
        build=not args.no_build,
        force=args.force,
        safe_torque=args.safe_torque,
        speed_margin=args.speed_margin,
        max_missed=args.max_missed,
        timing_steps=args.timing_steps,
    )
    out = Path(args.out)
    velocity = ", v_meas" if package.reads_velocity else ""
    print(
        f"{package.observer} + {package.controller}: ctrl_step(t, q_meas{velocity}, q_ref, dq_ref, ddq_ref) -> tau "
        f"every {package.Ts_s:g} s; {package.nq} coordinates, {package.nv} torques"
    )
    report = package.replay
    if report is not None:
        verdict = "agrees"
        if report.first_sample >= 0:
            verdict = f"{report.samples_above} samples beyond {AGREEMENT:g}, the first at sample {report.first_sample}"
        print(
            f"replay of recording.bin ({report.samples} samples, {args.engine} engine): max |tau_C - tau_sim| = "
            f"{report.max_abs_nm:.2g} N·m, {report.relative:.2g} of max |tau| ({verdict})"
        )
    measured = json.loads((out / "deploy.json").read_text(encoding="utf-8")).get("measured")
    if measured:
        stack, t = measured.get("stack"), measured["timing"]
        words = f"stack {stack['bytes']} bytes, " if stack else "stack not measured (no gcc), "
        print(
            f"ctrl_step: {words}{t['median_us']:.2f} us median, {t['p999_us']:.2f} us at 99.9 %, "
            f"{t['max_us']:.1f} us max over {t['steps']} steps (README.md, 'Measured bounds')"
        )
    print(
        f"bad inputs: ctrl_step refuses them with a fault code and returns the {args.safe_torque} torque "
        "(README.md, 'Bad measurements')"
    )
    then = "make && ./replay && ./timing"
    if args.no_recording:
        then = "make (no recording.bin: replay and timing take one, see write_recording)"
    print(f"wrote {out} in {time.perf_counter() - start:.1f} s: cd {out} && {then}")
    return 0


def _add_design(sub: Any) -> None:
    from sensorless_ctrl.design import DEFAULT_BANDWIDTHS_HZ, DEFAULT_MARGIN, DEFAULT_SAFETY

    p = sub.add_parser(
        "design",
        help="super-twisting gains from the model's uncertainty, margins, chattering predicted",
        description="Bound the super-twisting loop's perturbation and its slope over the scenario's uncertainty "
        "(link masses within +-MASS_SPREAD, payload from 0 to its maximum, the disturbance's bound and slope) along "
        "its reference; design gains meeting Moreno and Osorio's condition with a margin, and L from the joints' "
        "acceleration bound; give the scenario's own gains' margins; predict the chattering by harmonic balance "
        "and measure it over torque-loop bandwidths. Writes design.json, designed.toml and figures/.",
    )
    p.add_argument("scenario", help="scenario file whose controller is super-twisting")
    p.add_argument(
        "--margin",
        type=_positive_float,
        default=DEFAULT_MARGIN,
        help=f"factor on the slope bound the designed gains meet the condition with (default {DEFAULT_MARGIN:g})",
    )
    p.add_argument(
        "--mass-spread",
        type=_nonnegative_float,
        help="link-mass uncertainty r: factors within [1-r, 1+r] (default: 0.1, the paper's, or the scenario's "
        "own factors' spread if wider)",
    )
    p.add_argument(
        "--safety",
        type=_positive_float,
        default=DEFAULT_SAFETY,
        help=f"factor on the sampled maximum of the bound, >= 1 (default {DEFAULT_SAFETY:g})",
    )
    p.add_argument(
        "--bandwidths",
        default=",".join(f"{b:g}" for b in DEFAULT_BANDWIDTHS_HZ),
        help="torque-loop bandwidths [Hz] of the chattering scan, comma-separated "
        f"(default {','.join(f'{b:g}' for b in DEFAULT_BANDWIDTHS_HZ)})",
    )
    p.add_argument("--delays", default="0", help="command delays [samples] of the scan, comma-separated (default 0)")
    p.add_argument("--no-scan", action="store_true", help="predict only: no runs")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_plugin(p)
    p.set_defaults(func=_cmd_design)


def _numbers(flag: str, text: str, kind: Callable[[str], Any], allowed: str) -> list[Any]:
    try:
        values = [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or any(not (v > 0 if kind is float else v >= 0) for v in values):
        raise InvalidParameterError(flag, text, allowed)
    return values


def _cmd_design(args: argparse.Namespace) -> int:
    from sensorless_ctrl.design.core import design_scenario
    from sensorless_ctrl.design.measure import chattering_scan
    from sensorless_ctrl.design.output import write_design
    from sensorless_ctrl.outputs import staged_output
    from sensorless_ctrl.scenario import load_scenario

    bandwidths = _numbers("--bandwidths", args.bandwidths, float, "comma-separated bandwidths > 0 [Hz]")
    delays = _numbers("--delays", args.delays, int, "comma-separated whole samples >= 0")
    start = time.perf_counter()
    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    with staged_output(out, args.force) as tmp:
        design = design_scenario(scenario, margin=args.margin, mass_spread=args.mass_spread, safety=args.safety)
        designed_s = time.perf_counter() - start
        scan = None
        if not args.no_scan:
            bar = ProgressBar("chattering scan", enabled=not args.quiet)
            scan = chattering_scan(design, bandwidths, delays, progress=bar.update)
            bar.close()
        write_design(design, tmp, scan)
    b = design.bound
    print(
        f"perturbation bound over masses +-{b.uncertainty.mass_spread:g}, "
        f"payload 0..{b.uncertainty.payload_max_kg:g} kg, "
        f"the disturbance's bound; {len(b.t_s)} samples of the reference, safety x{b.safety:g} "
        f"(designed in {designed_s:.1f} s)"
    )
    print(design.table())
    print(
        "margin: the factor by which the scenario's (a, b) meet (>1) or miss (<1) the condition for the slope bound "
        "(MO: Moreno-Osorio, L: Levant with the control gain's range); chattering: predicted with the scenario's "
        "gains on its drive"
    )
    if "L" in design.given:
        ratio = ", ".join(f"{x:.2g}" for x in design.given["L"] / design.acceleration)
        print(f"the scenario's differentiator L over the joints' acceleration bound: {ratio}")
    if scan is not None:
        print(_scan_text(scan))
    print(f"results in {out}; the scenario with the designed gains: {out / 'designed.toml'}")
    return 0


def _scan_text(scan: dict[str, Any]) -> str:
    """Per cell and joint, the prediction's error against the measurement (amplitude, frequency)."""
    import numpy as np

    from sensorless_ctrl.design.measure import FLOOR_FACTOR

    floor = np.asarray(scan["floor"]["error_amplitude_rad"])
    ideal = np.asarray(scan["ideal_floor"]["error_amplitude_rad"])
    lines = [
        f"chattering (window {scan['window_s'][0]:g}-{scan['window_s'][1]:g} s, no measurement noise; on the ideal "
        f"drive: {', '.join(f'{x:.1e}' for x in ideal)} rad, with the scenario's noise: "
        f"{', '.join(f'{x:.1e}' for x in floor)} rad): prediction / measurement - 1, amplitude | frequency "
        f"('~': the measurement is within {FLOOR_FACTOR:g}x the ideal drive's, the sampling's chattering, "
        "not the drive's)",
    ]
    for c in scan["cells"]:
        pe, me = np.asarray(c["predicted_error_rad"]), np.asarray(c["measured_error_rad"])
        pf, mf = np.asarray(c["predicted_hz"]), np.asarray(c["measured_hz"])
        with np.errstate(divide="ignore", invalid="ignore"):
            amp, fr = pe / me - 1.0, pf / mf - 1.0
        lines.append(
            f"  {c['bandwidth_hz']:>6g} Hz, delay {c['delay_samples']}: "
            + "  ".join(
                f"J{j + 1} {'' if c['above_floor'][j] else '~'}{amp[j]:+.0%} | {fr[j]:+.0%}" for j in range(len(pe))
            )
        )
    return "\n".join(lines)


def _add_schema(sub: Any) -> None:
    p = sub.add_parser(
        "schema",
        help="the JSON Schema of scenario files",
        description="Print (or write) the JSON Schema of scenario files, for editors that complete and check "
        "TOML against a schema (e.g. Taplo / Even Better TOML: put '#:schema ./scenario.schema.json' "
        "on a scenario file's first line).",
    )
    p.add_argument("--out", help="write it to this file instead of printing it")
    p.set_defaults(func=_cmd_schema)


def _cmd_schema(args: argparse.Namespace) -> int:
    from sensorless_ctrl.outputs import write_text_atomic
    from sensorless_ctrl.scenario_schema import json_schema_text

    if args.out is None:
        sys.stdout.write(json_schema_text())
        return 0
    out = Path(args.out)
    if out.is_dir():
        raise InvalidParameterError("--out", args.out, "a file path (this is a folder)")
    write_text_atomic(out, json_schema_text())
    print(f"wrote {out}")
    return 0


# ------------------------------------------------------------ the parser and the entry point
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sensorless-ctrl``."""
    parser = argparse.ArgumentParser(
        prog="sensorless-ctrl",
        description="Speed-sensorless robot motion control on Pinocchio: simulate, compare, report.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_bench(sub)
    _add_reproduce(sub)
    _add_list(sub)
    _add_reference(sub)
    _add_animate(sub)
    _add_view(sub)
    _add_check(sub)
    _add_sweep(sub)
    _add_tune(sub)
    _add_design(sub)
    _add_excite(sub)
    _add_identify(sub)
    _add_export(sub)
    _add_deploy(sub)
    _add_schema(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sensorless-ctrl``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with interruptible():  # SIGTERM unwinds like Ctrl-C: finished work is kept, workers stopped
            if getattr(args, "plugin", None):
                from sensorless_ctrl.plugins import load_plugins

                load_plugins(args.plugin)
            return int(args.func(args))
    except SensorlessCtrlError as exc:
        ProgressBar.end_line()
        print(f"sensorless-ctrl: error: {_in_flags(exc)}", file=sys.stderr)
        _print_notes(exc)
        return 2
    except OSError as exc:  # a path that cannot be read or written: one line, not a traceback
        ProgressBar.end_line()
        where = f" {exc.filename!r}" if exc.filename else ""
        print(f"sensorless-ctrl: error: cannot use{where}: {exc.strerror or exc}", file=sys.stderr)
        _print_notes(exc)
        return 2
    except KeyboardInterrupt as exc:
        _forget_unhandled_interrupt()
        if getattr(args, "func", None) is _cmd_view and not args.html:
            return 0  # the viewer runs until Ctrl-C
        ProgressBar.end_line()
        signum = signal_of(exc)
        kept = getattr(exc, "kept", "") or _completed_note()
        print(f"sensorless-ctrl: interrupted by {signal.Signals(signum).name}; {kept}", file=sys.stderr)
        return 128 + signum


def _forget_unhandled_interrupt() -> None:
    """Clear CPython's note that a KeyboardInterrupt went unhandled (the command handled it).

    A KeyboardInterrupt that passes through code run by ``exec`` of a string (SciPy's lazy
    imports do that) makes CPython note it as unhandled, and the interpreter then kills itself
    with SIGINT as it exits, whatever exit code the command returns. Each ``exec`` of a string
    starts by clearing that note, so one that raises nothing leaves it cleared.
    """
    exec("pass")  # a constant: what matters is that it runs


#: The library's parameter names that the command line sets through a flag.
FLAGS = {
    "out_dir": "--out",
    "path": "--out",
    "variation": "--vary",
    "n": "--n",
    "lanes": "--lanes",
    "histories_every": "--histories",
    "workers": "--workers",
    "scheduler": "--scheduler",
    "params": "--params",
    "budget": "--budget",
    "bounds": "--bounds",
    "record_s": "--record-s",
    "duration_s": "--duration",
    "fps": "--fps",
    "max_frames": "--max-frames",
    "port": "--port",
    "dt": "--dt",
    "format": "--format",
    "what": "--what",
    "plugin": "--plugin",
}


def _in_flags(exc: SensorlessCtrlError) -> str:
    """The error's message, with a library parameter named by the flag that sets it."""
    if not isinstance(exc, InvalidParameterError):
        return str(exc)
    base, bracket, rest = exc.name.partition("[")
    if base not in FLAGS:
        return str(exc)
    name = FLAGS[base] + (" " + rest.rstrip("]").strip("'\"") if bracket else "")
    hint = exc.hint.replace("force=True replaces it", "pass --force to replace it")
    if isinstance(exc, OutputExistsError):
        return str(OutputExistsError(name, exc.value, exc.own, hint))
    return str(InvalidParameterError(name, exc.value, exc.allowed, hint))


def _completed_note() -> str:
    """What an interruption that no command explained leaves: the outputs completed before it, if any."""
    from sensorless_ctrl.outputs import COMPLETED

    if not COMPLETED:
        return "no output folder was completed"
    names = ", ".join(str(p) for p in COMPLETED)
    return f"its output {names} was complete before the signal arrived: nothing to resume"


def _print_notes(exc: BaseException) -> None:
    for note in getattr(exc, "__notes__", ()):
        print(f"sensorless-ctrl: {note}", file=sys.stderr)


#: How long an interrupted command may take to exit once it has said what it kept [s].
EXIT_GRACE_S = 5.0


def entry() -> None:
    """The ``sensorless-ctrl`` program: :func:`main`, then exit with its code.

    An interrupted command (128 + the signal) has stopped its workers, kept its work and said so
    when :func:`main` returns. A stopped pool whose manager thread is still blocked on the pipe
    of a killed worker (:func:`~sensorless_ctrl._workers.stuck_threads`; seen rarely on a loaded
    machine, where the interpreter's exit then waited 5 s for it) makes it exit at once; any other
    shutdown that blocks ends after :data:`EXIT_GRACE_S`, so that a stopped command never hangs.
    """
    code = main()
    if code > 128:
        import os
        import threading

        from sensorless_ctrl._workers import stuck_threads

        def leave() -> None:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)

        if stuck_threads():  # the exit would wait for a thread that never ends: the work is kept, leave now
            leave()

        timer = threading.Timer(EXIT_GRACE_S, leave)
        timer.daemon = True
        timer.start()
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
