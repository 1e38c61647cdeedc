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

import functools
import json
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from html import escape
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.histories import RunHistories
from sensorless_ctrl.kinematics import frame_positions
from sensorless_ctrl.robot import Robot

__all__ = [
    "CHATTER_CUTOFF_HZ",
    "MIN_WINDOW_S",
    "MIN_WINDOW_SAMPLES",
    "PER_JOINT",
    "Chattering",
    "Metrics",
    "ShortWindowWarning",
    "chatter_filter",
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


#: The per-joint fields of :class:`Metrics`: numpy arrays of one value per joint.
PER_JOINT = (
    "iae",
    "ise",
    "itae",
    "rms_after",
    "peak_after",
    "convergence_time_s",
    "effort",
    "tv_tau",
    "peak_tau",
    "rms_est_q_after",
    "rms_est_v_after",
    "peak_est_v_after",
    "chatter_e_rad",
    "chatter_tau_nm",
    "chatter_hz",
    "chatter_power_rad2_s2",
    "chatter_tv_tau_per_s",
)


@dataclass(frozen=True, eq=False)
class Metrics:
    """Per-joint metrics of one run: each per-joint field a numpy array with one value per joint.

    ``m.iae.sum()``, ``m.iae[0]`` and ``m.peak_tau / limit`` work as on any array; :meth:`to_dict`
    gives plain lists for JSON. Two Metrics are equal when every field is (nan equal to nan).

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
        chatter_e_rad: Chattering (:class:`Chattering`) for t >= t_settle: the error's high-frequency amplitude [rad].
        chatter_tau_nm: The torque's high-frequency amplitude [N·m].
        chatter_hz: The torque's high-frequency part's frequency (zero crossings) [Hz].
        chatter_power_rad2_s2: The averaged power criterion [rad²/s²].
        chatter_tv_tau_per_s: The total variation of τ per second for t >= t_settle [N·m/s].
    """

    iae: np.ndarray
    ise: np.ndarray
    itae: np.ndarray
    rms_after: np.ndarray
    peak_after: np.ndarray
    convergence_time_s: np.ndarray
    effort: np.ndarray
    tv_tau: np.ndarray
    peak_tau: np.ndarray
    rms_est_q_after: np.ndarray
    rms_est_v_after: np.ndarray
    peak_est_v_after: np.ndarray
    band_rad: float
    t_settle_s: float
    window_s: float = float("nan")
    window_ok: bool = True
    tool_iae_mm_s: float | None = None
    tool_rms_after_mm: float | None = None
    tool_peak_after_mm: float | None = None
    chatter_e_rad: np.ndarray | None = None
    chatter_tau_nm: np.ndarray | None = None
    chatter_hz: np.ndarray | None = None
    chatter_power_rad2_s2: np.ndarray | None = None
    chatter_tv_tau_per_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in PER_JOINT:  # lists (from JSON, the streamed engine) become float arrays
            value = getattr(self, name)
            if value is not None:
                arr = np.array([np.nan if x is None else x for x in value], dtype=float)
                arr.flags.writeable = False  # frozen, like the dataclass
                object.__setattr__(self, name, arr)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Metrics):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b, equal_nan=True):
                    return False
            elif not (a == b or (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b))):
                return False
        return True

    @property
    def chattering(self) -> Chattering | None:
        """The chattering metrics as a :class:`Chattering` (None if the run did not compute them)."""
        if self.chatter_e_rad is None:
            return None
        empty: list[float] = []
        return Chattering(
            self.chatter_e_rad.tolist(),
            empty if self.chatter_tau_nm is None else self.chatter_tau_nm.tolist(),
            empty if self.chatter_hz is None else self.chatter_hz.tolist(),
            empty if self.chatter_power_rad2_s2 is None else self.chatter_power_rad2_s2.tolist(),
            empty if self.chatter_tv_tau_per_s is None else self.chatter_tv_tau_per_s.tolist(),
            self.t_settle_s,
            CHATTER_CUTOFF_HZ,
        )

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

    #: The rows of :meth:`_repr_html_`.
    HTML_ROWS = ("iae", "ise", "rms_after", "peak_after", "convergence_time_s", "effort", "peak_tau", "rms_est_v_after")

    def html(self, joint_names: Sequence[str] | None = None) -> str:
        """The metrics as an HTML table, one row per metric, one column per joint (Jupyter shows it)."""
        names = list(joint_names) if joint_names is not None else [f"j{j + 1}" for j in range(len(self.iae))]
        head = "<tr><th>metric</th>" + "".join(f"<th>{escape(n)}</th>" for n in names) + "</tr>"
        rows = [head]
        d: dict[str, Any] = self.to_dict()
        for key in self.HTML_ROWS:
            cells = "".join(f"<td>{'-' if v is None else format(v, '.4g')}</td>" for v in d[key])
            rows.append(f"<tr><td>{key}</td>{cells}</tr>")
        notes = []
        if self.tool_iae_mm_s is not None:
            notes.append(
                f"tool position error: IAE {self.tool_iae_mm_s:.4g} mm·s, after {self.t_settle_s:g} s RMS "
                f"{self.tool_rms_after_mm:.4g} mm"
            )
        if not self.window_ok:
            notes.append(f"the 'after' window is {self.window_s:.3g} s long: its RMS and peak say little")
        tail = "".join(f"<p>{escape(n)}</p>" for n in notes)
        return f"<table>{''.join(rows)}</table>{tail}"

    def _repr_html_(self) -> str:
        return self.html()

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary (nan becomes None)."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, np.ndarray):
                value = value.tolist()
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
    if not (isinstance(band_rad, int | float | np.number) and np.isfinite(band_rad) and band_rad > 0):
        raise InvalidParameterError("band_rad", band_rad, "a finite number > 0 [rad]")
    if not (isinstance(t_settle_s, int | float | np.number) and np.isfinite(t_settle_s) and t_settle_s >= 0):
        raise InvalidParameterError("t_settle_s", t_settle_s, "a finite time >= 0 [s] (clipped to the run's end)")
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
    tool: dict[str, Any] = {}
    if robot is not None:
        ex = tool_error_mm(result, robot)
        tool = {
            "tool_iae_mm_s": float(iae(t, ex)),
            "tool_rms_after_mm": float(np.sqrt(np.mean(ex[after] ** 2))),
            "tool_peak_after_mm": float(ex[after].max()),
        }

    def rms(x: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.sqrt(np.mean(x * x, axis=0))
        return out

    return Metrics(
        iae=iae(t, e),
        ise=ise(t, e),
        itae=itae(t, e),
        rms_after=rms(e[after]),
        peak_after=np.abs(e[after]).max(axis=0),
        convergence_time_s=convergence_time(t, e, band_rad),
        effort=ise(t, result.tau),
        tv_tau=total_variation(result.tau),
        peak_tau=np.abs(result.tau).max(axis=0),
        rms_est_q_after=rms(est_q),
        rms_est_v_after=rms(est_v),
        peak_est_v_after=np.abs(est_v).max(axis=0),
        band_rad=float(band_rad),
        t_settle_s=float(start),
        window_s=window_s,
        window_ok=window_ok,
        **tool,
        **_chatter_fields(t, e, result.tau, after),
    )


def _chatter_fields(t: np.ndarray, e: np.ndarray, tau: np.ndarray, after: np.ndarray) -> dict[str, Any]:
    """:class:`Metrics`' chattering fields (none when the window has under 3 samples or the sampling is too slow)."""
    if int(after.sum()) < 3 or len(t) < 2:
        return {}
    dt = float(t[1] - t[0])
    if not 0 < CHATTER_CUTOFF_HZ < 0.45 / dt:
        return {}
    stats = _chatter_stats(t, np.asarray(e), np.asarray(tau), after, dt, CHATTER_CUTOFF_HZ)
    names = ("chatter_e_rad", "chatter_tau_nm", "chatter_hz", "chatter_power_rad2_s2", "chatter_tv_tau_per_s")
    return dict(zip(names, stats))


# ------------------------------------------------------------------ chattering
#: The high-pass filter's cutoff [Hz]: what oscillates faster than this counts as chattering.
CHATTER_CUTOFF_HZ = 50.0


@dataclass(frozen=True)
class Chattering:
    """Per joint, the chattering of a run after the settling window (each a list with one value per joint).

    A signal's high-frequency part is its output through a second-order Butterworth high-pass of
    cutoff :attr:`cutoff_hz` (the bilinear transform at the run's sample time, started in its
    steady state for the first sample's value): what is slower is the motion, not chattering.
    The filter is causal, so that the compiled rollout streams the same statistics as the loop
    runs. Its statistics are those of the samples from ``t_settle_s`` on.

    Attributes:
        e_amplitude_rad: √2 × the RMS of the tracking error's high-frequency part (a sinusoid's amplitude).
        tau_amplitude_nm: The same of the torque [N·m].
        frequency_hz: The frequency of the torque's high-frequency part, from its zero crossings:
            crossings / (2 × the window's length) (a sinusoid's frequency; 0 without crossings).
        power_rad2_s2: The averaged power criterion of Pérez-Ventura and Fridman: the mean square of
            the time derivative (a first difference) of the error's high-frequency part, A² Ω² / 2
            for A sin Ωt [rad²/s²].
        tv_tau_per_s: The total variation of τ per second from ``t_settle_s`` on [N·m/s].
        t_settle_s: Start of the window [s].
        cutoff_hz: The high-pass filter's cutoff [Hz].
    """

    e_amplitude_rad: list[float]
    tau_amplitude_nm: list[float]
    frequency_hz: list[float]
    power_rad2_s2: list[float]
    tv_tau_per_s: list[float]
    t_settle_s: float
    cutoff_hz: float

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary."""
        return asdict(self)


def chatter_filter(dt_s: float, cutoff_hz: float = CHATTER_CUTOFF_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The high-pass filter of :class:`Chattering` at the sample time ``dt_s``: (b, a, zi), zi per unit input.

    SciPy's second-order Butterworth (``scipy.signal.butter``, ``lfilter_zi``). Importing
    ``scipy.signal`` costs about a second, and a compiled run needs only these eight numbers, so
    they are kept, exactly (as hexadecimal floats), in the on-disk cache
    (:func:`~sensorless_ctrl._resources.cache_root`) under the SciPy version that computed them,
    and in memory: a process that finds them imports nothing.

    Raises:
        InvalidParameterError: ``cutoff_hz`` not below 0.45 × the sampling rate.
    """
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < 0.45 / dt_s):
        raise InvalidParameterError("cutoff_hz", cutoff_hz, f"a frequency in (0, {0.45 / dt_s:g}) Hz (below Nyquist)")
    b, a, zi = _filter_coefficients(float(dt_s), float(cutoff_hz))
    return np.array(b), np.array(a), np.array(zi)


