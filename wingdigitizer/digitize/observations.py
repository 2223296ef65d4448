"""Dense storage of 2D observations with provenance and review state.

`ObservationStore` holds three parallel arrays indexed
``[camera, frame, point]``:

- ``xy`` float64 ``(n_cameras, n_frames, n_points, 2)``, pixels in the
  package convention (``(0, 0)`` = centre of the top-left pixel, y down);
  NaN where the camera has no observation of the point in that frame;
- ``provenance`` uint8 ``(n_cameras, n_frames, n_points)``, a `Provenance`
  code (``NONE`` exactly where ``xy`` is NaN);
- ``review`` uint8 ``(n_cameras, n_frames, n_points)``, a `Review` code.

Frames are *synchronized* frames (the row of the DLTdv xypts file); camera
``c`` shows video frame ``frame + offset[c]`` (see `Session.frame_offsets`).

This module deliberately does not do undo, events or validation of user
indices: it is the raw storage under `wingdigitizer.digitize.session.Session`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from wingdigitizer.errors import InputError


class Provenance(IntEnum):
    """Where an observation came from (stored as uint8; values are part of the file format)."""

    NONE = 0  #: no observation
    MANUAL = 1  #: clicked by a person
    TRACKED = 2  #: found by an automatic tracker (template matching etc.)
    IMPORTED = 3  #: read from another program's file (e.g. DLTdv8 xypts)
    EPIPOLAR = 4  #: placed on an epipolar line (paper section 2.6)
    PREDICTED = 5  #: reprojected from a 3D prediction (paper section 2.5)
    INTERPOLATED = 6  #: interpolated in time between other observations

    @classmethod
    def parse(cls, value: object) -> Provenance:
        """Accept a `Provenance`, its integer code or its name (any case)."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                names = ", ".join(m.name.lower() for m in cls)
                raise InputError(f"unknown provenance {value!r}; use one of {names}") from None
        try:
            return cls(int(value))  # type: ignore[call-overload]
        except (TypeError, ValueError):
            raise InputError(f"unknown provenance code {value!r}") from None


class Review(IntEnum):
    """Review state of an observation (stored as uint8; values are part of the file format)."""

    UNREVIEWED = 0  #: nobody has looked at it since it was placed
    ACCEPTED = 1  #: a person confirmed it (e.g. from the RPE outlier queue)
    FLAGGED = 2  #: a tracker placed it but doubts it (poor match or RPE): in the outlier queue

    @classmethod
    def parse(cls, value: object) -> Review:
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                names = ", ".join(m.name.lower() for m in cls)
                raise InputError(f"unknown review state {value!r}; use one of {names}") from None
        try:
            return cls(int(value))  # type: ignore[call-overload]
        except (TypeError, ValueError):
            raise InputError(f"unknown review state code {value!r}") from None


def code_table(enum: type[IntEnum]) -> dict[str, int]:
    """``{name: code}`` of an enum (written into files so they describe themselves)."""
    return {m.name.lower(): int(m.value) for m in enum}


@dataclass
class Patch:
    """Values of some observations, at parallel index arrays (one entry per observation).

    Attributes
    ----------
    cameras, frames, points : ndarray of shape (n,), int
    xy : ndarray of shape (n, 2), px (NaN = absent)
    provenance : ndarray of shape (n,), uint8
    review : ndarray of shape (n,), uint8
    """

    cameras: np.ndarray
    frames: np.ndarray
    points: np.ndarray
    xy: np.ndarray
    provenance: np.ndarray
    review: np.ndarray

    def __len__(self) -> int:
        return len(self.cameras)


