"""The plant's compiled part and the engine cache: keys, locks, and the objects every law links.

A control sample of the compiled engine is the law's part and the plant's part
(:class:`~sensorless_ctrl.engine.compiled.SampleParts`). The plant's part
(:func:`build_plant_part`) depends only on the plant, the step and the steps per sample; its
objects are compiled once per plant, steps and lane count and kept in the cache
(``plant-<key>``), and linked into every law's library, and into the Python engine's plant in C
(:func:`plant_library`, :mod:`sensorless_ctrl.native.plant_step`). This module holds what both
need and imports neither engine.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.drive import DriveLayout
from sensorless_ctrl.errors import MissingDependencyError, NotCompilableError, SensorlessCtrlError
from sensorless_ctrl.outputs import remove_dead_folders
from sensorless_ctrl.plant import Plant
from sensorless_ctrl.robot import Robot, fingerprint

__all__ = [
    "ENGINE_VERSION",
    "build_plant_part",
    "build_signature",
    "cache_dir",
    "code_signature",
    "compile_and_link",
    "cpu_signature",
    "exclusive",
    "model_signature",
    "plant_key",
    "plant_library",
    "plant_objects",
    "plant_signature",
    "signature_hash",
    "store_plant",
    "u_layout",
]

#: Part of every compiled library's key: a change of the generated code's meaning bumps it.
ENGINE_VERSION = "9"


def cache_dir() -> Path:
    """Where compiled engines are kept (``$SENSORLESS_CTRL_CACHE`` or ``~/.cache/sensorless_ctrl``)."""
    from sensorless_ctrl._resources import cache_root

    return cache_root() / "engines"


def model_signature(robot: Robot, inertias: bool = True) -> dict[str, Any]:
    """What a compiled library knows of a robot: its :func:`~sensorless_ctrl.robot.fingerprint`."""
    return fingerprint(robot, inertias=inertias)


def cpu_signature() -> str:
    """The machine the library is compiled for, and the instruction set it is built for (``-march``)."""
    import platform

    from sensorless_ctrl.native.batched_c import target_isa

    text = platform.machine() + target_isa()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    text += line
                if line.startswith("flags"):
                    break
    except OSError:
        pass
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _compiler_signature() -> str:
    from sensorless_ctrl.native.batched_c import compiler_signature, engine_compiler

    return compiler_signature(engine_compiler())


def _flags(lanes: int) -> list[str]:
    from sensorless_ctrl.native.batched_c import compile_flags

    return list(compile_flags(lanes))


def plant_signature(plant: Plant) -> dict[str, Any]:
    """What the plant's compiled part knows of a plant: its model, saturation, friction and code.

    Not the inertias, an input of the part. The code is that of the plant's, friction's and noises'
    classes (:func:`code_signature`): a subclass that changes a method never reuses another's library.
    """
    parts = [plant, plant.friction, plant.position_noise, plant.velocity_noise]
    return {
        "model": model_signature(plant.robot, inertias=False),  # its inertias are an input
        "saturate": plant.saturate,
        "friction": None
        if plant.friction is None
        else [np.asarray(c).tolist() for c in plant.friction.coefficients(plant.robot.nv)]
        + [plant.friction.smoothing_rad_s],
        "quant": [plant.position_noise.quantization, plant.velocity_noise.quantization],
        "code": code_signature(*(type(p) for p in parts if p is not None)),
        **(
            {}
            if not plant.steps_drive and (plant.friction is None or plant.friction.static_nm is None)
            else {  # an armature alone is in the model's fingerprint; an inert drive keeps the ideal key
                "drive": None if plant.drive_layout is None else plant.drive_layout.signature(),
                "stribeck": None
                if plant.friction is None
                else [plant.friction.static_nm, plant.friction.stribeck_rad_s],
                "lugre": None
                if plant.friction is None or plant.friction.bristle_stiffness_nm_rad is None
                else [plant.friction.bristle_stiffness_nm_rad, plant.friction.bristle_damping_nms_rad],
                "drive_code": code_signature(
                    *(type(x) for x in (plant.actuator, plant.flexibility) if x is not None), DriveLayout
                ),
            }
        ),
    }


def code_signature(*classes: type, skip: tuple[type, ...] = ()) -> str:
    """A hash of the code of every method of ``classes`` and their bases (but ``object`` and ``skip``).

    Part of a compiled library's key: editing a method, or two classes of one name, never reuses
    a stale library. With each method's code go the module-level values it reads (numbers,
    strings, arrays and containers of them: a constant edited in a user's law file changes the
    key) and the code of the module's own functions it calls (:func:`_globals_read`).
    """
    import marshal

    code = hashlib.sha256()
    for cls in classes:
        for base in cls.__mro__:
            if base is object or base in skip or base.__module__ == "abc":
                continue
            code.update(f"{base.__module__}.{base.__qualname__}".encode())
            for name, member in sorted(vars(base).items()):
                func = getattr(member, "__func__", member)
                if hasattr(func, "__code__"):
                    code.update(name.encode() + marshal.dumps(func.__code__))
                    code.update(_globals_read(func).encode())
    return code.hexdigest()


def _names(code: Any) -> set[str]:
    """The global names a code object (and the code nested in it: comprehensions, lambdas) reads."""
    out = set(code.co_names)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            out |= _names(const)
    return out


def _digest(value: Any, depth: int = 0) -> str | None:
    """A stable text of a module-level value a law may read (None: not a value, e.g. a module or a class)."""
    if depth > 4:
        return "…"
    if value is None or isinstance(value, bool | int | float | complex | str | bytes):
        return repr(value)
    if isinstance(value, np.ndarray):
        return f"ndarray{value.shape}{value.dtype}:{hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()}"
    if isinstance(value, tuple | list | frozenset | set):
        items = [_digest(v, depth + 1) for v in value]
        if any(i is None for i in items):
            return None  # holds something that is not a value (a class, a registry's entries): not a constant
        texts = sorted(str(i) for i in items) if isinstance(value, set | frozenset) else [str(i) for i in items]
        return f"{type(value).__name__}({','.join(texts)})"
    if isinstance(value, dict):
        pairs = [(repr(k), _digest(v, depth + 1)) for k, v in value.items()]
        if any(text is None for _, text in pairs):
            return None
        return "dict(" + ",".join(f"{k}:{text}" for k, text in sorted(pairs)) + ")"
    return None


def _globals_read(func: Any, seen: set[int] | None = None) -> str:
    """The module-level values ``func`` reads, and the code of the functions of its own module it calls."""
    import marshal

    seen = set() if seen is None else seen
    if id(func) in seen:
        return ""
    seen.add(id(func))
    namespace = getattr(func, "__globals__", {})
    parts = []
    for name in sorted(_names(func.__code__)):
        if name not in namespace:
            continue
        value = namespace[name]
        text = _digest(value)
        if text is not None:
            parts.append(f"{name}={text}")
        elif callable(value) and hasattr(value, "__code__") and getattr(value, "__module__", None) == func.__module__:
            digest = hashlib.sha256(marshal.dumps(value.__code__)).hexdigest()[:16]
            parts.append(f"{name}()={digest}[{_globals_read(value, seen)}]")
    return ";".join(parts)


def build_signature(lanes: int) -> dict[str, Any]:
    """What every library of ``lanes`` lanes is built with: the code's version, CasADi, CPU, compiler and flags."""
    return {
        "version": ENGINE_VERSION,
        "casadi": getattr(ca, "__version__", ""),  # (not in casadi's type stubs)
        "lanes": lanes,
        "cpu": cpu_signature(),
        "compiler": _compiler_signature(),
        "flags": _flags(lanes),
    }


