"""Worker processes that die with their parent, and interruptions that keep finished work.

:class:`WorkerPool` wraps :class:`concurrent.futures.ProcessPoolExecutor` (forked workers where
the platform has fork). Its workers ignore Ctrl-C (the parent decides what stops), take the
default action on SIGTERM, and die with their parent whatever kills it, SIGKILL included: on
Linux through ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, elsewhere through a thread that polls the
parent's PID. Leaving the pool's ``with`` block on an exception (Ctrl-C, SIGTERM, an error) kills
the workers at once and cancels the queued work, instead of running the queue to its end.

:func:`interruptible` turns SIGTERM into :class:`~sensorless_ctrl.errors.Interrupted` for the
duration of a long call, so that ``finally`` blocks and ``except KeyboardInterrupt`` run for
SIGTERM as they do for Ctrl-C.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from sensorless_ctrl.errors import Interrupted, InvalidParameterError

__all__ = ["WorkerPool", "context", "interruptible", "prepare_child", "signal_of", "worker_count"]

#: How often a worker checks that its parent is alive where prctl is not available [s].
POLL_S = 0.25
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    os._exit(1)


def _init_worker(parent: int, initializer: Callable[..., None] | None, initargs: tuple[Any, ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a forked worker would inherit the parent's handler
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _die_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def prepare_child(parent: int) -> None:
    """Set up a process forked by ``parent`` as the pools set up their workers (signals, dying with it)."""
    _init_worker(parent, None, ())


def context() -> Any:
    """The multiprocessing context of the pools: fork where the platform has it (workers inherit the imports)."""
    return mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()


def worker_count(workers: int | None, jobs: int, name: str = "workers") -> int:
    """How many workers to start: ``workers`` (None: every core), never more than ``jobs``, at least 1.

    Raises:
        InvalidParameterError: ``workers`` is not None nor an integer >= 1.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvalidParameterError(name, workers, "an integer >= 1, or None for every core")
    return max(1, min(workers or os.cpu_count() or 1, jobs))


#: How long :meth:`WorkerPool.stop` waits for the executor's manager thread to end [s].
MANAGER_JOIN_S = 0.5

_STUCK: list[threading.Thread] = []


def stuck_threads() -> int:
    """Manager threads of stopped pools that did not end (a killed worker left a half-written result).

    Such a thread blocks forever on the result pipe, and the interpreter's exit would wait for it;
    an interrupted command that sees one exits at once instead (:func:`sensorless_ctrl.cli.entry`).
    """
    return sum(t.is_alive() for t in _STUCK)


class WorkerPool:
    """A process pool whose workers cannot outlive it (see the module docstring).

    Args:
        workers: Number of processes (>= 1).
        initializer: Called in each worker after it is set up, with ``initargs``.
        preload: Modules the workers will import, imported here first: forked workers then
            share them instead of importing each its own copy (``scipy.interpolate``, which a
            run's reference needs, takes 0.5 s to import).
    """

    def __init__(
        self,
        workers: int,
        initializer: Callable[..., None] | None = None,
        initargs: tuple[Any, ...] = (),
        preload: Sequence[str] = (),
    ) -> None:
        for name in preload:  # before the fork: the workers start at the first submit
            importlib.import_module(name)
        ctx = context()
        self.executor = ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(), initializer, initargs)
        )

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        return self.executor.submit(fn, *args, **kwargs)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.executor.shutdown(wait=True)
        else:
            self.stop()

    def stop(self) -> None:
        """Kill the workers now and drop the queued work (what they had finished is the caller's)."""
        # ProcessPoolExecutor has no public way to stop running tasks; its process table is the
        # only handle on them.
        procs = list((getattr(self.executor, "_processes", None) or {}).values())
        manager = getattr(self.executor, "_executor_manager_thread", None)  # shutdown() forgets it
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.kill()
        self.executor.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.join(timeout=2.0)
        # The executor's manager thread closes its wake-up pipe as it ends; if the interpreter
        # exits while it is ending, the exit hook of concurrent.futures can write to the pipe just
        # closed (CPython < 3.12: "OSError: Bad file descriptor" at exit). Waiting for the thread
        # here leaves the pipe closed and marked so before the hook runs.
        if manager is not None:
            with contextlib.suppress(Exception):
                manager.join(timeout=MANAGER_JOIN_S)
            if manager.is_alive():  # blocked on a half-written result of a killed worker: it never ends
                _STUCK.append(manager)


def signal_of(exc: BaseException) -> int:
    """The signal behind an interruption: SIGTERM for :class:`Interrupted` from SIGTERM, else SIGINT."""
    return int(getattr(exc, "signum", signal.SIGINT))


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGTERM raises :class:`Interrupted` inside the block (main thread only; elsewhere a no-op)."""

    def handler(signum: int, frame: object) -> None:
        raise Interrupted(signum)

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