class ObservationStore:
    """The three observation arrays; see the module docstring for shapes and codes.

    Parameters
    ----------
    n_cameras, n_frames, n_points : int
    """

    def __init__(self, n_cameras: int, n_frames: int, n_points: int = 0) -> None:
        if n_cameras < 1:
            raise InputError(f"a session needs at least one camera, got {n_cameras}")
        if n_frames < 1:
            raise InputError(f"a session needs at least one frame, got {n_frames}")
        shape = (int(n_cameras), int(n_frames), int(n_points))
        self.xy = np.full((*shape, 2), np.nan)
        self.provenance = np.zeros(shape, np.uint8)
        self.review = np.zeros(shape, np.uint8)

    @classmethod
    def from_arrays(
        cls, xy: np.ndarray, provenance: np.ndarray | None = None, review: np.ndarray | None = None
    ) -> ObservationStore:
        """Build from arrays (copied). Missing provenance -> IMPORTED where xy is finite."""
        xy = np.array(xy, dtype=np.float64)
        if xy.ndim != 4 or xy.shape[-1] != 2:
            raise InputError(
                f"xy must have shape (n_cameras, n_frames, n_points, 2); got {xy.shape}"
            )
        store = cls(xy.shape[0], xy.shape[1], xy.shape[2])
        present = np.isfinite(xy).all(-1)
        store.xy[present] = xy[present]
        if provenance is None:
            store.provenance[present] = Provenance.IMPORTED
        else:
            prov = np.asarray(provenance)
            if prov.shape != present.shape:
                raise InputError(f"provenance has shape {prov.shape}, expected {present.shape}")
            store.provenance[...] = np.where(present, prov, Provenance.NONE)
            # present but coded NONE: call it imported rather than lose it
            store.provenance[present & (store.provenance == Provenance.NONE)] = Provenance.IMPORTED
        if review is not None:
            rev = np.asarray(review)
            if rev.shape != present.shape:
                raise InputError(f"review has shape {rev.shape}, expected {present.shape}")
            store.review[...] = np.where(present, rev, Review.UNREVIEWED)
        return store

    # ---------------------------------------------------------------- shape
    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_cameras, n_frames, n_points)."""
        return self.provenance.shape

    @property
    def n_cameras(self) -> int:
        return self.provenance.shape[0]

    @property
    def n_frames(self) -> int:
        return self.provenance.shape[1]

    @property
    def n_points(self) -> int:
        return self.provenance.shape[2]

    def present(self) -> np.ndarray:
        """Bool (n_cameras, n_frames, n_points): where there is an observation."""
        return self.provenance != Provenance.NONE

    # ------------------------------------------------------------- columns
    def insert_point(self, index: int, xy=None, provenance=None, review=None) -> None:
        """Insert a point column at ``index``: empty, or given (n_cam, n_frames[, 2]) slices."""
        nc, nf, _ = self.shape
        col_xy = np.full((nc, nf, 2), np.nan) if xy is None else np.asarray(xy, float)
        col_p = np.zeros((nc, nf), np.uint8) if provenance is None else np.asarray(provenance)
        col_r = np.zeros((nc, nf), np.uint8) if review is None else np.asarray(review)
        self.xy = np.insert(self.xy, index, col_xy, axis=2)
        self.provenance = np.insert(self.provenance, index, col_p.astype(np.uint8), axis=2)
        self.review = np.insert(self.review, index, col_r.astype(np.uint8), axis=2)

    def delete_point(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Remove a point column; returns its (xy, provenance, review) slices (copies)."""
        saved = (
            self.xy[:, :, index].copy(),
            self.provenance[:, :, index].copy(),
            self.review[:, :, index].copy(),
        )
        self.xy = np.delete(self.xy, index, axis=2)
        self.provenance = np.delete(self.provenance, index, axis=2)
        self.review = np.delete(self.review, index, axis=2)
        return saved

    def permute_points(self, order: np.ndarray) -> None:
        """Reorder point columns: new column i is old column ``order[i]``."""
        self.xy = self.xy[:, :, order]
        self.provenance = self.provenance[:, :, order]
        self.review = self.review[:, :, order]

    # ------------------------------------------------------------- patches
    def get(self, cameras: np.ndarray, frames: np.ndarray, points: np.ndarray) -> Patch:
        """Copy the values at parallel index arrays."""
        return Patch(
            cameras=np.asarray(cameras, np.intp).copy(),
            frames=np.asarray(frames, np.intp).copy(),
            points=np.asarray(points, np.intp).copy(),
            xy=self.xy[cameras, frames, points].copy(),
            provenance=self.provenance[cameras, frames, points].copy(),
            review=self.review[cameras, frames, points].copy(),
        )

    def apply(self, patch: Patch) -> None:
        """Write a patch (indices must be unique)."""
        c, f, p = patch.cameras, patch.frames, patch.points
        self.xy[c, f, p] = patch.xy
        self.provenance[c, f, p] = patch.provenance
        self.review[c, f, p] = patch.review

    def copy(self) -> ObservationStore:
        out = ObservationStore.__new__(ObservationStore)
        out.xy = self.xy.copy()
        out.provenance = self.provenance.copy()
        out.review = self.review.copy()
        return out
