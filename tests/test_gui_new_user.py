"""Faults a new user met in the window (issue 19, "tried as a new user would": 3, 7-10, 12, 13).

Each test drives the real `MainWindow` offscreen and fails on the behaviour the issue
describes: stale analysis results after opening another project, 0-based frame numbers in
a window that counts from 1, menu items named in messages that do not exist, two different
RPEs for one observation without saying which is which, tracking messages with "nan" or a
traceback, a dock that squeezes the views, and status texts that outlive what they describe.
"""

from __future__ import annotations

import ast
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtGui, QtTest, QtWidgets  # noqa: E402

import wingdigitizer  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import load_project, save_project  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(120),
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]

N_FRAMES = 6


# ================================================================ fixtures
@pytest.fixture(scope="module")
def demo(demo6):
    """The 6-frame demo (images, calibration, truth, project), built once a session."""
    from wingdigitizer.synthetic.demo import load_truth

    assert demo6.n_frames == N_FRAMES
    return demo6, load_truth(demo6.truth)


@pytest.fixture
def project(demo, tmp_path) -> Path:
    paths, _ = demo
    return save_project(load_project(paths.project), tmp_path / "trial.wdproj")


@pytest.fixture(scope="module")
def digitized(tmp_path_factory) -> Path:
    """A 40-frame project with every wing point digitized (no images): analysable in ~3 s."""
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
    from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
    from wingdigitizer.synthetic.rigs import locust_rig

    root = tmp_path_factory.mktemp("new_user_digitized")
    scene, rig = demo_scene(n_frames=40), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    return Path(write_digitized_demo_project(_paths(root, scene, rig, True)))


@pytest.fixture
def msgs():
    with messages.intercept(answers={"question": False}) as log:
        yield log


@pytest.fixture
def window(qapp, msgs, monkeypatch):
    # tracking on a thread of this process: no worker process to start and stop per test
    monkeypatch.setenv("WINGDIGITIZER_TRACK_IN_THREAD", "1")
    configure_pyqtgraph()
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    yield w
    w.close()
    w.deleteLater()
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


@pytest.fixture
def opened(window, project):
    assert window.open_project(project)
    QtWidgets.QApplication.processEvents()
    window.flush_pending()
    return window


def _wait(job, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not job.is_finished and time.monotonic() - t0 < timeout:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    for _ in range(10):
        QtWidgets.QApplication.processEvents()
    assert job.is_finished


def _menus(window) -> dict[str, set[str]]:
    """Menu title -> the texts of its items (no '&', no trailing '…' or '...')."""

    def clean(t: str) -> str:
        return t.replace("&", "").removesuffix("…").removesuffix("...").strip()

    out: dict[str, set[str]] = {}
    for a in window.menuBar().actions():
        if a.menu() is not None:
            out[clean(a.text())] = {clean(b.text()) for b in a.menu().actions() if b.text()}
    return out


# ================================================================ fault 3
def test_analysis_results_are_dropped_when_another_project_opens(window, digitized, tmp_path, msgs):
    from wingdigitizer._resources import resource_path
    from wingdigitizer.analysis.export import CSV_COLUMNS, kinematics_csv_text

    other = tmp_path / "other.wdproj"
    shutil.copy(digitized, other)
    assert window.open_project(digitized)
    panel = window.analysis_panel
    panel.wing_edit.setText(str(resource_path("wings", "locust_hindwing.json")))
    _wait(panel.run())
    r = panel.result
    assert r is not None and Path(r.source) == digitized
    assert digitized.name in panel.summary.text()  # the summary says which project
    text = kinematics_csv_text(r)
    header, first = text.splitlines()[:2]
    assert header.split(",") == list(CSV_COLUMNS) and CSV_COLUMNS[-1] == "source"
    assert first.split(",")[-1] == str(r.source)
    assert panel.export_csv_button.isEnabled()
    _wait(panel.error_plots.compute())  # the errors tab (figure 8) of this project
    assert panel.error_plots.report is not None

    assert window.open_project(other)
    assert panel.result is None  # was: the first project's results, exported as the second's
    assert panel.error_plots.report is None and not panel.save_plot_button.isEnabled()
    assert not panel.export_csv_button.isEnabled() and not panel.export_h5_button.isEnabled()
    assert panel.summary.text() == "No analysis yet."
    assert panel.export("csv", tmp_path / "k.csv") is None
    assert not (tmp_path / "k.csv").exists()

    # A run still going when another project opens is not shown over the new one.
    job = panel.run()
    assert window.open_project(digitized)
    _wait(job)
    assert panel.result is None
    msgs.clear()  # the projects' missing images were reported (warnings, expected)


# ================================================================ fault 8
_MENU_REF = re.compile(r"\b(File|Edit|Go|3D|Points|View|Track|Analysis|Calibration|Help) > (\S.*)")


def _menu_references() -> list[tuple[str, int, str, str]]:
    """Every "Menu > Item" in a string of the package that is not a docstring."""
    root = Path(wingdigitizer.__file__).parent
    refs = []
    for py in sorted(root.rglob("*.py")):
        tree = ast.parse(py.read_text(encoding="utf-8"))
        docstrings = set()
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (
                isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
            ):
                docstrings.add(id(body[0].value))
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Constant)
                and isinstance(node.value, str)
                and id(node) not in docstrings
            ):
                for m in _MENU_REF.finditer(node.value):
                    refs.append((py.relative_to(root).as_posix(), node.lineno, m[1], m[2]))
    return refs


