"""A run's result: its histories, metadata, and their files (``.npz`` written whole, read back checked).

:class:`SimulationResult` is what both engines return; :meth:`~SimulationResult.save` and
:meth:`~SimulationResult.load` keep it on disk.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.errors import (
    InvalidParameterError,
    ResultFileError,
)
from sensorless_ctrl.robot import Robot
from sensorless_ctrl.runinfo import RunInfo

__all__ = ["SimulationResult", "json_default"]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Histories of one run, sampled at the controller's instants ``t_s``.

    Attributes:
        t_s: Sample times [s], (K,).
        q: True configuration, (K, nq).
        v: True velocity [rad/s], (K, nv).
        tau: Applied torque (held from this sample to the next) [N·m], (K, nv).
        y: Position measurement, (K, nq).
        q_hat: Estimated configuration, (K, nq).
        v_hat: Estimated velocity [rad/s], (K, nv).
        qd: Reference configuration, (K, nq).
        dqd: Reference velocity [rad/s], (K, nv).
        ddqd: Reference acceleration [rad/s²], (K, nv).
        tau_d: External disturbance at the sample times [N·m], (K, nv).
        payload_kg: Payload at the sample times [kg], (K,).
        e: Tracking error qd ⊖ q [rad], (K, nv).
        e_hat_q: Position estimation error q ⊖ q_hat [rad], (K, nv).
        controller_state: The controller's state at each sample, before its update, when it is a
            flat array (e.g. the super-twisting integral, Chen's z), (K, n_state); (K, 0) otherwise.
        meta: Names, steps, seed and parameters of the run: a :class:`~sensorless_ctrl.runinfo.RunInfo`,
            immutable (a dictionary given here is converted); :meth:`with_meta` makes a changed copy.
        tool_xyz: The tool's position along ``q`` [m], (K, 3), or None if not computed
            (:meth:`with_tool_path` adds it, so that a stored result draws its task-space path
            without the robot).
        tool_xyz_ref: The tool's position along the reference ``qd`` [m], (K, 3), or None.
    """

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    y: np.ndarray
    q_hat: np.ndarray
    v_hat: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    ddqd: np.ndarray
    tau_d: np.ndarray
    payload_kg: np.ndarray
    e: np.ndarray
    e_hat_q: np.ndarray
    controller_state: np.ndarray
    meta: RunInfo = field(default_factory=RunInfo)
    tool_xyz: np.ndarray | None = None
    tool_xyz_ref: np.ndarray | None = None

    #: The histories a result may lack (computed on demand, e.g. by :meth:`with_tool_path`).
    OPTIONAL = ("tool_xyz", "tool_xyz_ref")

    def __post_init__(self) -> None:
        if not isinstance(self.meta, RunInfo):
            object.__setattr__(self, "meta", RunInfo(self.meta))

    def _arrays(self) -> dict[str, np.ndarray]:
        """Every history the result holds, by name."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name != "meta" and getattr(self, f.name) is not None
        }

    def with_tool_path(self, robot: Any) -> SimulationResult:
        """The same result with :attr:`tool_xyz` and :attr:`tool_xyz_ref` computed on ``robot`` (forward kinematics).

        Raises:
            ResultFileError: ``robot`` is not the robot the result was recorded on.
        """
        from sensorless_ctrl.animation import check_robot, tool_positions

        check_robot(self, robot)
        return dataclasses.replace(
            self, tool_xyz=tool_positions(robot, self.q), tool_xyz_ref=tool_positions(robot, self.qd)
        )

    def with_meta(self, **changes: Any) -> SimulationResult:
        """The same result (its arrays shared, not copied) with entries of ``meta`` set."""
        return dataclasses.replace(self, meta=self.meta.replace(**changes))

    @property
    def e_hat_v(self) -> np.ndarray:
        """Velocity estimation error v − v_hat [rad/s], (K, nv)."""
        error: np.ndarray = self.v - self.v_hat
        return error

    @property
    def joint_names(self) -> list[str]:
        """Names of the joints."""
        return list(self.meta.get("joint_names", [f"j{i + 1}" for i in range(self.v.shape[1])]))

    def metrics(self, band_rad: float = 5e-3, t_settle_s: float = 2.0, robot: Any = None) -> Any:
        """The run's :class:`~sensorless_ctrl.metrics.Metrics`, by :func:`~sensorless_ctrl.metrics.compute_metrics`.

        With ``robot`` (the one it was recorded on) the tool-position metrics are included.
        """
        from sensorless_ctrl.metrics import compute_metrics

        return compute_metrics(self, band_rad, t_settle_s, robot=robot)

    def _repr_html_(self) -> str:
        """The run at a glance in Jupyter: what ran, how long, and its metrics (default band and window)."""
        from html import escape

        meta = self.meta

        def name(part: Any) -> str:
            return str(part.get("name", "?")) if isinstance(part, dict | Mapping) else str(part or "?")

        what = meta.get("label") or f"{name(meta.get('controller'))} + {name(meta.get('observer'))}"
        engine = str(meta.get("engine", "?")) + (", plant in C" if meta.get("plant_step") == "c" else "")
        facts = [
            ("run", f"{meta.get('scenario', '')} ({what})"),
            ("robot", str(meta.get("robot", "?"))),
            ("engine", engine),
            ("length", f"{self.t_s[-1]:.4g} s, {len(self.t_s)} samples"),
        ]
        if meta.get("diverged"):
            facts.append(("diverged", str(meta.get("cause", f"at {meta.get('diverged_at_s')} s"))))
        head = "".join(f"<tr><th style='text-align:left'>{k}</th><td>{escape(v)}</td></tr>" for k, v in facts)
        settle = min(2.0, float(self.t_s[-1]) / 2)  # the default window, or the run's second half if shorter
        from sensorless_ctrl.metrics import compute_metrics

        metrics = compute_metrics(self, t_settle_s=settle, warn=False)
        return f"<table>{head}</table>{metrics.html(self.joint_names)}"

    #: The figures :meth:`plot` draws, by name.
    PLOTS = ("joints", "errors", "torques", "estimation", "payload", "disturbance")

    def plot(self, kind: str = "joints", title: str | None = None) -> Any:
        """A matplotlib figure of the run: one of :attr:`PLOTS` (see :mod:`sensorless_ctrl.plots`)."""
        from sensorless_ctrl import plots

        draw = {
            "joints": lambda t: plots.plot_joints([self], t or "Joint angles and references"),
            "errors": lambda t: plots.plot_joint_errors([self], t or "Joint tracking errors"),
            "torques": lambda t: plots.plot_torques([self], t or "Joint torques"),
            "estimation": lambda t: plots.plot_estimation_errors(self, t or "Estimation errors"),
            "payload": lambda t: plots.plot_payload(self, t or "Payload at the tool"),
            "disturbance": lambda t: plots.plot_disturbance(self, t or "External joint torque disturbances"),
        }
        if kind not in draw:
            raise InvalidParameterError("kind", kind, ", ".join(self.PLOTS))
        return draw[kind](title)

    def save_csv(self, path: str | Path) -> Path:
        """Write the histories as CSV (written to a temporary name, then renamed).

        Columns: ``t``, then per joint ``q``, ``v``, ``qd``, ``dqd``, ``q_hat``, ``v_hat``, ``tau``,
        ``tau_d`` and ``e`` (``q1`` … ``qN``; ``q`` has nq columns, the others nv), then ``payload_kg``.
        """
        from sensorless_ctrl.outputs import atomic_file

        keys = ("q", "v", "qd", "dqd", "q_hat", "v_hat", "tau", "tau_d", "e")
        names = ["t"] + [f"{key}{j + 1}" for key in keys for j in range(getattr(self, key).shape[1])] + ["payload_kg"]
        table = np.hstack([self.t_s[:, None], *(getattr(self, key) for key in keys), self.payload_kg[:, None]])
        with atomic_file(path) as tmp:
            np.savetxt(tmp, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
        return Path(path)

    def decimated(self, every: int) -> SimulationResult:
        """Every ``every``-th sample (the first one included); ``meta["decimated_every"]`` says so."""
        every = int(every)
        if every < 1:
            raise InvalidParameterError("every", every, "a whole number of samples >= 1")
        if every == 1:
            return self
        arrays = {name: a[::every] for name, a in self._arrays().items()}
        return SimulationResult(**arrays, meta=self.meta.replace(decimated_every=every * self.meta.decimated_every))

    def save(self, path: str | Path, compress: bool = True) -> Path:
        """Write the result to an ``.npz`` file (written to a temporary name, then renamed).

        Args:
            path: The file.
            compress: Deflate the arrays (about 25 % smaller for noisy histories, and some 30 times
                slower to write).
        """
        from sensorless_ctrl.outputs import atomic_file

        path = Path(path)
        with atomic_file(path) as tmp, open(tmp, "wb") as fh:
            self._write_npz(fh, compress)
        return path

    def npz_bytes(self, compress: bool = False) -> bytes:
        """The ``.npz`` file :meth:`save` writes, in memory (for a worker that leaves the writing to its parent)."""
        buffer = io.BytesIO()
        self._write_npz(buffer, compress)
        return buffer.getvalue()

    def _write_npz(self, fh: Any, compress: bool) -> None:
        write: Callable[..., None] = np.savez_compressed if compress else np.savez
        write(fh, meta=np.array(json.dumps(self.meta.to_dict(), default=json_default)), **self._arrays())

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save`.

        Raises:
            ResultFileError: The file is missing, truncated, or not a result.
        """
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                head = fh.read(4)
            if head != b"PK\x03\x04":  # every .npz is a zip archive
                text = bool(head) and all(32 <= b < 127 or b in (9, 10, 13) for b in head)
                kind = "a text file (a CSV? a run writes result.npz beside result.csv)" if text else "not one"
                raise ResultFileError(
                    f"{str(path)!r} is not a result file of sensorless_ctrl: a result is an .npz archive, and this is "
                    + kind
                )
            with np.load(path, allow_pickle=False) as data:
                missing = [f.name for f in fields(cls) if f.name not in data.files and f.name not in cls.OPTIONAL]
                if missing:
                    raise ResultFileError(f"{str(path)!r} is not a simulation result: it has no {', '.join(missing)}")
                arrays = {f.name: data[f.name] for f in fields(cls) if f.name != "meta" and f.name in data.files}
                meta = json.loads(str(data["meta"]))
        except FileNotFoundError:
            raise ResultFileError(f"result file {str(path)!r} does not exist") from None
        except IsADirectoryError:
            raise ResultFileError(f"{str(path)!r} is a folder, not a result file (.npz)") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, ResultFileError):
                raise
            message = f"{str(path)!r} is not a readable result file (truncated or damaged .npz: {exc})"
            raise ResultFileError(message) from exc
        _check_loaded(path, arrays, meta)
        return cls(**arrays, meta=meta)

    def animate(self, out: str | Path, robot: Robot | None = None, **options: Any) -> Any:
        """Write an animation of the run (GIF or MP4): see :func:`sensorless_ctrl.animation.animate`."""
        from sensorless_ctrl.animation import animate

        return animate(self, out, robot=robot, **options)


