"""The reproduction study: calibrate the paper's unstated conditions on its baseline, predict, then test its claims.

The paper (SPEC §8–9) does not state its initial state, disturbance amplitudes, noise level or
the units of its Table 4. The study treats them as unknowns:

1. **Calibration.** On the paper's geometry (``repro_*`` scenarios), the per-joint initial offsets
   are fitted to the paper's DO-CTC row of Table 4 (the rose), under each reading of the units
   (rad·s or deg·s) and of the start (free offsets inside the joint limits, or at rest at the home
   configuration q = 0). Under DO-CTC the error dynamics are close to linear, so the IAE of joint j
   is close to b_j + k_j |e0_j|; the fit is a per-joint secant iteration on that relation, with
   simulations, not the approximation, giving every value. The band inside which the fitted DO-CTC
   stays from 2 s on is the calibrated convergence band (the paper's "about 2 s").
2. **Prediction.** The proposed scheme (super-twisting + Levant differentiator) is run under the
   best-supported calibrated conditions: its IAE row is a prediction of the paper's, compared joint
   by joint.
3. **Verdicts over conditions.** Each claim is evaluated on a Monte Carlo over what the paper leaves
   open (noise seed, link-mass factors within ±10 %, offset size, disturbance amplitude, payload
   timing), on the compiled engine; a verdict is a fraction of runs with a Wilson interval.
4. **Sensitivity** of each verdict to the convergence band, the noise amplitude and the offset size.
5. **Failure analysis** of DO-CTC on the differentiator: divergence times, the variants that remove
   the divergence, and the stable region over noise amplitude × differentiator L.

Every number the report states is computed here and stored in the output folder. The link-mass
factors are drawn per condition (one compiled library serves every plant mass: the inertias are
an input of the engine).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl._workers import WorkerPool, interruptible, signal_of, worker_count
from sensorless_ctrl.controllers.do_ctc import DisturbanceObserverCTC
from sensorless_ctrl.errors import Interrupted, SensorlessCtrlError
from sensorless_ctrl.outputs import ResumableFolder, write_text_atomic
from sensorless_ctrl.paper import CLAIMS, DO, DO_LEVANT, PAPER_TABLE4, PATHS, STA
from sensorless_ctrl.progress import Progress, reporter
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.stats import wilson_interval

__all__ = [
    "CLAIMS",
    "HYPOTHESES",
    "PAPER_TABLE4",
    "StudyConfig",
    "claim_outcomes",
    "run_study",
    "verdict_of",
]

#: Readings of the unstated units and start: name → (IAE scale to the paper's units, start).
HYPOTHESES = {
    "rad_free": (1.0, "free"),
    "deg_free": (180.0 / np.pi, "free"),
    "rad_home": (1.0, "home"),
    "deg_home": (180.0 / np.pi, "home"),
}
BANDS_RAD = (1e-3, 2e-3, 3e-3, 4e-3, 5e-3)
T_STEADY_S = 3.0
#: Window of the stored |e| envelope (max over each window) [s]; the convergence times of the verdicts use it.
ENVELOPE_WINDOW_S = 0.02
_CONTROLLER_FILES = {STA: "super_twisting", DO: "do_ctc", DO_LEVANT: "do_ctc"}


@dataclass(frozen=True)
class StudyConfig:
    """Sizes of the study.

    Attributes:
        quick: The reduced study (fewer runs; failure runs shortened).
        n_monte_carlo: Runs per path and controller in the Monte Carlo.
        n_sensitivity: Runs per level in each sensitivity scan.
        duration_s: Duration of the calibration, prediction and Monte Carlo runs [s].
        failure_duration_s: Duration of the failure-analysis runs [s].
        noise_levels: Position-noise bounds of the sensitivity scan [rad].
        offset_scales: Offset factors of the sensitivity scan (times the calibrated offsets).
        map_noise: Noise bounds of the stability map [rad].
        map_L_factors: Factors on Table 2's L of the stability map.
        seed: Seed of every draw.
    """

    quick: bool = False
    n_monte_carlo: int = 200
    n_sensitivity: int = 25
    duration_s: float = 10.0
    failure_duration_s: float = 6.0
    noise_levels: tuple[float, ...] = (1e-5, 3e-5, 1e-4, 3e-4)
    offset_scales: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
    map_noise: tuple[float, ...] = (0.0, 1e-5, 3e-5, 1e-4)
    map_L_factors: tuple[float, ...] = (1.0, 4.0, 20.0, 100.0)
    seed: int = 2025

    @classmethod
    def reduced(cls) -> StudyConfig:
        """The ``--quick`` study: the same stages with fewer runs."""
        return cls(
            quick=True,
            n_monte_carlo=24,
            n_sensitivity=6,
            failure_duration_s=4.0,
            noise_levels=(1e-5, 1e-4),
            offset_scales=(0.5, 2.0),
            map_noise=(0.0, 1e-4),
            map_L_factors=(1.0, 20.0),
        )


# ------------------------------------------------------------------ cases
def base_scenario(path: str, label: str) -> Scenario:
    """The paper-geometry scenario of a path and controller label, on the compiled engine."""
    scenario = load_scenario(PAPER_SCENARIO_DIR / f"repro_{path}_{_CONTROLLER_FILES[label]}.toml")
    changes: dict[str, Any] = {"engine": "compiled", "metrics.t_settle_s": T_STEADY_S}
    if label == DO_LEVANT:
        changes.update({"observer.name": "levant", "observer.params": {}})
    return scenario.with_overrides(changes)


def _case(group: str, path: str, label: str, overrides: dict[str, Any], **info: Any) -> dict[str, Any]:
    body = {"group": group, "path": path, "label": label, "overrides": overrides, "info": info}
    key = hashlib.sha256(json.dumps(body, sort_keys=True, default=float).encode()).hexdigest()[:16]
    return {**body, "key": key}


def _run_case(case: dict[str, Any], cache: dict[str, Any]) -> dict[str, Any]:
    """Run one case (in a worker): its metrics, convergence times per band and |e| envelope."""
    from sensorless_ctrl.errors import SimulationDivergedError
    from sensorless_ctrl.metrics import compute_metrics, convergence_time

    start = time.perf_counter()
    record: dict[str, Any] = {k: case[k] for k in ("key", "group", "path", "label", "info")}
    record.update(diverged=False, diverged_at_s=None, error="", metrics=None)
    try:
        scenario = base_scenario(case["path"], case["label"]).with_overrides(case["overrides"])
        result = scenario.run(cache=cache)
    except SimulationDivergedError as exc:
        record.update(diverged=True, diverged_at_s=float(exc.time_s), error=str(exc))
    except SensorlessCtrlError as exc:
        record["error"] = f"{type(exc).__name__}: {exc}"
    else:
        m = compute_metrics(result, BANDS_RAD[-1], T_STEADY_S).to_dict()
        t, e = result.t_s, result.e
        m["convergence_by_band"] = {
            f"{b:g}": [None if not np.isfinite(x) else float(x) for x in convergence_time(t, e, b)] for b in BANDS_RAD
        }
        after2 = t >= 2.0
        m["band_held_after_2s"] = float(np.abs(e[after2]).max()) if after2.any() else None
        m["theta0_d"] = result.qd[0].tolist()
        step = max(1, round(ENVELOPE_WINDOW_S / (t[1] - t[0])))
        n = (len(t) - 1) // step
        window = np.abs(e[1 : 1 + n * step]).reshape(n, step, -1).max(axis=1)  # max |e| over each window
        record["envelope"] = np.vstack([np.abs(e[:1]), window]).round(8).tolist()
        record["envelope_t"] = np.append(t[0], t[step : 1 + n * step : step]).round(6).tolist()
        record["metrics"] = m
    record["wall_s"] = time.perf_counter() - start
    return record


_CACHE: dict[str, Any] = {}


def _worker(case: dict[str, Any]) -> dict[str, Any]:
    return _run_case(case, _CACHE)


class _Runner:
    """Runs cases on worker processes, keeps every finished record on disk, and resumes from it."""

    def __init__(self, folder: Path, workers: int, progress: Callable[[str, float], None] | None) -> None:
        self.folder = folder
        self.workers = workers
        self.progress = progress
        self.records_dir = folder / "runs"
        self.records_dir.mkdir(parents=True, exist_ok=True)
        self.pool: WorkerPool | None = None

    def _file(self, key: str) -> Path:
        return self.records_dir / f"{key}.json"

    def _stored(self, key: str) -> dict[str, Any] | None:
        """The finished record of ``key``; None if there is none or it is damaged (it is run again)."""
        try:
            record = json.loads(self._file(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return record if isinstance(record, dict) and record.get("key") == key else None

    def __enter__(self) -> _Runner:
        if self.workers > 1:
            self.pool = WorkerPool(self.workers)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None:  # on an exception the workers are killed; what is on disk stays
            self.pool.__exit__(*exc)

    def run(self, stage: str, cases: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        todo = []
        for c in cases:
            record = self._stored(c["key"])
            if record is not None:
                out[c["key"]] = record
            else:
                todo.append(c)
        total = len(cases)

        def store(record: dict[str, Any]) -> None:
            write_text_atomic(self._file(record["key"]), json.dumps(record))
            out[record["key"]] = record
            if self.progress is not None:
                self.progress(stage, len(out) / total)

        if self.pool is None:
            for c in todo:
                store(_run_case(c, _CACHE))
        else:
            futures = {self.pool.submit(_worker, c) for c in todo}
            while futures:
                done, futures = wait(futures, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    store(fut.result())
        if self.progress is not None:
            self.progress(stage, 1.0)
        return [out[c["key"]] for c in cases]


# ------------------------------------------------------------ calibration
def _offset_bounds(theta0_d: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    from sensorless_ctrl.robot import load_robot

    robot = load_robot("catalyst5")
    return robot.lower + margin - theta0_d, robot.upper - margin - theta0_d


def _signed(magnitude: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Offsets of the given sizes, on the side of the reference start with more room, clipped inside."""
    side = np.where(high >= -low, 1.0, -1.0)
    return np.asarray(np.clip(side * magnitude, low, high))


