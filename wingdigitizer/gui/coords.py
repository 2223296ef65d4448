"""The one place that knows how pyqtgraph's image coordinates relate to ours.

Our convention (``docs/architecture.md``): pixel (0, 0) is the *centre* of the
top-left pixel, x to the right, y down, so a W x H image spans
x in [-0.5, W - 0.5].

pyqtgraph's `ImageItem` (with ``imageAxisOrder='row-major'``) draws pixel
column i over [i, i + 1) in *item* coordinates, so the centre of column i is at
item x = i + 0.5. Hence ``pixel = item - 0.5``.

Every camera view places its `ImageItem` at ``IMAGE_ITEM_OFFSET`` in the view
box, which makes the view box's coordinates *equal* to our pixel coordinates:
overlays (markers, epipolar curves, reprojections) are drawn with model pixels
as they are, and a mouse position mapped into the view is a model pixel with no
further arithmetic. The functions below state that relation once, for the image
item and for tests.
"""

from __future__ import annotations

#: Where each view puts its ImageItem: item (0, 0), the top-left corner of the
#: top-left pixel, sits at view (-0.5, -0.5).
IMAGE_ITEM_OFFSET = (-0.5, -0.5)


def item_to_pixel(x_item: float, y_item: float) -> tuple[float, float]:
    """ImageItem coordinates -> our pixel coordinates (centre of top-left pixel = (0, 0))."""
    return x_item - 0.5, y_item - 0.5


def pixel_to_item(x: float, y: float) -> tuple[float, float]:
    """Our pixel coordinates -> ImageItem coordinates."""
    return x + 0.5, y + 0.5


def image_rect(width: int, height: int) -> tuple[float, float, float, float]:
    """(x, y, w, h) of a W x H image in view (= our pixel) coordinates."""
    return IMAGE_ITEM_OFFSET[0], IMAGE_ITEM_OFFSET[1], float(width), float(height)
