"""The outline mode's overlays in one camera view: the epipolar curve of the pending match,
its candidate edges, the match (a green ring; an orange cross with its reason when flagged),
the drawing and the refused points (`wingdigitizer.gui.outline_mode` routes the input)."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore

from wingdigitizer.gui.overlays import HidingCurve, HidingScatter

__all__ = ["ViewItems", "short_flag"]

TRUSTED_COLOR = "#66e08a"
FLAGGED_COLOR = "#ffa040"
CANDIDATE_COLOR = "#d7dde6"
CURVE_COLOR = "#c6ff00"  # not a camera colour: the window draws its own epipolar lines in those
DRAWN_COLOR = "#f06292"


def short_flag(v) -> str:
    """A flagged match's label beside it: the reason in a few words."""
    f = v.flag
    if f.startswith("shallow"):
        return f"{v.crossing_deg:.0f}° shallow"
    if f.startswith("edge direction"):
        return "corner / junction"
    if f.startswith("disagrees"):
        return "other cameras disagree"
    if f.startswith("a step where"):
        return "another edge"
    return f.split(";")[0][:40]


class ViewItems:
    """The outline overlays of one camera view (pyqtgraph items in its view box)."""

    def __init__(self, view) -> None:
        self.view = view
        z = 25
        self.curve = HidingCurve(pen=pg.mkPen(CURVE_COLOR, width=1.5, cosmetic=True))
        self.drawn = HidingCurve(
            pen=pg.mkPen(DRAWN_COLOR, width=2, cosmetic=True, style=QtCore.Qt.PenStyle.DashLine)
        )
        self.candidates = HidingScatter(
            size=9, symbol="o", brush=None, pen=pg.mkPen(CANDIDATE_COLOR, width=1)
        )
        self.match = HidingScatter(size=16, pxMode=True)
        self.refused = HidingScatter(
            size=11, symbol="x", brush=FLAGGED_COLOR, pen=pg.mkPen(FLAGGED_COLOR, width=1.5)
        )
        self.label = pg.TextItem("", color=FLAGGED_COLOR, anchor=(0.0, 1.2))
        for k, it in enumerate(
            (self.curve, self.drawn, self.candidates, self.match, self.refused, self.label)
        ):
            it.setZValue(z + k)
            view.vb.addItem(it, ignoreBounds=True)
        self.clear()

    def clear(self) -> None:
        self.curve.setData([], [])
        self.drawn.setData([], [])
        self.candidates.setData([], [])
        self.match.setData([], [])
        self.refused.setData([], [])
        self.label.setText("")
        self.label.hide()

    def remove(self) -> None:
        for it in (self.curve, self.drawn, self.candidates, self.match, self.refused, self.label):
            self.view.vb.removeItem(it)

    def show(self, m, cam: int, *, drawn=None, refused=None) -> None:
        """Draw this view's part of the pending match ``m`` (an `OutlineMatch` or None):
        its curve, candidates and match (a ring, or a cross with its reason), the drawing
        ``drawn`` (k, 2) px and the refused points ``refused`` (n, 2) px, where given."""
        self.clear()
        if drawn is not None:
            self.drawn.setData(*np.array(drawn).T)
        if refused is not None and len(refused):
            self.refused.setData(refused[:, 0], refused[:, 1])
        if m is None:
            return
        v = m.views[cam]
        if cam == m.reference:
            col = FLAGGED_COLOR if v.flag else TRUSTED_COLOR
            self.match.setData(
                [v.xy[0]], [v.xy[1]], symbol="+", brush=col, pen=pg.mkPen(col, width=2)
            )
            if v.flag:
                self.label.setText("unchecked: no background model")
                self.label.setPos(float(v.xy[0]), float(v.xy[1]))
                self.label.show()
            return
        if len(v.curve):
            self.curve.setData(v.curve[:, 0], v.curve[:, 1])
        if v.candidates:
            c = np.array([c.xy for c in v.candidates])
            self.candidates.setData(c[:, 0], c[:, 1])
        if not v.found:
            return
        if v.flag:
            self.match.setData(
                [v.xy[0]],
                [v.xy[1]],
                symbol="x",
                brush=FLAGGED_COLOR,
                pen=pg.mkPen(FLAGGED_COLOR, width=2),
            )
            self.label.setText(short_flag(v))
            self.label.setPos(float(v.xy[0]), float(v.xy[1]))
            self.label.show()
        else:
            self.match.setData(
                [v.xy[0]], [v.xy[1]], symbol="o", brush=None, pen=pg.mkPen(TRUSTED_COLOR, width=2)
            )

    def state(self) -> dict:
        """What this view's overlays show (for tests)."""
        cx, _ = self.curve.getData()
        mx, my = self.match.getData()
        kx, _ = self.candidates.getData()
        rx, _ = self.refused.getData()
        return {
            "refused": 0 if rx is None else len(rx),
            "curve_points": 0 if cx is None else len(cx),
            "match": None if mx is None or len(mx) == 0 else (float(mx[0]), float(my[0])),
            "candidates": 0 if kx is None else len(kx),
            "flag_label": self.label.toPlainText() if self.label.isVisible() else "",
        }
