"""A scenario's super-twisting design: the bound over its uncertainty, gains from it, margins, chattering.

:func:`design_scenario` reads from a :class:`~sensorless_ctrl.scenario.Scenario` what the
bound needs: the laws' model (M̂, τ̂), the plant's at mass factors 1, the reference (sampled
every ``dt_s``), the box (link-mass factors within ±``mass_spread``, at least the scenario's
own and by default the paper's ±10 %; the payload from 0 to the profile's maximum; the
disturbance's bound and slope), and the drive (for the chattering).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.design import DEFAULT_DT_S, DEFAULT_MARGIN, DEFAULT_MASS_SPREAD, DEFAULT_SAFETY
from sensorless_ctrl.design.bound import (
    PerturbationBound,
    Uncertainty,
    bound_along,
    disturbance_rates,
)
from sensorless_ctrl.design.chattering import DriveModel, Prediction, predict
from sensorless_ctrl.design.conditions import CONDITIONS, StaGains, design_gains, margins
from sensorless_ctrl.errors import InvalidParameterError, ScenarioError
from sensorless_ctrl.scenario import BuiltScenario, Scenario

#: The slope [rad/s³] a joint's gains are designed for when nothing perturbs it (its bound is 0).
C_FLOOR = 1e-3
#: The smallest designed L [rad/s²]: Table 2's smallest, for a joint whose reference and perturbation
#: ask for less (a joint at rest: its differentiator must still follow the reaching phase).
L_FLOOR = 5.0

__all__ = ["C_FLOOR", "L_FLOOR", "Design", "design_scenario", "drive_model", "uncertainty_of"]


@dataclass(frozen=True)
class Design:
    """A scenario's super-twisting design.

    Attributes:
        scenario: The scenario designed for.
        bound: The perturbation's bound.
        designed: The designed a, b.
        designed_L: The designed differentiator L per joint [rad/s²].
        c: The surface slope (the scenario's).
        given: The scenario's own a, b (and L when its observer has one), per joint.
        margin: The margin asked for.
        margins_given: Per condition, the scenario's gains' margin per joint.
        margins_designed: Likewise for the designed gains.
        chattering_given: The predicted oscillation per joint with the scenario's gains on its drive.
        chattering_designed: Likewise with the designed gains.
        drive: The drive the prediction uses.
        acceleration: The bound on |q̈| per joint the L is designed from: max |q̈d| plus the continuous part
            of ρ's bound (:attr:`~sensorless_ctrl.design.bound.PerturbationBound.smooth_max`) [rad/s²].
    """

    scenario: Scenario
    bound: PerturbationBound
    designed: StaGains
    designed_L: np.ndarray
    c: np.ndarray
    given: dict[str, np.ndarray]
    margin: float
    margins_given: dict[str, np.ndarray]
    margins_designed: dict[str, np.ndarray]
    chattering_given: list[Prediction]
    chattering_designed: list[Prediction]
    drive: DriveModel
    acceleration: np.ndarray

    def designed_overrides(self) -> dict[str, Any]:
        """The scenario's changes that give it the designed gains."""
        out: dict[str, Any] = {
            "controller.params.a": [round(float(x), 6) for x in self.designed.a],
            "controller.params.b": [round(float(x), 6) for x in self.designed.b],
        }
        if "L" in self.given:
            out["observer.params.L"] = [round(float(x), 3) for x in self.designed_L]
        return out

    def designed_scenario(self) -> Scenario:
        """The scenario with the designed gains."""
        return self.scenario.with_overrides(self.designed_overrides())

    def describe(self) -> dict[str, Any]:
        """As JSON: everything :meth:`table` prints, and the bound's method and box."""
        return {
            "scenario": self.scenario.spec.name,
            "source": self.scenario.source,
            "margin": self.margin,
            "bound": self.bound.describe(),
            "conditions": list(CONDITIONS),
            "designed": {
                "a": self.designed.a.tolist(),
                "b": self.designed.b.tolist(),
                "L": self.designed_L.tolist(),
                "margins": {k: v.tolist() for k, v in self.margins_designed.items()},
                "chattering": [p.describe() for p in self.chattering_designed],
            },
            "given": {
                **{k: v.tolist() for k, v in self.given.items()},
                "margins": {k: v.tolist() for k, v in self.margins_given.items()},
                "chattering": [p.describe() for p in self.chattering_given],
            },
            "c": self.c.tolist(),
            "acceleration_bound_rad_s2": self.acceleration.tolist(),
            "drive": {
                "Ts_s": self.drive.Ts_s,
                "time_constant_s": self.drive.time_constant_s,
                "bandwidth_hz": self.drive.bandwidth_hz,
                "damping": self.drive.damping,
                "delay_samples": self.drive.delay_samples,
                "computation_delay": self.drive.computation_delay,
            },
        }

    def table(self) -> str:
        """Per joint: the bound, the designed and the scenario's gains, their margins, the predicted chattering."""
        head = (
            f"{'joint':>5} {'|rho| max':>10} {'|rho_dot| max':>13} {'jump':>8} "
            f"{'a':>8} {'b':>9} {'L':>8} {'a (scen)':>9} {'b (scen)':>9} {'margin MO':>10} {'margin L':>9} "
            f"{'chatter e':>10} {'f':>7}"
        )
        units = (
            f"{'':>5} {'rad/s2':>10} {'rad/s3':>13} {'rad/s2':>8} {'':>8} {'rad/s3':>9} {'rad/s2':>8} "
            f"{'':>9} {'rad/s3':>9} {'(scen)':>10} {'(scen)':>9} {'rad':>10} {'Hz':>7}"
        )
        lines = [head, units, "-" * len(head)]
        b = self.bound
        for j in range(len(self.c)):
            p = self.chattering_given[j]
            lines.append(
                f"{j + 1:>5} {b.rho_max[j]:>10.3g} {b.rate_max[j]:>13.3g} {b.jump_max[j]:>8.3g} "
                f"{self.designed.a[j]:>8.3g} {self.designed.b[j]:>9.3g} {self.designed_L[j]:>8.3g} "
                f"{self.given['a'][j]:>9.3g} {self.given['b'][j]:>9.3g} "
                f"{self.margins_given['moreno_osorio'][j]:>10.3g} {self.margins_given['levant'][j]:>9.3g} "
                f"{p.error_amplitude_rad:>10.2g} {p.frequency_hz:>7.3g}"
            )
        return "\n".join(lines)


def _per_joint(value: Any, nv: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=float), (nv,)).copy()


