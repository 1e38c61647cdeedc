"""Interrupted ``bench`` and ``sweep``: no process survives, a resume completes, outputs match.

Each test starts the command in its own session, signals the parent alone (SIGINT, SIGTERM or
SIGKILL), then checks by process group and by PID that nothing of the run is left, starts the
same command again, and compares its outputs with those of an uninterrupted run. The signal
lands at a seeded random moment while the workers run, or, deterministically, at each named
moment of the command (``outputs.checkpoint``: before the first run, between runs, with the
outputs written, during the move into place, after the end), whatever the machine's speed.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads processes from /proc")

CLI = [sys.executable, "-m", "sensorless_ctrl.cli"]
# --no-figures: what is compared after a resume is the tables, metrics and runs (the figures of a
# whole benchmark are tested in test_cli). The bench's own runs are compiled, as by default: the
# study before them is most of its time, where the random signals land.
BENCH = [
    "bench",
    "--duration",
    "0.5",
    "--no-figures",
    "--quiet",
    "--workers",
    "2",
    "--conditions",
    "2",
]
SWEEP = [
    "sweep",
    str(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"),
    "--n",
    "6",
    "--seed",
    "5",
    "--duration",
    "0.4",
    "--engine",
    "python",
    "--workers",
    "2",
    "--quiet",
    "--vary",
    "plant.payload.masses_kg.1=0:1",
]
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -signal.SIGKILL}
#: How long a stopped command may take to exit; the target is 1 s, the rest is slack for a loaded machine.
STOP_S = 2.5


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()  # state, ppid, pgrp, ...


def alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def group(pgid: int) -> set[int]:
    """The live processes of a process group."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat(int(entry.name))
            if fields is not None and fields[0] not in ("Z", "X") and int(fields[2]) == pgid:
                out.add(int(entry.name))
    return out


def children(pid: int) -> set[int]:
    try:
        return {int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}
    except OSError:
        return set()


