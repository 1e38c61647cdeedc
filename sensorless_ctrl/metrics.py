"""Tracking metrics of SPEC §8, per joint, and of the tool's position.

All integrals use the trapezoidal rule on the recorded samples.

The "after convergence" metrics (RMS and peak after t_settle) are taken over the window from
t_settle to the end of the run. A window shorter than :data:`MIN_WINDOW_S` or than
:data:`MIN_WINDOW_SAMPLES` samples says little (one sample: RMS = peak), so the metrics then flag
it (``window_ok`` False, with the window's length) and :func:`compute_metrics` warns
(:class:`ShortWindowWarning`); the values are kept, to be read with that caveat.

Given the robot, the metrics include the tool's position error e_x = p(q_d) − p(q) [mm], its norm
taken at every sample (p is the tool frame's position by the model's forward kinematics, the
reference's p(q_d) being the path the inverse kinematics followed): ∫|e_x| dt, and its RMS and
peak after t_settle.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.histories import RunHistories
from sensorless_ctrl.kinematics import frame_positions
from sensorless_ctrl.robot import Robot

__all__ = [
    "CHATTER_WINDOW_S",
    "MIN_WINDOW_S",
    "MIN_WINDOW_SAMPLES",
    "Chattering",
    "Metrics",
    "ShortWindowWarning",
    "chattering",
    "compute_metrics",
    "convergence_time",
    "high_frequency",
    "iae",
    "ise",
    "itae",
    "tool_error_mm",
    "total_variation",
]


#: The shortest "after convergence" window that the metrics take as meaningful [s] ...
MIN_WINDOW_S = 0.5
#: ... and in samples.
MIN_WINDOW_SAMPLES = 100


class ShortWindowWarning(UserWarning):
    """The "after convergence" window of a run's metrics is too short to mean much."""


