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
            self.client.close()  # type: ignore[no-untyped-call]  # distributed: unannotated
