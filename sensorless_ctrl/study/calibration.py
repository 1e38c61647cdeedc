"""Calibration of the unstated initial offsets on the paper's DO-CTC row, and the prediction from it.

On the paper's geometry (``paper_geometry_*`` scenarios), the per-joint initial offsets are fitted to the
paper's DO-CTC row of Table 4 (the rose), under each reading of the units (rad·s or deg·s) and of
the start (free offsets inside the joint limits, or at rest at the home configuration q = 0).
Under DO-CTC the error dynamics are close to linear, so the IAE of joint j is close to
b_j + k_j |e0_j|; the fit is a per-joint secant iteration on that relation, with simulations, not
the approximation, giving every value. The readings are iterated together, so each iteration is
one batch of runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorless_ctrl.controllers.do_ctc import DisturbanceObserverCTC
from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, STA
from sensorless_ctrl.study.runner import Runner, base_scenario, case

__all__ = ["HYPOTHESES", "calibrate", "offset_bounds", "predict"]

#: Readings of the unstated units and start: name → (IAE scale to the paper's units, start).
HYPOTHESES = {
    "rad_free": (1.0, "free"),
    "deg_free": (180.0 / np.pi, "free"),
    "rad_home": (1.0, "home"),
    "deg_home": (180.0 / np.pi, "home"),
}
#: Secant iterations of the free readings.
ITERATIONS = 4


def offset_bounds(theta0_d: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The offsets that keep the start inside the joint limits (minus ``margin``)."""
    from sensorless_ctrl.robot import load_robot

    robot = load_robot("catalyst5")
    return robot.lower + margin - theta0_d, robot.upper - margin - theta0_d


