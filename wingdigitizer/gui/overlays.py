"""What the camera views draw over the image: one overlay item per view, and the draggable ring.

Everything a view shows on top of its frame for the current instant (the point
markers and names, red squares on RPE outliers, the reprojection guide and its
residual line, the selected point's name and the epipolar curves) is held by
*layers* of one `ViewOverlay` item and painted in a single ``paint`` call:

- positions are in view (= model pixel) coordinates and are mapped to device
  pixels with one numpy product per layer;
- markers and names are drawn as small pixmaps rendered once per (name,
  colour) and cached, so a repaint is one ``drawPixmap`` per point; symbols
  keep a fixed *screen* size at every zoom;
- epipolar curves are drawn as polylines in data coordinates with a cosmetic
  pen;
- the item's bounds are fixed (the image and a wide margin), so updating a
  layer is an ``update()`` and never a geometry change of the scene.

One item per view replaced eight (pyqtgraph's ``ScatterPlotItem``,
``TextItem``, ``PlotCurveItem`` and our earlier per-layer items), whose
bookkeeping and per-item repaint cost dominated a frame step.

`DragMarker` keeps pyqtgraph ``TargetItem``'s contract: ``sigPositionChanged``
while the user drags (the window redraws epipolar curves live),
``sigPositionChangeFinished`` on release (the window writes the model once).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

Symbol = Literal["plus", "square", "circle"]

_EMPTY = np.zeros((0, 2))


def _as_xy(xy) -> np.ndarray:
    return np.asarray(xy, float).reshape(-1, 2)


def _device_scale(item: pg.GraphicsObject) -> tuple[float, float]:
    """Size of one screen pixel in the item's coordinates (x, y), cached per view transform."""
    cached = getattr(item, "_px_scale", None)
    if cached is None:
        px = item.pixelLength(pg.Point(1, 0)) or 1.0
        py = item.pixelLength(pg.Point(0, 1)) or 1.0
        cached = (px, py)
        if item.scene() is not None and item.getViewBox() is not None:
            item._px_scale = cached
    return cached


class _Sprites:
    """Small pixmaps drawn once and reused: marker symbols and text labels.

    Keys include the device pixel ratio, so that a label on a high-DPI screen is
    rendered at that resolution.
    """

    def __init__(self, limit: int = 4096) -> None:
        self._cache: dict[tuple, tuple[QtGui.QPixmap, float, float]] = {}
        self._limit = limit

    def _put(self, key, value):
        if len(self._cache) >= self._limit:
            self._cache.clear()
        self._cache[key] = value
        return value

    @staticmethod
    def _canvas(w: float, h: float, dpr: float) -> tuple[QtGui.QPixmap, QtGui.QPainter]:
        """A transparent pixmap of w x h device-independent pixels, and a painter on it."""
        pm = QtGui.QPixmap(max(1, math.ceil(w * dpr)), max(1, math.ceil(h * dpr)))
        pm.setDevicePixelRatio(dpr)
        pm.fill(QtCore.Qt.GlobalColor.transparent)
        return pm, QtGui.QPainter(pm)

    @staticmethod
    def _even_side(size: float, width: float) -> int:
        """Side of a square pixmap for a symbol of ``size`` drawn with pen ``width``: even, so
        that the centre falls on a pixel corner."""
        side = int(math.ceil(size + 2 * width + 2))
        return side + side % 2

    def symbol(
        self, symbol: Symbol, size: float, color: str, width: float, dashed: bool, dpr: float
    ) -> tuple[QtGui.QPixmap, float, float]:
        """(pixmap, dx, dy): drawn at (round(x) + dx, round(y) + dy), the symbol is centred on
        device point (x, y) to within half a pixel.

        The pixmap has an even side and the symbol's centre on the pixel corner in its
        middle, so that a line of width 2 covers exactly two rows or columns of pixels.
        """
        key = ("sym", symbol, size, color, width, dashed, dpr)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        side = self._even_side(size, width)
        pm, q = self._canvas(side, side, dpr)
        pen = QtGui.QPen(QtGui.QColor(color), width)
        if dashed:
            pen.setStyle(QtCore.Qt.PenStyle.DashLine)
        q.setPen(pen)
        c = side / 2
        h = size / 2
        if symbol == "plus":
            q.drawLine(QtCore.QLineF(c - h, c, c + h, c))
            q.drawLine(QtCore.QLineF(c, c - h, c, c + h))
        elif symbol == "square":
            q.drawRect(QtCore.QRectF(c - h, c - h, size, size))
        else:
            q.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
            q.drawEllipse(QtCore.QPointF(c, c), h, h)
        q.end()
        return self._put(key, (pm, -c, -c))

    def ring(
        self, size: float, pen: tuple[str, float], filled: bool, dpr: float
    ) -> tuple[QtGui.QPixmap, float]:
        """The selected point's marker: a circle of diameter 0.44 ``size`` and four ticks from
        0.3 to 0.5 ``size`` off centre. (pixmap, d): drawn at (round(x) + d, round(y) + d)."""
        key = ("ring", size, pen, filled, dpr)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        color, width = pen
        side = self._even_side(size, width)
        pm, q = self._canvas(side, side, dpr)
        q.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        q.setPen(QtGui.QPen(QtGui.QColor(color), width))
        q.setBrush(QtGui.QColor(255, 255, 255, 25) if filled else QtCore.Qt.BrushStyle.NoBrush)
        c = side / 2
        q.drawEllipse(QtCore.QPointF(c, c), 0.22 * size, 0.22 * size)
        q.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing, False)
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            q.drawLine(
                QtCore.QLineF(
                    c + 0.3 * size * dx,
                    c + 0.3 * size * dy,
                    c + 0.5 * size * dx,
                    c + 0.5 * size * dy,
                )
            )
        q.end()
        return self._put(key, (pm, -c))

    def text(
        self, text: str, color: str, font: QtGui.QFont, bold: bool, dpr: float
    ) -> tuple[QtGui.QPixmap, float, float]:
        """(pixmap, dx, dy): drawn at (floor(x) + dx, floor(y) + dy), the text starts at x on
        baseline y."""
        key = ("txt", text, color, bold, font.pixelSize(), dpr)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        fm = QtGui.QFontMetricsF(font)
        w = max(1.0, fm.horizontalAdvance(text) + 2)
        base = math.ceil(fm.ascent())
        h = max(1.0, base + fm.descent() + 1)
        pm, q = self._canvas(w, h, dpr)
        q.setFont(font)
        q.setPen(QtGui.QColor(color))
        q.drawText(QtCore.QPointF(1.0, base), text)
        q.end()
        return self._put(key, (pm, -1.0, -float(base)))


