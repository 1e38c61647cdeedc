"""The study's estimates: the identification grid, Table 4 in absolute units, and its numerical spread.

:func:`identify` runs the grid of noise bound × offset scale and fits the paper's unit-free
ratios (:mod:`sensorless_ctrl.study.identification`); :func:`absolute_prediction` gives Table 4
in the paper's units at the identified point; :func:`numerical_spread` measures how many of its
digits are stable (:func:`stable_digits`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl.study.config import StudyConfig, nominal_condition, overrides
from sensorless_ctrl.study.identification import PAPER_RATIO, fit_identification, to_noise
from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, PATHS, STA
from sensorless_ctrl.study.runner import Runner, case

__all__ = [
    "absolute_prediction",
    "identify",
    "numerical_spread",
    "stable_digits",
]


# -------------------------------------------------------- identification
def identification_cases(calibration: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The runs of :func:`identify`: the grid of noise bounds × offset scales × seeds on the rose, both schemes."""
    seeds = np.random.SeedSequence(config.seed + 31).generate_state(config.id_seeds, dtype=np.uint32)
    cases = []
    for noise in config.id_noise:
        for scale in config.id_scales:
            for s, seed in enumerate(seeds):
                cond = {**nominal_condition(int(seed)), "noise_amplitude": float(noise), "offset_scale": float(scale)}
                for label in (STA, DO):
                    over = overrides("rose", label, cond, calibration, config.duration_s)
                    cases.append(case("identification", "rose", label, over, seed_index=s, **cond))
    return cases


def identify(runner: Runner, calibration: dict[str, Any], config: StudyConfig) -> dict[str, Any]:
    """The identification grid on the rose, the fit, and the conditions it identifies."""
    records = runner.run("identification", identification_cases(calibration, config))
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


def identified_cases(calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The runs of :func:`absolute_prediction`: both schemes on both paths at the identified conditions."""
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
    return cases


def absolute_prediction(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """Both rows at the identified conditions; the units factor re-fitted on the DO-CTC row.

    The factor u minimises the squared log error of u × ours against the paper's DO-CTC row
    (u = 1 reads Table 4 in rad·s, 180/π in deg·s); the proposed row is then predicted as u × ours.
    """
    point = ident["identified"]
    records = runner.run("identified", identified_cases(calibration, ident, config))
    out: dict[str, Any] = {"conditions": {"noise_rad": point["noise_rad"], "offset_scale": point["offset_scale"]}}
    for path in PATHS:
        rows: dict[str, dict[str, Any] | None] = {}
        bands = []
        for label in (STA, DO):
            recs = [r for r in records if r["path"] == path and r["label"] == label and r["metrics"]]
            if len(recs) < config.id_seeds:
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


def spread_cases(calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The runs of :func:`numerical_spread`: the nominal rose started 1e-15 rad apart, both schemes."""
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
    return cases


def numerical_spread(
    runner: Runner, calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """How far the reported IAE figures move under 1e-15 rad changes of the start, and the stable digits.

    A sliding-mode loop amplifies last-bit differences (another CPU, another libm): the same run
    started 1e-15 rad apart measures that amplification. The digits printed are those the
    spread leaves unchanged.
    """
    records = runner.run("numerical spread", spread_cases(calibration, ident, config))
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
