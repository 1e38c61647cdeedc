"""Output files and folders that are either complete or absent.

- :func:`atomic_file` writes a file under a temporary name and renames it into place, removing
  the temporary on any failure or interruption.
- :func:`prepare_output` / :func:`commit_output` / :func:`staged_output`: a one-shot command
  (``run``, ``tune``, ``export``) builds its folder as ``.NAME.partial-PID`` and renames it into
  place when complete; on failure the staging folder is removed (nothing in it is worth keeping).
- :class:`ResumableFolder`: a long command (``bench``, ``reproduce``) keeps each finished run in
  ``.NAME.partial`` as it ends. The folder is locked while a command works in it (so two
  commands never share it), survives an interruption or a crash, and the same command started
  again resumes from it.

A folder moves into place with the interrupting signals held back (:func:`signals_deferred`), so
a Ctrl-C or SIGTERM lands before the rename or after it, never between its steps.
:func:`checkpoint` names the moments a signal can land at, for tests: with
``SENSORLESS_CTRL_PAUSE_AT=NAME`` the command stops at the point NAME until a signal arrives.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from sensorless_ctrl.errors import InvalidParameterError, OutputExistsError

__all__ = [
    "ResumableFolder",
    "atomic_file",
    "check_output_folder",
    "checkpoint",
    "commit_output",
    "lock_folder",
    "prepare_output",
    "remove_dead_folders",
    "remove_dead_staging",
    "remove_partial_files",
    "signals_deferred",
    "staged_output",
    "write_text_atomic",
]


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on failure it is removed.

    The temporary name keeps the extension (``.NAME.PID.part.EXT``), for writers that go by it.
    """
    path = Path(path)
    if path.is_dir():
        raise InvalidParameterError("path", str(path), "a file name; this is a folder")
    parent = path.parent
    if not parent.is_dir():
        why = "is a file" if parent.exists() else "does not exist"
        raise InvalidParameterError("path", str(path), "a file in an existing folder", f"{str(parent)!r} {why}")
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.part{path.suffix}")
    try:
        yield tmp
        tmp.replace(path)
    finally:
        if tmp.exists():
            with contextlib.suppress(OSError):
                tmp.unlink()


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def remove_partial_files(folder: Path) -> int:
    """Delete the ``*.part*`` files a killed writer left under ``folder``; returns how many."""
    n = 0
    if Path(folder).is_dir():
        for f in Path(folder).rglob("*.part*"):
            if f.is_file():
                with contextlib.suppress(OSError):
                    f.unlink()
                    n += 1
    return n


#: The signals a command turns into an orderly stop (the ones :func:`signals_deferred` holds back).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Environment variables of :func:`checkpoint`.
PAUSE_AT_ENV = "SENSORLESS_CTRL_PAUSE_AT"
PAUSE_FILE_ENV = "SENSORLESS_CTRL_PAUSE_FILE"


#: The output folders this process has moved into place, complete (an interruption after that says so).
COMPLETED: list[Path] = []


def checkpoint(name: str) -> None:
    """A named moment of a command at which a signal may land; a no-op unless a test asks to stop there.

    With ``SENSORLESS_CTRL_PAUSE_AT=NAME`` in the environment, the first call with that name
    creates the file ``$SENSORLESS_CTRL_PAUSE_FILE`` (if set) and waits, for at most 120 s, until a
    signal arrives: a handled one (Ctrl-C, SIGTERM) then acts where the command stands; one
    held back by :func:`signals_deferred` ends the wait, and acts when the block ends. Tests use
    it to land a signal in each window deterministically, whatever the machine's speed.
    """
    if os.environ.get(PAUSE_AT_ENV) != name:
        return
    os.environ.pop(PAUSE_AT_ENV, None)  # once a process (workers inherit nothing after this)
    marker = os.environ.get(PAUSE_FILE_ENV)
    if marker:
        Path(marker).write_text(f"{os.getpid()} {name}\n")
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        if _HELD:
            return  # held back by signals_deferred: it acts when the block ends
        time.sleep(0.01)  # a handled signal raises here


