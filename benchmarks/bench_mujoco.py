"""The Python engine against MuJoCo's Python loop on the same law: computed torque with the true state.

Both loops run the Catalyst-5 (``urdf/catalyst5.urdf``, which MuJoCo reads as it is) on the
paper's circle at h = Ts = 1e-4 s with RK4, the law written in numpy, measured side by side in
one process, alternating rounds (best of each):

- MuJoCo: ``mj_fullM`` + ``qfrc_bias`` give τ = M(q)(q̈d + Kd ė + Kp e) + b(q, q̇), then
  ``mj_step`` (RK4). M and b are the ones ``mj_step`` leaves, at its last RK4 stage, as a loop
  of ``mj_step`` gives them without a further ``mj_forward`` (the cheapest exact-enough loop);
- this toolkit's Python engine: ``simulate`` with :class:`~sensorless_ctrl.TrueState` and
  :class:`~sensorless_ctrl.ComputedTorque` (the same gains), its plant stepped in C (the default
  for a run this long, ``plant_step="auto"``) and, for reference, with Pinocchio's ABA from Python
  (``plant_step="numpy"``).

Our figure is the whole ``simulate`` call (its inputs made, histories recorded, the result built);
MuJoCo's is its loop alone, the reference sampled before the clock starts. It prints µs per
step, the ratio of each of ours to MuJoCo's (the target is ≤ 1.0), and the
largest joint-angle difference between the MuJoCo loop and ours (the same law on two plants
built from one URDF; MuJoCo's law lags by its M and b). Needs ``mujoco`` (``pip install -e '.[bench]'``).

    python benchmarks/bench_mujoco.py [--duration 5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import sensorless_ctrl as sc
from sensorless_ctrl.robot import BUNDLED_URDF_DIR

H = 1e-4


def mujoco_loop(duration: float, ref: sc.JointReference, kp: np.ndarray, kd: np.ndarray, q0: np.ndarray):
    """µs per step and the joint angles of MuJoCo's loop of ``mj_step`` under computed torque."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(BUNDLED_URDF_DIR / "catalyst5.urdf"))
    model.opt.timestep = H
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    data = mujoco.MjData(model)
    n = round(duration / H)
    s = ref.sample(np.arange(n + 1) * H)
    qd, dqd, ddqd = s.q, s.v, s.a
    data.qpos[:] = q0
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    # mj_fullM(m, d, dst) in newer MuJoCo, mj_fullM(m, dst, qM) in older: the arguments chosen once
    full_m, args = mujoco.mj_fullM, ((model, data, M) if _fullm_takes_data() else (model, M, data.qM))
    q = np.empty((n + 1, model.nq))
    start = time.perf_counter()
    for k in range(n):
        q[k] = data.qpos
        full_m(*args)
        a = ddqd[k] + kd * (dqd[k] - data.qvel) + kp * (qd[k] - data.qpos)
        data.qfrc_applied[:] = M @ a + data.qfrc_bias
        mujoco.mj_step(model, data)
    wall = time.perf_counter() - start
    q[n] = data.qpos
    return 1e6 * wall / n, q


def ours(duration: float, ref: sc.JointReference, robot: sc.Robot, q0: np.ndarray, plant_step: str):
    """µs per step and the joint angles of the Python engine under the same law."""
    plant = sc.Plant.from_nominal(robot)
    observer, controller = sc.TrueState(robot, H), sc.ComputedTorque(robot, H)
    start = time.perf_counter()
    result = sc.simulate(
        plant, observer, controller, ref, duration, h_s=H, q0=q0, v0=np.zeros(robot.nv), plant_step=plant_step
    )
    wall = time.perf_counter() - start
    assert result.meta["plant_step"] == ("c" if plant_step != "numpy" else "numpy"), result.meta
    return 1e6 * wall / round(duration / H), result.q


def _fullm_takes_data() -> bool:
    import inspect

    import mujoco

    doc = inspect.getdoc(mujoco.mj_fullM) or ""
    return "d: mujoco._structs.MjData" in doc


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated time per loop [s]")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (best of)")
    args = parser.parse_args(argv)
    try:
        import mujoco
    except ImportError:
        print("bench_mujoco: mujoco is not installed (pip install -e '.[bench]'); nothing measured")
        return 2
    robot = sc.load_robot("catalyst5")
    ref = sc.make_reference(robot, "circle", args.duration)
    q0 = ref.sample(np.zeros(1)).q[0]
    ct = sc.ComputedTorque(robot, H)
    ours(0.05, ref, robot, q0, "c")  # the plant in C compiled (once per machine: cached), outside the timing
    best = {"mujoco": np.inf, "c": np.inf, "numpy": np.inf}
    angles = {}
    for _ in range(args.rounds):
        us, angles["mujoco"] = mujoco_loop(args.duration, ref, ct.kp, ct.kd, q0)
        best["mujoco"] = min(best["mujoco"], us)
        for how in ("c", "numpy"):
            us, angles[how] = ours(args.duration, ref, robot, q0, how)
            best[how] = min(best[how], us)
    steps = round(args.duration / H)
    print(
        f"computed torque + true state, Catalyst-5, paper circle, {args.duration:g} s at h = Ts = {H:g} s "
        f"({steps} steps), RK4, one process, best of {args.rounds} alternating rounds; mujoco {mujoco.__version__}"
    )
    print(f"{'loop':<52}{'µs/step':>9}{'ratio to MuJoCo':>17}")
    rows = [
        ("MuJoCo: mj_fullM + qfrc_bias, mj_step (RK4)", "mujoco"),
        ("sensorless_ctrl Python engine, plant in C (default)", "c"),
        ("sensorless_ctrl Python engine, plant on Pinocchio", "numpy"),
    ]
    for label, key in rows:
        print(f"{label:<52}{best[key]:9.1f}{best[key] / best['mujoco']:17.2f}")
    n = min(len(angles["mujoco"]), len(angles["c"]))
    diff = np.abs(angles["mujoco"][:n] - angles["c"][:n]).max()
    same = np.abs(angles["c"] - angles["numpy"]).max()
    print(f"largest |q_MuJoCo - q_ours|: {diff:.1e} rad; ours, plant in C against on Pinocchio: {same:.0e} rad")
    print(f"ratio (Python engine, default) / MuJoCo: {best['c'] / best['mujoco']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
