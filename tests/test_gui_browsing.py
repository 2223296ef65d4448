"""Browsing is not editing: stepping frames and zooming leave the project file alone.

The view state (frame, point, camera, zoom) is kept with `Session.remember_view_state`,
which does not change the document's revision: the title gets no ``*`` and the autosaver
(polling every 50 ms here) has nothing to write. Closing writes the view state once, and
reopening restores it.
"""

from __future__ import annotations

import os
import time

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtWidgets  # noqa: E402

from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import load_project, save_project  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(90),
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]


def _events(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        QtWidgets.QApplication.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 20)


def _close(w) -> None:
    w.close()
    w.deleteLater()
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


@pytest.fixture
def project(demo6, tmp_path):
    return save_project(load_project(demo6.project), tmp_path / "browse.wdproj")


def test_stepping_100_frames_and_zooming_leave_the_file_and_the_title_alone(qapp, project):
    configure_pyqtgraph()
    with messages.intercept(answers={"question": False}) as log:
        w = MainWindow(autosave_interval_s=0.05)
        w.resize(1200, 800)
        w.show()
        try:
            assert w.open_project(project)
            _events(0.2)
            before = os.stat(project).st_mtime_ns
            s = w.session
            rev = s.revision
            for k in range(100):  # back and forth over the 6 frames, with the keys' actions
                w.act["next" if (k // 5) % 2 == 0 else "prev"].trigger()
                QtWidgets.QApplication.processEvents()
            w.act["next_point"].trigger()
            w.views[1].zoom_to(300.0, 200.0, 50.0)
            w.flush_pending()  # the view state is kept in the session now
            _events(0.5)  # ten autosave polls
            assert s.view_state["gui"]["current_frame"] == w.nav.frame
            assert s.revision == rev and not s.dirty
            assert "*" not in w.windowTitle()
            assert os.stat(project).st_mtime_ns == before
            frame, point = w.nav.frame, w.nav.point
            w.nav.set_frame(3)
            frame = 3
        finally:
            _close(w)  # closing writes the view state (once)
        assert os.stat(project).st_mtime_ns != before
        reopened = load_project(project)
        assert reopened.view_state["gui"]["current_frame"] == frame
        assert reopened.view_state["gui"]["selected_point"] == reopened.point_names[point]
    assert not [r for r in log if r.level in ("error", "warning")]


def test_a_feature_module_adds_its_menu_action_and_dock(qapp):
    from wingdigitizer.gui.actions import ActionSpec, has_session

    configure_pyqtgraph()
    w = MainWindow(autosave_interval_s=None)
    try:
        calls = []
        a = w.add_action(
            ActionSpec(
                "track",
                "&Track point",
                lambda wb: calls.append(wb),
                ("Ctrl+T",),
                "Track the selected point",
                menu="&Tracking",
                enabled=has_session,
            )
        )
        assert w.act["track"] is a and not a.isEnabled()  # no project yet
        titles = [
            m.title()
            for m in w.menuBar().findChildren(QtWidgets.QMenu)
            if m.menuAction() in w.menuBar().actions()
        ]
        order = [act.text() for act in w.menuBar().actions()]
        assert "&Tracking" in titles and order.index("&Tracking") == order.index("&Help") - 1
        w.binder.table["track"].run(w.workbench, w)
        assert calls == [w.workbench]
        dock = w.add_dock("Tracking", QtWidgets.QLabel("tracks"), "right", "trackingDock")
        assert dock.toggleViewAction() in w.binder.menu("&View").actions()
    finally:
        _close(w)
