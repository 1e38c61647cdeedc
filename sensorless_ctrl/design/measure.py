"""Chattering measured against predicted: the scenario's runs over torque-loop bandwidths and delays.

Each run is the scenario with a first-order torque loop of the bandwidth (T_a = 1 / (2π bw)),
the delay in samples, and no measurement noise (the chattering the drive causes; the noise's
own floor is measured once, on the ideal drive with the scenario's noise, and the sampling's own
chattering on the ideal drive without it: a cell whose measurement is not well above the latter
measures the sampling, not the drive, and is marked so). The window is the
longest stretch of the run free of the perturbation's jumps (payload changes, pulse edges),
starting 0.3 s after one, so that a transient does not count as chattering. The measured
amplitude and frequency are the metrics' (:class:`~sensorless_ctrl.metrics.Chattering`):
the error's high-frequency part's √2 RMS, the torque's zero crossings. The prediction takes the
control's gain Γ_jj of the runs' own plant (its mass factors and the payload in the window), not
the box's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.batch import BUILD_CACHE
from sensorless_ctrl.design import DEFAULT_BANDWIDTHS_HZ
from sensorless_ctrl.design.bound import mass_matrix
from sensorless_ctrl.design.chattering import predict
from sensorless_ctrl.design.core import Design, drive_model
from sensorless_ctrl.engine.runs import simulate_compiled_batch
from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.scenario import Scenario

__all__ = ["FLOOR_FACTOR", "chattering_scan", "measured_perturbation", "quiet_window", "run_gain"]

#: A cell's chattering counts as the drive's where it is above this many times the ideal drive's (the
#: sampling's own chattering, without noise): below it, what is measured is not what is predicted.
FLOOR_FACTOR = 3.0
#: A window starts this long after a jump [s].
_AFTER_JUMP_S = 0.3


def quiet_window(jumps_s: Sequence[float], duration_s: float, start_s: float = 1.0) -> tuple[float, float]:
    """The longest interval in [start_s, duration_s] that starts 0.3 s after a jump and ends at the next one."""
    edges = sorted({*(t for t in jumps_s if 0.0 < t < duration_s), duration_s})
    best = (start_s, edges[0] if edges[0] > start_s else duration_s)
    lo = start_s
    for t in edges:
        if t - lo > best[1] - best[0]:
            best = (lo, t)
        lo = max(lo, t + _AFTER_JUMP_S)
    if best[1] - best[0] <= 0.2:
        best = (start_s, duration_s)
    return best


def _drive(bandwidth_hz: float, delay: int) -> dict[str, Any]:
    return {
        "plant.actuator.enabled": True,
        "plant.actuator.time_constant_s": 0.0 if bandwidth_hz == 0 else float(1.0 / (2.0 * np.pi * bandwidth_hz)),
        "plant.actuator.bandwidth_hz": 0.0,
        "plant.actuator.delay_samples": int(delay),
    }


def chattering_scan(
    design: Design,
    bandwidths_hz: Sequence[float] = DEFAULT_BANDWIDTHS_HZ,
    delays: Sequence[int] = (0,),
    gains: str = "given",
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Predicted and measured chattering per joint at each (bandwidth, delay), and the noise floor.

    Args:
        design: The design (its scenario and bound).
        bandwidths_hz: The first-order torque loops' bandwidths [Hz], > 0.
        delays: Command delays [samples].
        gains: ``"given"`` (the scenario's) or ``"designed"``.
        progress: Called with the fraction done.

    Returns:
        ``{"window_s", "gains", "floor", "ideal_floor", "cells"}``: the floors are the ideal drive's
        chattering with the scenario's noise and without it; each cell has the bandwidth, the delay,
        and per joint the predicted and the measured amplitude and frequency, and whether the
        measurement is above :data:`FLOOR_FACTOR` times the ideal floor (else it is the sampling's).
    """
    base = design.scenario if gains == "given" else design.designed_scenario()
    a, b = (design.given["a"], design.given["b"]) if gains == "given" else (design.designed.a, design.designed.b)
    spec = base.spec
    lo, hi = quiet_window(design.bound.uncertainty.jumps_s, spec.duration_s)
    window = {"duration_s": float(hi), "metrics.t_settle_s": float(lo)}
    cells = [(float(bw), int(d)) for d in delays for bw in bandwidths_hz]
    scenarios = [base.with_overrides({**window, "plant.noise.amplitude": 0.0, **_drive(bw, d)}) for bw, d in cells]
    floor_scenario = base.with_overrides({**window, "plant.actuator.enabled": False})
    ideal_scenario = floor_scenario.with_overrides({"plant.noise.amplitude": 0.0})
    everything = [floor_scenario, ideal_scenario, *scenarios]
    results = _run_all(everything, progress)
    metrics = [s.metrics_of(r, warn=False) for s, r in zip(everything, results)]
    ideal = np.asarray(_list(metrics[1].chatter_e_rad, len(design.c)))
    nv = len(design.c)
    gain = run_gain(floor_scenario, lo, hi)
    out_cells = []
    for (bw, d), m, s in zip(cells, metrics[2:], scenarios):
        drives = drive_model(s, nv)
        pred = [predict(a[j], b[j], design.c[j], drives[j], float(gain[j])) for j in range(nv)]
        out_cells.append(
            {
                "bandwidth_hz": bw,
                "delay_samples": d,
                "predicted_error_rad": [p.error_amplitude_rad for p in pred],
                "predicted_hz": [p.frequency_hz for p in pred],
                "measured_error_rad": _list(m.chatter_e_rad, nv),
                "measured_hz": _list(m.chatter_hz, nv),
                "measured_torque_nm": _list(m.chatter_tau_nm, nv),
                "above_floor": [bool(x > FLOOR_FACTOR * f) for x, f in zip(_list(m.chatter_e_rad, nv), ideal)],
            }
        )
    floor = metrics[0]
    return {
        "gains": gains,
        "window_s": [lo, hi],
        "floor": {
            "noise_amplitude": spec.plant.noise.amplitude,
            "error_amplitude_rad": _list(floor.chatter_e_rad, nv),
            "frequency_hz": _list(floor.chatter_hz, nv),
        },
        "ideal_floor": {"error_amplitude_rad": ideal.tolist(), "frequency_hz": _list(metrics[1].chatter_hz, nv)},
        "cells": out_cells,
    }


