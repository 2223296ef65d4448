"""Light overlay items for the camera views: symbols, labels and the draggable marker.

Each item keeps its positions in view (= model pixel) coordinates and paints
its symbols at a fixed *screen* size, mapping every position through the
painter's transform and drawing in device pixels. That is what pyqtgraph's
`ScatterPlotItem`, `TextItem` and `TargetItem` do too, but with per-spot
bookkeeping (and, for `TargetItem`, a path regenerated on every view change)
that cost about 1 ms per item per repaint; with four views repainted on every
frame step it was most of the step. These items draw the same things with a
handful of `QPainter` calls.

`DragMarker` keeps `TargetItem`'s contract: ``sigPositionChanged`` while the
user drags (the window redraws epipolar curves live), ``sigPositionChangeFinished``
on release (the window writes the model once).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

Symbol = Literal["plus", "square", "circle"]


def _device_scale(item: pg.GraphicsObject) -> tuple[float, float]:
    """Size of one screen pixel in the item's coordinates (x, y), cached per view transform.

    Qt asks for bounding rectangles many times per repaint; pyqtgraph's
    ``pixelLength`` maps vectors through the device transform every time.
    """
    cached = getattr(item, "_px_scale", None)
    if cached is None:
        px = item.pixelLength(pg.Point(1, 0)) or 1.0
        py = item.pixelLength(pg.Point(0, 1)) or 1.0
        cached = (px, py)
        if item.scene() is not None and item.getViewBox() is not None:
            item._px_scale = cached
    return cached


class _ScreenItem(pg.GraphicsObject):
    """Base: data positions, screen-size drawing, bounds padded by ``pad_px``."""

    def __init__(self, pad_px: tuple[float, float, float, float]) -> None:
        super().__init__()
        self._xy = np.zeros((0, 2))
        self._rect = QtCore.QRectF()
        self._pad = pad_px  # left, top, right, bottom, screen pixels
        self.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)

    def _set_xy(self, xy: np.ndarray) -> None:
        self.prepareGeometryChange()
        xy = np.asarray(xy, float).reshape(-1, 2)
        self._xy = xy[np.isfinite(xy).all(1)]
        if len(self._xy):
            lo, hi = self._xy.min(0), self._xy.max(0)
            self._rect = QtCore.QRectF(lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])
        else:
            self._rect = QtCore.QRectF()
        self.update()

    @property
    def positions(self) -> np.ndarray:
        """(k, 2) px drawn (a copy)."""
        return self._xy.copy()

    def viewTransformChanged(self) -> None:  # noqa: N802 - pyqtgraph hook
        self._px_scale = None
        self.prepareGeometryChange()  # the screen-size padding changed in data units

    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802
        if not len(self._xy):
            return QtCore.QRectF()
        px, py = _device_scale(self)
        left, top, right, bottom = self._pad
        return self._rect.adjusted(-left * px, -top * py, right * px, bottom * py)

    def _device_points(self, p: QtGui.QPainter) -> list[QtCore.QPointF]:
        tr = p.transform()
        p.resetTransform()
        return [tr.map(QtCore.QPointF(x, y)) for x, y in self._xy]


class SymbolsItem(_ScreenItem):
    """Fixed-size symbols (plus, square or circle) at many positions, one pen."""

    def __init__(self, symbol: Symbol, size: float, pen: QtGui.QPen) -> None:
        r = size / 2 + pen.widthF() + 1
        super().__init__((r, r, r, r))
        self.symbol, self.size, self.pen = symbol, float(size), QtGui.QPen(pen)
        self.pen.setCosmetic(True)

    def set_points(self, xy: np.ndarray) -> None:
        self._set_xy(xy)

    def paint(self, p: QtGui.QPainter, *_) -> None:
        if not len(self._xy):
            return
        pts = self._device_points(p)
        p.setPen(self.pen)
        p.setBrush(QtCore.Qt.BrushStyle.NoBrush)
        h = self.size / 2
        if self.symbol == "plus":
            lines = []
            for c in pts:
                lines.append(QtCore.QLineF(c.x() - h, c.y(), c.x() + h, c.y()))
                lines.append(QtCore.QLineF(c.x(), c.y() - h, c.x(), c.y() + h))
            p.drawLines(lines)
        elif self.symbol == "square":
            for c in pts:
                p.drawRect(QtCore.QRectF(c.x() - h, c.y() - h, self.size, self.size))
        else:
            for c in pts:
                p.drawEllipse(c, h, h)


class SegmentItem(_ScreenItem):
    """One straight line between two data points (the residual of a click), cosmetic pen."""

    def __init__(self, pen: QtGui.QPen) -> None:
        super().__init__((2, 2, 2, 2))
        self.pen = QtGui.QPen(pen)
        self.pen.setCosmetic(True)

    def set_segment(self, a: Sequence[float] | None, b: Sequence[float] | None) -> None:
        """From ``a`` to ``b`` (px); None hides it."""
        if a is None or b is None:
            self._set_xy(np.zeros((0, 2)))
        else:
            self._set_xy(np.array([a, b], float))

    def paint(self, p: QtGui.QPainter, *_) -> None:
        if len(self._xy) != 2:
            return
        a, b = self._device_points(p)
        p.setPen(self.pen)
        p.drawLine(a, b)


class LabelsItem(_ScreenItem):
    """Point names beside their positions, at a fixed screen size, one colour per label."""

    def __init__(self, offset: tuple[float, float] = (7.0, -6.0), bold: bool = False) -> None:
        super().__init__((4, 22 - offset[1], 160 + offset[0], 22))
        self.offset = offset
        self._texts: list[str] = []
        self._pens: list[QtGui.QColor] = []
        self._colors: dict[str, QtGui.QColor] = {}
        self._font = QtGui.QFont()
        self._font.setPixelSize(12 if bold else 11)
        self._font.setBold(bold)

    def set_labels(self, xy: np.ndarray, texts: Sequence[str], colors: Sequence[str]) -> None:
        xy = np.asarray(xy, float).reshape(-1, 2)
        keep = np.isfinite(xy).all(1)
        self._texts = [t for t, k in zip(texts, keep, strict=True) if k]
        self._pens = []
        for c, k in zip(colors, keep, strict=True):
            if k:
                col = self._colors.get(c)
                if col is None:
                    col = self._colors[c] = QtGui.QColor(c)
                self._pens.append(col)
        self._set_xy(xy)

    @property
    def texts(self) -> list[str]:
        return list(self._texts)

    def paint(self, p: QtGui.QPainter, *_) -> None:
        if not len(self._xy):
            return
        pts = self._device_points(p)
        p.setFont(self._font)
        for c, text, color in zip(pts, self._texts, self._pens, strict=True):
            p.setPen(color)
            p.drawText(QtCore.QPointF(c.x() + self.offset[0], c.y() + self.offset[1]), text)


class DragMarker(pg.GraphicsObject):
    """The selected point's marker: a ring with four ticks, draggable with the left button.

    Signals: ``sigPositionChanged(self)`` on every move while dragging (not when set
    by the program), ``sigPositionChangeFinished(self)`` on release.
    """

    sigPositionChanged = QtCore.Signal(object)
    sigPositionChangeFinished = QtCore.Signal(object)

    def __init__(
        self, size: float = 34.0, color: str = "#00e5ff", hover_color: str = "#ffffff"
    ) -> None:
        super().__init__()
        self.size = float(size)
        self._pen = pg.mkPen(color, width=2)
        self._hover_pen = pg.mkPen(hover_color, width=2)
        for pen in (self._pen, self._hover_pen):
            pen.setCosmetic(True)
        self._hover = False
        self._flag_pen = pg.mkPen("#ff1744", width=2.5)
        self._flag_pen.setCosmetic(True)
        self.flagged = False
        self.moving = False
        self._offset = QtCore.QPointF()
        self.setAcceptHoverEvents(True)

    # position = the item's own pos in the view box (data = model pixel coordinates)
    def position(self) -> tuple[float, float]:
        p = self.pos()
        return p.x(), p.y()

    def set_position(self, x: float, y: float) -> None:
        """Move without emitting (the model moved it)."""
        self.setPos(QtCore.QPointF(x, y))

    def set_flagged(self, flagged: bool) -> None:
        """Draw the marker red (its RPE is above the threshold)."""
        if flagged != self.flagged:
            self.flagged = flagged
            self.update()

    def viewTransformChanged(self) -> None:  # noqa: N802 - pyqtgraph hook
        self._px_scale = None
        self.prepareGeometryChange()

    def _radius_local(self) -> tuple[float, float]:
        px, py = _device_scale(self)
        return self.size / 2 * px, self.size / 2 * py

    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802
        rx, ry = self._radius_local()
        return QtCore.QRectF(-rx * 1.1, -ry * 1.1, 2.2 * rx, 2.2 * ry)

    def shape(self) -> QtGui.QPainterPath:  # the whole disc takes the mouse
        rx, ry = self._radius_local()
        path = QtGui.QPainterPath()
        path.addEllipse(QtCore.QPointF(0, 0), rx, ry)
        return path

    def paint(self, p: QtGui.QPainter, *_) -> None:
        c = p.transform().map(QtCore.QPointF(0, 0))
        p.resetTransform()
        p.setPen(
            self._hover_pen
            if self.moving
            else self._flag_pen
            if self.flagged
            else self._hover_pen
            if self._hover
            else self._pen
        )
        p.setBrush(QtGui.QColor(255, 255, 255, 25) if self._hover else QtCore.Qt.BrushStyle.NoBrush)
        s = self.size
        p.drawEllipse(c, 0.22 * s, 0.22 * s)
        ticks = []
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ticks.append(
                QtCore.QLineF(
                    c.x() + 0.3 * s * dx,
                    c.y() + 0.3 * s * dy,
                    c.x() + 0.5 * s * dx,
                    c.y() + 0.5 * s * dy,
                )
            )
        p.drawLines(ticks)

    def hoverEvent(self, ev) -> None:  # noqa: N802 - pyqtgraph hook
        hover = (not ev.isExit()) and ev.acceptDrags(QtCore.Qt.MouseButton.LeftButton)
        if hover != self._hover:
            self._hover = hover
            self.update()

    def mouseDragEvent(self, ev) -> None:  # noqa: N802 - pyqtgraph hook
        if ev.button() != QtCore.Qt.MouseButton.LeftButton:
            ev.ignore()
            return
        ev.accept()
        parent = self.parentItem()
        if ev.isStart():
            self._offset = self.pos() - parent.mapFromScene(ev.buttonDownScenePos())
            self.moving = True
        if not self.moving:
            return
        self.setPos(self._offset + parent.mapFromScene(ev.scenePos()))
        self.sigPositionChanged.emit(self)
        if ev.isFinish():
            self.moving = False
            self.update()
            self.sigPositionChangeFinished.emit(self)