SPRITES = _Sprites()


class _Layer:
    """Positions (view coordinates) of one kind of overlay; owned by a `ViewOverlay`."""

    def __init__(self, overlay: ViewOverlay) -> None:
        self._overlay = overlay
        self._xy = _EMPTY

    @property
    def positions(self) -> np.ndarray:
        """(k, 2) px drawn (a copy)."""
        return self._xy.copy()

    def _set(self, xy: np.ndarray) -> None:
        self._xy = xy
        self._overlay.update()


class _SpriteLayer(_Layer):
    """A layer drawn as one cached pixmap per position: ``drawPixmap(x, y, pixmap)`` with
    integer device pixels computed for all positions in one numpy operation."""

    #: added to device positions before flooring: 0.5 rounds to the nearest pixel
    shift = (0.5, 0.5)

    def __init__(self, overlay: ViewOverlay) -> None:
        super().__init__(overlay)
        self._keys: list = []  # what each position's sprite depends on (besides dpr)
        self._drawn: tuple | None = None  # (dpr, keys, pixmaps, offsets (k, 2) int)

    def _sprite(self, key, dpr: float) -> tuple[QtGui.QPixmap, float, float]:
        raise NotImplementedError

    def _set_keys(self, keys: list) -> None:
        self._keys = keys

    def paint(self, p: QtGui.QPainter, dev: np.ndarray, dpr: float) -> None:
        drawn = self._drawn
        if drawn is None or drawn[0] != dpr or drawn[1] != self._keys:
            sprites = [self._sprite(k, dpr) for k in self._keys]
            offsets = np.array([[dx, dy] for _, dx, dy in sprites], float).reshape(-1, 2)
            drawn = self._drawn = (dpr, list(self._keys), [sp[0] for sp in sprites], offsets)
        _, _, pixmaps, offsets = drawn
        ij = (np.floor(dev + self.shift) + offsets).astype(np.int64).tolist()
        for (x, y), pm in zip(ij, pixmaps, strict=True):
            p.drawPixmap(x, y, pm)


class SymbolLayer(_SpriteLayer):
    """The same fixed-size symbol (plus, square, circle) at many positions, one colour."""

    def __init__(
        self,
        overlay: ViewOverlay,
        symbol: Symbol,
        size: float,
        color: str,
        width: float = 1.5,
        dashed: bool = False,
    ) -> None:
        super().__init__(overlay)
        self.style = (symbol, float(size), str(color), float(width), bool(dashed))

    def set_points(self, xy) -> None:
        xy = _as_xy(xy)
        xy = xy[np.isfinite(xy).all(1)]
        self._set_keys([None] * len(xy))
        self._set(xy)

    def _sprite(self, key, dpr):
        return SPRITES.symbol(*self.style, dpr)