def calibrate(runner: _Runner, config: StudyConfig) -> dict[str, Any]:
    """Fit the initial offsets to the paper's DO-CTC row under each reading; returns the calibration."""
    path = "rose"
    target_rad = np.asarray(PAPER_TABLE4[DO])
    base = base_scenario(path, DO)
    margin = base.spec.reference.margin_rad
    common = {"duration_s": config.duration_s}
    zero = runner.run("calibration", [_case("calibration", path, DO, {**common, "initial.offset_rad": 0.0})])[0]
    if zero["metrics"] is None:
        raise SensorlessCtrlError(f"the calibration run at zero offset failed: {zero['error']}")
    theta0_d = np.asarray(zero["metrics"]["theta0_d"])
    low, high = _offset_bounds(theta0_d, margin)
    b = np.asarray(zero["metrics"]["iae"])
    controller = base.build().controller
    assert isinstance(controller, DisturbanceObserverCTC)  # the base scenario is DO-CTC's
    kp, kv = np.asarray(controller.kp), np.asarray(controller.kv)
    fits: dict[str, Any] = {}
    for name, (scale, start) in HYPOTHESES.items():
        target = target_rad / scale  # the paper's row in rad·s under this reading
        history = []
        if start == "home":
            offsets = np.clip(-theta0_d, low, high)
            rec = runner.run(
                "calibration",
                [_case("calibration", path, DO, {**common, "initial.offset_rad": offsets.tolist()}, hypothesis=name)],
            )[0]
            history.append((offsets, rec))
        else:
            mag = np.clip((target - b) * kp / kv, 0.0, None)  # the linear estimate IAE ≈ b + |e0| Kv/Kp
            offsets = _signed(mag, low, high)
            for it in range(4):
                rec = runner.run(
                    "calibration",
                    [
                        _case(
                            "calibration",
                            path,
                            DO,
                            {**common, "initial.offset_rad": offsets.tolist()},
                            hypothesis=name,
                            it=it,
                        )
                    ],
                )[0]
                history.append((offsets, rec))
                if rec["metrics"] is None:
                    break
                iae = np.asarray(rec["metrics"]["iae"])
                slope = np.where(np.abs(offsets) > 1e-9, (iae - b) / np.maximum(np.abs(offsets), 1e-9), kv / kp)
                mag = np.clip((target - b) / np.maximum(slope, 1e-9), 0.0, None)
                offsets = _signed(mag, low, high)
        offsets, rec = history[-1]
        if rec["metrics"] is None:
            fits[name] = {"offsets_rad": offsets.tolist(), "failed": rec["error"]}
            continue
        fitted = np.asarray(rec["metrics"]["iae"]) * scale
        rel = (fitted - target_rad) / target_rad
        at_limit = (np.abs(offsets - low) < 1e-6) | (np.abs(offsets - high) < 1e-6)
        fits[name] = {
            "units": "rad·s" if scale == 1.0 else "deg·s",
            "start": start,
            "offsets_rad": offsets.tolist(),
            "offset_at_limit": at_limit.tolist(),
            "fitted_do_ctc": fitted.tolist(),
            "rel_error": rel.tolist(),
            "rms_rel_error": float(np.sqrt(np.mean(rel**2))),
            "band_held_after_2s_rad": rec["metrics"]["band_held_after_2s"],
            "iterations": len(history),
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
            "noise": "the scenario's bound, varied in the sensitivity scan",
        },
    }


