"""Issue #13 in the window (offscreen Qt, pytest-qt): blame, feedback, fresh panels.

- a 15 px mis-click in cam2 of the demo (frame 0, m03) flags only cam2, its dashed
  re-place guide is where cams 1, 3, 4 put the point, and a click on the guide clears it;
- Ctrl+R reports progress and "done: N frames, M flagged"; Undo's menu text names the edit;
- one ``session.batch`` that adds a point and places it redraws without error;
- panels show only the current session after switching projects.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtTest, QtWidgets  # noqa: E402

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

LEFT = QtCore.Qt.MouseButton.LeftButton
RIGHT = QtCore.Qt.MouseButton.RightButton


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from wingdigitizer.synthetic.demo import build_demo, load_truth

    paths = build_demo(tmp_path_factory.mktemp("review_demo"), n_frames=4, workers=1)
    return paths, load_truth(paths.truth)


@pytest.fixture
def project(demo, tmp_path):
    paths, _ = demo
    return save_project(load_project(paths.project), tmp_path / "trial.wdproj")


@pytest.fixture(autouse=True)
def msgs():
    with messages.intercept(answers={"question": False}) as log:
        yield log
    bad = [f"{r.level}: {r.title}: {r.text}" for r in log if r.level in ("error", "warning")]
    assert not bad, f"unexpected messages: {bad}"


def _flush() -> None:
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


@pytest.fixture
def window(qapp):
    configure_pyqtgraph()
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    yield w
    w.close()
    w.deleteLater()
    _flush()


@pytest.fixture
def opened(window, project):
    assert window.open_project(project)
    QtWidgets.QApplication.processEvents()
    return window


def click(view, x, y, button=LEFT, zoom=8.0) -> None:
    """Click model pixel (x, y), zoomed in so that a screen pixel is < 0.05 image px."""
    if zoom is not None:
        view.zoom_to(x, y, zoom)
        QtWidgets.QApplication.processEvents()
    p = view.pixel_to_widget(x, y)
    QtTest.QTest.mouseClick(
        view.graphics.viewport(),
        button,
        QtCore.Qt.KeyboardModifier.NoModifier,
        QtCore.QPoint(round(p.x()), round(p.y())),
    )
    QtWidgets.QApplication.processEvents()


# ================================================================ item 1
def test_a_mis_click_flags_its_own_camera_and_the_guide_re_places_it(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    p = s.point_index("m03")
    w.nav.set_frame(0)
    w.select_point(p)
    xy0 = s.frame_xy(0)[:, p]
    # the demo digitizes m03 at frame 0 in cams 1, 3, 4 (truth + 0.3 px); cam2 is left to do
    assert np.isfinite(xy0[[0, 2, 3]]).all() and not np.isfinite(xy0[1]).any()
    j = [str(n) for n in truth["marker_names"]].index("m03")
    true2 = truth["markers_uv"][1, 0, j]
    bad = true2 + (15.0, 0.0)
    click(w.views[1], *bad)
    w.flush_pending()
    assert np.allclose(s.frame_xy(0)[1, p], bad, atol=0.05)
    # flagged in cam2 only
    for c, v in enumerate(w.views):
        flags = v.flag_item.positions
        assert (len(flags) > 0) == (c == 1), f"cam{c + 1} flags {flags}"
    assert (np.hypot(*(w.views[1].flag_item.positions - bad).T) < 0.05).any()
    assert [(o.camera, o.point) for o in w.outliers_panel.queue if o.frame == 0] == [(1, p)]
    # the guide in cam2: where cams 1, 3, 4 put the point
    others = xy0.copy()
    X, _ = s.rig.triangulate(others[:, None, :])
    expected = s.rig.project(X[0])[1]
    guide = w.views[1].guide_item.positions
    assert guide.shape == (1, 2)
    assert np.hypot(*(guide[0] - expected)) < 0.01, (guide, expected)
    # and near the truth (clicks of truth + 0.3 px noise; measured 0.3 px)
    assert np.hypot(*(guide[0] - true2)) < 1.5
    # a click on the guide clears the flag
    click(w.views[1], *guide[0])
    w.flush_pending()
    assert all(len(v.flag_item.positions) == 0 for v in w.views)
    assert not [o for o in w.outliers_panel.queue if o.frame == 0 and o.point == p]


# ================================================================ item 3
def test_reconstruct_all_reports_progress_and_what_it_did(opened, qtbot):
    w, s = opened, opened.session
    p = s.point_index("m08")
    s.place(p, 0, 1, s.frame_xy(1)[0, p] + (20.0, 0.0))  # one mis-click: one flag
    messages_seen = []
    w.statusBar().messageChanged.connect(messages_seen.append)
    w.act["reconstruct"].trigger()
    job = w.panels._reconstruct_job
    assert job is not None
    qtbot.waitUntil(lambda: job.is_finished and w.panels._reconstruct_job is None, timeout=20000)
    QtWidgets.QApplication.processEvents()
    progress = [m for m in messages_seen if m.startswith("Reconstructing")]
    assert progress, messages_seen
    assert any("%" in m for m in progress)  # the job's progress, in the status bar
    n_with_3d = int(np.isfinite(s.results().X[..., 0]).any(axis=1).sum())
    assert n_with_3d == 4  # the demo digitizes every frame (4 here)
    flagged = len(s.outliers())
    assert flagged >= 1
    assert (
        w.statusBar()
        .currentMessage()
        .startswith(f"Reconstruct all frames: done: {n_with_3d} frames, {flagged} flagged")
    )


def test_undo_menu_text_names_the_edit(opened):
    w, s = opened, opened.session
    p = s.point_index("m03")
    w.select_point(p)
    w.nav.set_frame(0)
    click(w.views[0], *s.frame_xy(0)[0, p], button=RIGHT)
    w.flush_pending()
    assert s.observation(p, 0, 0).xy is None
    assert w.act["undo"].text().replace("&", "") == "Undo Delete observation"
    w.act["undo"].trigger()
    QtWidgets.QApplication.processEvents()
    assert w.act["redo"].text().replace("&", "") == "Redo Delete observation"
    w.act["accept"].trigger()
    QtWidgets.QApplication.processEvents()
    assert w.act["undo"].text().replace("&", "") == "Undo Accept observation"


# ==================================================== batch: add a point and place it
def test_one_batch_that_adds_a_point_and_places_it_redraws_cleanly(opened):
    w, s = opened, opened.session
    w.nav.set_frame(0)
    n = s.n_points
    with s.batch("Add and place"):
        # an edit of an existing point first: its `changed` event comes before `points_changed`
        s.place(0, 0, 0, (50.0, 60.0))
        s.add_point("new1", group="extra")
        s.place("new1", 0, 0, (100.0, 120.0))
        s.place("new1", 2, 0, (110.0, 130.0))
    QtWidgets.QApplication.processEvents()
    w.flush_pending()
    assert s.n_points == n + 1
    colors = w.views[0].overlay.marker_layer.colors
    assert len(colors) == len(w.views[0].marker_positions())
    assert (np.hypot(*(w.views[0].marker_positions() - (100.0, 120.0)).T) < 1e-6).any()
    # the new group's colour, not a stale list's
    from wingdigitizer.gui.window_parts import point_colors

    assert len(point_colors(s)) == s.n_points
    assert w._point_colors == point_colors(s)


# ================================================================ item 2
def _one_point_session(demo):
    from wingdigitizer.digitize import Session
    from wingdigitizer.io.calibration import load_calibration

    paths, _ = demo
    s = Session.from_rig(load_calibration(paths.calibration), 4)
    s.add_point("only")
    s.sources = [str(d) for d in paths.camera_dirs]
    return s


def test_panels_show_only_the_current_session(window, project, demo):
    w = window
    w.set_session(_one_point_session(demo))
    w.flush_pending()
    assert w.open_project(project)
    w.flush_pending()
    s = w.session
    cov = w.points_panel.coverage
    (x0, x1), (y0, y1) = cov.getPlotItem().getViewBox().viewRange()
    # every point row and every frame in view, not the 1-point project's range
    assert y0 <= 0 and y1 >= s.n_points - 1 - 1e-6, (y0, y1, s.n_points)
    assert x0 <= 0 and x1 >= s.n_frames - 1 - 1e-6
    ticks = cov.getPlotItem().getAxis("left")._tickLevels[0]
    assert all(float(v).is_integer() for v, _ in ticks) and ticks[0] == (0, "1")
    # the 3D panel: the selected ring is on the selected point's 3D position
    w.nav.set_frame(0)
    w.select_point(s.point_index("m03"))
    w.flush_pending()
    proj = w.info_panel.view3d.projections
    assert proj is not None  # offscreen: the orthographic fallback
    assert all(sel.isVisible() for sel in proj.selected)
    # a point without 3D at this frame: no ring anywhere (hidden, not cleared in place)
    free = s.add_point("no3d")
    w.select_point(free)
    w.flush_pending()
    assert not any(sel.isVisible() for sel in proj.selected)
    # File > New (an empty session): nothing of the demo is left in the panels
    w.select_point(s.point_index("m03"))
    w.flush_pending()
    w.set_session(_one_point_session(demo))
    w.flush_pending()
    assert not any(sel.isVisible() for sel in proj.selected)
    assert all(len(pts) == 0 for pts in proj.scatters)
    assert w.outliers_panel.queue == []
    (x0, x1), (y0, y1) = cov.getPlotItem().getViewBox().viewRange()
    assert y1 - y0 == pytest.approx(1.0) and x1 - x0 == pytest.approx(4.0)


# ================================================================ item 6
def test_frame_numbers_are_shown_from_one_and_files_stay_zero_based(opened):
    from wingdigitizer.gui import frame_numbers, preferences

    w, s = opened, opened.session
    assert preferences.Preferences().first_frame == 1  # DLTdv8's habit by default
    assert frame_numbers.first() == 1
    w.nav.set_frame(0)
    QtWidgets.QApplication.processEvents()
    assert w.frame_spin.value() == 0 and w.frame_spin.text() == "1"
    assert w.frame_label.text() == f"frame 1 of {s.n_frames}"
    assert w.frame_total.text() == f"/ {s.n_frames}"
    assert w.views[0].frame_text.text() == "frame 1"
    # typing 3 in the spin box goes to frame index 2
    w.frame_spin.lineEdit().setText("3")
    w.frame_spin.interpretText()
    assert w.nav.frame == 2
    # Go to frame: the number typed as shown
    with messages.intercept(answers={"text": "2"}) as log:
        w.act["goto"].trigger()
    assert log[0].options["default"] == "3" and w.nav.frame == 1
    # the outlier queue numbers frames the same way
    p = s.point_index("m08")
    s.place(p, 0, 1, s.frame_xy(1)[0, p] + (20.0, 0.0))
    w.flush_pending()
    row = [
        r for r in range(w.outliers_panel.table.rowCount()) if w.outliers_panel.queue[r].frame == 1
    ][0]
    assert w.outliers_panel.table.item(row, 0).text() == "2"
    # the API and the file stay 0-based
    assert s.observation(p, 0, 1).xy is not None
    # the preference switches to 0-based everywhere at once
    try:
        preferences.apply(w, preferences.Preferences(first_frame=0))
        assert w.frame_spin.text() == "1" and w.nav.frame == 1
        assert w.frame_label.text() == f"frame 1 of {s.n_frames - 1}"
        assert w.views[0].frame_text.text() == "frame 1"
        assert w.outliers_panel.table.item(row, 0).text() == "1"
    finally:
        preferences.apply(w, preferences.Preferences())
    assert frame_numbers.first() == 1 and w.frame_spin.text() == "2"


# ================================================================ item 5
def _drawn_label_boxes(view):
    from PySide6 import QtGui

    from wingdigitizer.gui.label_declutter import label_boxes

    lay = view.labels_item
    fm = QtGui.QFontMetricsF(lay._font)
    scale = view.zoom_percent() / 100.0
    sizes = [(fm.horizontalAdvance(t) + 2, fm.height() + 1) for t in lay.texts]
    return label_boxes(
        lay.positions * scale, np.array(sizes).reshape(-1, 2), lay.offset, fm.ascent()
    )


def _overlaps(boxes) -> int:
    n = 0
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i], boxes[j]
            n += bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])
    return n


def test_labels_do_not_pile_up_at_low_zoom_and_the_selected_one_stays(opened):
    w, s = opened, opened.session
    w.nav.set_frame(0)
    w.select_point(s.point_index("m08"))
    w.fit_all()
    w.flush_pending()
    QtWidgets.QApplication.processEvents()
    v = w.views[0]
    assert v.zoom_percent() < 60
    n_markers = len(v.marker_positions())  # the other points' markers (all drawn)
    texts = v.labels_item.texts
    assert _overlaps(_drawn_label_boxes(v)) == 0
    assert len(texts) < n_markers, "some labels are hidden at this zoom"
    assert v.selected_label.texts == ["m08"]  # the selected point's label is always drawn
    v.graphics.grab().save("/tmp/s13/labels_low_zoom.png")
    # zoomed in, every label of the points in view is drawn again
    xy = s.frame_xy(0)[0]
    c = np.nanmean(xy, axis=0)
    v.zoom_to(*c, 200)
    QtWidgets.QApplication.processEvents()
    assert len(v.labels_item.texts) == n_markers
    assert _overlaps(_drawn_label_boxes(v)) == 0
    v.graphics.grab().save("/tmp/s13/labels_zoomed.png")


def test_the_source_column_shows_all_of_its_text_after_accept(opened):
    w, s = opened, opened.session
    w.nav.set_frame(0)
    w.select_point(s.point_index("m03"))
    w.nav.set_camera(0)
    w.act["accept"].trigger()
    w.flush_pending()
    QtWidgets.QApplication.processEvents()
    t = w.info_panel.table
    item = t.item(0, 5)  # after "RPE px" and "vs others" (issue 19, fault 9)
    assert item.text() == "manual, accepted"
    need = t.fontMetrics().horizontalAdvance(item.text())
    assert t.columnWidth(5) >= need, (t.columnWidth(5), need)
    w.info_panel.grab().save("/tmp/s13/info_panel.png")


def test_f1_help_is_a_table_of_every_key_from_the_action_table(opened):
    from wingdigitizer.gui.actions import MOUSE_ROWS, PANEL_ROWS, key_rows

    w = opened
    QtTest.QTest.keyClick(w, QtCore.Qt.Key.Key_F1)
    QtWidgets.QApplication.processEvents()
    dlg = w._help_dialog
    assert dlg.isVisible()
    doc = dlg.browser.document()
    tables = [f for f in doc.rootFrame().childFrames()]
    assert tables, "the help is a table, not padded text"
    html = dlg.browser.toHtml()
    text = dlg.browser.toPlainText()
    rows = key_rows(w.binder.table)
    assert len(rows) >= 20
    for keys, what in rows:
        assert keys in text and what in text, (keys, what)
    for needed in ("Ctrl+P", "Ctrl+R", "Auto-advance", "RPE outliers panel"):
        assert needed in text
    for m, _ in (*MOUSE_ROWS, *PANEL_ROWS):
        assert m in text
    # feature actions (the Track menu) are in it too
    track = [s for s in w.binder.table if s.menu and "Track" in s.menu and s.shortcuts and s.help]
    for s in track:
        assert s.help in text
    assert "<table" in html or tables
    dlg.grab().save("/tmp/s13/help.png")
    dlg.close()


# ================================================================ item 4
def test_an_offset_is_named_as_the_cause_once_and_not_again_after_opening(
    window, demo, tmp_path, msgs
):
    from wingdigitizer.gui.new_project import check_spec, create_session, spec_from_paths

    paths, _ = demo
    n = paths.n_frames
    spec = spec_from_paths(
        str(tmp_path / "off.wdproj"),
        [str(d) for d in paths.camera_dirs],
        calibration=str(paths.calibration),
        points=["tip"],
        offsets=[0, 0, 2, 0],
    )
    check = check_spec(spec)
    assert not check.errors and check.n_frames == n - 2
    [w] = check.warnings
    assert w.kind == "frame_count"
    assert "the offset of cam3 (2) leaves cam3 2 frames short at the end" in w.message
    assert f"the {n - 2} frames all cameras share" in w.message
    assert "different numbers of frames" not in w.message  # the recordings are alike
    session = create_session(spec, check)
    window.set_session(session)
    QtWidgets.QApplication.processEvents()
    assert window.opened.problems == []  # no second warning once it is open
    assert [r for r in msgs if r.level in ("warning", "question")] == []


def test_compressed_videos_are_reported_once_listing_the_cameras(window, tmp_path):
    import cv2

    from wingdigitizer.digitize import Session

    videos = []
    for c in range(2):
        video = tmp_path / f"cam{c + 1}.avi"
        wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48), False)
        if not wr.isOpened():
            pytest.skip("no MJPG encoder in this OpenCV build")
        for f in range(12):
            wr.write(np.full((48, 64), 40 + f, np.uint8))
        wr.release()
        videos.append(str(video))
    s = Session(2, 12, sources=videos, points=["dot"])
    with messages.intercept(answers={"question": False}) as log:
        window.set_session(s)
    asked = [r for r in log if r.level in ("question", "warning")]
    assert len(asked) == 1, [r.text for r in asked]
    text = asked[0].text
    assert "compressed videos" in text and "cam1 (" in text and "cam2 (" in text
    assert text.count("Convert them once") == 1


# ================================================================ item 8
def test_after_auto_advance_the_previous_and_predicted_positions_are_shown(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    name = "m19"
    p, j = s.point_index(name), [str(n) for n in truth["marker_names"]].index(name)
    for c in range(s.n_cameras):  # frame 3 still to do
        s.delete(p, c, 3)
    w.nav.set_frame(2)
    w.select_point(p)
    w.advance_combo.setCurrentIndex(w.advance_combo.findData("frame"))
    assert w.auto_advance == "frame"
    QtWidgets.QApplication.processEvents()
    before = {c: s.frame_xy(2)[c, p] for c in range(s.n_cameras)}
    cam = next(c for c in range(s.n_cameras) if np.isfinite(before[c]).all())
    click(w.views[cam], *before[cam])  # re-place at frame 2, then on to frame 3
    assert w.nav.frame == 3
    QtWidgets.QApplication.processEvents()
    hints = w.motion_hints
    assert hints.hint is not None and hints.hint.from_3d.all()
    for c in range(s.n_cameras):
        true = truth["markers_uv"][c, 3, j]
        prev, pred = hints.positions(c)
        if np.isfinite(before[c]).all():
            assert np.allclose(prev, [before[c]], atol=0.05)
        assert pred.shape == (1, 2)
        # from its 3D motion over frames 0-2 (clicks of truth + 0.3 px): measured 0.48-0.92 px
        # off the truth, where the point moved 15-20 px since frame 2
        assert np.hypot(*(pred[0] - true)) < 3.0, (c, pred, true)
    other = (cam + 1) % s.n_cameras
    w.views[other].zoom_to(*truth["markers_uv"][other, 3, j], 40)
    QtWidgets.QApplication.processEvents()
    w.views[other].graphics.grab().save("/tmp/s13/motion_hint.png")
    # placed in a camera: no hint there any more
    click(w.views[cam], *truth["markers_uv"][cam, 3, j])
    QtWidgets.QApplication.processEvents()
    assert w.nav.frame == 3  # last frame: no advance
    assert len(hints.positions(cam)[1]) == 0
    # a jump shows nothing
    w.nav.set_frame(0)
    w.nav.set_frame(3)
    QtWidgets.QApplication.processEvents()
    assert hints.hint is None


# ================================================================ item 7
def test_double_clicking_a_source_cell_opens_one_chooser_for_videos_and_folders(
    qapp, demo, tmp_path
):
    from wingdigitizer.gui.new_project import NewProjectDialog
    from wingdigitizer.gui.source_dialog import SourceFileDialog

    paths, _ = demo
    dlg = NewProjectDialog(None)
    try:
        dlg.show()
        t = dlg.cameras
        rect = t.visualItemRect(t.item(2, 1))
        with messages.intercept(answers={"source": str(paths.camera_dirs[2])}) as log:
            none = QtCore.Qt.KeyboardModifier.NoModifier
            QtTest.QTest.mouseClick(t.viewport(), LEFT, none, rect.center())
            QtTest.QTest.mouseDClick(t.viewport(), LEFT, none, rect.center())
            QtWidgets.QApplication.processEvents()
        assert [r.level for r in log] == ["source"]  # one dialog, not a folder then a file
        assert "cam3" in log[0].title
        assert t.item(2, 1).text() == str(paths.camera_dirs[2])
        assert t.state() != QtWidgets.QAbstractItemView.State.EditingState
        # the placeholder of the points box reads as a hint, not as point names
        ph = dlg.points.placeholderText()
        assert ph.startswith("(") and "\n" not in ph
        dlg.grab().save("/tmp/s13/new_project.png")
    finally:
        dlg.close()
        dlg.deleteLater()
    # the chooser itself: a video with Open, a folder with "Use this folder"
    video = tmp_path / "cam1.avi"
    video.write_bytes(b"\0" * 10)
    fd = SourceFileDialog(None, "Source", str(tmp_path))
    try:
        fd.setDirectory(str(paths.camera_dirs[0]))
        fd.folder_button.click()
        assert fd.path() == str(paths.camera_dirs[0])
    finally:
        fd.deleteLater()
    fd = SourceFileDialog(None, "Source", str(tmp_path))
    try:
        fd.selectFile(str(video))
        fd.accept()
        assert fd.path() == str(video)
    finally:
        fd.deleteLater()
    _flush()


# ================================================================ item 9
def test_3d_view_has_mm_axes_a_menu_with_reset_view_and_trails(opened):
    w, s = opened, opened.session
    w.nav.set_frame(3)
    w.select_point(s.point_index("m19"))
    w.flush_pending()
    view3d = w.info_panel.view3d
    proj = view3d.projections
    texts = [a.text() for a in view3d.menu.actions()]
    assert texts[0] == "Reset view" and "Trails" in texts
    trail_texts = [a.text() for a in view3d.trail_actions.values()]
    assert trail_texts[0] == "Off" and "10 frames" in trail_texts
    for plot, (a, b) in zip(proj.plots, (("x", "y"), ("x", "z")), strict=True):
        pi = plot.getPlotItem()
        assert pi.getAxis("bottom").labelText == f"{a} (mm)"
        assert pi.getAxis("left").labelText == f"{b} (mm)"
    # trails: each point's path over the last frames, from the reconstruction
    view3d.trail_actions[10].trigger()
    QtWidgets.QApplication.processEvents()
    assert view3d.trail_frames == 10
    x, y = proj.trails[0].getData()
    p = s.point_index("m19")
    X = np.stack([s.reconstruct_frame(f).X[p] for f in range(4)])
    seg = np.stack([x, y], 1).reshape(s.n_points, 5, 2)[p, :4]  # 4 frames + a NaN break
    assert np.allclose(seg, X[:, [0, 1]])
    w.info_panel.grab().save("/tmp/s13/trails.png")
    # reset view: after zooming far in, the points are framed again
    proj.plots[0].setRange(xRange=(1000, 1001), yRange=(1000, 1001), padding=0)
    view3d.reset_action.trigger()
    (x0, x1), (y0, y1) = proj.plots[0].getPlotItem().getViewBox().viewRange()
    Xf = s.reconstruct_frame(3).X
    Xf = Xf[np.isfinite(Xf).all(1)]
    assert x0 <= Xf[:, 0].min() and Xf[:, 0].max() <= x1
    assert y0 <= Xf[:, 1].min() and Xf[:, 1].max() <= y1
    view3d.trail_actions[0].trigger()
    x, _ = proj.trails[0].getData()
    assert x is None or len(x) == 0
