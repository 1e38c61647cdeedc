"""The reproduction study: calibrate and identify the paper's unstated conditions, then test its claims.

The paper (SPEC §8–9) does not state its initial state, disturbance amplitudes, noise level or
the units of its Table 4. The study treats them as unknowns:

1. **Calibration** (:mod:`.calibration`): the initial offsets are fitted to the paper's DO-CTC
   row under each reading of the units and of the start; the proposed scheme's row is predicted.
2. **Identification** (:mod:`.identification`): the position-noise bound and a scale on those
   offsets are fitted to the paper's per-joint ratios IAE_proposed / IAE_DO-CTC, which do not
   depend on the units; the units factor is then re-fitted on the DO-CTC row at the identified
   conditions and the proposed row predicted in absolute terms.
3. **Verdicts over conditions** (:mod:`.claims`): each claim on a Monte Carlo that draws the noise
   bound and the offset scale from the identified region (and, separately, from a broad prior),
   with the seeds, link masses (±10 %), disturbance amplitude and payload timing; a verdict is a
   fraction of conditions with a Wilson interval.
4. **Where the claims hold**: a map over noise bound × convergence band, each convergence claim as
   a curve against the band, and the summary sentence computed from the map.
5. **Numerical spread** of the reported figures under 1e-15 rad perturbations of the start, from
   which the report prints only the stable digits; **sensitivity** to the offset scale; **failure
   analysis** of DO-CTC on the differentiator.

Every number the report states is computed here and stored in the output folder. The runs go
through the batched compiled engine (:mod:`.runner`), 8 runs per rollout.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._workers import interruptible, signal_of, worker_count
from sensorless_ctrl.errors import Interrupted
from sensorless_ctrl.outputs import ResumableFolder, checkpoint, write_text_atomic
from sensorless_ctrl.progress import Progress, reporter
from sensorless_ctrl.study.calibration import HYPOTHESES, calibrate, predict
from sensorless_ctrl.study.claims import BAND_CLAIMS, MIN_TIMED_S, outcomes, verdict_of, verdicts
from sensorless_ctrl.study.identification import PAPER_RATIO, fit_identification, to_noise
from sensorless_ctrl.study.paper import CLAIMS, DO, DO_LEVANT, PAPER_TABLE4, PATHS, STA
from sensorless_ctrl.study.runner import BANDS_RAD, T_STEADY_S, Runner, base_scenario, case

__all__ = [
    "CLAIMS",
    "HYPOTHESES",
    "PAPER_TABLE4",
    "StudyConfig",
    "StudyResult",
    "base_scenario",
    "run_study",
    "verdict_of",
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
        )

    def with_conditions(self, n: int) -> StudyConfig:
        """The same study with ``n`` Monte Carlo conditions per path, the other samples in proportion.

        The broad prior gets n/2 conditions, the region map and the offset scan n/4 per level, and
        the identification min(its seeds, n/8) seeds per cell (each at least 1).
        """
        from sensorless_ctrl.errors import InvalidParameterError

        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InvalidParameterError("conditions", n, "a whole number >= 1")
        return replace(
            self,
            n_monte_carlo=n,
            n_prior=max(1, n // 2),
            n_region=max(1, n // 4),
            n_sensitivity=max(1, n // 4),
            id_seeds=min(self.id_seeds, max(1, n // 8)),
        )

    def validated(self) -> StudyConfig:
        """Itself, if its sizes make a study; raises InvalidParameterError naming the first bad field."""
        from sensorless_ctrl.errors import InvalidParameterError

        for name in ("n_monte_carlo", "n_prior", "n_region", "n_sensitivity", "id_seeds"):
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
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=10, seed=np.random.default_rng(config.seed + salt)).random(n)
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
) -> list[dict[str, Any]]:
    """Both controllers under each condition, on each path."""
    cases = []
    for path in paths:
        for i, cond in enumerate(conds):
            for label in (STA, DO):
                over = overrides(path, label, cond, calibration, duration_s)
                cases.append(case(group, path, label, over, index=i, **cond))
    return cases


def noise_of(base_noise: float) -> Callable[[dict[str, Any]], float]:
    """The noise bound a run was made with (the scenario's unless its condition changed it)."""
    return lambda rec: float(rec["info"].get("noise_amplitude", base_noise))


# -------------------------------------------------------- identification
def identify(runner: Runner, calibration: dict[str, Any], config: StudyConfig) -> dict[str, Any]:
    """The identification grid on the rose, the fit, and the conditions it identifies."""
    seeds = np.random.SeedSequence(config.seed + 31).generate_state(config.id_seeds, dtype=np.uint32)
    cases = []
    for noise in config.id_noise:
        for scale in config.id_scales:
            for s, seed in enumerate(seeds):
                cond = {**nominal_condition(int(seed)), "noise_amplitude": float(noise), "offset_scale": float(scale)}
                for label in (STA, DO):
                    over = overrides("rose", label, cond, calibration, config.duration_s)
                    cases.append(case("identification", "rose", label, over, seed_index=s, **cond))
    records = runner.run("identification", cases)
    shape = (len(config.id_noise), len(config.id_scales), config.id_seeds, 5)
    rows = {STA: np.full(shape, np.nan), DO: np.full(shape, np.nan)}
    failed = []
    for rec in records:
        info = rec["info"]
        i, k = config.id_noise.index(info["noise_amplitude"]), config.id_scales.index(info["offset_scale"])
        if rec["metrics"] is None:
            failed.append(
                {
                    "noise_rad": info["noise_amplitude"],
                    "offset_scale": info["offset_scale"],
                    "label": rec["label"],
                    "error": rec["error"],
                }
            )
            continue
        rows[rec["label"]][i, k, info["seed_index"]] = rec["metrics"]["iae"]
    if failed:
        for r in rows.values():  # a failed cell cannot be fitted: it gets an infinite loss
            r[np.isnan(r)] = np.inf
    ratios = rows[STA] / rows[DO]
    ratios[~np.isfinite(ratios)] = 1e6
    ident = fit_identification(config.id_noise, config.id_scales, ratios, rows)
    ident["failed_runs"] = failed
    fit = ident["fit"]["all"]
    axis = ident["log10_noise_axis"]
    ident["identified"] = {
        "noise_rad": to_noise(fit["log10_noise"], axis, config.id_noise),
        "offset_scale": float(10.0 ** fit["log10_scale"]),
        "noise_range_rad": [float(10.0**v) for v in fit["region_log10_noise"]],
        "noise_range_includes_zero": to_noise(fit["region_log10_noise"][0], axis, config.id_noise) == 0.0,
        "offset_scale_range": [float(10.0**v) for v in fit["region_log10_scale"]],
        "from": "the fit on all five joints",
    }
    return ident


def absolute_prediction(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """Both rows at the identified conditions; the units factor re-fitted on the DO-CTC row.

    The factor u minimises the squared log error of u × ours against the paper's DO-CTC row
    (u = 1 reads Table 4 in rad·s, 180/π in deg·s); the proposed row is then predicted as u × ours.
    """
    point = ident["identified"]
    seeds = np.random.SeedSequence(config.seed + 37).generate_state(config.id_seeds, dtype=np.uint32)
    cases = []
    for path in PATHS:
        for s, seed in enumerate(seeds):
            cond = {
                **nominal_condition(int(seed)),
                "noise_amplitude": point["noise_rad"],
                "offset_scale": point["offset_scale"],
            }
            for label in (STA, DO):
                over = overrides(path, label, cond, calibration, config.duration_s)
                cases.append(case("identified", path, label, over, seed_index=s, **cond))
    records = runner.run("identified", cases)
    out: dict[str, Any] = {"conditions": {"noise_rad": point["noise_rad"], "offset_scale": point["offset_scale"]}}
    for path in PATHS:
        rows: dict[str, dict[str, Any] | None] = {}
        bands = []
        for label in (STA, DO):
            recs = [r for r in records if r["path"] == path and r["label"] == label and r["metrics"]]
            if len(recs) < len(seeds):
                rows[label] = None
                continue
            iae = np.array([r["metrics"]["iae"] for r in recs])
            rows[label] = {
                "mean": iae.mean(axis=0).tolist(),
                "seed_spread": (iae.std(axis=0, ddof=1) if len(recs) > 1 else np.zeros(5)).tolist(),
            }
            if label == DO:
                bands = [
                    r["metrics"]["band_held_after_2s"] for r in recs if r["metrics"]["band_held_after_2s"] is not None
                ]
        entry: dict[str, Any] = {"rows_rad_s": rows}
        row_sta, row_do = rows.get(STA), rows.get(DO)
        if row_sta is not None and row_do is not None:
            ours_do, ours_sta = np.asarray(row_do["mean"]), np.asarray(row_sta["mean"])
            entry["ratio"] = (ours_sta / ours_do).tolist()
            entry["band_rad"] = float(np.median(bands)) if bands else None
            if path == "rose":
                u = float(np.exp(np.mean(np.log(np.asarray(PAPER_TABLE4[DO]) / ours_do))))
                entry["units_factor"] = u
                entry["units_reading"] = min(
                    ("rad·s", 1.0), ("deg·s", 180 / np.pi), key=lambda x: abs(np.log(u / x[1]))
                )[0]
                entry["fitted_do_ctc"] = (u * ours_do).tolist()
                entry["predicted_sta"] = (u * ours_sta).tolist()
                entry["rel_error_do_ctc"] = (u * ours_do / np.asarray(PAPER_TABLE4[DO]) - 1).tolist()
                entry["rel_error_sta"] = (u * ours_sta / np.asarray(PAPER_TABLE4[STA]) - 1).tolist()
                entry["ratio_rel_error"] = (np.asarray(entry["ratio"]) / PAPER_RATIO - 1).tolist()
        out[path] = entry
    return out


def numerical_spread(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """How far the reported IAE figures move under 1e-15 rad changes of the start, and the stable digits.

    A sliding-mode loop amplifies last-bit differences (another CPU, another libm): the same run
    started 1e-15 rad apart measures that amplification. The digits printed are those the
    spread leaves unchanged.
    """
    point = ident["identified"]
    cases = []
    for k in range(config.n_spread + 1):
        cond = {
            **nominal_condition(config.seed),
            "noise_amplitude": point["noise_rad"],
            "offset_scale": point["offset_scale"],
            "offset_perturbation_rad": k * 1e-15,
        }
        for label in (STA, DO):
            cases.append(
                case(
                    "spread",
                    "rose",
                    label,
                    overrides("rose", label, cond, calibration, config.duration_s),
                    index=k,
                    **cond,
                )
            )
    records = runner.run("numerical spread", cases)
    out: dict[str, Any] = {"perturbation_rad": 1e-15, "runs": config.n_spread + 1}
    worst = 0.0
    for label in (STA, DO):
        iae = np.array([r["metrics"]["iae"] for r in records if r["label"] == label and r["metrics"]])
        if len(iae) < 2:
            out[label] = None
            continue
        rel = (iae.max(axis=0) - iae.min(axis=0)) / np.abs(iae.mean(axis=0))
        out[label] = {"rel_spread": rel.tolist()}
        worst = max(worst, float(rel.max()))
    out["worst_rel_spread"] = worst
    out["digits"] = stable_digits(worst)
    return out


def stable_digits(rel_spread: float) -> int:
    """Significant digits that a relative spread leaves unchanged (2 to 6)."""
    if not rel_spread > 0:
        return 6
    return int(np.clip(np.floor(-np.log10(2 * rel_spread)), 2, 6))


# ------------------------------------------------- where the claims hold
def region_map(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig, base_noise: float
) -> dict[str, Any]:
    """Per noise bound × band and path: each claim's verdict and all the paper's claims together."""
    point = ident["identified"]
    scale_range = tuple(point["offset_scale_range"])
    cases = []
    for noise in config.region_noise:
        conds = [
            {**c, "noise_amplitude": float(noise)}
            for c in draw_conditions(config, config.n_region, 41, scale_range=scale_range)
        ]
        cases += pairs(f"region:noise={noise:g}", conds, calibration, config.duration_s)
    records = runner.run("region map", cases)
    cells = []
    for noise in config.region_noise:
        recs = [r for r in records if r["group"] == f"region:noise={noise:g}"]
        for band in config.region_bands:
            for v in verdicts(recs, band, noise_of(base_noise), together=True):
                cells.append(
                    {
                        "noise_rad": float(noise),
                        **{
                            k: v[k]
                            for k in ("band_rad", "path", "claim", "fraction", "ci_low", "ci_high", "n", "verdict")
                        },
                    }
                )
    return {
        "noise_rad": list(config.region_noise),
        "bands_rad": list(config.region_bands),
        "offset_scale_range": list(scale_range),
        "cells": cells,
        "summary": region_sentence(cells),
    }


def region_sentence(cells: list[dict[str, Any]]) -> str:
    """The map's summary, computed from its cells."""
    together = [c for c in cells if c["claim"] == "all_paper_claims"]
    if not together:
        return (
            "Where all the paper's claims hold together cannot be judged: the runs are shorter than "
            f"{MIN_TIMED_S:g} s, the time the convergence and steady-state claims need."
        )
    holds: dict[tuple[float, float], list[str]] = {}
    for c in together:
        if c["verdict"] == "holds":
            holds.setdefault((c["noise_rad"], c["band_rad"]), []).append(c["path"])
    both = sorted(k for k, v in holds.items() if set(v) == set(PATHS))
    if both:
        noises = sorted({n for n, _ in both})
        bands = sorted({b for _, b in both})
        return (
            f"All the paper's claims hold together on both paths in {len(both)} of {len(together) // len(PATHS)} cells "
            f"of the map: noise bounds {', '.join(f'{n:g}' for n in noises)} rad, bands "
            f"{', '.join(f'{b * 1e3:g}' for b in bands)} mrad (largest noise {noises[-1]:g} rad, smallest band "
            f"{bands[0] * 1e3:g} mrad)."
        )

    def claims_at(cell: dict[str, Any]) -> list[dict[str, Any]]:
        return [
            c
            for c in cells
            if c["noise_rad"] == cell["noise_rad"]
            and c["band_rad"] == cell["band_rad"]
            and c["path"] == cell["path"]
            and c["claim"] not in ("all_paper_claims", "steady_state_4_of_5")
        ]

    # Closest: the most runs with every claim; among equals, the highest mean fraction of the claims.
    closest = max(together, key=lambda c: (c["fraction"], float(np.mean([o["fraction"] for o in claims_at(c)]))))
    others = claims_at(closest)
    failing = sorted(others, key=lambda c: c["fraction"])[:2]
    why = "; ".join(f"{CLAIMS[c['claim']]} in {100 * c['fraction']:.0f} % of runs" for c in failing)
    return (
        "All the paper's claims hold together nowhere in the scanned region. Closest: noise bound "
        f"{closest['noise_rad']:g} rad, band {closest['band_rad'] * 1e3:g} mrad, {closest['path']}, where they hold "
        f"together in {100 * closest['fraction']:.0f} % of runs; there {why}."
    )


def band_curves(records: list[dict[str, Any]], base_noise: float, bands: np.ndarray) -> list[dict[str, Any]]:
    """Each convergence claim's fraction against the band, and the bands where its verdict changes."""
    out = []
    for path in PATHS:
        for claim in (*BAND_CLAIMS, "all_paper_claims"):
            points = []
            for band in bands:
                values = [
                    o[claim]
                    for o in outcomes(records, float(band), noise_of(base_noise), path)
                    if o.get(claim) is not None
                ]
                if values:
                    points.append(
                        {"band_rad": float(band), **verdict_of(int(sum(bool(v) for v in values)), len(values))}
                    )
            changes = [
                {"from": a["verdict"], "to": b["verdict"], "between_rad": [a["band_rad"], b["band_rad"]]}
                for a, b in zip(points, points[1:])
                if a["verdict"] != b["verdict"]
            ]
            out.append({"path": path, "claim": claim, "points": points, "changes": changes})
    return out


# ------------------------------------------------------------ the study
@dataclass
class StudyResult:
    """What the study computed (also written to the output folder)."""

    out_dir: Path
    calibration: dict[str, Any]
    prediction: list[dict[str, Any]]
    verdicts: list[dict[str, Any]]
    sensitivity: list[dict[str, Any]]
    failures: dict[str, Any]
    wall_s: float
    counts: dict[str, int] = field(default_factory=dict)
    identification: dict[str, Any] = field(default_factory=dict)
    absolute: dict[str, Any] = field(default_factory=dict)
    spread: dict[str, Any] = field(default_factory=dict)
    prior_verdicts: list[dict[str, Any]] = field(default_factory=list)
    region: dict[str, Any] = field(default_factory=dict)
    curves: list[dict[str, Any]] = field(default_factory=list)
    band_rad: float = 0.0
    conditions: dict[str, Any] = field(default_factory=dict)
    command: str = "sensorless-ctrl reproduce"
    config: Any = None
    #: Report sections and figures added by the benchmark (its runs with histories).
    sections: list[str] = field(default_factory=list)
    figures: dict[str, str] = field(default_factory=dict)


def run_study(
    out_dir: str | Path,
    config: StudyConfig | None = None,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = False,
    progress: Progress | None = None,
    extra: Callable[[Path, StudyResult], None] | None = None,
    command: str = "sensorless-ctrl reproduce",
    figures: bool = True,
) -> StudyResult:
    """Run the whole study into ``out_dir`` (see the module docstring).

    The runs are kept in ``.NAME.partial`` beside ``out_dir`` as they finish; an interrupted study
    started again with the same configuration resumes from them, and the folder is moved into
    place once the report is written. Progress goes to ``progress(fraction, detail)``, or to a
    bar on stderr with ``show_progress``. ``extra(folder, result)``, if given, runs after the
    study inside the same folder before it is committed (the benchmark adds its runs, figures
    and report there).

    Raises:
        InvalidParameterError: ``out_dir`` exists and ``force`` is false, ``workers`` < 1, or the
            configuration does not make a study.
    """
    config = (config or StudyConfig()).validated()
    out_dir = Path(out_dir)
    worker_count(workers, 1)
    workers = (os.cpu_count() or 1) if workers is None else workers
    start = time.perf_counter()
    stamp = json.dumps(asdict(config), sort_keys=True)
    folder = ResumableFolder(out_dir, force, name="out_dir", own=lambda d: _own_output(d, stamp))
    with interruptible(), folder:
        work = folder.path
        try:
            if not (work / "config.json").is_file() or (work / "config.json").read_text() != stamp:
                shutil.rmtree(work / "records", ignore_errors=True)  # another configuration's runs
            write_text_atomic(work / "config.json", stamp)
            checkpoint("started")
            bar = reporter("stage", progress, show_progress)
            result = _study(work, out_dir, config, workers, bar, start, extra, command, figures)
            checkpoint("outputs-written")
            folder.commit()
        except KeyboardInterrupt as exc:
            raise Interrupted(signal_of(exc), _kept(folder, out_dir)) from None
    return result


def _own_output(folder: Path, stamp: str) -> str:
    """Why ``folder`` is the finished output of a study of this configuration ("" if it is not)."""
    try:
        same = (folder / "config.json").read_text() == stamp and (folder / "report.md").is_file()
    except OSError:
        return ""
    return "it is the finished output of this same study (the same configuration), complete" if same else ""


def _kept(folder: ResumableFolder, out_dir: Path) -> str:
    """What an interrupted study kept, and how to go on; removes a staging folder that holds no run."""
    if folder.committed:
        return f"its output {out_dir} was complete before the signal arrived: nothing to resume"
    n = len(list((folder.path / "records").glob("*.json")))
    if n == 0:
        folder.discard()
        return "no run had finished, so nothing was kept"
    return f"kept {n} finished runs in {folder.path}; the same command again resumes from them"


STAGES = (
    "calibration",
    "prediction",
    "identification",
    "identified",
    "numerical spread",
    "monte carlo",
    "prior",
    "region map",
    "sensitivity",
    "failures",
)


def _study(
    work: Path,
    out_dir: Path,
    config: StudyConfig,
    workers: int,
    bar: Any,
    start: float,
    extra: Callable[[Path, StudyResult], None] | None,
    command: str,
    figures: bool,
) -> StudyResult:
    def progress(stage: str, fraction: float) -> None:
        i = STAGES.index(stage)
        bar.update(min(1.0, (i + fraction) / (len(STAGES) + (1 if extra else 0))), stage)

    base_noise = base_scenario("rose", STA).spec.plant.noise.amplitude
    with Runner(work, workers, progress) as runner:
        calibration = calibrate(runner, config)
        prediction = predict(runner, calibration, config)
        ident = identify(runner, calibration, config)
        absolute = absolute_prediction(runner, calibration, ident, config)
        spread = numerical_spread(runner, calibration, ident, config)
        point = ident["identified"]
        # The band DO-CTC holds from 2 s on at the identified conditions (its "about 2 s"); runs that
        # end before 2 s have none, and their convergence claims are not judged (claims.MIN_TIMED_S).
        band = float(absolute["rose"].get("band_rad") or calibration["band_rad"] or BANDS_RAD[-1])
        noise_range = tuple(point["noise_range_rad"])
        scale_range = tuple(point["offset_scale_range"])
        mc = runner.run(
            "monte carlo",
            pairs(
                "montecarlo",
                draw_conditions(config, config.n_monte_carlo, 11, noise_range, scale_range),
                calibration,
                config.duration_s,
            ),
        )
        how = (
            "Monte Carlo over the identified region (noise bound log-uniform in "
            f"{noise_range[0]:.2g}–{noise_range[1]:.2g} rad, "
            f"offset scale log-uniform in {scale_range[0]:.2g}–{scale_range[1]:.2g}), seeds, link masses, disturbance "
            f"amplitude and payload timing; Wilson 95 % interval; band {band * 1e3:.3g} mrad"
        )
        verdict_list = verdicts(mc, band, noise_of(base_noise), how, together=True)
        prior_range = (min(config.id_scales), max(config.id_scales))
        prior = runner.run(
            "prior",
            pairs(
                "prior",
                draw_conditions(config, config.n_prior, 13, config.prior_noise, prior_range),
                calibration,
                config.duration_s,
            ),
        )
        prior_how = (
            "Monte Carlo over a broad prior (noise bound log-uniform in "
            f"{config.prior_noise[0]:g}–{config.prior_noise[1]:g} rad, "
            f"offset scale log-uniform in {prior_range[0]:g}–{prior_range[1]:g}); band {band * 1e3:.3g} mrad"
        )
        prior_verdicts = verdicts(prior, band, noise_of(base_noise), prior_how, together=True)
        region = region_map(runner, calibration, ident, config, base_noise)
        curves = band_curves(mc, base_noise, np.geomspace(3e-4, 1e-2, 23))
        sens_cases = []
        conds = draw_conditions(config, config.n_sensitivity, 23, noise_range, scale_range)
        for level in config.offset_scales:
            cs = [{**c, "offset_scale": float(level * point["offset_scale"])} for c in conds]
            sens_cases += pairs(f"sensitivity:offset_scale={level:g}", cs, calibration, config.duration_s)
        sens_records = runner.run("sensitivity", sens_cases)
        sensitivity = _sensitivity(mc, sens_records, band, base_noise)
        failures = _failures(runner, calibration, point, config)
    result = StudyResult(
        out_dir,
        calibration,
        prediction,
        verdict_list,
        sensitivity,
        failures,
        0.0,
        identification=ident,
        absolute=absolute,
        spread=spread,
        prior_verdicts=prior_verdicts,
        region=region,
        curves=curves,
        band_rad=band,
        conditions={
            "identified": how,
            "prior": prior_how,
            "ranges": {
                "identified": {"noise_rad": list(noise_range), "offset_scale": list(scale_range)},
                "prior": {"noise_rad": list(config.prior_noise), "offset_scale": list(prior_range)},
            },
        },
        command=command + (" --quick" if config.quick and command.endswith("reproduce") else ""),
        config=config,
    )
    result.counts = {
        "monte_carlo_runs": len(mc),
        "prior_runs": len(prior),
        "identification_runs": config.id_seeds * 2 * len(config.id_noise) * len(config.id_scales),
        "region_runs": len(config.region_noise) * config.n_region * 2 * len(PATHS),
        "sensitivity_runs": len(sens_records),
        "runs": len(list((work / "records").glob("*.json"))),
    }
    from sensorless_ctrl.study.report import write_outputs

    if extra is not None:
        extra(work, result)
    result.wall_s = time.perf_counter() - start
    write_outputs(result, work, mc, config, figures, workers)
    bar.close()
    return result


def _sensitivity(
    mc: list[dict[str, Any]], sens_records: list[dict[str, Any]], band: float, base_noise: float
) -> list[dict[str, Any]]:
    rows = []
    for b in (*BANDS_RAD, band):
        for v in verdicts(mc, b, noise_of(base_noise)):
            if v["claim"] in BAND_CLAIMS:
                rows.append({"factor": "band_rad", "level": b, **_short(v)})
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in sens_records:
        groups.setdefault(r["group"], []).append(r)
    for group, recs in groups.items():
        factor, level = group.split(":", 1)[1].split("=")
        for v in verdicts(recs, band, noise_of(base_noise)):
            rows.append({"factor": factor, "level": float(level), **_short(v)})
        for label in (STA, DO):
            for path in PATHS:
                rms = [
                    max(r["metrics"]["rms_after"])
                    for r in recs
                    if r["label"] == label and r["path"] == path and r["metrics"]
                ]
                rows.append(
                    {
                        "factor": factor,
                        "level": float(level),
                        "claim": f"median worst-joint RMS error after {T_STEADY_S:g} s [rad], {label}",
                        "path": path,
                        "fraction": float(np.median(rms)) if rms else float("nan"),
                        "ci_low": float("nan"),
                        "ci_high": float("nan"),
                        "n": len(rms),
                    }
                )
    return rows


def _short(v: dict[str, Any]) -> dict[str, Any]:
    return {k: v[k] for k in ("claim", "path", "fraction", "ci_low", "ci_high", "n")}


def _failures(
    runner: Runner, calibration: dict[str, Any], point: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """DO-CTC on the differentiator: divergence, the variants that remove it, and a stability map."""
    nominal = {
        **nominal_condition(config.seed),
        "noise_amplitude": point["noise_rad"],
        "offset_scale": point["offset_scale"],
    }
    variants = {
        "as identified": {},
        "no noise": {"noise_amplitude": 0.0},
        "noise 1e-5 rad": {"noise_amplitude": 1e-5},
        "noise 1e-4 rad": {"noise_amplitude": 1e-4},
        "zero offset": {"offset_scale": 0.0},
        "L x 20": {"L_factor": 20.0},
        "Kp, Kv / 10": {"gain_factor": 10.0},
    }
    cases = []
    for path in PATHS:
        for name, change in variants.items():
            cond = {**nominal, **change}
            over = overrides(path, DO_LEVANT, cond, calibration, config.failure_duration_s)
            cases.append(case("failure", path, DO_LEVANT, over, variant=name, **cond))
    grid = []
    for noise in config.map_noise:
        for lf in config.map_L_factors:
            cond = {**nominal, "noise_amplitude": float(noise), "L_factor": float(lf)}
            over = overrides("rose", DO_LEVANT, cond, calibration, config.failure_duration_s)
            grid.append(case("failure-map", "rose", DO_LEVANT, over, **cond))
    records = runner.run("failures", cases + grid)
    rows = [
        {
            "path": r["path"],
            "variant": r["info"]["variant"],
            "diverged": r["diverged"],
            "diverged_at_s": r["diverged_at_s"],
            "error": r["error"],
            "peak_after_3s_rad": None if r["metrics"] is None else max(r["metrics"]["peak_after"]),
        }
        for r in records[: len(cases)]
    ]
    cells = [
        {
            "noise_rad": r["info"]["noise_amplitude"],
            "L_factor": r["info"]["L_factor"],
            "diverged": r["diverged"],
            "diverged_at_s": r["diverged_at_s"],
            "peak_after_3s_rad": None if r["metrics"] is None else max(r["metrics"]["peak_after"]),
        }
        for r in records[len(cases) :]
    ]
    return {"duration_s": config.failure_duration_s, "variants": rows, "map": cells}