def test_every_menu_item_a_message_names_exists(window):
    menus = _menus(window)
    refs = _menu_references()
    # the messages of the window, the tracker and the workbench name menu items
    assert len(refs) >= 6 and {r[2] for r in refs} >= {"File", "Points", "Edit"}
    wrong = [
        f"{where}:{line}: {menu} > {rest}"
        for where, line, menu, rest in refs
        if not any(rest.startswith(item) for item in menus.get(menu, ()))
    ]
    assert not wrong, f"messages name menu items that do not exist: {wrong}"
    assert any(r[3].startswith("Locate camera source") for r in refs)


# ================================================================ helpers of the views
LEFT = QtCore.Qt.MouseButton.LeftButton


def _widget_point(view, x: float, y: float) -> QtCore.QPoint:
    p = view.pixel_to_widget(x, y)
    return QtCore.QPoint(round(p.x()), round(p.y()))


def _click(view, x: float, y: float) -> None:
    view.zoom_to(x, y, 8.0)
    QtWidgets.QApplication.processEvents()
    QtTest.QTest.mouseClick(
        view.graphics.viewport(),
        LEFT,
        QtCore.Qt.KeyboardModifier.NoModifier,
        _widget_point(view, x, y),
    )
    QtWidgets.QApplication.processEvents()


def _move_mouse(view, pos: QtCore.QPoint) -> None:
    vp = view.graphics.viewport()
    none = QtCore.Qt.MouseButton.NoButton
    time.sleep(0.015)  # pyqtgraph drops mouse moves closer than 10 ms apart
    ev = QtGui.QMouseEvent(
        QtCore.QEvent.Type.MouseMove,
        QtCore.QPointF(pos),
        QtCore.QPointF(vp.mapToGlobal(pos)),
        none,
        none,
        QtCore.Qt.KeyboardModifier.NoModifier,
    )
    QtWidgets.QApplication.sendEvent(vp, ev)
    QtWidgets.QApplication.processEvents()


def _seen_point(s, frame: int = 0, cameras: int = 3) -> int:
    """A point digitized in at least ``cameras`` cameras at ``frame``."""
    ok = np.isfinite(np.asarray(s.xy)[:, frame]).all(-1).sum(0) >= cameras
    return int(np.flatnonzero(ok)[0])


def _track_in_thread(monkeypatch, window) -> list[str]:
    """Run tracking on a thread of this process (no worker process); returns the list the
    runs' progress messages are appended to."""
    monkeypatch.setenv("WINGDIGITIZER_TRACK_IN_THREAD", "1")
    seen: list[str] = []
    run = window.run_job

    def run_job(job):
        job.progress.connect(lambda _f, msg: seen.append(msg))
        return run(job)

    monkeypatch.setattr(window, "run_job", run_job)
    return seen


