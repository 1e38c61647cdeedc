"""The "true" robot: perturbed dynamics, payload profile, disturbances, friction and sensors.

The plant obeys (SPEC §2)

    M(q) q̈ + C(q, q̇) q̇ + g(q) + τd(t) + τf(q̇) = τ

with M, C, g those of its own model (link masses scaled, payload at the tool
frame changing in time), τd the external joint torque disturbance and τf an
optional friction. Its forward dynamics is Pinocchio's ABA. Only the joint
positions are measured (with seeded noise and optional quantization); a
velocity sensor exists for the baselines that need one.

Joints in user-facing parameters (``joints=(1, 2, 3, 4)``) are numbered from 1,
as in the paper's tables.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from sensorless_ctrl._validate import boolean
from sensorless_ctrl.backend import Backend
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot

__all__ = [
    "Actuator",
    "Disturbance",
    "DisturbanceTerm",
    "Friction",
    "MeasurementNoise",
    "PayloadProfile",
    "Plant",
    "Pulse",
    "Sinusoid",
    "Step",
    "paper_disturbance",
]


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, "a number") from None
    ok = np.isfinite(x) and (x >= 0 if allow_zero else x > 0)
    if not ok:
        raise InvalidParameterError(name, value, "a finite number >= 0" if allow_zero else "a finite number > 0")
    return x


# --------------------------------------------------------------------- payload
@dataclass(frozen=True)
class PayloadProfile:
    """Piecewise-constant payload mass at the tool frame.

    Attributes:
        times_s: Switch times [s], strictly increasing, the first one 0.
        masses_kg: Mass from each switch time on [kg], each >= 0.
    """

    times_s: tuple[float, ...] = (0.0,)
    masses_kg: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        times = tuple(float(t) for t in self.times_s)
        masses = tuple(_positive("payload.masses_kg", m, allow_zero=True) for m in self.masses_kg)
        if len(times) != len(masses) or not times:
            raise InvalidParameterError(
                "payload", (self.times_s, self.masses_kg), "as many switch times as masses, at least one"
            )
        if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:])):
            raise InvalidParameterError("payload.times_s", self.times_s, "strictly increasing times starting at 0")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "masses_kg", masses)

    @classmethod
    def constant(cls, mass_kg: float = 0.0) -> PayloadProfile:
        """The same payload throughout."""
        return cls((0.0,), (mass_kg,))

    @classmethod
    def paper(cls) -> PayloadProfile:
        """SPEC §7: 0 kg, then 1.0 kg from 2 s, then 0.5 kg from 6 s."""
        return cls((0.0, 2.0, 6.0), (0.0, 1.0, 0.5))

    def mass_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Payload [kg] at time(s) ``t_s``."""
        idx = np.searchsorted(np.asarray(self.times_s), np.asarray(t_s, dtype=float), side="right") - 1
        return np.asarray(self.masses_kg)[np.clip(idx, 0, None)]

    @property
    def max_kg(self) -> float:
        """Largest payload of the profile [kg]."""
        return max(self.masses_kg)


# ---------------------------------------------------------------- disturbance
@dataclass(frozen=True)
class DisturbanceTerm(ABC):
    """One additive term of τd(t), acting on some joints.

    Attributes:
        joints: Joint numbers (from 1) the term acts on.
        amplitude_nm: Amplitude per listed joint [N·m], or one for all of them.
    """

    joints: tuple[int, ...]
    amplitude_nm: tuple[float, ...] | float

    def amplitudes(self, nv: int) -> np.ndarray:
        """Amplitude per joint [nv] (zero on the joints it does not act on)."""
        joints = tuple(int(j) for j in self.joints)
        bad = [j for j in joints if not 1 <= j <= nv]
        if bad or not joints:
            raise InvalidParameterError(
                f"{type(self).__name__.lower()}.joints", self.joints, f"joint numbers from 1 to {nv}"
            )
        amp = np.broadcast_to(np.asarray(self.amplitude_nm, dtype=float), (len(joints),))
        if not np.all(np.isfinite(amp)):
            raise InvalidParameterError(f"{type(self).__name__.lower()}.amplitude_nm", self.amplitude_nm, "finite")
        out = np.zeros(nv)
        for j, a in zip(joints, amp):
            out[j - 1] += a
        return out

    @abstractmethod
    def shape(self, t_s: np.ndarray) -> np.ndarray:
        """Dimensionless time profile in [-1, 1] at the times ``t_s`` [s]."""

    def evaluate(self, t_s: np.ndarray, nv: int) -> np.ndarray:
        """τ of this term [N·m], shape (len(t_s), nv)."""
        return np.outer(self.shape(np.asarray(t_s, dtype=float)), self.amplitudes(nv))

    def bound(self, nv: int) -> np.ndarray:
        """Upper bound of |τ| of this term per joint [N·m]."""
        return np.asarray(np.abs(self.amplitudes(nv)))


