"""An interactive 3D replay of runs in the browser: MeshCat's viewer, written as one HTML page.

MeshCat (the viewer behind ``pinocchio.visualize.MeshcatVisualizer``) is chosen over viser for
two reasons: its Python package ships the whole three.js viewer as one script, so a replay can be
written as a **self-contained page** that opens offline, in any browser, with nothing running;
and its scene commands (objects, transforms, an animation clip with play/pause and a time slider)
are plain data. The page is built from those commands directly, without MeshCat's ZMQ server
(which the package would otherwise start as a subprocess): ``sensorless-ctrl view`` serves the
same page from this process on localhost, so nothing is left running when it stops.

Install with ``pip install -e '.[viz]'``.

The scene: the arm's visual geometry (as in :mod:`sensorless_ctrl.animation`; a stick figure of
thin cylinders between joint origins for a robot without any), the reference tool path
(green) and the traced tool path (red) of each run, runs side by side 0.8 m apart along y.
"""

from __future__ import annotations

import base64
import http.server
import threading
import webbrowser
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sensorless_ctrl.animation import (
    chain_points,
    check_robot,
    cylinder_mesh,
    robot_for,
    robot_shapes,
    tool_positions,
)
from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError
from sensorless_ctrl.outputs import write_text_atomic
from sensorless_ctrl.robot import Robot

__all__ = ["replay_html", "serve", "write_html"]

#: Distance between runs shown side by side [m].
SPACING_M = 0.8


def _meshcat() -> Any:
    try:
        import meshcat
        import meshcat.animation
        import meshcat.commands
        import meshcat.geometry
        import umsgpack
    except ImportError:
        raise MissingDependencyError(
            "the 3D viewer needs MeshCat: install it with pip install -e '.[viz]' (or pip install meshcat)"
        ) from None
    return meshcat, umsgpack


