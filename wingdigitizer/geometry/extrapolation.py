"""Where a moving point will be next: polynomial extrapolation of its last positions.

The predictor of the frame-to-frame tracker (`wingdigitizer.tracking.predictive`) and of the
digitizing window's motion hint (`wingdigitizer.digitize.motion_hint`), kept here, below both,
so that neither layer borrows from the other. Pure numpy; it knows nothing of cameras.
"""

from __future__ import annotations

import numpy as np

__all__ = ["extrapolate"]


def extrapolate(hist: list, f: int, dim: int = 3) -> np.ndarray:
    """Extrapolate entries (f_i, value_i) to frame f: constant acceleration through the last
    three (a wingbeat is a near-sinusoid: at 30-60 frames per beat the acceleration changes
    the position by several px per frame, its change by a fraction of one), constant
    velocity through two, the last value alone.

    Parameters
    ----------
    hist : list of (frame, ndarray of shape (dim,)), the last 0 to 3 known positions
    f : the frame to extrapolate to
    dim : size of a position (3: mm in object space, 2: px in an image)

    Returns
    -------
    ndarray of shape (dim,): the extrapolated position, NaN where ``hist`` is empty.

    Examples
    --------
    >>> extrapolate([(0, np.array([0.0])), (1, np.array([1.0])), (2, np.array([4.0]))], 3, dim=1)
    array([9.])
    """
    if not hist:
        return np.full(dim, np.nan)
    fs = np.array([h[0] for h in hist], float)
    xs = np.stack([h[1] for h in hist])
    if len(hist) == 1 or np.unique(fs).size < len(fs):
        return xs[-1].copy()
    # Lagrange interpolation through the (2 or 3) entries, evaluated at f.
    out = np.zeros(xs.shape[1])
    for i in range(len(fs)):
        w = 1.0
        for j in range(len(fs)):
            if j != i:
                w *= (f - fs[j]) / (fs[i] - fs[j])
        out += w * xs[i]
    return out
