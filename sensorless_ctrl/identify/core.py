"""Identification end to end: a log in, the identified parameters, URDF, scenario and report out."""

from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import InvalidParameterError, RobotLoadError
from sensorless_ctrl.identify.data import Log, derivatives, parallel_filter
from sensorless_ctrl.identify.estimate import LeastSquares, consistent, least_squares, pseudo_inertia
from sensorless_ctrl.identify.regressor import (
    COULOMB_SMOOTHING_RAD_S,
    BaseParameters,
    base_parameters,
    regressor,
    robot_parameters,
    robot_with_parameters,
)
from sensorless_ctrl.outputs import write_text_atomic
from sensorless_ctrl.robot import Robot

__all__ = ["METHODS", "Identification", "identify", "urdf_of", "write_urdf"]

#: The estimators of :func:`identify`.
METHODS = ("ols", "wls", "consistent")
#: A base parameter counts as identified when its relative standard deviation is below this.
IDENTIFIED_RELATIVE_STD = 0.05


@dataclass
class Identification:
    """What :func:`identify` found.

    Attributes:
        robot: The CAD arm (its description's inertias).
        base: The base parameter set.
        method: ``"ols"``, ``"wls"`` or ``"consistent"``.
        estimator: How v and a were estimated.
        cutoff_hz: The low-pass of the parallel filter (and of the zero-phase estimate) [Hz].
        fit: The least-squares fit of the base parameters (weighted for wls and consistent).
        pi: Every standard parameter: the consistent estimate, else the CAD values moved the
            least (in least squares) to have the fitted base parameters.
        beta: The base parameters of ``pi``.
        consistent_facts: The SDP's status, solve time and smallest pseudo-inertia eigenvalue.
        fit_rms: The torque residual's RMS per joint on the fitted part [N·m].
        holdout_rms: The same on the held-out part (None without one).
        holdout: Held-out time, measured and predicted filtered torque (for the figure).
        wall_s: Seconds taken.
    """

    robot: Robot
    base: BaseParameters
    method: str
    estimator: str
    cutoff_hz: float
    fit: LeastSquares
    pi: np.ndarray
    beta: np.ndarray
    consistent_facts: dict[str, Any] = field(default_factory=dict)
    fit_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    holdout_rms: np.ndarray | None = None
    holdout: dict[str, np.ndarray] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def identified(self) -> np.ndarray:
        """Which base parameters the data identifies (relative standard deviation under 5 %)."""
        out: np.ndarray = self.fit.relative_std < IDENTIFIED_RELATIVE_STD
        return out

    def identified_robot(self) -> Robot:
        """The arm with the identified inertias and armature."""
        return robot_with_parameters(self.robot, self.pi)

    def min_pseudo_inertia_eigenvalues(self) -> np.ndarray:
        """Per link, the smallest eigenvalue of its identified pseudo-inertia (≥ 0: physically consistent)."""
        return np.array(
            [np.linalg.eigvalsh(pseudo_inertia(self.pi[10 * k : 10 * k + 10])).min() for k in range(self.robot.nv)]
        )

    def to_dict(self) -> dict[str, Any]:
        """``identified.json``'s content."""
        nv = self.robot.nv
        std = {lab: float(s) for lab, s in zip(self.base.labels(), self.fit.std)}
        return {
            "robot": self.robot.name,
            "method": self.method,
            "estimator": self.estimator,
            "cutoff_hz": self.cutoff_hz,
            "base": {
                "rank": self.base.rank,
                "parameters": len(self.base.names),
                "tolerance": self.base.tolerance,
                "labels": self.base.labels(),
                "estimate": self.beta.tolist(),
                "least_squares": self.fit.beta.tolist(),
                "std": list(std.values()),
                "relative_std": [float(x) for x in self.fit.relative_std],
                "identified": [bool(x) for x in self.identified],
            },
            "standard": {name: float(v) for name, v in zip(self.base.names, self.pi)},
            "friction": {
                "viscous": self.pi[10 * nv : 11 * nv].tolist(),
                "coulomb_nm": self.pi[11 * nv : 12 * nv].tolist(),
                "coulomb_smoothing_rad_s": COULOMB_SMOOTHING_RAD_S,
            },
            "armature_kgm2": self.pi[12 * nv :].tolist(),
            "residual_std_nm": self.fit.sigma.tolist(),
            "fit_rms_nm": self.fit_rms.tolist(),
            "holdout_rms_nm": None if self.holdout_rms is None else self.holdout_rms.tolist(),
            "pseudo_inertia_min_eigenvalue": self.min_pseudo_inertia_eigenvalues().tolist(),
            "consistent": self.consistent_facts,
            "wall_s": self.wall_s,
        }

    def write(self, out: str | Path, scenario: Any | None = None) -> dict[str, Path]:
        """Write identified.json, identified.urdf, a scenario on the identified model, report.md and figures.

        Args:
            out: The folder (created).
            scenario: A :class:`~sensorless_ctrl.scenario.Scenario` whose laws are given the identified
                model in ``identified_scenario.toml`` (default: none written).
        """
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"json": out / "identified.json"}
        write_text_atomic(paths["json"], json.dumps(self.to_dict(), indent=1) + "\n")
        notes = []
        try:
            paths["urdf"] = write_urdf(
                urdf_of(self.robot), self.robot, self.identified_robot(), out / "identified.urdf"
            )
        except RobotLoadError as exc:  # said in the report: the parameters are in identified.json
            notes.append(f"No identified URDF (nor a scenario on it): {exc}.")
        if scenario is not None and "urdf" in paths:
            over = {
                "robot.model": "identified.urdf",  # beside the scenario file, relative to it
                "robot.model_armature_kgm2": self.pi[12 * self.robot.nv :].tolist(),
            }
            paths["scenario"] = out / "identified_scenario.toml"
            scenario.with_overrides(over).write_toml(paths["scenario"])
        paths.update(self._figures(out))
        paths["report"] = out / "report.md"
        write_text_atomic(paths["report"], self.report(notes))
        return paths

    def report(self, notes: list[str] | None = None) -> str:
        """The report's Markdown: every number from this identification (and ``notes``, said as they are)."""
        n_id = int(self.identified.sum())
        lines = [
            f"# Identification of {self.robot.name}",
            "",
            f"Method **{self.method}**, velocities and accelerations by **{self.estimator}**, parallel filter "
            f"{self.cutoff_hz:g} Hz; {self.fit.rows} equations; {self.wall_s:.1f} s.",
            "",
            f"Base parameters: {self.base.rank} of {len(self.base.names)} standard ones (numerical rank, QR with "
            f"column pivoting, tolerance {self.base.tolerance:g}); {n_id} identified (relative standard deviation "
            f"under {100 * IDENTIFIED_RELATIVE_STD:g} %).",
            "",
            "| joint | residual std [N·m] | fit RMS [N·m] | held-out RMS [N·m] | pseudo-inertia min eigenvalue |",
            "|---|---|---|---|---|",
        ]
        eig = self.min_pseudo_inertia_eigenvalues()
        for j in range(self.robot.nv):
            held = "-" if self.holdout_rms is None else f"{self.holdout_rms[j]:.3g}"
            lines.append(f"| {j + 1} | {self.fit.sigma[j]:.3g} | {self.fit_rms[j]:.3g} | {held} | {eig[j]:.3g} |")
        lines += ["", "| base parameter | estimate | std | relative std |", "|---|---|---|---|"]
        for lab, b, s, rel in zip(self.base.labels(), self.beta, self.fit.std, self.fit.relative_std):
            lines.append(f"| `{lab}` | {b:.5g} | {s:.3g} | {100 * rel:.2g} % |")
        lines += [""]
        if self.holdout:
            lines += ["![held-out torque](figures/holdout_torque.png)", ""]
        lines += ["![base parameters](figures/parameters.png)", ""]
        lines += [f"- {note}" for note in notes or ()]
        return "\n".join(lines) + "\n"

    def _figures(self, out: Path) -> dict[str, Path]:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        from sensorless_ctrl.plots import save_figure

        folder = out / "figures"
        folder.mkdir(exist_ok=True)
        paths = {}
        if self.holdout:
            t, meas, pred = self.holdout["t_s"], self.holdout["measured"], self.holdout["predicted"]
            nv = self.robot.nv
            fig, axes = plt.subplots(nv, 2, figsize=(10, 1.8 * nv), squeeze=False, sharex=True)
            for j in range(nv):
                axes[j][0].plot(t, meas[:, j], lw=0.8, label="measured (filtered)")
                axes[j][0].plot(t, pred[:, j], lw=0.8, ls="--", label="predicted")
                axes[j][0].set_ylabel(f"τ{j + 1} [N·m]", fontsize=7)
                axes[j][1].plot(t, meas[:, j] - pred[:, j], lw=0.6, color="tab:red")
                axes[j][1].set_ylabel(f"residual {j + 1}", fontsize=7)
            axes[0][0].legend(fontsize=6)
            axes[0][0].set_title("held-out torque: measured against predicted", fontsize=8)
            axes[0][1].set_title("residual", fontsize=8)
            axes[-1][0].set_xlabel("t [s]")
            axes[-1][1].set_xlabel("t [s]")
            fig.tight_layout()
            paths["holdout_figure"] = save_figure(fig, folder / "holdout_torque.png")
            plt.close(fig)
        fig, ax = plt.subplots(figsize=(8, 0.18 * self.base.rank + 1.5))
        scale = np.maximum(np.abs(self.fit.beta), 1e-300)
        y = np.arange(self.base.rank)
        ax.errorbar(self.beta / scale, y, xerr=2 * self.fit.std / scale, fmt="o", ms=3, capsize=2)
        ax.axvline(1.0, color="k", lw=0.5)
        ax.set_yticks(y, [lab[:40] for lab in self.base.labels()], fontsize=5)
        ax.set_xlabel("estimate / least-squares estimate, ± 2 std")
        ax.set_xlim(-1, 3)
        ax.set_title("base parameters", fontsize=8)
        fig.tight_layout()
        paths["parameters_figure"] = save_figure(fig, folder / "parameters.png")
        plt.close(fig)
        return paths


