"""Compile latency against speed: the compiled engine's C built at each optimisation level.

For each law set (the paper's super-twisting + Levant, DO-CTC with its velocity sensor, and the
user law of ``examples/custom_controller.py``) and each lane count, prints the time to trace the
sample function, to generate its C, to compile it with ``-O1``, ``-O2`` and ``-O3`` (the other
flags as the engine's: ``-march``, no FMA contraction), and the µs per run-step of a 1 s run of
each build, measured side by side in one run (best of ``--repeat``). The engine's default
(:data:`sensorless_ctrl.native.batched_c.OPT_LEVELS`) is marked: it is the level that this table
chose, per lane count. The engine builds it split into one unit per core, compiled side by side
(``generate_units``, ``compile_units``); that row gives its wall time, and the same end state.

Every build computes the same numbers (``-ffp-contract=off``): the script checks that the end
state of each build equals the default build's bit for bit.

Then the engine's own build, the wait of a design loop: the plant's part of the sample is
compiled once per plant and linked into every law's library (``build_sample_parts``), so the
first run of a new law compiles only the law. For each law set (the paper's two, the
Slotine–Li example) it prints, on a cold cache and on a cache that holds the plant, the time
to trace, to generate the C, to compile and link, and to load: the whole wait before the first
sample.

    python benchmarks/bench_compile.py [--repeat 2] [--lanes 1,4,8] [--sections levels,engine]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from sensorless_ctrl.engine.compiled import _BatchedRollout, build_sample_function, model_inertias, sample_inputs
from sensorless_ctrl.native import batched_c
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.simulate import prepare_run, steps_per_sample
from sensorless_ctrl.symbolic.export import c_compiler, compile_units

ROOT = Path(__file__).resolve().parents[1]
LEVELS = ("-O1", "-O2", "-O3")


def _example(name, law):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return getattr(module, law)


def _build(plant, observer, controller, lanes, cores, folder, stored):
    """One engine build in ``folder``: (trace, generate, compile + link, load) [s]; ``stored``: the plant's objects."""
    from sensorless_ctrl.engine.compiled import _BatchedRollout, build_sample_parts
    from sensorless_ctrl.symbolic.export import compile_objects, link_objects

    t0 = time.perf_counter()
    parts = build_sample_parts(plant, observer, controller, 1e-4, 1)
    t1 = time.perf_counter()
    sources = batched_c.engine_sources(parts.law, parts.plant, lanes, 1 + cores, parts.layout)
    if stored is None:
        sources += batched_c.plant_sources(parts.plant, lanes, cores)
    files = []
    for i, text in enumerate(sources):
        files.append(folder / f"unit{i}.c")
        files[-1].write_text(text)
    t2 = time.perf_counter()
    flags = batched_c.compile_flags(lanes)
    objects = compile_objects(files, flags)
    link_objects(objects + (stored or []), folder / "lib.so", flags)
    t3 = time.perf_counter()
    _BatchedRollout(folder / "lib.so")
    t4 = time.perf_counter()
    return (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)


def engine_builds(lanes_list, repeat):
    """The engine's build of each law set: cold, then with the plant's part compiled by an earlier law."""
    from sensorless_ctrl.engine.compiled import build_sample_parts
    from sensorless_ctrl.symbolic.export import compile_objects

    sta = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml").with_overrides(
        {"duration_s": 1.0}
    )
    do = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_do_ctc.toml").with_overrides({"duration_s": 1.0})
    b, d = sta.build(), do.build()
    slotine_li = _example("slotine_li", "UserSlotineLi")(b.robot, 1e-4)
    sets = [
        ("super-twisting + Levant", b.plant, b.observer, b.controller),
        ("DO-CTC + velocity sensor", d.plant, d.observer, d.controller),
        ("Slotine-Li example + Levant", b.plant, b.observer, slotine_li),
    ]
    cores = os.cpu_count() or 1
    print(f"\nthe engine's build: the first run of a law set waits this long [s] (best of {repeat}, {cores} cores)")
    head = ("law set", "lanes", "cache", "trace", "generate", "compile", "load", "total")
    widths = (28, 5, 14, 6, 8, 7, 5, 6)
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, widths)))
    for name, plant, observer, controller in sets:
        for lanes in lanes_list:
            with tempfile.TemporaryDirectory(prefix="bench-engine-") as tmp:
                plant_dir = Path(tmp) / "plant"
                plant_dir.mkdir()
                parts = build_sample_parts(plant, observer, controller, 1e-4, 1)
                plant_files = []
                for i, text in enumerate(batched_c.plant_sources(parts.plant, lanes, cores)):
                    plant_files.append(plant_dir / f"plant{i}.c")
                    plant_files[-1].write_text(text)
                stored = compile_objects(plant_files, batched_c.compile_flags(lanes))  # an earlier law's
                for cache, objects in (("cold", None), ("plant compiled", stored)):
                    best = None
                    for r in range(repeat):
                        folder = Path(tmp) / f"{cache[0]}{r}"
                        folder.mkdir()
                        row = _build(plant, observer, controller, lanes, cores, folder, objects)
                        best = row if best is None or row[-1] < best[-1] else best
                    cells = [f"{name:>28}", f"{lanes:>5}", f"{cache:>14}"]
                    cells += [f"{v:>{w}.2f}" for v, w in zip(best, widths[3:])]
                    print(" ".join(cells))


