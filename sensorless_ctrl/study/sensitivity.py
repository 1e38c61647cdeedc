"""How the verdicts move with the offsets (the sensitivity scan), and why runs fail (the failure analysis)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl.study.claims import BAND_CLAIMS, verdicts
from sensorless_ctrl.study.config import StudyConfig, noise_of, nominal_condition, overrides
from sensorless_ctrl.study.paper import DO, DO_LEVANT, PATHS, STA
from sensorless_ctrl.study.runner import BANDS_RAD, T_STEADY_S, Runner, case

__all__ = [
    "failure_analysis",
    "offset_sensitivity",
]


def offset_sensitivity(
    mc: list[dict[str, Any]], sens_records: list[dict[str, Any]], band: float, base_noise: float
) -> list[dict[str, Any]]:
    """How the verdicts move with the band and, per offset-scale level, with the offsets (``sens_records``)."""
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


def failure_cases(calibration: dict[str, Any], point: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The runs of :func:`failure_analysis`: DO-CTC on the differentiator's variants, then its stability map."""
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
    return cases + grid


def failure_analysis(
    runner: Runner, calibration: dict[str, Any], point: dict[str, Any], config: StudyConfig
) -> dict[str, Any]:
    """DO-CTC on the differentiator: divergence, the variants that remove it, and a stability map."""
    records = runner.run("failures", failure_cases(calibration, point, config))
    rows = [
        {
            "path": r["path"],
            "variant": r["info"]["variant"],
            "diverged": r["diverged"],
            "diverged_at_s": r["diverged_at_s"],
            "error": r["error"],
            "peak_after_3s_rad": None if r["metrics"] is None else max(r["metrics"]["peak_after"]),
        }
        for r in records
        if r["group"] == "failure"
    ]
    cells = [
        {
            "noise_rad": r["info"]["noise_amplitude"],
            "L_factor": r["info"]["L_factor"],
            "diverged": r["diverged"],
            "diverged_at_s": r["diverged_at_s"],
            "peak_after_3s_rad": None if r["metrics"] is None else max(r["metrics"]["peak_after"]),
        }
        for r in records
        if r["group"] == "failure-map"
    ]
    return {"duration_s": config.failure_duration_s, "variants": rows, "map": cells}
