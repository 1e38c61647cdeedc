"""Slotine–Li written by a user on the design API: the Coriolis matrix is one operation, ``ops.coriolis``.

τ = M̂ q̈r + Ĉ(q̂, q̂̇) q̇r + ĝ + K s, with q̇r = q̇d + Λ e and s = ė + Λ e (the built-in
``sc.SlotineLi`` is the same law with per-joint gains). Run it: it tracks the paper's circle
sensorless, on both engines, and exports.
"""

import numpy as np

import sensorless_ctrl as sc


class UserSlotineLi(sc.Controller):
    """Slotine–Li: τ = M̂ q̈r + Ĉ q̇r + ĝ + K s (K = k times M̂'s diagonal at rest)."""

    def __init__(self, robot, dt_s, lam=10.0, k=40.0):
        super().__init__(robot, dt_s)
        self.lam, self.K = lam, k * np.diag(self.ops.mass(robot.q_rest))

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        e, edot = ops.difference(q_hat, qd), dqd - v_hat
        dqr, ddqr = dqd + self.lam * e, ddqd + self.lam * edot
        tau = ops.mass(q_hat) @ ddqr + ops.coriolis(q_hat, v_hat) @ dqr + ops.gravity(q_hat)
        return None, tau + self.K * (edot + self.lam * e)


def main():
    from _compare import run_both_engines

    return run_both_engines(UserSlotineLi)


if __name__ == "__main__":
    main()
