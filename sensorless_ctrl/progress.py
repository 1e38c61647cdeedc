"""A small text progress bar on standard error (no dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["ProgressBar"]


class ProgressBar:
    """Progress of long work, redrawn in place on a terminal, every 10 % otherwise.

    Args:
        label: What is being done.
        stream: Where to draw (standard error by default).
        enabled: False to draw nothing.
    """

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last_decile = -1
        self._last_draw = 0.0

    def update(self, fraction: float, detail: str = "") -> None:
        """Show ``fraction`` (0 to 1) done."""
        if not self.enabled:
            return
        fraction = min(max(fraction, 0.0), 1.0)
        elapsed = time.perf_counter() - self.start
        if self.tty:
            now = time.perf_counter()
            if now - self._last_draw < 0.1 and fraction < 1.0:
                return
            self._last_draw = now
            width = 30
            filled = int(width * fraction)
            bar = "#" * filled + "." * (width - filled)
            self.stream.write(f"\r{self.label} [{bar}] {100 * fraction:5.1f}% {elapsed:6.1f} s {detail}")
            if fraction >= 1.0:
                self.stream.write("\n")
        else:
            decile = int(10 * fraction)
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(f"{self.label}: {100 * fraction:3.0f}% ({elapsed:.1f} s) {detail}\n")
        self.stream.flush()

    def close(self) -> None:
        """Finish the bar at 100 %."""
        self.update(1.0)
