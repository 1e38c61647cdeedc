"""The study's configuration and its draws: how big it is, and the conditions each stage runs at.

:class:`StudyConfig` sizes every stage (the full study, or :meth:`StudyConfig.reduced`, the one
of ``reproduce --quick``); :func:`draw_conditions` draws seeded conditions (Latin-hypercube
style) over ranges, :func:`overrides` turns one into scenario changes, :func:`pairs` the two
controllers' cases of a condition.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sensorless_ctrl.stats import latin_hypercube
from sensorless_ctrl.study.paper import DO, PATHS, STA
from sensorless_ctrl.study.runner import base_scenario, case

__all__ = [
    "StudyConfig",
    "draw_conditions",
    "noise_of",
    "nominal_condition",
    "overrides",
    "pairs",
]


@dataclass(frozen=True)
class StudyConfig:
    """Sizes of the study.

    Attributes:
        quick: The reduced study (fewer runs; failure runs shortened).
        n_monte_carlo: Conditions per path in the Monte Carlo at the identified conditions.
        n_prior: Conditions per path in the Monte Carlo over the broad prior.
        n_region: Conditions per path and noise bound in the map of where the claims hold.
        n_sensitivity: Conditions per path and level in the offset-scale scan.
        duration_s: Duration of every run but the failure analysis [s].
        failure_duration_s: Duration of the failure-analysis runs [s].
        id_noise: Noise bounds of the identification grid [rad] (0 allowed).
        id_scales: Offset scales of the identification grid (times the calibrated offsets).
        id_seeds: Noise seeds per cell of the identification grid.
        prior_noise: The broad prior's noise range [rad] (log-uniform).
        region_noise: Noise bounds of the map of where the claims hold [rad].
        region_bands: Convergence bands of that map [rad].
        offset_scales: Levels of the offset-scale scan (times the identified scale).
        n_spread: Perturbed starts (1e-15 rad apart) for the numerical spread of the figures.
        map_noise: Noise bounds of the failure analysis' stability map [rad].
        map_L_factors: Factors on Table 2's L of the stability map.
        n_actuator: Conditions per path and cell of the actuator maps.
        actuator_bandwidths_hz: The drive map's torque-loop bandwidths [Hz] (0: the ideal source).
        actuator_delays: The drive map's transport delays [samples].
        flex_stiffness_nm_rad: The stiffness map's joint stiffnesses [N·m/rad] (inf: rigid).
        actuator_cells: ``"grid"``: every bandwidth with every delay; ``"extremes"``: the ideal
            source without delay and the slowest loop with the longest delay only.
        seed: Seed of every draw.
    """

    quick: bool = False
    n_monte_carlo: int = 100
    n_prior: int = 50
    n_region: int = 25
    n_sensitivity: int = 25
    duration_s: float = 10.0
    failure_duration_s: float = 6.0
    id_noise: tuple[float, ...] = (0.0, 1e-7, 3e-7, 1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4)
    id_scales: tuple[float, ...] = (0.3, 1.0, 3.0, 10.0, 30.0)
    id_seeds: int = 3
    prior_noise: tuple[float, float] = (1e-6, 3e-4)
    region_noise: tuple[float, ...] = (0.0, 1e-6, 1e-5, 3e-5, 1e-4, 3e-4)
    region_bands: tuple[float, ...] = (5e-4, 1e-3, 2e-3, 3e-3, 5e-3, 7e-3, 1e-2)
    offset_scales: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
    n_spread: int = 3
    map_noise: tuple[float, ...] = (0.0, 1e-5, 3e-5, 1e-4)
    map_L_factors: tuple[float, ...] = (1.0, 4.0, 20.0, 100.0)
    n_actuator: int = 6
    actuator_bandwidths_hz: tuple[float, ...] = (0.0, 2000.0, 500.0, 200.0, 50.0)
    actuator_delays: tuple[int, ...] = (0, 1, 3)
    flex_stiffness_nm_rad: tuple[float, ...] = (float("inf"), 1e5, 3e4, 1e4, 3e3)
    actuator_cells: str = "grid"
    seed: int = 2025

    @classmethod
    def reduced(cls) -> StudyConfig:
        """The ``--quick`` study (and the benchmark's): the same stages with fewer runs."""
        return cls(
            quick=True,
            n_monte_carlo=24,
            n_prior=12,
            n_region=6,
            n_sensitivity=6,
            failure_duration_s=4.0,
            id_noise=(0.0, 1e-6, 1e-5, 3e-5, 1e-4, 3e-4),
            id_seeds=2,
            region_noise=(0.0, 1e-5, 3e-5, 1e-4),
            offset_scales=(0.5, 2.0),
            n_spread=2,
            map_noise=(0.0, 1e-4),
            map_L_factors=(1.0, 20.0),
            n_actuator=5,
            actuator_bandwidths_hz=(0.0, 500.0, 50.0),
            actuator_delays=(0, 2),
            flex_stiffness_nm_rad=(float("inf"), 1e4),
        )

    def with_conditions(self, n: int) -> StudyConfig:
        """The same study with ``n`` Monte Carlo conditions per path, the other samples in proportion.

        The broad prior gets n/2 conditions, the region map and the offset scan n/4 per level, the
        actuator maps n/16 per cell (below 8, only the drive map's extremes: the ideal source without
        delay and the slowest loop with the longest delay; no stiffness map), and the identification
        min(its seeds, n/8) seeds per cell (each at least 1).
        """
        from sensorless_ctrl.errors import InvalidParameterError

        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InvalidParameterError("conditions", n, "a whole number >= 1")
        small = n < 8  # the drive map keeps its extremes: the ideal and the slowest loop with the longest delay
        maps: dict[str, Any] = {}
        if small:
            slowest = [b for b in self.actuator_bandwidths_hz if b > 0]
            maps = {
                "actuator_bandwidths_hz": (0.0, *([min(slowest)] if slowest else [])),
                "actuator_delays": tuple(sorted({0, max(self.actuator_delays)})),
                "actuator_cells": "extremes",
                "flex_stiffness_nm_rad": (),
            }
        return replace(
            self,
            **maps,
            n_monte_carlo=n,
            n_prior=max(1, n // 2),
            n_region=max(1, n // 4),
            n_sensitivity=max(1, n // 4),
            n_actuator=max(1, n // 16),
            id_seeds=min(self.id_seeds, max(1, n // 8)),
        )

    def validated(self) -> StudyConfig:
        """Itself, if its sizes make a study; raises InvalidParameterError naming the first bad field."""
        from sensorless_ctrl.errors import InvalidParameterError

        for name in ("n_monte_carlo", "n_prior", "n_region", "n_sensitivity", "id_seeds", "n_actuator"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise InvalidParameterError(name, value, "an integer >= 1")
        for name in ("duration_s", "failure_duration_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise InvalidParameterError(name, value, "a duration > 0 s")
        if len(self.id_noise) < 2 or len(self.id_scales) < 2 or min(self.id_scales) <= 0 or min(self.id_noise) < 0:
            raise InvalidParameterError(
                "id_noise / id_scales", (self.id_noise, self.id_scales), "at least two levels each, scales > 0"
            )
        bws, delays, ks = self.actuator_bandwidths_hz, self.actuator_delays, self.flex_stiffness_nm_rad
        if 0.0 not in bws or 0 not in delays or any(not (np.isfinite(b) and b >= 0) for b in bws):
            raise InvalidParameterError(
                "actuator_bandwidths_hz / actuator_delays", (bws, delays), "bandwidths >= 0 and delays with 0 in each"
            )
        if any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in delays):
            raise InvalidParameterError("actuator_delays", delays, "whole numbers of samples >= 0")
        if any(not k > 0 for k in ks):
            raise InvalidParameterError("flex_stiffness_nm_rad", ks, "stiffnesses > 0 (inf: rigid)")
        if self.actuator_cells not in ("grid", "extremes"):
            raise InvalidParameterError("actuator_cells", self.actuator_cells, '"grid" or "extremes"')
        return self


# ----------------------------------------------------------- conditions
def nominal_condition(seed: int) -> dict[str, Any]:
    """The scenario's own masses, offsets and disturbances, a payload step at 2 s, one seed."""
    return {
        "seed": int(seed),
        "mass_factors": np.broadcast_to(base_scenario("rose", DO).data["plant"]["mass_factors"], (5,)).tolist(),
        "offset_scale": 1.0,
        "disturbance_scale": 1.0,
        "payload_time_s": 2.0,
    }


def draw_conditions(
    config: StudyConfig,
    n: int,
    salt: int,
    noise_range: tuple[float, float] | None = None,
    scale_range: tuple[float, float] | None = None,
) -> list[dict[str, Any]]:
    """N seeded draws (Latin hypercube) of what the paper leaves open.

    Seeds; link-mass factors in [0.9, 1.1]; disturbance amplitudes 0–2 × the scenario's; payload
    step at 1–3 s; the offset scale log-uniform over ``scale_range`` (default 0.5–1.5 uniform) and
    the noise bound log-uniform over ``noise_range`` (default: the scenario's bound).
    """
    unit = latin_hypercube(n, 10, np.random.default_rng(config.seed + salt))
    seeds = np.random.SeedSequence(config.seed + salt).generate_state(n, dtype=np.uint32)
    out = []
    for i in range(n):
        cond: dict[str, Any] = {
            "seed": int(seeds[i]),
            "mass_factors": (0.9 + 0.2 * unit[i, :5]).tolist(),
            "offset_scale": float(0.5 + unit[i, 5]) if scale_range is None else _log_uniform(scale_range, unit[i, 5]),
            "disturbance_scale": float(2.0 * unit[i, 6]),
            "payload_time_s": float(1.0 + 2.0 * unit[i, 7]),
        }
        if noise_range is not None:
            cond["noise_amplitude"] = _log_uniform(noise_range, unit[i, 8])
        out.append(cond)
    return out


def _log_uniform(bounds: tuple[float, float], u: float) -> float:
    lo, hi = (float(b) for b in bounds)
    return float(lo * (hi / lo) ** u) if hi > lo else lo


def overrides(
    path: str, label: str, cond: dict[str, Any], calibration: dict[str, Any], duration_s: float
) -> dict[str, Any]:
    """The scenario changes of one condition: the offsets are kept inside the joint limits."""
    base = base_scenario(path, label)
    t1 = cond["payload_time_s"]
    offsets = np.asarray(calibration["offsets_rad"]) * cond["offset_scale"] + cond.get("offset_perturbation_rad", 0.0)
    if path == calibration["path"]:
        low, high = (np.asarray(b) for b in calibration["offset_bounds_rad"])
        offsets = np.clip(offsets, low, high)
    out: dict[str, Any] = {
        "duration_s": duration_s,
        "seed": int(cond["seed"]),
        "plant.mass_factors": list(cond["mass_factors"]),
        "initial.offset_rad": offsets.tolist(),
        "plant.payload.times_s": [0.0, t1, t1 + 4.0],
        "plant.disturbance": [
            {**term, "amplitude_nm": (np.asarray(term["amplitude_nm"]) * cond["disturbance_scale"]).tolist()}
            for term in base.data["plant"]["disturbance"]
        ],
    }
    if "noise_amplitude" in cond:
        out["plant.noise.amplitude"] = float(cond["noise_amplitude"])
    if "L_factor" in cond:
        from sensorless_ctrl.observers.levant import PAPER_TABLE2

        out["observer.params"] = {"L": (np.asarray(PAPER_TABLE2["L"]) * cond["L_factor"]).tolist()}
    if "gain_factor" in cond:
        from sensorless_ctrl.controllers.do_ctc import PAPER_DOCTC_GAINS

        out["controller.params"] = {
            k: (np.asarray(v) / cond["gain_factor"]).tolist() for k, v in PAPER_DOCTC_GAINS.items()
        }
    return out


def pairs(
    group: str,
    conds: list[dict[str, Any]],
    calibration: dict[str, Any],
    duration_s: float,
    paths: tuple[str, ...] = PATHS,
    plant: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Both controllers under each condition, on each path (``plant``: more scenario changes, an actuator's)."""
    cases = []
    for path in paths:
        for i, cond in enumerate(conds):
            for label in (STA, DO):
                over = {**overrides(path, label, cond, calibration, duration_s), **(plant or {})}
                cases.append(case(group, path, label, over, index=i, **cond))
    return cases


def noise_of(base_noise: float) -> Callable[[dict[str, Any]], float]:
    """The noise bound a run was made with (the scenario's unless its condition changed it)."""
    return lambda rec: float(rec["info"].get("noise_amplitude", base_noise))
