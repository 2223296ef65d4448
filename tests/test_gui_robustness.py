"""The window never loses data to a damaged project or a second writer (issue 8, items 1, 2).

- a damaged view state (``{"gui": [1]}``, a text frame, bad levels or range, a playback
  rate of 1e300) is dropped with a warning in the status bar and the points open;
- ``run_gui --screenshot`` never waits on a modal dialog, even when opening fails;
- a project another process holds opens read-only on request: the title says so and
  edits are off.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.gui.view_state import clean_preference, clean_view_state  # noqa: E402
from wingdigitizer.io.project import close_project, save_project  # noqa: E402
from wingdigitizer.synthetic import locust_rig  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(120),
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]

ROOT = Path(__file__).parents[1]


def _flush() -> None:
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, 52)  # DeferredDelete
        QtWidgets.QApplication.processEvents()


@pytest.fixture
def window(qapp):
    configure_pyqtgraph()
    with messages.intercept(answers={"question": False}):
        w = MainWindow(autosave_interval_s=None)
        w.show()
        yield w
        w.close()
        w.deleteLater()
        _flush()


def _session(view_state=None) -> Session:
    s = Session.from_rig(locust_rig(), 8, points=["a", "b"])
    s.place("a", 0, 2, (100.0, 120.0))
    s.place("b", 1, 5, (200.0, 220.0))
    if view_state is not None:
        s._view_state = view_state  # as a damaged file would hand it over
    return s


# ------------------------------------------------------------ item 2: view state
GOOD_VIEW = {
    "camera": "cam1",
    "range": [[0, 100], [0, 80]],
    "levels": {"black": 0, "white": 200, "gamma": 1.0},
}
DAMAGED = {
    "list": {"gui": [1]},
    "text frame": {"gui": {"current_frame": "3"}},
    "frame out of range": {"gui": {"current_frame": 10**9, "active_camera": -4}},
    "bad levels": {"gui": {"views": [{"camera": "cam1", "levels": {"black": "x", "white": 1}}]}},
    "bad range": {"gui": {"views": [{"camera": "cam2", "range": [[1e300, 0], [0, "a"]]}]}},
    "fps 1e300": {"gui": {"playback_fps": 1e300}},
    "views not a list": {"gui": {"views": 5, "show_labels": "yes"}},
}


@pytest.mark.parametrize("case", sorted(DAMAGED))
def test_damaged_view_state_is_dropped_with_a_warning(window, case):
    s = _session(DAMAGED[case])
    window.set_session(s)  # raised (AttributeError, ValueError, OverflowError) before
    QtWidgets.QApplication.processEvents()
    assert window.session is s and len(window.views) == 4
    assert 0 <= window.nav.frame < 8 and 0 <= window.nav.camera < 4
    assert s.observation("a", 0, 2).xy == (100.0, 120.0)
    msg = window.statusBar().currentMessage()
    assert "view state" in msg and "reset to defaults" in msg, msg


def test_valid_parts_of_a_view_state_survive(window):
    vs = {
        "current_frame": 5,
        "playback_fps": 60,
        "show_labels": False,
        "views": [GOOD_VIEW, {"camera": "cam2", "range": "nonsense"}],
    }
    window.set_session(_session({"gui": vs}))
    QtWidgets.QApplication.processEvents()
    assert window.nav.frame == 5 and window.fps_spin.value() == 60
    assert not window.act["labels"].isChecked()
    assert window.views[0].levels.as_dict() == GOOD_VIEW["levels"]
    assert "views[1].range of cam2" in window.statusBar().currentMessage()


def test_clean_view_state_and_preferences_headless():
    clean, dropped = clean_view_state(
        {"current_frame": True, "selected_point": 3, "x": 1},
        n_frames=4,
        camera_names=["c"],
        point_names=["a"],
    )
    assert clean == {"x": 1} and sorted(dropped) == ["current_frame (True)", "selected_point (3)"]
    assert clean_preference("abc", 10, 2, 100) == (10, False)
    assert clean_preference("1e300", 10, 2, 100) == (10, False)
    assert clean_preference("50", 10, 2, 100) == (50, True)
    assert clean_preference(None, 10, 2, 100) == (10, True)


def test_screenshot_of_a_damaged_project_never_waits_on_a_dialog(tmp_path):
    """Before: set_session raised, run_gui dropped its intercept, win.close() asked
    "Save changes?" in a modal box that nobody could answer: the process hung."""
    s = _session({"gui": [1]})
    p = tmp_path / "damaged.wdproj"
    save_project(s, p)
    close_project(s)
    png = tmp_path / "shot.png"
    r = subprocess.run(
        [sys.executable, "-m", "wingdigitizer", "gui", str(p), "--screenshot", str(png)],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=ROOT,
        env={**__import__("os").environ, "QT_QPA_PLATFORM": "offscreen"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert png.is_file() and png.stat().st_size > 1000


def test_screenshot_closes_inside_the_intercept(qapp, monkeypatch, tmp_path):
    """Opening fails half-way with a dirty session: the way out may not show a dialog."""
    from wingdigitizer.gui import app as app_mod

    shown = []
    monkeypatch.setattr(messages, "_qt_handler", lambda parent, req: shown.append(req) or False)
    s = _session()
    s.path = str(tmp_path / "x.wdproj")
    s.place("a", 2, 2, (1.0, 1.0))  # dirty, so closing asks "Save changes?"

    def open_and_fail(self, path, **kw):  # kw: read_only (a screenshot only looks)
        self.set_session(s)
        raise RuntimeError("half-way")

    monkeypatch.setattr(MainWindow, "open_project", open_and_fail)
    with pytest.raises(RuntimeError, match="half-way"):
        app_mod.run_gui(tmp_path / "x.wdproj", screenshot=tmp_path / "x.png")
    _flush()
    assert shown == [], [r.title for r in shown]


# ------------------------------------------------------------ item 1: read-only
HOLDER = textwrap.dedent(
    """
    import sys
    from wingdigitizer.io.project import load_project
    s = load_project(sys.argv[1])
    print("open", flush=True)
    sys.stdin.readline()
    """
)


def test_a_project_held_elsewhere_opens_read_only_with_edits_off(qapp, tmp_path):
    configure_pyqtgraph()
    s = _session()
    p = tmp_path / "held.wdproj"
    save_project(s, p)
    close_project(s)
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(p)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout.readline().strip() == "open"
        with messages.intercept(answers={"question": False}) as log:
            w = MainWindow(autosave_interval_s=0.01)
            w.show()
            assert not w.open_project(p)  # "Open it read-only?" - no
            assert w.session is None and log[-1].title == "Project in use"
            assert f"process {proc.pid}" in log[-1].text
        with messages.intercept(answers={"question": True}):
            assert w.open_project(p)
            QtWidgets.QApplication.processEvents()
            assert w.workbench.read_only and "[read-only]" in w.windowTitle()
            assert w.project.autosaver is None
            for a in (
                w.act["add_point"],
                w.act["delete_obs"],
                w.act["accept"],
                w.act["save"],
                w.act["import"],
                w.act["undo"],
                w.act["rename_point"],
                w.act["track_forward"],
                w.act["track_retrack"],
                w.act["track_reference"],
                w.act["outline_mode"],
                w.act["outline_propose"],
            ):
                assert not a.isEnabled(), a.text()
            assert w.act["save_as"].isEnabled() and w.act["export"].isEnabled()
            n = w.session.n_observations()
            w.nav.set_point(0)
            w.workbench.place(0, 50.0, 60.0)  # what a click in camera 1 does
            w.workbench.delete_observation()
            assert w.session.n_observations() == n
            assert "read-only" in w.statusBar().currentMessage()
            # Save as: a copy of one's own, editable from then on.
            with messages.intercept(answers={"save": str(tmp_path / "mine.wdproj")}):
                assert w.project.save_as()
            assert not w.workbench.read_only and w.act["add_point"].isEnabled()
            assert w.act["outline_propose"].isEnabled()  # (no videos here: no tracking)
            assert "[read-only]" not in w.windowTitle()
            w.close()
            w.deleteLater()
            _flush()
    finally:
        proc.stdin.write("\n")
        proc.stdin.flush()
        proc.wait(30)
        proc.stdin.close()
        proc.stdout.close()