def predict(runner: _Runner, calibration: dict[str, Any], config: StudyConfig) -> list[dict[str, Any]]:
    """The proposed scheme under the calibrated conditions (every reading); rows per joint for the best one."""
    path = calibration["path"]
    cases = []
    for name, fit in calibration["hypotheses"].items():
        if "failed" not in fit:
            over = {"duration_s": config.duration_s, "initial.offset_rad": fit["offsets_rad"]}
            cases.append(_case("prediction", path, STA, over, hypothesis=name))
    records = runner.run("prediction", cases)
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


# ------------------------------------------------------------ Monte Carlo
def _conditions(config: StudyConfig, n: int, salt: int) -> list[dict[str, float]]:
    """N draws of (seed, link-mass factors, offset scale, disturbance scale, payload time), seeded."""
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=8, seed=np.random.default_rng(config.seed + salt)).random(n)
    seeds = np.random.SeedSequence(config.seed + salt).generate_state(n, dtype=np.uint32)
    return [
        {
            "seed": int(seeds[i]),
            "mass_factors": (0.9 + 0.2 * unit[i, :5]).tolist(),
            "offset_scale": float(0.5 + unit[i, 5]),
            "disturbance_scale": float(2.0 * unit[i, 6]),
            "payload_time_s": float(1.0 + 2.0 * unit[i, 7]),
        }
        for i in range(n)
    ]