def _check(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape[0] != t.shape[0] or t.size < 2:
        raise InvalidParameterError("samples", (t.shape, x.shape), "t of shape (N,), N >= 2, and x of shape (N, ...)")
    return t, x


def iae(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of |e| dt (per column)."""
    t, e = _check(t, e)
    return np.asarray(np.trapezoid(np.abs(e), t, axis=0))


def ise(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of e² dt (per column)."""
    t, e = _check(t, e)
    return np.asarray(np.trapezoid(e * e, t, axis=0))


def itae(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of t |e| dt (per column)."""
    t, e = _check(t, e)
    w = t.reshape((-1,) + (1,) * (e.ndim - 1))
    return np.asarray(np.trapezoid(w * np.abs(e), t, axis=0))


def total_variation(x: np.ndarray) -> np.ndarray:
    """Sum of |x[k+1] − x[k]| (per column): a measure of chattering."""
    x = np.asarray(x, dtype=float)
    return np.asarray(np.abs(np.diff(x, axis=0)).sum(axis=0))


def convergence_time(t: np.ndarray, e: np.ndarray, band: float | np.ndarray) -> np.ndarray:
    """First time after which |e| stays within ``band`` (per column); nan if it is outside at the end."""
    t, e = _check(t, e)
    outside = np.abs(e) > np.asarray(band)
    out = np.empty(e.shape[1:])
    for idx in np.ndindex(out.shape):
        col = outside[(slice(None), *idx)]
        if not col.any():
            out[idx] = t[0]
        elif col[-1]:
            out[idx] = np.nan
        else:
            out[idx] = t[np.flatnonzero(col)[-1] + 1]
    return out


@dataclass(frozen=True)
class Metrics:
    """Per-joint metrics of one run (each a list with one value per joint).

    Attributes:
        iae: ∫|e| dt [rad·s].
        ise: ∫e² dt [rad²·s].
        itae: ∫t|e| dt [rad·s²].
        rms_after: RMS of e for t >= t_settle [rad].
        peak_after: max |e| for t >= t_settle [rad].
        convergence_time_s: First time after which |e| stays within the band [s] (nan: never).
        effort: ∫τ² dt [N²·m²·s].
        tv_tau: Total variation of τ [N·m].
        peak_tau: max |τ| [N·m].
        rms_est_q_after: RMS of the position estimation error for t >= t_settle [rad].
        rms_est_v_after: RMS of the velocity estimation error for t >= t_settle [rad/s].
        peak_est_v_after: max |velocity estimation error| for t >= t_settle [rad/s].
        band_rad: The band used for the convergence time [rad].
        t_settle_s: Start of the "after convergence" window [s].
        window_s: Length of the "after convergence" window [s].
        window_ok: Whether that window is at least :data:`MIN_WINDOW_S` and
            :data:`MIN_WINDOW_SAMPLES` samples long (else the "after" metrics say little).
        tool_iae_mm_s: ∫|e_x| dt of the tool's position error [mm·s] (None without the robot).
        tool_rms_after_mm: RMS of |e_x| for t >= t_settle [mm].
        tool_peak_after_mm: max |e_x| for t >= t_settle [mm].
    """

    iae: list[float]
    ise: list[float]
    itae: list[float]
    rms_after: list[float]
    peak_after: list[float]
    convergence_time_s: list[float]
    effort: list[float]
    tv_tau: list[float]
    peak_tau: list[float]
    rms_est_q_after: list[float]
    rms_est_v_after: list[float]
    peak_est_v_after: list[float]
    band_rad: float
    t_settle_s: float
    window_s: float = float("nan")
    window_ok: bool = True
    tool_iae_mm_s: float | None = None
    tool_rms_after_mm: float | None = None
    tool_peak_after_mm: float | None = None

    def table(self, joint_names: Sequence[str]) -> str:
        """The metrics as the command line prints them: one row per metric, one column per joint."""
        d: dict[str, Any] = self.to_dict()
        rows = [f"{'metric':<20}" + "".join(f"{name[:10]:>12}" for name in joint_names)]
        for key in ("iae", "ise", "rms_after", "peak_after", "convergence_time_s", "effort", "rms_est_v_after"):
            rows.append(f"{key:<20}" + "".join(f"{'-' if v is None else format(v, '.4g'):>12}" for v in d[key]))
        if self.tool_iae_mm_s is not None:
            rows.append(
                f"tool position error: IAE {self.tool_iae_mm_s:.4g} mm·s, after {self.t_settle_s:g} s "
                f"RMS {self.tool_rms_after_mm:.4g} mm, peak {self.tool_peak_after_mm:.4g} mm"
            )
        if not self.window_ok:
            rows.append(
                f"note: the 'after' window is {self.window_s:.3g} s long (from t_settle = {self.t_settle_s:g} s): "
                "too short for its RMS and peak to mean much; run longer or lower [metrics] t_settle_s"
            )
        return "\n".join(rows)

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (nan becomes None)."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, list):
                out[key] = [None if not np.isfinite(x) else float(x) for x in value]
            elif isinstance(value, float) and not np.isfinite(value):
                out[key] = None
        return out


def tool_error_mm(result: RunHistories, robot: Robot) -> np.ndarray:
    """|p(q_d) − p(q)| of the tool frame at every sample [mm], (N,)."""
    d = frame_positions(robot, result.qd) - frame_positions(robot, result.q)
    out: np.ndarray = 1e3 * np.sqrt(np.einsum("ij,ij->i", d, d))
    return out


def compute_metrics(
    result: RunHistories,
    band_rad: float = 5e-3,
    t_settle_s: float = 2.0,
    robot: Robot | None = None,
    warn: bool = True,
) -> Metrics:
    """Every metric of SPEC §8 for a run, and the tool's position error's given the robot.

    Args:
        result: A simulation result.
        band_rad: Error band of the convergence time [rad].
        t_settle_s: Start of the window of the "after convergence" metrics [s]
            (clipped to the run's duration).
        robot: The robot the run was recorded on: adds the tool-position metrics.
        warn: Warn (:class:`ShortWindowWarning`) when the "after" window is too short.
    """
    if not band_rad > 0:
        raise InvalidParameterError("band_rad", band_rad, "a number > 0 [rad]")
    t, e = result.t_s, result.e
    start = min(t_settle_s, t[-1])
    after = t >= start
    window_s = float(t[-1] - start)
    window_ok = bool(window_s >= MIN_WINDOW_S and int(after.sum()) >= MIN_WINDOW_SAMPLES)
    if not window_ok and warn:
        warnings.warn(
            f"the 'after convergence' window is {window_s:.3g} s ({int(after.sum())} samples) from "
            f"t_settle = {start:g} s to the end at {t[-1]:g} s: shorter than {MIN_WINDOW_S:g} s or "
            f"{MIN_WINDOW_SAMPLES} samples, so RMS and peak after convergence say little (run longer, "
            "or lower t_settle_s)",
            ShortWindowWarning,
            stacklevel=2,
        )
    est_q, est_v = result.e_hat_q[after], result.e_hat_v[after]
    tool: dict[str, float | None] = {}
    if robot is not None:
        ex = tool_error_mm(result, robot)
        tool = {
            "tool_iae_mm_s": float(iae(t, ex)),
            "tool_rms_after_mm": float(np.sqrt(np.mean(ex[after] ** 2))),
            "tool_peak_after_mm": float(ex[after].max()),
        }

    def rms(x: np.ndarray) -> list[float]:
        return [float(r) for r in np.sqrt(np.mean(x * x, axis=0))]

    return Metrics(
        iae=iae(t, e).tolist(),
        ise=ise(t, e).tolist(),
        itae=itae(t, e).tolist(),
        rms_after=rms(e[after]),
        peak_after=np.abs(e[after]).max(axis=0).tolist(),
        convergence_time_s=convergence_time(t, e, band_rad).tolist(),
        effort=ise(t, result.tau).tolist(),
        tv_tau=total_variation(result.tau).tolist(),
        peak_tau=np.abs(result.tau).max(axis=0).tolist(),
        rms_est_q_after=rms(est_q),
        rms_est_v_after=rms(est_v),
        peak_est_v_after=np.abs(est_v).max(axis=0).tolist(),
        band_rad=float(band_rad),
        t_settle_s=float(start),
        window_s=window_s,
        window_ok=window_ok,
        **tool,
    )


# ------------------------------------------------------------------ chattering
#: The window of the moving average whose residual is a signal's high-frequency part [s]: what
#: oscillates faster than about 1 / CHATTER_WINDOW_S (50 Hz) counts as chattering.
CHATTER_WINDOW_S = 0.02


@dataclass(frozen=True)
class Chattering:
    """Per joint, the chattering of a run after the settling window (each a list with one value per joint).

    A signal's high-frequency part is the signal minus its centred moving average over
    :attr:`window_s` (what is slower than about 1 / window_s is the motion, not chattering),
    taken over the whole run; its statistics are those of the samples after ``t_settle_s`` whose
    window is whole (the last half window of the run is left out).

    Attributes:
        e_amplitude_rad: √2 × the RMS of the tracking error's high-frequency part (a sinusoid's amplitude).
        tau_amplitude_nm: The same of the torque [N·m].
        frequency_hz: The dominant frequency of the torque's high-frequency part (the peak of its
            Hann-windowed spectrum, to the spectrum's resolution, 1 / the window's length).
        power_rad2_s2: The averaged power criterion of Pérez-Ventura and Fridman: the mean square of
            the time derivative of the error's high-frequency part, A² Ω² / 2 for A sin Ωt [rad²/s²].
        tv_tau_per_s: The total variation of τ per second after the settling window [N·m/s].
        t_settle_s: Start of the window [s].
        window_s: The moving average's window [s].
    """

    e_amplitude_rad: list[float]
    tau_amplitude_nm: list[float]
    frequency_hz: list[float]
    power_rad2_s2: list[float]
    tv_tau_per_s: list[float]
    t_settle_s: float
    window_s: float

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary."""
        return asdict(self)


def high_frequency(x: np.ndarray, n: int) -> np.ndarray:
    """``x`` (samples × channels) minus its centred moving average over ``n`` samples (odd; shorter at the edges)."""
    x = np.asarray(x, dtype=float)
    n = max(1, int(n) | 1)
    if n == 1 or len(x) < 2:
        return x - x.mean(axis=0) if len(x) else x
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    half = n // 2
    i = np.arange(len(x))
    lo, hi = np.maximum(0, i - half), np.minimum(len(x), i + half + 1)
    mean = (c[hi] - c[lo]) / (hi - lo)[:, None]
    out: np.ndarray = x - mean
    return out


def chattering(result: RunHistories, t_settle_s: float = 2.0, window_s: float = CHATTER_WINDOW_S) -> Chattering:
    """The chattering of a run after ``t_settle_s`` (see :class:`Chattering`).

    Raises:
        InvalidParameterError: ``t_settle_s`` or ``window_s`` not finite and >= 0 (> 0), or fewer than
            three samples after ``t_settle_s``.
    """
    if not (isinstance(t_settle_s, int | float) and np.isfinite(t_settle_s) and t_settle_s >= 0):
        raise InvalidParameterError("t_settle_s", t_settle_s, "a finite time >= 0 [s]")
    if not (isinstance(window_s, int | float) and np.isfinite(window_s) and window_s > 0):
        raise InvalidParameterError("window_s", window_s, "a finite time > 0 [s]")
    t = np.asarray(result.t_s, dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, round(window_s / dt)) | 1  # odd: a centred window
    # The moving average over the whole run, its statistics where its window is whole, after t_settle.
    after = (t >= t_settle_s) & (t <= t[-1] - 0.5 * n * dt)
    if int(after.sum()) < 3:
        raise InvalidParameterError(
            "t_settle_s", t_settle_s, f"a time that leaves 3 samples or more (the run ends at {t[-1]:g} s)"
        )
    t = t[after]
    e_hf = high_frequency(np.asarray(result.e), n)[after]
    tau = np.asarray(result.tau)[after]
    tau_hf = high_frequency(np.asarray(result.tau), n)[after]
    spectrum = np.abs(np.fft.rfft(tau_hf * np.hanning(len(tau_hf))[:, None], axis=0))
    freqs = np.fft.rfftfreq(len(tau_hf), dt)
    spectrum[0] = 0.0
    frequency = freqs[np.argmax(spectrum, axis=0)]
    frequency = np.where(np.abs(tau_hf).max(axis=0) > 0, frequency, 0.0)
    de = np.diff(e_hf, axis=0) / dt
    span = float(t[-1] - t[0])
    return Chattering(
        e_amplitude_rad=(np.sqrt(2.0) * np.sqrt(np.mean(e_hf**2, axis=0))).tolist(),
        tau_amplitude_nm=(np.sqrt(2.0) * np.sqrt(np.mean(tau_hf**2, axis=0))).tolist(),
        frequency_hz=frequency.tolist(),
        power_rad2_s2=np.mean(de**2, axis=0).tolist(),
        tv_tau_per_s=(np.abs(np.diff(tau, axis=0)).sum(axis=0) / span if span > 0 else np.zeros(tau.shape[1])).tolist(),
        t_settle_s=float(t_settle_s),
        window_s=float(window_s),
    )
