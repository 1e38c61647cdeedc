"""Gain tuning: minimise a weighted sum of IAE and control effort over one or several cases.

The optimizer is SciPy's bounded Nelder–Mead (``scipy.optimize.minimize(method="Nelder-Mead")``),
a derivative-free method that suits a handful of gains and a noisy, non-smooth objective (the
closed loop contains sign functions), needs no gradient, and keeps every trial inside the
bounds (SciPy clips the simplex to them). It works on the logarithm of each gain, so that a gain
and ten times it are equally far apart. Every evaluation simulates every case; a run that
diverges, or whose peak torque exceeds the robot's effort limits, is penalized (the torque limit
as a constraint).

Each tuned name is a controller parameter (``a``) or an observer parameter (``observer.L``);
a per-joint default (a vector) is tuned as one factor on the whole vector.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.errors import InvalidParameterError, SensorlessCtrlError
from sensorless_ctrl.registry import user_parameters
from sensorless_ctrl.scenario import Scenario

__all__ = ["TuningResult", "default_cases", "tune"]

PENALTY = 1e3


@dataclass
class TuningResult:
    """Outcome of a tuning.

    Attributes:
        params: Tuned names.
        start: Starting values (scalars or per-joint lists).
        best: Best values found.
        bounds: (low, high) per name, for a scalar or for the factor on a vector.
        start_objective: Objective of the starting gains.
        best_objective: Objective of the best gains.
        history: Every evaluation: its values and objective, in order.
        table: Per case and gain set (start, tuned): per-joint IAE, effort, peak torque.
    """

    params: list[str]
    start: dict[str, Any]
    best: dict[str, Any]
    bounds: dict[str, tuple[float, float]]
    start_objective: float
    best_objective: float
    history: list[dict[str, Any]] = field(default_factory=list)
    table: list[dict[str, Any]] = field(default_factory=list)


def default_cases(scenario: Scenario) -> list[Scenario]:
    """A robust set: the scenario, and two variants with a heavier payload and a stronger disturbance."""
    pay = scenario.spec.plant.payload.masses_kg
    heavy = [min(1.0, 1.5 * m + 0.25) for m in pay]
    strong = [{**d, "amplitude_nm": _scale(d["amplitude_nm"], 1.5)} for d in scenario.data["plant"]["disturbance"]]
    return [
        scenario,
        scenario.with_overrides({"plant.payload.masses_kg": heavy, "name": scenario.name + "-heavy"}),
        scenario.with_overrides({"plant.disturbance": strong, "name": scenario.name + "-strong"}),
    ]


def _scale(x: float | list[float], k: float) -> float | list[float]:
    return [k * v for v in x] if isinstance(x, list) else k * x


def _defaults(scenario: Scenario, name: str) -> Any:
    """The value a tuned name starts from: the scenario's, else the class default, else the built object's."""
    section, key = ("observer", name.split(".", 1)[1]) if name.startswith("observer.") else ("controller", name)
    given = scenario.data[section]["params"]
    if key in given:
        return given[key]
    built = scenario.build()
    part = built.observer if section == "observer" else built.controller
    params = user_parameters(type(part))
    if key in params and isinstance(params[key].default, int | float) and not isinstance(params[key].default, bool):
        return float(params[key].default)
    if key not in params:
        allowed = [p for p in params if p not in ("saturate", "scheme")]
        raise InvalidParameterError("params", name, f"a parameter of the {section}: {', '.join(allowed)}")
    value = getattr(part, key, None)
    if isinstance(value, np.ndarray):
        flat = value.ravel()
        if flat.size and np.all(flat == flat[0]):
            return float(flat[0])  # one value on every joint (Table 3's a, say) is tuned as one number
        return value.tolist()
    if not isinstance(value, int | float):
        raise InvalidParameterError(f"params[{name!r}]", value, "a numeric gain")
    return float(value)


def _apply(scenario: Scenario, values: dict[str, Any]) -> Scenario:
    ctrl = dict(scenario.spec.controller.params)
    obs = dict(scenario.spec.observer.params)
    for name, value in values.items():
        if name.startswith("observer."):
            obs[name.split(".", 1)[1]] = value
        else:
            ctrl[name] = value
    return scenario.with_overrides({"controller.params": ctrl, "observer.params": obs})


def _evaluate(
    cases: Sequence[Scenario],
    values: dict[str, Any],
    effort_weight: float,
    cache: dict[str, Any] | None = None,
    chatter_weight: float = 0.0,
) -> tuple[float, list[dict[str, Any]]]:
    """The mean objective over ``cases`` with the gains ``values``; ``cache`` keeps robots and IK between calls.

    Per case: Σ IAE + effort_weight Σ ∫τ² dt + chatter_weight Σ (chattering amplitude of e × the
    window after t_settle) [rad·s], and a penalty on torques above the effort limits.
    """
    total = 0.0
    rows: list[dict[str, Any]] = []
    for case in cases:
        try:
            scen = _apply(case, values)
            built = scen.build(cache)  # once per case and evaluation; the IK once per case in all
            result = scen.run_built(built)
        except SensorlessCtrlError as exc:
            rows.append({"case": case.name, "error": str(exc)})
            total += PENALTY * 10
            continue
        met = scen.metrics_of(result)
        limit = built.robot.effort_limit
        excess = np.maximum(np.asarray(met.peak_tau) / limit - 1.0, 0.0)
        chatter = sum(met.chatter_e_rad) * met.window_s if met.chatter_e_rad is not None else 0.0
        cost = sum(met.iae) + effort_weight * sum(met.effort) + chatter_weight * chatter + PENALTY * float(excess.sum())
        total += cost
        row: dict[str, Any] = {"case": case.name, "iae": met.iae, "effort": sum(met.effort), "chatter": chatter}
        rows.append({**row, "peak_tau": met.peak_tau, "objective": cost})
    return total / len(cases), rows


def _start_and_bounds(
    base: Scenario, params: Sequence[str], bounds: dict[str, tuple[float, float]] | None
) -> tuple[dict[str, Any], dict[str, float], dict[str, tuple[float, float]]]:
    """The starting gains, their scales (a list's mean) and the search bounds, checked."""
    start = {p: _defaults(base, p) for p in params}
    scale = {p: (float(np.mean(v)) if isinstance(v, list) else float(v)) for p, v in start.items()}
    for p, s in scale.items():
        if not s > 0:
            raise InvalidParameterError(f"params[{p!r}]", start[p], "a positive starting gain")
    checked = dict(bounds or {})
    for p in params:
        lo, hi = checked.get(p, (scale[p] / 10.0, scale[p] * 10.0))
        if not 0 < lo < hi:
            raise InvalidParameterError(f"bounds[{p!r}]", (lo, hi), "0 < low < high")
        checked[p] = (float(lo), float(hi))
    unknown = set(checked) - set(params)
    if unknown:
        raise InvalidParameterError("bounds", sorted(unknown), f"names among params ({', '.join(params)})")
    return start, scale, checked


def tune(
    scenario: Scenario,
    params: Sequence[str],
    budget: int,
    cases: Sequence[Scenario] | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    effort_weight: float = 1e-5,
    seed: int = 0,
    progress: Callable[[int, float], None] | None = None,
    chatter_weight: float = 0.0,
) -> TuningResult:
    """Tune gains of a scenario's controller (and observer).

    Args:
        scenario: The scenario whose controller is tuned; its gains are the start.
        params: Names to tune (controller parameters, or ``observer.NAME``).
        budget: Number of objective evaluations (each simulates every case), >= 2.
        cases: The scenarios the objective averages over (default: :func:`default_cases`).
        bounds: (low, high) per name; default: a decade either side of the start.
        effort_weight: Weight of ∫τ² dt [1/(N²m²s)] against the IAE [rad·s].
        seed: Seed of the cases' noise and of the initial simplex.
        progress: Called with (evaluation index, objective).
        chatter_weight: Weight of the chattering (:class:`~sensorless_ctrl.metrics.Chattering`'s
            amplitude of e summed over the joints, times the window after t_settle) [rad·s]
            against the IAE (0: not in the objective).

    Returns:
        The :class:`TuningResult`.
    """
    from scipy.optimize import minimize

    if not params:
        raise InvalidParameterError("params", params, "at least one gain name")
    if not isinstance(budget, int) or budget < 2:
        raise InvalidParameterError("budget", budget, "an integer >= 2")
    base = scenario.with_overrides({"seed": seed})
    cases = [c.with_overrides({"seed": seed}) for c in (cases or default_cases(scenario))]
    start, scale, bounds = _start_and_bounds(base, params, bounds)

    def values_of(x: np.ndarray) -> dict[str, Any]:
        out = {}
        for p, xi in zip(params, x):
            g = math.exp(xi)
            lo, hi = bounds[p]
            g = min(max(g, lo), hi)  # guard against round-off at the bounds
            v = start[p]
            out[p] = [g / scale[p] * e for e in v] if isinstance(v, list) else g
        return out

    history: list[dict[str, Any]] = []
    cache: dict[str, Any] = {}  # the robot and each case's reference (its IK) are built once
    seen: dict[str, tuple[float, list[dict[str, Any]]]] = {}  # gains already evaluated: once each

    def evaluate(vals: dict[str, Any]) -> tuple[float, list[dict[str, Any]]]:
        key = json.dumps(vals, sort_keys=True)
        if key not in seen:
            seen[key] = _evaluate(cases, vals, effort_weight, cache, chatter_weight)
        return seen[key]

    def objective(x: np.ndarray) -> float:
        vals = start if not history else values_of(x)
        key = json.dumps(vals, sort_keys=True)
        fresh = key not in seen
        value, _ = evaluate(vals)
        if fresh:  # Nelder-Mead asks for its simplex's first vertex, the start, again: not a new evaluation
            history.append({"values": vals, "objective": value})
            if progress is not None:
                progress(len(history), value)
        return value

    x0 = np.array([math.log(scale[p]) for p in params])
    log_bounds = [(math.log(bounds[p][0]), math.log(bounds[p][1])) for p in params]
    x0 = np.clip(x0, [b[0] for b in log_bounds], [b[1] for b in log_bounds])
    rng = np.random.default_rng(seed)
    simplex = [x0] + [
        x0 + np.eye(len(params))[i] * rng.uniform(0.2, 0.4) * rng.choice([-1, 1]) for i in range(len(params))
    ]
    simplex = np.clip(simplex, [b[0] for b in log_bounds], [b[1] for b in log_bounds])
    objective(x0)
    # Nelder-Mead counts its repeat of the start as an evaluation: one more call gives `budget` in all.
    minimize(
        objective,
        x0,
        method="Nelder-Mead",
        bounds=log_bounds,
        options={"maxfev": budget, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-9},
    )
    history = history[:budget]
    best = min(history, key=lambda h: h["objective"])
    start_obj = history[0]["objective"]
    table = []
    for label, vals in (("start", history[0]["values"]), ("tuned", best["values"])):
        _, rows = evaluate(vals)  # evaluated already
        table += [{"gains": label, **r} for r in rows]
    return TuningResult(
        list(params), history[0]["values"], best["values"], bounds, start_obj, best["objective"], history, table
    )


def tuned_scenario(scenario: Scenario, result: TuningResult) -> Scenario:
    """``scenario`` with the tuned gains of ``result`` in its ``[controller.params]`` and ``[observer.params]``."""
    return _apply(scenario, result.best)


def write_tuning(result: TuningResult, out: Path, scenario: Scenario | None = None) -> None:
    """best.json, history.csv, objective.png and table.md into ``out`` (which must exist).

    With ``scenario`` (the tuned one), also ``tuned.toml``: that scenario file with the tuned gains,
    ready for ``run``, ``sweep`` or ``deploy`` (:meth:`~sensorless_ctrl.scenario.Scenario.write_toml`).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from sensorless_ctrl.plots import save_figure

    (out / "best.json").write_text(
        json.dumps(
            {
                "params": result.params,
                "start": result.start,
                "best": result.best,
                "bounds": result.bounds,
                "start_objective": result.start_objective,
                "best_objective": result.best_objective,
            },
            indent=1,
        ),
        encoding="utf-8",
    )
    with open(out / "history.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["evaluation", "objective", *result.params])
        for i, h in enumerate(result.history):
            w.writerow([i, f"{h['objective']:.9g}", *[json.dumps(h["values"][p]) for p in result.params]])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    obj = [h["objective"] for h in result.history]
    ax.plot(obj, "o-", ms=3, label="evaluation")
    ax.plot(np.minimum.accumulate(obj), "k--", label="best so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective (IAE + w·effort) [rad·s]")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out / "objective.png")
    (out / "table.md").write_text(table_text(result), encoding="utf-8")
    if scenario is not None:
        tuned_scenario(scenario, result).write_toml(out / "tuned.toml")


def table_text(result: TuningResult) -> str:
    """The bench-style table: per case, the start and the tuned gains, IAE per joint."""
    lines = [
        "| case | gains | "
        + " | ".join(f"j{j + 1}" for j in range(_n_joints(result)))
        + " | effort | chattering [rad·s] | objective |"
    ]
    lines.append("|" + "---|" * (5 + _n_joints(result)))
    for row in result.table:
        if "error" in row:
            lines.append(f"| {row['case']} | {row['gains']} | failed: {row['error'][:60]} |")
            continue
        iae = " | ".join(f"{x:.4f}" for x in row["iae"])
        chatter = row.get("chatter", 0.0)
        lines.append(
            f"| {row['case']} | {row['gains']} | {iae} | {row['effort']:.4g} | {chatter:.3g} | {row['objective']:.5g} |"
        )
    return "\n".join(lines) + "\n"


def _n_joints(result: TuningResult) -> int:
    return max((len(r["iae"]) for r in result.table if "iae" in r), default=0)
