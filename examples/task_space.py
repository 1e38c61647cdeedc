"""A task-space controller written by a user: inverse dynamics on the tool's position, with a posture term.

The tool's reference is the forward kinematics of the joint reference (p_d = p(qd), ṗ_d = J qd',
p̈_d = J qd'' + J̇ qd'); the task acceleration a_x = p̈_d + Kd ė_x + Kp e_x is obtained through the
operational-space inertia Λ = (J M⁻¹ Jᵀ)⁻¹, and the joint reference is tracked in the null space
(the built-in ``sc.OperationalSpace`` is the same law, damped at singularities).
"""

import sensorless_ctrl as sc


class UserTaskSpace(sc.Controller):
    """τ = M a0 + h + Jᵀ Λ (a_x − J̇v − J a0), a0 = posture PD; the tool's position tracks p(qd)."""

    def __init__(self, robot, dt_s, kp=900.0, kd=60.0, kp0=100.0, kd0=20.0):
        super().__init__(robot, dt_s)
        self.kp, self.kd, self.kp0, self.kd0 = kp, kd, kp0, kd0

    def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
        J, Jd = ops.frame_jacobian(q_hat)[:3, :], ops.frame_jacobian(qd)[:3, :]
        e_x = ops.frame_position(qd) - ops.frame_position(q_hat)
        edot_x = Jd @ dqd - J @ v_hat
        a_x = Jd @ ddqd + ops.frame_jdot_v(qd, dqd)[:3] + self.kd * edot_x + self.kp * e_x
        a0 = ddqd + self.kd0 * (dqd - v_hat) + self.kp0 * ops.difference(q_hat, qd)
        M = ops.mass(q_hat)
        force = ops.solve(J @ ops.solve(M, J.T), a_x - ops.frame_jdot_v(q_hat, v_hat)[:3] - J @ a0)
        return None, M @ a0 + ops.nle(q_hat, v_hat) + J.T @ force


def main():
    from _compare import run_both_engines

    return run_both_engines(UserTaskSpace)


if __name__ == "__main__":
    main()
