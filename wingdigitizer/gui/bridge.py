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

from collections.abc import Callable
from typing import Any

from PySide6 import QtCore

from wingdigitizer.digitize.events import PointChange
from wingdigitizer.digitize.meta import MetaKey


class _Forward:
    """Passes a model event on to a Qt signal's ``emit``. The model holds `send` weakly (a
    bound method), the bridge holds this object: the link lasts as long as the bridge."""

    __slots__ = ("__weakref__", "emit")

    def __init__(self, emit: Callable[..., Any]) -> None:
        self.emit = emit

    def send(self, *args: Any) -> None:
        self.emit(*args)


class ModelBridge(QtCore.QObject):
    """Qt twins of `Session` and `Autosaver` signals (arguments passed as they are).

    Besides the session's catch-all events (``changed``, ``points_changed``,
    ``meta_changed``), each per-field event has its twin: ``<field>_changed()`` for each
    metadata field (`MetaKey`: ``calibration_changed``, ``sources_changed``, ...) and
    ``points_<kind>`` for each kind of point change (`PointChange`: ``points_added(indices)``,
    ``points_moved(old, new)``, ...), so that the window connects to the one change a
    reaction is for (`meta_field_signal`, `point_change_signal`).
    """

    changed = QtCore.Signal(str, object, object, object)
    points_changed = QtCore.Signal(str, object)
    meta_changed = QtCore.Signal(str)
    reconstructed = QtCore.Signal(object)
    history_changed = QtCore.Signal()
    saved = QtCore.Signal(object, int)
    save_failed = QtCore.Signal(object)
    # the per-field twins of `Session.meta_events` (one per MetaKey)
    fps_changed = QtCore.Signal()
    frame_offsets_changed = QtCore.Signal()
    sources_changed = QtCore.Signal()
    calibration_changed = QtCore.Signal()
    view_state_changed = QtCore.Signal()
    rpe_threshold_px_changed = QtCore.Signal()
    sigma_px_changed = QtCore.Signal()
    # the twins of `Session.point_events` (one per PointChange)
    points_added = QtCore.Signal(object)
    points_deleted = QtCore.Signal(object)
    points_renamed = QtCore.Signal(object)
    points_regrouped = QtCore.Signal(object)
    points_moved = QtCore.Signal(int, int)

    def __init__(self, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self._session = None
        self._autosaver = None
        self._links: list[tuple[Any, _Forward]] = []  # (model event, its forwarder)

    def meta_field_signal(self, key: str) -> QtCore.SignalInstance:
        """The Qt twin of ``session.meta_events[key]`` (``key`` a `MetaKey`)."""
        return getattr(self, f"{MetaKey(key).value}_changed")

    def point_change_signal(self, kind: str) -> QtCore.SignalInstance:
        """The Qt twin of ``session.point_events[kind]`` (``kind`` a `PointChange`)."""
        return getattr(self, f"points_{PointChange(kind).value}")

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
        self._links = [
            *((session.meta_events[k], _Forward(self.meta_field_signal(k).emit)) for k in MetaKey),
            *(
                (session.point_events[k], _Forward(self.point_change_signal(k).emit))
                for k in PointChange
            ),
        ]
        for event, forward in self._links:
            event.connect(forward.send)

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
            for event, forward in self._links:
                event.disconnect(forward.send)
        self._links = []
        a = self._autosaver
        if a is not None:
            a.saved.disconnect(self._on_saved)
            a.failed.disconnect(self._on_failed)
        self._session = self._autosaver = None
