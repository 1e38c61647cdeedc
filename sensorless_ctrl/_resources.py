"""Resources checked before they are used (memory for a run's arrays), and where caches are kept."""

from __future__ import annotations

import os
from pathlib import Path

from sensorless_ctrl.errors import InvalidParameterError

__all__ = ["available_bytes", "cache_root", "check_memory"]


def cache_root() -> Path:
    """The folder of every on-disk cache: ``$SENSORLESS_CTRL_CACHE`` or ``~/.cache/sensorless_ctrl``."""
    return Path(os.environ.get("SENSORLESS_CTRL_CACHE") or Path.home() / ".cache" / "sensorless_ctrl")


#: The share of the available memory one allocation may take.
SHARE = 0.8


def available_bytes() -> int | None:
    """The memory available now [bytes], or None where the system does not say."""
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(name: str, value: object, need_bytes: float, what: str, hint: str) -> None:
    """Raise :class:`InvalidParameterError` on ``name`` when ``need_bytes`` exceed the share of memory available."""
    free = available_bytes()
    if free is not None and need_bytes > SHARE * free:
        raise InvalidParameterError(
            name,
            value,
            f"{what} that fits in memory: {need_bytes / 2**30:.3g} GiB needed, {free / 2**30:.3g} GiB available",
            hint,
        )