def _overrides(
    path: str, label: str, cond: dict[str, Any], calibration: dict[str, Any], duration_s: float
) -> dict[str, Any]:
    base = base_scenario(path, label)
    t1 = cond["payload_time_s"]
    out: dict[str, Any] = {
        "duration_s": duration_s,
        "seed": int(cond["seed"]),
        "plant.mass_factors": list(cond["mass_factors"]),
        "initial.offset_rad": (np.asarray(calibration["offsets_rad"]) * cond["offset_scale"]).tolist(),
        "plant.payload.times_s": [0.0, t1, t1 + 4.0],
        "plant.disturbance": [
            {**term, "amplitude_nm": (np.asarray(term["amplitude_nm"]) * cond["disturbance_scale"]).tolist()}
            for term in base.data["plant"]["disturbance"]
        ],
    }
    for key in ("noise_amplitude", "L_factor", "gain_factor"):
        if key in cond:
            if key == "noise_amplitude":
                out["plant.noise.amplitude"] = cond[key]
            elif key == "L_factor":
                from sensorless_ctrl.observers.levant import PAPER_TABLE2

                out["observer.params"] = {"L": (np.asarray(PAPER_TABLE2["L"]) * cond[key]).tolist()}
            else:
                from sensorless_ctrl.controllers.do_ctc import PAPER_DOCTC_GAINS

                out["controller.params"] = {
                    k: (np.asarray(v) / cond[key]).tolist() for k, v in PAPER_DOCTC_GAINS.items()
                }
    return out