@dataclass(frozen=True)
class Sinusoid(DisturbanceTerm):
    """A sin(2π f t + φ) torque.

    Attributes:
        frequency_hz: Frequency f [Hz], > 0.
        phase_rad: Phase φ [rad].
    """

    frequency_hz: float = 1.0
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        _positive("sinusoid.frequency_hz", self.frequency_hz)

    def shape(self, t_s: np.ndarray) -> np.ndarray:
        """sin(2π f t + φ)."""
        out: np.ndarray = np.sin(2 * np.pi * self.frequency_hz * t_s + self.phase_rad)
        return out


@dataclass(frozen=True)
class Pulse(DisturbanceTerm):
    """A rectangular pulse: amplitude on [start, start + width), zero elsewhere.

    Attributes:
        start_s: Start of the pulse [s].
        width_s: Duration [s], > 0.
    """

    start_s: float = 0.0
    width_s: float = 0.1

    def __post_init__(self) -> None:
        _positive("pulse.width_s", self.width_s)

    def shape(self, t_s: np.ndarray) -> np.ndarray:
        """1 inside the pulse, 0 outside."""
        return ((t_s >= self.start_s) & (t_s < self.start_s + self.width_s)).astype(float)


@dataclass(frozen=True)
class Step(DisturbanceTerm):
    """A step: zero before ``start_s``, the amplitude from then on.

    Attributes:
        start_s: Time of the step [s].
    """

    start_s: float = 0.0

    def shape(self, t_s: np.ndarray) -> np.ndarray:
        """0 before the step, 1 after."""
        return (t_s >= self.start_s).astype(float)


@dataclass(frozen=True)
class Disturbance:
    """τd(t): the sum of its terms (none: no disturbance)."""

    terms: tuple[DisturbanceTerm, ...] = ()

    def evaluate(self, t_s: np.ndarray, nv: int) -> np.ndarray:
        """τd [N·m] at the times ``t_s``, shape (len(t_s), nv)."""
        t_s = np.asarray(t_s, dtype=float)
        out = np.zeros((t_s.size, nv))
        for term in self.terms:
            out += term.evaluate(t_s, nv)
        return out

    def bound(self, nv: int) -> np.ndarray:
        """Per-joint bound of |τd| [N·m]: the sum of the terms' amplitudes (conservative)."""
        out = np.zeros(nv)
        for i, term in enumerate(self.terms):
            try:
                out += term.bound(nv)
            except InvalidParameterError as exc:  # say which term: "disturbance[1].joints"
                key = exc.name.rsplit(".", 1)[-1]
                raise InvalidParameterError(f"disturbance[{i}].{key}", exc.value, exc.allowed, exc.hint) from None
        return out


def paper_disturbance() -> Disturbance:
    """SPEC §7 default: smooth sinusoids on joints 1–4 plus short pulses ("sudden forces").

    Peak |τd| per joint: 1.5, 2.5, 1.5, 0.45 N·m on joints 1–4, 0 on joint 5 (the reported
    bound, the sum of the amplitudes, is 2.3, 3.7, 2.3, 0.7 N·m: the two pulses never overlap).
    """
    return Disturbance(
        (
            Sinusoid(joints=(1, 2, 3, 4), amplitude_nm=(0.5, 1.0, 0.5, 0.15), frequency_hz=0.5),
            Sinusoid(joints=(1, 2, 3, 4), amplitude_nm=(0.2, 0.3, 0.2, 0.05), frequency_hz=2.3, phase_rad=1.0),
            Pulse(joints=(1, 2, 3, 4), amplitude_nm=(0.8, 1.2, 0.8, 0.25), start_s=3.0, width_s=0.1),
            Pulse(joints=(1, 2, 3, 4), amplitude_nm=(-0.8, -1.2, -0.8, -0.25), start_s=7.5, width_s=0.1),
        )
    )