def law_sets():
    sta = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml").with_overrides(
        {"duration_s": 1.0}
    )
    do = load_scenario(PAPER_SCENARIO_DIR / "paper_geometry_circle_do_ctc.toml").with_overrides({"duration_s": 1.0})
    out = []
    for name, scenario in (("super-twisting + Levant", sta), ("DO-CTC + velocity sensor", do)):
        b = scenario.build()
        out.append((name, b, b.observer, b.controller, scenario.spec))
    law = _example("custom_controller", "IntegralSlidingPD")
    b = sta.build()
    out.append(("user law (integral sliding PD) + Levant", b, b.observer, law(b.robot, sta.spec.Ts_s), sta.spec))
    return out


def measure(name, built, observer, controller, spec, lanes_list, repeat, folder):
    h, m = spec.h_s, steps_per_sample(spec.h_s, spec.Ts_s)
    start = time.perf_counter()
    fn, layout = build_sample_function(built.plant, observer, controller, h, m)
    trace_s = time.perf_counter() - start
    prep = prepare_run(Run(built.plant, observer, controller, built.reference, spec.duration_s, built.q0, None, 1, h))
    U1 = sample_inputs(prep, built.plant)
    nq, nv = built.robot.nq, built.robot.nv
    a, b = layout["x.plant_inertias"]
    rows = []
    for lanes in lanes_list:
        start = time.perf_counter()
        source = batched_c.generate(fn, lanes)
        gen_s = time.perf_counter() - start
        c_file = folder / f"r{lanes}.c"
        c_file.write_text(source)
        x = np.zeros((fn.size1_in(0), lanes))
        for i in range(lanes):
            x[:nq, i], x[nq : nq + nv, i] = prep.q0, prep.v0
            x[a:b, i] = model_inertias(built.plant.robot.with_payload(0.0))
        U = np.repeat(U1[:, :, None], lanes, axis=2)
        ends = {}
        for level in LEVELS:
            flags = [level if f.startswith("-O") else f for f in batched_c.compile_flags()]
            compile_s = run_s = float("inf")
            for r in range(repeat):
                lib = folder / f"lib{lanes}{level}{r}.so"
                t0 = time.perf_counter()
                subprocess.run(
                    [c_compiler(), *flags, "-shared", "-fPIC", str(c_file), "-o", str(lib), "-lm"],
                    check=True,
                    capture_output=True,
                )
                compile_s = min(compile_s, time.perf_counter() - t0)
                rollout = _BatchedRollout(lib)
                rollout(x, U[:50])
                t0 = time.perf_counter()
                x_end, _ = rollout(x, U)
                run_s = min(run_s, time.perf_counter() - t0)
                ends[level] = x_end
            rows.append((lanes, level, gen_s, compile_s, 1e6 * run_s / (len(U) * lanes)))
        default = batched_c.opt_level(lanes)
        split_s = float("inf")  # the engine's own build: the parts in one unit per core, compiled side by side
        for r in range(repeat):
            units = batched_c.generate_units(fn, lanes, 1 + (os.cpu_count() or 1))
            files = []
            for i, text in enumerate(units):
                files.append(folder / f"u{lanes}_{r}_{i}.c")
                files[-1].write_text(text)
            t0 = time.perf_counter()
            lib = compile_units(files, folder / f"libsplit{lanes}{r}.so", batched_c.compile_flags(lanes))
            split_s = min(split_s, time.perf_counter() - t0)
            x_split, _ = _BatchedRollout(lib)(x, U)
            if not np.array_equal(x_split, ends[default]):
                raise SystemExit(f"{name}: the split build's end state differs from the one-unit build's")
        rows.append((lanes, f"{default} split", gen_s, split_s, float("nan")))
        for level, x_end in ends.items():
            if not np.array_equal(x_end, ends[default]):
                raise SystemExit(f"{name}: the {level} build's end state differs from the {default} build's")
    print(f"\n{name}: trace {trace_s:.2f} s, {fn.n_instructions()} instructions")
    print(f"{'lanes':>5} {'level':>9} {'generate [s]':>12} {'compile [s]':>11} {'µs/run-step':>11}  default")
    for lanes, level, gen_s, compile_s, us in rows:
        mark = "  <-" if level == batched_c.opt_level(lanes) else "  <- the engine's build" if "split" in level else ""
        speed = "(same code)" if np.isnan(us) else f"{us:.2f}"
        print(f"{lanes:>5} {level:>9} {gen_s:>12.2f} {compile_s:>11.2f} {speed:>11}{mark}")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="builds and runs per option (best kept)")
    parser.add_argument("--lanes", default="1,4,8", help="lane counts, comma-separated")
    parser.add_argument("--sections", default="levels,engine", help="levels (the -O table), engine (its build)")
    args = parser.parse_args(argv)
    sections = set(args.sections.split(","))
    if c_compiler() is None:
        print("no C compiler: nothing to measure")
        return 1
    lanes = [int(x) for x in args.lanes.split(",")]
    print(f"-march={batched_c.target_isa()}; each figure the best of {args.repeat}; 1 s runs at h = Ts = 1e-4 s")
    if "levels" in sections:
        with tempfile.TemporaryDirectory(prefix="bench-compile-") as tmp:
            for i, item in enumerate(law_sets()):
                folder = Path(tmp) / str(i)
                folder.mkdir()
                measure(*item, lanes, args.repeat, folder)
    if "engine" in sections:
        engine_builds(lanes, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
