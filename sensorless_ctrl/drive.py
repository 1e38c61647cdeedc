"""The drive between a law's torque and the link: actuator, flexible joints, and the layout of their state.

:class:`Actuator` (the torque loop, delays, the armature, the torque–speed limit) and
:class:`Flexibility` (Spong's flexible joint, with an optional backlash) describe the hardware;
:class:`DriveLayout` says where each part keeps its state in the plant's drive state, which
:class:`~sensorless_ctrl.plant.Plant` steps (on either engine, in the compiled plant part too).

The drive's state is, in this order: its continuous part, integrated by the plant's RK4 with q
and v (the lag's τ_a, the second-order loop's (τ_a, τ̇_a), the flexible joint's deflection and
motor speed (δ, θ̇), LuGre's bristle deflection z), the command delay line, the measurement
delay line, then the drive's parameters (constants: carried along unchanged, like the link
inertias, so that one compiled plant part serves every value of them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["Actuator", "DriveLayout", "Flexibility"]


def _values(name: str, value: Any, allowed: str, ok: Any) -> None:
    try:
        values = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise InvalidParameterError(name, value, allowed) from None
    if values.ndim != 1 or not np.all(np.isfinite(values)) or not np.all(ok(values)):
        raise InvalidParameterError(name, value, allowed)


def _per_joint(prefix: str, obj: Any, name: str, nv: int) -> np.ndarray:
    value = getattr(obj, name)
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (nv,)).copy()
    except ValueError:
        raise InvalidParameterError(f"{prefix}.{name}", value, f"one value or {nv} (one per joint)") from None


# -------------------------------------------------------------------- actuator
@dataclass(frozen=True)
class Actuator:
    """The drive between the torque a law commands and the torque at the link, per joint.

    Every part is off by default (an ideal torque source); each one enabled changes the plant:

    - ``armature_kgm2``: the rotor's inertia through the gear (N² J_m), added to the joint's
      diagonal of M (Pinocchio's ``model.armature``); with a flexible joint it is the motor's
      inertia instead (:class:`Flexibility`);
    - ``delay_samples``: the command computed at sample k is applied from sample k + d (a
      transport delay of whole samples);
    - ``computation_delay``: a further fraction f of a sample: the command of sample k is applied
      from t_k + (d + f) Ts (f Ts a whole number of plant steps);
    - ``time_constant_s``: the torque (current) loop as a first-order lag, T_a τ̇_a = τ_c − τ_a,
      its state τ_a integrated by the plant's RK4 with q and v (0 on a joint: no lag there);
    - ``bandwidth_hz`` with ``damping``: the loop as a second-order one instead, τ̈_a + 2ζω τ̇_a +
      ω² τ_a = ω² τ_c with ω = 2π × bandwidth (0 on a joint: none there; a joint has one loop);
    - ``peak_torque_nm`` with ``no_load_speed_rad_s``: the motor's torque–speed limit, the torque
      clipped at ±τ_peak (1 − |ω| / ω_0)⁺, ω the link's speed (the motor's, through the gear, on
      a flexible joint), on top of the effort saturation.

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
        computation_delay: f, a fraction of a sample in [0, 1).
    """

    armature_kgm2: tuple[float, ...] | float = 0.0
    time_constant_s: tuple[float, ...] | float = 0.0
    delay_samples: int = 0
    peak_torque_nm: tuple[float, ...] | float | None = None
    no_load_speed_rad_s: tuple[float, ...] | float | None = None
    bandwidth_hz: tuple[float, ...] | float = 0.0
    damping: tuple[float, ...] | float = 0.7
    computation_delay: float = 0.0

    def __post_init__(self) -> None:
        _values("actuator.damping", self.damping, "finite values > 0", lambda x: x > 0)
        for name in ("armature_kgm2", "time_constant_s", "bandwidth_hz"):
            _values(f"actuator.{name}", getattr(self, name), "finite values >= 0", lambda x: x >= 0)
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 0:
            raise InvalidParameterError("actuator.delay_samples", d, "a whole number of samples >= 0")
        f = self.computation_delay
        if isinstance(f, bool) or not isinstance(f, int | float | np.floating | np.integer) or not 0 <= f < 1:
            raise InvalidParameterError("actuator.computation_delay", f, "a fraction of a sample in [0, 1)")
        if (self.peak_torque_nm is None) != (self.no_load_speed_rad_s is None):
            raise InvalidParameterError(
                "actuator.no_load_speed_rad_s", self.no_load_speed_rad_s, "given with peak_torque_nm (both, or neither)"
            )
        for name in ("peak_torque_nm", "no_load_speed_rad_s"):
            if getattr(self, name) is not None:
                _values(f"actuator.{name}", getattr(self, name), "finite values > 0", lambda x: x > 0)

    def per_joint(self, name: str, nv: int) -> np.ndarray:
        """The parameter ``name`` as an array of size nv."""
        return _per_joint("actuator", self, name, nv)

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

    @property
    def has_dynamics(self) -> bool:
        """Whether the plant must step it (a loop, a delay or a torque–speed limit), not only change M."""
        lag = np.any(np.asarray(self.time_constant_s, dtype=float) > 0)
        second = np.any(np.asarray(self.bandwidth_hz, dtype=float) > 0)
        delays = self.delay_samples > 0 or self.computation_delay > 0
        return bool(lag or second or delays or self.peak_torque_nm is not None)


# ----------------------------------------------------------------- flexibility
@dataclass(frozen=True)
class Flexibility:
    """Spong's flexible joint: the motor and the link coupled by a spring and a damper, per joint.

        M(q) q̈ + C(q, q̇) q̇ + g(q) + τd + τf(q̇) = τ_s
        B θ̈ + τ_s = τ_m,     τ_s = K φ(θ − q) + D (θ̇ − q̇)

    θ is the motor's angle through the gear (in the link's units), B = N² J_m the motor's
    inertia through the gear, τ_m the torque loop's output, φ the spring's characteristic:
    φ(δ) = δ, or with a backlash of half-width b the dead zone φ(δ) = δ − clip(δ, −b, b)
    (the damper acts throughout). The state is the deflection δ = θ − q and the motor's speed θ̇
    (so that it is the same on a continuous joint); it starts holding the arm at rest at q0:
    K φ(δ0) = g(q0), θ̇ = 0.

    A joint of infinite stiffness is rigid: its motor drives the link directly and its inertia
    is then an armature on M's diagonal (for a wrist whose link inertia is so small that a
    spring on it would be too fast for the plant's step: RK4 needs h √(K / m) below about 2.8,
    m the smallest of the link's and the motor's inertia).

    Attributes:
        stiffness_nm_rad: K per joint [N·m/rad], > 0 (``inf``: a rigid joint).
        motor_inertia_kgm2: B per joint [kg·m²], > 0.
        damping_nms_rad: D per joint [N·m·s/rad], >= 0.
        backlash_rad: b per joint [rad], >= 0 (0: none).
    """

    stiffness_nm_rad: tuple[float, ...] | float
    motor_inertia_kgm2: tuple[float, ...] | float
    damping_nms_rad: tuple[float, ...] | float = 0.0
    backlash_rad: tuple[float, ...] | float = 0.0

    def __post_init__(self) -> None:
        _values(
            "flexibility.stiffness_nm_rad", np.nan_to_num(np.asarray(self.stiffness_nm_rad, dtype=float), posinf=1.0),
            "values > 0 (inf: a rigid joint)", lambda x: x > 0,
        )  # fmt: skip
        _values("flexibility.motor_inertia_kgm2", self.motor_inertia_kgm2, "finite values > 0", lambda x: x > 0)
        for name in ("damping_nms_rad", "backlash_rad"):
            _values(f"flexibility.{name}", getattr(self, name), "finite values >= 0", lambda x: x >= 0)

    def per_joint(self, name: str, nv: int) -> np.ndarray:
        """The parameter ``name`` as an array of size nv."""
        return _per_joint("flexibility", self, name, nv)

    def check(self, nv: int) -> None:
        """Raise if a per-joint parameter does not fit ``nv`` joints."""
        for name in ("stiffness_nm_rad", "motor_inertia_kgm2", "damping_nms_rad", "backlash_rad"):
            self.per_joint(name, nv)

    def rigid(self, nv: int) -> np.ndarray:
        """Whether each joint is rigid (an infinite stiffness)."""
        out: np.ndarray = np.isinf(self.per_joint("stiffness_nm_rad", nv))
        return out

    def deflection_at_rest(self, torque: np.ndarray) -> np.ndarray:
        """δ with K φ(δ) = ``torque`` (the spring holding it), per joint (0 on a rigid one)."""
        nv = len(torque)
        K, b = self.per_joint("stiffness_nm_rad", nv), self.per_joint("backlash_rad", nv)
        out: np.ndarray = np.where(self.rigid(nv), 0.0, torque / K + b * np.sign(torque))
        return out


# ---------------------------------------------------------------------- layout
@dataclass(frozen=True)
class DriveLayout:
    """Where each part of a plant's drive keeps its state and its parameters (see the module's docstring).

    Offsets are into the drive state; a size of 0 means the part is off. ``params`` maps a
    parameter's name to its offset (each is nv long). The structure (which parts, which joints,
    how many samples of delay) is what a compiled plant part is built for; the parameters are
    inputs.

    Attributes:
        nv: The joints.
        nq: The configuration's size (the measurement line holds configurations).
        lag_mask: 1.0 on the joints with a first-order loop (None: no joint has one).
        second_mask: 1.0 on the joints with a second-order loop (None: none).
        limit: Whether there is a torque–speed limit.
        flexible: 1.0 on the flexible joints (None: all are rigid).
        backlash: Whether the flexible joints have a backlash.
        lugre: Whether friction is LuGre's (its bristle state).
        delay: d, whole samples of transport delay.
        fraction: f, the computation delay's fraction of a sample.
        measurement_delay: Whole samples of delay of the position measurement.
    """

    nv: int
    nq: int
    lag_mask: tuple[float, ...] | None
    second_mask: tuple[float, ...] | None
    limit: bool
    flexible: tuple[float, ...] | None
    backlash: bool
    lugre: bool
    delay: int
    fraction: float
    measurement_delay: int

    @property
    def line_length(self) -> int:
        """The commands the delay line holds: d, and one more with a computation delay."""
        return self.delay + (1 if self.fraction > 0 else 0)

    @property
    def parts(self) -> list[tuple[str, int]]:
        """The continuous parts, then the lines, in the order of the state: (name, size)."""
        nv = self.nv
        out = [
            ("lag", nv if self.lag_mask is not None else 0),
            ("second", 2 * nv if self.second_mask is not None else 0),
            ("flex", 2 * nv if self.flexible is not None else 0),
            ("lugre", nv if self.lugre else 0),
            ("line", self.line_length * nv),
            ("mline", self.measurement_delay * self.nq),
        ]
        return [(name, n) for name, n in out]

    @property
    def param_names(self) -> list[str]:
        """The parameters the drive reads, each nv long, in the order of the state."""
        names = []
        if self.lag_mask is not None:
            names.append("lag_rate")
        if self.second_mask is not None:
            names += ["w2", "damp2"]
        if self.limit:
            names += ["peak", "speed"]
        if self.flexible is not None:
            names += ["stiffness", "damping", "inv_motor"]
            if self.backlash:
                names.append("backlash")
        return names

    def offsets(self) -> dict[str, tuple[int, int]]:
        """(start, end) of each part and parameter in the drive state, and of "continuous", "params", "all"."""
        out: dict[str, tuple[int, int]] = {}
        row = 0
        for name, n in self.parts:
            out[name] = (row, row + n)
            row += n
            if name == "lugre":
                out["continuous"] = (0, row)
        start = row
        for name in self.param_names:
            out[f"p.{name}"] = (row, row + self.nv)
            row += self.nv
        out["params"] = (start, row)
        out["all"] = (0, row)
        return out

    @property
    def size(self) -> int:
        """The drive state's size."""
        return self.offsets()["all"][1]

    def steps_before(self, m: int) -> int:
        """The plant steps of a sample (of ``m``) before the computation delay's end: f m, a whole number.

        Raises:
            InvalidParameterError: f m is not a whole number of steps.
        """
        if self.fraction == 0:
            return 0
        n = round(self.fraction * m)
        if abs(n - self.fraction * m) > 1e-9 * m or n == 0:
            allowed = ", ".join(f"{i}/{m}" for i in range(1, min(m, 4))) + (", ..." if m > 4 else "")
            raise InvalidParameterError(
                "actuator.computation_delay",
                self.fraction,
                f"a whole number of plant steps: a multiple of h_s / Ts_s = 1/{m} ({allowed})",
            )
        return n

    def signature(self) -> dict[str, Any]:
        """The structure, for a compiled plant part's key (the parameters are inputs)."""
        return {
            "lag_mask": self.lag_mask,
            "second_mask": self.second_mask,
            "limit": self.limit,
            "flexible": self.flexible,
            "backlash": self.backlash,
            "lugre": self.lugre,
            "delay": self.delay,
            "fraction": self.fraction,
            "measurement_delay": self.measurement_delay,
        }
