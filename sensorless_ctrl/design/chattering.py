"""The super-twisting loop's chattering predicted by harmonic balance (Boiko and Fridman, IEEE TAC 50(9), 2005).

**The linear part.** With the computed-torque terms, a torque loop G_a(s) between the law's
torque and the link's, and the control's gain Γ (diag M_p⁻¹ M̂, 1 on the nominal model), the
error of joint j obeys ë = −Γ G_a(s) (v + c ė) about the reference (the reference's own terms
are slow beside the chattering), so that σ = c e + ė = −P(s) v with

    P(s) = Γ G_a(s) (s + c) / (s (s + c Γ G_a(s))),
    G_a(s) = e^(−s τ) / (T_a s + 1)   or   e^(−s τ) ω_n² / (s² + 2 ζ ω_n s + ω_n²),

τ = (d + f + 1) T_s: the command's delay of d samples and a fraction f, the zero-order hold's
half sample, and the differentiator's half sample (in its linear zone, which the chattering's
small amplitude keeps it in, the implicit Levant differentiator's z1 is the backward
difference of the measurements, centred half a sample back). On an ideal drive P = 1/s (σ̇ = −v): no oscillation.

**The describing function** of v = a |σ|^(1/2) sign σ + b ∫ sign σ for σ = A sin ωt is

    N(A, ω) = a N₀ / √A − j 4 b / (π A ω),    N₀ = 2 Γ(5/4) / (√π Γ(7/4)) ≈ 1.1128,

(the first harmonic of |σ|^(1/2) sign σ, and the relay's 4/(π A) through the integrator).

**Harmonic balance** 1 + P(jω) N(A, ω) = 0: the phase condition gives, at each ω where the
loop lags by φ(ω) = −π/2 − arg P(jω) in (0, π/2), the amplitude √A = 4 b / (π a N₀ ω tan φ),
and the magnitude condition |P(jω)| |N(A, ω)| = 1 then fixes ω (a root found on a fine grid,
the phase unwrapped along it; with several, the one of highest frequency, the oscillation that
starts first from small amplitudes). The error's amplitude is A / |jω + c|, the commanded
torque's M̂_jj A |N| |jω / (jω + c Γ G_a(jω))|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["N0", "DriveModel", "Prediction", "describing_function", "linear_part", "predict"]

#: The first-harmonic gain of |σ|^(1/2) sign σ, times √A.
N0 = 2.0 * math.gamma(1.25) / (math.sqrt(math.pi) * math.gamma(1.75))


@dataclass(frozen=True)
class DriveModel:
    """The torque loop and the delays the prediction sees.

    Attributes:
        Ts_s: The law's sample time [s].
        time_constant_s: A first-order loop's T_a [s] (0: none).
        bandwidth_hz: A second-order loop's natural frequency [Hz] (0: none; it takes precedence).
        damping: The second-order loop's ζ.
        delay_samples: d, whole samples.
        computation_delay: f, a fraction of a sample.
    """

    Ts_s: float
    time_constant_s: float = 0.0
    bandwidth_hz: float = 0.0
    damping: float = 0.7
    delay_samples: int = 0
    computation_delay: float = 0.0

    @property
    def delay_s(self) -> float:
        """τ = (d + f + 1) T_s: the delays, the hold's half sample and the differentiator's."""
        return (self.delay_samples + self.computation_delay + 1.0) * self.Ts_s

    def response(self, s: np.ndarray) -> np.ndarray:
        """G_a(s)."""
        lag: np.ndarray
        if self.bandwidth_hz > 0:
            wn = 2.0 * np.pi * self.bandwidth_hz
            lag = wn**2 / (s * s + 2.0 * self.damping * wn * s + wn**2)
        else:
            lag = 1.0 / (self.time_constant_s * s + 1.0)
        return np.asarray(np.exp(-s * self.delay_s) * lag)


def describing_function(A: Any, omega: Any, a: float, b: float) -> np.ndarray:
    """N(A, ω) of the super-twisting law with gains a, b."""
    A, omega = np.asarray(A, dtype=float), np.asarray(omega, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):  # nan where the phase condition has no amplitude
        return np.asarray(a * N0 / np.sqrt(A) - 1j * 4.0 * b / (np.pi * A * omega))


def linear_part(omega: Any, c: float, drive: DriveModel, gain: float = 1.0) -> np.ndarray:
    """P(jω) = Γ G_a (s + c) / (s (s + c Γ G_a)) at s = jω."""
    s = 1j * np.asarray(omega, dtype=float)
    G = gain * drive.response(s)
    return np.asarray(G * (s + c) / (s * (s + c * G)))


@dataclass(frozen=True)
class Prediction:
    """The predicted oscillation of one joint (zero amplitude and frequency: none is predicted).

    Attributes:
        sigma_amplitude: A, σ's first harmonic [rad/s].
        frequency_hz: ω / 2π [Hz].
        error_amplitude_rad: e's: A / |jω + c| [rad].
        torque_amplitude_nm: The commanded torque's [N·m] (with the joint's M̂_jj).
    """

    sigma_amplitude: float
    frequency_hz: float
    error_amplitude_rad: float
    torque_amplitude_nm: float

    def describe(self) -> dict[str, float]:
        """As JSON."""
        return {
            "sigma_amplitude": self.sigma_amplitude,
            "frequency_hz": self.frequency_hz,
            "error_amplitude_rad": self.error_amplitude_rad,
            "torque_amplitude_nm": self.torque_amplitude_nm,
        }


def _amplitude(omega: np.ndarray, c: float, drive: DriveModel, a: float, b: float, gain: float) -> np.ndarray:
    """√A from the phase condition at each ω (nan where the loop's lag is outside (0, π/2))."""
    P = linear_part(omega, c, drive, gain)
    lag = -np.pi / 2 - np.unwrap(np.angle(P))
    ok = (lag > 0) & (lag < np.pi / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.where(ok, 4.0 * b / (np.pi * a * N0 * omega * np.tan(np.pi / 2 - lag)), np.nan)
    return np.asarray(root)


def predict(a: float, b: float, c: float, drive: DriveModel, gain: float = 1.0, inertia: float = 1.0) -> Prediction:
    """The oscillation harmonic balance predicts for a joint with gains (a, b, c) on ``drive``.

    Args:
        a: The joint's super-twisting gain on |σ|^(1/2) sign σ.
        b: Its gain on ∫ sign σ.
        c: Its surface slope.
        drive: The torque loop and delays.
        gain: Γ, the control's gain (diag M_p⁻¹ M̂).
        inertia: M̂_jj [kg·m²], for the torque's amplitude.
    """
    for name, value in (("a", a), ("b", b), ("c", c), ("gain", gain), ("inertia", inertia)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidParameterError(name, value, "a finite value > 0")
    nyquist = np.pi / drive.Ts_s
    omega = np.geomspace(2.0 * np.pi * 0.1, nyquist, 20000)  # steps of 0.06 %: the root is read off the grid
    sqrt_a = _amplitude(omega, c, drive, a, b, gain)
    P = linear_part(omega, c, drive, gain)
    f = np.abs(P) * np.abs(describing_function(sqrt_a**2, omega, a, b)) - 1.0
    change = np.flatnonzero(np.isfinite(f[:-1]) & np.isfinite(f[1:]) & (np.sign(f[:-1]) != np.sign(f[1:])))
    if len(change) == 0:
        return Prediction(0.0, 0.0, 0.0, 0.0)
    i = int(change[-1])
    x = f[i] / (f[i] - f[i + 1])  # linear in log ω between the grid points
    lo, hi = omega[i], omega[i + 1]
    w = float(lo * (hi / lo) ** x)
    r = float(sqrt_a[i] + x * (sqrt_a[i + 1] - sqrt_a[i]))
    A = r * r
    s = 1j * w
    G = gain * complex(drive.response(np.array([s]))[0])
    N = complex(describing_function(A, w, a, b))
    e_amp = A / abs(s + c)
    tau_amp = inertia * A * abs(N) * abs(s / (s + c * G))
    return Prediction(float(A), float(w / (2.0 * np.pi)), float(e_amp), float(tau_amp))
