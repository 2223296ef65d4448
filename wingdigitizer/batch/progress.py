"""The batch's progress on a terminal: one bar over recordings and steps, lines above it."""

from __future__ import annotations

import sys
import threading

__all__ = ["TerminalProgress"]


class TerminalProgress:
    """``progress(fraction, message)`` and ``log(line)`` for `run_batch`.

    On a terminal the bar is redrawn in place and log lines are printed above it (once it is
    full, below it: the batch's last lines follow its 100%); elsewhere (a log file, a queue's
    output) a line per 10% and every log line.
    """

    def __init__(self, stream=None, width: int = 30, quiet: bool = False) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.width, self.quiet = width, quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._bar = ""
        self._last = -1
        self._lock = threading.Lock()

    def progress(self, fraction: float, message: str = "") -> None:
        if self.quiet:
            return
        pct = int(100 * fraction)
        with self._lock:
            if self.tty:
                n = int(self.width * fraction)
                self._bar = f"batch [{'#' * n}{'.' * (self.width - n)}] {pct:3d}% {message[:50]}"
                self.stream.write("\r\033[K" + self._bar)
                self.stream.flush()
            elif pct // 10 != self._last // 10:
                self.stream.write(f"batch: {pct}% {message}\n")
                self.stream.flush()
            self._last = pct

    def log(self, line: str) -> None:
        with self._lock:
            if self.tty and self._bar and self._last >= 100:
                # the bar is full: it stays where it is, the line (the batch's last words)
                # goes below it
                self.stream.write("\n" + line + "\n")
                self._bar = ""
            elif self.tty and self._bar:
                self.stream.write("\r\033[K" + line + "\n" + self._bar)
            else:
                self.stream.write(line + "\n")
            self.stream.flush()

    def end(self) -> None:
        with self._lock:
            if self.tty and self._bar:
                self.stream.write("\n")
                self.stream.flush()
            self._bar = ""
