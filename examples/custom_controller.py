"""A custom controller in a few lines: PD on an integral sliding surface, against super-twisting."""

import numpy as np

import sensorless_ctrl as sc


class IntegralSlidingPD(sc.Controller):
    """τ = M̂(q̈d + c ė + k s) + Ĉ q̂̇ + ĝ with s = ė + c e + c² ∫e dt; its state is ∫e dt."""

    def __init__(self, model, dt_s, c=12.0, k=80.0):
        super().__init__(model, dt_s)
        self.c, self.k = c, k

    def initial_state(self, q_hat, v_hat):
        return np.zeros(self.n)

    def update(self, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        e, edot = self.error(q_hat, qd), dqd - v_hat
        s = edot + self.c * e + self.c**2 * state
        tau = self.inverse_dynamics(q_hat, v_hat, ddqd + self.c * edot + self.k * s)
        return state + self.dt_s * e, tau


robot = sc.load_robot("catalyst5")
noise, dist, pay = sc.MeasurementNoise("uniform", 1e-4), sc.paper_disturbance(), sc.PayloadProfile.paper()
plant = sc.Plant.from_nominal(
    robot, [1.08, 0.92, 1.06, 0.95, 1.04], payload=pay, disturbance=dist, position_noise=noise
)
reference = sc.make_reference(robot, "circle", 3.0)
q0 = reference.sample(np.zeros(1)).q[0] + 0.1
controllers = {"integral sliding PD": IntegralSlidingPD(robot, 1e-4), "super-twisting": sc.SuperTwisting(robot, 1e-4)}
results = {}
for name, ctl in controllers.items():
    obs = sc.LevantDifferentiator(robot, 1e-4)
    results[name] = res = sc.simulate(plant, obs, ctl, reference, 3.0, q0=q0, v0=np.zeros(5), seed=1)
    print(f"{name:<20} IAE per joint:", np.round(sc.compute_metrics(res).iae, 4))
