"""Checks of a deployed C package beyond its replay: warnings, static analysis, sanitizers, fuzzing, stack.

Every check drives the package's own files (``make strict``, ``make cppcheck``, ``make sanitize``,
``make fuzz`` do the same by hand) and needs a tool that a machine may lack; each says which is
missing instead of passing silently:

* :func:`strict_build`: every C file with ``-Wall -Wextra -Wpedantic -Werror`` (gcc or clang);
* :func:`run_cppcheck`: cppcheck's warning, style, performance and portability checks;
* :func:`sanitized_replay`: ``replay`` and ``timing`` built with AddressSanitizer and
  UndefinedBehaviorSanitizer, run on the recording;
* :func:`fuzz`: the libFuzzer targets (clang) over the recording reader and ``ctrl_step``, and
  :func:`fuzz_coverage` the lines and branches their corpus reached (llvm-cov);
* :func:`stack_usage` (from :mod:`sensorless_ctrl.deploy`): ``ctrl_step``'s stack, from gcc's call graph;
* :class:`CPackage`: ``ctrl_init`` and ``ctrl_step`` called from Python (ctypes), for tests and
  hardware-in-the-loop benches.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensorless_ctrl.deploy import (
    DEPLOY_FLAGS,
    FAULT_BITS,
    SAFE_TORQUES,
    SANITIZE_FLAGS,
    WARNING_FLAGS,
    StackReport,
    stack_usage,
)
from sensorless_ctrl.errors import MissingDependencyError, SensorlessCtrlError

__all__ = [
    "FAULTS",
    "CPackage",
    "FuzzReport",
    "StackReport",
    "fuzz",
    "fuzz_coverage",
    "has_libfuzzer",
    "run_cppcheck",
    "sanitized_replay",
    "stack_usage",
    "strict_build",
]

#: The fault bits of ``ctrl_step`` (``controller.h``), by name: "measurement", "jump", "reference", ...
FAULTS = {name.removeprefix("CTRL_E_").lower(): bit for bit, name, _ in FAULT_BITS}

_SOURCES = ("controller.c", "laws.c", "recording.c", "replay.c", "timing.c", "loop.c")
_FUZZ_SOURCES = ("fuzz_recording.c", "fuzz_step.c")


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float | None = None) -> Any:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False, env=env, timeout=timeout)


def _tool(*names: str) -> str | None:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    return None


def strict_build(folder: str | Path, compiler: str) -> None:
    """Compile every C file of the package with ``compiler`` and warnings as errors.

    Raises:
        MissingDependencyError: ``compiler`` is not installed.
        SensorlessCtrlError: A warning (the compiler's message).
    """
    folder = Path(folder)
    cc = _tool(compiler)
    if cc is None:
        raise MissingDependencyError(f"{compiler} is not installed (apt-get install {compiler})")
    for name in (*_SOURCES, *_FUZZ_SOURCES):
        proc = _run([cc, *DEPLOY_FLAGS, *WARNING_FLAGS, "-Werror", "-c", name, "-o", os.devnull], folder)
        if proc.returncode != 0:
            raise SensorlessCtrlError(f"{compiler} warns on {name}: {proc.stderr.strip()[:3000]}")


def run_cppcheck(folder: str | Path) -> list[str]:
    """The findings of cppcheck on the package's C files (an empty list: none).

    Raises:
        MissingDependencyError: cppcheck is not installed.
    """
    exe = _tool("cppcheck")
    if exe is None:
        raise MissingDependencyError("cppcheck is not installed (apt-get install cppcheck)")
    template = "{file}:{line}: {severity}: {message} [{id}]"
    cmd = [exe, "--std=c99", "--enable=warning,style,performance,portability", "--quiet", f"--template={template}"]
    proc = _run([*cmd, *_SOURCES, *_FUZZ_SOURCES], Path(folder))
    return [line for line in proc.stderr.splitlines() if line.strip()]


def _sanitizer_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ASAN_OPTIONS"] = "abort_on_error=0:halt_on_error=1:detect_leaks=1"
    env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1"
    return env


def _sanitizer_report(text: str) -> bool:
    return "runtime error:" in text or "Sanitizer" in text


def sanitized_replay(folder: str | Path, compiler: str | None = None, steps: int = 20_000) -> dict[str, str]:
    """Build ``replay-san`` and ``timing-san`` (ASan + UBSan) and run them on the package's recording.

    Returns:
        Their standard outputs, by program.

    Raises:
        MissingDependencyError: No compiler, or it cannot link the sanitizers' runtime.
        SensorlessCtrlError: A sanitizer report or a failed program (its output).
    """
    folder = Path(folder)
    cc = _tool(compiler) if compiler else _tool("gcc", "clang", "cc")
    if cc is None:
        raise MissingDependencyError("no C compiler with sanitizers (apt-get install gcc)")
    common = ["-std=c99", "-ffp-contract=off", "-fno-math-errno", *SANITIZE_FLAGS]
    outputs = {}
    for prog, args in (("replay", ["recording.bin"]), ("timing", ["recording.bin", str(int(steps))])):
        exe = f"{prog}-san"
        build = _run([cc, *common, "-o", exe, f"{prog}.c", "recording.c", "controller.c", "laws.c", "-lm"], folder)
        if build.returncode != 0:
            if "asan" in build.stderr or "ubsan" in build.stderr:
                raise MissingDependencyError(f"{cc} cannot link the sanitizers: {build.stderr.strip()[:500]}")
            raise SensorlessCtrlError(f"building {exe} failed: {build.stderr.strip()[:2000]}")
        proc = _run([f"./{exe}", *args], folder, env=_sanitizer_env())
        if proc.returncode != 0 or _sanitizer_report(proc.stderr):
            raise SensorlessCtrlError(f"{exe} exited {proc.returncode}: {proc.stderr.strip()[:3000]}")
        outputs[prog] = proc.stdout
    return outputs


def has_libfuzzer(compiler: str = "clang") -> bool:
    """``compiler`` links ``-fsanitize=fuzzer`` (clang with its compiler-rt)."""
    cc = _tool(compiler)
    if cc is None:
        return False
    with tempfile.TemporaryDirectory(prefix="sc-fuzz-probe-") as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text(
            "#include <stddef.h>\n#include <stdint.h>\n"
            "int LLVMFuzzerTestOneInput(const uint8_t* d, size_t n) { (void)d; (void)n; return 0; }\n"
        )
        proc = _run([cc, "-fsanitize=fuzzer", str(src), "-o", str(Path(tmp) / "probe")], Path(tmp))
        linked: bool = proc.returncode == 0
        return linked


@dataclass(frozen=True)
class FuzzReport:
    """What a libFuzzer run of one target did.

    Attributes:
        target: "recording" (the recording reader, then a replay of what it accepts) or "step"
            (``ctrl_init``/``ctrl_step`` on changed inputs, with their invariants checked).
        inputs: Inputs executed.
        crashes: Inputs that crashed, failed a check or drew a sanitizer report (0 or 1: libFuzzer
            stops at the first).
        edges: Coverage counters (edges) reached, as libFuzzer counts them.
        features: Coverage features reached.
        seconds: Wall time.
        corpus: The folder of the inputs that reached new coverage (kept for :func:`fuzz_coverage`);
            a crashing input is written to ``fuzz-crashes-TARGET`` beside it.
        report: libFuzzer's last lines (the crash's, when there is one).
    """

    target: str
    inputs: int
    crashes: int
    edges: int
    features: int
    seconds: float
    corpus: Path
    report: str


def _seed_recording(folder: Path, samples: int) -> bytes:
    """The package's recording cut to its first ``samples`` samples (a valid file, small enough to mutate)."""
    data = (folder / "recording.bin").read_bytes()
    info = json.loads((folder / "deploy.json").read_text(encoding="utf-8"))
    row = 8 * (1 + 2 * info["nq"] + 4 * info["nv"])
    n = min(samples, (len(data) - 88) // row)
    head = bytearray(data[:88])
    head[64:72] = np.int64(n).tobytes()
    return bytes(head) + data[88 : 88 + n * row]


def _build_fuzzer(folder: Path, target: str, cc: str, extra: tuple[str, ...] = ()) -> str:
    exe = f"fuzz-{target}" + ("-cov" if extra else "")
    cmd = [cc, "-std=c99", "-ffp-contract=off", "-fno-math-errno", *SANITIZE_FLAGS, "-fsanitize=fuzzer", *extra]
    proc = _run([*cmd, "-o", exe, f"fuzz_{target}.c", "recording.c", "controller.c", "laws.c", "-lm"], folder)
    if proc.returncode != 0:
        raise SensorlessCtrlError(f"building {exe} failed: {proc.stderr.strip()[:2000]}")
    return exe


def fuzz(
    folder: str | Path, target: str, runs: int, *, seed: int = 1, compiler: str = "clang", max_len: int = 4096
) -> FuzzReport:
    """Run a libFuzzer target of the package for ``runs`` inputs from a seeded start.

    The corpus starts from the package's recording (its first samples, for "recording"; a few
    byte strings, for "step") and grows in ``folder/fuzz-corpus-TARGET``.

    Raises:
        MissingDependencyError: ``compiler`` cannot build libFuzzer targets.
        SensorlessCtrlError: The target did not build.
    """
    folder = Path(folder)
    if target not in ("recording", "step"):
        raise SensorlessCtrlError(f"unknown fuzz target {target!r}: 'recording' or 'step'")
    cc = _tool(compiler)
    if cc is None or not has_libfuzzer(compiler):
        raise MissingDependencyError(f"{compiler} with libFuzzer is needed (apt-get install clang)")
    exe = _build_fuzzer(folder, target, cc)
    corpus = folder / f"fuzz-corpus-{target}"
    corpus.mkdir(exist_ok=True)
    if target == "recording":
        (corpus / "seed-2-samples").write_bytes(_seed_recording(folder, 2))
        (corpus / "seed-5-samples").write_bytes(_seed_recording(folder, 5))
    else:
        (corpus / "seed-clean").write_bytes(bytes([0, 10]) + bytes([3]) * 64)
        (corpus / "seed-nan").write_bytes(bytes([1, 2, 3, 3, 0x13, 7, 0, 3, 3, 3]))
    crashes = folder / f"fuzz-crashes-{target}"
    crashes.mkdir(exist_ok=True)
    args = [f"./{exe}", f"-runs={int(runs)}", f"-seed={int(seed)}", f"-max_len={int(max_len)}"]
    args += ["-print_final_stats=1", "-close_fd_mask=1", f"-artifact_prefix={crashes.name}/", str(corpus.name)]
    env = _sanitizer_env()
    env["SC_FUZZ_RECORDING"] = str(folder / "recording.bin")
    import time

    start = time.perf_counter()
    proc = _run(args, folder, env=env)
    seconds = time.perf_counter() - start
    text = proc.stderr
    executed = re.findall(r"stat::number_of_executed_units:\s*(\d+)", text)
    cov = re.findall(r"cov: (\d+) ft: (\d+)", text)
    crashed = proc.returncode != 0 or "==ERROR" in text or "deadly signal" in text or _sanitizer_report(text)
    lines = text.strip().splitlines()
    causes = [line for line in lines if "check failed" in line or "runtime error" in line or "ERROR:" in line]
    tail = "\n".join([*causes[:5], *lines[-30:]])
    return FuzzReport(
        target,
        int(executed[-1]) if executed else 0,
        int(crashed),
        int(cov[-1][0]) if cov else 0,
        int(cov[-1][1]) if cov else 0,
        seconds,
        corpus,
        tail,
    )


def fuzz_coverage(folder: str | Path, target: str, compiler: str = "clang") -> dict[str, dict[str, float]]:
    """The lines and branches of the package's C files that a fuzz target's corpus executes (llvm-cov).

    Returns:
        Per file (and "TOTAL"): {"lines": share covered, "branches": share covered}.

    Raises:
        MissingDependencyError: clang, llvm-profdata or llvm-cov is missing.
    """
    folder = Path(folder)
    cc = _tool(compiler)
    version = ""
    if cc is not None:
        m = re.search(r"version (\d+)", _run([cc, "--version"], folder).stdout)
        version = f"-{m.group(1)}" if m else ""
    profdata = _tool(f"llvm-profdata{version}", "llvm-profdata")
    cov = _tool(f"llvm-cov{version}", "llvm-cov")
    if cc is None or profdata is None or cov is None:
        raise MissingDependencyError("clang, llvm-profdata and llvm-cov are needed (apt-get install clang llvm)")
    exe = _build_fuzzer(folder, target, cc, ("-fprofile-instr-generate", "-fcoverage-mapping"))
    env = _sanitizer_env()
    env["SC_FUZZ_RECORDING"] = str(folder / "recording.bin")
    env["LLVM_PROFILE_FILE"] = str(folder / f"{exe}.profraw")
    _run([f"./{exe}", "-runs=0", f"fuzz-corpus-{target}"], folder, env=env)
    _run([profdata, "merge", "-sparse", f"{exe}.profraw", "-o", f"{exe}.profdata"], folder)
    proc = _run([cov, "report", f"./{exe}", f"-instr-profile={exe}.profdata"], folder)
    out: dict[str, dict[str, float]] = {}
    for line in proc.stdout.splitlines():
        words = line.split()
        if not words or not (words[0].endswith(".c") or words[0] == "TOTAL"):
            continue
        shares = [float(w.rstrip("%")) / 100 for w in words if w.endswith("%") or w == "-"]
        # Regions, Functions, Lines, Branches: each "count missed share"
        if len(shares) >= 4:
            out[words[0]] = {"regions": shares[0], "functions": shares[1], "lines": shares[2], "branches": shares[3]}
    for suffix in (".profraw", ".profdata", ""):
        (folder / f"{exe}{suffix}").unlink(missing_ok=True)
    return out


class CPackage:
    """A built package's ``ctrl_init`` / ``ctrl_step``, called from Python through ctypes.

    Builds ``libcontroller.so`` from ``controller.c`` and ``laws.c`` at the package's flags (the same
    code as ``replay``'s), so a test or a bench can drive the deployed controller with any input::

        pkg = CPackage(folder)
        pkg.init(q0)                      # the default configuration, or init(q0, safe_torque="zero", ...)
        status, tau = pkg.step(t, q, None, q_ref, dq_ref, ddq_ref)
    """

    def __init__(self, folder: str | Path) -> None:
        from sensorless_ctrl.symbolic.export import c_compiler

        self.folder = Path(folder).resolve()
        self.info = json.loads((self.folder / "deploy.json").read_text(encoding="utf-8"))
        self.nq, self.nv = int(self.info["nq"]), int(self.info["nv"])
        lib = self.folder / "libcontroller.so"
        if not lib.exists():
            cc = c_compiler()
            if cc is None:
                raise MissingDependencyError("no C compiler found: install one (e.g. apt-get install gcc)")
            cmd = [cc, *DEPLOY_FLAGS, "-fPIC", "-shared", "-o", lib.name, "controller.c", "laws.c", "-lm"]
            proc = _run(cmd, self.folder)
            if proc.returncode != 0:
                raise SensorlessCtrlError(f"building {lib} failed: {proc.stderr.strip()[:2000]}")
        self._lib = ctypes.CDLL(str(lib))
        nv = self.nv

        class Config(ctypes.Structure):
            _fields_ = [
                ("safe_torque", ctypes.c_int),
                ("max_missed", ctypes.c_int),
                ("max_step", ctypes.c_double * nv),
                ("max_speed", ctypes.c_double * nv),
                ("limit_margin", ctypes.c_double),
                ("pair_tol", ctypes.c_double),
            ]

        self._Config = Config
        self._lib.ctrl_state_size.restype = ctypes.c_size_t
        self._state = ctypes.create_string_buffer(int(self._lib.ctrl_state_size()))
        dbl = ctypes.POINTER(ctypes.c_double)
        self._lib.ctrl_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, dbl, dbl]
        self._lib.ctrl_step.argtypes = [ctypes.c_void_p, ctypes.c_double, dbl, dbl, dbl, dbl, dbl, dbl]
        self._lib.ctrl_q_hat.restype = dbl
        self._lib.ctrl_v_hat.restype = dbl
        self._lib.ctrl_q_hat.argtypes = self._lib.ctrl_v_hat.argtypes = [ctypes.c_void_p]
        self._lib.ctrl_fault_joint.argtypes = [ctypes.c_void_p]
        self._lib.ctrl_fault_text.restype = ctypes.c_char_p
        self._lib.ctrl_default_config.argtypes = [ctypes.c_void_p]

    @staticmethod
    def _ptr(x: Any) -> Any:
        if x is None:
            return None
        arr = np.ascontiguousarray(x, dtype=np.float64)
        return arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), arr

    def config(self, **changes: Any) -> Any:
        """The default ``ctrl_config`` with ``changes`` (safe_torque by name, max_step as an array, ...)."""
        cfg = self._Config()
        self._lib.ctrl_default_config(ctypes.byref(cfg))
        for key, value in changes.items():
            if key == "safe_torque":
                value = SAFE_TORQUES.index(value) if isinstance(value, str) else value
            if key in ("max_step", "max_speed"):
                getattr(cfg, key)[:] = [float(v) for v in np.broadcast_to(value, self.nv)]
            else:
                setattr(cfg, key, value)
        return cfg

    def init(self, q0: Any, v0: Any = None, **config: Any) -> int:
        """``ctrl_init`` with the default configuration and ``config``'s changes; its return value."""
        cfg = self.config(**config)
        q, v = self._ptr(q0), self._ptr(v0)
        status: int = self._lib.ctrl_init(
            self._state, ctypes.byref(cfg), None if q is None else q[0], None if v is None else v[0]
        )
        return status

    def step(self, t: float, q: Any, v: Any, q_ref: Any, dq_ref: Any, ddq_ref: Any) -> tuple[int, np.ndarray]:
        """``ctrl_step``: (its return value, the torque it wrote); None passes a NULL pointer."""
        args = [self._ptr(x) for x in (q, v, q_ref, dq_ref, ddq_ref)]
        tau = np.full(self.nv, np.nan)
        out = tau.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        status = self._lib.ctrl_step(self._state, float(t), *[None if a is None else a[0] for a in args], out)
        return int(status), tau

    @property
    def fault_joint(self) -> int:
        """The joint (0-based) the last refusal names, or -1."""
        joint: int = self._lib.ctrl_fault_joint(self._state)
        return joint

    @property
    def q_hat(self) -> np.ndarray:
        """The configuration estimate of the last accepted sample (``ctrl_q_hat``)."""
        return np.ctypeslib.as_array(self._lib.ctrl_q_hat(self._state), (self.nq,)).copy()

    @property
    def v_hat(self) -> np.ndarray:
        """The velocity estimate of the last accepted sample (``ctrl_v_hat``)."""
        return np.ctypeslib.as_array(self._lib.ctrl_v_hat(self._state), (self.nv,)).copy()

    @staticmethod
    def faults(status: int) -> list[str]:
        """The names of the fault bits in a return value."""
        return [name for name, bit in FAULTS.items() if status & bit]