def run_gain(scenario: Scenario, t0_s: float, t1_s: float) -> np.ndarray:
    """diag(M_p⁻¹ M̂) of a scenario's own plant in the middle of [t0_s, t1_s]: its payload then, the reference there."""
    built = scenario.build(cache=BUILD_CACHE)
    t = 0.5 * (t0_s + t1_s)
    pay = built.plant.payload
    mass = [m for ts, m in zip(pay.times_s, pay.masses_kg) if ts <= t][-1]
    q = built.reference.sample(np.array([t])).q[0]
    plant, laws = built.plant.robot.with_payload(mass).model, built.controller.robot.model

    Mp, Mhat = (mass_matrix(model, model.createData(), q) for model in (plant, laws))
    return np.asarray(np.diag(np.linalg.solve(Mp, Mhat)))


def _list(x: Any, nv: int) -> list[float]:
    return [float("nan")] * nv if x is None else [float(v) for v in np.asarray(x, dtype=float)]


def _run_all(scenarios: Sequence[Scenario], progress: Callable[[float], None] | None) -> list[Any]:
    """The runs, batched by compiled library (one at a time on the Python engine where they do not compile)."""
    built = [s.build(cache=BUILD_CACHE) for s in scenarios]
    groups: dict[str | None, list[int]] = {}
    for i, (s, b) in enumerate(zip(scenarios, built)):
        groups.setdefault(s.library_key(b), []).append(i)
    out: list[Any] = [None] * len(scenarios)
    done = 0
    for key, members in groups.items():
        results: Sequence[Any]
        try:
            if key is None:
                raise SensorlessCtrlError("these parts do not compile")
            results = simulate_compiled_batch([scenarios[i].run_of(built[i]) for i in members])
        except SensorlessCtrlError:
            results = [scenarios[i].run(cache=BUILD_CACHE) for i in members]
        for i, r in zip(members, results):
            if isinstance(r, Exception):
                raise r
            out[i] = r
        done += len(members)
        if progress is not None:
            progress(done / len(scenarios))
    return out


def measured_perturbation(
    laws: Robot, plant: Robot, result: Any, jumps_s: Sequence[float], dt_s: float = 1e-3, start_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ρ and ρ̇ as a run met them: (t, ρ, ρ̇) at the samples kept (every ``dt_s``, away from the jumps).

    ρ = M̂(q)⁻¹ [τ̂(q, q̇, q̈d) − τ_p(q, q̇, q̈d) + τd] on the run's own (q, q̇) and the reference's
    acceleration: with Γ = M_p⁻¹ M̂ the loop is σ̇ = −Γ (v − ρ) + (I − Γ) c ė, what the run's
    acceleration adds beyond q̈d being the control's, through the gain Γ (whose range the Levant
    condition takes). ``plant`` is the run's plant model without its payload, which the run's
    payload history adds. Samples before ``start_s`` (the reaching phase) or within 0.1 s of a jump are left out.
    """
    t = np.asarray(result.t_s, dtype=float)
    step = max(1, round(dt_s / float(t[1] - t[0])))
    t, q, v = t[::step], np.asarray(result.q)[::step], np.asarray(result.v)[::step]
    tau_d = np.asarray(result.tau_d)[::step]
    payload = np.asarray(result.payload_kg).reshape(len(result.t_s), -1)[::step, 0]
    acc = np.asarray(result.ddqd)[::step]
    h = float(t[1] - t[0])
    ldata = laws.model.createData()
    heavy: dict[float, tuple[Any, Any]] = {}
    rho = np.empty_like(v)
    for k in range(len(t)):
        m = float(payload[k])
        if m not in heavy:
            model = plant.with_payload(m).model
            heavy[m] = (model, model.createData())
        pmodel, pdata = heavy[m]
        M = mass_matrix(laws.model, ldata, q[k])
        diff = pin.rnea(laws.model, ldata, q[k], v[k], acc[k]) - pin.rnea(pmodel, pdata, q[k], v[k], acc[k])
        rho[k] = np.linalg.solve(M, diff + tau_d[k])
    rate = np.gradient(rho, h, axis=0)
    keep = t >= start_s
    for tj in jumps_s:
        keep &= np.abs(t - tj) > 0.1
    return t[keep], rho[keep], rate[keep]
