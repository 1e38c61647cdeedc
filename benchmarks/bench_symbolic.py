"""µs per call of each dynamics function: Pinocchio from Python, the CasADi function
interpreted, and the generated C compiled and loaded back, side by side in one run.

    python benchmarks/bench_symbolic.py [--robot catalyst5] [--calls 2000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.symbolic import DYNAMICS_FUNCTIONS, build_dynamics, c_compiler, export_function, load_compiled


def per_call_us(fn, args, calls: int) -> float:
    fn(*args)
    start = time.perf_counter()
    for _ in range(calls):
        fn(*args)
    return 1e6 * (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="catalyst5")
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    robot = load_robot(args.robot)
    model, data = robot.model, robot.model.createData()
    fid = robot.tool_frame_id
    rng = np.random.default_rng(0)
    q = robot.from_coordinates(rng.uniform(-1, 1, robot.nv))
    v, a, tau = rng.uniform(-1, 1, (3, robot.nv))

    def fk(q):
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[fid]

    pinocchio = {
        "rnea": (lambda: pin.rnea(model, data, q, v, a)),
        "crba": (lambda: pin.crba(model, data, q)),
        "coriolis": (lambda: pin.computeCoriolisMatrix(model, data, q, v)),
        "gravity": (lambda: pin.computeGeneralizedGravity(model, data, q)),
        "nle": (lambda: pin.nonLinearEffects(model, data, q, v)),
        "aba": (lambda: pin.aba(model, data, q, v, tau)),
        "fk_tool": (lambda: fk(q)),
        "jacobian_tool": (lambda: pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)),
    }
    inputs = {
        "rnea": (q, v, a),
        "crba": (q,),
        "coriolis": (q, v),
        "gravity": (q,),
        "nle": (q, v),
        "aba": (q, v, tau),
        "fk_tool": (q,),
        "jacobian_tool": (q,),
    }
    sym = build_dynamics(robot)
    tmp = Path(tempfile.mkdtemp())
    compiled = {}
    if c_compiler() is not None:
        for name in DYNAMICS_FUNCTIONS:
            exported = export_function(sym[name], tmp, ("c",))
            compiled[name] = load_compiled(name, exported.library)
    print(f"{robot.name}: nq = {robot.nq}, µs per call (mean of {args.calls}), one process")
    print("one call each from Python, and per evaluation inside one batched call of 1000 (f.map):")
    header = f"{'function':<15}{'pinocchio':>11}{'casadi':>9}{'C':>9}{'casadi/1000':>13}{'C/1000':>9}"
    print(header)
    batch = 1000
    for name in DYNAMICS_FUNCTIONS:
        t_pin = per_call_us(pinocchio[name], (), args.calls)
        t_sym = per_call_us(sym[name], inputs[name], args.calls)
        t_c = per_call_us(compiled[name], inputs[name], args.calls) if name in compiled else float("nan")
        big = [np.tile(np.asarray(x)[:, None], (1, batch)) for x in inputs[name]]
        t_sym_b = per_call_us(sym[name].map(batch), big, max(3, args.calls // 200)) / batch
        if name in compiled:
            mapped = export_function(sym[name].map(batch, "serial"), tmp, ("c",))
            t_c_b = per_call_us(load_compiled(mapped.name, mapped.library), big, max(3, args.calls // 200)) / batch
        else:
            t_c_b = float("nan")
        print(f"{name:<15}{t_pin:11.2f}{t_sym:9.2f}{t_c:9.2f}{t_sym_b:13.3f}{t_c_b:9.3f}")
    print("µs; a single call is dominated by Python's call overhead, the batched columns show the evaluation")


if __name__ == "__main__":
    main()
