"""Work on a Dask distributed cluster, behind the same small interface as the local worker pool.

:class:`DaskPool` is to a Dask scheduler what :class:`~sensorless_ctrl._workers.WorkerPool` is to
local processes: ``submit(fn, *args)`` returns a :class:`concurrent.futures.Future` (Dask's own
``Client.get_executor``), ``workers`` says how many tasks run at once, and leaving its ``with``
block on an exception cancels the queued work (the cluster's workers are not ours to kill: what
they had finished is the caller's). Every task first imports the caller's plugins
(:func:`~sensorless_ctrl.plugins.loaded_plugins`), which a Dask worker does not have.

:func:`check_scheduler` refuses, in bounded time, an address where no Dask scheduler answers.
Dask itself is optional: ``pip install 'sensorless-ctrl[cluster]'``.
"""

from __future__ import annotations

import re
import socket
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from sensorless_ctrl.errors import InvalidParameterError, MissingDependencyError
from sensorless_ctrl.plugins import load_plugins, loaded_plugins

__all__ = ["DaskPool", "check_scheduler"]


def check_scheduler(address: str, timeout_s: float = 3.0) -> None:
    """Refuse, within ``timeout_s``, a Dask scheduler address where nothing answers.

    Raises:
        InvalidParameterError: The address does not parse, or nothing accepts a connection there.
    """
    m = re.match(r"^(?:(?:tcp|tls)://)?\[?([^\]/]+?)\]?:(\d+)/?$", address.strip())
    if m is None:
        raise InvalidParameterError("scheduler", address, "a Dask scheduler address, e.g. tcp://host:8786")
    host, port = m.group(1), int(m.group(2))
    greeting = b""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            if not address.strip().startswith("tls://"):  # (over TLS the greeting is encrypted)
                deadline = time.monotonic() + timeout_s
                while len(greeting) < 8 and time.monotonic() < deadline:
                    sock.settimeout(max(0.01, deadline - time.monotonic()))
                    try:
                        chunk = sock.recv(8 - len(greeting))
                    except TimeoutError:
                        break
                    if not chunk:
                        break
                    greeting += chunk
                if len(greeting) < 8:
                    raise TimeoutError("it accepted the connection but did not greet as a Dask scheduler does")
    except OSError as exc:
        why = str(exc) if isinstance(exc, TimeoutError) and str(exc) else exc.strerror or type(exc).__name__
        raise InvalidParameterError(
            "scheduler",
            address,
            "the address of a running Dask scheduler",
            f"no answer within {timeout_s:g} s: {why}",
        ) from None
    # A Dask scheduler speaks first: its handshake's length, a small number (an HTTP server, say, waits)
    if greeting and int.from_bytes(greeting, "little") > 1 << 24:
        raise InvalidParameterError(
            "scheduler",
            address,
            "the address of a running Dask scheduler",
            f"what answers there does not speak Dask's protocol (it began with {greeting!r})",
        )


#: The periodic callbacks of a Dask worker's sampling profiler.
_PROFILER_CALLBACKS = ("profile", "profile-cycle")


def _set_profiler(on: bool, only: dict[str, list[str]] | None, dask_worker: Any = None) -> list[str]:
    """On a Dask worker (``client.run``): start or stop its profiler's callbacks; the names changed."""
    if dask_worker is None:  # run on something that is not a worker (a nanny, say): nothing to do
        return []
    names = _PROFILER_CALLBACKS if only is None else only.get(dask_worker.address, [])
    changed = []
    for name in names:
        pc = dask_worker.periodic_callbacks.get(name)
        if pc is not None and bool(pc.is_running()) != on:
            (pc.start if on else pc.stop)()
            changed.append(name)
    return changed


def _with_plugins(plugins: list[str], fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on a Dask worker, after importing the caller's plugins there."""
    load_plugins(plugins)
    return fn(*args)


class DaskPool:
    """Tasks on the Dask cluster at ``address`` (see the module docstring).

    Attributes:
        workers: The tasks the cluster runs at once (its workers' threads, at least 1).

    Raises:
        InvalidParameterError: Nothing answers at ``address`` as a Dask scheduler does.
        MissingDependencyError: dask.distributed is not installed.
    """

    def __init__(self, address: str) -> None:
        check_scheduler(address)
        try:
            from distributed import Client
        except ImportError as exc:
            raise MissingDependencyError(
                "running on a Dask cluster needs dask.distributed: pip install 'sensorless-ctrl[cluster]'"
            ) from exc
        try:
            self.client = Client(address, timeout="5s")  # type: ignore[no-untyped-call]  # distributed: unannotated
        except (OSError, TimeoutError) as exc:
            raise InvalidParameterError(
                "scheduler", address, "the address of a running Dask scheduler", f"{type(exc).__name__}: {exc}"
            ) from None
        info = self.client.scheduler_info().get("workers", {})
        self.workers = max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))
        # pure=False: a task run twice (a resumed study, say) is run again, not taken from Dask's memory
        self.executor = self.client.get_executor(pure=False)  # type: ignore[no-untyped-call]  # distributed: unannotated
        self.plugins = loaded_plugins()
        self._paused = self._profiler(False)

    def _profiler(self, on: bool, only: dict[str, list[str]] | None = None) -> dict[str, list[str]]:
        """Stop (``on`` False) or restart the workers' sampling profiler; the callbacks changed, per worker.

        A Dask worker samples every thread's stack every 10 ms by default
        (``distributed.worker.profile``), on its event loop: with as many busy workers as cores,
        that time is taken from the rollouts (measured: 11 % more rollout time on a LocalCluster of
        2 workers; 0.95x the wall time of 2 local workers without it, 1.14x with it). It is paused
        while this pool's tasks run and restarted when the pool closes, on the workers where it ran.
        """
        try:
            changed: dict[str, list[str]] = self.client.run(
                _set_profiler, on, None if only is None else only, on_error="return"
            )
        except Exception:  # whatever a cluster answers that cannot pause it leaves it as it is: slower, not wrong
            return {}
        return {w: names for w, names in changed.items() if isinstance(names, list) and names}

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> Future[Any]:
        """``fn(*args)`` on the cluster, after the caller's plugins are imported there; its future."""
        future: Future[Any] = self.executor.submit(_with_plugins, self.plugins, fn, *args)
        return future

    def __enter__(self) -> DaskPool:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        try:
            # On an exception the queued and running tasks are cancelled; what finished is the caller's.
            self.executor.shutdown(wait=exc_type is None)
        finally:
            try:
                if self._paused:
                    self._profiler(True, self._paused)
            finally:
                self.client.close()  # type: ignore[no-untyped-call]  # distributed: unannotated
