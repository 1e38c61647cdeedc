"""The optimal robust exact first-order differentiator with Lipschitz-continuous output.

R. Aldana-López, R. Seeber, H. Haimovich, D. Gómez-Gutiérrez, "Optimal robust exact first-order
differentiators with Lipschitz-continuous output", IEEE Transactions on Automatic Control (2025),
doi:10.1109/TAC.2025.3555481, arXiv:2404.05863; reference code: github.com/RodrigoAldana/OREdiff.

A sample-based differentiator: among all estimators that are exact without noise for signals
whose derivative is L-Lipschitz (|f̈| ≤ L) and robust to bounded noise, it attains the best
worst-case accuracy 2 √(2 N L) + L Δ / 2 for a noise bound N, without knowing N. At sample k, with
the last k̄ + 1 samples f_k … f_(k−k̄) and Δ the sample time:

1. the noise is estimated from how far the samples stray from every chord, beyond what the
   curvature bound L allows:

       Q_lj = f_(k−j) − f_k + (f_k − f_(k−l)) j / l,
       N̂   = max(0, max over 2 ≤ l ≤ k̄, 1 ≤ j < l of (|Q_lj| − L Δ² j (l − j) / 2) / 2);

2. the window that balances noise against curvature is l̂ = min(k̄, max(1, ⌈2 √(N̂ / L) / Δ⌉));
3. the estimate is the secant over that window, y_k = (f_k − f_(k−l̂)) / (l̂ Δ);
4. the output is made Lipschitz-continuous by a rate limiter of slope γ (the paper's output
   filter): u_k = u_(k−1) + clip(y_k − u_(k−1), −γ Δ, γ Δ). γ > L is needed for the output to
   follow ḟ; the default 2 L follows the reference code's example (γ = 1.96 for L = 1).

The memory k̄ = ⌈√(2 N̄ / (L Δ²)) + 1⌉ is the window the largest noise N̄ to be handled calls for;
only k̄ depends on N̄. Before k̄ samples have arrived, the history is taken as constant at the first
sample (a wrong initial state that the benchmark's convergence time measures).

Samples are kept as joint coordinates unwrapped along the motion (sums of ``pin.difference`` of
consecutive samples), so continuous joints are differentiated through ±π.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl._validate import boolean, per_joint, positive_scalar
from sensorless_ctrl.backend import Backend, Measurement
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers.base import OBSERVERS, Observer
from sensorless_ctrl.observers.levant import default_acceleration_bound
from sensorless_ctrl.robot import Robot

__all__ = ["MAX_MEMORY", "OptimalRobustExactDifferentiator"]

#: The largest memory k̄ accepted (samples); the work per sample grows as k̄².
MAX_MEMORY = 200

#: An allowance that excludes a chord (l beyond a joint's own k̄).
_EXCLUDED = 1e300


@OBSERVERS.register("ore")
class OptimalRobustExactDifferentiator(Observer):
    """Aldana-López et al.'s optimal robust exact differentiator, vectorized over joints.

    Args:
        robot: The observed robot.
        dt_s: Sample time Δ [s].
        L: Lipschitz constant of ḟ, i.e. bound of |f̈| per joint [rad/s²] (> 0). Default: the
            bound the default Levant gains imply
            (:func:`~sensorless_ctrl.observers.levant.default_acceleration_bound`).
        noise_bound: N̄ [rad], the largest noise bound to be handled; sets the memory k̄.
        gamma: γ per joint [rad/s²], the output's Lipschitz constant (> 0). Default: 2 L.
        output_filter: Apply the rate limiter (the Lipschitz-continuous output); without it,
            the raw secant y_k is the estimate.
    """

    def __init__(
        self,
        robot: Robot,
        dt_s: float,
        L: float | tuple[float, ...] | None = None,
        noise_bound: float = 1e-4,
        gamma: float | tuple[float, ...] | None = None,
        output_filter: bool = True,
    ) -> None:
        super().__init__(robot, dt_s)
        self.L = per_joint("L", default_acceleration_bound(robot) if L is None else L, self.n, positive=True)
        self.noise_bound = positive_scalar("noise_bound", noise_bound)
        self.gamma = per_joint("gamma", 2.0 * self.L if gamma is None else gamma, self.n, positive=True)
        self.output_filter = boolean("output_filter", output_filter)
        delta, n = self.dt_s, self.n
        memory = np.ceil(np.sqrt(2.0 * self.noise_bound / (self.L * delta**2)) + 1.0)
        if memory.max() > MAX_MEMORY:
            raise InvalidParameterError(
                "noise_bound",
                noise_bound,
                f"a bound giving a memory of at most {MAX_MEMORY} samples (√(2 N̄ / (L Δ²)) + 1 ≤ {MAX_MEMORY})",
                f"N̄ = {noise_bound:g} rad with L = {self.L.min():g} rad/s² and Δ = {delta:g} s "
                f"needs {int(memory.max())}",
            )
        self.memory = memory.astype(int)
        kbar = int(self.memory.max())
        self._kbar = kbar
        # The chords (l, j), 2 ≤ l ≤ k̄, 1 ≤ j < l, pair-major and joint-minor over a buffer laid out
        # sample-major: element s·n + i is joint i's sample f_(k−s).
        pairs = [(length, j) for length in range(2, kbar + 1) for j in range(1, length)]
        self._npairs = len(pairs)
        joint = np.tile(np.arange(n), len(pairs))
        ls = np.repeat([length for length, _ in pairs], n)
        js = np.repeat([j for _, j in pairs], n)
        self._now = joint
        self._at_j = js * n + joint
        self._at_l = ls * n + joint
        self._ratio = js / ls
        allowance = np.tile(self.L, len(pairs)) * delta**2 * js * (ls - js) / 2.0
        self._allowance = np.where(ls <= np.tile(self.memory, len(pairs)), allowance, _EXCLUDED)
        self._scale = 2.0 / (np.sqrt(self.L) * delta)
        # The secants (f_k − f_(k−l)) / (l Δ), l = 1 … k̄, laid out as the buffer's samples 1 … k̄.
        self._now_all = np.tile(np.arange(n), kbar)
        self._lengths = np.repeat(np.arange(1, kbar + 1), n).astype(float)
        self._inverse_span = 1.0 / (self._lengths * delta)
        self._memory = self.memory.astype(float)
        self._step = self.gamma * delta
        self._one = np.ones(n)

    def start(self, ops: Backend, meas: Measurement) -> tuple[Any, Any, Any]:
        y = meas.position
        buffer = ops.zeros((self._kbar + 1) * self.n)
        v = ops.zeros(self.n)
        return (y, buffer, v), y, v

    def update(self, ops: Backend, state: Any, meas: Measurement) -> tuple[Any, Any, Any]:
        y_prev, buffer, u = state
        n, kbar = self.n, self._kbar
        y = meas.position
        latest = buffer[:n] + ops.difference(y_prev, y)
        buffer = ops.concat(latest, buffer[: kbar * n])
        if self._npairs:
            now = buffer[self._now]
            q = buffer[self._at_j] - now + self._ratio * (now - buffer[self._at_l])
            noise = _blockwise(ops, ops.maximum, 0.5 * (ops.abs(q) - self._allowance), self._npairs, n)
            noise = ops.maximum(noise, 0.0 * self._one)
        else:
            noise = 0.0 * self._one
        window = -ops.floor(-self._scale * ops.sqrt(noise))  # ⌈2 √(N̂/L) / Δ⌉
        window = ops.clip(window, self._one, self._memory)
        # The secant over the chosen window: the one-hot sum over the windows 1 … k̄.
        secants = (buffer[self._now_all] - buffer[n:]) * self._inverse_span
        chosen = ops.where(ops.abs(window[self._now_all] - self._lengths) < 0.5, secants, 0.0 * secants)
        raw = _blockwise(ops, lambda a, b: a + b, chosen, kbar, n)
        if self.output_filter:
            u = u + ops.clip(raw - u, -self._step, self._step)
        else:
            u = raw
        return (y, buffer, u), y, u

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.registered_name,
            "L": self.L.tolist(),
            "noise_bound": self.noise_bound,
            "gamma": self.gamma.tolist(),
            "output_filter": self.output_filter,
            "memory": self.memory.tolist(),
        }


def _blockwise(ops: Any, combine: Any, values: Any, blocks: int, n: int) -> Any:
    """``combine`` (max, +) of ``blocks`` consecutive n-vectors elementwise, by a balanced tree."""
    while blocks > 1:
        half = blocks // 2
        top = combine(values[: half * n], values[half * n : 2 * half * n])
        values = ops.concat(top, values[2 * half * n :]) if blocks % 2 else top
        blocks = half + blocks % 2
    return values
