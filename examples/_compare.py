"""What the examples share: a user's law, sensorless on the paper's circle, on both engines, then exported."""

import tempfile
import time
from pathlib import Path

import numpy as np

import sensorless_ctrl as sc
from sensorless_ctrl.symbolic import export_law


def run_both_engines(law, robot_name="catalyst5", duration_s=3.0):
    """``law(robot, dt_s)`` with the Levant differentiator, 1 kg picked up at 2 s, noise 1e-4 rad; both engines."""
    robot = sc.load_robot(robot_name)
    plant = sc.Plant.from_nominal(
        robot,
        1.05,
        payload=sc.PayloadProfile.paper(),
        disturbance=sc.paper_disturbance() if robot_name == "catalyst5" else None,
        position_noise=sc.MeasurementNoise("uniform", 1e-4),
    )
    reference = sc.make_reference(robot, "circle", duration_s)
    q0 = robot.integrate(reference.sample(np.zeros(1)).q[0], np.full(robot.nv, 0.05))
    runs = {}
    for engine in ("python", "compiled"):
        start = time.perf_counter()
        runs[engine] = sc.run_on_engine(
            engine, plant, sc.LevantDifferentiator(robot, 1e-4), law(robot, 1e-4), reference, duration_s,
            q0=q0, v0=np.zeros(robot.nv), seed=1,
        )  # fmt: skip
        runs[engine + " s"] = time.perf_counter() - start
    py, comp = runs["python"], runs["compiled"]
    early = py.t_s <= 0.02
    settle = duration_s - 0.5  # the last half second
    metrics = sc.compute_metrics(py, t_settle_s=settle, robot=robot)
    print(f"{law.__name__} on {robot.name}: IAE per joint {np.round(metrics.iae, 4)} rad·s")
    print(
        f"  tool error after {settle:g} s: RMS {metrics.tool_rms_after_mm:.2f} mm, "
        f"peak {metrics.tool_peak_after_mm:.2f} mm"
    )
    print(
        f"  Python engine {runs['python s']:.1f} s, compiled {runs['compiled s']:.1f} s (compile included); "
        f"engines' largest |Δq| over the first 20 ms: {np.abs(py.q[early] - comp.q[early]).max():.1e} rad"
    )
    with tempfile.TemporaryDirectory() as out:
        step = export_law(law(robot, 1e-4), Path(out))[1]
        print(f"  exported {step.name}: {step.casadi_file.name}, {step.c_file.name}, {step.library.name}")
    return runs