def _pairs(
    group: str, conds: list[dict[str, Any]], calibration: dict[str, Any], duration_s: float
) -> list[dict[str, Any]]:
    cases = []
    for path in PATHS:
        for i, cond in enumerate(conds):
            for label in (STA, DO):
                over = _overrides(path, label, cond, calibration, duration_s)
                cases.append(_case(group, path, label, over, index=i, **cond))
    return cases


# ----------------------------------------------------------------- claims
def _conv_from_envelope(rec: dict[str, Any], band: float) -> float:
    """Worst joint's convergence time at ``band`` from the stored |e| envelope (to ENVELOPE_WINDOW_S).

    The envelope's first row is |e(0)|; row k > 0 is the largest |e| over the window ending at
    ``envelope_t[k]``: the run has converged at the end of the last window with an excursion.
    """
    env = np.asarray(rec["envelope"])
    t = np.asarray(rec["envelope_t"])
    outside = np.asarray((env > band).any(axis=1))
    if not outside.any():
        return float(t[0])
    if bool(outside[-1]):
        return np.inf
    return float(t[np.flatnonzero(outside)[-1]])


def claim_outcomes(sta: dict[str, Any], do: dict[str, Any], band: float, noise_bound: float) -> dict[str, bool | None]:
    """Each claim's outcome (True/False) for one pair of runs under identical conditions.

    A diverged or failed run of a controller counts against that controller's claims
    (it converges never, its IAE is infinite); None where the claim cannot be judged.
    """
    ms, md = sta.get("metrics"), do.get("metrics")
    inf5 = [np.inf] * 5
    iae_s = np.asarray(ms["iae"] if ms else inf5, dtype=float)
    iae_d = np.asarray(md["iae"] if md else inf5, dtype=float)
    t_s = _conv_from_envelope(sta, band) if ms else np.inf
    t_d = _conv_from_envelope(do, band) if md else np.inf
    out: dict[str, bool | None] = {
        "lower_iae_4_of_5": int(np.sum(iae_s < iae_d)) >= 4,
        "converges_first": bool(t_s < t_d),
        "converges_by_1_25s": bool(t_s <= 1.5),
        "do_ctc_about_2s": bool(1.5 <= t_d <= 2.5),
        "estimation_converges": bool(ms is not None and max(ms["rms_est_q_after"]) <= 5 * max(noise_bound, 1e-12)),
        "lower_effort": None if not (ms and md) else bool(sum(ms["effort"]) < sum(md["effort"])),
        "steady_state_4_of_5": None
        if not (ms and md)
        else int(np.sum(np.asarray(ms["rms_after"]) < np.asarray(md["rms_after"]))) >= 4,
    }
    return out


