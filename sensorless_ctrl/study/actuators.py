"""The paper's claims on a real actuator: maps over the torque loop × transport delay, and over joint stiffness.

At the identified conditions, each cell of a map is a Monte Carlo (the same draws as the region
map: seeds, link masses, disturbances, payload timing, the identified noise and offset ranges)
on a plant with an actuator (:mod:`sensorless_ctrl.drive`):

- the **drive map**: a first-order torque loop of bandwidth f (T_a = 1 / (2π f); 0: the ideal
  source) × a transport delay of d samples;
- the **stiffness map**: Spong's flexible joints of stiffness K on joints 1–4 (the wrist roll,
  whose link inertia is 4e-7 kg·m², stays rigid), a damping ratio :data:`FLEX_DAMPING_RATIO`
  at the start of the reference, the motors' inertias :data:`MOTOR_INERTIA_KGM2` known to the
  laws (as an armature: the rigid approximation a practitioner uses); K = inf is that rigid arm.

Per cell: each claim's verdict with its Wilson interval, the chattering amplitude (the tracking
error's high-frequency part, :class:`~sensorless_ctrl.metrics.Chattering`, RMS over the joints,
median over the runs) of the proposed scheme and of DO-CTC and their ratio, the torque's, and
the share of runs that diverged. The sentence is computed from the cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sensorless_ctrl.study.claims import PAPER_CLAIMS, verdicts
from sensorless_ctrl.study.config import StudyConfig, draw_conditions, noise_of, pairs
from sensorless_ctrl.study.paper import CLAIMS, DO, PATHS, STA
from sensorless_ctrl.study.runner import Runner, base_scenario

__all__ = [
    "FLEX_DAMPING_RATIO",
    "MOTOR_INERTIA_KGM2",
    "actuator_maps",
    "drive_overrides",
    "flexible_overrides",
    "map_sentence",
]

#: The flexible joints' motor inertias through the gear, B = N² J_m [kg·m²] (assumed: docs/actuators.md).
MOTOR_INERTIA_KGM2 = (0.1, 0.1, 0.05, 0.01, 1e-6)
#: The flexible joints' damping ratio D / (2 √(K μ)), μ = B m / (B + m).
FLEX_DAMPING_RATIO = 0.3


def drive_overrides(bandwidth_hz: float, delay: int) -> dict[str, Any]:
    """The scenario changes of a torque loop of ``bandwidth_hz`` (0: ideal) and ``delay`` samples."""
    if bandwidth_hz == 0 and delay == 0:
        return {}
    T = 0.0 if bandwidth_hz == 0 else 1.0 / (2.0 * np.pi * bandwidth_hz)
    return {
        "plant.actuator.enabled": True,
        "plant.actuator.time_constant_s": float(T),
        "plant.actuator.delay_samples": int(delay),
    }


def flexible_overrides(stiffness_nm_rad: float, link_inertia_kgm2: Sequence[float]) -> dict[str, Any]:
    """The scenario changes of flexible joints 1–4 of ``stiffness_nm_rad`` (inf: rigid, the motors an armature)."""
    B = np.asarray(MOTOR_INERTIA_KGM2, dtype=float)
    m = np.asarray(link_inertia_kgm2, dtype=float)
    K = np.array([stiffness_nm_rad] * 4 + [np.inf])
    mu = B * m / (B + m)
    D = np.where(np.isfinite(K), 2.0 * FLEX_DAMPING_RATIO * np.sqrt(np.where(np.isfinite(K), K, 0.0) * mu), 0.0)
    return {
        "plant.actuator.enabled": True,
        "plant.actuator.model_knows_armature": True,
        "plant.flexibility.enabled": True,
        "plant.flexibility.stiffness_nm_rad": [float(k) for k in K],
        "plant.flexibility.motor_inertia_kgm2": B.tolist(),
        "plant.flexibility.damping_nms_rad": [float(d) for d in D],
    }


def _link_inertia() -> list[float]:
    """The Catalyst's joint-space inertia's diagonal at the rose's start (for the damping ratio)."""
    import pinocchio as pin

    built = base_scenario("rose", STA).build()
    model = built.robot.model
    out: list[float] = np.diag(pin.crba(model, model.createData(), built.q0)).tolist()
    return out


def _chatter(records: Sequence[dict[str, Any]], label: str, key: str) -> float | None:
    """The median over a controller's finished runs of the RMS over joints of ``key`` (None: no run finished)."""
    values = [
        float(np.sqrt(np.mean(np.square(r["metrics"][key]))))
        for r in records
        if r["label"] == label and r["metrics"] is not None and r["metrics"].get(key) is not None
    ]
    return float(np.median(values)) if values else None