def _stick_shapes(robot: Robot) -> list[tuple[int, pin.SE3, np.ndarray, np.ndarray]]:
    """Thin cylinders from each joint's origin to the next one's, fixed to the joint (no visual geometry)."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_rest)
    points = chain_points(robot, data)
    fid = model.getFrameId(robot.tool_frame)
    joints, j = [], model.frames[fid].parentJoint
    while j > 0:
        joints.append(j)
        j = model.parents[j]
    owners = [0, *reversed(joints)]
    out = []
    for owner, a, b in zip(owners, points[:-1], points[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        if length < 1e-6:
            continue
        z = (b - a) / length
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        world = pin.SE3(np.column_stack([x, np.cross(z, x), z]), (a + b) / 2)
        frame = data.oMi[owner] if owner else pin.SE3.Identity()
        vertices, faces = cylinder_mesh(0.015, length / 2)
        out.append((owner, frame.inverse() * world, vertices, faces))
    return out


def replay_html(results: list[Any] | Any, robot: Robot | None = None, fps: float = 30.0, arm: bool = True) -> str:
    """The self-contained HTML page replaying the run(s).

    Args:
        results: The run(s), shown side by side.
        robot: The robot (default: the one named in the first result's ``meta``).
        fps: Frames per second of the animation clip (the run is decimated to it, real time).
        arm: Draw the arm (False: only the paths, e.g. to see what the arm adds to a picture).

    Raises:
        MissingDependencyError: MeshCat is not installed.
        ResultFileError: A result of another robot.
        InvalidParameterError: No run, or a bad fps.
    """
    meshcat, umsgpack = _meshcat()
    g = meshcat.geometry
    runs = [results] if not isinstance(results, list | tuple) else list(results)
    if not runs:
        raise InvalidParameterError("results", runs, "at least one simulation result")
    if isinstance(fps, bool) or not (isinstance(fps, int | float) and np.isfinite(fps) and 0 < fps <= 120):
        raise InvalidParameterError("fps", fps, "a number of frames per second in (0, 120]")
    robot = robot or robot_for(runs[0])
    for r in runs:
        check_robot(r, robot)
    model = robot.model
    data = model.createData()
    shapes = robot_shapes(robot)
    parts = [(s.frame_id, s.placement, s.vertices, s.faces, s.color, True) for s in shapes]
    if not arm:
        parts = []
    elif not parts:
        parts = [(owner, pl, v, f, (0.35, 0.35, 0.4, 1.0), False) for owner, pl, v, f in _stick_shapes(robot)]
    commands = []
    animation = meshcat.animation.Animation(default_framerate=fps)
    root = _Root(meshcat)
    for i, run in enumerate(runs):
        offset = np.array([0.0, SPACING_M * (i - (len(runs) - 1) / 2), 0.0])
        t = run.t_s
        count = max(2, round(float(t[-1] - t[0]) * fps) + 1)
        frames = np.unique(np.linspace(0, len(t) - 1, count).round().astype(int))
        for name, q, line_color in (("reference", run.qd, 0x2CA02C), ("tool", run.q, 0xD62728)):
            points = (tool_positions(robot, q[frames]) + offset).T.astype(np.float32)
            line = g.Line(g.PointsGeometry(points), g.LineBasicMaterial(color=line_color, linewidth=2))
            commands.append(meshcat.commands.SetObject(line, path=root.path.append(f"run{i}").append(name)).lower())
        for k, (_, _, vertices, faces, color, _) in enumerate(parts):
            rgb = int(color[0] * 255) << 16 | int(color[1] * 255) << 8 | int(color[2] * 255)
            mesh = g.TriangularMeshGeometry(vertices, faces)
            material = g.MeshLambertMaterial(color=rgb, opacity=float(color[3]))
            path = root.path.append(f"run{i}").append(f"robot{k}")
            commands.append(meshcat.commands.SetObject(mesh, material, path=path).lower())
        for n, k in enumerate(frames):
            pin.framesForwardKinematics(model, data, run.q[k])
            with animation.at_frame(root, n) as frame:
                for j, (owner, placement, *_rest, on_frame) in enumerate(parts):
                    base = data.oMf[owner] if on_frame else (data.oMi[owner] if owner else pin.SE3.Identity())
                    pose = base * placement
                    matrix = pose.homogeneous.copy()
                    matrix[:3, 3] += offset
                    frame[f"run{i}"][f"robot{j}"].set_transform(matrix)
    commands.append(meshcat.commands.SetAnimation(animation, play=True, repetitions=0).lower())
    # The camera 1.6 m in front of the arm(s), 0.9 m up (the camera frame's y is the world's z).
    reach = float(np.abs(tool_positions(robot, runs[0].qd[:: max(1, len(runs[0].qd) // 50)])).max())
    distance = max(1.2, 2.2 * reach + SPACING_M * (len(runs) - 1))
    camera = {"type": "set_property", "path": "/Cameras/default/rotated/<object>", "property": "position"}
    commands.append({**camera, "value": [distance, 0.6 * distance, 0.0]})
    script = meshcat.__file__.replace("__init__.py", "viewer/dist/main.min.js")
    viewer_js = Path(script).read_text(encoding="utf-8")
    drawing = "\n".join(
        f'viewer.handle_command_bytearray(Uint8Array.from(atob("{base64.b64encode(umsgpack.packb(c)).decode()}"), '
        "c => c.charCodeAt(0)));"
        for c in commands
    )
    title = " | ".join(str(r.meta.get("label") or r.meta.get("controller", {}).get("name", "run")) for r in runs)
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>sensorless_ctrl replay: {title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}</style></head>
<body>
<div id="meshcat-pane"></div>
<script>{viewer_js}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{drawing}
</script>
</body>
</html>
"""


class _Root:
    """The scene root the animation frames are recorded under (what MeshCat's Visualizer would be)."""

    def __init__(self, meshcat: Any) -> None:
        self.path = meshcat.path.Path(("meshcat", "sensorless_ctrl"))


def write_html(
    results: list[Any] | Any, out: str | Path, robot: Robot | None = None, fps: float = 30.0, arm: bool = True
) -> Path:
    """Write :func:`replay_html` to ``out`` (staged, then renamed)."""
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InvalidParameterError("out", str(out), "a file name ending in .html")
    page = replay_html(results, robot, fps, arm)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, page)
    return out


def serve(page: str, port: int = 0, open_browser: bool = True) -> None:
    """Serve ``page`` on http://127.0.0.1:PORT/ from this process until Ctrl-C (nothing is left running)."""
    body = page.encode("utf-8")

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    try:
        server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    except OverflowError:
        raise InvalidParameterError("port", port, "a TCP port in 0-65535 (0: any free one)") from None
    except OSError as exc:
        raise InvalidParameterError(
            "port", port, "a free port", f"port {port} on 127.0.0.1 is in use ({exc.strerror}): choose another, or 0"
        ) from None
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    print(f"replay at {url} (Ctrl-C to stop)", flush=True)
    if open_browser:
        threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()
    try:
        server.serve_forever()
    finally:
        server.server_close()
