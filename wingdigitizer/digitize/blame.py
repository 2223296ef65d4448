"""Which camera is wrong: leave-one-camera-out residuals for the outlier queue.

A mis-click in one camera pulls the least-squares 3D point towards it, so the
all-camera reprojection error (RPE) is spread over every camera that sees the
point: 15 px off in cam2 shows as 12 px in cam2 and 5-10 px in the others,
and a 4 px gate flags cameras whose clicks were right. For a point seen by
three or more cameras each observation is therefore also tested against the
reconstruction from the *other* cameras:

- ``loo[c]``: distance (px) from camera c's observation to the projection of
  the point triangulated without camera c;
- camera c *explains* the outlier when ``loo[c]`` exceeds the threshold while
  every other camera fits the reconstruction without c within the threshold.

With three or more cameras the gate thus applies to the leave-one-out residual,
which is the click's own error: a 5 px mis-click that the all-camera fit spreads
to 3.8 px in its camera is still caught.

One explaining camera is blamed (where several do, the one whose removal leaves
the others fitting clearly best): only it is flagged, with ``loo[c]``
as its residual, and its re-placing guide is the projection from the others.
Where no single camera explains it (two cameras only, two wrong clicks, or an
error along the epipolar line of a three-camera point), every camera above
the threshold in the all-camera reconstruction is flagged, as the paper's
4 px gate does (Walker et al. 2009, section 3.2.2), with the all-camera
reprojection as the guide.

Pure functions of a rig and observations; the session calls them (and caches
nothing here), the GUI and the tracker read the session.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wingdigitizer.geometry.rig import CameraRig

__all__ = ["Blame", "blame"]


class Blame(NamedTuple):
    """Flags for a set of points, each array camera-major.

    Attributes
    ----------
    flagged : ndarray of shape (n_cameras, n_points), bool
        Observations above the threshold after blame (acceptance not considered here).
    residual : ndarray of shape (n_cameras, n_points), px
        The residual that ranks a flagged observation: the leave-one-out residual of a
        blamed camera, else the all-camera RPE; NaN where there is no observation.
    guide : ndarray of shape (n_cameras, n_points, 2), px
        Where the point belongs in each camera: the projection of the reconstruction
        from the other cameras for a blamed camera, else of the all-camera one.
    blamed : ndarray of shape (n_points,), int
        The camera blamed for the point's outlier, -1 where none (no outlier, or no
        single camera explains it).
    """

    flagged: np.ndarray
    residual: np.ndarray
    guide: np.ndarray
    blamed: np.ndarray


def blame(
    rig: CameraRig,
    uv: np.ndarray,
    threshold: float,
    *,
    X: np.ndarray | None = None,
    rpe: np.ndarray | None = None,
) -> Blame:
    """Attribute RPE outliers to cameras by leave-one-camera-out reconstruction.

    Parameters
    ----------
    rig : CameraRig
    uv : ndarray of shape (n_cameras, n_points, 2), px, NaN where unseen
    threshold : float, px
        The RPE gate (strictly greater is an outlier).
    X, rpe : ndarray, optional
        The all-camera reconstruction ``(n_points, 3)`` and its RPE ``(n_cameras,
        n_points)`` if the caller has them (e.g. the session's cache); computed if not.

    Returns
    -------
    Blame
    """
    uv = np.asarray(uv, float)
    nc, n = uv.shape[:2]
    if X is None or rpe is None:
        X, rpe = rig.triangulate(uv)
    X = np.asarray(X, float)
    rpe = np.asarray(rpe, float)
    seen = np.isfinite(uv[..., 0]) & np.isfinite(uv[..., 1])
    with np.errstate(invalid="ignore"):
        over = rpe > threshold
    flagged = over & seen
    residual = np.where(seen, rpe, np.nan)
    guide = np.full((nc, n, 2), np.nan)
    ok = np.all(np.isfinite(X), axis=1)
    if ok.any():
        guide[:, ok] = rig.project(X[ok])
    blamed = np.full(n, -1, dtype=np.int64)
    # Candidates: 3+ cameras and an all-camera RPE above half the gate. The fit spreads a
    # mis-click over the cameras (with 4 cameras about 80 % of it stays in the wrong one),
    # so a leave-one-out residual above the gate always shows as more than half of it.
    with np.errstate(invalid="ignore"):
        near = (rpe > 0.5 * threshold) & seen
    cand = np.flatnonzero((seen.sum(0) >= 3) & near.any(0))
    if cand.size == 0:
        return Blame(flagged, residual, guide, blamed)

    sub = uv[:, cand]
    loo = np.full((nc, cand.size), np.nan)  # camera c against the others' point
    loo_guide = np.full((nc, cand.size, 2), np.nan)
    others_fit = np.zeros((nc, cand.size), bool)  # the others fit without camera c
    others_worst = np.full((nc, cand.size), np.inf)  # their largest residual, px
    for c in range(nc):
        has_c = seen[c, cand]
        if not has_c.any():
            continue
        without = sub.copy()
        without[c] = np.nan
        Xc, rpe_c = rig.triangulate(without)
        good = has_c & np.all(np.isfinite(Xc), axis=1)
        if not good.any():
            continue
        proj = rig[c].project(Xc[good])
        loo_guide[c, good] = proj
        loo[c, good] = np.hypot(*(sub[c, good] - proj).T)
        worst = np.where(np.isfinite(rpe_c), rpe_c, 0.0).max(0)
        others_worst[c, good] = worst[good]
        others_fit[c] = good & (worst <= threshold)
    with np.errstate(invalid="ignore"):
        explains = others_fit & (loo > threshold)
    for j in np.flatnonzero(explains.any(0)):
        score = np.where(explains[:, j], others_worst[:, j], np.inf)
        c = int(np.argmin(score))
        if explains[:, j].sum() > 1:
            # Several single removals leave the rest within the gate (a camera close to the
            # wrong one shares its error): blame the removal after which the rest fit best,
            # if it fits clearly better (half the largest residual of the next best).
            if not score[c] < 0.5 * np.sort(score)[1]:
                continue
        p = cand[j]
        blamed[p] = c
        flagged[:, p] = False
        flagged[c, p] = True
        residual[c, p] = loo[c, j]
        guide[c, p] = loo_guide[c, j]
    return Blame(flagged, residual, guide, blamed)
