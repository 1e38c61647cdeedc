"""Animations of runs: the arm moving, the reference path, the traced tool path, a readout.

The readout shows the time, the tool's position error (what a task-space law controls) and the
largest joint error.

Drawn with matplotlib (3D axes) and written by its pillow writer (GIF) or ffmpeg (MP4). The
arm is drawn from its description's visual geometry (else its collision geometry) where Pinocchio
can load it (primitives: cylinders, boxes, spheres, capsules; meshes, thinned to at most
:data:`MAX_TRIANGLES` triangles each), over a stick figure of the kinematic chain (the joint
origins and the tool frame), which is all that is drawn for a robot without any geometry.

Every pose comes from Pinocchio's forward kinematics of the recorded configurations: the tool
tip drawn at a frame is the tool frame's position for that sample (a test reads it back).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import (
    InvalidParameterError,
    MissingDependencyError,
    ResultFileError,
    RobotLoadError,
    UnknownNameError,
)
from sensorless_ctrl.robot import Robot, load_robot

#: A :class:`~sensorless_ctrl.simulate.SimulationResult` (not imported: the result imports this module).
SimulationResult = Any

__all__ = [
    "MAX_TRIANGLES",
    "TIP_COLOR",
    "AnimationInfo",
    "Animator",
    "animate",
    "chain_points",
    "check_robot",
    "cylinder_mesh",
    "robot_for",
    "robot_shapes",
    "tool_positions",
]

#: Triangles kept per mesh (every k-th one): enough to recognise a link, cheap to redraw.
MAX_TRIANGLES = 300
_SIDES = 14  # segments of a cylinder's or a capsule's circle
#: The tool tip marker's colour (no other artist uses it: a test finds the marker in the pixels).
TIP_COLOR = "#ff00ff"


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`animate` wrote.

    Attributes:
        path: The file.
        frames: Number of frames.
        fps: Frames per second.
        seconds: Wall time of the rendering [s].
        bytes: Size of the file.
        geometry: "visual" (the description's geometry) or "stick" (the kinematic chain only).
    """

    path: Path
    frames: int
    fps: float
    seconds: float
    bytes: int
    geometry: str


@dataclass(frozen=True)
class _Shape:
    """A triangulated shape fixed to a frame of the robot's model."""

    frame_id: int
    placement: pin.SE3  # of the shape in that frame
    vertices: np.ndarray  # (V, 3) in the shape's own frame
    faces: np.ndarray  # (F, 3) vertex indices
    color: tuple[float, float, float, float]


def robot_for(result: SimulationResult, tool: str | None = None) -> Robot:
    """The robot a result was recorded on (by its source and tool frame, as stored in ``meta``).

    Args:
        result: The run.
        tool: Another tool frame of that robot (default: the recorded one).

    Raises:
        ResultFileError: The result names no robot, or its robot cannot be found (moved, renamed):
            the message says to pass it (``robot=`` here, ``--robot URDF`` on the command line).
        UnknownNameError: ``tool`` is no frame of the robot.
    """
    meta = result.meta
    name = meta.get("robot")
    if not name:
        raise ResultFileError("the result names no robot (meta['robot'] is missing): pass it with --robot NAME|URDF")
    source = str(meta.get("robot_source", ""))
    where = source if source and not source.startswith("example-robot-data:") and Path(source).exists() else name
    try:
        return load_robot(where, tool or meta.get("tool_frame") or None)
    except UnknownNameError as exc:
        if exc.kind == "frame":
            raise
        raise ResultFileError(
            f"the result's robot {name!r} cannot be found (recorded from {source or name!r}, which is not "
            "there any more): pass it with --robot NAME|URDF"
        ) from None
    except RobotLoadError as exc:
        raise ResultFileError(f"the result's robot {name!r} cannot be loaded ({exc}): pass it with --robot") from None


