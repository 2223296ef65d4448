"""Where the selected point was in the previous frame, and where it should be now.

After auto-advance to the next frame the point is still to be placed; showing where it was
in the frame before and where its motion predicts it now makes the next click quick (the
tracker's predictor, `wingdigitizer.geometry.extrapolation`, without the image matching).

- ``previous``: the point's observation in each camera at ``frame - direction``;
- ``predicted``: from its 3D motion where it has 3D in the frames before (the last one to
  three 3D positions extrapolated with constant velocity or acceleration, then projected
  into each camera), else from its 2D motion in that camera (the same extrapolation of the
  observations). Only cameras where the point is not yet placed at ``frame`` get a hint.

Pure functions of the session; no Qt.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wingdigitizer.geometry.extrapolation import extrapolate as _extrapolate  # as the tracker does

__all__ = ["MotionHint", "motion_hint"]

#: Frames of history used for the prediction (three: constant acceleration).
HISTORY = 3


class MotionHint(NamedTuple):
    """Per camera, px, NaN where there is no hint.

    Attributes
    ----------
    previous : ndarray of shape (n_cameras, 2)
        The observation at the previous frame (``frame - direction``).
    predicted : ndarray of shape (n_cameras, 2)
        The predicted position at ``frame``.
    from_3d : ndarray of shape (n_cameras,), bool
        True where the prediction comes from the 3D motion (else from the 2D motion).
    """

    previous: np.ndarray
    predicted: np.ndarray
    from_3d: np.ndarray


def motion_hint(session, point: int, frame: int, direction: int = 1) -> MotionHint | None:
    """The hint for placing ``point`` at ``frame`` after coming from ``frame - direction``.

    None when there is nothing to show: no point, the previous frame outside the
    recording, or the point placed (or never seen before) in every camera.
    """
    s = session
    d = 1 if direction >= 0 else -1
    if not 0 <= point < s.n_points or not 0 <= frame < s.n_frames:
        return None
    prev = frame - d
    if not 0 <= prev < s.n_frames:
        return None
    todo = ~np.isfinite(s.xy[:, frame, point]).all(-1)  # (n_cameras,)
    if not todo.any():
        return None
    history = [f for f in (prev - k * d for k in range(HISTORY)) if 0 <= f < s.n_frames]
    uv_hist = s.xy[:, history, point]  # (n_cameras, k, 2)
    previous = np.where(todo[:, None], uv_hist[:, 0], np.nan)
    predicted = np.full((s.n_cameras, 2), np.nan)
    from_3d = np.zeros(s.n_cameras, bool)
    rig = s.rig
    if rig is not None:
        hist_X = []
        for f in reversed(history):  # oldest first, as the tracker keeps them
            X = s.reconstruct_frame(f).X[point]
            if np.isfinite(X).all():
                hist_X.append((f, X))
        # only from 3D positions up to the frame just before: an older one alone is stale
        if hist_X and hist_X[-1][0] == prev:
            Xp = _extrapolate(hist_X, frame)
            uv = rig.project(Xp)
            ok = todo & np.isfinite(uv).all(-1)
            predicted[ok] = uv[ok]
            from_3d[ok] = True
    for c in np.flatnonzero(todo & ~from_3d):
        h = [
            (f, uv_hist[c, k])
            for k, f in reversed(list(enumerate(history)))
            if np.isfinite(uv_hist[c, k]).all()
        ]
        if h and h[-1][0] == prev:
            predicted[c] = _extrapolate(h, frame, dim=2)
    if not (np.isfinite(previous).all(-1) | np.isfinite(predicted).all(-1)).any():
        return None
    return MotionHint(previous, predicted, from_3d)
