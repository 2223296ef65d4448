"""The calibration's input once detection is done: target points and their pixels.

A `TargetObservations` holds, for every camera and every instant (one
synchronized set of images, i.e. one pose of the target), the pixel
coordinates of every target point, NaN where the camera did not see it. It is
dense, ``(n_cameras, n_instants, n_points, 2)``: a 4-camera x 24-instant x
484-dot calibration is 93 k numbers, and a dense array makes every later step
(homographies, the bundle adjustment's normal equations, validation) a
vectorized numpy operation.

The target points are given in the target's own frame (mm). For a dot grid
or chessboard they lie on the plane z = 0 and carry (row, col) labels; for a
3D control object they are arbitrary and unlabelled.

This module only holds and checks data; it does not detect, read files or estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["TargetObservations", "grid_points"]


def grid_points(rows: int, cols: int, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (rows*cols, 3) mm and labels (rows*cols, 2) of a planar grid.

    Dot or corner (r, c) is at ``(c * pitch, r * pitch, 0)`` with flat index
    ``r * cols + c``, as `wingdigitizer.calibration.target.DotGrid`.
    """
    r = np.repeat(np.arange(rows), cols)
    c = np.tile(np.arange(cols), rows)
    pts = np.stack([c * pitch, r * pitch, np.zeros(rows * cols)], axis=1).astype(float)
    return pts, np.stack([r, c], axis=1)


@dataclass(frozen=True, eq=False)
class TargetObservations:
    """Pixels of a calibration target's points in every camera and instant.

    Parameters
    ----------
    camera_names : sequence of str, length n_cameras
    image_sizes : sequence of (int, int), length n_cameras
        (width, height) px of each camera's images.
    instant_names : sequence of str, length n_instants
    points : ndarray of shape (n_points, 3), mm
        Target points in the target frame.
    uv : ndarray of shape (n_cameras, n_instants, n_points, 2), px
        NaN where unseen. Pixel (0, 0) is the centre of the top-left pixel.
    grid_shape : (int, int), optional
        (rows, cols) when the target is a planar grid with ``points`` in
        row-major order (`grid_points`); enables the symmetry resolution.
    dot_diameter : float, optional
        Diameter (mm) of circular dots, for the perspective-bias estimate; None for corners.
    sources : dict, optional
        ``{(camera, instant): str}`` where each image came from (file names), for messages.
    """

    camera_names: tuple[str, ...]
    image_sizes: tuple[tuple[int, int], ...]
    instant_names: tuple[str, ...]
    points: np.ndarray
    uv: np.ndarray
    grid_shape: tuple[int, int] | None = None
    dot_diameter: float | None = None
    sources: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "camera_names", tuple(str(n) for n in self.camera_names))
        set_(self, "instant_names", tuple(str(n) for n in self.instant_names))
        sizes = tuple((int(w), int(h)) for w, h in self.image_sizes)
        set_(self, "image_sizes", sizes)
        pts = np.array(self.points, dtype=float)
        uv = np.array(self.uv, dtype=float)
        nc, ni = len(self.camera_names), len(self.instant_names)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
            raise InputError(f"target points must be finite, shape (n_points, 3); got {pts.shape}")
        if uv.shape != (nc, ni, len(pts), 2):
            raise InputError(
                f"uv must have shape (n_cameras={nc}, n_instants={ni}, n_points={len(pts)}, 2); "
                f"got {uv.shape}"
            )
        if len(sizes) != nc:
            raise InputError(f"need one image size per camera ({nc}), got {len(sizes)}")
        if len(set(self.camera_names)) != nc:
            raise InputError(f"camera names must be unique, got {list(self.camera_names)}")
        if len(set(self.instant_names)) != ni:
            raise InputError(f"instant names must be unique, got {list(self.instant_names)}")
        # A point is seen only if both coordinates are finite.
        uv[~np.isfinite(uv).all(-1)] = np.nan
        if self.grid_shape is not None:
            rows, cols = (int(v) for v in self.grid_shape)
            if rows * cols != len(pts):
                raise InputError(f"grid_shape {rows}x{cols} does not match {len(pts)} points")
            set_(self, "grid_shape", (rows, cols))
        pts.setflags(write=False)
        uv.setflags(write=False)
        set_(self, "points", pts)
        set_(self, "uv", uv)
        set_(self, "sources", dict(self.sources))

    # ---------------------------------------------------------------- shape
    @property
    def n_cameras(self) -> int:
        return len(self.camera_names)

    @property
    def n_instants(self) -> int:
        return len(self.instant_names)

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def seen(self) -> np.ndarray:
        """Bool (n_cameras, n_instants, n_points): point seen."""
        return np.isfinite(self.uv[..., 0])

    @property
    def n_seen(self) -> np.ndarray:
        """Int (n_cameras, n_instants): points seen per image."""
        return self.seen.sum(-1)

    @property
    def is_planar(self) -> bool:
        """True if the target points lie on z = 0 (a grid or chessboard)."""
        return bool(np.all(np.abs(self.points[:, 2]) <= 1e-12 * (1 + np.abs(self.points).max())))

    @property
    def labels(self) -> np.ndarray | None:
        """(row, col) of each point (n_points, 2) for grids, else None."""
        if self.grid_shape is None:
            return None
        rows, cols = self.grid_shape
        return np.stack([np.repeat(np.arange(rows), cols), np.tile(np.arange(cols), rows)], 1)

    def point_name(self, j: int) -> str:
        """'(r, c)' for grid points, '#j' otherwise."""
        lab = self.labels
        return f"({lab[j, 0]}, {lab[j, 1]})" if lab is not None else f"#{j}"

    def source(self, k: int, i: int) -> str:
        """Where the image of camera k at instant i came from (file name or camera/instant)."""
        return self.sources.get(
            (self.camera_names[k], self.instant_names[i]),
            f"{self.camera_names[k]}/{self.instant_names[i]}",
        )

    # ------------------------------------------------------------- editing
    def with_uv(self, uv: np.ndarray) -> TargetObservations:
        """A copy with other pixel coordinates (same shape)."""
        return replace(self, uv=uv)

    def select_instants(self, idx: Sequence[int] | np.ndarray) -> TargetObservations:
        """A copy with only the instants ``idx`` (in that order)."""
        idx = np.asarray(idx, dtype=int).reshape(-1)
        return replace(
            self,
            instant_names=tuple(self.instant_names[i] for i in idx),
            uv=self.uv[:, idx],
        )

    def drop(self, mask: np.ndarray) -> TargetObservations:
        """A copy with the observations where ``mask`` (n_cameras, n_instants[, n_points]) is
        True set to unseen."""
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim == 2:
            mask = np.broadcast_to(mask[..., None], self.uv.shape[:3])
        uv = self.uv.copy()
        uv[mask] = np.nan
        return self.with_uv(uv)