def check_robot(result: SimulationResult, robot: Robot) -> None:
    """Raise :class:`ResultFileError` unless ``result`` was recorded on ``robot`` (size and joint names)."""
    if result.q.ndim != 2 or result.q.shape[1] != robot.nq:
        raise ResultFileError(
            f"the result has configurations of size {result.q.shape[-1]}, robot {robot.name!r} has nq = {robot.nq}: "
            "it was recorded on another robot"
        )
    recorded = result.meta.get("joint_names")
    if recorded and list(recorded) != list(robot.joint_names):
        raise ResultFileError(
            f"the result was recorded on joints {recorded}, robot {robot.name!r} has {list(robot.joint_names)}"
        )


def tool_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """The tool frame's position [m] for each configuration, (N, 3) (Pinocchio's FK)."""
    model = robot.model
    data = model.createData()
    fid = model.getFrameId(robot.tool_frame)
    out = np.empty((len(q), 3))
    for k, qk in enumerate(np.asarray(q, dtype=float)):
        pin.framesForwardKinematics(model, data, qk)
        out[k] = data.oMf[fid].translation
    return out


def chain_points(robot: Robot, data: pin.Data) -> np.ndarray:
    """Joint origins from the base to the tool frame (after forward kinematics)."""
    model = robot.model
    fid = model.getFrameId(robot.tool_frame)
    joints, j = [], model.frames[fid].parentJoint
    while j > 0:
        joints.append(j)
        j = model.parents[j]
    points = [np.zeros(3)] + [data.oMi[j].translation for j in reversed(joints)] + [data.oMf[fid].translation]
    return np.array(points)


