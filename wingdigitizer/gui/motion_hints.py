"""Tracking help while clicking: where the selected point was, and where it should be now.

After a step of one frame (auto-advance to the next frame, or F / B) every view where the
selected point is still to be placed shows a small grey circle where it was in the frame
before, and a green cross where its motion predicts it now (from its 3D motion, else its
2D motion in that view: `wingdigitizer.digitize.motion_hint`), joined by a dotted line.
Nothing is shown while playing or after a jump. Installed with one call,
``install_motion_hints(window)``.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore

from wingdigitizer.digitize.motion_hint import MotionHint, motion_hint
from wingdigitizer.gui.overlays import HidingScatter

__all__ = ["MotionHints", "install_motion_hints"]

PREVIOUS_COLOR = "#b0bec5"
PREDICTED_COLOR = "#69f0ae"
_EMPTY = np.zeros((0, 2))


class MotionHints(QtCore.QObject):
    """The hint items in each camera view, refreshed from the window's model events."""

    def __init__(self, window) -> None:
        super().__init__(window)
        self.w = window
        self._items: dict[int, tuple] = {}
        self._frame = -1  # the frame shown before the current one
        self._came_from: int | None = None
        self.hint: MotionHint | None = None
        self._timer = QtCore.QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.refresh)
        window.nav.frameChanged.connect(self._frame_changed)
        window.nav.pointChanged.connect(lambda *_: self._timer.start())
        window.bridge.changed.connect(lambda *_: self._timer.start())
        window.bridge.points_changed.connect(lambda *_: self._timer.start())
        window.playback.playingChanged.connect(lambda *_: self._timer.start())

    def _frame_changed(self, f: int) -> None:
        self._came_from = self._frame if abs(f - self._frame) == 1 else None
        self._frame = f
        self._timer.start()

    def _view_items(self, view):
        key = id(view)
        items = self._items.get(key)
        if items is None or items[0].scene() is None:
            prev = HidingScatter(
                symbol="o",
                size=10,
                brush=None,
                pen=pg.mkPen(PREVIOUS_COLOR, width=1.2),
                pxMode=True,
            )
            pred = HidingScatter(
                symbol="x",
                size=13,
                brush=None,
                pen=pg.mkPen(PREDICTED_COLOR, width=1.6),
                pxMode=True,
            )
            line = pg.PlotCurveItem(
                pen=pg.mkPen(PREDICTED_COLOR, width=1, style=QtCore.Qt.PenStyle.DotLine)
            )
            for it in (line, prev, pred):
                it.setZValue(35)
                view.vb.addItem(it, ignoreBounds=True)
            items = self._items[key] = (prev, pred, line)
        return items

    def refresh(self) -> None:
        """Recompute the hint of the selected point and draw it in every view."""
        s, nav = self.w.session, self.w.nav
        live = {id(v) for v in self.w.views}
        self._items = {k: v for k, v in self._items.items() if k in live}
        hint = None
        if s is not None and self._came_from is not None and not self.w.playing:
            direction = 1 if nav.frame > self._came_from else -1
            hint = motion_hint(s, nav.point, nav.frame, direction)
        self.hint = hint
        for c, v in enumerate(self.w.views):
            prev, pred, line = self._view_items(v)
            a = hint.previous[c] if hint is not None else np.full(2, np.nan)
            b = hint.predicted[c] if hint is not None else np.full(2, np.nan)
            prev.setData(pos=a[None] if np.isfinite(a).all() else _EMPTY)
            pred.setData(pos=b[None] if np.isfinite(b).all() else _EMPTY)
            if np.isfinite(a).all() and np.isfinite(b).all():
                line.setData(x=[a[0], b[0]], y=[a[1], b[1]])
                line.show()
            else:
                line.hide()

    def positions(self, camera: int) -> tuple[np.ndarray, np.ndarray]:
        """(previous, predicted) positions drawn in a view, (k, 2) each (for tests)."""
        items = self._items.get(id(self.w.views[camera]))
        if items is None:
            return _EMPTY, _EMPTY
        out = []
        for it in items[:2]:
            x, y = it.getData()
            out.append(np.stack([x, y], -1) if x is not None and len(x) else _EMPTY)
        return out[0], out[1]


def install_motion_hints(window) -> MotionHints:
    """Add the previous-frame and predicted positions to the window's views."""
    window.motion_hints = MotionHints(window)
    return window.motion_hints
