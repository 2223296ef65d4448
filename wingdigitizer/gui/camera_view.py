"""One camera's view: the frame, zoom/pan, display levels, overlays and mouse digitizing.

`CameraView` draws what it is told and reports what the user did; it never
touches the model. Its coordinates are our pixel coordinates (see
`wingdigitizer.gui.coords`): a mouse position mapped into the view box *is* a
model pixel, and overlays are drawn with model pixels as they are.

Mouse (DLTdv8 habits)
---------------------
- left click: ``placeRequested(camera, x, y)`` (the window places the selected point);
- drag the selected point's marker: ``dragMoved`` while moving (live epipolar
  curves), ``dragFinished`` on release (the window writes the model once);
- left drag elsewhere: pan; wheel: zoom about the cursor; right drag: zoom;
- right click: ``deleteRequested(camera)``; middle click: fit the image.

Overlays: every digitized point of the current frame (``+``, coloured by
group, with its name), the selected point's marker, epipolar curves from the
other cameras, the reprojection of the triangulated point (a dashed circle,
with the residual drawn from the click), and red squares on RPE outliers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.gui.image_item import FrameImageItem
from wingdigitizer.gui.label_declutter import declutter, label_boxes
from wingdigitizer.gui.overlays import DragMarker, ViewOverlay
from wingdigitizer.gui.style import fixed_size_for, muted, opaque, set_text_color

# Colours: one per camera (epipolar curves take the colour of the camera they come
# from), chosen to stay distinct on grey images and for red-green colour blindness.
CAMERA_COLORS = ("#4fc3f7", "#ffb74d", "#ba68c8", "#81c784", "#f06292", "#fff176", "#90a4ae")
GROUP_COLORS = ("#ffee58", "#4dd0e1", "#ff8a65", "#aed581", "#ce93d8", "#f48fb1", "#e0e0e0")
SELECTED_COLOR = "#00e5ff"
GUIDE_COLOR = "#ffffff"
FLAG_COLOR = "#ff1744"
VIEW_BACKGROUND = "#1a1d23"


class DisplayLevels:
    """Black and white points (raw counts) and gamma of one view; a plain value object."""

    __slots__ = ("black", "white", "gamma")

    def __init__(self, black: float, white: float, gamma: float = 1.0) -> None:
        if not white > black:
            white = black + 1.0
        self.black, self.white, self.gamma = float(black), float(white), float(gamma)

    def as_dict(self) -> dict:
        return {"black": self.black, "white": self.white, "gamma": self.gamma}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DisplayLevels) and self.as_dict() == other.as_dict()

    def __repr__(self) -> str:
        return f"DisplayLevels({self.black:g}, {self.white:g}, gamma={self.gamma:g})"


class _ImageViewBox(pg.ViewBox):
    """A ViewBox that turns clicks into digitizing intents instead of menus."""

    def __init__(self, owner: CameraView) -> None:
        super().__init__(lockAspect=True, invertY=True, enableMenu=False, defaultPadding=0.0)
        self._owner = owner

    def mouseClickEvent(self, ev) -> None:  # noqa: N802 - Qt naming
        p = self.mapSceneToView(ev.scenePos())
        b = ev.button()
        if b == QtCore.Qt.MouseButton.LeftButton:
            ev.accept()
            self._owner._left_click(p.x(), p.y())
        elif b == QtCore.Qt.MouseButton.RightButton:
            ev.accept()
            self._owner._right_click(p.x(), p.y())
        elif b == QtCore.Qt.MouseButton.MiddleButton:
            ev.accept()
            self._owner.fit()
        else:
            super().mouseClickEvent(ev)

    def keyPressEvent(self, ev) -> None:  # noqa: N802 - the window owns the keyboard
        ev.ignore()


class _GraphicsView(pg.GraphicsView):
    def __init__(self, owner: CameraView) -> None:
        super().__init__(background="#111318")
        self._owner = owner
        # One repaint of the whole viewport per change. pyqtgraph's MinimalViewportUpdate
        # repaints a region made of every changed item's old and new bounds; the image is
        # then drawn once per rectangle of that region, which cost twice a full repaint.
        self.setViewportUpdateMode(QtWidgets.QGraphicsView.ViewportUpdateMode.FullViewportUpdate)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)

    def mousePressEvent(self, ev) -> None:  # noqa: N802
        self._owner.activated.emit(self._owner.index)
        super().mousePressEvent(ev)
        ev.accept()  # also when no item took it: a press is always the start of a click/drag

    def mouseReleaseEvent(self, ev) -> None:  # noqa: N802
        super().mouseReleaseEvent(ev)
        ev.accept()

    def leaveEvent(self, ev) -> None:  # noqa: N802
        self._owner._cursor_scene = None
        self._owner.cursorMoved.emit(self._owner.index, math.nan, math.nan)
        super().leaveEvent(ev)


class CameraView(QtWidgets.QFrame):
    """One camera: header line, image, overlays.

    Parameters
    ----------
    index : int
        Camera index (carried by every signal).
    name : str
    width, height : int
        Image size, px.

    Signals
    -------
    placeRequested(camera, x, y), deleteRequested(camera), dragMoved(camera, x, y),
    dragFinished(camera, x, y), cursorMoved(camera, x, y) (NaN outside),
    activated(camera), rangeChanged(camera)
    """

    placeRequested = QtCore.Signal(int, float, float)
    deleteRequested = QtCore.Signal(int)
    dragMoved = QtCore.Signal(int, float, float)
    dragFinished = QtCore.Signal(int, float, float)
    cursorMoved = QtCore.Signal(int, float, float)
    activated = QtCore.Signal(int)
    rangeChanged = QtCore.Signal(int)

    def __init__(
        self,
        index: int,
        name: str,
        width: int,
        height: int,
        parent: QtWidgets.QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.index, self.name = int(index), str(name)
        self.image_width, self.image_height = int(width), int(height)
        self.color = CAMERA_COLORS[self.index % len(CAMERA_COLORS)]
        self.setObjectName(f"cameraView{self.index}")
        self.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
        self._active = False
        self._apply_style()

        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.setSpacing(1)
        head = QtWidgets.QHBoxLayout()
        head.setContentsMargins(4, 0, 4, 0)
        self.title = QtWidgets.QLabel()
        self.title.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.frame_text = QtWidgets.QLabel()  # plain text: cheap to change every frame
        self.frame_text.setTextFormat(QtCore.Qt.TextFormat.PlainText)
        set_text_color(self.frame_text, "#c8ced6")
        opaque(self.frame_text, VIEW_BACKGROUND)  # changes every frame: repaint it alone,
        fixed_size_for(self.frame_text, "frame 000000  ·  video 000000")  # and no relayout
        self.info = QtWidgets.QLabel()
        self.info.setAlignment(
            QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter
        )
        muted(self.info)
        head.addWidget(self.title)
        head.addSpacing(8)
        head.addWidget(self.frame_text)
        head.addStretch(1)
        head.addWidget(self.info)
        lay.addLayout(head)

        self.graphics = _GraphicsView(self)
        self.vb = _ImageViewBox(self)
        self.graphics.setCentralItem(self.vb)
        self.graphics.setCursor(QtCore.Qt.CursorShape.CrossCursor)
        lay.addWidget(self.graphics, 1)

        # at IMAGE_ITEM_OFFSET in the view box (see gui.coords and gui.image_item)
        self.image_item = FrameImageItem()
        self.image_item.setZValue(-100)
        self.vb.addItem(self.image_item)
        self._placeholder = pg.TextItem("", color="#ffb74d", anchor=(0.5, 0.0))
        self._placeholder.setZValue(30)
        self._placeholder.hide()  # an empty TextItem still costs a paint per repaint
        self.vb.addItem(self._placeholder, ignoreBounds=True)
        # the image's outline, shown when there is no image (missing source, no frame)
        self._outline = QtWidgets.QGraphicsRectItem(
            QtCore.QRectF(-0.5, -0.5, self.image_width, self.image_height)
        )
        pen = QtGui.QPen(QtGui.QColor("#3b414c"), 1, QtCore.Qt.PenStyle.DashLine)
        pen.setCosmetic(True)
        self._outline.setPen(pen)
        self._outline.setZValue(-90)
        self._outline.hide()
        self.vb.addItem(self._outline)
        self._placeholder_text = ""

        self.levels = DisplayLevels(0, 255, 1.0)
        self._frame: np.ndarray | None = None
        self._frame_text = None
        self._status = None

        # overlays: one item for everything of the frame (see gui.overlays), the ring on top
        self.overlay = ViewOverlay(self.image_width, self.image_height, FLAG_COLOR, GUIDE_COLOR)
        self.overlay.setZValue(1)
        self.vb.addItem(self.overlay, ignoreBounds=True)
        self.flag_item = self.overlay.flag_layer
        self.guide_item = self.overlay.guide_layer
        self.residual_item = self.overlay.residual_layer
        self.labels_item = self.overlay.label_layer
        self.selected_label = self.overlay.selected_label_layer  # clear of the ring
        self.target = DragMarker(34, SELECTED_COLOR)
        self.target.hide()
        self.target.setZValue(20)
        self.vb.addItem(self.target, ignoreBounds=True)  # moved every frame: not a range bound
        self.target.sigPositionChanged.connect(self._target_moved)
        self.target.sigPositionChangeFinished.connect(self._target_released)
        self.show_labels = True
        self._selected_name = ""
        self._selected_xy: tuple[float, float] | None = None
        self._label_args = None  # (xy, names, colors) of the last set_points
        self._label_scale = 1.0
        self._text_sizes: dict = {}

        self._wanted_range: tuple[float, float, float, float] | None = None
        # Where the mouse is (scene coordinates) while it is over the view: a zoom, a fit
        # (Ctrl+0) or a new frame changes the pixel and value under it without a move.
        self._cursor_scene: QtCore.QPointF | None = None
        self.graphics.scene().sigMouseMoved.connect(self._mouse_moved)
        self.vb.sigRangeChanged.connect(lambda *_: self._range_changed())
        self.vb.sigResized.connect(lambda *_: self._resized())
        self.vb.sigRangeChangedManually.connect(self._manual_range)
        self.set_title()
        self.fit()

    # ----------------------------------------------------------------- look
    def _apply_style(self) -> None:
        self.update()  # the border is painted in paintEvent (no style sheet: see gui.style)

    def paintEvent(self, ev: QtGui.QPaintEvent) -> None:  # noqa: N802
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        p.setPen(QtGui.QPen(QtGui.QColor(self.color if self._active else "#2a2f38"), 2))
        p.setBrush(QtGui.QColor(VIEW_BACKGROUND))
        p.drawRoundedRect(QtCore.QRectF(self.rect()).adjusted(1, 1, -1, -1), 3, 3)
        p.end()

    def set_active(self, active: bool) -> None:
        if active != self._active:
            self._active = active
            self._apply_style()

    @property
    def is_active(self) -> bool:
        return self._active

    def set_title(self, frame_text: str = "", status: str = "") -> None:
        """Header: camera name (in its colour), frame text, a status word (e.g. 'missing')."""
        if (frame_text, status) == (self._frame_text, self._status):
            return
        if status != self._status or not self.title.text():
            warn = f"&nbsp;&nbsp;<span style='color:{FLAG_COLOR}'>{status}</span>" if status else ""
            self.title.setText(f"<b style='color:{self.color}'>{self.name}</b>{warn}")
        self._frame_text, self._status = frame_text, status
        self.frame_text.setText(frame_text)

    def _manual_range(self, *_) -> None:
        self._wanted_range = None

    def _range_changed(self) -> None:
        self.info.setText(f"{self.zoom_percent():.0f}%")
        if abs(self.zoom_percent() / 100.0 - self._label_scale) > 0.01 * self._label_scale:
            self._update_labels()  # zoomed: labels collide differently (panning changes nothing)
        self.rangeChanged.emit(self.index)
        self._cursor_again()

    # ---------------------------------------------------------------- image
    def set_image(self, frame: np.ndarray | None) -> None:
        """Show ``frame`` ((h, w) or (h, w, 3) raw counts) with this view's levels; None: blank."""
        self._frame = frame
        if frame is None:
            self.image_item.clear()
            return
        if self._placeholder_text:
            self._placeholder_text = ""
            self._placeholder.setText("")
            self._placeholder.hide()
            self._outline.hide()
        self.image_item.set_frame(frame, self._levels_tuple())
        self._cursor_again()  # the value under the mouse is this frame's now

    def show_placeholder(self, text: str) -> None:
        """Centered grey message instead of an image ('source missing', 'reading…')."""
        self._frame = None
        self.image_item.clear()
        if text != self._placeholder_text:
            self._placeholder_text = text
            self._placeholder.setText(text)
        self._placeholder.setVisible(bool(text))
        self._outline.show()
        self._placeholder.setPos((self.image_width - 1) / 2, 0.04 * self.image_height)

    @property
    def frame(self) -> np.ndarray | None:
        return self._frame

    def _levels_tuple(self) -> tuple[float, float, float]:
        return (self.levels.black, self.levels.white, self.levels.gamma)

    def set_levels(self, levels: DisplayLevels) -> None:
        self.levels = DisplayLevels(levels.black, levels.white, levels.gamma)
        if self._frame is not None:
            self.image_item.set_levels(self._levels_tuple())

    # ----------------------------------------------------------- zoom, pan
    # A range set by the program (fit, zoom to a point, a restored view state) is kept as
    # the "wanted" range and re-applied when the view is resized, so that a fitted view
    # stays fitted and a restored zoom survives the window's layout settling. Zooming or
    # panning with the mouse replaces it.
    def _set_range(self, x0: float, x1: float, y0: float, y1: float) -> None:
        self._wanted_range = (x0, x1, y0, y1)
        self.vb.setRange(xRange=(x0, x1), yRange=(y0, y1), padding=0.0)

    def _resized(self) -> None:
        if self._wanted_range is not None:
            x0, x1, y0, y1 = self._wanted_range
            self.vb.setRange(xRange=(x0, x1), yRange=(y0, y1), padding=0.0)

    def fit(self) -> None:
        """Show the whole image."""
        self._set_range(-0.5, self.image_width - 0.5, -0.5, self.image_height - 0.5)

    def view_range(self) -> list[list[float]]:
        """[[x0, x1], [y0, y1]] shown, px (for the project's view state)."""
        (x0, x1), (y0, y1) = self.vb.viewRange()
        return [[float(x0), float(x1)], [float(y0), float(y1)]]

    def set_view_range(self, rng: Sequence[Sequence[float]]) -> None:
        (x0, x1), (y0, y1) = rng
        self._set_range(float(x0), float(x1), float(y0), float(y1))

    def center_on(self, x: float, y: float) -> None:
        """Pan (keeping the zoom) so that pixel (x, y) is in the middle."""
        (x0, x1), (y0, y1) = self.vb.viewRange()
        hw, hh = (x1 - x0) / 2, (y1 - y0) / 2
        self._set_range(x - hw, x + hw, y - hh, y + hh)

    def zoom_to(self, x: float, y: float, half_width: float) -> None:
        """Show pixel (x, y) in the middle with about ``half_width`` px either side."""
        self._set_range(x - half_width, x + half_width, y - half_width, y + half_width)

    def zoom_percent(self) -> float:
        """Screen pixels per image pixel, in percent."""
        (x0, x1), _ = self.vb.viewRange()
        w = self.vb.width()
        return 100.0 * w / (x1 - x0) if x1 > x0 and w > 0 else 100.0

    def ensure_visible(self, x: float, y: float, margin: float = 0.1) -> None:
        """Pan if (x, y) is outside the inner part of the view."""
        (x0, x1), (y0, y1) = self.vb.viewRange()
        mx, my = margin * (x1 - x0), margin * (y1 - y0)
        if not (x0 + mx <= x <= x1 - mx and y0 + my <= y <= y1 - my):
            self.center_on(x, y)

    # ------------------------------------------------------ pixel <-> widget
    def pixel_to_widget(self, x: float, y: float) -> QtCore.QPointF:
        """Position in `graphics` (the QGraphicsView viewport) of model pixel (x, y)."""
        scene = self.vb.mapViewToScene(QtCore.QPointF(x, y))
        return self.graphics.viewportTransform().map(scene)  # float; mapFromScene rounds

    def widget_to_pixel(self, pos: QtCore.QPointF | QtCore.QPoint) -> tuple[float, float]:
        """Model pixel under a position in `graphics`' viewport."""
        scene = self.graphics.mapToScene(QtCore.QPoint(int(pos.x()), int(pos.y())))
        p = self.vb.mapSceneToView(scene)
        return p.x(), p.y()

    # ------------------------------------------------------------- overlays
    def set_points(
        self, xy: np.ndarray, names: Sequence[str], colors: Sequence[str], hide: int | None = None
    ) -> None:
        """Markers of the current frame's points ((n, 2) px, NaN rows skipped)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if hide is not None and 0 <= hide < len(xy):
            xy = xy.copy()
            xy[hide] = np.nan
        self.overlay.marker_layer.set_points(xy, colors)
        self._label_args = (xy, list(names), list(colors))
        self._update_labels()

    def _update_labels(self) -> None:
        """Draw the labels that do not collide (at low zoom nearby points' labels would)."""
        if not self.show_labels or self._label_args is None:
            self.labels_item.set_labels(np.zeros((0, 2)), [], [])
            return
        xy, names, colors = self._label_args
        self._label_scale = scale = self.zoom_percent() / 100.0
        sizes = np.array([self._text_size(self.labels_item, n) for n in names]).reshape(-1, 2)
        ascent = QtGui.QFontMetricsF(self.labels_item._font).ascent()
        boxes = label_boxes(xy * scale, sizes, self.labels_item.offset, ascent)
        reserved = None
        sel = self._selected_xy
        if sel is not None and self._selected_name:
            lay = self.selected_label
            a = np.asarray(sel) * scale
            r = 0.5 * self.target.size  # the ring, and its label beside it
            reserved = np.vstack(
                [
                    [a[0] - r, a[1] - r, a[0] + r, a[1] + r],
                    label_boxes(
                        a[None],
                        [self._text_size(lay, self._selected_name)],
                        lay.offset,
                        QtGui.QFontMetricsF(lay._font).ascent(),
                    ),
                ]
            )
        keep = declutter(boxes, reserved)
        shown = np.where(keep[:, None], xy, np.nan)
        self.labels_item.set_labels(shown, names, colors)

    def _text_size(self, layer, text: str) -> tuple[float, float]:
        key = (id(layer), text)
        hit = self._text_sizes.get(key)
        if hit is None:
            fm = QtGui.QFontMetricsF(layer._font)
            hit = self._text_sizes[key] = (fm.horizontalAdvance(text) + 2, fm.height() + 1)
        return hit

    def marker_positions(self) -> np.ndarray:
        """(k, 2) px of the point markers drawn (all colours; for tests)."""
        return self.overlay.marker_layer.positions

    def set_selected(self, xy: Sequence[float] | None, name: str = "") -> None:
        """Move the draggable marker of the selected point (None or NaN: hide it)."""
        if self.target.moving:
            return  # never fight the user's drag
        self._selected_name = name
        if xy is None or not np.all(np.isfinite(xy)):
            self.target.hide()
            self.selected_label.set_labels(np.zeros((0, 2)), [], [])
            moved, self._selected_xy = self._selected_xy is not None, None
        else:
            self.target.set_position(float(xy[0]), float(xy[1]))
            self.target.show()
            self._place_selected_label(float(xy[0]), float(xy[1]))
            new = (float(xy[0]), float(xy[1]))
            moved, self._selected_xy = new != self._selected_xy, new
        if moved:
            self._update_labels()  # the selected label is always drawn: others make room

    def _place_selected_label(self, x: float, y: float) -> None:
        self.selected_label.set_labels(np.array([[x, y]]), [self._selected_name], [SELECTED_COLOR])

    def set_epipolar(self, curves: Sequence[tuple[np.ndarray, str]]) -> None:
        """Epipolar curves: (polyline (k, 2) px, colour) per other camera."""
        self.overlay.curve_layer.set_curves(curves)

    def epipolar_curves(self) -> list[tuple[np.ndarray, str]]:
        """The epipolar curves drawn: (polyline (k, 2) px, colour)."""
        return self.overlay.curve_layer.curves

    def set_guide(
        self, xy: Sequence[float] | None, observed: Sequence[float] | None = None
    ) -> None:
        """Reprojection of the 3D point (dashed circle); residual line from ``observed``."""
        if xy is None or not np.all(np.isfinite(xy)):
            self.guide_item.set_points(np.zeros((0, 2)))
            self.residual_item.set_segment(None, None)
            return
        self.guide_item.set_points(np.array([[float(xy[0]), float(xy[1])]]))
        if observed is not None and np.all(np.isfinite(observed)):
            self.residual_item.set_segment(observed, xy)
        else:
            self.residual_item.set_segment(None, None)

    def set_flags(self, xy: np.ndarray) -> None:
        """Red squares on the RPE outliers of this frame ((k, 2) px)."""
        self.flag_item.set_points(xy)

    # ------------------------------------------------------------ user input
    def _inside(self, x: float, y: float) -> bool:
        return -0.5 <= x <= self.image_width - 0.5 and -0.5 <= y <= self.image_height - 0.5

    def _left_click(self, x: float, y: float) -> None:
        self.activated.emit(self.index)
        if self._inside(x, y):
            self.placeRequested.emit(self.index, x, y)

    def _right_click(self, x: float, y: float) -> None:
        self.activated.emit(self.index)
        self.deleteRequested.emit(self.index)

    def _target_moved(self, target: DragMarker) -> None:
        x, y = target.position()
        self._place_selected_label(x, y)
        if target.moving:
            self.dragMoved.emit(self.index, x, y)

    def _target_released(self, target: DragMarker) -> None:
        x, y = target.position()
        x = min(max(x, -0.5), self.image_width - 0.5)
        y = min(max(y, -0.5), self.image_height - 0.5)
        self.activated.emit(self.index)
        self.dragFinished.emit(self.index, x, y)

    def _cursor_again(self) -> None:
        """Say again what is under a mouse that did not move (the view or frame changed)."""
        if self._cursor_scene is not None:
            self._mouse_moved(self._cursor_scene)

    def _mouse_moved(self, scene_pos: QtCore.QPointF) -> None:
        self._cursor_scene = QtCore.QPointF(scene_pos)
        p = self.vb.mapSceneToView(scene_pos)
        if self._inside(p.x(), p.y()):
            self.cursorMoved.emit(self.index, p.x(), p.y())
        else:
            self.cursorMoved.emit(self.index, math.nan, math.nan)

    def value_at(self, x: float, y: float) -> float | tuple | None:
        """Raw pixel value at model pixel (x, y) of the shown frame, or None."""
        if self._frame is None or not (math.isfinite(x) and math.isfinite(y)):
            return None
        c, r = int(round(x)), int(round(y))
        if 0 <= r < self._frame.shape[0] and 0 <= c < self._frame.shape[1]:
            v = self._frame[r, c]
            return tuple(int(a) for a in v) if np.ndim(v) else int(v)
        return None