def identify(
    log: Log,
    robot: Robot,
    method: Literal["ols", "wls", "consistent"] = "consistent",
    estimator: Literal["zero-phase", "levant", "filtering"] = "zero-phase",
    cutoff_hz: float = 20.0,
    holdout_fraction: float = 0.25,
    mass_range: tuple[float, float] | None = None,
    com_box_m: float | None = None,
    base: BaseParameters | None = None,
) -> Identification:
    """Identify ``robot``'s dynamic parameters from ``log`` (see :mod:`sensorless_ctrl.identify`).

    Args:
        log: Positions and torques (:func:`~sensorless_ctrl.identify.data.load_log`).
        robot: The arm with its CAD inertias (the prior).
        method: ``"ols"``, ``"wls"`` or ``"consistent"`` (WLS weights, every link's pseudo-inertia ⪰ 0).
        estimator: How v and a are estimated from the positions.
        cutoff_hz: The parallel filter's cut-off [Hz].
        holdout_fraction: The last share of the log kept out of the fit, to test the prediction on
            (0: none).
        mass_range: Consistent only: each link's mass within (low, high) × its CAD mass.
        com_box_m: Consistent only: each centre of mass within this distance of the CAD one [m].
        base: The base parameter set (default: computed from ``robot``).

    Raises:
        InvalidParameterError: A bad method, fraction or bound, or data that does not excite the
            base parameters.
    """
    start = time.perf_counter()
    if method not in METHODS:
        raise InvalidParameterError("method", method, f"one of {', '.join(METHODS)}")
    if not (isinstance(holdout_fraction, int | float) and 0 <= holdout_fraction < 0.9):
        raise InvalidParameterError("holdout_fraction", holdout_fraction, "a share from 0 to 0.9")
    if mass_range is not None and not (0 <= mass_range[0] < mass_range[1]):
        raise InvalidParameterError("mass_range", mass_range, "(low, high) factors with 0 <= low < high")
    if com_box_m is not None and not (np.isfinite(com_box_m) and com_box_m > 0):
        raise InvalidParameterError("com_box_m", com_box_m, "a distance > 0 [m]")
    base = base or base_parameters(robot)
    nv = robot.nv

    def filtered(part: Log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = derivatives(part, robot, estimator, cutoff_hz=cutoff_hz)
        Y = regressor(robot, d.q, d.v, d.a)
        Yf, tf, step = parallel_filter(Y, part.tau, nv, part.dt_s, cutoff_hz)
        trim = round(3.0 / cutoff_hz / part.dt_s)
        t = part.t_s[trim : len(part.t_s) - trim : step][: len(tf) // nv]
        return Yf, tf, t

    t_end = float(log.t_s[-1]) + log.dt_s
    split = float(log.t_s[0]) + (1 - holdout_fraction) * (t_end - float(log.t_s[0]))
    train = log.slice(float(log.t_s[0]), split) if holdout_fraction > 0 else log
    Y, tau, _ = filtered(train)
    Yb = base.columns(Y)
    fit = least_squares(Yb, tau, nv, weighted=method != "ols")
    prior = robot_parameters(robot)
    facts: dict[str, Any] = {}
    if method == "consistent":
        pi, facts = consistent(Y, tau, nv, base, prior, sigma=fit.sigma, mass_range=mass_range, com_box_m=com_box_m)
    else:
        # the CAD values moved the least to have the fitted base parameters: π = π_cad + K⁺ (β − K π_cad)
        pi = prior + np.linalg.pinv(base.K) @ (fit.beta - base.K @ prior)
    fit_rms = np.sqrt(np.mean((tau - Y @ pi).reshape(-1, nv) ** 2, axis=0))
    out = Identification(robot, base, method, estimator, cutoff_hz, fit, pi, base.of(pi), facts, fit_rms)
    if holdout_fraction > 0:
        held = log.slice(split, t_end)
        Yh, th, t = filtered(held)
        pred = (Yh @ pi).reshape(-1, nv)
        meas = th.reshape(-1, nv)
        out.holdout_rms = np.sqrt(np.mean((meas - pred) ** 2, axis=0))
        out.holdout = {"t_s": t, "measured": meas, "predicted": pred}
    out.wall_s = time.perf_counter() - start
    return out


# ------------------------------------------------------------------------ URDF
def urdf_of(robot: Robot) -> Path:
    """The URDF file ``robot`` was loaded from.

    Raises:
        RobotLoadError: It was not loaded from a URDF this toolkit can find.
    """
    source = robot.source
    if source.lower().endswith(".urdf") and Path(source).is_file():
        return Path(source)
    if source.startswith("example-robot-data:"):
        from os.path import join

        from example_robot_data.robots_loader import ROBOTS
        from example_robot_data.utils import getModelPath

        loader = ROBOTS.get(source.split(":", 1)[1])
        if loader is not None and loader.urdf_filename:
            rel = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
            base = loader.model_path if loader.model_path is not None else getModelPath(rel, False)
            path = Path(join(base, rel))
            if path.is_file():
                return path
    raise RobotLoadError(f"{robot.name!r} was not loaded from a URDF file ({source or 'no source'})")


def _inertial_of(link: ET.Element) -> pin.Inertia:
    inertial = link.find("inertial")
    if inertial is None:
        return pin.Inertia.Zero()
    mass_el = inertial.find("mass")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
    origin = inertial.find("origin")
    xyz = np.array([float(x) for x in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
    rpy = np.array([float(x) for x in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()])
    el = inertial.find("inertia")

    def get(key: str) -> float:
        return float(el.get(key, "0")) if el is not None else 0.0

    ic = np.array(
        [
            [get("ixx"), get("ixy"), get("ixz")],
            [get("ixy"), get("iyy"), get("iyz")],
            [get("ixz"), get("iyz"), get("izz")],
        ]
    )
    rot = pin.rpy.rpyToMatrix(rpy)
    return pin.Inertia(mass, xyz, rot @ ic @ rot.T)


def write_urdf(source: Path, cad: Robot, target: Robot, out: str | Path) -> Path:
    """``source`` with each moving link's inertial changed by ``target``'s inertia minus ``cad``'s, written to ``out``.

    Pinocchio lumps every link fixed to a joint's child into one body; the difference of the
    bodies (linear in the parameters) is added to the child link's own inertial, so the other
    links and everything else in the file stay as they are.

    Raises:
        RobotLoadError: The file cannot be parsed, or a child link's new inertia is not physical.
    """
    try:
        tree = ET.parse(source)
    except (OSError, ET.ParseError) as exc:
        raise RobotLoadError(f"cannot read {str(source)!r}: {exc}") from None
    root = tree.getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    children: dict[str | None, str | None] = {}
    for j in root.findall("joint"):
        child_el = j.find("child")
        if child_el is not None:
            children[j.get("name")] = child_el.get("link")
    for k, joint in enumerate(cad.joint_names):
        child = links.get(children.get(joint, ""))
        if child is None:
            raise RobotLoadError(f"{str(source)!r} has no child link for joint {joint!r}")
        delta = target.model.inertias[k + 1].toDynamicParameters() - cad.model.inertias[k + 1].toDynamicParameters()
        params = _inertial_of(child).toDynamicParameters() + delta
        if params[0] <= 0:
            raise RobotLoadError(f"the identified mass of {child.get('name')!r} is {params[0]:.3g} kg, not > 0")
        new = pin.Inertia.FromDynamicParameters(params)
        inertial = child.find("inertial")
        if inertial is not None:
            child.remove(inertial)
        inertial = ET.SubElement(child, "inertial")
        ET.SubElement(inertial, "origin", xyz=" ".join(f"{x:.12g}" for x in new.lever), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=f"{new.mass:.12g}")
        ic = new.inertia
        ET.SubElement(
            inertial,
            "inertia",
            ixx=f"{ic[0, 0]:.12g}",
            ixy=f"{ic[0, 1]:.12g}",
            ixz=f"{ic[0, 2]:.12g}",
            iyy=f"{ic[1, 1]:.12g}",
            iyz=f"{ic[1, 2]:.12g}",
            izz=f"{ic[2, 2]:.12g}",
        )
    out = Path(out)
    # mesh paths stay valid: a relative filename is made absolute against the source's folder
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name and "://" not in name and not Path(name).is_absolute():
            mesh.set("filename", str((source.parent / name).resolve()))
    text = ET.tostring(root, encoding="unicode")
    write_text_atomic(out, '<?xml version="1.0"?>\n' + text + "\n")
    return out