def signature_hash(sig: dict[str, Any]) -> str:
    """A cache key: the hash of a signature."""
    return hashlib.sha256(json.dumps(sig, sort_keys=True, default=str).encode()).hexdigest()[:24]


def plant_key(plant: Plant, h_s: float, m: int, lanes: int) -> str:
    """The key of the plant's compiled part: every law on this plant, steps and lane count links it."""
    return signature_hash({**build_signature(lanes), "plant": plant_signature(plant), "dt": [h_s, m]})


@contextlib.contextmanager
def exclusive(lock_file: Path) -> Iterator[None]:
    """Hold an advisory lock on ``lock_file`` (released by the system if the process dies)."""
    try:
        import fcntl
    except ImportError:  # no flock (Windows): processes may compile the same library twice
        yield
        return
    with open(lock_file, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def compile_and_link(
    files: list[Path],
    plant_files: list[Path],
    stored: list[Path] | None,
    library: Path,
    flags: tuple[str, ...],
    part: Any,
    npyrandom: str | None,
) -> None:
    """Compile the law's units (and the plant's, when not stored) side by side, and link them."""
    from sensorless_ctrl.native.batched_c import engine_compiler
    from sensorless_ctrl.progress import compiling
    from sensorless_ctrl.symbolic.export import compile_objects, link_objects

    if isinstance(part, Plant):
        what = f"the plant of {part.robot.name} in C"
    else:
        name = getattr(part, "registered_name", None) or type(part).__name__
        what = f"the rollout of {name} and its plant" if plant_files else f"the rollout of {name}"
    try:
        with compiling(what):
            cc = engine_compiler()
            objects = compile_objects([*files, *plant_files], flags, cc=cc)
            archives = [Path(npyrandom)] if npyrandom else []
            link_objects([*objects, *(stored or []), *archives], library, flags, cc=cc)
    except MissingDependencyError:
        raise
    except (SensorlessCtrlError, OSError) as exc:  # e.g. a compiler without GCC's vector extensions
        raise NotCompilableError(part, f"the generated C does not compile here ({exc})") from exc


def plant_library(plant: Plant, h_s: float, m: int, wrapper: str) -> Path:
    """A shared library of the plant's part at one lane with ``wrapper`` (C source) linked in, cached.

    The plant's objects are the compiled engine's at one lane (``plant-<key>``, compiled here if no
    law has compiled them yet); the library is kept in ``pystep-<key>``, keyed by them and by
    ``wrapper``. For the Python engine's plant in C (:mod:`sensorless_ctrl.native.plant_step`).

    Raises:
        NotCompilableError: The plant's code does not trace on CasADi, or the C does not compile.
        MissingDependencyError: No C compiler.
    """
    from sensorless_ctrl.native.batched_c import compile_flags, plant_sources

    key = plant_key(plant, h_s, m, 1)
    root = cache_dir()
    folder = root / f"pystep-{key}-{hashlib.sha256(wrapper.encode()).hexdigest()[:12]}"
    library = folder / "libplant.so"
    if library.is_file():
        return library
    root.mkdir(parents=True, exist_ok=True)
    flags = compile_flags(1)
    with exclusive(folder.with_name(folder.name + ".lock")):
        if library.is_file():  # another process built it meanwhile
            return library
        remove_dead_folders(root, f"{folder.name}.part-")
        tmp = folder.with_name(folder.name + f".part-{os.getpid()}")
        tmp.mkdir(parents=True, exist_ok=True)
        try:
            plant_folder = root / f"plant-{key}"
            plant_files: list[Path] = []
            with exclusive(plant_folder.with_name(plant_folder.name + ".lock")):
                stored = plant_objects(plant_folder)
                if stored is None:  # no law has compiled this plant at one lane yet: its units too
                    fn = build_plant_part(plant, h_s, m)
                    for i, source in enumerate(plant_sources(fn, 1, os.cpu_count() or 1)):
                        plant_files.append(tmp / f"plant{i}.c")
                        plant_files[-1].write_text(source, encoding="utf-8")
                (tmp / "plant_step.c").write_text(wrapper, encoding="utf-8")
                compile_and_link([tmp / "plant_step.c"], plant_files, stored, tmp / "libplant.so", flags, plant, None)
                if plant_files:
                    store_plant(plant_folder, plant_files)
            (tmp / "plant_step.o").unlink(missing_ok=True)
            shutil.rmtree(folder, ignore_errors=True)  # one without its library (a removed file)
            tmp.replace(folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return library


def plant_objects(folder: Path) -> list[Path] | None:
    """The object files of a compiled plant part, or None when it has not been compiled."""
    try:
        names = json.loads((folder / "objects.json").read_text())
    except (OSError, ValueError):
        return None
    objects = [folder / name for name in names]
    return objects if objects and all(o.is_file() for o in objects) else None


def store_plant(folder: Path, plant_files: list[Path]) -> None:
    """Keep a freshly compiled plant part (its sources and objects) in ``folder``, whole or not at all."""
    tmp = folder.with_name(folder.name + f".part-{os.getpid()}")
    remove_dead_folders(folder.parent, f"{folder.name}.part-")
    shutil.rmtree(folder, ignore_errors=True)  # an incomplete one (its objects.json is written last)
    tmp.mkdir(parents=True, exist_ok=True)
    for f in plant_files:
        f.replace(tmp / f.name)
        f.with_suffix(".o").replace(tmp / f.with_suffix(".o").name)
    (tmp / "objects.json").write_text(json.dumps([f.with_suffix(".o").name for f in plant_files]))
    tmp.replace(folder)


def build_plant_part(plant: Plant, h_s: float, m: int) -> ca.Function:
    """The plant's part of a sample (see :class:`SampleParts`): (x_plant, u, tau) → (x_plant_next, y_plant).

    Saturation, then ``m`` RK4 steps; e = qd ⊖ q and the tool at q and at qd for the metrics. ``u``
    is the whole sample input (:func:`u_layout`), of which it reads qd, the payload and τd.

    Raises:
        NotCompilableError: The plant's code does not run on CasADi symbols.
    """
    from sensorless_ctrl.symbolic.backend import CasadiBackend
    from sensorless_ctrl.symbolic.dynamics import frame_function

    robot = plant.robot
    nq, nv = robot.nq, robot.nv
    n_drive = plant.drive_state_size
    n_plant = nq + nv + 10 * nv + n_drive
    ul = u_layout(nq, nv, m)
    u = ca.SX.sym("u", ul["u.tau_d"][1])
    qd = u[ul["u.qd"][0] : ul["u.qd"][1]]
    payload = u[ul["u.payload"][0] : ul["u.payload"][1]]
    tau_d = u[ul["u.tau_d"][0] : ul["u.tau_d"][1]]
    xp, tau_in = ca.SX.sym("x_plant", n_plant), ca.SX.sym("tau", nv)
    q, v = xp[:nq], xp[nq : nq + nv]
    inertias = xp[nq + nv : nq + 11 * nv]  # the inertias: carried along, never changed
    xa = xp[nq + 11 * nv :]  # the drive's state (empty for an ideal torque source)
    ops = CasadiBackend(robot, payload=True, inertias=inertias)
    disturbance = [tuple(tau_d[(2 * j + i) * nv : (2 * j + i + 1) * nv] for i in range(3)) for j in range(m)]
    if not plant.steps_drive:
        tau = plant.applied_torque(ops, tau_in)
        qk, vk, xa_next = q, v, xa
        for j, (d0, d1, d2) in enumerate(disturbance):
            qk, vk = plant.rk4(ops, qk, vk, tau, d0, d1, d2, payload[j], h_s)
    else:
        steps = [(d0, d1, d2, payload[j]) for j, (d0, d1, d2) in enumerate(disturbance)]
        qk, vk, xa_next, tau = plant.drive_sample(ops, q, v, xa, tau_in, steps, h_s)
    tool = frame_function(robot, "frame_placement", robot.tool_frame_id)
    y_plant = ca.vertcat(q, v, tau, ops.difference(q, qd), tool(q)[0], tool(qd)[0])
    return ca.Function(
        "plant",
        [xp, u, tau_in],
        [ca.vertcat(qk, vk, inertias, xa_next) if n_drive else ca.vertcat(qk, vk, inertias), y_plant],
        ["x", "u", "tau"],
        ["x_next", "y"],
    )


def u_layout(nq: int, nv: int, m: int) -> dict[str, tuple[int, int]]:
    """Offsets of the parts of a sample's input u (see :func:`sample_inputs`), and ``"u"``: all of it."""
    out, row = {}, 0
    for name, n in (("first", 1), ("t", 1), ("noise_q", nv), ("noise_v", nv), ("qd", nq), ("dqd", nv),
                    ("ddqd", nv), ("payload", m), ("tau_d", (2 * m + 1) * nv)):  # fmt: skip
        out[f"u.{name}"] = (row, row + n)
        row += n
    out["u"] = (0, row)
    return out
