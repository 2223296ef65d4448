"""Model events into Qt signals, on the GUI thread.

The session's `Signal` objects call their slots on whatever thread made the
change: the GUI thread for clicks, a worker thread for an import or a
reconstruction run as a `Job`, the autosave thread for `Autosaver.saved`.
Widgets may only be touched on the GUI thread, so the window never connects
widget code to a model signal directly: it connects the model signal to
`ModelBridge`, whose Qt signals reach the window directly when emitted on
the GUI thread (synchronous, as tests expect) and queued otherwise.
"""

from __future__ import annotations

from PySide6 import QtCore


class ModelBridge(QtCore.QObject):
    """Qt twins of `Session` and `Autosaver` signals (arguments passed as they are)."""

    changed = QtCore.Signal(str, object, object, object)
    points_changed = QtCore.Signal(str, object)
    meta_changed = QtCore.Signal(str)
    reconstructed = QtCore.Signal(object)
    history_changed = QtCore.Signal()
    saved = QtCore.Signal(object, int)
    save_failed = QtCore.Signal(object)

    def __init__(self, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self._session = None
        self._autosaver = None

    # The model keeps weak references to bound methods, so these stay valid exactly
    # as long as the bridge does.
    def _on_changed(self, kind, cameras, frames, points) -> None:
        self.changed.emit(kind, cameras, frames, points)

    def _on_points_changed(self, kind, indices) -> None:
        self.points_changed.emit(kind, indices)

    def _on_meta_changed(self, key) -> None:
        self.meta_changed.emit(key)

    def _on_reconstructed(self, frames) -> None:
        self.reconstructed.emit(frames)

    def _on_history_changed(self) -> None:
        self.history_changed.emit()

    def _on_saved(self, path, revision) -> None:
        self.saved.emit(path, int(revision))

    def _on_failed(self, exc) -> None:
        self.save_failed.emit(exc)

    def attach(self, session) -> None:
        """Forward ``session``'s signals (detaching from the previous session)."""
        self.detach()
        self._session = session
        session.changed.connect(self._on_changed)
        session.points_changed.connect(self._on_points_changed)
        session.meta_changed.connect(self._on_meta_changed)
        session.reconstructed.connect(self._on_reconstructed)
        session.history_changed.connect(self._on_history_changed)

    def attach_autosaver(self, autosaver) -> None:
        self._autosaver = autosaver
        autosaver.saved.connect(self._on_saved)
        autosaver.failed.connect(self._on_failed)

    def detach(self) -> None:
        s = self._session
        if s is not None:
            s.changed.disconnect(self._on_changed)
            s.points_changed.disconnect(self._on_points_changed)
            s.meta_changed.disconnect(self._on_meta_changed)
            s.reconstructed.disconnect(self._on_reconstructed)
            s.history_changed.disconnect(self._on_history_changed)
        a = self._autosaver
        if a is not None:
            a.saved.disconnect(self._on_saved)
            a.failed.disconnect(self._on_failed)
        self._session = self._autosaver = None