def _signed(magnitude: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Offsets of the given sizes, on the side of the reference start with more room, clipped inside."""
    side = np.where(high >= -low, 1.0, -1.0)
    return np.asarray(np.clip(side * magnitude, low, high))


def calibrate(runner: Runner, config: Any) -> dict[str, Any]:
    """Fit the initial offsets to the paper's DO-CTC row under each reading; returns the calibration."""
    path = "rose"
    target_rad = np.asarray(PAPER_TABLE4[DO])
    base = base_scenario(path, DO)
    margin = base.spec.reference.margin_rad
    common = {"duration_s": config.duration_s}
    zero = runner.run("calibration", [case("calibration", path, DO, {**common, "initial.offset_rad": 0.0})])[0]
    if zero["metrics"] is None:
        raise SensorlessCtrlError(f"the calibration run at zero offset failed: {zero['error']}")
    theta0_d = np.asarray(zero["metrics"]["theta0_d"])
    low, high = offset_bounds(theta0_d, margin)
    b = np.asarray(zero["metrics"]["iae"])
    controller = base.build().controller
    assert isinstance(controller, DisturbanceObserverCTC)  # the base scenario is DO-CTC's
    kp, kv = np.asarray(controller.kp), np.asarray(controller.kv)
    fits: dict[str, Any] = {}
    history: dict[str, list[tuple[np.ndarray, dict[str, Any]]]] = {name: [] for name in HYPOTHESES}
    offsets: dict[str, np.ndarray] = {}
    for name, (scale, start) in HYPOTHESES.items():
        target = target_rad / scale  # the paper's row in rad·s under this reading
        if start == "home":
            offsets[name] = np.clip(-theta0_d, low, high)
        else:
            mag = np.clip((target - b) * kp / kv, 0.0, None)  # the linear estimate IAE ≈ b + |e0| Kv/Kp
            offsets[name] = _signed(mag, low, high)
    active = list(HYPOTHESES)
    for it in range(ITERATIONS):
        cases = [
            case(
                "calibration",
                path,
                DO,
                {**common, "initial.offset_rad": offsets[name].tolist()},
                hypothesis=name,
                **({} if HYPOTHESES[name][1] == "home" else {"it": it}),
            )
            for name in active
        ]
        records = runner.run("calibration", cases)
        still = []
        for name, rec in zip(active, records):
            history[name].append((offsets[name], rec))
            if HYPOTHESES[name][1] == "home" or rec["metrics"] is None:
                continue
            target = target_rad / HYPOTHESES[name][0]
            iae = np.asarray(rec["metrics"]["iae"])
            o = offsets[name]
            slope = np.where(np.abs(o) > 1e-9, (iae - b) / np.maximum(np.abs(o), 1e-9), kv / kp)
            mag = np.clip((target - b) / np.maximum(slope, 1e-9), 0.0, None)
            if it + 1 < ITERATIONS:
                offsets[name] = _signed(mag, low, high)
                still.append(name)
        active = still
        if not active:
            break
    for name, (scale, start) in HYPOTHESES.items():
        target = target_rad / scale
        offs, rec = history[name][-1]
        if rec["metrics"] is None:
            fits[name] = {"offsets_rad": offs.tolist(), "failed": rec["error"]}
            continue
        fitted = np.asarray(rec["metrics"]["iae"]) * scale
        rel = (fitted - target_rad) / target_rad
        at_limit = (np.abs(offs - low) < 1e-6) | (np.abs(offs - high) < 1e-6)
        fits[name] = {
            "units": "rad·s" if scale == 1.0 else "deg·s",
            "start": start,
            "offsets_rad": offs.tolist(),
            "offset_at_limit": at_limit.tolist(),
            "fitted_do_ctc": fitted.tolist(),
            "rel_error": rel.tolist(),
            "rms_rel_error": float(np.sqrt(np.mean(rel**2))),
            "band_held_after_2s_rad": rec["metrics"]["band_held_after_2s"],
            "iterations": len(history[name]),
            "record": rec["key"],
        }
    ok = {k: v for k, v in fits.items() if "failed" not in v}
    if not ok:
        raise SensorlessCtrlError(
            "every calibration failed: " + "; ".join(f"{k}: {v['failed']}" for k, v in fits.items())
        )
    best = min(ok, key=lambda k: ok[k]["rms_rel_error"])
    band = ok[best]["band_held_after_2s_rad"]
    return {
        "path": path,
        "data": {"paper_do_ctc": list(PAPER_TABLE4[DO]), "paper_convergence_s": 2.0},
        "reference_start_rad": theta0_d.tolist(),
        "offset_bounds_rad": [low.tolist(), high.tolist()],
        "zero_offset_iae": b.tolist(),
        "hypotheses": fits,
        "best": best,
        "offsets_rad": ok[best]["offsets_rad"],
        "units_scale": HYPOTHESES[best][0],
        "band_rad": band,
        "not_fitted": {
            "disturbance": "the scenario's amplitudes, scaled 0-2x in the Monte Carlo",
            "noise": "identified with the offset scale by the unit-free ratio test (identification.json)",
        },
    }


def prediction_cases(calibration: dict[str, Any], config: Any) -> list[dict[str, Any]]:
    """The runs of :func:`predict`: the proposed scheme under each calibrated reading."""
    cases = []
    for name, fit in calibration["hypotheses"].items():
        if "failed" not in fit:
            over = {"duration_s": config.duration_s, "initial.offset_rad": fit["offsets_rad"]}
            cases.append(case("prediction", calibration["path"], STA, over, hypothesis=name))
    return cases


def predict(runner: Runner, calibration: dict[str, Any], config: Any) -> list[dict[str, Any]]:
    """The proposed scheme under the calibrated conditions (every reading); rows per joint for the best one."""
    records = runner.run("prediction", prediction_cases(calibration, config))
    for rec in records:
        fit = calibration["hypotheses"][rec["info"]["hypothesis"]]
        scale = HYPOTHESES[rec["info"]["hypothesis"]][0]
        if rec["metrics"] is not None:
            pred = np.asarray(rec["metrics"]["iae"]) * scale
            fit["predicted_sta"] = pred.tolist()
            fit["rel_error_sta"] = ((pred - PAPER_TABLE4[STA]) / np.asarray(PAPER_TABLE4[STA])).tolist()
            fit["rms_rel_error_sta"] = float(np.sqrt(np.mean(np.square(fit["rel_error_sta"]))))
        else:
            fit["prediction_failed"] = rec["error"]
    best = calibration["hypotheses"][calibration["best"]]
    rows = []
    for j in range(5):
        rows.append(
            {
                "joint": j + 1,
                "paper_do_ctc": PAPER_TABLE4[DO][j],
                "fitted_do_ctc": best["fitted_do_ctc"][j],
                "paper_sta": PAPER_TABLE4[STA][j],
                "predicted_sta": best.get("predicted_sta", [np.nan] * 5)[j],
                "rel_error_sta": best.get("rel_error_sta", [np.nan] * 5)[j],
            }
        )
    return rows