def _cell(records: list[dict[str, Any]], band: float, base_noise: float, **where: Any) -> dict[str, Any]:
    """One cell: verdicts, chattering of both controllers and their ratio, divergence."""
    out: dict[str, Any] = dict(where)
    out["verdicts"] = [
        {k: v[k] for k in ("path", "claim", "fraction", "ci_low", "ci_high", "n", "verdict")}
        for v in verdicts(records, band, noise_of(base_noise), together=True)
    ]
    for name, key in (("chatter_e_rad", "chatter_e_rad"), ("chatter_tau_nm", "chatter_tau_nm")):
        sta, do = _chatter(records, STA, key), _chatter(records, DO, key)
        out[name] = {"proposed": sta, "do_ctc": do, "ratio": None if not (sta and do) else sta / do}
    out["diverged"] = {
        lab: sum(1 for r in records if r["label"] == label and r["diverged"])
        / max(1, sum(1 for r in records if r["label"] == label))
        for lab, label in (("proposed", STA), ("do_ctc", DO))
    }
    return out


def actuator_cases(
    calibration: dict[str, Any], ident: dict[str, Any], config: StudyConfig
) -> tuple[list[dict[str, Any]], list[tuple[str, dict[str, Any]]]]:
    """The runs of :func:`actuator_maps` and its cells: (group, where) for each drive and each stiffness."""
    point = ident["identified"]
    noise_range, scale_range = tuple(point["noise_range_rad"]), tuple(point["offset_scale_range"])
    conds = draw_conditions(config, config.n_actuator, 47, noise_range, scale_range)
    paths = PATHS if not config.quick else ("rose",)
    cases, groups = [], []
    cells = [(bw, d) for bw in config.actuator_bandwidths_hz for d in config.actuator_delays]
    if config.actuator_cells == "extremes":
        slow = min((b for b in config.actuator_bandwidths_hz if b > 0), default=0.0)
        cells = [(0.0, 0), (slow, max(config.actuator_delays))]
    for bw, d in cells:
        group = f"actuator:bandwidth={bw:g},delay={d}"
        cases += pairs(group, conds, calibration, config.duration_s, paths, drive_overrides(bw, d))
        groups.append((group, {"bandwidth_hz": float(bw), "delay_samples": int(d)}))
    inertia = _link_inertia()
    for K in config.flex_stiffness_nm_rad:
        group = f"flexible:stiffness={K:g}"
        cases += pairs(group, conds, calibration, config.duration_s, paths, flexible_overrides(K, inertia))
        groups.append((group, {"stiffness_nm_rad": float(K)}))
    return cases, groups


def actuator_maps(
    runner: Runner,
    calibration: dict[str, Any],
    ident: dict[str, Any],
    config: StudyConfig,
    band: float,
    base_noise: float,
) -> dict[str, Any]:
    """Both maps at the identified conditions (see the module's docstring), and their sentence."""
    cases, groups = actuator_cases(calibration, ident, config)
    records = runner.run("actuator maps", cases)
    by_group: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_group.setdefault(r["group"], []).append(r)
    paths = PATHS if not config.quick else ("rose",)
    drive = [_cell(by_group[g], band, base_noise, **w) for g, w in groups if "bandwidth_hz" in w]
    flexible = [_cell(by_group[g], band, base_noise, **w) for g, w in groups if "stiffness_nm_rad" in w]
    return {
        "paths": list(paths),
        "n_conditions": config.n_actuator,
        "bandwidths_hz": list(config.actuator_bandwidths_hz),
        "delays_samples": list(config.actuator_delays),
        "stiffness_nm_rad": list(config.flex_stiffness_nm_rad),
        "motor_inertia_kgm2": list(MOTOR_INERTIA_KGM2),
        "damping_ratio": FLEX_DAMPING_RATIO,
        "band_rad": band,
        "drive": drive,
        "flexible": flexible,
        "runs": len(records),
        "summary": map_sentence(drive, flexible),
    }


def _holding(cell: dict[str, Any]) -> set[tuple[str, str]]:
    """The (path, claim) of the paper's claims that hold in a cell."""
    return {(v["path"], v["claim"]) for v in cell["verdicts"] if v["verdict"] == "holds" and v["claim"] in PAPER_CLAIMS}


def _statement(claim: str) -> str:
    """A claim in words, without its parenthesis (the report's tables give it whole)."""
    return CLAIMS[claim].split(" (")[0]


def _bandwidth(bw: float) -> str:
    return "the ideal source" if bw == 0 else f"{bw:g} Hz"