def drive_model(scenario: Scenario, nv: int) -> list[DriveModel]:
    """Per joint, the :class:`DriveModel` of the scenario's ``[plant.actuator]`` (an ideal one when it is off)."""
    spec = scenario.spec
    act = spec.plant.actuator
    if not act.enabled:
        return [DriveModel(spec.Ts_s)] * nv
    T = _per_joint(act.time_constant_s, nv)
    bw = _per_joint(act.bandwidth_hz, nv)
    zeta = _per_joint(act.damping, nv)
    return [
        DriveModel(spec.Ts_s, float(T[j]), float(bw[j]), float(zeta[j]), int(act.delay_samples), act.computation_delay)
        for j in range(nv)
    ]


def uncertainty_of(scenario: Scenario, built: BuiltScenario, mass_spread: float | None = None) -> Uncertainty:
    """The box of ``scenario``: masses, payload, disturbance.

    ±``mass_spread`` on the masses (default: the paper's ±10 %, or the scenario's own factors'
    spread if wider), the payload from 0 to its maximum, the disturbance's bound, slope and jumps.
    """
    plant = built.plant
    nv = built.robot.nv
    own = float(np.max(np.abs(_per_joint(scenario.spec.plant.mass_factors, nv) - 1.0)))
    if mass_spread is None:
        mass_spread = max(DEFAULT_MASS_SPREAD, own)
    elif mass_spread < own - 1e-12:
        raise InvalidParameterError(
            "mass_spread",
            mass_spread,
            f">= {own:g}, the spread of the scenario's own plant.mass_factors (the box must hold its plant)",
        )
    D, Dr, jumps, smooth = disturbance_rates(plant.disturbance, nv)
    pay = plant.payload
    jumps = tuple(sorted({*jumps, *[t for t in pay.times_s[1:]]}))
    return Uncertainty(float(mass_spread), float(pay.max_kg), D, Dr, jumps, smooth, float(pay.masses_kg[0]))


