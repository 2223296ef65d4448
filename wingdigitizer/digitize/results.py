"""The session's reconstruction results: one frame's, all frames', and the versioned cache.

`ResultCache` holds per-frame 3D positions, 3D error estimates, RPEs and view counts, and
which frames are up to date; the `Session` invalidates frames as their observations change
and fills them from the rig. `FrameResult` and `Results` are the detached copies it hands
out. No reconstruction happens here (`Session.reconstruct_frame` / `reconstruct_all`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameResult:
    """The 3D reconstruction of one frame.

    Attributes
    ----------
    frame : int
    X : ndarray of shape (n_points, 3), mm; NaN where fewer than 2 cameras saw the point
    error_mm : ndarray of shape (n_points,), mm; RMS 3D error estimate (rig.reconstruct)
    rpe : ndarray of shape (n_cameras, n_points), px; reprojection error per observation
    n_views : ndarray of shape (n_points,), int; cameras that saw each point
    """

    frame: int
    X: np.ndarray
    error_mm: np.ndarray
    rpe: np.ndarray
    n_views: np.ndarray


@dataclass(frozen=True)
class Results:
    """3D reconstructions of all frames (copies of the session's cache).

    Attributes
    ----------
    X : ndarray of shape (n_frames, n_points, 3), mm
    error_mm : ndarray of shape (n_frames, n_points), mm
    rpe : ndarray of shape (n_cameras, n_frames, n_points), px
    n_views : ndarray of shape (n_frames, n_points), int
    up_to_date : ndarray of shape (n_frames,), bool
        False for frames edited since they were last reconstructed (their
        other arrays are NaN / 0).
    """

    X: np.ndarray
    error_mm: np.ndarray
    rpe: np.ndarray
    n_views: np.ndarray
    up_to_date: np.ndarray


class ResultCache:
    """Per-frame reconstruction arrays; invalid frames hold NaN."""

    def __init__(self, n_cameras: int, n_frames: int, n_points: int) -> None:
        self.X = np.full((n_frames, n_points, 3), np.nan)
        self.error_mm = np.full((n_frames, n_points), np.nan)
        self.rpe = np.full((n_cameras, n_frames, n_points), np.nan)
        self.n_views = np.zeros((n_frames, n_points), np.int32)
        self.valid = np.zeros(n_frames, bool)

    def invalidate(self, frames: np.ndarray | slice) -> None:
        self.valid[frames] = False
        self.X[frames] = np.nan
        self.error_mm[frames] = np.nan
        self.rpe[:, frames] = np.nan
        self.n_views[frames] = 0

    def insert_point(self, index: int) -> None:
        self.X = np.insert(self.X, index, np.nan, axis=1)
        self.error_mm = np.insert(self.error_mm, index, np.nan, axis=1)
        self.rpe = np.insert(self.rpe, index, np.nan, axis=2)
        self.n_views = np.insert(self.n_views, index, 0, axis=1)

    def delete_point(self, index: int) -> None:
        self.X = np.delete(self.X, index, axis=1)
        self.error_mm = np.delete(self.error_mm, index, axis=1)
        self.rpe = np.delete(self.rpe, index, axis=2)
        self.n_views = np.delete(self.n_views, index, axis=1)

    def permute_points(self, order: np.ndarray) -> None:
        self.X = self.X[:, order]
        self.error_mm = self.error_mm[:, order]
        self.rpe = self.rpe[:, :, order]
        self.n_views = self.n_views[:, order]

    def results(self) -> Results:
        return Results(
            self.X.copy(),
            self.error_mm.copy(),
            self.rpe.copy(),
            self.n_views.copy(),
            self.valid.copy(),
        )
