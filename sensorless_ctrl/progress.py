"""Progress of long work: callbacks for the library, a text bar for the command line.

The library reports progress to a callback ``progress(fraction, detail)`` and draws nothing
unless asked; the command line passes :meth:`ProgressBar.update`. The bar is this small class
rather than tqdm or rich: it needs no dependency, redraws in place on a terminal and writes a
line every 10 % otherwise (for logs and CI), which is all the commands use.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["Progress", "ProgressBar", "reporter"]

#: A progress callback: the fraction done (0 to 1) and a short description of where the work is.
Progress = Callable[[float, str], None]


class ProgressBar:
    """Progress of long work, redrawn in place on a terminal, every 10 % otherwise.

    Args:
        label: What is being done.
        stream: Where to draw (standard error by default).
        enabled: False to draw nothing.
    """

    #: True while a bar on a terminal is drawn without its final newline (see :meth:`end_line`).
    _mid_line = False

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last_decile = -1
        self._last_draw = 0.0
        self._finished = False

    def update(self, fraction: float, detail: str = "") -> None:
        """Show ``fraction`` (0 to 1) done."""
        if not self.enabled or self._finished:
            return
        fraction = min(max(fraction, 0.0), 1.0)
        self._finished = fraction >= 1.0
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
            ProgressBar._mid_line = fraction < 1.0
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

    @staticmethod
    def end_line(stream: TextIO | None = None) -> None:
        """End a bar left mid-line (work stopped by an error or a signal) before a message is printed."""
        if ProgressBar._mid_line:
            (stream or sys.stderr).write("\n")
            ProgressBar._mid_line = False


class _Forward:
    """Reports to a :data:`Progress` callback, with the work's label before each detail."""

    def __init__(self, label: str, progress: Progress) -> None:
        self.label = label
        self.progress = progress

    def update(self, fraction: float, detail: str = "") -> None:
        self.progress(fraction, f"{self.label}: {detail}" if detail else self.label)

    def close(self) -> None:
        self.update(1.0)


def reporter(label: str, progress: Progress | None = None, show: bool = False) -> ProgressBar | _Forward:
    """What a library function reports its progress to: ``progress`` if given, else a bar on stderr if ``show``.

    Both have ``update(fraction, detail)`` and ``close()``; with neither, nothing is drawn.
    """
    if progress is not None:
        return _Forward(label, progress)
    return ProgressBar(label, enabled=show)