def _given(scenario: Scenario, built: BuiltScenario) -> dict[str, np.ndarray]:
    ctrl = built.controller
    if not all(hasattr(ctrl, k) for k in ("a", "b", "c")):
        raise ScenarioError(
            f"controller {scenario.spec.controller.name!r} is not super-twisting: the design is for its gains a, b, c",
            key="controller.name",
            value=scenario.spec.controller.name,
            allowed="super_twisting (or a law with per-joint a, b, c)",
        )
    out = {k: np.asarray(getattr(ctrl, k), dtype=float) for k in ("a", "b", "c")}
    if hasattr(built.observer, "L"):
        out["L"] = np.asarray(built.observer.L, dtype=float)
    return out


def design_scenario(
    scenario: Scenario,
    *,
    margin: float = DEFAULT_MARGIN,
    mass_spread: float | None = None,
    safety: float = DEFAULT_SAFETY,
    dt_s: float = DEFAULT_DT_S,
    built: BuiltScenario | None = None,
) -> Design:
    """The super-twisting design of ``scenario``.

    Args:
        scenario: A scenario whose controller is super-twisting.
        margin: The factor on the bound the designed gains meet Moreno–Osorio's condition with (> 0).
        mass_spread: The link masses' uncertainty r (default: :func:`uncertainty_of`'s).
        safety: The factor on the sampled maximum of the bound (>= 1).
        dt_s: The reference's sampling [s].
        built: The scenario's parts, if already built.
    """
    if not (np.isfinite(dt_s) and 0 < dt_s <= scenario.spec.duration_s / 2):
        raise InvalidParameterError("dt_s", dt_s, f"a step in (0, {scenario.spec.duration_s / 2:g}] s")
    if not (np.isfinite(margin) and margin > 0):
        raise InvalidParameterError("margin", margin, "a factor > 0")
    built = scenario.build() if built is None else built
    given = _given(scenario, built)
    laws = built.controller.robot
    robot = built.robot
    base = robot.with_payload(0.0)
    base = base.with_armature(np.asarray(built.plant.robot.model.armature, dtype=float))
    unc = uncertainty_of(scenario, built, mass_spread)
    t = np.arange(0.0, scenario.spec.duration_s + 0.5 * dt_s, dt_s)
    ref = built.reference.sample(t)
    bound = bound_along(laws, base, t, ref.q, ref.v, ref.a, unc, safety)
    # A joint nothing perturbs (C = 0) meets the conditions with any gains: it gets those of C_FLOOR.
    designed = design_gains(np.maximum(bound.rate_max, C_FLOOR), margin)
    c = given["c"]
    gmin, gmax = bound.gain_range
    # On the manifold q̈ = q̈d; ρ shows in q̈ until the integral term w has picked it up: from the start
    # its continuous part, at a jump the jump. L follows the first exactly; a jump it does not follow (the
    # differentiator re-converges in finite time after it), since L costs accuracy under noise as √(L ε) at
    # every instant: with the whole of ρ's bound in L, 3 of 12 runs of the gentle circle left their band.
    acc = np.abs(ref.a).max(axis=0) + bound.smooth_max
    designed_L = np.maximum(acc, L_FLOOR)
    drives = drive_model(scenario, robot.nv)
    data = laws.model.createData()
    M = pin.crba(laws.model, data, ref.q[len(t) // 2])
    inertia = np.diag(M).copy()
    gain = 0.5 * (gmin + gmax)

    def chatter(a: np.ndarray, b: np.ndarray) -> list[Prediction]:
        return [predict(a[j], b[j], c[j], drives[j], float(gain[j]), float(inertia[j])) for j in range(robot.nv)]

    return Design(
        scenario=scenario,
        bound=bound,
        designed=designed,
        designed_L=designed_L,
        c=c,
        given=given,
        margin=float(margin),
        margins_given=margins(given["a"], given["b"], bound.rate_max, gmin, gmax),
        margins_designed=margins(designed.a, designed.b, bound.rate_max, gmin, gmax),
        chattering_given=chatter(given["a"], given["b"]),
        chattering_designed=chatter(designed.a, designed.b),
        drive=drives[0],
        acceleration=acc,
    )
