"""What a feature of the window may use of it: the `FeatureHost` protocol.

A feature (the Track menu, `gui/tracking.py`; outline mode, `gui/outline_mode.py`) is a
controller that adds actions, overlays and jobs to the main window. It receives the window
typed as `FeatureHost` and uses only what is declared here, so that a reader sees its
dependencies in one place and a change to the window that removes one is caught
(tests/test_gui_interfaces.py checks both that `MainWindow` provides every member and that
the controllers use nothing else). The host is also the controllers' Qt parent.

A new feature takes a `FeatureHost` too; if it needs more of the window, the member is
added here first (with its meaning), not reached for by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:  # annotations only: the window's modules import the features
    from PySide6 import QtGui, QtWidgets

    from wingdigitizer.digitize import Session
    from wingdigitizer.digitize.workbench import Workbench
    from wingdigitizer.gui.actions import ActionSpec
    from wingdigitizer.gui.bridge import ModelBridge
    from wingdigitizer.gui.camera_view import CameraView
    from wingdigitizer.gui.frames import OpenedFrames
    from wingdigitizer.gui.jobs import Job
    from wingdigitizer.gui.menus import ActionBinder

__all__ = ["FEATURE_HOST_MEMBERS", "FeatureHost"]


@runtime_checkable
class FeatureHost(Protocol):
    """The main window as its feature controllers see it."""

    #: The Qt-free digitizing model (session, navigation, selection).
    workbench: Workbench
    #: ``workbench.nav``: where the user is (frame, point, camera) and its Qt signals.
    nav: Any
    #: Qt twins of the session's signals (``changed``, ``points_changed``, ...).
    bridge: ModelBridge
    #: Builds menus, toolbar and shortcuts from the action table.
    binder: ActionBinder
    #: The open frame sources of the session (None before a project is open).
    opened: OpenedFrames | None
    #: Qt's signal, emitted when the window is destroyed (to close worker processes).
    destroyed: Any

    @property
    def session(self) -> Session | None: ...

    @property
    def views(self) -> list[CameraView]: ...

    def add_action(self, spec: ActionSpec) -> QtGui.QAction:
        """Build a feature's declared action into its menu; returns the QAction."""
        ...

    def add_dock(
        self, title: str, widget: QtWidgets.QWidget, area: str = "right", name: str | None = None
    ) -> QtWidgets.QDockWidget:
        """Add a feature's panel as a dock (``area``: left, right or bottom), listed in View."""
        ...

    def on_update_enabled(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` whenever the window updates its actions' enabled states."""
        ...

    def run_job(self, job: Job) -> Job:
        """Run ``job`` on a worker thread with progress and cancel in the status bar."""
        ...

    def reconstruct_all(self) -> Job | None:
        """Triangulate every out-of-date frame in the background."""
        ...

    def statusBar(self) -> QtWidgets.QStatusBar: ...  # Qt's name

    def addToolBar(self, title: str) -> QtWidgets.QToolBar: ...  # Qt's name


#: Every name a feature may use on its host (read from the protocol itself).
FEATURE_HOST_MEMBERS = frozenset(FeatureHost.__annotations__) | frozenset(
    n for n in vars(FeatureHost) if not n.startswith("_")
)
