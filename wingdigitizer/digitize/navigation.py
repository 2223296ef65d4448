"""Where the user is: current frame, selected point, active camera (an evented model).

This is browsing state, not data: it is not undoable, it does not change the
`Session`'s revision, and it lives outside the `Session`. It plays the part of
napari's ``Dims``: widgets subscribe to its events and ask it (never each other)
to move. It has no Qt; its events are `Signal` objects, called synchronously on
the thread that moved it (the GUI thread, in the GUI).
"""

from __future__ import annotations

from wingdigitizer.digitize.signals import Signal


class Navigation:
    """Current frame / point / camera, clamped to the session's sizes.

    Events: ``frame_changed(frame)``, ``point_changed(point)`` (-1: none),
    ``camera_changed(camera)``; each fires only on a real change (`reset` fires all
    three). ``frameChanged`` etc. are the same signals under Qt-style names.

    Examples
    --------
    >>> nav = Navigation()
    >>> nav.reset(100, 4, 3)
    >>> seen = []
    >>> _ = nav.frame_changed.connect(seen.append)
    >>> nav.step(5); nav.step(-10); nav.set_frame(1000)
    >>> seen, nav.frame
    ([5, 0, 99], 99)
    """

    def __init__(self) -> None:
        self.n_frames, self.n_points, self.n_cameras = 1, 0, 1
        self.frame, self.point, self.camera = 0, -1, 0
        self.frame_changed = Signal("frame_changed")
        self.point_changed = Signal("point_changed")
        self.camera_changed = Signal("camera_changed")

    # Qt-style aliases (the GUI's older code and benchmarks use these names)
    @property
    def frameChanged(self) -> Signal:  # noqa: N802
        return self.frame_changed

    @property
    def pointChanged(self) -> Signal:  # noqa: N802
        return self.point_changed

    @property
    def cameraChanged(self) -> Signal:  # noqa: N802
        return self.camera_changed

    def reset(
        self,
        n_frames: int,
        n_cameras: int,
        n_points: int,
        *,
        frame: int = 0,
        point: int = 0,
        camera: int = 0,
    ) -> None:
        """New sizes (a project was opened); emits all three events."""
        self.n_frames, self.n_cameras, self.n_points = max(1, n_frames), max(1, n_cameras), n_points
        self.frame = min(max(0, int(frame)), self.n_frames - 1)
        self.point = min(max(0, int(point)), n_points - 1) if n_points else -1
        self.camera = min(max(0, int(camera)), self.n_cameras - 1)
        self.frame_changed.emit(self.frame)
        self.point_changed.emit(self.point)
        self.camera_changed.emit(self.camera)

    def set_frame(self, frame: int) -> None:
        f = min(max(0, int(frame)), self.n_frames - 1)
        if f != self.frame:
            self.frame = f
            self.frame_changed.emit(f)

    def step(self, delta: int) -> None:
        self.set_frame(self.frame + int(delta))

    def set_point(self, point: int) -> None:
        p = min(max(-1, int(point)), self.n_points - 1)
        if p != self.point:
            self.point = p
            self.point_changed.emit(p)

    def set_camera(self, camera: int) -> None:
        c = min(max(0, int(camera)), self.n_cameras - 1)
        if c != self.camera:
            self.camera = c
            self.camera_changed.emit(c)

    # The selection follows its point through each kind of change to the point list (the
    # session's `point_events`): one method per kind.
    def points_added(self, indices, n_points: int) -> None:
        """Points were inserted at ``indices``: the selected point keeps its selection."""
        idx = [int(i) for i in indices]
        p = self.point
        if idx and p >= idx[0]:
            p += 1
        self._reselect(p, n_points)

    def points_deleted(self, indices, n_points: int) -> None:
        """Points at ``indices`` were deleted: the selection stays on its point, or on the
        deleted one's successor."""
        idx = [int(i) for i in indices]
        p = self.point
        if idx:
            if p > idx[0]:
                p -= 1
            elif p == idx[0]:
                p = min(p, n_points - 1)
        self._reselect(p, n_points)

    def point_moved(self, old: int, new: int, n_points: int) -> None:
        """The point at ``old`` is now at ``new``: the selection stays on its point."""
        p = self.point
        if p == old:
            p = new
        elif old < p <= new:
            p -= 1
        elif new <= p < old:
            p += 1
        self._reselect(p, n_points)

    def points_relabelled(self, n_points: int) -> None:
        """Points were renamed or regrouped: the selection stays (kept in range)."""
        self._reselect(self.point, n_points)

    def _reselect(self, p: int, n_points: int) -> None:
        self.n_points = n_points
        if n_points and p < 0:
            p = 0
        p = min(p, n_points - 1)
        if p != self.point:
            self.point = p
            self.point_changed.emit(p)