def _check_loaded(path: Path, arrays: Mapping[str, np.ndarray], meta: Any) -> None:
    """A loaded result's histories fit each other: one row per sample time, finite times and states.

    Raises:
        ResultFileError: They do not (the message names the file and the history).
    """
    where = repr(str(path))
    if not isinstance(meta, dict):
        raise ResultFileError(f"{where} is damaged: its metadata is a JSON {type(meta).__name__}, not an object")
    t = np.asarray(arrays["t_s"])
    if t.ndim != 1 or t.size == 0:
        raise ResultFileError(f"{where} is damaged: t_s has shape {t.shape}, not (K,) with K >= 1")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ResultFileError(f"{where} is damaged: its sample times t_s are not finite and increasing")
    k = len(t)
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.ndim == 0 or a.shape[0] != k:
            raise ResultFileError(
                f"{where} is damaged: {name} has {a.shape[0] if a.ndim else 0} rows for {k} sample times"
            )
    q, v = np.asarray(arrays["q"]), np.asarray(arrays["v"])
    if q.ndim != 2 or v.ndim != 2 or q.shape[1] < v.shape[1]:
        raise ResultFileError(f"{where} is damaged: q has shape {q.shape} and v {v.shape}")
    for name in ("q", "qd", "v", "tau"):
        if not np.all(np.isfinite(arrays[name])):
            raise ResultFileError(f"{where} holds non-finite values in {name}: it cannot be drawn or scored")


def json_default(obj: Any) -> Any:
    """JSON for what ``json.dumps`` does not know: arrays as lists, numpy scalars as numbers, the rest as text."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
