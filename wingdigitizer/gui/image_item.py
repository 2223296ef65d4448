"""The camera image as one graphics item, converted once per repaint at screen resolution.

pyqtgraph's `ImageItem` hands Qt an 8-bit *indexed* image with a colour table
(rebuilt with 256 ``qRgb`` calls on every frame), which Qt's raster engine
converts to 32 bits and then scales on every paint: ~2.5 ms of the ~3 ms a
1024 x 1024 view cost per frame step here. `FrameImageItem` instead builds, when
it is painted, exactly the device pixels that are visible:

1. one `cv2.warpAffine` (nearest neighbour) samples the frame at the centre of
   every visible screen pixel: the image pixel *containing* that point, so a
   block of screen pixels showing one image pixel is centred on that pixel's
   centre at any zoom (our convention, `wingdigitizer.gui.coords`);
2. `wingdigitizer.media.to_display_uint8` applies the black/white levels and
   gamma (the same lookup table a script uses) to those pixels only;
3. the result is expanded to Qt's native 32-bit RGB and drawn unscaled, which is
   a copy.

The converted picture is kept until the frame, the levels, the zoom/pan or the
view's size change, so repaints for overlays alone cost only the copy.

Item coordinates are those of pyqtgraph's `ImageItem`: the item sits at
``IMAGE_ITEM_OFFSET`` in the view box and image pixel column i covers item x in
[i, i + 1), so that view-box coordinates are our pixel coordinates.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

from wingdigitizer.gui.coords import IMAGE_ITEM_OFFSET
from wingdigitizer.media.display import display_lut, to_display_uint8


class FrameImageItem(pg.GraphicsObject):
    """Shows one frame (grey or RGB, 8- or 16-bit raw counts) with black/white levels and gamma.

    Attributes
    ----------
    display : numpy.ndarray or None
        The 8-bit screen pixels last converted (``(h, w)`` grey or ``(h, w, 3)`` RGB, one
        entry per device pixel of the visible part of the image); None before the first
        paint and after `clear`.
    n_conversions : int
        How many times the frame was converted (repaints with nothing changed reuse it).
    """

    def __init__(self) -> None:
        super().__init__()
        self.setPos(QtCore.QPointF(*IMAGE_ITEM_OFFSET))
        self._frame: np.ndarray | None = None
        self._version = 0  # bumped when the frame or the levels change
        self._levels = (0.0, 255.0, 1.0)
        self._rect = QtCore.QRectF()
        self._key: tuple | None = None
        self._qimage: QtGui.QImage | None = None
        self._origin = QtCore.QPointF()
        self._buffer: np.ndarray | None = None  # BGRA bytes behind the QImage
        self._sampled: np.ndarray | None = None  # the frame's pixels under the screen pixels
        self.display: np.ndarray | None = None
        self.n_conversions = 0

    # ------------------------------------------------------------ content
    def set_frame(self, frame: np.ndarray | None, levels: tuple[float, float, float]) -> None:
        """Show ``frame`` with ``levels = (black, white, gamma)``; None clears the item."""
        shape = None if self._frame is None else self._frame.shape[:2]
        self._frame = frame
        self._levels = (float(levels[0]), float(levels[1]), float(levels[2]))
        self._version += 1
        if frame is None:
            self._qimage = self._buffer = self._sampled = self.display = None
            self._key = None
        if (None if frame is None else frame.shape[:2]) != shape:
            self.prepareGeometryChange()
            h, w = (0, 0) if frame is None else frame.shape[:2]
            self._rect = QtCore.QRectF(0.0, 0.0, float(w), float(h))
        self.update()

    def set_levels(self, levels: tuple[float, float, float]) -> None:
        """New levels for the frame shown."""
        self._levels = (float(levels[0]), float(levels[1]), float(levels[2]))
        self._version += 1
        self.update()

    def clear(self) -> None:
        self.set_frame(None, self._levels)

    @property
    def frame(self) -> np.ndarray | None:
        return self._frame

    def lookup_table(self) -> np.ndarray | None:
        """The 8-bit lookup table of the current levels for an integer frame (else None)."""
        f = self._frame
        if f is None or f.dtype not in (np.uint8, np.uint16):
            return None
        return display_lut(f.dtype, *self._levels)

    # ---------------------------------------------------------- painting
    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802 - Qt naming
        return QtCore.QRectF(self._rect)

    def paint(self, p: QtGui.QPainter, *_) -> None:
        frame = self._frame
        if frame is None:
            return
        tr = p.transform()  # item -> device (logical pixels)
        device = p.device()
        if tr.type().value > QtGui.QTransform.TransformationType.TxScale.value or device is None:
            self._paint_scaled(p)  # rotated or sheared: let Qt transform the whole frame
            return
        dpr = device.devicePixelRatioF() or 1.0
        sx, sy, tx, ty = tr.m11() * dpr, tr.m22() * dpr, tr.dx() * dpr, tr.dy() * dpr
        h, w = frame.shape[:2]
        # the image's extent in physical device pixels, clipped to the device
        xa, xb = sorted((tx, tx + sx * w))
        ya, yb = sorted((ty, ty + sy * h))
        dev_w, dev_h = device.width() * dpr, device.height() * dpr
        x0, x1 = max(0, math.floor(xa)), min(math.ceil(dev_w), math.ceil(xb))
        y0, y1 = max(0, math.floor(ya)), min(math.ceil(dev_h), math.ceil(yb))
        if x1 <= x0 or y1 <= y0 or sx == 0 or sy == 0:
            return
        key = (self._version, x0, y0, x1, y1, sx, sy, tx, ty)
        if key != self._key:
            self._convert(frame, x0, y0, x1 - x0, y1 - y0, sx, sy, tx, ty, dpr)
            self._key = key
        p.save()
        p.resetTransform()
        p.drawImage(self._origin, self._qimage)
        p.restore()

    def _convert(self, frame, x0, y0, out_w, out_h, sx, sy, tx, ty, dpr) -> None:
        # Output pixel (u, v) has its centre at physical device (x0 + u + 0.5, y0 + v + 0.5),
        # i.e. item x = (x0 + u + 0.5 - tx) / sx; the image pixel containing it is
        # floor(item x) = round(item x - 0.5), which is what nearest-neighbour warping takes
        # from the inverse map u -> item x - 0.5.
        m = np.array(
            [
                [1.0 / sx, 0.0, (x0 + 0.5 - tx) / sx - 0.5],
                [0.0, 1.0 / sy, (y0 + 0.5 - ty) / sy - 0.5],
            ]
        )
        src = frame if frame.flags.c_contiguous else np.ascontiguousarray(frame)
        # buffers are reused from one conversion to the next (same view size, same frame
        # type): no allocation per frame step
        shape = (out_h, out_w) + src.shape[2:]
        sampled = self._sampled
        if sampled is None or sampled.shape != shape or sampled.dtype != src.dtype:
            sampled = self._sampled = np.empty(shape, src.dtype)
        cv2.warpAffine(
            src,
            m,
            (out_w, out_h),
            dst=sampled,
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        black, white, gamma = self._levels
        disp = self.display
        if disp is None or disp.shape != shape:
            disp = np.empty(shape, np.uint8)
        disp = to_display_uint8(sampled, black, white, gamma, out=disp)
        buf = self._buffer
        if buf is None or buf.shape[:2] != (out_h, out_w):
            buf = np.empty((out_h, out_w, 4), np.uint8)
        code = cv2.COLOR_RGB2BGRA if disp.ndim == 3 else cv2.COLOR_GRAY2BGRA
        cv2.cvtColor(disp, code, dst=buf)
        # Qt's RGB32 is 0xffRRGGBB per pixel: bytes B, G, R, 255 in memory (little-endian).
        img = QtGui.QImage(buf.data, out_w, out_h, 4 * out_w, QtGui.QImage.Format.Format_RGB32)
        img.setDevicePixelRatio(dpr)
        self._buffer, self._qimage, self.display = buf, img, disp
        self._origin = QtCore.QPointF(x0 / dpr, y0 / dpr)
        self.n_conversions += 1

    def _paint_scaled(self, p: QtGui.QPainter) -> None:
        """Fallback for rotated views: the whole frame, converted, drawn through the transform."""
        black, white, gamma = self._levels
        disp = to_display_uint8(self._frame, black, white, gamma)
        code = cv2.COLOR_RGB2BGRA if disp.ndim == 3 else cv2.COLOR_GRAY2BGRA
        buf = cv2.cvtColor(disp, code)
        h, w = disp.shape[:2]
        img = QtGui.QImage(buf.data, w, h, 4 * w, QtGui.QImage.Format.Format_RGB32)
        p.drawImage(self._rect, img)
