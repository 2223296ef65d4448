"""The session's metadata: frame rate, frame offsets, sources, the rig, RPE threshold,
image noise and the GUI's view state.

`SessionMeta` is a part of `Session` (a base class, for the file's size): every setter
checks its input (`coerce`), changes the value under the session's lock, bumps the
revision and emits ``meta_changed(key)`` through `_set_meta`. The view state can also be
kept without editing the document (`remember_view_state`: browsing is not editing).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from wingdigitizer.digitize import coerce
from wingdigitizer.digitize.events import EventGroup
from wingdigitizer.digitize.signals import Signal
from wingdigitizer.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from wingdigitizer.digitize.results import ResultCache
    from wingdigitizer.geometry.rig import CameraRig

CameraKey = int | str


class MetaKey(StrEnum):
    """The metadata fields, as ``meta_changed(key)`` names them (a key equals its string)."""

    FPS = "fps"
    FRAME_OFFSETS = "frame_offsets"
    SOURCES = "sources"
    CALIBRATION = "calibration"
    VIEW_STATE = "view_state"
    RPE_THRESHOLD = "rpe_threshold_px"
    SIGMA = "sigma_px"


class MetaEvents(EventGroup):
    """One event per metadata field, as napari's ``Dims`` gives each of its fields its own:
    ``session.meta_events.fps.connect(slot)``; ``slot()`` is called with no argument, right
    after ``meta_changed(key)`` (on the thread that made the change, outside the lock).
    ``meta_events[key]`` takes a `MetaKey` or its string."""

    fps: Signal
    frame_offsets: Signal
    sources: Signal
    calibration: Signal
    view_state: Signal
    rpe_threshold_px: Signal
    sigma_px: Signal

    def __init__(self) -> None:
        super().__init__(*(k.value for k in MetaKey), owner="meta")

    def __getitem__(self, key: str) -> Signal:
        return super().__getitem__(MetaKey(key).value)


class SessionMeta:
    """Metadata properties of `Session` (see the module docstring)."""

    if TYPE_CHECKING:  # the state and helpers `Session` defines, which these properties use
        import threading

        lock: threading.RLock
        meta_changed: Signal
        meta_events: MetaEvents
        missing_sources: list[tuple[int, str]]
        _fps: float | None
        _offsets: np.ndarray
        _sources: list[str | None]
        _rpe_threshold: float
        _revision: int
        _view_state: dict[str, Any]
        _sigma: float | None
        _structure_version: int
        _cache: ResultCache

        @property
        def n_cameras(self) -> int: ...
        def _camera(self, camera: CameraKey) -> int: ...
        def _frame(self, frame: int) -> int: ...
        def _queue(self, signal: Signal, *args: Any) -> None: ...
        def _flush(self) -> None: ...

    @property
    def fps(self) -> float | None:
        """Recording frame rate, frames/s (None if unknown)."""
        return self._fps

    @fps.setter
    def fps(self, value: float | None) -> None:
        v = coerce.fps(value)
        self._set_meta("fps", lambda: setattr(self, "_fps", v))

    @property
    def frame_offsets(self) -> np.ndarray:
        """Copy of the per-camera frame offsets (n_cameras,), int: video frame = frame + offset."""
        return self._offsets.copy()

    @frame_offsets.setter
    def frame_offsets(self, value: Sequence[int] | np.ndarray) -> None:
        v = coerce.frame_offsets(value, self.n_cameras)
        self._set_meta("frame_offsets", lambda: setattr(self, "_offsets", v))

    def set_frame_offset(self, camera: CameraKey, offset: int) -> None:
        """Set one camera's frame offset (existing observations stay on their frames)."""
        c = self._camera(camera)
        v = self._offsets.copy()
        v[c] = coerce.frame_offsets([offset], 1)[0]
        self.frame_offsets = v

    def video_frame(self, camera: CameraKey, frame: int) -> int:
        """The video frame camera ``camera`` shows at synchronized frame ``frame``."""
        return int(self._frame(frame) + self._offsets[self._camera(camera)])

    @property
    def sources(self) -> tuple[str | None, ...]:
        """Absolute path of each camera's video / image sequence (None if not set)."""
        return tuple(self._sources)

    @sources.setter
    def sources(self, value: Sequence[str | os.PathLike | None]) -> None:
        v = coerce.sources(value, self.n_cameras)
        self._set_meta("sources", lambda: setattr(self, "_sources", v))

    def set_source(self, camera: CameraKey, path: str | os.PathLike | None) -> None:
        """Set (or relocate) one camera's source; clears it from `missing_sources` if found."""
        c = self._camera(camera)
        v = list(self._sources)
        new = None if path is None or str(path) == "" else os.path.abspath(os.fspath(path))
        v[c] = new
        self.missing_sources = [
            (i, p)
            for i, p in self.missing_sources
            if i != c or (new is not None and not os.path.exists(new))
        ]
        self.sources = v

    @property
    def rig(self) -> CameraRig | None:
        """The calibrated camera rig used for 3D (None if not calibrated yet).

        Setting it invalidates every 3D result and emits ``meta_changed("calibration")``.
        """
        return self._rig

    @rig.setter
    def rig(self, rig: CameraRig | None) -> None:
        if rig is not None and rig.n_cameras != self.n_cameras:
            raise InputError(
                f"the calibration has {rig.n_cameras} cameras, the session {self.n_cameras}"
            )

        def apply():
            self._rig = rig
            self._structure_version += 1
            self._cache.invalidate(slice(None))

        self._set_meta("calibration", apply)

    @property
    def calibration(self) -> CameraRig | None:
        """The older name of `rig` (an alias: reading and setting it is the same)."""
        return self._rig

    @calibration.setter
    def calibration(self, rig: CameraRig | None) -> None:
        self.rig = rig

    @property
    def view_state(self) -> dict:
        """A copy of the GUI's free-form view state (JSON-compatible dict)."""
        with self.lock:
            return copy.deepcopy(self._view_state)

    @view_state.setter
    def view_state(self, value: dict) -> None:
        v = coerce.json_dict(value)
        self._set_meta("view_state", lambda: setattr(self, "_view_state", v))

    def remember_view_state(self, **items: Any) -> None:
        """Merge ``items`` into the view state *without* editing the document.

        Browsing (stepping frames, zooming) is not editing: this neither bumps the
        `revision` (so the project is not `dirty` and autosave does not rewrite the file)
        nor emits ``meta_changed``. The next save writes it (the GUI saves it on save and
        close). `update_view_state` is the undoable-document variant.
        """
        with self.lock:
            v = copy.deepcopy(self._view_state)
            v.update(items)
            self._view_state = coerce.json_dict(v)

    def update_view_state(self, **items: Any) -> None:
        """Merge ``items`` into the view state (e.g. ``current_frame=12, zoom=2.0``)."""
        with self.lock:
            v = copy.deepcopy(self._view_state)
            v.update(items)
        self.view_state = v

    @property
    def rpe_threshold_px(self) -> float:
        """RPE above which an unaccepted observation is flagged, px (default 4.0)."""
        return self._rpe_threshold

    @rpe_threshold_px.setter
    def rpe_threshold_px(self, value: float) -> None:
        v = float(value)
        if not np.isfinite(v) or v < 0 or v > 1e6:
            raise InputError(
                f"the RPE threshold must be a non-negative number of px (at most 1e6), got {value}"
            )
        self._set_meta("rpe_threshold_px", lambda: setattr(self, "_rpe_threshold", v))

    @property
    def sigma_px(self) -> float | None:
        """Image noise (px, per axis) for the 3D error estimate; None: each point's residuals."""
        return self._sigma

    @sigma_px.setter
    def sigma_px(self, value: float | None) -> None:
        if value is not None:
            value = float(value)
            from wingdigitizer.validate import MAX_SIGMA_PX

            if not np.isfinite(value) or value <= 0 or value > MAX_SIGMA_PX:
                raise InputError(
                    f"sigma must be a positive number of pixels, at most "
                    f"{MAX_SIGMA_PX:g}, got {value}"
                )

        def apply():
            self._sigma = value
            self._structure_version += 1
            self._cache.invalidate(slice(None))

        self._set_meta("sigma_px", apply)

    def _set_meta(self, key: str, apply) -> None:
        with self.lock:
            apply()
            self._revision += 1
            self._queue(self.meta_changed, key)
            self._queue(self.meta_events[key])
        self._flush()