def verdict_of(successes: int, n: int) -> dict[str, Any]:
    """Fraction, Wilson interval and the word for it."""
    low, high = wilson_interval(successes, n)
    word = "holds" if low >= 0.5 else ("does not hold" if high <= 0.5 else "undecided")
    return {"fraction": successes / n, "ci_low": low, "ci_high": high, "n": n, "successes": successes, "verdict": word}


def _paired(records: Sequence[dict[str, Any]]) -> dict[tuple[str, int], dict[str, dict[str, Any]]]:
    pairs: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for r in records:
        pairs.setdefault((r["path"], r["info"]["index"]), {})[r["label"]] = r
    return pairs


def verdicts(
    records: Sequence[dict[str, Any]], band: float, noise_of: Callable[[dict[str, Any]], float]
) -> list[dict[str, Any]]:
    """One verdict per claim and path, recomputable from the stored per-run records."""
    out = []
    pairs = _paired(records)
    for path in PATHS:
        per_claim: dict[str, list[bool]] = {c: [] for c in CLAIMS}
        for (p, _), pair in sorted(pairs.items()):
            if p != path or STA not in pair or DO not in pair:
                continue
            outcome = claim_outcomes(pair[STA], pair[DO], band, noise_of(pair[STA]))
            for c, v in outcome.items():
                if v is not None:
                    per_claim[c].append(v)
        for claim, values in per_claim.items():
            if not values:
                continue
            verdict = verdict_of(int(sum(values)), len(values))
            out.append(
                {
                    "claim": claim,
                    "statement": CLAIMS[claim],
                    "path": path,
                    **verdict,
                    "method": f"Monte Carlo over seeds, link masses, offset size, disturbance amplitude and payload "
                    f"timing; Wilson 95 % interval; band {band * 1e3:.3g} mrad",
                }
            )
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


def _noise_of(base_noise: float) -> Callable[[dict[str, Any]], float]:
    return lambda rec: float(rec["info"].get("noise_amplitude", base_noise))


def run_study(
    out_dir: str | Path,
    config: StudyConfig | None = None,
    workers: int | None = None,
    force: bool = False,
    show_progress: bool = False,
    progress: Progress | None = None,
) -> StudyResult:
    """Run the whole study into ``out_dir`` (see the module docstring).

    The runs are kept in ``.NAME.partial`` beside ``out_dir`` as they finish; an interrupted study
    started again with the same configuration resumes from them, and the folder is moved into
    place once the report is written. Progress goes to ``progress(fraction, detail)``, or to a
    bar on stderr with ``show_progress``.

    Raises:
        InvalidParameterError: ``out_dir`` exists and ``force`` is false, or ``workers`` < 1.
    """
    config = config or StudyConfig()
    out_dir = Path(out_dir)
    worker_count(workers, 1)
    workers = (os.cpu_count() or 1) if workers is None else workers
    start = time.perf_counter()
    folder = ResumableFolder(out_dir, force, name="out_dir")
    with interruptible(), folder:
        work = folder.path
        stamp = json.dumps(asdict(config), sort_keys=True)
        if not (work / "config.json").is_file() or (work / "config.json").read_text() != stamp:
            shutil.rmtree(work / "runs", ignore_errors=True)  # another configuration's runs
        write_text_atomic(work / "config.json", stamp)
        try:
            result = _study(work, out_dir, config, workers, reporter("stage", progress, show_progress), start)
        except KeyboardInterrupt as exc:
            n = len(list((work / "runs").glob("*.json")))
            kept = f"kept {n} finished runs in {work}; the same command again resumes from them"
            raise Interrupted(signal_of(exc), kept) from None
        folder.commit()
    return result