def interrupt(
    argv: list[str], sig: int, rng: random.Random | None = None, at: str | None = None, marker: Path | None = None
) -> tuple[subprocess.CompletedProcess, set[int]]:
    """Run ``argv`` and signal its parent; return it and every PID seen.

    The signal lands at a random moment once the workers run (``rng``), or when the command
    stands at its checkpoint ``at`` (it then writes ``marker`` and waits for the signal).
    """
    env = dict(os.environ)
    if at is not None:
        assert marker is not None and not marker.exists()
        env.update(SENSORLESS_CTRL_PAUSE_AT=at, SENSORLESS_CTRL_PAUSE_FILE=str(marker))
    proc = subprocess.Popen(
        [*CLI, *argv], start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    seen = {proc.pid}
    deadline = time.monotonic() + 120
    if at is not None:
        while not (marker is not None and marker.exists()) and proc.poll() is None and time.monotonic() < deadline:
            seen |= group(proc.pid)
            time.sleep(0.02)
        assert proc.poll() is None, f"the command ended before it reached {at!r}: {proc.communicate()[1]}"
        assert marker is not None and marker.exists(), f"the command did not reach {at!r} within 120 s"
        seen |= group(proc.pid)
    else:
        assert rng is not None
        while not children(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the command ended before its workers started"
        moment = time.monotonic() + rng.uniform(0.0, 1.2)
        while time.monotonic() < moment and proc.poll() is None:
            seen |= group(proc.pid)
            time.sleep(0.02)
        assert len(seen) > 1, "no worker was seen"
    sent = time.monotonic()
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{argv[0]} did not stop within 30 s of {signal.Signals(sig).name}")
    stopped = time.monotonic() - sent
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    if proc.returncode == 0:
        return done, seen  # it finished before the signal arrived: nothing to check but orphans
    assert proc.returncode == EXIT[sig], (proc.returncode, err)
    if sig != signal.SIGKILL:
        assert stopped < STOP_S, f"{argv[0]} took {stopped:.2f} s to stop after {signal.Signals(sig).name}"
        assert "Traceback" not in err and "interrupted by" in err, err
        assert "resume" in err or "nothing was kept" in err, err
        assert "no output folder was completed" not in err, err
    deadline = time.monotonic() + 5
    while (group(proc.pid) or any(alive(p) for p in seen)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not group(proc.pid), f"processes of the group survive: {group(proc.pid)}"
    assert not [p for p in seen if alive(p)], "a process of the run survives"
    return done, seen


def debris(root: Path) -> list[Path]:
    """Half-written files (``*.part*``) and left-over old folders; a resumable staging folder is not debris."""
    return [p for p in root.rglob("*") if (".part" in p.name and not p.name.endswith(".partial")) or ".old-" in p.name]


def run_cli(argv: list[str], code: int = 0) -> subprocess.CompletedProcess:
    done = subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=300)
    assert done.returncode == code, done.stderr
    return done


@pytest.fixture(scope="module")
def bench_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench_ref") / "out"
    run_cli([*BENCH, "--out", str(out)])
    assert not (out / "figures").exists() or not any((out / "figures").iterdir())  # --no-figures
    text = (out / "report.md").read_text()
    assert "figures/" not in text and "run without figures (`--no-figures`)" in text
    return out


@pytest.fixture(scope="module")
def sweep_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep_ref") / "out"
    run_cli([*SWEEP, "--out", str(out)])
    return out


def _without_wall(data):
    if isinstance(data, dict):
        return {k: _without_wall(v) for k, v in data.items() if k != "wall_s"}
    if isinstance(data, list):
        return [_without_wall(v) for v in data]
    return data


def assert_same_bench(a: Path, b: Path) -> None:
    assert (a / "iae.csv").read_bytes() == (b / "iae.csv").read_bytes()
    for name in ("identification.json", "verdicts.json", "region.json", "calibration.json"):  # the study's
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ma, mb = (json.loads((x / "metrics.json").read_text()) for x in (a, b))
    assert _without_wall(ma) == _without_wall(mb)
    files = sorted(p.name for p in (a / "runs").iterdir())
    assert files == sorted(p.name for p in (b / "runs").iterdir())
    for name in files:
        if name.endswith(".npz"):
            with np.load(a / "runs" / name) as x, np.load(b / "runs" / name) as y:
                assert x.files == y.files
                for key in x.files:
                    assert np.array_equal(x[key], y[key]), (name, key)


def check_stopped_bench(first: subprocess.CompletedProcess, out: Path, sig: int) -> bool:
    """What the stopped ``bench`` says agrees with what it left; returns whether its output is complete."""
    partial = out.with_name(f".{out.name}.partial")
    err = first.stderr
    if first.returncode == 0 or "was complete before the signal" in err:
        complete = True
    elif sig == signal.SIGKILL:  # nothing is said: what is on disk tells
        complete = out.is_dir()
    else:
        complete = False
        if "nothing was kept" in err:  # stopped before any run had finished
            assert not partial.exists()
        else:
            assert "kept" in err and partial.is_dir() and str(partial) in err, err
            # the count said is the records on disk: the study's (records/) and the bench's own (runs/)
            said = int(re.search(r"kept (\d+) finished runs", err).group(1))
            assert said == sum(len(list((partial / sub).glob("*.json"))) for sub in ("records", "runs")), err
    if complete:
        assert out.is_dir() and (out / "report.md").is_file() and not partial.exists()
        assert not (out / ".lock").exists()
    else:
        assert not out.exists()
    return complete


def resume_bench(out: Path, complete: bool) -> None:
    """Start the same command again: it resumes, or it refuses the finished output in plain words."""
    if complete:
        refused = run_cli([*BENCH, "--out", str(out)], code=2)
        msg = refused.stderr
        assert f"'{out}' already exists" in msg and "finished output of this same study" in msg, msg
        assert "pass --force to replace it" in msg and "does not exist" not in msg, msg
    else:
        run_cli([*BENCH, "--out", str(out)])
    assert not out.with_name(f".{out.name}.partial").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_interrupted_bench_leaves_no_process_and_resumes_to_the_same_outputs(sig, bench_reference, tmp_path):
    rng = random.Random(int(sig))
    out = tmp_path / "bench"
    first, _ = interrupt([*BENCH, "--out", str(out)], sig, rng)
    resume_bench(out, check_stopped_bench(first, out, sig))
    assert_same_bench(out, bench_reference)
    assert debris(tmp_path) == []


#: The windows a signal can land in, in the order the command meets them, each with what must
#: follow: "kept" (a staging folder to resume from, or nothing kept) or "complete" (the output in place).
WINDOWS = {
    signal.SIGINT: [
        ("started", "kept"),
        ("run-stored", "kept"),
        ("bench-run-stored", "kept"),
        ("outputs-written", "kept"),
        ("committing", "complete"),  # held back during the move: it lands once the output is in place
    ],
    signal.SIGTERM: [("outputs-written", "kept"), ("finished", "complete")],
    signal.SIGKILL: [
        ("bench-run-stored", "kept"),
        ("committing", "kept"),  # killed before the move: the staging folder is whole
        ("finished", "complete"),
    ],
}


@pytest.mark.parametrize("sig", list(WINDOWS), ids=lambda s: s.name)
def test_a_signal_in_every_window_of_bench_agrees_with_what_it_leaves(sig, bench_reference, tmp_path):
    """The signal lands at each named moment in turn, each start resuming the last: what it says is what it left."""
    out = tmp_path / "bench"
    for i, (at, expected) in enumerate(WINDOWS[sig]):
        first, _ = interrupt([*BENCH, "--out", str(out)], sig, at=at, marker=tmp_path / f"paused-{i}")
        assert first.returncode == EXIT[sig], (at, first.returncode, first.stderr)
        complete = check_stopped_bench(first, out, sig)
        assert complete == (expected == "complete"), (at, first.stderr)
        if sig != signal.SIGKILL:
            assert ("was complete before the signal" in first.stderr) == complete, (at, first.stderr)
        assert debris(tmp_path) == [], at
    resume_bench(out, complete=True)
    assert_same_bench(out, bench_reference)
    assert not list(tmp_path.glob(".bench.*"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_interrupted_sweep_leaves_no_process_and_resumes_to_the_same_outputs(sig, sweep_reference, tmp_path):
    rng = random.Random(100 + int(sig))
    out = tmp_path / "sweep"
    interrupt([*SWEEP, "--out", str(out)], sig, rng)
    run_cli([*SWEEP, "--out", str(out)])
    for name in ("summary.json", "summary.csv"):
        assert (out / name).read_bytes() == (sweep_reference / name).read_bytes(), name
    assert debris(tmp_path) == []


def test_a_killed_run_leaves_a_staging_folder_that_the_next_run_removes(tmp_path):
    out = tmp_path / "run"
    argv = [*CLI, "run", str(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml"), "--engine", "python", "--quiet"]
    proc = subprocess.Popen([*argv, "--duration", "5", "--out", str(out)], start_new_session=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".run.partial-*")) and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    assert list(tmp_path.glob(".run.partial-*")), "the run should be killed while it works"
    run_cli([*argv[len(CLI) :], "--duration", "0.05", "--out", str(out)])
    assert (out / "result.npz").is_file()
    assert not list(tmp_path.glob(".run.partial-*"))


def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_a_stopped_pool_leaves_no_pipe_for_the_exit_hook_to_write_to():
    """After ``stop``, the executor's manager thread has ended and closed its wake-up pipe.

    Otherwise the interpreter's exit hook of concurrent.futures may write to the pipe as the
    thread closes it, and an interrupted command ends with "OSError: Bad file descriptor".
    """
    from concurrent.futures import process

    from sensorless_ctrl._workers import WorkerPool

    pool = WorkerPool(2)
    futures = [pool.submit(_sleep, 5.0) for _ in range(4)]
    while not any(f.running() for f in futures):
        time.sleep(0.01)
    manager = pool.executor._executor_manager_thread
    assert manager is not None and manager.is_alive()
    pool.stop()
    assert not manager.is_alive()
    wakeup = process._threads_wakeups.get(manager)
    assert wakeup is None or wakeup._closed


def test_an_interruption_handled_after_passing_through_exec_exits_with_its_code(tmp_path):
    """CPython notes a KeyboardInterrupt that passed through ``exec`` of a string (SciPy's lazy imports) as
    unhandled, and ``python -m`` then dies by SIGINT at exit whatever it returns: the CLI clears the note.

    Measured on 3.11: without the clearing the module exits by SIGINT (-2); with it, with its code.
    """
    (tmp_path / "lands_in_exec.py").write_text(
        "import sys\n"
        "from sensorless_ctrl.cli import _forget_unhandled_interrupt\n"
        "try:\n"
        "    exec('raise KeyboardInterrupt')\n"
        "except KeyboardInterrupt:\n"
        "    if sys.argv[1] == 'forget':\n"
        "        _forget_unhandled_interrupt()\n"
        "sys.exit(130)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    run = [sys.executable, "-m", "lands_in_exec"]
    assert subprocess.run([*run, "forget"], env=env, cwd=tmp_path).returncode == 130
    quirk = subprocess.run([*run, "keep"], env=env, cwd=tmp_path).returncode
    assert quirk in (130, -signal.SIGINT)  # -2 where CPython has the quirk (3.11), 130 where it does not


def test_an_interrupted_command_exits_even_if_the_shutdown_blocks(tmp_path):
    """A thread that never ends would hold the interpreter's exit forever: the program leaves after its grace."""
    from sensorless_ctrl.cli import EXIT_GRACE_S

    (tmp_path / "blocked_exit.py").write_text(
        "import threading, sys\n"
        "import sensorless_ctrl.cli as cli\n"
        "threading.Thread(target=threading.Event().wait).start()  # not a daemon: the exit waits for it\n"
        "cli.main = lambda argv=None: 130  # a command interrupted by SIGINT, its work kept\n"
        "cli.EXIT_GRACE_S = 0.5  # (the program's is longer)\n"
        "cli.entry()\n"
    )
    start = time.monotonic()
    proc = subprocess.run([sys.executable, str(tmp_path / "blocked_exit.py")], timeout=60)
    assert proc.returncode == 130
    assert 0.5 <= time.monotonic() - start < 10 and EXIT_GRACE_S >= 1.0


def test_an_interrupted_command_with_a_stuck_pool_thread_exits_at_once(tmp_path):
    """A killed worker that was writing its result leaves the pool's manager thread blocked for good
    (reproduced: a 400 MB result, the worker killed mid-write); the interpreter's exit would wait for
    that thread, so ``entry`` exits at once with the command's code when a stopped pool reports one.
    The stand-in here is a non-daemon thread that never ends, registered as a stopped pool's."""
    script = tmp_path / "stuck.py"
    script.write_text(
        "import sys, threading\n"
        "from sensorless_ctrl import _workers, cli\n"
        "never = threading.Event()\n"
        "thread = threading.Thread(target=never.wait)\n"
        "thread.start()\n"
        "if sys.argv[1] == 'stuck':\n"
        "    _workers._STUCK.append(thread)\n"
        "cli.main = lambda argv=None: 130\n"
        "cli.entry()\n"
    )
    for case, longest in (("stuck", 2.0), ("other", 30.0)):
        start = time.monotonic()
        proc = subprocess.run([sys.executable, str(script), case], capture_output=True, text=True, timeout=60)
        took = time.monotonic() - start
        assert proc.returncode == 130, (case, proc.stderr)
        assert took < longest, (case, took)
        if case == "other":  # any other blocked exit waits for the grace, then leaves
            from sensorless_ctrl.cli import EXIT_GRACE_S

            assert took >= EXIT_GRACE_S
