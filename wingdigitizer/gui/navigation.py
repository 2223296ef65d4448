"""Where the user is: current frame, selected point, active camera.

This is GUI state, not data: it is not undoable and lives outside the
`Session`. The window owns one `Navigation`; views and panels read it and
react to its signals, and ask it (never each other) to move. It is written
into the project's view state on save so that reopening restores it.
"""

from __future__ import annotations

from PySide6 import QtCore


class Navigation(QtCore.QObject):
    """Current frame / point / camera, clamped to the session's sizes.

    Signals: ``frameChanged(frame)``, ``pointChanged(point)`` (-1: none),
    ``cameraChanged(camera)``. Each fires only on a real change.
    """

    frameChanged = QtCore.Signal(int)
    pointChanged = QtCore.Signal(int)
    cameraChanged = QtCore.Signal(int)

    def __init__(self, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.n_frames, self.n_points, self.n_cameras = 1, 0, 1
        self.frame, self.point, self.camera = 0, -1, 0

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
        """New sizes (a project was opened); emits all three signals."""
        self.n_frames, self.n_cameras, self.n_points = max(1, n_frames), max(1, n_cameras), n_points
        self.frame = min(max(0, int(frame)), self.n_frames - 1)
        self.point = min(max(0, int(point)), n_points - 1) if n_points else -1
        self.camera = min(max(0, int(camera)), self.n_cameras - 1)
        self.frameChanged.emit(self.frame)
        self.pointChanged.emit(self.point)
        self.cameraChanged.emit(self.camera)

    def set_frame(self, frame: int) -> None:
        f = min(max(0, int(frame)), self.n_frames - 1)
        if f != self.frame:
            self.frame = f
            self.frameChanged.emit(f)

    def step(self, delta: int) -> None:
        self.set_frame(self.frame + int(delta))

    def set_point(self, point: int) -> None:
        p = min(max(-1, int(point)), self.n_points - 1)
        if p != self.point:
            self.point = p
            self.pointChanged.emit(p)

    def set_camera(self, camera: int) -> None:
        c = min(max(0, int(camera)), self.n_cameras - 1)
        if c != self.camera:
            self.camera = c
            self.cameraChanged.emit(c)

    def points_changed(self, kind: str, indices, n_points: int) -> None:
        """Keep the selection on the same point when points are added, deleted or moved."""
        self.n_points = n_points
        p = self.point
        idx = [int(i) for i in indices]
        if kind == "added" and idx and p >= idx[0]:
            p += 1
        elif kind == "deleted" and idx:
            if p > idx[0]:
                p -= 1
            elif p == idx[0]:
                p = min(p, n_points - 1)
        elif kind == "moved" and len(idx) == 2:
            old, new = idx
            if p == old:
                p = new
            elif old < p <= new:
                p -= 1
            elif new <= p < old:
                p += 1
        if n_points and p < 0:
            p = 0
        p = min(p, n_points - 1)
        if p != self.point:
            self.point = p
            self.pointChanged.emit(p)
