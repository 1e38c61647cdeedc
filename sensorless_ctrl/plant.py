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
from sensorless_ctrl.drive import Actuator, DriveLayout, Flexibility
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.robot import Robot

__all__ = [
    "Actuator",
    "Disturbance",
    "DisturbanceTerm",
    "Flexibility",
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
            except InvalidParameterError as exc:  # say which term, numbered from 1: "disturbance.2.joints"
                key = exc.name.rsplit(".", 1)[-1]
                raise InvalidParameterError(f"disturbance.{i + 1}.{key}", exc.value, exc.allowed, exc.hint) from None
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

    With ``bristle_stiffness_nm_rad`` (σ0) it is LuGre's dynamic model instead, its bristle
    deflection z integrated with the plant (from z = 0):

        ż = q̇ − σ0 |q̇| z / g(q̇),   τf = σ0 z + σ1 ż + Fv q̇,   g(q̇) = Fc + (Fs − Fc) exp(−(q̇/vs)²)

    (g = Fc without a Stribeck term; Fc > 0 on every joint), σ1 = ``bristle_damping_nms_rad``.
    Its stiffness makes the bristle fast: RK4 at the step h is stable while σ0 |q̇| h / g stays
    under about 2.7.

    Attributes:
        viscous: Fv per joint [N·m·s/rad], >= 0 (or one for all).
        coulomb_nm: Fc per joint [N·m], >= 0 (or one for all).
        smoothing_rad_s: ε [rad/s], > 0.
        static_nm: Fs per joint [N·m], >= 0, or None: no Stribeck term (Fs = Fc).
        stribeck_rad_s: vs per joint [rad/s], > 0 (required with ``static_nm``).
        bristle_stiffness_nm_rad: LuGre's σ0 per joint [N·m/rad], > 0, or None: a static model.
        bristle_damping_nms_rad: LuGre's σ1 per joint [N·m·s/rad], >= 0.
    """

    viscous: tuple[float, ...] | float = 0.0
    coulomb_nm: tuple[float, ...] | float = 0.0
    smoothing_rad_s: float = 1e-3
    static_nm: tuple[float, ...] | float | None = None
    stribeck_rad_s: tuple[float, ...] | float | None = None
    bristle_stiffness_nm_rad: tuple[float, ...] | float | None = None
    bristle_damping_nms_rad: tuple[float, ...] | float = 0.0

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
        for name, low in (("bristle_stiffness_nm_rad", 0.0), ("bristle_damping_nms_rad", None)):
            value = getattr(self, name)
            if value is None:
                continue
            try:
                values = np.atleast_1d(np.asarray(value, dtype=float))
            except (TypeError, ValueError):
                values = np.array([np.nan])
            bad = not np.all(np.isfinite(values)) or (np.any(values <= 0) if low is not None else np.any(values < 0))
            if bad:
                allowed = "finite values > 0" if low is not None else "finite values >= 0"
                raise InvalidParameterError(f"friction.{name}", value, allowed)

    def lugre(self, nv: int) -> tuple[np.ndarray, np.ndarray] | None:
        """LuGre's σ0 and σ1 as arrays of size nv, or None for a static model.

        Raises:
            InvalidParameterError: A list of the wrong length, or a joint without Coulomb friction.
        """
        if self.bristle_stiffness_nm_rad is None:
            return None
        try:
            s0 = np.broadcast_to(np.asarray(self.bristle_stiffness_nm_rad, dtype=float), (nv,)).copy()
            s1 = np.broadcast_to(np.asarray(self.bristle_damping_nms_rad, dtype=float), (nv,)).copy()
        except ValueError:
            raise InvalidParameterError(
                "friction.bristle_stiffness_nm_rad",
                (self.bristle_stiffness_nm_rad, self.bristle_damping_nms_rad),
                f"one value or {nv} values per coefficient",
            ) from None
        _, fc = self.coefficients(nv)
        if np.any(fc <= 0):
            raise InvalidParameterError(
                "friction.coulomb_nm", self.coulomb_nm, "> 0 on every joint with LuGre friction (it divides by it)"
            )
        return s0, s1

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


# ----------------------------------------------------------------------- noise
@dataclass(frozen=True)
class MeasurementNoise:
    """Additive sensor noise, seeded by the simulation.

    Attributes:
        kind: "uniform" (bounded by ``amplitude``) or "gaussian" (standard deviation ``amplitude``).
        amplitude: Bound or standard deviation [rad or rad/s]; 0 for none.
        quantization: Step of the sensor's resolution [rad or rad/s]; 0 for none.
        delay_samples: The reading of sample k is the configuration of sample k − d (whole
            samples >= 0; the plant's position sensor only).
    """

    kind: Literal["uniform", "gaussian"] = "uniform"
    amplitude: float = 0.0
    quantization: float = 0.0
    delay_samples: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("uniform", "gaussian"):
            raise InvalidParameterError("noise.kind", self.kind, '"uniform" or "gaussian"')
        _positive("noise.amplitude", self.amplitude, allow_zero=True)
        _positive("noise.quantization", self.quantization, allow_zero=True)
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 0:
            raise InvalidParameterError("noise.delay_samples", d, "a whole number of samples >= 0")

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
class _StageConstants:
    """What a drive's RK4 stage reads, once per plant: each part's (start in the state, mask or None: every joint)."""

    lag: tuple[int, np.ndarray | None]
    second: tuple[int, np.ndarray | None]
    flex: tuple[int, np.ndarray | None]
    lugre_start: int
    lugre: tuple[Any, ...] | None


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
        position_noise: Noise on the joint position measurement [rad] (and its delay).
        velocity_noise: Noise of the velocity sensor (used only by observers that read it) [rad/s].
        flexibility: Flexible joints (:class:`Flexibility`, Spong's model), or None: rigid ones.
    """

    robot: Robot
    payload: PayloadProfile = field(default_factory=PayloadProfile)
    disturbance: Disturbance = field(default_factory=Disturbance)
    friction: Friction | None = None
    saturate: bool = False
    position_noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    velocity_noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    actuator: Actuator | None = None
    flexibility: Flexibility | None = None

    def __post_init__(self) -> None:
        nv = self.robot.nv
        object.__setattr__(self, "saturate", boolean("saturate", self.saturate))
        self.disturbance.bound(nv)  # validates joint numbers against this robot
        if self.friction is not None:
            self.friction.coefficients(nv)
            self.friction.stribeck(nv)
            self.friction.lugre(nv)
        if self.flexibility is not None:
            self.flexibility.check(nv)
        if self.velocity_noise.delay_samples:
            raise InvalidParameterError(
                "velocity_sensor.delay_samples", self.velocity_noise.delay_samples, "0 (only the position is delayed)"
            )
        if self.actuator is not None:
            self.actuator.check(nv)
            armature = self.actuator.per_joint("armature_kgm2", nv)
            if self.flexibility is not None and np.any(armature > 0):
                raise InvalidParameterError(
                    "actuator.armature_kgm2",
                    self.actuator.armature_kgm2,
                    "0 with flexible joints: the motor's inertia is flexibility.motor_inertia_kgm2",
                )
            self._put_armature(armature)
        elif self.flexibility is not None:
            self._put_armature(np.zeros(nv))

    def _put_armature(self, armature: np.ndarray) -> None:
        """The armature into the plant's model (a flexible plant's rigid joints: their motor inertia)."""
        flex, nv = self.flexibility, self.robot.nv
        if flex is not None:
            armature = np.where(flex.rigid(nv), flex.per_joint("motor_inertia_kgm2", nv), armature)
        if np.any(armature != np.asarray(self.robot.model.armature)):
            object.__setattr__(self, "robot", self.robot.with_armature(armature))

    # ---------------------------------------------------------------- the drive
    @cached_property
    def drive(self) -> Actuator | None:
        """The actuator when it has dynamics the plant must step (a lag, a delay or a torque–speed limit), else None.

        An armature alone changes only the model (its M), so the plant steps as an ideal source.
        """
        a = self.actuator
        return a if a is not None and a.has_dynamics else None

    @cached_property
    def steps_drive(self) -> bool:
        """Whether the plant steps a drive: an actuator with dynamics, flexible joints, LuGre or a measurement delay."""
        lugre = self.friction is not None and self.friction.bristle_stiffness_nm_rad is not None
        flexible = self.flexibility is not None and not np.all(self.flexibility.rigid(self.robot.nv))
        return self.drive is not None or flexible or lugre or self.position_noise.delay_samples > 0

    @cached_property
    def drive_layout(self) -> DriveLayout | None:
        """Where the drive keeps its state and parameters (None: the plant steps no drive)."""
        if not self.steps_drive:
            return None
        nv, a = self.robot.nv, self.drive
        lag = second = None
        if a is not None and a.lagged(nv):
            lag = tuple((a.per_joint("time_constant_s", nv) > 0).astype(float).tolist())
        if a is not None and a.second_order(nv):
            second = tuple((a.per_joint("bandwidth_hz", nv) > 0).astype(float).tolist())
        flex = self.flexibility
        flexible = None
        if flex is not None and not np.all(flex.rigid(nv)):
            flexible = tuple((~flex.rigid(nv)).astype(float).tolist())
        return DriveLayout(
            nv=nv,
            nq=self.robot.nq,
            lag_mask=lag,
            second_mask=second,
            limit=a is not None and a.peak_torque_nm is not None,
            flexible=flexible,
            backlash=flex is not None and flexible is not None and bool(np.any(flex.per_joint("backlash_rad", nv) > 0)),
            lugre=self.friction is not None and self.friction.bristle_stiffness_nm_rad is not None,
            delay=0 if a is None else int(a.delay_samples),
            fraction=0.0 if a is None else float(a.computation_delay),
            measurement_delay=int(self.position_noise.delay_samples),
        )

    @cached_property
    def _offsets(self) -> dict[str, tuple[int, int]]:
        layout = self.drive_layout
        assert layout is not None
        return layout.offsets()

    @property
    def drive_state_size(self) -> int:
        """The size of the drive's state (0: none), see :mod:`sensorless_ctrl.drive`."""
        layout = self.drive_layout
        return 0 if layout is None else layout.size

    def drive_parameters(self) -> np.ndarray:
        """The drive's parameters, as the last rows of its state hold them."""
        layout, nv = self.drive_layout, self.robot.nv
        if layout is None:
            return np.zeros(0)
        a, flex = self.actuator, self.flexibility
        values: dict[str, np.ndarray] = {}
        if a is not None:
            T = a.per_joint("time_constant_s", nv)
            values["lag_rate"] = np.where(T > 0, 1.0 / np.where(T > 0, T, 1.0), 0.0)
            w = 2.0 * np.pi * a.per_joint("bandwidth_hz", nv)
            values["w2"], values["damp2"] = w * w, 2.0 * a.per_joint("damping", nv) * w
            if a.peak_torque_nm is not None:
                values["peak"] = a.per_joint("peak_torque_nm", nv)
                values["speed"] = a.per_joint("no_load_speed_rad_s", nv)
        if flex is not None:
            values["stiffness"] = np.where(flex.rigid(nv), 0.0, flex.per_joint("stiffness_nm_rad", nv))
            values["damping"] = flex.per_joint("damping_nms_rad", nv)
            values["inv_motor"] = 1.0 / flex.per_joint("motor_inertia_kgm2", nv)
            values["backlash"] = flex.per_joint("backlash_rad", nv)
        names = layout.param_names
        return np.concatenate([values[n] for n in names]) if names else np.zeros(0)

    def drive_parameter_map(self, xa: Any = None) -> dict[str, Any]:
        """The drive's parameters by name (see :class:`~sensorless_ctrl.drive.DriveLayout`), from its state ``xa``.

        Without ``xa``, this plant's own (:meth:`drive_parameters`).
        """
        layout = self.drive_layout
        if layout is None:
            return {}
        if xa is None:
            a = self._offsets["params"][0]
            xa = np.concatenate([np.zeros(a), self.drive_parameters()])
        return {name: self._part(xa, f"p.{name}") for name in layout.param_names}

    def check_steps(self, m: int) -> None:
        """Raise if the drive does not fit ``m`` plant steps a sample (a computation delay not a whole number)."""
        if self.drive_layout is not None:
            self.drive_layout.steps_before(m)

    def drive_start(self, q0: np.ndarray, payload_kg: float) -> np.ndarray:
        """The drive's state at t = 0: it has held the arm at rest at ``q0`` (then its parameters).

        Its loops and delay line at g(q0) (a second-order loop with τ̇_a = 0), a flexible joint's
        spring holding g(q0) with the motor at rest, LuGre's bristles undeflected, the
        measurement line at q0.
        """
        layout, nv = self.drive_layout, self.robot.nv
        if layout is None:
            return np.zeros(0)
        q0 = np.asarray(q0, dtype=float)
        hold = self.hold_torque(q0, payload_kg)
        parts = []
        if layout.lag_mask is not None:
            parts.append(hold)
        if layout.second_mask is not None:
            parts += [hold, np.zeros(nv)]
        if layout.flexible is not None:
            assert self.flexibility is not None
            parts += [self.flexibility.deflection_at_rest(hold), np.zeros(nv)]
        if layout.lugre:
            parts.append(np.zeros(nv))
        parts += [hold] * layout.line_length
        parts += [q0] * layout.measurement_delay
        parts.append(self.drive_parameters())
        return np.concatenate(parts)

    def hold_torque(self, q: np.ndarray, payload_kg: float) -> np.ndarray:
        """The torque that holds the plant at rest at ``q`` with ``payload_kg``: its gravity torque g(q) [N·m]."""
        import pinocchio as pin

        model = self.robot.with_payload(float(payload_kg)).model
        return np.asarray(pin.computeGeneralizedGravity(model, model.createData(), np.asarray(q, dtype=float)))

    def measured_configuration(self, xa: Any, q: Any) -> Any:
        """The configuration the position sensor reads this sample: q, or the oldest of the measurement line."""
        layout = self.drive_layout
        if layout is None or layout.measurement_delay == 0:
            return q
        start = self._offsets["mline"][0]
        return xa[start : start + self.robot.nq]

    def _part(self, xa: Any, name: str) -> Any:
        a, b = self._offsets[name]
        return xa[a:b]

    @cached_property
    def _stage(self) -> _StageConstants:
        """What :meth:`_drive_rates` reads of the layout, once per plant (it runs at every RK4 stage)."""
        layout, off, nv = self.drive_layout, self._offsets, self.robot.nv
        assert layout is not None

        def part(name: str, mask: tuple[float, ...] | None) -> tuple[int, np.ndarray | None]:
            if mask is None:
                return -1, None
            m = np.asarray(mask)
            return off[name][0], None if m.all() else m

        lugre = None
        if layout.lugre:
            assert self.friction is not None
            found = self.friction.lugre(nv)
            assert found is not None
            fv, fc = self.friction.coefficients(nv)
            lugre = (*found, fv, fc, self.friction.stribeck(nv))
        return _StageConstants(
            part("lag", layout.lag_mask), part("second", layout.second_mask), part("flex", layout.flexible),
            off["lugre"][0] if layout.lugre else -1, lugre,
        )  # fmt: skip

    def _drive_rates(
        self, ops: Backend, aba: Any, q: Any, v: Any, z: Any, tau_in: Any, dist: Any, p: dict[str, Any]
    ) -> tuple[Any, Any]:
        """(q̈, ż) at one RK4 stage: the loops, the torque–speed limit, the flexible joint, friction, then ABA."""
        c, nv, layout = self._stage, self.robot.nv, self.drive_layout
        assert layout is not None
        rates = []
        tau = tau_in
        a, mask = c.lag
        if a >= 0:
            ta = z[a : a + nv]
            rates.append(p["lag_rate"] * (tau_in - ta))
            tau = ta if mask is None else mask * ta + (1.0 - mask) * tau
        a, mask = c.second
        if a >= 0:
            x, xd = z[a : a + nv], z[a + nv : a + 2 * nv]
            rates += [xd, p["w2"] * (tau_in - x) - p["damp2"] * xd]
            tau = x if mask is None else mask * x + (1.0 - mask) * tau
        speed = v
        a, flex = c.flex
        if a >= 0:
            delta, wm = z[a : a + nv], z[a + nv : a + 2 * nv]
            speed = wm if flex is None else flex * wm + (1.0 - flex) * v
        if layout.limit:
            limit = p["peak"] * ops.maximum(1.0 - ops.abs(speed) / p["speed"], 0.0 * speed)
            tau = ops.clip(tau, -limit, limit)
        if a >= 0:
            spring = delta
            if layout.backlash:
                b = p["backlash"]
                spring = delta - ops.clip(delta, -b, b)
            transmitted = p["stiffness"] * spring + p["damping"] * (wm - v)
            slip, motor = wm - v, p["inv_motor"] * (tau - transmitted)
            if flex is None:
                rates += [slip, motor]
                tau = transmitted
            else:  # a rigid joint: the motor drives the link, its (δ, θ̇) stays at rest
                rates += [flex * slip, flex * motor]
                tau = flex * transmitted + (1.0 - flex) * tau
        u = tau - dist
        if c.lugre is not None:  # LuGre (see Friction): ż = q̇ − σ0 |q̇| z / g(q̇), τf = σ0 z + σ1 ż + Fv q̇
            s0, s1, fv, fc, stribeck = c.lugre
            zb = z[c.lugre_start : c.lugre_start + nv]
            level: Any = fc
            if stribeck is not None:
                ratio = v / stribeck[1]
                level = fc + stribeck[0] * ops.exp(-(ratio * ratio))
            zdot = v - s0 * ops.abs(v) * zb / level
            rates.append(zdot)
            u = u - (s0 * zb + s1 * zdot + fv * v)
        elif self.friction is not None:
            u = u - self.friction.torque(v, ops)
        acc = aba(q, v, u)
        if not rates:
            return acc, None
        return acc, rates[0] if len(rates) == 1 else ops.concat(*rates)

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
        p: dict[str, Any],
    ) -> tuple[Any, Any, Any]:
        """:meth:`rk4` with the drive: its continuous state ``z`` (None if it has none) integrated with q and v.

        ``tau_in`` (the drive's input) is held over the step; ``p`` holds the drive's parameters.
        Returns (q, v, z) after the step.
        """
        h, hh, h6, h3 = self._steps(h_s)
        aba = ops.forward_dynamics(payload_kg)
        integrate = ops.integrate
        rates = self._drive_rates
        a1, t1 = rates(ops, aba, q, v, z, tau_in, d0, p)
        v2 = v + hh * a1
        z2 = None if z is None else z + hh[0] * t1
        a2, t2 = rates(ops, aba, integrate(q, hh * v), v2, z2, tau_in, d1, p)
        v3 = v + hh * a2
        z3 = None if z is None else z + hh[0] * t2
        a3, t3 = rates(ops, aba, integrate(q, hh * v2), v3, z3, tau_in, d1, p)
        v4 = v + h * a3
        z4 = None if z is None else z + h[0] * t3
        a4, t4 = rates(ops, aba, integrate(q, h * v3), v4, z4, tau_in, d2, p)
        q_next = integrate(q, h6 * (v + v4) + h3 * (v2 + v3))
        v_next = v + (h6 * (a1 + a4) + h3 * (a2 + a3))
        z_next = None if z is None else z + (h6[0] * (t1 + t4) + h3[0] * (t2 + t3))
        return q_next, v_next, z_next

    def drive_sample(
        self, ops: Backend, q: Any, v: Any, xa: Any, tau: Any, steps: Sequence[tuple[Any, Any, Any, Any]], h_s: float
    ) -> tuple[Any, Any, Any, Any]:
        """One control sample of a plant with a drive: the delay lines, then the RK4 steps.

        ``tau`` (the law's) enters the delay line and the oldest command leaves it, saturated at
        the effort limits (:meth:`applied_torque`); with a computation delay, the command before
        it is applied for the sample's first f m steps. ``steps`` holds each plant step's (d0, d1,
        d2, payload). Returns (q, v, xa, τ_in), τ_in being the torque the drive's loop was given
        at the sample's end (the recorded one).
        """
        layout, nv, nq, off = self.drive_layout, self.robot.nv, self.robot.nq, self._offsets
        assert layout is not None
        m = len(steps)
        p = self.drive_parameter_map(xa)
        D = layout.line_length
        before = layout.steps_before(m)
        if D == 0:
            inputs = [self.applied_torque(ops, tau)] * m
            line = None
        else:
            held = self._part(xa, "line")
            old = self.applied_torque(ops, held[:nv])
            new = self.applied_torque(ops, held[nv : 2 * nv] if D > 1 else tau) if before else old
            inputs = [old] * before + [new] * (m - before)
            line = ops.concat(held[nv:], tau) if D > 1 else tau
        mline = None
        if layout.measurement_delay:
            held = self._part(xa, "mline")
            mline = ops.concat(held[nq:], q) if layout.measurement_delay > 1 else q
        c0, c1 = off["continuous"]
        z = xa[c0:c1] if c1 > c0 else None
        for (d0, d1, d2, payload), tau_in in zip(steps, inputs):
            q, v, z = self.rk4_drive(ops, q, v, z, tau_in, d0, d1, d2, payload, h_s, p)
        params = self._part(xa, "params")
        parts = [x for x in (z, line, mline) if x is not None]
        if layout.param_names:
            parts.append(params)
        xa_next = ops.concat(*parts) if parts else xa
        return q, v, xa_next, inputs[-1]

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
