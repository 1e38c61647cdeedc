"""A custom controller in a few lines: PD on an integral sliding surface, against super-twisting.

The law is written once, on the backend ``ops``: the Python engine evaluates it, the compiled
engine and the CasADi export trace it. Run it as a script to compare it with super-twisting on
the paper's circle, on both engines, and to export it as a CasADi function and C code.
"""

import tempfile
import time
from pathlib import Path

import numpy as np

import sensorless_ctrl as sc
from sensorless_ctrl.symbolic import export_law


class IntegralSlidingPD(sc.Controller):
    """τ = M̂(q̈d + c ė + k s) + Ĉ q̂̇ + ĝ with s = ė + c e + c² ∫e dt; its state is ∫e dt."""

    def __init__(self, robot, dt_s, c=12.0, k=80.0):
        super().__init__(robot, dt_s)
        self.c, self.k = c, k

    def initial_state(self, ops, q_hat, v_hat):
        return ops.zeros(self.n)

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        e, edot = ops.difference(q_hat, qd), dqd - v_hat
        s = edot + self.c * e + self.c**2 * state
        tau = ops.rnea(q_hat, v_hat, ddqd + self.c * edot + self.k * s)
        return state + self.dt_s * e, tau


def main():
    robot = sc.load_robot("catalyst5")
    noise, dist, pay = sc.MeasurementNoise("uniform", 1e-4), sc.paper_disturbance(), sc.PayloadProfile.paper()
    plant = sc.Plant.from_nominal(
        robot, [1.08, 0.92, 1.06, 0.95, 1.04], payload=pay, disturbance=dist, position_noise=noise
    )
    reference = sc.make_reference(robot, "circle", 3.0)
    q0 = reference.sample(np.zeros(1)).q[0] + 0.1
    laws = {"integral sliding PD": IntegralSlidingPD, "super-twisting": sc.SuperTwisting}
    results = {}
    for name, law in laws.items():
        results[name] = runs = {}
        for engine in ("python", "compiled"):
            obs, ctl = sc.LevantDifferentiator(robot, 1e-4), law(robot, 1e-4)
            for _ in range(1 if engine == "python" else 2):  # the first compiled run compiles (once, then cached)
                start = time.perf_counter()
                run = sc.Run(plant, obs, ctl, reference, 3.0, q0=q0, v0=np.zeros(5), seed=1)
                runs[engine] = sc.run_on_engine(engine, run)
                runs[engine + " µs/step"] = 1e6 * (time.perf_counter() - start) / 30_000
        py, comp = runs["python"], runs["compiled"]
        early = py.t_s <= 0.02
        dq = np.abs(py.q[early] - comp.q[early]).max()
        print(f"{name:<20} IAE per joint:", np.round(sc.compute_metrics(py).iae, 4))
        print(
            f"{'':<20} {runs['python µs/step']:.1f} µs/step (Python), {runs['compiled µs/step']:.2f} µs/step "
            f"(compiled); engines' largest |Δq| over the first 20 ms: {dq:.1e} rad"
        )
    with tempfile.TemporaryDirectory() as out:
        exported = export_law(IntegralSlidingPD(robot, 1e-4), Path(out))
        step = exported[1]
        print(f"exported {step.name}: {step.casadi_file.name}, {step.c_file.name}, {step.library.name}")
    return results


if __name__ == "__main__":
    main()