class MarkerLayer(_SpriteLayer):
    """Plus markers of the current frame's points, one colour per point (its group's)."""

    SIZE, WIDTH = 12.0, 2.0

    def set_points(self, xy, colors: Sequence[str]) -> None:
        xy = _as_xy(xy)
        keep = np.isfinite(xy).all(1)
        self._set_keys([c for c, k in zip(colors, keep.tolist(), strict=True) if k])
        self._set(xy[keep])

    @property
    def colors(self) -> list[str]:
        return list(self._keys)

    def _sprite(self, color, dpr):
        return SPRITES.symbol("plus", self.SIZE, color, self.WIDTH, False, dpr)


class LabelLayer(_SpriteLayer):
    """Names beside positions, a fixed screen offset and size, one colour per label."""

    def __init__(
        self, overlay: ViewOverlay, offset: tuple[float, float] = (7.0, -6.0), bold: bool = False
    ) -> None:
        super().__init__(overlay)
        self.offset = (float(offset[0]), float(offset[1]))
        self.shift = self.offset  # the text starts at floor(x + ox) on baseline floor(y + oy)
        self.bold = bool(bold)
        self._font = QtGui.QFont()
        self._font.setPixelSize(12 if bold else 11)
        self._font.setBold(bold)

    def set_labels(self, xy, texts: Sequence[str], colors: Sequence[str]) -> None:
        xy = _as_xy(xy)
        keep = (np.isfinite(xy).all(1) & np.array([bool(t) for t in texts], bool)).tolist()
        self._set_keys([(t, c) for t, c, k in zip(texts, colors, keep, strict=True) if k])
        self._set(xy[np.asarray(keep, bool)] if len(keep) else _EMPTY)

    @property
    def texts(self) -> list[str]:
        return [t for t, _ in self._keys]

    def _sprite(self, key, dpr):
        text, color = key
        return SPRITES.text(text, color, self._font, self.bold, dpr)


class SegmentLayer(_Layer):
    """One straight line between two positions (the residual of a click), cosmetic pen."""

    def __init__(self, overlay: ViewOverlay, color: str, width: float = 1.0) -> None:
        super().__init__(overlay)
        self.pen = QtGui.QPen(QtGui.QColor(color), width)
        self.pen.setCosmetic(True)

    def set_segment(self, a: Sequence[float] | None, b: Sequence[float] | None) -> None:
        """From ``a`` to ``b`` (px); None hides it."""
        if a is None or b is None:
            self._set(_EMPTY)
        else:
            self._set(np.array([a, b], float).reshape(2, 2))

    def paint(self, p: QtGui.QPainter, dev: np.ndarray, dpr: float) -> None:
        if len(dev) == 2 and np.isfinite(dev).all():
            p.setPen(self.pen)
            (ax, ay), (bx, by) = dev.tolist()
            p.drawLine(QtCore.QLineF(ax, ay, bx, by))


class CurveLayer:
    """Epipolar curves: polylines (k, 2) in view coordinates, each with its colour."""

    def __init__(self, overlay: ViewOverlay, width: float = 1.5) -> None:
        self._overlay = overlay
        self._width = float(width)
        self._curves: list[tuple[np.ndarray, str]] = []
        self._polys: list[tuple[QtGui.QPolygonF, QtGui.QPen]] = []

    def set_curves(self, curves: Sequence[tuple[np.ndarray, str]]) -> None:
        self._curves, self._polys = [], []
        for poly, color in curves:
            poly = _as_xy(poly)
            poly = poly[np.isfinite(poly).all(1)]
            if len(poly) < 2:
                continue
            pen = QtGui.QPen(QtGui.QColor(color), self._width)
            pen.setCosmetic(True)
            self._curves.append((poly, str(color)))
            self._polys.append((pg.functions.arrayToQPolygonF(poly[:, 0], poly[:, 1]), pen))
        self._overlay.update()

    @property
    def curves(self) -> list[tuple[np.ndarray, str]]:
        """The curves drawn: (polyline (k, 2) px, colour), copies."""
        return [(poly.copy(), color) for poly, color in self._curves]


