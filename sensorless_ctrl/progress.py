"""Progress of long work: callbacks for the library, a text bar for the command line.

The library reports progress to a callback ``progress(fraction, detail)`` and draws nothing
unless asked; the command line passes :meth:`ProgressBar.update`. The bar is this small class
rather than tqdm or rich: it needs no dependency, redraws in place on a terminal and writes a
line every 10 % otherwise (for logs and CI), which is all the commands use.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

__all__ = ["Progress", "ProgressBar", "bar_listener", "compile_notices", "compiling", "reporter"]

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

    def note(self, text: str) -> None:
        """A line of its own above the bar (the bar is drawn again at the next update)."""
        if not self.enabled:
            return
        if self.tty and ProgressBar._mid_line:
            self.stream.write("\r\x1b[K")
            ProgressBar._mid_line = False
            self._last_draw = 0.0
        self.stream.write(f"{text}\n")
        self.stream.flush()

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


#: Who hears of a compilation: called with (what, None) as it starts and (what, seconds) as it ends.
_COMPILE_LISTENERS: list[Callable[[str, float | None], None]] = []


@contextmanager
def compile_notices(listener: Callable[[str, float | None], None]) -> Iterator[None]:
    """Tell ``listener`` of every compilation of C in this process while the block runs."""
    _COMPILE_LISTENERS.append(listener)
    try:
        yield
    finally:
        _COMPILE_LISTENERS.remove(listener)


@contextmanager
def compiling(what: str) -> Iterator[None]:
    """Mark a compilation of ``what`` (the compiled parts call it), for :func:`compile_notices`' listeners."""
    for listener in list(_COMPILE_LISTENERS):
        listener(what, None)
    start = time.perf_counter()
    yield
    for listener in list(_COMPILE_LISTENERS):
        listener(what, time.perf_counter() - start)


def bar_listener(bar: ProgressBar) -> Callable[[str, float | None], None]:
    """A :func:`compile_notices` listener that writes a line above ``bar`` at each start and end."""

    def hear(what: str, seconds: float | None) -> None:
        if seconds is None:
            bar.note(f"compiling {what} (once: the cache keeps it) ...")
        else:
            bar.note(f"compiled {what} in {seconds:.1f} s")

    return hear
