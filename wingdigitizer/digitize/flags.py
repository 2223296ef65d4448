"""Reprojection-error (RPE) flags: the outlier queue a person works through.

The paper (section 3.2.2) treats any point with an RPE above 4 px as a
probable error of data association and has a person examine each one. Here
an *outlier* is one observation (camera, frame, point) whose RPE exceeds the
threshold and that nobody has accepted yet, or one a tracker placed with review
state FLAGGED (a poor match score or a high RPE when it was tracked, see
`wingdigitizer.tracking`); the queue lists them together, worst first.

This module only ranks; it does not reconstruct (the session does, and
passes its cached RPE) and does not decide what to do with an outlier.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wingdigitizer.digitize.observations import Review

#: Default RPE threshold, px (paper section 3.2.2: about the diameter of the marked spots).
DEFAULT_RPE_THRESHOLD_PX = 4.0


class Outlier(NamedTuple):
    """One flagged observation."""

    frame: int
    point: int
    camera: int
    rpe: float  #: px (NaN if not reconstructed)
    reason: str = "rpe"  #: "rpe" (RPE above the threshold) or "tracking" (flagged by a tracker)
    #: True: ``rpe`` is the leave-one-camera-out residual (the distance from the click to the
    #: projection of the point triangulated from the *other* cameras, `digitize.blame`), not
    #: the all-camera RPE, which the mis-click itself makes smaller.
    others: bool = False


def flag_mask(rpe: np.ndarray, review: np.ndarray, threshold: float) -> np.ndarray:
    """The flag rule, in one place: RPE strictly above ``threshold`` and not accepted.

    ``rpe`` (px, NaN: no RPE) and ``review`` (`Review` codes) broadcast together; NaN is
    never flagged. Returns a bool array of their broadcast shape.

    Examples
    --------
    >>> flag_mask(np.array([5.0, 5.0, 1.0, np.nan]), np.array([0, Review.ACCEPTED, 0, 0]), 4.0)
    array([ True, False, False, False])
    """
    with np.errstate(invalid="ignore"):
        return (np.asarray(rpe) > threshold) & (np.asarray(review) != Review.ACCEPTED)


def outlier_queue(
    rpe: np.ndarray,
    review: np.ndarray,
    threshold: float,
    frames: np.ndarray | None = None,
    others: np.ndarray | None = None,
) -> list[Outlier]:
    """Observations with RPE above ``threshold`` that are not accepted, worst first.

    Parameters
    ----------
    rpe : ndarray of shape (n_cameras, n_frames, n_points), px
        NaN where there is no observation or no reconstruction.
    review : ndarray of shape (n_cameras, n_frames, n_points), uint8 `Review` codes
    threshold : float, px
        Strictly greater RPE is flagged.
    frames : ndarray of shape (n_frames,), bool, optional
        Only consider these frames (e.g. the ones with an up-to-date reconstruction).
    others : ndarray of rpe's shape, bool, optional
        Where ``rpe`` holds a leave-one-camera-out residual (`Outlier.others`).

    Returns
    -------
    list of Outlier
        Sorted by decreasing RPE; ties by frame, point, camera. Observations a
        tracker flagged (review FLAGGED) are listed whatever their RPE (and in
        every frame, reconstructed or not), with reason "tracking" unless their
        RPE is above the threshold too; they rank as if their RPE were the
        threshold, i.e. after the RPE outliers.
    """
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"the RPE threshold must be a non-negative number of px, got {threshold}")
    mask = flag_mask(rpe, review, threshold)
    if frames is not None:
        mask &= np.asarray(frames, bool)[None, :, None]
    tracked = review == Review.FLAGGED
    c, f, p = np.nonzero(mask | tracked)
    vals = rpe[c, f, p]
    by_rpe = mask[c, f, p]
    key = np.where(by_rpe, vals, np.fmax(np.nan_to_num(vals, nan=threshold), threshold))
    order = np.lexsort((c, p, f, -key))
    loo = np.zeros(len(c), bool) if others is None else np.asarray(others, bool)[c, f, p]
    return [
        Outlier(
            int(f[i]),
            int(p[i]),
            int(c[i]),
            float(vals[i]),
            "rpe" if by_rpe[i] else "tracking",
            bool(loo[i]),
        )
        for i in order
    ]
