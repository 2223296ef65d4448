"""Which point labels to draw so that none overlaps another (no Qt: boxes in screen pixels).

At low zoom the labels of nearby points pile up (m03, m08, m14 and m26 of the demo at 39 %).
`declutter` keeps a label only where its box is clear of the labels already kept, and of
the reserved boxes (the selected point's label, which is always drawn); labels are taken in
point order, so the same labels stay as the frame changes a little.
"""

from __future__ import annotations

import numpy as np


def label_boxes(
    anchor: np.ndarray, size: np.ndarray, offset: tuple[float, float], ascent: float
) -> np.ndarray:
    """(n, 4) boxes ``x0, y0, x1, y1`` of texts drawn ``offset`` from ``anchor`` (screen px).

    ``size`` (n, 2) is each text's width and height; the text's baseline is at
    ``anchor + offset`` and its top ``ascent`` above that.
    """
    anchor = np.asarray(anchor, float).reshape(-1, 2)
    size = np.asarray(size, float).reshape(-1, 2)
    x0 = anchor[:, 0] + offset[0]
    y0 = anchor[:, 1] + offset[1] - ascent
    return np.column_stack([x0, y0, x0 + size[:, 0], y0 + size[:, 1]])


def declutter(
    boxes: np.ndarray, reserved: np.ndarray | None = None, gap: float = 1.0
) -> np.ndarray:
    """Bool mask of the boxes to keep: each kept box is clear of the kept and reserved ones.

    NaN boxes (points not shown) are not kept. O(n^2) in the number of labels (tens).
    """
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    kept = (
        []
        if reserved is None
        else [b for b in np.asarray(reserved, float).reshape(-1, 4) if np.isfinite(b).all()]
    )
    keep = np.zeros(len(boxes), bool)
    for i, b in enumerate(boxes):
        if not np.isfinite(b).all():
            continue
        clear = all(
            b[2] + gap <= k[0] or k[2] + gap <= b[0] or b[3] + gap <= k[1] or k[3] + gap <= b[1]
            for k in kept
        )
        if clear:
            keep[i] = True
            kept.append(b)
    return keep
