"""Frame numbers as the GUI shows them: from 1 (DLTdv8's habit) or from 0.

Files, the API and the CLI count frames from 0 (``docs/architecture.md``); the GUI shows
``frame + first`` where ``first`` is a preference (Edit > Preferences, default 1, as
DLTdv8 users count). Every widget that shows or reads a frame number goes through this
module: `shown` and `parsed` for texts, `FrameSpinBox` for spin boxes (its ``value()``
stays the 0-based frame), `FrameAxis` for plot axes over frames.
"""

from __future__ import annotations

import pyqtgraph as pg
from PySide6 import QtWidgets
from PySide6.QtGui import QValidator

#: The number the GUI shows for frame 0 (a preference; see `set_first`).
_first = 1


def first() -> int:
    """The number shown for frame 0 (1 or 0)."""
    return _first


def set_first(n: int) -> None:
    """Show frame 0 as ``n`` (1: DLTdv8's habit, 0: as files and the API count)."""
    global _first
    if int(n) not in (0, 1):
        raise ValueError(f"frame numbers start at 0 or 1, not {n}")
    _first = int(n)


def shown(frame: int) -> int:
    """The number the GUI shows for 0-based ``frame``."""
    return int(frame) + _first


def parsed(number: int) -> int:
    """The 0-based frame of a number the user typed."""
    return int(number) - _first


class FrameSpinBox(QtWidgets.QSpinBox):
    """A spin box whose ``value()`` is the 0-based frame and whose text is `shown`."""

    def textFromValue(self, value: int) -> str:  # noqa: N802 - Qt naming
        return str(shown(value))

    def valueFromText(self, text: str) -> int:  # noqa: N802
        digits = text.strip().removeprefix(self.prefix()).removesuffix(self.suffix()).strip()
        try:
            return parsed(int(digits))
        except ValueError:
            return self.value()

    def validate(self, text: str, pos: int):
        digits = text.strip().removeprefix(self.prefix()).removesuffix(self.suffix()).strip()
        if digits in ("", "-"):
            return QValidator.State.Intermediate, text, pos
        if not digits.lstrip("-").isdigit():
            return QValidator.State.Invalid, text, pos
        v = parsed(int(digits))
        ok = self.minimum() <= v <= self.maximum()
        return (QValidator.State.Acceptable if ok else QValidator.State.Intermediate), text, pos

    def refresh_text(self) -> None:
        """Redraw the text after the numbering changed."""
        self.lineEdit().setText(self.prefix() + self.textFromValue(self.value()) + self.suffix())


class FrameAxis(pg.AxisItem):
    """A plot axis over 0-based frames, labelled with the numbers the GUI shows."""

    def tickStrings(self, values, scale, spacing):  # noqa: N802 - pyqtgraph naming
        out = []
        for v in values:
            f = v * scale
            out.append(str(shown(round(f))) if abs(f - round(f)) < 1e-6 else "")
        return out