# ================================================================ fault 7
def test_tracking_counts_frames_from_1_like_the_window(opened, monkeypatch, msgs):
    from wingdigitizer.gui.tracking import ReferenceDialog

    w, s = opened, opened.session
    progress = _track_in_thread(monkeypatch, w)
    p = _seen_point(s)
    with s.batch("clear the rest"):
        for f in range(1, N_FRAMES):
            for c in range(s.n_cameras):
                if np.isfinite(np.asarray(s.xy)[c, f, p]).all():
                    s.delete(p, c, f)
    w.nav.set_frame(0)
    w.select_point(p)
    w.tracking.n_frames.setValue(N_FRAMES - 1)
    _wait(w.tracking.track(1))
    assert w.tracking.last_report.placed > 0
    # frames 0..5 in files are 1..6 in this window: so are the undo step and the progress
    assert s.undo_label == f"Track forward frames 1-{N_FRAMES}"
    assert f"frames 1-{N_FRAMES}" in w.act["undo"].text()
    assert progress and not [m for m in progress if re.search(r"\bframe \d", m)], progress
    # The reference dialog: both ends included, up to the last frame as the window counts.
    d = ReferenceDialog(s, 0, w.tracking.options, w)
    for sb in (d.ref_from, d.ref_to, d.t_from, d.t_to):
        assert sb.textFromValue(sb.maximum()) == str(N_FRAMES)  # was 7 in a 6-frame window
    d.ref_from.setValue(0)
    d.ref_to.setValue(2)  # shown as "1 to 3"
    assert d.ref_from.text() == "1" and d.ref_to.text() == "3"
    assert d.values()["reference"] == (0, 3)  # the tracker's A:B, B excluded
    d.all_frames.setChecked(False)
    d.t_from.setValue(3)
    d.t_to.setValue(N_FRAMES - 1)
    assert d.values()["targets"] == (3, N_FRAMES)
    d.deleteLater()
    with s.batch("clear frames 4-6"):
        for f in range(3, N_FRAMES):
            for c in range(s.n_cameras):
                if np.isfinite(np.asarray(s.xy)[c, f, p]).all():
                    s.delete(p, c, f)
    guide = next(
        q
        for q in range(s.n_points)
        if q != p and np.isfinite(np.asarray(s.xy)[:, :, q]).all(-1).sum(0).min() >= 2
    )
    job = w.tracking.track_reference(
        reference=(0, 3),
        guide=s.point_names[guide],
        points=[s.point_names[p]],
        targets=(3, N_FRAMES),
    )
    assert job.title == "Tracking with reference beat frames 1-3"
    _wait(job)
    assert s.undo_label == "Track with reference beat frames 1-3"
    msgs.clear()


# ================================================================ fault 10
def test_a_lost_point_is_explained_in_words_never_nan():
    from wingdigitizer.tracking.common import TrackOptions
    from wingdigitizer.tracking.predictive import _lost_reason

    o = TrackOptions()
    nan = np.nan
    want = np.ones(4, bool)
    # nothing scored above the skip score: no number at all, and what the scores mean
    t = _lost_reason(o, want, np.full(4, nan), np.full(4, nan), np.full(4, nan), 4.0, 3)
    assert "nan" not in t and "below 0.60" in t and "1 = identical" in t
    assert t.startswith("no good match for 3 frames in a row: ")
    # a strong match (0.97) that disagrees with the other cameras: says so, with the threshold
    t = _lost_reason(
        o,
        want,
        np.array([0.97, nan, nan, nan]),
        np.array([12.0, nan, nan, nan]),
        np.array([0.1, nan, nan, nan]),
        4.0,
        3,
    )
    assert "0.97" in t and "12.0 px" in t and "4 px threshold" in t and "nan" not in t
    # a strong match far from the prediction
    t = _lost_reason(
        o,
        want,
        np.array([0.95, nan, nan, nan]),
        np.array([1.0, nan, nan, nan]),
        np.array([0.9, nan, nan, nan]),
        4.0,
        3,
    )
    assert "90% of the search radius" in t and "60%" in t
    # a weak best match: its score against the one needed
    t = _lost_reason(
        o, want, np.array([0.7, 0.65, nan, nan]), np.full(4, nan), np.full(4, 0.1), 4.0, 3
    )
    assert "0.70, below the 0.80" in t
    assert "left every image" in _lost_reason(o, np.zeros(4, bool), *[np.full(4, nan)] * 3, 4.0, 3)