class ViewOverlay(pg.GraphicsObject):
    """Everything drawn over one view's image, in one item (see the module docstring).

    Layers, back to front: ``curve_layer`` (epipolar), ``flag_layer`` (red squares),
    ``marker_layer``, ``residual_layer``, ``guide_layer`` (dashed circle), ``label_layer``,
    ``selected_label_layer``. (Not ``flags`` etc.: those names are `QGraphicsItem` methods,
    which pyqtgraph's scene calls.)
    """

    def __init__(self, width: int, height: int, flag_color: str, guide_color: str) -> None:
        super().__init__()
        self.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)
        self.setFlag(self.GraphicsItemFlag.ItemUsesExtendedStyleOption, False)
        # Fixed bounds: the image and a margin of four image sizes (names and symbols drawn
        # at screen size beside points near the edge, at any sensible zoom).
        m = 4.0 * max(width, height, 1)
        self._bounds = QtCore.QRectF(-0.5 - m, -0.5 - m, width + 2 * m, height + 2 * m)
        self.flag_layer = SymbolLayer(self, "square", 24, flag_color, width=2.0)
        self.marker_layer = MarkerLayer(self)
        self.curve_layer = CurveLayer(self)
        self.residual_layer = SegmentLayer(self, guide_color, 1.0)
        self.guide_layer = SymbolLayer(self, "circle", 22, guide_color, width=1.5, dashed=True)
        self.label_layer = LabelLayer(self)
        self.selected_label_layer = LabelLayer(self, offset=(19.0, -12.0), bold=True)
        self._layers = (
            self.flag_layer,
            self.marker_layer,
            self.residual_layer,
            self.guide_layer,
            self.label_layer,
            self.selected_label_layer,
        )

    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802 - Qt naming
        return self._bounds

    def paint(self, p: QtGui.QPainter, *_) -> None:
        curves = self.curve_layer._polys
        if curves:
            for poly, pen in curves:
                p.setPen(pen)
                p.drawPolyline(poly)
        tr = p.transform()
        p.resetTransform()
        m = np.array([[tr.m11(), tr.m12()], [tr.m21(), tr.m22()]])
        d = np.array([tr.dx(), tr.dy()])
        dev_ratio = p.device().devicePixelRatioF() if p.device() is not None else 1.0
        for layer in self._layers:
            xy = layer._xy
            if len(xy):
                layer.paint(p, xy @ m + d, dev_ratio)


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
        # (colour, width) of the ring: normal, flagged (RPE above threshold), hovered/dragged
        self._pens = {
            "normal": (str(color), 2.0),
            "flag": ("#ff1744", 2.5),
            "hover": (str(hover_color), 2.0),
        }
        self._hover = False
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
        tr = p.transform()
        device = p.device()
        dpr = device.devicePixelRatioF() if device is not None else 1.0
        if self.moving or self._hover:
            state = "hover"
        else:
            state = "flag" if self.flagged else "normal"
        pm, d = SPRITES.ring(self.size, self._pens[state], state == "hover", dpr)
        p.resetTransform()
        p.drawPixmap(
            QtCore.QPointF(math.floor(tr.dx() + 0.5) + d, math.floor(tr.dy() + 0.5) + d), pm
        )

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


def _no_points(args, kwargs) -> bool:
    """Whether a pyqtgraph ``setData`` call sets no points (``pos=[]``, ``([], [])``)."""
    if args:
        return len(args[0]) == 0 if args[0] is not None else False
    for key in ("pos", "x"):
        if key in kwargs and kwargs[key] is not None:
            return len(kwargs[key]) == 0
    return False


class HidingScatter(pg.ScatterPlotItem):
    """A `pg.ScatterPlotItem` that hides itself while it has no points.

    pyqtgraph paints an empty scatter item too (its bounds, its transforms); a window with a
    few feature overlays per view (tracked marks, motion hints, outline candidates) paid
    several milliseconds a frame step for items with nothing to draw. Emptying an item that
    is already empty does nothing.
    """

    def setData(self, *args, **kwargs):  # noqa: N802 - pyqtgraph's name
        if len(self.data) == 0 and _no_points(args, kwargs):
            return
        super().setData(*args, **kwargs)
        self.setVisible(len(self.data) > 0)


class HidingCurve(pg.PlotCurveItem):
    """A `pg.PlotCurveItem` that hides itself while it has no points (see `HidingScatter`)."""

    def setData(self, *args, **kwargs):  # noqa: N802 - pyqtgraph's name
        x = self.xData
        if (x is None or len(x) == 0) and _no_points(args, kwargs):
            self.setVisible(False)
            return
        super().setData(*args, **kwargs)
        x = self.xData
        self.setVisible(x is not None and len(x) > 0)