# -------------------------------------------------------------------- friction
@dataclass(frozen=True)
class Friction:
    """Joint friction τf(q̇) = Fv q̇ + (Fc + (Fs − Fc) exp(−(q̇/vs)²)) tanh(q̇ / ε).

    Coulomb and viscous by default; with ``static_nm`` (Fs) and ``stribeck_rad_s`` (vs) the
    Stribeck curve: the friction at breakaway is Fs and falls to Fc as the speed passes vs.
    The sign is smoothed over ``smoothing_rad_s`` so that a fixed-step integrator sees a
    Lipschitz right-hand side.

    Attributes:
        viscous: Fv per joint [N·m·s/rad], >= 0 (or one for all).
        coulomb_nm: Fc per joint [N·m], >= 0 (or one for all).
        smoothing_rad_s: ε [rad/s], > 0.
        static_nm: Fs per joint [N·m], >= 0, or None: no Stribeck term (Fs = Fc).
        stribeck_rad_s: vs per joint [rad/s], > 0 (required with ``static_nm``).
    """

    viscous: tuple[float, ...] | float = 0.0
    coulomb_nm: tuple[float, ...] | float = 0.0
    smoothing_rad_s: float = 1e-3
    static_nm: tuple[float, ...] | float | None = None
    stribeck_rad_s: tuple[float, ...] | float | None = None

    def __post_init__(self) -> None:
        _positive("friction.smoothing_rad_s", self.smoothing_rad_s)
        for name in ("viscous", "coulomb_nm", "static_nm"):
            if getattr(self, name) is None:
                continue
            values = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if not np.all(np.isfinite(values)) or np.any(values < 0):
                raise InvalidParameterError(f"friction.{name}", getattr(self, name), "finite values >= 0")
        if (self.static_nm is None) != (self.stribeck_rad_s is None):
            raise InvalidParameterError(
                "friction.stribeck_rad_s", self.stribeck_rad_s, "given with static_nm (both, or neither)"
            )
        if self.stribeck_rad_s is not None:
            vs = np.atleast_1d(np.asarray(self.stribeck_rad_s, dtype=float))
            if not np.all(np.isfinite(vs)) or np.any(vs <= 0):
                raise InvalidParameterError("friction.stribeck_rad_s", self.stribeck_rad_s, "finite values > 0")

    def stribeck(self, nv: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Fs − Fc and vs as arrays of size nv, or None without a Stribeck term."""
        if self.static_nm is None or self.stribeck_rad_s is None:
            return None
        _, fc = self.coefficients(nv)
        try:
            fs = np.broadcast_to(np.asarray(self.static_nm, dtype=float), (nv,)).copy()
            vs = np.broadcast_to(np.asarray(self.stribeck_rad_s, dtype=float), (nv,)).copy()
        except ValueError:
            raise InvalidParameterError(
                "friction", (self.static_nm, self.stribeck_rad_s), f"one value or {nv} values per coefficient"
            ) from None
        return fs - fc, vs

    def coefficients(self, nv: int) -> tuple[np.ndarray, np.ndarray]:
        """Fv and Fc as arrays of size nv."""
        try:
            fv = np.broadcast_to(np.asarray(self.viscous, dtype=float), (nv,)).copy()
            fc = np.broadcast_to(np.asarray(self.coulomb_nm, dtype=float), (nv,)).copy()
        except ValueError:
            raise InvalidParameterError(
                "friction", (self.viscous, self.coulomb_nm), f"one value or {nv} values per coefficient"
            ) from None
        return fv, fc

    def torque(self, v: np.ndarray, ops: Backend | None = None) -> np.ndarray:
        """τf [N·m] at the joint velocities ``v`` (on the backend ``ops``; numpy by default)."""
        nv = v.shape[-1] if ops is None else ops.nv
        fv, fc = self.coefficients(nv)
        tanh = np.tanh if ops is None else ops.tanh
        stribeck = self.stribeck(nv)
        if stribeck is None:
            torque: np.ndarray = fv * v + fc * tanh(v / self.smoothing_rad_s)
            return torque
        dfs, vs = stribeck
        exp = np.exp if ops is None else ops.exp
        ratio = v / vs
        level = fc + dfs * exp(-(ratio * ratio))
        out: np.ndarray = fv * v + level * tanh(v / self.smoothing_rad_s)
        return out


# -------------------------------------------------------------------- actuator
@dataclass(frozen=True)
class Actuator:
    """The drive between the torque a law commands and the torque at the link, per joint.

    Every part is off by default (an ideal torque source); each one enabled changes the plant:

    - ``armature_kgm2``: the rotor's inertia through the gear (N² J_m), added to the joint's
      diagonal of M (Pinocchio's ``model.armature``);
    - ``delay_samples``: the command computed at sample k is applied from sample k + d (a
      transport delay of whole samples);
    - ``time_constant_s``: the torque (current) loop as a first-order lag, T_a τ̇_a = τ_c − τ_a,
      its state τ_a integrated by the plant's RK4 with q and v (0 on a joint: no lag there);
    - ``bandwidth_hz`` with ``damping``: the loop as a second-order one instead, τ̈_a + 2ζω τ̇_a +
      ω² τ_a = ω² τ_c with ω = 2π × bandwidth (0 on a joint: none there; a joint has one loop);
    - ``peak_torque_nm`` with ``no_load_speed_rad_s``: the motor's torque–speed limit, the torque
      at the link clipped at ±τ_peak (1 − |q̇| / ω_0)⁺, on top of the effort saturation.

    Order within a sample: the law's torque is delayed, saturated at the effort limits (when
    the plant saturates), lagged, then limited by the speed. The state starts as if the drive
    had held the arm at rest: its lag and its delay line hold the plant's gravity torque at q0.
    The recorded torque ``tau`` is the drive's input (delayed and saturated), not the lagged one.

    Attributes:
        armature_kgm2: Reflected rotor inertia per joint [kg·m²], >= 0 (one, or one per joint).
        time_constant_s: T_a per joint [s], >= 0.
        delay_samples: d, whole samples >= 0.
        peak_torque_nm: τ_peak per joint [N·m], > 0, or None: no torque–speed limit.
        no_load_speed_rad_s: ω_0 per joint [rad/s], > 0 (given with ``peak_torque_nm``).
        bandwidth_hz: The second-order loop's natural frequency per joint [Hz], >= 0.
        damping: Its damping ratio ζ per joint, > 0.
    """

    armature_kgm2: tuple[float, ...] | float = 0.0
    time_constant_s: tuple[float, ...] | float = 0.0
    delay_samples: int = 0
    peak_torque_nm: tuple[float, ...] | float | None = None
    no_load_speed_rad_s: tuple[float, ...] | float | None = None
    bandwidth_hz: tuple[float, ...] | float = 0.0
    damping: tuple[float, ...] | float = 0.7

    def __post_init__(self) -> None:
        damping = np.atleast_1d(np.asarray(self.damping, dtype=float))
        if damping.ndim != 1 or not np.all(np.isfinite(damping)) or np.any(damping <= 0):
            raise InvalidParameterError("actuator.damping", self.damping, "finite values > 0")
        for name in ("armature_kgm2", "time_constant_s", "bandwidth_hz"):
            values = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if values.ndim != 1 or not np.all(np.isfinite(values)) or np.any(values < 0):
                raise InvalidParameterError(f"actuator.{name}", getattr(self, name), "finite values >= 0")
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 0:
            raise InvalidParameterError("actuator.delay_samples", d, "a whole number of samples >= 0")
        if (self.peak_torque_nm is None) != (self.no_load_speed_rad_s is None):
            raise InvalidParameterError(
                "actuator.no_load_speed_rad_s", self.no_load_speed_rad_s, "given with peak_torque_nm (both, or neither)"
            )
        for name in ("peak_torque_nm", "no_load_speed_rad_s"):
            if getattr(self, name) is not None:
                values = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
                if not np.all(np.isfinite(values)) or np.any(values <= 0):
                    raise InvalidParameterError(f"actuator.{name}", getattr(self, name), "finite values > 0")

    def per_joint(self, name: str, nv: int) -> np.ndarray:
        """The parameter ``name`` as an array of size nv."""
        value = getattr(self, name)
        try:
            return np.broadcast_to(np.asarray(value, dtype=float), (nv,)).copy()
        except ValueError:
            raise InvalidParameterError(f"actuator.{name}", value, f"one value or {nv} (one per joint)") from None

    def check(self, nv: int) -> None:
        """Raise if a per-joint parameter does not fit ``nv`` joints, or a joint has two loops."""
        names = ("armature_kgm2", "time_constant_s", "peak_torque_nm", "no_load_speed_rad_s", "bandwidth_hz", "damping")
        for name in names:
            if getattr(self, name) is not None:
                self.per_joint(name, nv)
        both = (self.per_joint("time_constant_s", nv) > 0) & (self.per_joint("bandwidth_hz", nv) > 0)
        if np.any(both):
            raise InvalidParameterError(
                "actuator.bandwidth_hz",
                self.bandwidth_hz,
                "one loop per joint: a first-order time_constant_s or a second-order bandwidth_hz, "
                f"not both (joints {', '.join(str(j + 1) for j in np.flatnonzero(both))})",
            )

    def lagged(self, nv: int) -> bool:
        """Whether any joint's torque loop is a first-order lag (its state τ_a is integrated)."""
        return bool(np.any(self.per_joint("time_constant_s", nv) > 0))

    def second_order(self, nv: int) -> bool:
        """Whether any joint's torque loop is a second-order one (its state τ_a, τ̇_a is integrated)."""
        return bool(np.any(self.per_joint("bandwidth_hz", nv) > 0))

    def continuous_size(self, nv: int) -> int:
        """The size of the loops' state, integrated with q and v: the lag's τ_a, then the second order's (τ_a, τ̇_a)."""
        return (nv if self.lagged(nv) else 0) + (2 * nv if self.second_order(nv) else 0)

    def state_size(self, nv: int) -> int:
        """The size of the drive's state: the loops' (:meth:`continuous_size`), then the delay line (d nv)."""
        return self.continuous_size(nv) + int(self.delay_samples) * nv


# ----------------------------------------------------------------------- noise
@dataclass(frozen=True)
class MeasurementNoise:
    """Additive sensor noise, seeded by the simulation.

    Attributes:
        kind: "uniform" (bounded by ``amplitude``) or "gaussian" (standard deviation ``amplitude``).
        amplitude: Bound or standard deviation [rad or rad/s]; 0 for none.
        quantization: Step of the sensor's resolution [rad or rad/s]; 0 for none.
    """

    kind: Literal["uniform", "gaussian"] = "uniform"
    amplitude: float = 0.0
    quantization: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("uniform", "gaussian"):
            raise InvalidParameterError("noise.kind", self.kind, '"uniform" or "gaussian"')
        _positive("noise.amplitude", self.amplitude, allow_zero=True)
        _positive("noise.quantization", self.quantization, allow_zero=True)

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Noise samples of the given shape."""
        if self.amplitude == 0:
            return np.zeros(shape)
        if self.kind == "uniform":
            return rng.uniform(-self.amplitude, self.amplitude, size=shape)
        return rng.normal(0.0, self.amplitude, size=shape)

    def quantize(self, x: np.ndarray, ops: Backend | None = None) -> np.ndarray:
        """Round to the nearest step of the sensor's resolution, halves up (on ``ops``; numpy by default)."""
        if self.quantization == 0:
            return x
        floor = np.floor if ops is None else ops.floor
        out: np.ndarray = floor(x / self.quantization + 0.5) * self.quantization
        return out


# ----------------------------------------------------------------------- plant
@dataclass(frozen=True)
class _DriveConstants:
    """What a plant's drive step reads of its actuator, computed once per plant."""

    lagged: bool
    second: bool
    n_continuous: int
    delay: int
    all_lag: bool
    all_second: bool
    limit: tuple[np.ndarray, np.ndarray] | None


@dataclass(frozen=True, eq=False)
class Plant:
    """Description of the true robot and its environment.

    Attributes:
        robot: The plant's own model (build it with :meth:`Plant.from_nominal`
            to scale masses). Its payload, if any, is replaced by ``payload``.
        payload: Payload profile at the tool frame.
        disturbance: External joint torque disturbance τd(t).
        friction: Joint friction, or None.
        actuator: The drive between the law's torque and the link's (:class:`Actuator`), or None:
            an ideal torque source. Its armature is put into the plant's model.
        saturate: Clip the applied torque at the robot's effort limits.
        position_noise: Noise on the joint position measurement [rad].
        velocity_noise: Noise of the velocity sensor (used only by observers that read it) [rad/s].
    """

    robot: Robot
    payload: PayloadProfile = field(default_factory=PayloadProfile)
    disturbance: Disturbance = field(default_factory=Disturbance)
    friction: Friction | None = None
    saturate: bool = False
    position_noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    velocity_noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    actuator: Actuator | None = None

    def __post_init__(self) -> None:
        nv = self.robot.nv
        object.__setattr__(self, "saturate", boolean("saturate", self.saturate))
        self.disturbance.bound(nv)  # validates joint numbers against this robot
        if self.friction is not None:
            self.friction.coefficients(nv)
            self.friction.stribeck(nv)
        if self.actuator is not None:
            self.actuator.check(nv)
            armature = self.actuator.per_joint("armature_kgm2", nv)
            if np.any(armature != np.asarray(self.robot.model.armature)):
                object.__setattr__(self, "robot", self.robot.with_armature(armature))

    # ---------------------------------------------------------------- the drive
    @cached_property
    def drive(self) -> Actuator | None:
        """The actuator when it has dynamics the plant must step (a lag, a delay or a torque–speed limit), else None.

        An armature alone changes only the model (its M), so the plant steps as an ideal source.
        """
        a, nv = self.actuator, self.robot.nv
        if a is None:
            return None
        if a.continuous_size(nv) or a.delay_samples > 0 or a.peak_torque_nm is not None:
            return a
        return None

    @cached_property
    def _drive(self) -> _DriveConstants:
        """The drive's constants, computed once (the step reads them at every RK4 stage)."""
        drive, nv = self.drive, self.robot.nv
        assert drive is not None
        lag, second = drive.lagged(nv), drive.second_order(nv)
        limit = None
        if drive.peak_torque_nm is not None:
            limit = (drive.per_joint("peak_torque_nm", nv), drive.per_joint("no_load_speed_rad_s", nv))
        return _DriveConstants(
            lag, second, drive.continuous_size(nv), int(drive.delay_samples), bool(np.all(self._lag_mask)),
            bool(np.all(self._second_mask)), limit,
        )  # fmt: skip

    @property
    def drive_state_size(self) -> int:
        """The size of the drive's state (0: none): the loops' state, then the delay line, oldest first."""
        return 0 if self.drive is None else self.drive.state_size(self.robot.nv)

    def drive_start(self, q0: np.ndarray, payload_kg: float) -> np.ndarray:
        """The drive's state at t = 0: it has held the arm at rest at ``q0``: its loops and delay line at g(q0).

        A second-order loop starts at τ_a = g(q0), τ̇_a = 0.
        """
        drive, nv = self.drive, self.robot.nv
        if drive is None:
            return np.zeros(0)
        hold = self.hold_torque(q0, payload_kg)
        parts = [hold] if drive.lagged(nv) else []
        if drive.second_order(nv):
            parts += [hold, np.zeros(nv)]
        parts += [hold] * int(drive.delay_samples)
        return np.concatenate(parts) if parts else np.zeros(0)

    def hold_torque(self, q: np.ndarray, payload_kg: float) -> np.ndarray:
        """The torque that holds the plant at rest at ``q`` with ``payload_kg``: its gravity torque g(q) [N·m]."""
        import pinocchio as pin

        model = self.robot.with_payload(float(payload_kg)).model
        return np.asarray(pin.computeGeneralizedGravity(model, model.createData(), np.asarray(q, dtype=float)))

    def drive_input(self, ops: Backend, xa: Any, tau: Any) -> tuple[Any, Any]:
        """The torque the drive's loop is given this sample, and the delay line after it: (τ_in, line).

        ``tau`` (the law's) enters the delay line, the oldest command leaves it, and is saturated
        at the effort limits (:meth:`applied_torque`). Without a delay, ``tau`` itself; ``line`` is
        then None.
        """
        nv = self.robot.nv
        d = 0 if self.drive is None else self._drive.delay
        if d == 0:
            return self.applied_torque(ops, tau), None
        start = self._drive.n_continuous
        line = xa[start : start + d * nv]
        oldest = line[:nv]
        rest = ops.concat(line[nv:], tau) if d > 1 else tau
        return self.applied_torque(ops, oldest), rest

    def _link_torque(self, ops: Backend, z: Any, tau_in: Any, v: Any) -> Any:
        """The torque at the link: each joint's loop's (or ``tau_in`` where it has none), limited by the speed."""
        c, nv = self._drive, self.robot.nv
        tau = tau_in
        row = 0
        if c.lagged:
            ta = z[:nv]
            tau = ta if c.all_lag else self._lag_mask * ta + (1.0 - self._lag_mask) * tau
            row = nv
        if c.second:
            tb = z[row : row + nv]
            tau = tb if c.all_second else self._second_mask * tb + (1.0 - self._second_mask) * tau
        if c.limit is not None:
            peak, speed = c.limit
            limit = peak * ops.maximum(1.0 - ops.abs(v) / speed, 0.0 * v)
            tau = ops.clip(tau, -limit, limit)
        return tau

    def _loops_rate(self, ops: Backend, z: Any, tau_in: Any) -> Any:
        """ż of the loops' state: T_a τ̇_a = τ_in − τ_a; ẍ + 2ζω ẋ + ω² x = ω² τ_in."""
        c, nv = self._drive, self.robot.nv
        parts = []
        row = 0
        if c.lagged:
            parts.append(self._lag_rate * (tau_in - z[:nv]))
            row = nv
        if c.second:
            w2, damp = self._second_gains
            x, xd = z[row : row + nv], z[row + nv : row + 2 * nv]
            parts += [xd, w2 * (tau_in - x) - damp * xd]
        return parts[0] if len(parts) == 1 else ops.concat(*parts)

    @cached_property
    def _lag_mask(self) -> np.ndarray:
        assert self.actuator is not None
        return (self.actuator.per_joint("time_constant_s", self.robot.nv) > 0).astype(float)

    @cached_property
    def _second_mask(self) -> np.ndarray:
        assert self.actuator is not None
        return (self.actuator.per_joint("bandwidth_hz", self.robot.nv) > 0).astype(float)

    @cached_property
    def _second_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """ω² and 2ζω per joint (0 where the joint has no second-order loop)."""
        assert self.actuator is not None
        w = 2.0 * np.pi * self.actuator.per_joint("bandwidth_hz", self.robot.nv)
        zeta = self.actuator.per_joint("damping", self.robot.nv)
        return w * w, 2.0 * zeta * w

    @cached_property
    def _lag_rate(self) -> np.ndarray:
        """1 / T_a where the joint lags, 0 elsewhere."""
        assert self.actuator is not None
        T = self.actuator.per_joint("time_constant_s", self.robot.nv)
        return np.where(T > 0, 1.0 / np.where(T > 0, T, 1.0), 0.0)

    def rk4_drive(
        self,
        ops: Backend,
        q: Any,
        v: Any,
        z: Any,
        tau_in: Any,
        d0: Any,
        d1: Any,
        d2: Any,
        payload_kg: Any,
        h_s: float,
    ) -> tuple[Any, Any, Any]:
        """:meth:`rk4` with the drive: the loops' state ``z`` (None without a loop) integrated with q and v.

        The drive's loops hold ``tau_in`` over the step (:meth:`_loops_rate`); the link sees their
        torque limited by the speed at each stage. Returns (q, v, z) after the step.
        """
        h, hh, h6, h3 = self._steps(h_s)
        aba = ops.forward_dynamics(payload_kg)
        friction = self.friction
        link = self._link_torque

        def accel(qs: Any, vs: Any, zs: Any, d: Any) -> Any:
            u = link(ops, zs, tau_in, vs) - d
            if friction is not None:
                u = u - friction.torque(vs, ops)
            return aba(qs, vs, u)

        def rate(zs: Any) -> Any:
            return None if zs is None else self._loops_rate(ops, zs, tau_in)

        integrate = ops.integrate
        a1, t1 = accel(q, v, z, d0), rate(z)
        v2 = v + hh * a1
        z2 = None if z is None else z + hh[0] * t1
        a2, t2 = accel(integrate(q, hh * v), v2, z2, d1), rate(z2)
        v3 = v + hh * a2
        z3 = None if z is None else z + hh[0] * t2
        a3, t3 = accel(integrate(q, hh * v2), v3, z3, d1), rate(z3)
        v4 = v + h * a3
        z4 = None if z is None else z + h[0] * t3
        a4, t4 = accel(integrate(q, h * v3), v4, z4, d2), rate(z4)
        q_next = integrate(q, h6 * (v + v4) + h3 * (v2 + v3))
        v_next = v + (h6 * (a1 + a4) + h3 * (a2 + a3))
        z_next = None if z is None else z + (h6[0] * (t1 + t4) + h3[0] * (t2 + t3))
        return q_next, v_next, z_next

    def drive_sample(
        self, ops: Backend, q: Any, v: Any, xa: Any, tau: Any, steps: Sequence[tuple[Any, Any, Any, Any]], h_s: float
    ) -> tuple[Any, Any, Any, Any]:
        """One control sample of a plant with a drive: the delay line, then the RK4 steps.

        ``steps`` holds each plant step's (d0, d1, d2, payload). Returns (q, v, xa, τ_in), τ_in
        being the torque the drive's loop was given (the recorded one).
        """
        tau_in, line = self.drive_input(ops, xa, tau)
        n = self._drive.n_continuous
        z = xa[:n] if n else None
        for d0, d1, d2, payload in steps:
            q, v, z = self.rk4_drive(ops, q, v, z, tau_in, d0, d1, d2, payload, h_s)
        parts = [p for p in (z, line) if p is not None]
        xa_next = ops.concat(*parts) if parts else xa
        return q, v, xa_next, tau_in

    @classmethod
    def from_nominal(
        cls,
        nominal: Robot,
        mass_factors: np.ndarray | list[float] | float = 1.0,
        **kwargs: Any,
    ) -> Plant:
        """A plant whose link masses are the nominal ones times ``mass_factors`` (``kwargs``: the other fields)."""
        return cls(robot=nominal.with_payload(0.0).perturbed(mass_factors), **kwargs)

    @property
    def disturbance_bound_nm(self) -> np.ndarray:
        """Per-joint bound of |τd| [N·m]."""
        return self.disturbance.bound(self.robot.nv)

    def measure(self, ops: Backend, q: Any, v: Any, noise_q: Any, noise_v: Any | None) -> tuple[Any, Any]:
        """The sensors' readings: (position y [nq], velocity sensor [nv] or None without ``noise_v``).

        y is q ⊕ noise, quantized in joint coordinates (continuous joints by their angle).
        """
        position = self.position_noise
        if ops.is_vector_space:
            y = q + noise_q
            if position.quantization:
                y = position.quantize(y, ops)
        else:
            neutral = self._neutral
            y = ops.integrate(neutral, position.quantize(ops.difference(neutral, ops.integrate(q, noise_q)), ops))
        yv = None if noise_v is None else self.velocity_noise.quantize(v + noise_v, ops)
        return y, yv

    def applied_torque(self, ops: Backend, tau: Any) -> Any:
        """The torque the actuators apply: ``tau`` clipped at the effort limits when :attr:`saturate` is set."""
        if not self.saturate:
            return tau
        limit = self._effort
        return ops.clip(tau, -limit, limit)

    def rk4(
        self, ops: Backend, q: Any, v: Any, tau: Any, d0: Any, d1: Any, d2: Any, payload_kg: Any, h_s: float
    ) -> tuple[Any, Any]:
        """One classical RK4 step of ``h_s`` on the configuration manifold, under ``tau`` held.

        Args:
            ops: A plant backend (see :meth:`~sensorless_ctrl.backend.Backend.forward_dynamics`).
            q: Configuration [nq].
            v: Velocity [nv].
            tau: Applied torque [N·m].
            d0: The disturbance τd at the step's start [N·m].
            d1: τd at its middle [N·m].
            d2: τd at its end [N·m].
            payload_kg: The payload during the step [kg].
            h_s: Step [s].

        Returns:
            (q, v) after the step.
        """
        h, hh, h6, h3 = self._steps(h_s)
        u1, u2, u4 = tau - d0, tau - d1, tau - d2
        aba = ops.forward_dynamics(payload_kg)
        friction = self.friction
        if friction is not None:
            plain = aba

            def aba(qs: Any, vs: Any, u: Any) -> Any:
                return plain(qs, vs, u - friction.torque(vs, ops))

        integrate = ops.integrate
        a1 = aba(q, v, u1)
        v2 = v + hh * a1
        a2 = aba(integrate(q, hh * v), v2, u2)
        v3 = v + hh * a2
        a3 = aba(integrate(q, hh * v2), v3, u2)
        v4 = v + h * a3
        a4 = aba(integrate(q, h * v3), v4, u4)
        return integrate(q, h6 * (v + v4) + h3 * (v2 + v3)), v + (h6 * (a1 + a4) + h3 * (a2 + a3))

    def _steps(self, h_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """h, h/2, h/6 and h/3 as per-joint arrays (numpy multiplies array × array faster than scalar × array)."""
        steps = self._step_arrays.get(h_s)
        if steps is None:
            nv = self.robot.nv
            h, hh, h6, h3 = (np.full(nv, x) for x in (h_s, 0.5 * h_s, h_s / 6.0, h_s / 3.0))
            steps = (h, hh, h6, h3)
            self._step_arrays[h_s] = steps
        return steps

    @cached_property
    def _step_arrays(self) -> dict[float, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        return {}

    @cached_property
    def _neutral(self) -> np.ndarray:
        return self.robot.from_coordinates(np.zeros(self.robot.nv))

    @cached_property
    def _effort(self) -> np.ndarray:
        limit = self.robot.effort_limit
        return np.where(np.isfinite(limit), limit, 1e300)