def test_a_refused_tracking_value_is_one_line_without_a_traceback(opened, monkeypatch, msgs):
    w, s = opened, opened.session
    _track_in_thread(monkeypatch, w)
    never = int(np.flatnonzero(~np.isfinite(np.asarray(s.xy)).all(-1).any((0, 1)))[0])
    job = w.tracking.track_reference(
        reference=(0, 3), guide=s.point_names[never], targets=(3, N_FRAMES)
    )
    _wait(job)
    errors = [r for r in msgs if r.level == "error"]
    assert len(errors) == 1, errors
    e = errors[0]
    assert e.details == "" and "Traceback" not in e.text and "\n" not in e.text
    assert s.point_names[never] in e.text
    assert "0:3" not in e.text and "frames 1-3" in e.text  # the reference beat, as shown here
    msgs.clear()


# ================================================================ faults 9 and 13
def test_replace_message_rpe_labels_and_readout_follow_what_happened(opened, msgs):
    w, s = opened, opened.session
    f = 0
    p = _seen_point(s, f, cameras=4)
    c = 1
    x, y = np.asarray(s.xy)[c, f, p]
    s.move(p, c, f, (x + 15.0, y))  # a mis-click in one camera of four
    w.nav.set_frame(f)
    w.flush_pending()
    w.panels.refresh_outliers()
    q = w.outliers_panel.queue
    row = next(i for i, o in enumerate(q) if (o.frame, o.point, o.camera) == (f, p, c))
    o = q[row]
    assert o.others  # ranked by its residual against the other cameras
    # fault 9: the queue and the Selected point panel show the same number under one name,
    # and the all-camera RPE (smaller) under another.
    cell = w.outliers_panel.table.item(row, 3).text()
    assert cell == f"{o.rpe:.2f} vs others"
    w.outliers_panel.choose(row)
    w.flush_pending()
    w.panels.flush_frame()
    t = w.info_panel.table
    heads = [t.horizontalHeaderItem(k).text() for k in range(t.columnCount())]
    assert heads[3] == "RPE px" and heads[4] == "vs others"
    assert t.item(c, 4).text() == f"{o.rpe:.2f}"
    assert float(t.item(c, 3).text()) < o.rpe - 1.0  # the fit spreads the mis-click
    # fault 13: the Re-place instruction gives way once the point is placed again
    w.outliers_panel.replace_button.click()
    QtWidgets.QApplication.processEvents()
    assert w.statusBar().currentMessage().startswith("Click the right position")
    w.select_point(p)
    w.nav.set_camera(c)
    _click(w.views[c], x, y)
    w.flush_pending()
    assert np.hypot(*(np.asarray(s.xy)[c, f, p] - (x, y))) < 0.05
    msg = w.statusBar().currentMessage()
    assert not msg.startswith("Click the right position"), msg
    assert "re-placed" in msg
    # fault 13: the pixel readout follows a fit (Ctrl+0) under a mouse that did not move
    v = w.views[0]
    v.zoom_to(100.0, 100.0, 20.0)
    QtWidgets.QApplication.processEvents()
    pos = QtCore.QPoint(v.graphics.viewport().width() // 3, v.graphics.viewport().height() // 3)
    _move_mouse(v, pos)
    before = w.cursor_label.text()
    px, py = v.widget_to_pixel(pos)
    assert f"x {px:8.2f}" in before
    QtTest.QTest.keyClick(w, QtCore.Qt.Key.Key_0, QtCore.Qt.KeyboardModifier.ControlModifier)
    QtWidgets.QApplication.processEvents()
    px2, py2 = v.widget_to_pixel(pos)
    assert abs(px2 - px) > 50  # the fit changed the pixel under the mouse
    assert w.cursor_label.text() != before and f"x {px2:8.2f}" in w.cursor_label.text()
    msgs.clear()


def test_save_time_is_the_open_projects_and_the_tracking_status_is_read_whole(
    opened, project, tmp_path, msgs, qtbot
):
    from wingdigitizer.tracking import TrackReport

    w = opened
    w.act["save"].trigger()
    QtWidgets.QApplication.processEvents()
    assert w.save_label.text().startswith("saved ")
    other = save_project(load_project(project), tmp_path / "other.wdproj")
    assert w.open_project(other)
    QtWidgets.QApplication.processEvents()
    assert w.save_label.text() == ""  # was: "saved 15:26:09" of the project closed
    # After a run that stopped: the status bar's line says where, in full.
    rep = TrackReport(
        placed=412,
        flagged=37,
        skipped=12,
        kept=60,
        seconds=12.3,
        stopped=[("tip", 4, "why"), ("m06", 5, "why"), ("m07", 5, "why")],
        warnings=[
            "not digitized in 0:6, not tracked: m09",
            "the guide 'tip' is missing in 3 target frame(s), skipped: 2-4",
        ],
        missing_guide_frames=[2, 3, 4],
    )
    w.tracking._session = w.session
    w.tracking._run = ("Track forward frames 1-6", "0:6")
    w.tracking._finished(rep)
    # (after the 3D reconstruction that follows a run and shows its progress there)
    qtbot.waitUntil(lambda: "stopped:" in w.statusBar().currentMessage(), timeout=30000)
    text = w.statusBar().currentMessage()
    assert "stopped: tip at frame 5, m06 at frame 6 and 1 more" in text
    sb = w.statusBar()
    right = min(
        x.geometry().left()
        for x in sb.findChildren(QtWidgets.QWidget)
        if x.isVisible()
        and x.parent() is sb
        and x.geometry().left() > 0
        and x in (w.cursor_label, w.frame_label, w.cache_label, w.save_label, w.job_panel)
    )
    assert sb.fontMetrics().horizontalAdvance(text) + 12 < right, (text, right)
    warn = next(r for r in msgs if r.title == "Tracking")
    assert "not digitized in frames 1-6" in warn.details  # the tracker's 0:6, as shown here
    assert "tip: stopped at frame 5: why" in warn.details
    assert "skipped: frames 3-5" in warn.details  # the guide's missing frames 2-4 (0-based)
    msgs.clear()


# ================================================================ fault 12
def test_the_analysis_dock_leaves_room_for_the_views_and_its_plots(window, project):
    from wingdigitizer.gui.analysis_panel import MIN_PLOT_HEIGHT

    w = window
    w.resize(1920, 1080)
    assert w.open_project(project)
    QtWidgets.QApplication.processEvents()
    views_before = [v.width() * v.height() for v in w.views]
    w.analysis_dock.show()  # as Analysis > Analyse wing does
    w.analysis_dock.raise_()
    panel = w.analysis_panel
    panel.tabs.setCurrentIndex(1)  # incidence, twist and camber against time
    for _ in range(5):
        QtWidgets.QApplication.processEvents()
    w.grab().save(str(Path(w.session.path).with_suffix(".png")))
    # the views keep their size (they were squeezed to a quarter of the window)
    assert sum(v.width() * v.height() for v in w.views) >= 0.95 * sum(views_before)
    # three stacked plots, each a readable height (were 52, 52 and 70 px at 1920x1080)
    heights = [p.sceneBoundingRect().height() for p in (panel.p_inc, panel.p_twist, panel.p_camber)]
    assert min(heights) >= 0.8 * MIN_PLOT_HEIGHT, heights
    # no legend box over the curves: each plot's legend is in its title
    items = [
        panel.span_plot.getPlotItem(),
        panel.p_inc,
        panel.p_twist,
        panel.p_camber,
        panel.p_cut,
        panel.p_ac,
        panel.error_plots.p_reg,
        panel.error_plots.p_hist,
    ]
    assert all(p.legend is None for p in items)
    # the selected point's panel is a tab away, not squeezed beside the plots
    assert w.info_dock in w.tabifiedDockWidgets(w.analysis_dock)


def test_a_job_refused_for_bad_input_has_no_traceback_and_a_bug_has_one(qtbot):
    from wingdigitizer.errors import InputError
    from wingdigitizer.gui.jobs import Job

    def refuse(*, progress=None, cancel=None):
        raise InputError("--search must be at most 500 px, got 1e9")

    def bug(*, progress=None, cancel=None):
        raise ValueError("a bug")

    seen, jobs = [], []
    for fn in (refuse, bug):
        job = Job("t", fn)
        jobs.append(job)
        job.failed.connect(lambda exc, tb: seen.append((type(exc).__name__, tb)))
        with qtbot.waitSignal(job.done, timeout=30000):
            job.start()
    qtbot.waitUntil(lambda: len(seen) == 2, timeout=30000)
    assert seen[0] == ("InputError", "")  # Show details had the traceback of a refused value
    assert seen[1][0] == "ValueError" and "Traceback" in seen[1][1]
