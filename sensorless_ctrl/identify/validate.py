"""Identification in simulation: recording an excitation on a scenario's plant, and the closed-loop check.

:func:`record_excitation` tracks an excitation trajectory on a scenario's plant (its masses,
friction, drive and position noise) and returns the run, whose measured positions ``y`` and torques
``tau`` are what :func:`~sensorless_ctrl.identify.identify` reads (``result.npz``).

:func:`closed_loop` runs a scenario's laws on the CAD, the identified and the plant's exact model.

The plant is the scenario's in every run (its perturbed masses, friction and drive); only the
model the observer and the controller compute with changes (``[robot] model``):

* **CAD**: the robot's description, as the scenario has it;
* **identified**: the identified URDF and armature;
* **exact**: the plant's own model (its link masses and armature), written as a URDF beside the
  identified one, the best any identification can do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.identify.core import urdf_of, write_urdf

__all__ = ["closed_loop", "record_excitation", "validation_table"]


def record_excitation(scenario: Any, excitation: Any, Ts_s: float = 1e-3, h_s: float = 2.5e-4, seed: int = 0) -> Any:
    """Track ``excitation`` on ``scenario``'s plant; the run (a :class:`~sensorless_ctrl.result.SimulationResult`).

    The loop is computed torque on the scenario's laws' model with a velocity sensor (the scenario's
    ``[plant.velocity_sensor]``): it only has to move the arm along the trajectory; the
    identification reads the measured positions and the torques alone.

    Args:
        scenario: A :class:`~sensorless_ctrl.scenario.Scenario` (its plant is recorded).
        excitation: An :class:`~sensorless_ctrl.identify.excitation.Excitation` of the same robot.
        Ts_s: The loop's (and the log's) sample time [s].
        h_s: The plant's RK4 step [s].
        seed: Seed of the measurement noise.
    """
    from sensorless_ctrl.controllers import CONTROLLERS
    from sensorless_ctrl.observers import OBSERVERS
    from sensorless_ctrl.simulate import simulate

    built = scenario.build()
    law_robot = built.controller.model
    observer = OBSERVERS.get("velocity_sensor")(law_robot, Ts_s)
    controller = CONTROLLERS.get("computed_torque")(law_robot, Ts_s)
    reference = excitation.reference()
    return simulate(built.plant, observer, controller, reference, excitation.duration_s, h_s=h_s, Ts_s=Ts_s, seed=seed)


def closed_loop(scenario: Any, identified_urdf: str | Path, armature_kgm2: list[float]) -> dict[str, np.ndarray]:
    """Per model (``"CAD"``, ``"identified"``, ``"exact"``): the run's IAE per joint [rad·s].

    Args:
        scenario: A :class:`~sensorless_ctrl.scenario.Scenario` of the identified robot.
        identified_urdf: The identified URDF (:meth:`~sensorless_ctrl.identify.core.Identification.write`).
        armature_kgm2: The identified armature per joint.
    """
    built = scenario.build()
    robot, plant = built.robot, built.plant
    exact = Path(identified_urdf).with_name("plant_model.urdf")
    write_urdf(urdf_of(robot), robot, plant.robot, exact)
    plant_armature = np.asarray(plant.robot.model.armature, dtype=float).tolist()
    variants = {
        "CAD": {},
        "identified": {"robot.model": str(Path(identified_urdf).resolve()), "robot.model_armature_kgm2": armature_kgm2},
        "exact": {"robot.model": str(exact.resolve()), "robot.model_armature_kgm2": plant_armature},
    }
    out = {}
    for name, over in variants.items():
        run = scenario.with_overrides(over) if over else scenario
        out[name] = np.asarray(run.metrics_of(run.run()).iae, dtype=float)
    return out


def validation_table(iae: dict[str, np.ndarray]) -> str:
    """The IAE per joint of each model side by side, and the identified model's against the exact one's."""
    n = len(next(iter(iae.values())))
    lines = [
        "| model | " + " | ".join(f"J{j + 1}" for j in range(n)) + " |",
        "|---|" + "---|" * n,
    ]
    for name, values in iae.items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.4g}" for v in values) + " |")
    if "identified" in iae and "exact" in iae:
        ratio = iae["identified"] / iae["exact"]
        lines.append("| identified / exact | " + " | ".join(f"{r:.3f}" for r in ratio) + " |")
    return "IAE [rad·s] of the scenario's run with its laws on each model:\n\n" + "\n".join(lines)
