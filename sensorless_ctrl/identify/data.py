"""Identification data: a log of joint positions and torques, its derivatives, and the filtered regressor.

A log is read from

* a result file of the toolkit (``result.npz`` of ``sensorless-ctrl run`` or ``SimulationResult.save``):
  the *measured* positions ``y`` (noise and quantization included) and the applied torques ``tau``;
* a CSV with the columns ``t, q1 … qn, tau1 … taun`` and optionally ``v1 … vn`` (time in s, joint
  coordinates in rad or m, torques in N·m or N, velocities if the arm has tachometers);
* an NPZ of the arrays ``t`` (N,), ``q`` (N, n), ``tau`` (N, n) and optionally ``v`` (N, n), the same
  units.

Velocities and accelerations come from the positions (an arm without tachometers):

* ``"zero-phase"`` (the classical baseline): the positions low-passed forward and backward by a
  Butterworth filter (SciPy's ``filtfilt``, no delay), then central differences;
* ``"levant"``: Levant's second-order differentiator (non-recursive form, implicit discretization:
  :class:`~sensorless_ctrl.observers.filtering.FilteringDifferentiator` with no filtering stage), run
  over the log forward and, time reversed, backward, and the two estimates averaged: a causal
  differentiator lags, its time-reversed run leads by as much, and the average has no delay;
* ``"filtering"``: the same with two filtering stages (Levant and Livne's filtering differentiator).

Then *parallel filtering*: the same zero-phase low-pass is applied to every column of the
regressor and to the torque, and both are decimated alike. τ = Y π is linear in π, so F(τ) =
F(Y) π holds exactly for any linear filter F: the regressor and the torque see the same filter,
hence the same delay and the same attenuation, and the measurement noise above the cut-off (in
the torque and in the estimated accelerations) is removed from both sides of the equation.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.signal

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot

__all__ = ["ESTIMATORS", "Derivatives", "Log", "derivatives", "load_log", "parallel_filter"]

#: The ways to estimate velocities and accelerations from positions.
ESTIMATORS = ("zero-phase", "levant", "filtering")
#: The fewest samples a log may have.
MIN_SAMPLES = 200
#: The Butterworth filter's order (applied forward and backward: twice this).
FILTER_ORDER = 4


@dataclass(frozen=True)
class Log:
    """Joint positions and torques sampled at a fixed rate.

    Attributes:
        t_s: Sample times (N,) [s], increasing, evenly spaced.
        q: Measured configurations (N, nq).
        tau: Joint torques (N, nv).
        v: Measured velocities (N, nv), or None.
        source: Where it came from.
    """

    t_s: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    v: np.ndarray | None = None
    source: str = ""

    @property
    def dt_s(self) -> float:
        """The sample time [s]."""
        return float(self.t_s[1] - self.t_s[0])

    def slice(self, start_s: float, end_s: float) -> Log:
        """The samples with start_s ≤ t < end_s (for a held-out part)."""
        keep = (self.t_s >= start_s) & (self.t_s < end_s)
        v = None if self.v is None else self.v[keep]
        return Log(self.t_s[keep], self.q[keep], self.tau[keep], v, self.source)


def _bad(path: str, what: str) -> InvalidParameterError:
    return InvalidParameterError("data", path, what)


def load_log(path: str | Path, robot: Robot) -> Log:
    """Read a log (see the module's formats) of ``robot`` and check it.

    Raises:
        InvalidParameterError: The file is missing or unreadable, has the wrong columns or number
            of joints, too few samples, times that are not increasing and evenly spaced, or a value
            that is not finite; the message says which and what to change.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise _bad(name, "an existing log file (.npz or .csv)")
    n = robot.nv
    v: np.ndarray | None = None
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
        except Exception as exc:
            raise _bad(name, f"a readable NPZ file ({type(exc).__name__}: {exc})") from None
        if {"t_s", "y", "tau"} <= arrays.keys():  # a result of the toolkit: the measured positions
            t, q, tau = arrays["t_s"], arrays["y"], arrays["tau"]
        elif {"t", "q", "tau"} <= arrays.keys():
            t, tau = arrays["t"], arrays["tau"]
            q = arrays["q"]
            v = arrays.get("v")
            if q.ndim == 2 and q.shape[1] == n and robot.nq != n:
                q = robot.from_coordinates(q).reshape(len(q), robot.nq)
        else:
            raise _bad(name, f"the arrays t, q, tau (and v) or a result's t_s, y, tau (it has {sorted(arrays)})")
    elif path.suffix.lower() == ".csv":
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                reader = csv.reader(fh)
                header = next(reader, [])
                rows = [[float(x) for x in row] for row in reader if row]
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise _bad(name, f"a CSV of numbers under one header line ({exc})") from None
        header = [h.strip() for h in header]
        want = ["t", *(f"q{j + 1}" for j in range(n)), *(f"tau{j + 1}" for j in range(n))]
        if header[: len(want)] != want or header[len(want) :] not in ([], [f"v{j + 1}" for j in range(n)]):
            raise _bad(
                name,
                f"the columns {','.join(want)} (then optionally v1…v{n}) for this {n}-joint arm (it has "
                f"{','.join(header[:12])}{'…' if len(header) > 12 else ''})",
            )
        table = np.asarray(rows, dtype=float).reshape(len(rows), len(header))
        t = table[:, 0]
        q = robot.from_coordinates(table[:, 1 : 1 + n]).reshape(len(t), robot.nq)
        tau = table[:, 1 + n : 1 + 2 * n]
        v = table[:, 1 + 2 * n :] if len(header) > len(want) else None
    else:
        raise _bad(name, "a .npz or .csv log")
    t = np.asarray(t, dtype=float).reshape(-1)
    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if q.ndim != 2 or q.shape[1] != robot.nq or tau.ndim != 2 or tau.shape[1] != n:
        raise _bad(
            name,
            f"positions of {robot.nq} and torques of {n} columns, one per joint of {robot.name!r} (it has "
            f"{q.shape[1:] or 'no'} and {tau.shape[1:] or 'no'})",
        )
    if not len(t) == len(q) == len(tau) or (v is not None and len(v) != len(t)):
        raise _bad(name, "as many positions and torques as times")
    if len(t) < MIN_SAMPLES:
        raise _bad(name, f"at least {MIN_SAMPLES} samples (it has {len(t)}): record longer or faster")
    for label, x in (("t", t), ("q", q), ("tau", tau), ("v", v)):
        if x is not None and not np.all(np.isfinite(x)):
            k = int(np.argwhere(~np.isfinite(np.asarray(x).reshape(len(t), -1)))[0][0])
            raise _bad(
                name,
                f"finite values: {label} is not finite at sample {k} (t = {t[k] if label != 't' else k}); "
                "remove or fill those samples",
            )
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise _bad(name, f"increasing times: t[{k + 1}] = {t[k + 1]:g} s does not follow t[{k}] = {t[k]:g} s")
    if np.max(np.abs(dt - dt.mean())) > 0.01 * dt.mean():
        raise _bad(
            name, f"evenly spaced times (the sample time varies from {dt.min():.3g} to {dt.max():.3g} s): resample"
        )
    return Log(t, q, tau, None if v is None else np.asarray(v, dtype=float), name)


@dataclass(frozen=True)
class Derivatives:
    """Positions, velocities and accelerations estimated from a log, at its samples."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    estimator: str


def _lowpass(cutoff_hz: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    nyquist = 0.5 / dt_s
    if not 0 < cutoff_hz < nyquist:
        raise InvalidParameterError(
            "cutoff_hz", cutoff_hz, f"a cut-off between 0 and the Nyquist frequency {nyquist:g} Hz"
        )
    b, a = scipy.signal.butter(FILTER_ORDER, cutoff_hz / nyquist)
    return b, a


def derivatives(
    log: Log,
    robot: Robot,
    estimator: Literal["zero-phase", "levant", "filtering"] = "zero-phase",
    cutoff_hz: float = 10.0,
    L: float | None = None,
) -> Derivatives:
    """V and a from the log's positions (see the module's estimators).

    Args:
        log: The log.
        robot: Its arm.
        estimator: ``"zero-phase"``, ``"levant"`` or ``"filtering"``.
        cutoff_hz: The low-pass's cut-off of ``"zero-phase"`` [Hz].
        L: The differentiators' bound on |θ⃛| [rad/s³] (default: three times the 99th percentile of the
            zero-phase estimate's, at least 10: below a few times the true bound, the discrete
            differentiator loses track).

    Raises:
        InvalidParameterError: An unknown estimator, or a cut-off outside (0, Nyquist).
    """
    if estimator not in ESTIMATORS:
        raise InvalidParameterError("estimator", estimator, f"one of {', '.join(ESTIMATORS)}")
    dt = log.dt_s
    theta = robot.to_coordinates(log.q).reshape(len(log.t_s), robot.nv)
    theta = np.unwrap(theta, axis=0) if not robot.is_vector_space else theta
    b, a = _lowpass(cutoff_hz, dt)
    smooth = scipy.signal.filtfilt(b, a, theta, axis=0)
    v0 = np.gradient(smooth, dt, axis=0)
    a0 = np.gradient(v0, dt, axis=0)
    if estimator == "zero-phase":
        return Derivatives(robot.from_coordinates(smooth).reshape(len(theta), robot.nq), v0, a0, estimator)
    if L is None:
        jerk = np.abs(np.gradient(a0, dt, axis=0))
        L = max(10.0, 3.0 * float(np.percentile(jerk, 99)))  # the percentile: not the filter edges
    # each run starts from the zero-phase velocity at its first sample and a zero acceleration (the
    # zero-phase one is least accurate at the edges): a short transient, inside what the parallel
    # filter trims
    zero = np.zeros(robot.nv)
    forward = _differentiate(robot, log.q, dt, estimator, L, (v0[0], zero))
    backward = _differentiate(robot, log.q[::-1], dt, estimator, L, (-v0[-1], zero))
    # time reversed, a velocity changes sign and an acceleration does not; the positions are the
    # zero-phase ones (the regressor depends on them far less than on v and a)
    v = 0.5 * (forward[0] - backward[0][::-1])
    acc = 0.5 * (forward[1] + backward[1][::-1])
    return Derivatives(robot.from_coordinates(smooth).reshape(len(theta), robot.nq), v, acc, estimator)


def _differentiate(
    robot: Robot, q: np.ndarray, dt: float, estimator: str, L: float, start: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """A second-order differentiator run causally over the configurations: (v̂, â) per sample."""
    from sensorless_ctrl.backend import Measurement, NumpyBackend
    from sensorless_ctrl.observers.filtering import FilteringDifferentiator

    ops = NumpyBackend(robot)
    # second order, implicit (backward Euler) discretization: no numerical chattering, robust to L
    obs = FilteringDifferentiator(robot, dt, order=2, filter_order=0 if estimator == "levant" else 2, L=L)
    reads = frozenset(obs.reads)
    skip = obs.filter_order if isinstance(obs, FilteringDifferentiator) else 0
    v = np.zeros((len(q), robot.nv))
    a = np.zeros((len(q), robot.nv))
    state, _, _ = obs.start(ops, Measurement(reads, q[0]))
    state = (*state[: skip + 1], start[0].copy(), start[1].copy(), *state[skip + 3 :])
    for k in range(len(q)):
        state, _, _ = obs.update(ops, state, Measurement(reads, q[k]))
        v[k], a[k] = state[skip + 1], state[skip + 2]
    return v, a


def parallel_filter(
    Y: np.ndarray, tau: np.ndarray, nv: int, dt_s: float, cutoff_hz: float, trim_s: float | None = None
) -> tuple[np.ndarray, np.ndarray, int]:
    """The same zero-phase low-pass on every column of Y (N nv, P) and on τ (N, nv), then both decimated.

    The first and last ``trim_s`` (default: 3 / cutoff) are dropped (the filter's edges), and
    every d-th sample kept, d = sample rate / (10 × cut-off) (at least 1).

    Returns:
        (Y, τ stacked like Y's rows, d).
    """
    b, a = _lowpass(cutoff_hz, dt_s)
    n = len(tau)
    Yt = Y.reshape(n, nv, -1)
    Yf = scipy.signal.filtfilt(b, a, Yt, axis=0)
    tf = scipy.signal.filtfilt(b, a, tau, axis=0)
    trim = round((3.0 / cutoff_hz if trim_s is None else trim_s) / dt_s)
    d = max(1, int(1.0 / (10.0 * cutoff_hz * dt_s)))
    keep = np.arange(trim, n - trim, d)
    if len(keep) < 2:
        raise InvalidParameterError("data", n, f"a log longer than twice {trim * dt_s:g} s (the filter's edges)")
    return Yf[keep].reshape(len(keep) * nv, -1), tf[keep].reshape(-1), d
