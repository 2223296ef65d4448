"""Exceptions shared by the whole package.

`InputError` is what bad user input raises: its message names the file (where
there is one) and the problem, in words a biologist can act on. `Cancelled` is
what a long job raises when its ``cancel`` callback says stop.
"""

from __future__ import annotations

from collections.abc import Callable


class InputError(ValueError):
    """Bad input from the user (a file, a shape, a value). The message says what and where."""

    def __init__(self, message: str, *, path: object | None = None) -> None:
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class Cancelled(RuntimeError):
    """A long-running job was cancelled through its ``cancel`` callback."""


ProgressCallback = Callable[[float, str], None]
CancelCallback = Callable[[], bool]


def report_progress(progress: ProgressCallback | None, fraction: float, message: str = "") -> None:
    """Call ``progress`` if given (fraction clipped to [0, 1])."""
    if progress is not None:
        progress(min(1.0, max(0.0, float(fraction))), message)


def check_cancel(cancel: CancelCallback | None) -> None:
    """Raise `Cancelled` if the ``cancel`` callback says so."""
    if cancel is not None and cancel():
        raise Cancelled("cancelled by the user")