def cylinder_mesh(radius: float, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a closed cylinder along z, centred, of half length ``half``."""
    a = np.linspace(0, 2 * np.pi, _SIDES, endpoint=False)
    ring = np.c_[radius * np.cos(a), radius * np.sin(a)]
    bottom, top = np.c_[ring, np.full(_SIDES, -half)], np.c_[ring, np.full(_SIDES, half)]
    v = np.vstack([bottom, top, [[0, 0, -half], [0, 0, half]]])
    i = np.arange(_SIDES)
    n = (i + 1) % _SIDES
    sides = np.vstack([np.c_[i, n, i + _SIDES], np.c_[n, n + _SIDES, i + _SIDES]])
    low, high = np.full(_SIDES, 2 * _SIDES), np.full(_SIDES, 2 * _SIDES + 1)
    caps = np.vstack([np.c_[low, n, i], np.c_[high, i + _SIDES, n + _SIDES]])
    return v, np.vstack([sides, caps])


def _box(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * half
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [(a, b, c) for a, b, c, _ in quads] + [(a, c, d) for a, _, c, d in quads]
    return corners, np.array(faces)


def _sphere(radius: float) -> tuple[np.ndarray, np.ndarray]:
    v, f = _box(np.full(3, 1.0))
    for _ in range(2):  # subdivide the cube's faces and push the points onto the sphere
        mids = {}
        out = []
        verts = list(v)
        for a, b, c in f:
            m = []
            for p, q in ((a, b), (b, c), (c, a)):
                key = (min(p, q), max(p, q))
                if key not in mids:
                    mids[key] = len(verts)
                    verts.append((verts[p] + verts[q]) / 2)
                m.append(mids[key])
            out += [(a, m[0], m[2]), (b, m[1], m[0]), (c, m[2], m[1]), (m[0], m[1], m[2])]
        v, f = np.array(verts), np.array(out)
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True), f


def _triangulate(geometry: Any, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    kind = type(geometry).__name__
    if kind == "Cylinder":
        return cylinder_mesh(geometry.radius, geometry.halfLength)
    if kind == "Capsule":
        v, f = cylinder_mesh(geometry.radius, geometry.halfLength + geometry.radius)
        return v, f
    if kind == "Box":
        return _box(np.asarray(geometry.halfSide, dtype=float))
    if kind == "Sphere":
        return _sphere(geometry.radius)
    if hasattr(geometry, "vertices") and hasattr(geometry, "num_tris"):
        vertices = np.asarray(geometry.vertices(), dtype=float) * scale
        count = int(geometry.num_tris)
        if count == 0:
            return None
        keep = range(0, count, max(1, count // MAX_TRIANGLES))
        faces = np.array([[int(t[0]), int(t[1]), int(t[2])] for t in (geometry.tri_indices(i) for i in keep)])
        return vertices, faces
    return None


def _visual_model(robot: Robot) -> tuple[pin.Model, pin.GeometryModel] | None:
    """The description's full model and visual geometry, if Pinocchio can load them."""
    source = robot.source
    try:
        if source.startswith("example-robot-data:"):
            import example_robot_data as erd

            wrapper = erd.load(source.split(":", 1)[1])
            model, visual, collision = wrapper.model, wrapper.visual_model, wrapper.collision_model
        else:
            path = Path(source)
            if path.suffix.lower() != ".urdf" or not path.exists():
                return None
            model, collision, visual = pin.buildModelsFromUrdf(str(path), package_dirs=[str(path.parent)])
        # The visual geometry, else the collision geometry.
        return model, visual if len(visual.geometryObjects) else collision
    except Exception:  # a description whose meshes cannot be found is drawn as a stick figure
        return None


def robot_shapes(robot: Robot) -> list[_Shape]:
    """The robot's visual geometry as triangulated shapes on frames of ``robot.model`` (empty if none)."""
    loaded = _visual_model(robot)
    if loaded is None:
        return []
    full, visual = loaded
    shapes = []
    for g in visual.geometryObjects:
        frame = full.frames[g.parentFrame] if g.parentFrame < len(full.frames) else None
        if frame is None or not robot.model.existFrame(frame.name):
            continue
        mesh = _triangulate(g.geometry, np.asarray(g.meshScale, dtype=float))
        if mesh is None:
            continue
        # g.placement is relative to the parent joint; keep it relative to the (surviving) frame.
        placement = frame.placement.inverse() * g.placement
        rgba = np.asarray(g.meshColor, dtype=float)
        color = tuple(rgba.tolist()) if np.any(rgba[:3] != 0) else (0.6, 0.6, 0.65, 1.0)
        shapes.append(_Shape(robot.model.getFrameId(frame.name), placement, mesh[0], mesh[1], color))
    return shapes


def _title(result: SimulationResult) -> str:
    meta = result.meta
    return f"{meta.get('controller', {}).get('name', '')} + {meta.get('observer', {}).get('name', '')}"


#: The slowest frame rate: a GIF holds a frame at most 655 s (65535 hundredths).
MIN_FPS = 0.01


def _frame_indices(n: int, duration_s: float, fps: float, max_frames: int) -> np.ndarray:
    frames = int(min(max_frames, max(2, round(duration_s * fps) + 1)))
    return np.unique(np.linspace(0, n - 1, frames).round().astype(int))


class Animator:
    """The figure of one run, or several side by side, and how to draw any of its frames.

    Args:
        results: The run(s) (same robot, same times).
        robot: The robot (default: the one named in the first result's ``meta``).
        titles: One per run (default: the controller + observer of each).
        fps: Frames per second; the run is decimated to it (real time).
        max_frames: At most this many frames (longer runs play faster than real time).

    Attributes:
        fig: The matplotlib figure.
        samples: The sample index of each frame.
        panels: Per run: its axes and artists ("ax", "tip", "stick", "trace", "mesh", "readout").
        geometry: "visual" (the description's geometry) or "stick" (the kinematic chain only).

    Raises:
        InvalidParameterError: Bad fps, no run, or runs of different lengths.
        ResultFileError: A result of another robot.
    """

    def __init__(
        self,
        results: list[SimulationResult] | SimulationResult,
        robot: Robot | None = None,
        titles: list[str] | None = None,
        fps: float = 10.0,
        max_frames: int = 150,
    ) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import MaxNLocator
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        runs = [results] if not isinstance(results, list | tuple) else list(results)
        if not runs:
            raise InvalidParameterError("results", runs, "at least one simulation result")
        if isinstance(fps, bool) or not (isinstance(fps, int | float) and np.isfinite(fps) and MIN_FPS <= fps <= 60):
            raise InvalidParameterError("fps", fps, f"a number of frames per second in [{MIN_FPS:g}, 60]")
        if isinstance(max_frames, bool) or not isinstance(max_frames, int | np.integer) or max_frames < 2:
            raise InvalidParameterError("max_frames", max_frames, "a whole number of frames >= 2")
        if any(len(r.t_s) != len(runs[0].t_s) for r in runs):
            raise InvalidParameterError("results", [len(r.t_s) for r in runs], "runs of the same length")
        self.robot = robot = robot or robot_for(runs[0])
        for r in runs:
            check_robot(r, robot)
        self.fps = float(fps)
        t = runs[0].t_s
        self.t = t
        self.samples = _frame_indices(len(t), float(t[-1] - t[0]), fps, max_frames)
        self.shapes = robot_shapes(robot)
        self.geometry = "visual" if self.shapes else "stick"
        self._tool = robot.model.getFrameId(robot.tool_frame)
        titles = titles or [_title(r) for r in runs]
        idx = self.samples
        self.fig = fig = plt.figure(figsize=(4.6 * len(runs), 4.6))
        reach = max(0.3, float(np.abs(tool_positions(robot, runs[0].qd[idx])).max()) * 1.15)
        self.panels = []
        for i, r in enumerate(runs):
            ax = fig.add_subplot(1, len(runs), i + 1, projection="3d")
            ref = tool_positions(robot, r.qd[idx])
            panel = {"ax": ax, "run": r, "tool": tool_positions(robot, r.q[idx]), "data": robot.model.createData()}
            # the tool's position error at each frame [mm], what a task-space law controls
            panel["tool_error_mm"] = 1e3 * np.linalg.norm(ref - panel["tool"], axis=1)
            ax.plot(*ref.T, color="tab:green", lw=1.0, ls="--", label="reference")
            panel["trace"] = ax.plot([], [], [], color="tab:red", lw=1.2, label="tool")[0]
            panel["stick"] = ax.plot([], [], [], "o-", color="0.2", lw=2.0, ms=3)[0]
            panel["tip"] = ax.plot([], [], [], "o", color=TIP_COLOR, ms=6, zorder=10)[0]
            panel["mesh"] = Poly3DCollection([], linewidths=0.2, edgecolors=(0, 0, 0, 0.15))
            ax.add_collection3d(panel["mesh"])
            panel["readout"] = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize=8, family="monospace")
            ax.set_xlim(-reach, reach)
            ax.set_ylim(-reach, reach)
            ax.set_zlim(min(0.0, ref[:, 2].min() - 0.1), max(reach, ref[:, 2].max() + 0.1))
            ax.set_box_aspect((1, 1, 1))
            for label, setter in (("x [m]", ax.set_xlabel), ("y [m]", ax.set_ylabel), ("z [m]", ax.set_zlabel)):
                setter(label, fontsize=7)
            ax.tick_params(labelsize=6)
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # three ticks a side: the labels are most of a frame's cost
                axis.set_major_locator(MaxNLocator(3))
            ax.set_title(titles[i], fontsize=9)
            ax.legend(loc="lower left", fontsize=7)
            self.panels.append(panel)
        self._colors = [c for s in self.shapes for c in [s.color] * len(s.faces)]
        fig.tight_layout()

    def draw(self, frame: int) -> list[Any]:
        """Draw frame ``frame`` (0 … len(samples) − 1); returns the changed artists."""
        model, k = self.robot.model, self.samples[frame]
        artists = []
        for p in self.panels:
            data = p["data"]
            pin.framesForwardKinematics(model, data, p["run"].q[k])
            chain = chain_points(self.robot, data)
            p["stick"].set_data_3d(chain[:, 0], chain[:, 1], chain[:, 2])
            here = data.oMf[self._tool].translation
            p["tip"].set_data_3d([here[0]], [here[1]], [here[2]])
            done = p["tool"][: frame + 1]
            p["trace"].set_data_3d(done[:, 0], done[:, 1], done[:, 2])
            if self.shapes:
                polys = []
                for s in self.shapes:
                    pose = data.oMf[s.frame_id] * s.placement
                    world = s.vertices @ pose.rotation.T + pose.translation
                    polys += list(world[s.faces])
                p["mesh"].set_verts(polys)
                p["mesh"].set_facecolor(self._colors)
            err = float(np.abs(p["run"].e[k]).max())
            tool = float(p["tool_error_mm"][frame])
            p["readout"].set_text(f"t = {self.t[k]:5.2f} s\n|e tool| = {tool:.2g} mm\nmax|e joint| = {err:.1e} rad")
            artists += [p["stick"], p["tip"], p["trace"], p["mesh"], p["readout"]]
        return artists

    def save(self, out: str | Path, dpi: int = 70) -> AnimationInfo:
        """Write every frame to ``out`` (.gif with pillow, .mp4 with ffmpeg), staged then renamed.

        Raises:
            InvalidParameterError: Unknown extension.
            MissingDependencyError: MP4 without ffmpeg.
        """
        import matplotlib.pyplot as plt
        from matplotlib import animation as mpl_animation

        out = Path(out)
        suffix = out.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise InvalidParameterError("out", str(out), "a file name ending in .gif or .mp4")
        if suffix == ".mp4" and not mpl_animation.writers.is_available("ffmpeg"):
            raise MissingDependencyError("writing .mp4 needs ffmpeg on the PATH (apt install ffmpeg), or write a .gif")
        start = time.perf_counter()
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.stem}.part{out.suffix}")
        try:
            if suffix == ".gif":
                self._save_gif(tmp, dpi)
            else:
                anim = mpl_animation.FuncAnimation(self.fig, self.draw, frames=len(self.samples), blit=False)
                # matplotlib's stubs say int; the writer takes any positive rate (a frame lasts 1000 / fps ms).
                anim.save(str(tmp), writer=mpl_animation.FFMpegWriter(fps=self.fps), dpi=dpi)  # type: ignore[arg-type]
            tmp.replace(out)
        finally:
            tmp.unlink(missing_ok=True)
            plt.close(self.fig)
        seconds = time.perf_counter() - start
        return AnimationInfo(out, len(self.samples), self.fps, seconds, out.stat().st_size, self.geometry)

    def _save_gif(self, path: Path, dpi: int) -> None:
        """The frames blitted over a still background, then one GIF (pillow) of one shared palette.

        matplotlib's animation loop draws the whole figure three times a frame (the frame, the idle
        redraw, the grab's savefig), about 100 ms here, most of it the 3D axes' text; here the still
        parts are drawn once and each frame draws only the arm, its trace, the tip and the readout.
        """
        from PIL import Image

        fig = self.fig
        fig.set_dpi(dpi)
        canvas: Any = fig.canvas
        moving = ("mesh", "stick", "trace", "tip", "readout")  # drawn in this order over the still background
        for p in self.panels:
            for name in moving:
                p[name].set_animated(True)
        canvas.draw()  # the still parts once: panes, ticks, labels, the reference path, legends, titles
        background = canvas.copy_from_bbox(fig.bbox)
        frames = []
        for frame in range(len(self.samples)):
            self.draw(frame)
            canvas.restore_region(background)
            for p in self.panels:
                ax = p["ax"]
                p["mesh"].do_3d_projection()  # its faces' depth order, as Axes3D.draw does
                for name in moving:
                    ax.draw_artist(p[name])
            frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
        # One palette for every frame, of the first, middle and last frames together (the same artists
        # and colours throughout; the last has the whole trace): quantizing is then a lookup, and the
        # file some 2.5 times smaller than with a palette per frame.
        sample = np.concatenate([frames[0], frames[len(frames) // 2], frames[-1]], axis=0)
        palette = Image.fromarray(sample, "RGB").quantize(colors=255)
        images = [Image.fromarray(f, "RGB").quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / self.fps), loop=0)


def animate(
    results: list[SimulationResult] | SimulationResult,
    out: str | Path,
    robot: Robot | None = None,
    titles: list[str] | None = None,
    fps: float = 10.0,
    max_frames: int = 150,
    dpi: int = 70,
) -> AnimationInfo:
    """Animate one run, or several side by side, into a GIF or MP4 (see :class:`Animator`).

    Raises:
        InvalidParameterError: Unknown extension, bad fps, or runs of different lengths.
        ResultFileError: A result of another robot.
        MissingDependencyError: MP4 without ffmpeg.
    """
    suffix = Path(out).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InvalidParameterError("out", str(out), "a file name ending in .gif or .mp4")
    return Animator(results, robot, titles, fps, max_frames).save(out, dpi)
