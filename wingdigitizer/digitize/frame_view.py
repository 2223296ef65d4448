"""What each camera view shows for one frame and selection: a Qt-free view model.

`frame_view` answers, for the current frame, selected point and a drag in progress,
everything the camera views and the info panel draw: the observations, the selected
point, the reprojection guides (where the other cameras put the point), the epipolar
curves, the RPE flags and the 3D numbers of the selected point. It returns frozen
dataclasses (`FrameView`, one `FrameOverlay` per camera, `PointInfo`), so the GUI
only renders them and a tracker or a test can call the same function.

What it does not do: draw, decide colours or names of widgets, or edit the session.
The flags are `wingdigitizer.digitize.blame`'s (the RPE gate with leave-one-camera-out
blame, accepted observations left out); the 3D comes from the
session's cached reconstruction (`Session.reconstruct_frame`) or, while a point is
dragged, from a fresh triangulation of the dragged position.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wingdigitizer.digitize.blame import blame
from wingdigitizer.digitize.observations import Review
from wingdigitizer.digitize.results import FrameResult

#: A drag in progress: (camera, x, y), px.
Drag = tuple[int, float, float]
EpipolarFn = Callable[[int, np.ndarray, int], np.ndarray]


@dataclass(frozen=True)
class FrameOverlay:
    """What one camera view draws over its frame.

    Attributes
    ----------
    camera : int
    xy : ndarray of shape (n_points, 2), px, NaN where unseen (a drag applied)
    selected : int
        The selected point (-1: none); drawn as the ring marker, not among ``xy``.
    selected_xy : ndarray of shape (2,) or None
        The selected point's observation here (NaN if not placed), None without a selection.
    flagged : ndarray of shape (n_points,), bool
        RPE above the threshold after blame, and not accepted (`wingdigitizer.digitize.blame`).
    guide : ndarray of shape (2,) or None
        Reprojection of the selected point's 3D position into this camera, px.
    curves : tuple of (int, ndarray of shape (k, 2))
        Epipolar curves: (camera that sees the point, polyline in this view's pixels).
    """

    camera: int
    xy: np.ndarray
    selected: int
    selected_xy: np.ndarray | None
    flagged: np.ndarray
    guide: np.ndarray | None
    curves: tuple[tuple[int, np.ndarray], ...]

    @property
    def flag_xy(self) -> np.ndarray:
        """(k, 2) positions of the flagged observations, px."""
        return self.xy[self.flagged]

    @property
    def selected_flagged(self) -> bool:
        return bool(self.selected >= 0 and self.flagged[self.selected])


@dataclass(frozen=True)
class PointInfo:
    """The numbers of the selected point at one frame (the info panel's content).

    ``X`` (3,) mm or None; ``error_mm`` RMS 3D error estimate (NaN: none); ``xy``
    (n_cameras, 2) px; ``rpe`` (n_cameras,) px, the reprojection error of the point
    triangulated with all cameras; ``provenance``/``review`` (n_cameras,) codes; ``flagged``
    (n_cameras,) bool; ``rpe_others`` (n_cameras,) px, the distance from each observation to
    the projection of the point triangulated from the *other* cameras (leave-one-camera-out,
    the residual the outlier queue ranks a blamed camera by; NaN with fewer than 3 cameras).
    """

    name: str
    group: str
    X: np.ndarray | None
    error_mm: float
    n_views: int
    camera_names: tuple[str, ...]
    xy: np.ndarray
    rpe: np.ndarray
    provenance: np.ndarray
    review: np.ndarray
    flagged: np.ndarray
    threshold: float
    calibrated: bool
    rpe_others: np.ndarray | None = None


def leave_one_out(rig, uv: np.ndarray) -> np.ndarray:
    """(n_cameras,) px: each observation of one point ``uv`` (n_cameras, 2) against the
    projection of the point triangulated without it (NaN where fewer than 2 others)."""
    uv = np.asarray(uv, float)
    out = np.full(len(uv), np.nan)
    seen = np.isfinite(uv).all(1)
    if rig is None or seen.sum() < 3:
        return out
    for c in np.flatnonzero(seen):
        others = uv.copy()
        others[c] = np.nan
        X, _ = rig.triangulate(others[:, None])
        if np.isfinite(X[0]).all():
            out[c] = float(np.hypot(*(uv[c] - rig[c].project(X[:1])[0])))
    return out


@dataclass(frozen=True)
class FrameView:
    """The whole view model of one frame: one overlay per camera, the selected point's info.

    ``result`` is the session's `FrameResult` for the frame (None without calibration or
    points); ``frame_X`` (n_points, 3) mm is its 3D with the dragged point's position
    substituted (None without a result).
    """

    frame: int
    point: int
    dragging: bool
    overlays: tuple[FrameOverlay, ...]
    info: PointInfo | None
    result: FrameResult | None
    frame_X: np.ndarray | None

    @property
    def max_rpe(self) -> np.ndarray | None:
        """(n_points,) the largest RPE of each point over the cameras, px (NaN: none)."""
        res = self.result
        if res is None:
            return None
        rpe = res.rpe
        with np.errstate(invalid="ignore"):
            return np.where(
                np.isfinite(rpe).any(0),
                np.nanmax(np.where(np.isfinite(rpe), rpe, -np.inf), axis=0),
                np.nan,
            )


class EpipolarCache:
    """A bounded LRU of epipolar curves of one rig (`CameraRig.epipolar_curve` is ~ms).

    Call `clear` when the rig changes. Keys round the image position to 1e-4 px.
    """

    def __init__(self, size: int = 256) -> None:
        self.size = int(size)
        self._curves: OrderedDict = OrderedDict()

    def clear(self) -> None:
        self._curves.clear()

    def curve(self, rig, i: int, uv: np.ndarray, j: int) -> np.ndarray:
        key = (id(rig), i, j, round(float(uv[0]), 4), round(float(uv[1]), 4))
        curve = self._curves.get(key)
        if curve is None:
            curve = rig.epipolar_curve(i, uv, j)
            self._curves[key] = curve
            if len(self._curves) > self.size:
                self._curves.popitem(last=False)
        else:
            self._curves.move_to_end(key)
        return curve


def frame_view(
    session,
    frame: int,
    point: int,
    *,
    drag: Drag | None = None,
    curves: bool = True,
    epipolar_all: bool = False,
    epipolar: EpipolarCache | None = None,
) -> FrameView:
    """The view model of ``frame`` with ``point`` selected (-1: none).

    Parameters
    ----------
    session : Session
    frame, point : int
    drag : (camera, x, y), optional
        The selected point being dragged in ``camera`` to (x, y) px: its 3D, guides and
        curves follow the dragged position (the session is not changed).
    curves : bool
        Compute epipolar curves (the GUI skips them during playback).
    epipolar_all : bool
        Curves in every view that has the point, not only where it is still to be placed
        and from the dragged camera.
    epipolar : EpipolarCache, optional
        Curve cache to use (a new one otherwise).

    Examples
    --------
    >>> from wingdigitizer.digitize import Session
    >>> from wingdigitizer.synthetic import locust_rig
    >>> rig = locust_rig()
    >>> s = Session.from_rig(rig, 3)
    >>> s.add_point("tip")
    0
    >>> uv = rig.project(np.array([0.0, 0.0, 0.0]))
    >>> for c in range(2):
    ...     s.place(0, c, 1, uv[c])
    >>> v = frame_view(s, 1, 0)
    >>> bool(np.allclose(v.overlays[2].guide, uv[2], atol=1e-6)), v.info.n_views
    (True, 2)
    """
    s = session
    rig = s.rig
    xy = s.frame_xy(frame)  # a copy: the drag is applied to it
    p = int(point) if 0 <= point < s.n_points else -1
    res = s.reconstruct_frame(frame) if rig is not None and s.n_points else None
    X_sel = None
    err = math.nan
    rpe_sel = np.full(s.n_cameras, np.nan)
    if drag is not None and p >= 0:
        c, x, y = drag
        xy[c, p] = (x, y)
        if rig is not None:
            rec = rig.reconstruct(xy[:, [p]], sigma=s.sigma_px)
            X_sel, err, rpe_sel = rec.X[0], float(rec.error_mm[0]), rec.rpe[:, 0]
    elif res is not None and p >= 0:
        X_sel, err, rpe_sel = res.X[p], float(res.error_mm[p]), res.rpe[:, p]
    review = s.review[:, frame, :]
    thr = s.rpe_threshold_px
    # Flags after leave-one-camera-out blame: a mis-click flags its own camera only, and
    # its guide is where the other cameras put the point (`wingdigitizer.digitize.blame`).
    flagged = np.zeros((s.n_cameras, s.n_points), bool)
    guide = None
    if res is not None:
        b = blame(rig, xy, thr, X=res.X, rpe=res.rpe)
        flagged = b.flagged.copy()
        if p >= 0:
            if drag is not None:
                bp = blame(rig, xy[:, [p]], thr)
                flagged[:, p] = bp.flagged[:, 0]
                guide = bp.guide[:, 0]
            else:
                guide = b.guide[:, p]
        flagged &= review != Review.ACCEPTED
    if guide is not None and not np.isfinite(guide).any():
        guide = None
    sel = xy[:, p] if p >= 0 else None
    dragged = drag[0] if drag is not None else -1
    cache = epipolar if epipolar is not None else EpipolarCache()
    overlays = []
    for c in range(s.n_cameras):
        cv = []
        if rig is not None and sel is not None and curves:
            # Curves help where the point is still to be placed, and follow a drag
            # everywhere; in views that have it, the guide and its residual say more.
            todo = not np.all(np.isfinite(sel[c]))
            for j in range(s.n_cameras):
                if (
                    j != c
                    and np.all(np.isfinite(sel[j]))
                    and (todo or j == dragged or epipolar_all)
                ):
                    cv.append((j, cache.curve(rig, j, sel[j], c)))
        overlays.append(
            FrameOverlay(
                camera=c,
                xy=xy[c],
                selected=p,
                selected_xy=None if sel is None else sel[c],
                flagged=flagged[c],
                guide=None if guide is None else np.asarray(guide[c]),
                curves=tuple(cv),
            )
        )
    info = None
    if p >= 0:
        info = PointInfo(
            name=s.point_names[p],
            group=s.point_groups[p],
            X=X_sel,
            error_mm=err,
            n_views=int(np.isfinite(xy[:, p, 0]).sum()),
            camera_names=tuple(s.camera_names),
            xy=xy[:, p].copy(),
            rpe=rpe_sel,
            provenance=s.provenance[:, frame, p].copy(),
            review=review[:, p].copy(),
            flagged=flagged[:, p].copy(),
            threshold=thr,
            calibrated=rig is not None,
            rpe_others=leave_one_out(rig, xy[:, p]),
        )
    frame_X = None
    if res is not None:
        frame_X = res.X.copy()
        if X_sel is not None and p >= 0:
            frame_X[p] = X_sel
    return FrameView(frame, p, drag is not None, tuple(overlays), info, res, frame_X)