def map_sentence(drive: list[dict[str, Any]], flexible: list[dict[str, Any]]) -> str:
    """The maps' summary, computed from their cells."""
    if not drive:
        return "The actuator maps were not run."
    ideal = next((c for c in drive if c["bandwidth_hz"] == 0 and c["delay_samples"] == 0), None)
    if ideal is None:
        return "The drive map has no ideal cell (bandwidth 0, no delay) to compare with."
    kept = _holding(ideal)
    parts = []
    if not kept:
        parts.append("None of the paper's claims holds on the ideal plant in this map's runs, so none can be followed.")
    else:
        names = "; ".join(f"{p}: {_statement(c)}" for p, c in sorted(kept))
        # Per delay: the lowest bandwidth down to which (from the fastest) every one still holds.
        reach = []
        for d in sorted({c["delay_samples"] for c in drive}):
            row = sorted(
                (c for c in drive if c["delay_samples"] == d),
                key=lambda c: -np.inf if c["bandwidth_hz"] == 0 else -c["bandwidth_hz"],
            )
            lowest = None
            for c in row:
                if kept <= _holding(c):
                    lowest = c["bandwidth_hz"]
                else:
                    break
            reach.append(
                f"{d} sample{'s' if d != 1 else ''}: "
                + ("nowhere" if lowest is None else f"down to {_bandwidth(lowest)}")
            )
        first = [
            (c, sorted(kept - _holding(c)))
            for c in sorted(
                drive, key=lambda c: (c["delay_samples"], -c["bandwidth_hz"] if c["bandwidth_hz"] else -np.inf)
            )
            if kept - _holding(c)
        ]
        lost = ""
        if first:
            c, gone = first[0]
            names_gone = "; ".join(f"{p}: {_statement(k)}" for p, k in gone[:2])
            lost = (
                f" The first to fail (smallest delay, then highest bandwidth) is {names_gone}, at "
                f"{_bandwidth(c['bandwidth_hz'])} with {c['delay_samples']} samples of delay."
            )
        parts.append(
            f"The claims that hold on the ideal plant ({names}) all still hold, by transport delay: "
            + "; ".join(reach)
            + "."
            + lost
        )
    ratios = [c["chatter_e_rad"]["ratio"] for c in drive if c["chatter_e_rad"]["ratio"] is not None]
    if ratios:
        more = sum(1 for r in ratios if r > 1.0)
        parts.append(
            f"The proposed scheme's tracking error chatters more than DO-CTC's in {more} of {len(ratios)} cells "
            f"(median high-frequency amplitude ratio {min(ratios):.2g} to {max(ratios):.2g}; "
            f"{ideal['chatter_e_rad']['ratio']:.2g} on the ideal plant)."
            if ideal["chatter_e_rad"]["ratio"] is not None
            else f"The proposed scheme chatters more than DO-CTC in {more} of {len(ratios)} cells."
        )
    diverged = [
        f"{_bandwidth(c['bandwidth_hz'])}, {c['delay_samples']} samples ("
        f"{100 * c['diverged']['proposed']:.0f} % of the proposed scheme's runs, "
        f"{100 * c['diverged']['do_ctc']:.0f} % of DO-CTC's)"
        for c in drive
        if c["diverged"]["proposed"] > 0 or c["diverged"]["do_ctc"] > 0
    ]
    parts.append("Runs diverge at " + "; ".join(diverged) + "." if diverged else "No run of the drive map diverges.")
    if flexible:
        rigid = next((c for c in flexible if not np.isfinite(c["stiffness_nm_rad"])), None)
        if rigid is not None:
            kept_r = _holding(rigid)
            soft = sorted(
                (c for c in flexible if np.isfinite(c["stiffness_nm_rad"])), key=lambda c: -c["stiffness_nm_rad"]
            )
            lowest = None
            for c in soft:
                if kept_r <= _holding(c):
                    lowest = c["stiffness_nm_rad"]
                else:
                    break
            n_r = len(kept_r)
            if n_r == 0:
                parts.append(
                    "None of the paper's claims holds on the rigid arm with the stiffness map's motor inertias, so "
                    "that map follows none."
                )
            else:
                where = "at no stiffness of the map" if lowest is None else f"down to K = {lowest:g} N·m/rad"
                these = "the claim" if n_r == 1 else f"the {n_r} claims"
                parts.append(
                    f"On flexible joints (damping ratio {FLEX_DAMPING_RATIO:g}), {these} holding on the rigid arm with "
                    f"the same motor inertias still hold{'s' if n_r == 1 else ''} {where}."
                )
        flex_div = [c for c in flexible if c["diverged"]["proposed"] > 0 or c["diverged"]["do_ctc"] > 0]
        if flex_div:
            parts.append(
                "Flexible runs diverge at K = "
                + ", ".join(
                    f"{c['stiffness_nm_rad']:g} N·m/rad ({100 * c['diverged']['proposed']:.0f} % proposed, "
                    f"{100 * c['diverged']['do_ctc']:.0f} % DO-CTC)"
                    for c in flex_div
                )
                + "."
            )
    return " ".join(parts)