@functools.lru_cache(maxsize=64)
def _filter_coefficients(dt_s: float, cutoff_hz: float) -> tuple[tuple[float, ...], ...]:
    """(b, a, zi) of :func:`chatter_filter`, from the disk cache or computed by SciPy (and stored)."""
    from importlib.metadata import version

    from sensorless_ctrl._resources import cache_root
    from sensorless_ctrl.outputs import write_text_atomic

    path = cache_root() / "filters" / f"butter2-high-{dt_s.hex()}-{cutoff_hz.hex()}-scipy{version('scipy')}.json"
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
        return tuple(tuple(float.fromhex(x) for x in stored[k]) for k in ("b", "a", "zi"))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    from scipy.signal import butter, lfilter_zi

    b, a = butter(2, cutoff_hz, btype="highpass", fs=1.0 / dt_s)
    out = tuple(tuple(float(x) for x in np.asarray(v, dtype=float)) for v in (b, a, lfilter_zi(b, a)))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps({k: [x.hex() for x in v] for k, v in zip(("b", "a", "zi"), out)}))
    except OSError:  # a read-only cache: computed again next time
        pass
    return out


def high_frequency(x: np.ndarray, dt_s: float, cutoff_hz: float = CHATTER_CUTOFF_HZ) -> np.ndarray:
    """``x`` (samples × channels) through :func:`chatter_filter`, started in its steady state for ``x[0]``."""
    from scipy.signal import lfilter

    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return x
    b, a, zi = chatter_filter(dt_s, cutoff_hz)
    out, _ = lfilter(b, a, x, axis=0, zi=zi[:, None] * x[0][None, :])
    result: np.ndarray = out
    return result


