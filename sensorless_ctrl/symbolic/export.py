"""Saving, C code generation, compilation and loading of CasADi functions.

Each function is saved as CasADi's serialized ``NAME.casadi`` (loadable with
``casadi.Function.load``) and/or generated as ``NAME.c`` (``casadi.CodeGenerator``), compiled
with the system C compiler (``$CC``, default ``cc``) into ``libNAME.so`` and loaded back with
``casadi.external`` to check it returns the same numbers.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from sensorless_ctrl.errors import MissingDependencyError, SensorlessCtrlError

__all__ = [
    "UNITS",
    "ExportedFunction",
    "c_compiler",
    "compile_c",
    "compile_objects",
    "compile_units",
    "export_function",
    "link_objects",
    "load_compiled",
]

#: Units of the named inputs and outputs, for the README written beside the exports.
UNITS = {
    "q": "joint configuration [rad or m; (cos θ, sin θ) for continuous joints]",
    "v": "joint velocity [rad/s or m/s]",
    "a": "joint acceleration [rad/s² or m/s²]",
    "tau": "joint torque [N·m or N]",
    "M": "joint-space inertia matrix [kg·m²]",
    "C": "Coriolis matrix (Christoffel, as Pinocchio's computeCoriolisMatrix) [kg·m²/s]",
    "g": "generalized gravity [N·m]",
    "nle": "nonlinear effects C(q, v) v + g(q) [N·m]",
    "p": "tool position in the base frame [m]",
    "R": "tool orientation in the base frame (3 × 3 rotation)",
    "J": "tool Jacobian, LOCAL_WORLD_ALIGNED, linear rows first [m/rad; 1]",
    "payload_kg": "point mass at the tool frame [kg]",
    "z0": "differentiator position state [rad]",
    "z1": "differentiator velocity state [rad/s]",
    "y": "measured joint configuration [rad]",
    "z0_next": "next differentiator position state [rad]",
    "z1_next": "next differentiator velocity state [rad/s]",
    "w": "super-twisting integral b ∫ sign σ dt [rad/s²]",
    "w_next": "next super-twisting integral [rad/s²]",
    "q_hat": "estimated configuration [rad]",
    "v_hat": "estimated joint velocity [rad/s]",
    "qd": "reference configuration [rad]",
    "dqd": "reference velocity [rad/s]",
    "ddqd": "reference acceleration [rad/s²]",
    "z": "Chen observer state [N·m]",
    "z_next": "next Chen observer state [N·m]",
    "d_hat": "estimated lumped disturbance [N·m]",
}


@dataclass(frozen=True)
class ExportedFunction:
    """Where one exported function was written.

    Attributes:
        name: The function's name.
        casadi_file: The serialized ``.casadi`` file, or None.
        c_file: The generated C source, or None.
        library: The compiled shared library, or None.
    """

    name: str
    casadi_file: Path | None
    c_file: Path | None
    library: Path | None


def c_compiler() -> str | None:
    """The C compiler to use (``$CC`` or ``cc``), or None if there is none."""
    return shutil.which(os.environ.get("CC", "cc"))


def compile_c(c_file: Path, library: Path, optimize: tuple[str, ...] = ("-O2",)) -> Path:
    """Compile generated C into a shared library.

    Raises:
        MissingDependencyError: No C compiler (set ``$CC`` or install one, e.g. ``apt-get install gcc``).
        SensorlessCtrlError: The compiler failed.
    """
    cc = c_compiler()
    if cc is None:
        raise MissingDependencyError(
            f"no C compiler found (looked for {os.environ.get('CC', 'cc')!r}): install one (e.g. apt-get install gcc) "
            "or set $CC (`sensorless-ctrl export --format casadi` needs none)"
        )
    cmd = [cc, *optimize, "-shared", "-fPIC", str(c_file), "-o", str(library), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SensorlessCtrlError(f"compiling {c_file} failed: {proc.stderr.strip()[:2000]}")
    return library


def compile_units(c_files: list[Path], library: Path, optimize: tuple[str, ...] = ("-O2",), jobs: int = 0) -> Path:
    """Compile C translation units side by side (``jobs`` at once; 0: one per core) and link one shared library.

    Raises:
        MissingDependencyError: No C compiler.
        SensorlessCtrlError: The compiler or the linker failed.
    """
    objects = [f.with_suffix(".o") for f in c_files]
    try:
        compile_objects(c_files, optimize, jobs)
        link_objects(objects, library, optimize)
    finally:
        for obj in objects:
            obj.unlink(missing_ok=True)
    return library


def _compiler() -> str:
    cc = c_compiler()
    if cc is None:
        raise MissingDependencyError(
            f"no C compiler found (looked for {os.environ.get('CC', 'cc')!r}): install one (e.g. apt-get install gcc) "
            "or set $CC (`sensorless-ctrl export --format casadi` needs none)"
        )
    return cc


def compile_objects(
    c_files: list[Path], optimize: tuple[str, ...] = ("-O2",), jobs: int = 0, cc: str | None = None
) -> list[Path]:
    """Compile C translation units into object files beside them (``name.o``), ``jobs`` at once (0: one per core).

    ``cc``: the compiler (default :func:`c_compiler`).

    Raises:
        MissingDependencyError: No C compiler.
        SensorlessCtrlError: The compiler failed (no compiler is left running, nor a partial object).
    """
    cc = cc or _compiler()
    jobs = jobs or max(1, min(len(c_files), os.cpu_count() or 1))
    objects = [f.with_suffix(".o") for f in c_files]
    pending = list(zip(c_files, objects))
    running: list[tuple[Path, subprocess.Popen[str]]] = []
    try:
        while pending or running:
            while pending and len(running) < jobs:
                src, obj = pending.pop(0)
                cmd = [cc, *optimize, "-fPIC", "-c", str(src), "-o", str(obj)]
                proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                running.append((src, proc))
            src, proc = running.pop(0)
            _, err = proc.communicate()
            if proc.returncode != 0:
                raise SensorlessCtrlError(f"compiling {src} failed: {err.strip()[:2000]}")
    except BaseException:
        for _, proc in running:  # an error or an interruption: no compiler is left running
            proc.kill()
            proc.wait()
        for obj in objects:
            obj.unlink(missing_ok=True)
        raise
    return objects


def link_objects(
    objects: list[Path], library: Path, optimize: tuple[str, ...] = ("-O2",), cc: str | None = None
) -> Path:
    """Link object files into one shared library (``cc``: the compiler, default :func:`c_compiler`).

    Raises:
        MissingDependencyError: No C compiler.
        SensorlessCtrlError: The linker failed.
    """
    cmd = [cc or _compiler(), *optimize, "-shared", *map(str, objects), "-o", str(library), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SensorlessCtrlError(f"linking {library} failed: {done.stderr.strip()[:2000]}")
    return library


def load_compiled(name: str, library: Path) -> ca.Function:
    """The function ``name`` from a compiled library (``casadi.external``)."""
    return ca.external(name, str(library))


def export_function(
    function: ca.Function, out_dir: Path, formats: tuple[str, ...] = ("casadi", "c")
) -> ExportedFunction:
    """Save, generate, compile and check one function.

    Args:
        function: The CasADi function.
        out_dir: Folder to write into (must exist).
        formats: Any of "casadi" and "c".

    Returns:
        The paths written.
    """
    name = function.name()
    casadi_file = c_file = library = None
    if "casadi" in formats:
        casadi_file = out_dir / f"{name}.casadi"
        function.save(str(casadi_file))
    if "c" in formats:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        cg.add(function)
        cg.generate(str(out_dir) + os.sep)
        c_file = out_dir / f"{name}.c"
        library = compile_c(c_file, out_dir / f"lib{name}.so")
        _check_same(function, load_compiled(name, library))
    return ExportedFunction(name, casadi_file, c_file, library)


def _check_same(reference: ca.Function, compiled: ca.Function) -> None:
    rng = np.random.default_rng(0)
    args = [rng.uniform(-1, 1, reference.size_in(i)) for i in range(reference.n_in())]
    for a, b in zip(reference.call(args), compiled.call(args)):
        if not np.allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12):
            raise SensorlessCtrlError(f"the compiled {reference.name()} disagrees with the symbolic function")


def describe(function: ca.Function) -> str:
    """Markdown lines listing a function's inputs and outputs with their sizes and units."""
    lines = [f"### `{function.name()}`", ""]
    for kind, n, names, sizes in (
        ("input", function.n_in(), function.name_in, function.size_in),
        ("output", function.n_out(), function.name_out, function.size_out),
    ):
        for i in range(n):
            nm = names(i)
            shape = "×".join(str(s) for s in sizes(i))
            lines.append(f"- {kind} `{nm}` ({shape}): {UNITS.get(nm, '')}")
    return "\n".join(lines)
