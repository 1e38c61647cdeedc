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
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from sensorless_ctrl.errors import InvalidParameterError

__all__ = [
    "ResumableFolder",
    "atomic_file",
    "check_output_folder",
    "commit_output",
    "lock_folder",
    "prepare_output",
    "remove_dead_folders",
    "remove_dead_staging",
    "remove_partial_files",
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


def check_output_folder(out_dir: str | Path, force: bool, name: str = "out_dir") -> Path:
    """Refuse an ``out_dir`` that exists (unless ``force``) or that is a file; create its parent."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidParameterError(name, str(out_dir), "a folder; this is a file")
    if out_dir.exists() and not force:
        raise InvalidParameterError(name, str(out_dir), "a folder that does not exist yet", "force=True replaces it")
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
            return
        except OSError as exc:
            if not out_dir.exists():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
            raise InvalidParameterError(
                "out_dir",
                str(out_dir),
                "a folder that does not exist yet",
                "another command wrote it while this one ran, and it is kept; pass --force to replace it",
            ) from exc
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        out_dir.replace(old)
        tmp.replace(out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.replace(out_dir)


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

    def __init__(self, out_dir: str | Path, force: bool = False, name: str = "out_dir") -> None:
        self.out_dir = check_output_folder(out_dir, force, name)
        self.path = self.out_dir.with_name(f".{self.out_dir.name}.partial")
        self.name = name
        self._fd: int | None = None
        self.resumed = False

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

    def commit(self) -> None:
        """Move the folder into place as ``out_dir`` (replacing it), without its lock file."""
        with contextlib.suppress(FileNotFoundError):
            (self.path / LOCK_FILE).unlink()
        commit_output(self.path, self.out_dir)
        self._release()

    def discard(self) -> None:
        """Remove the folder and what it holds."""
        self._release()
        shutil.rmtree(self.path, ignore_errors=True)