#: The signals received inside the outermost :func:`signals_deferred` block now running.
_HELD: list[int] = []
_DEFERRING: list[bool] = []


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM back inside the block; one that arrived acts as the block ends.

    For the few steps that must not be split (moving a finished folder into place). The Python
    handlers are swapped for one that notes the signal (a mask would not do: the signal may be
    delivered to any thread); leaving the block restores them and raises the first signal noted.
    A no-op off the main thread; SIGKILL is never held back.
    """
    if threading.current_thread() is not threading.main_thread() or _DEFERRING:
        yield
        return

    def hold(signum: int, frame: object) -> None:
        _HELD.append(signum)

    old = {s: signal.signal(s, hold) for s in STOP_SIGNALS}
    _DEFERRING.append(True)
    try:
        yield
    finally:
        _DEFERRING.clear()
        for s, handler in old.items():
            signal.signal(s, handler)
        held = list(_HELD)
        _HELD.clear()
        if held:
            signal.raise_signal(held[0])


def check_output_folder(
    out_dir: str | Path, force: bool, name: str = "out_dir", own: Callable[[Path], str] | None = None
) -> Path:
    """Refuse an ``out_dir`` that exists (unless ``force``) or that is a file; create its parent.

    ``own(out_dir)``, if given, says why an existing folder is the command's own finished output
    ("" if it is not): the refusal then says so.

    Raises:
        OutputExistsError: ``out_dir`` exists and ``force`` is false.
        InvalidParameterError: ``out_dir`` is a file.
    """
    out_dir = Path(out_dir)
    resolved = out_dir.resolve()
    here = Path.cwd().resolve()
    if here == resolved or here.is_relative_to(resolved):
        raise InvalidParameterError(
            name,
            str(out_dir),
            "a new folder, not the current folder or one that holds it (the output replaces its folder)",
        )
    if not out_dir.name:  # "..", "/x/.": the folder's own name
        out_dir = resolved
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidParameterError(name, str(out_dir), "a folder; this is a file")
    if out_dir.exists() and not force:
        raise OutputExistsError(name, str(out_dir), own(out_dir) if own is not None else "")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    return out_dir


def remove_dead_folders(parent: Path, prefix: str) -> int:
    """Remove the folders ``parent/PREFIX<PID>`` whose process has died (SIGKILL, a crash); returns how many."""
    n = 0
    for stale in Path(parent).glob(f"{prefix}*"):
        try:
            os.kill(int(stale.name[len(prefix) :]), 0)
        except ProcessLookupError:  # its process is gone
            shutil.rmtree(stale, ignore_errors=True)
            n += 1
        except (ValueError, OSError):  # not a PID, or another user's live process
            continue
    return n


def remove_dead_staging(out_dir: Path) -> int:
    """Remove the staging folders ``.NAME.partial-PID`` of commands that died; returns how many."""
    return remove_dead_folders(Path(out_dir).parent, f".{Path(out_dir).name}.partial-")


def prepare_output(out_dir: Path, force: bool) -> Path:
    """A fresh temporary folder beside ``out_dir``; refuses an existing ``out_dir`` without ``force``."""
    out_dir = check_output_folder(out_dir, force)
    remove_dead_staging(out_dir)
    tmp = out_dir.with_name(f".{out_dir.name}.partial-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    return tmp


def commit_output(tmp: Path, out_dir: Path, force: bool = True) -> None:
    """Move a completed temporary folder into place.

    With ``force``, an existing ``out_dir`` is replaced. Without it, the move refuses a folder that
    appeared while the command ran (another command writing the same ``out_dir``): that one is
    kept whole, and this command's output is removed.

    Raises:
        InvalidParameterError: ``out_dir`` appeared meanwhile (without ``force``).
    """
    out_dir = Path(out_dir)
    if not force:
        try:
            os.rename(tmp, out_dir)  # atomic; refuses a non-empty folder that another writer put there
            COMPLETED.append(out_dir)
            return
        except OSError as exc:
            if not out_dir.exists():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
            raise OutputExistsError(
                "out_dir",
                str(out_dir),
                "another command wrote it while this one ran, and it is kept",
                "force=True replaces it",
            ) from exc
    with signals_deferred():  # a signal lands before the moves or after them, never between
        checkpoint("committing")
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
            out_dir.replace(old)
            tmp.replace(out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.replace(out_dir)
        COMPLETED.append(out_dir)


@contextlib.contextmanager
def staged_output(out_dir: str | Path, force: bool) -> Iterator[Path]:
    """Yield a staging folder that becomes ``out_dir`` when the block ends normally, and is removed otherwise."""
    out_dir = Path(out_dir)
    tmp = prepare_output(out_dir, force)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    commit_output(tmp, out_dir, force)


LOCK_FILE = ".lock"


def lock_folder(folder: Path, name: str = "out_dir", shown: Path | None = None) -> int:
    """Lock ``folder`` for this process through ``folder/.lock``; returns the descriptor that holds it.

    The lock is released when the descriptor is closed or the process dies, however it dies.

    Raises:
        InvalidParameterError: Another process holds the lock.
    """
    fd = os.open(Path(folder) / LOCK_FILE, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        import fcntl
    except ImportError:  # no advisory locks on this platform: a second command is not detected
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise InvalidParameterError(
            name, str(shown or folder), "a folder no other command is writing to", f"{folder} is in use"
        ) from None
    return fd


class ResumableFolder:
    """The locked folder ``.NAME.partial`` beside ``out_dir`` where a long command keeps its finished runs.

    Use as a context manager: entering creates (or reopens) and locks it and removes the
    ``*.part`` files a killed writer left; leaving releases the lock. :meth:`commit` moves it
    into place as ``out_dir``; :meth:`discard` removes it.

    Raises:
        InvalidParameterError: ``out_dir`` exists (without ``force``) or is a file, or another
            command is working in the folder.
    """

    def __init__(
        self,
        out_dir: str | Path,
        force: bool = False,
        name: str = "out_dir",
        own: Callable[[Path], str] | None = None,
    ) -> None:
        self.out_dir = check_output_folder(out_dir, force, name, own)
        self.path = self.out_dir.with_name(f".{self.out_dir.name}.partial")
        self.name = name
        self._fd: int | None = None
        self.resumed = False
        self._committed = False

    def __enter__(self) -> ResumableFolder:
        if self.path.exists() and not self.path.is_dir():
            self.path.unlink()
        self.resumed = self.path.is_dir()
        self.path.mkdir(exist_ok=True)
        self._fd = lock_folder(self.path, self.name, self.out_dir)
        remove_partial_files(self.path)
        return self

    def __exit__(self, *exc: object) -> None:
        self._release()

    def _release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # releases the lock
            self._fd = None

    @property
    def committed(self) -> bool:
        """Whether the folder has moved into place as ``out_dir``."""
        return self._committed

    def commit(self) -> None:
        """Move the folder into place as ``out_dir`` (replacing it), without its lock file.

        Ctrl-C and SIGTERM are held back from the removal of the lock to the end of the move, so
        an interruption leaves either the whole ``.NAME.partial`` or the whole ``out_dir``;
        :attr:`committed` then says which.
        """
        with signals_deferred():
            with contextlib.suppress(FileNotFoundError):
                (self.path / LOCK_FILE).unlink()
            commit_output(self.path, self.out_dir)
            self._committed = True
            self._release()

    def discard(self) -> None:
        """Remove the folder and what it holds."""
        self._release()
        shutil.rmtree(self.path, ignore_errors=True)