def chattering(result: RunHistories, t_settle_s: float = 2.0, cutoff_hz: float = CHATTER_CUTOFF_HZ) -> Chattering:
    """The chattering of a run from ``t_settle_s`` on (see :class:`Chattering`).

    Raises:
        InvalidParameterError: ``t_settle_s`` not finite and >= 0, ``cutoff_hz`` not below Nyquist,
            or fewer than three samples from ``t_settle_s`` on.
    """
    if not (isinstance(t_settle_s, int | float) and np.isfinite(t_settle_s) and t_settle_s >= 0):
        raise InvalidParameterError("t_settle_s", t_settle_s, "a finite time >= 0 [s]")
    if not (isinstance(cutoff_hz, int | float) and np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise InvalidParameterError("cutoff_hz", cutoff_hz, "a finite frequency > 0 [Hz]")
    t = np.asarray(result.t_s, dtype=float)
    after = t >= t_settle_s
    if int(after.sum()) < 3:
        raise InvalidParameterError(
            "t_settle_s", t_settle_s, f"a time that leaves 3 samples or more (the run ends at {t[-1]:g} s)"
        )
    dt = float(t[1] - t[0])
    stats = _chatter_stats(t, np.asarray(result.e), np.asarray(result.tau), after, dt, cutoff_hz)
    return Chattering(*stats, t_settle_s=float(t_settle_s), cutoff_hz=float(cutoff_hz))


def _chatter_stats(
    t: np.ndarray, e: np.ndarray, tau: np.ndarray, after: np.ndarray, dt: float, cutoff_hz: float
) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
    """(e amplitude, τ amplitude, frequency, power, TV τ per second), as the rollout streams them."""
    e_hf = high_frequency(e, dt, cutoff_hz)[after]
    tau_hf = high_frequency(tau, dt, cutoff_hz)[after]
    tau = tau[after]
    n = len(e_hf)
    span = float(t[after][-1] - t[after][0]) if n else 0.0
    crossings = np.sum(tau_hf[1:] * tau_hf[:-1] < 0.0, axis=0)
    de = np.diff(e_hf, axis=0)
    pairs = max(n - 1, 1)
    return (
        np.sqrt(2.0 * (e_hf * e_hf).sum(axis=0) / n).tolist(),
        np.sqrt(2.0 * (tau_hf * tau_hf).sum(axis=0) / n).tolist(),
        (crossings / (2.0 * span) if span > 0 else np.zeros(e.shape[1])).tolist(),
        ((de * de).sum(axis=0) / (pairs * dt * dt)).tolist(),
        (np.abs(np.diff(tau, axis=0)).sum(axis=0) / span if span > 0 else np.zeros(e.shape[1])).tolist(),
    )