def _study(work: Path, out_dir: Path, config: StudyConfig, workers: int, bar: Any, start: float) -> StudyResult:
    stages = ["calibration", "prediction", "monte carlo", "sensitivity", "failures"]

    def progress(stage: str, fraction: float) -> None:
        i = stages.index(stage)
        bar.update((i + fraction) / len(stages), stage)

    base_noise = base_scenario("rose", STA).spec.plant.noise.amplitude
    with _Runner(work, workers, progress) as runner:
        calibration = calibrate(runner, config)
        prediction = predict(runner, calibration, config)
        band = float(calibration["band_rad"])
        mc = runner.run(
            "monte carlo",
            _pairs("montecarlo", _conditions(config, config.n_monte_carlo, 11), calibration, config.duration_s),
        )
        verdict_list = verdicts(mc, band, _noise_of(base_noise))
        sens_cases = []
        conds = _conditions(config, config.n_sensitivity, 23)
        for factor, levels in (("noise_amplitude", config.noise_levels), ("offset_scale", config.offset_scales)):
            for level in levels:
                cs = [{**c, factor: float(level)} for c in conds]
                for case in _pairs(f"sensitivity:{factor}={level:g}", cs, calibration, config.duration_s):
                    sens_cases.append(case)
        sens_records = runner.run("sensitivity", sens_cases)
        sensitivity = _sensitivity(mc, sens_records, band, base_noise, config)
        failures = _failures(runner, calibration, config)
    result = StudyResult(out_dir, calibration, prediction, verdict_list, sensitivity, failures, 0.0)
    result.counts = {"monte_carlo_runs": len(mc), "sensitivity_runs": len(sens_records)}
    from sensorless_ctrl.reproduction_report import write_outputs

    result.wall_s = time.perf_counter() - start
    write_outputs(result, work, mc, sens_records, config)
    bar.close()
    return result


def _sensitivity(
    mc: list[dict[str, Any]], sens_records: list[dict[str, Any]], band: float, base_noise: float, config: StudyConfig
) -> list[dict[str, Any]]:
    rows = []
    for b in BANDS_RAD + (band,):
        for v in verdicts(mc, b, _noise_of(base_noise)):
            if v["claim"] in ("converges_first", "converges_by_1_25s", "do_ctc_about_2s"):
                rows.append({"factor": "band_rad", "level": b, **_short(v)})
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in sens_records:
        groups.setdefault(r["group"], []).append(r)
    for group, recs in groups.items():
        factor, level = group.split(":", 1)[1].split("=")
        for v in verdicts(recs, band, _noise_of(base_noise)):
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
                        "claim": f"median worst-joint RMS error after 3 s [rad], {label}",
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


def _failures(runner: _Runner, calibration: dict[str, Any], config: StudyConfig) -> dict[str, Any]:
    """DO-CTC on the differentiator: divergence, the variants that remove it, and a stability map."""
    nominal = {
        "seed": config.seed,
        "mass_factors": np.broadcast_to(base_scenario("rose", DO_LEVANT).data["plant"]["mass_factors"], (5,)).tolist(),
        "offset_scale": 1.0,
        "disturbance_scale": 1.0,
        "payload_time_s": 2.0,
    }
    variants = {
        "as calibrated": {},
        "no noise": {"noise_amplitude": 0.0},
        "noise 1e-5 rad": {"noise_amplitude": 1e-5},
        "zero offset": {"offset_scale": 0.0},
        "L x 20": {"L_factor": 20.0},
        "Kp, Kv / 10": {"gain_factor": 10.0},
    }
    cases = []
    for path in PATHS:
        for name, change in variants.items():
            cond = {**nominal, **change}
            over = _overrides(path, DO_LEVANT, cond, calibration, config.failure_duration_s)
            cases.append(_case("failure", path, DO_LEVANT, over, variant=name, **cond))
    grid = []
    for noise in config.map_noise:
        for lf in config.map_L_factors:
            cond = {**nominal, "noise_amplitude": float(noise), "L_factor": float(lf)}
            over = _overrides("rose", DO_LEVANT, cond, calibration, config.failure_duration_s)
            grid.append(_case("failure-map", "rose", DO_LEVANT, over, **cond))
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
