"""The digitizing window, driven like a user would (offscreen Qt, pytest-qt).

Acceptance tests of issue #4: a click lands on the pixel it was aimed at
(0.05 px), two clicks triangulate to the demo's truth, undo/redo round trips,
a deliberately wrong click reaches the outlier queue and can be answered
there, and a reopened project looks as it was left. Every test fails on Qt
warnings, on a message box nobody expected, and on top-level widgets left
behind. The demo is built once per session with 6 frames (~2 s).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtGui, QtTest, QtWidgets  # noqa: E402

from wingdigitizer.digitize import Provenance, Review  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.camera_view import CameraView  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import load_project, save_project  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(90),  # a modal dialog that slipped through would hang: fail instead
    pytest.mark.qt_log_level_fail("WARNING"),
    # the offscreen platform says this about every top-level window it shows
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]

LEFT = QtCore.Qt.MouseButton.LeftButton
RIGHT = QtCore.Qt.MouseButton.RightButton
N_FRAMES = 6


# ================================================================ fixtures
@pytest.fixture(scope="session")
def demo(demo6):
    """A 6-frame demo data set (images, calibration, truth, project), built once a session."""
    from wingdigitizer.synthetic.demo import load_truth

    assert demo6.n_frames == N_FRAMES
    return demo6, load_truth(demo6.truth)


@pytest.fixture
def project(demo, tmp_path) -> Path:
    """A private copy of the demo project (sources still point at the demo images)."""
    paths, _ = demo
    return save_project(load_project(paths.project), tmp_path / "trial.wdproj")


@pytest.fixture(autouse=True)
def msgs():
    """Record message boxes instead of showing them; fail on unexpected errors/warnings.

    A test that expects a message checks it and clears the log.
    """
    with messages.intercept(answers={"question": False}) as log:
        yield log
    unexpected = [f"{r.level}: {r.title}: {r.text}" for r in log if r.level in ("error", "warning")]
    assert not unexpected, f"unexpected messages: {unexpected}"


@pytest.fixture(autouse=True)
def no_leftover_widgets(qapp):
    configure_pyqtgraph()
    before = {id(w) for w in QtWidgets.QApplication.topLevelWidgets()}
    yield
    _flush_deletes()
    left = [
        w for w in QtWidgets.QApplication.topLevelWidgets() if id(w) not in before and w.isVisible()
    ]
    assert not left, f"top-level widgets left behind: {left}"


def _flush_deletes() -> None:
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


def _close(w: QtWidgets.QWidget) -> None:
    w.close()
    w.deleteLater()
    _flush_deletes()


@pytest.fixture
def window(qapp):
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    yield w
    _close(w)


@pytest.fixture
def opened(window, project):
    assert window.open_project(project)
    QtWidgets.QApplication.processEvents()
    return window


# ================================================================= helpers
def _widget_point(view: CameraView, x: float, y: float) -> QtCore.QPoint:
    p = view.pixel_to_widget(x, y)
    return QtCore.QPoint(round(p.x()), round(p.y()))


def click(view: CameraView, x: float, y: float, button=LEFT, zoom: float | None = 8.0) -> None:
    """Click model pixel (x, y); first zoom in so that one screen pixel is < 0.05 image px."""
    if zoom is not None:
        view.zoom_to(x, y, zoom)
        QtWidgets.QApplication.processEvents()
    QtTest.QTest.mouseClick(
        view.graphics.viewport(),
        button,
        QtCore.Qt.KeyboardModifier.NoModifier,
        _widget_point(view, x, y),
    )
    QtWidgets.QApplication.processEvents()


def _mouse(view, kind, pos: QtCore.QPoint, button, buttons) -> None:
    vp = view.graphics.viewport()
    local = QtCore.QPointF(pos)
    ev = QtGui.QMouseEvent(
        kind,
        local,
        QtCore.QPointF(vp.mapToGlobal(pos)),
        button,
        buttons,
        QtCore.Qt.KeyboardModifier.NoModifier,
    )
    QtWidgets.QApplication.sendEvent(vp, ev)


def drag(view: CameraView, start, end, steps: int = 6, before_release=None) -> None:
    """Press at model pixel ``start``, move to ``end`` in steps, release there."""
    a, b = _widget_point(view, *start), _widget_point(view, *end)
    none = QtCore.Qt.MouseButton.NoButton
    _mouse(view, QtCore.QEvent.Type.MouseButtonPress, a, LEFT, LEFT)
    for k in range(1, steps + 1):
        time.sleep(0.015)  # pyqtgraph drops mouse moves closer than 10 ms apart
        p = QtCore.QPoint(
            round(a.x() + (b.x() - a.x()) * k / steps), round(a.y() + (b.y() - a.y()) * k / steps)
        )
        _mouse(view, QtCore.QEvent.Type.MouseMove, p, none, LEFT)
        QtWidgets.QApplication.processEvents()
    if before_release is not None:
        before_release()
    _mouse(view, QtCore.QEvent.Type.MouseButtonRelease, b, LEFT, none)
    QtWidgets.QApplication.processEvents()


def key(window, k, modifiers=QtCore.Qt.KeyboardModifier.NoModifier) -> None:
    QtTest.QTest.keyClick(window, k, modifiers)
    QtWidgets.QApplication.processEvents()


def visible_camera_pixels(truth, point: str, frame: int) -> dict[int, np.ndarray]:
    """Cameras that see a demo marker at ``frame``, and its true pixel in each."""
    j = [str(n) for n in truth["marker_names"]].index(point)
    vis = truth["markers_visible"][:, frame, j]
    return {c: truth["markers_uv"][c, frame, j] for c in np.flatnonzero(vis)}


def _nan_equal(a, b) -> bool:
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


# ==================================================== pixel convention (view)
def test_pixel_convention_is_centre_of_pixel(qtbot):
    """A lone bright pixel at (col 37, row 21) is drawn centred on model pixel (37, 21).

    With pyqtgraph's default item placement it would be centred on (37.5, 21.5):
    this test measures the drawing, so it fails if the -0.5 offset is lost.
    """
    img = np.zeros((48, 64), np.uint8)
    img[21, 37] = 255
    v = CameraView(0, "cam1", 64, 48)
    qtbot.addWidget(v)
    v.resize(420, 420)
    v.show()
    v.set_image(img)
    v.zoom_to(37, 21, 6)  # ~35 screen px per image px
    QtWidgets.QApplication.processEvents()
    # item coordinates of the pixel centre are (col + 0.5, row + 0.5)
    item = v.image_item.mapFromView(QtCore.QPointF(37, 21))
    assert (item.x(), item.y()) == pytest.approx((37.5, 21.5), abs=1e-9)
    shot = v.graphics.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_Grayscale8)
    w, h, bpl = shot.width(), shot.height(), shot.bytesPerLine()
    arr = np.frombuffer(shot.constBits(), np.uint8, bpl * h).reshape(h, bpl)[:, :w]
    ys, xs = np.nonzero(arr > 128)
    assert len(xs) > 100  # a block of ~35 x 35 screen pixels
    cx, cy = (xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2
    tr = v.graphics.viewportTransform().inverted()[0]  # widget -> scene, as floats
    p = v.vb.mapSceneToView(tr.map(QtCore.QPointF(cx, cy)))
    assert (p.x(), p.y()) == pytest.approx((37.0, 21.0), abs=0.05)


def test_overlay_markers_are_drawn_on_their_pixels(qtbot):
    """The '+' of a point, its name and the flag square are drawn where the model says,
    zoomed out and zoomed in (the overlay maps positions to screen pixels itself)."""
    v = CameraView(0, "cam1", 200, 150)
    qtbot.addWidget(v)
    v.resize(420, 380)
    v.show()
    v.set_image(np.zeros((150, 200), np.uint8))
    v.show_labels = False
    for centre, half in (((60.3, 40.7), 100.0), ((60.3, 40.7), 12.0)):
        v.zoom_to(*centre, half)
        v.set_points(np.array([centre]), ["a"], ["#ffff00"])
        QtWidgets.QApplication.processEvents()
        shot = v.graphics.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB32)
        w, h, bpl = shot.width(), shot.height(), shot.bytesPerLine()
        arr = np.frombuffer(shot.constBits(), np.uint8, bpl * h).reshape(h, bpl // 4, 4)[:, :w]
        yellow = (arr[..., 2] > 200) & (arr[..., 1] > 200) & (arr[..., 0] < 80)
        ys, xs = np.nonzero(yellow)
        assert len(xs) > 10
        cx, cy = (xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2
        want = v.pixel_to_widget(*centre)
        # within one screen pixel (symbols are placed on whole device pixels)
        assert abs(cx - want.x()) <= 1.0 and abs(cy - want.y()) <= 1.0
        assert 12 <= xs.max() - xs.min() + 1 <= 14  # a fixed 12 px cross at any zoom
    assert np.allclose(v.marker_positions(), [[60.3, 40.7]])
    v.show_labels = True
    v.set_points(np.array([[60.3, 40.7], [np.nan, np.nan]]), ["a", "b"], ["#ffff00"] * 2)
    assert v.labels_item.texts == ["a"]  # points not digitized here get no label


# ================================================================ digitizing
def test_click_places_observation_on_the_clicked_pixel(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    w.select_point(s.point_index("m01"))
    target = {0: np.array([347.2378, 483.6612]), 2: np.array([517.4129, 566.0457])}
    for c, uv in target.items():
        click(w.views[c], *uv)
        obs = s.observation("m01", c, 0)
        assert obs.provenance == Provenance.MANUAL and obs.review == Review.UNREVIEWED
        # measured error: <= 0.02 px (one screen pixel is ~0.04 image px at this zoom)
        assert np.abs(np.subtract(obs.xy, uv)).max() < 0.05
        assert w.nav.camera == c  # the clicked view becomes the active one
    assert s.undo_label == "Place point"


def test_two_clicks_triangulate_to_the_truth(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    frame, name = 2, "m12"
    w.nav.set_frame(frame)
    p = s.point_index(name)
    w.select_point(p)
    seen = visible_camera_pixels(truth, name, frame)
    assert len(seen) >= 3
    c1, c2, *others = sorted(seen)
    click(w.views[c1], *seen[c1])
    # after one click: an epipolar curve in every other view, through the true pixel
    for c in range(s.n_cameras):
        curves = w.views[c].epipolar_curves()
        assert len(curves) == (0 if c == c1 else 1)
    rig = s.calibration
    d = rig.epipolar_distance(c1, seen[c1], c2, seen[c2])
    assert d < 0.1
    click(w.views[c2], *seen[c2])
    X = s.reconstruct_frame(frame).X[p]
    X_true = truth["markers"][frame, [str(n) for n in truth["marker_names"]].index(name)]
    # two clicks within 0.02 px of the truth: measured 3D error ~0.002 mm (0.07 mm/px)
    assert np.linalg.norm(X - X_true) < 0.02
    # the reprojection guide appears in the cameras not clicked yet, on the true pixel
    for c in others:
        guide = w.views[c].guide_item.positions
        assert np.hypot(*(guide[0] - seen[c])) < 0.1
    # the info panel shows the 3D position
    w.flush_pending()
    assert w.info_panel.value_labels["X"].text().strip().startswith(f"{X[0]:.3f}"[:5])
    assert "2 of 4" in w.info_panel.value_labels["views"].text()


def test_drag_moves_live_and_writes_the_model_once_on_release(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    w.select_point(s.point_index("m01"))
    seen = visible_camera_pixels(truth, "m01", 0)
    c1, c2 = sorted(seen)[:2]
    click(w.views[c1], *seen[c1])
    v = w.views[c1]
    v.zoom_to(*seen[c1], 30)  # the marker is 34 screen px: the drag starts on it
    QtWidgets.QApplication.processEvents()
    start = np.array(s.observation("m01", c1, 0).xy)
    end = start + (6.0, -4.0)
    curve_before = w.views[c2].epipolar_curves()[0][0]
    seen_during = {}

    def during():
        seen_during["obs"] = s.observation("m01", c1, 0).xy
        seen_during["curve"] = w.views[c2].epipolar_curves()[0][0]

    drag(v, start, end, before_release=during)
    # while dragging, the model is untouched but the epipolar curve followed
    assert np.allclose(seen_during["obs"], start)
    assert not np.allclose(seen_during["curve"][:5, 1], curve_before[:5, 1])
    # on release: one undoable move to where the marker was dropped
    new = np.array(s.observation("m01", c1, 0).xy)
    assert np.abs(new - end).max() < 0.5  # the drop point is rounded to a screen pixel
    assert s.undo_label == "Move point"
    w.workbench.undo()  # one step undoes the whole drag
    assert np.allclose(s.observation("m01", c1, 0).xy, start)
    assert s.undo_label == "Place point"


def test_right_click_and_delete_key_remove_and_undo_redo_round_trip(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    w.select_point(s.point_index("m01"))
    before = s.xy.copy()
    seen = visible_camera_pixels(truth, "m01", 0)
    c1, c2 = sorted(seen)[:2]
    click(w.views[c1], *seen[c1])
    click(w.views[c2], *seen[c2])
    click(w.views[c1], *seen[c1], button=RIGHT)  # right click removes it in that camera
    assert s.observation("m01", c1, 0).xy is None
    w.nav.set_camera(c2)
    key(w, QtCore.Qt.Key.Key_Delete)  # Delete removes it in the active camera
    assert s.observation("m01", c2, 0).xy is None
    after = s.xy.copy()
    assert _nan_equal(after, before)
    for _ in range(4):
        key(w, QtCore.Qt.Key.Key_Z, QtCore.Qt.KeyboardModifier.ControlModifier)
    assert _nan_equal(s.xy, before) and not s.can_undo
    for _ in range(2):
        key(
            w,
            QtCore.Qt.Key.Key_Z,
            QtCore.Qt.KeyboardModifier.ControlModifier | QtCore.Qt.KeyboardModifier.ShiftModifier,
        )
    assert s.observation("m01", c1, 0).xy is not None
    assert s.observation("m01", c2, 0).xy is not None
    for _ in range(2):
        key(w, QtCore.Qt.Key.Key_Y, QtCore.Qt.KeyboardModifier.ControlModifier)
    assert _nan_equal(s.xy, after) and not s.can_redo
    assert w.act["undo"].isEnabled() and not w.act["redo"].isEnabled()


def test_auto_advance_next_camera_and_next_frame(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    w.select_point(s.point_index("m01"))
    seen = visible_camera_pixels(truth, "m01", 0)
    c1 = sorted(seen)[0]
    w.advance_combo.setCurrentIndex(w.advance_combo.findData("camera"))
    click(w.views[c1], *seen[c1])
    assert w.nav.camera == (c1 + 1) % 4 and w.nav.frame == 0
    w.advance_combo.setCurrentIndex(w.advance_combo.findData("frame"))
    click(w.views[c1], *seen[c1])
    assert w.nav.frame == 1


def test_keyboard_steps_frames_and_space_plays(opened):
    w = opened
    Key = QtCore.Qt.Key
    shift = QtCore.Qt.KeyboardModifier.ShiftModifier
    w.big_step = 3
    for k, mod, expect in (
        (Key.Key_F, None, 1),
        (Key.Key_Right, None, 2),
        (Key.Key_B, None, 1),
        (Key.Key_Left, None, 0),
        (Key.Key_F, shift, 3),
        (Key.Key_B, shift, 0),
        (Key.Key_PageDown, None, 3),
        (Key.Key_PageUp, None, 0),
        (Key.Key_End, None, N_FRAMES - 1),
        (Key.Key_Home, None, 0),
    ):
        key(w, k, mod or QtCore.Qt.KeyboardModifier.NoModifier)
        assert w.nav.frame == expect, (k, mod)
        assert w.slider.value() == expect and w.frame_spin.value() == expect
    assert (
        "frame 1 of 6" in w.frame_label.text()
    )  # shown 1-based (issue #13) and "0.000 ms" in w.time_label.text()
    key(w, Key.Key_Space)
    assert w.playing
    deadline = time.monotonic() + 5
    while w.nav.frame < 2 and time.monotonic() < deadline:
        QtWidgets.QApplication.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 20)
    key(w, Key.Key_Space)
    assert not w.playing and w.nav.frame >= 2
    assert w.time_label.text() == f"t = {1000 * w.nav.frame / 974:.3f} ms"


# =================================================================== outliers
def test_playback_waits_for_read_ahead_without_losing_a_frame_interval(opened, monkeypatch):
    """A frame that is not decoded yet is looked for again after a few ms, not a whole
    frame interval later; once shown, the next is due one interval on. (Logic only: the
    rate itself is measured in tests/benchmarks/bench_gui.py.)"""
    w = opened
    w.nav.set_frame(0)
    w.fps_spin.setValue(2)  # 500 ms per frame
    w.play()
    cache = w.opened.sync.cache
    real_peek = cache.peek
    monkeypatch.setattr(cache, "peek", lambda c, f: None)  # nothing decoded yet
    stalls = w.play_stalls
    due = w.playback._due = time.perf_counter()  # as when the timer fires: frame 1 is due now
    w.playback._tick()
    assert w.nav.frame == 0 and w.play_stalls == stalls + 1 and w.playing
    assert w.playback.timer.interval() == w.playback.RETRY_MS
    monkeypatch.setattr(cache, "peek", real_peek)
    for c in range(w.session.n_cameras):
        cache.get(c, w.opened.sync.camera_frame(c, 1))  # now it is there
    t0 = time.perf_counter()
    w.playback._tick()
    t1 = time.perf_counter()
    assert w.nav.frame == 1 and w.playback.timer.isActive()
    # Frame 2 is due one interval after frame 1 was (not after the retry), unless frame 1
    # came later than that (a loaded machine): then from when it came. The timer waits from
    # the end of the tick to then (measured around the tick: no wall-clock bound).
    if t0 < due + 0.5:
        assert w.playback._due == pytest.approx(due + 0.5, abs=1e-9)
    else:
        assert t0 <= w.playback._due <= t1
    left_ms = 1000.0 * (w.playback._due - t1), 1000.0 * (w.playback._due - t0)
    assert max(0, round(left_ms[0])) <= w.playback.timer.interval() <= max(0, round(left_ms[1]))
    w.stop()
    assert not w.playing and not w.playback.timer.isActive()
    w.playback._tick()  # a tick already queued when the user stopped does nothing
    assert w.nav.frame == 1


def test_wrong_click_enters_the_outlier_queue_and_is_answered_there(opened, demo):
    _, truth = demo
    w, s = opened, opened.session
    frame, name = 1, "m01"
    w.nav.set_frame(frame)
    p = s.point_index(name)
    w.select_point(p)
    seen = visible_camera_pixels(truth, name, frame)
    cams = sorted(seen)
    assert len(cams) >= 3
    wrong = cams[-1]
    for c in cams[:-1]:
        click(w.views[c], *seen[c])
    click(w.views[wrong], *(seen[wrong] + (12.0, 0.0)))  # a wrong click, 12 px off
    w.flush_pending()
    q = w.outliers_panel.queue
    assert q, "the wrong click should be flagged"
    assert (q[0].frame, q[0].point, q[0].camera) == (frame, p, wrong)
    assert q[0].rpe > s.rpe_threshold_px
    assert w.outliers_panel.count.text().endswith(f"outlier{'s' if len(q) > 1 else ''}")
    # flagged in its view: a red square on the wrong observation
    flags = w.views[wrong].flag_item.positions
    assert (np.hypot(*(flags - seen[wrong] - (12.0, 0.0)).T) < 0.05).any()
    # choosing the entry jumps there
    w.nav.set_frame(0)
    w.nav.set_camera(0)
    w.outliers_panel.choose(0)
    assert (w.nav.frame, w.nav.point, w.nav.camera) == (frame, p, wrong)
    # accept: leaves the queue (and undo brings it back)
    w.outliers_panel.accept_button.click()
    w.flush_pending()
    assert all((o.frame, o.point, o.camera) != (frame, p, wrong) for o in w.outliers_panel.queue)
    assert s.observation(p, wrong, frame).review == Review.ACCEPTED
    w.workbench.undo()
    w.flush_pending()
    assert (w.outliers_panel.queue[0].camera, w.outliers_panel.queue[0].point) == (wrong, p)
    # re-place: zooms in on where the other cameras put it; the next click fixes it
    w.outliers_panel.choose(0)
    w.outliers_panel.replace_button.click()
    assert w.views[wrong].zoom_percent() > 300
    click(w.views[wrong], *seen[wrong])
    w.flush_pending()
    assert not any(o.point == p and o.frame == frame for o in w.outliers_panel.queue)
    # threshold spin box writes the session (and an absurdly low one flags everything)
    w.outliers_panel.threshold.setValue(0.0)
    assert s.rpe_threshold_px == 0.0
    w.flush_pending()
    assert len(w.outliers_panel.queue) > 0
    # delete from the queue
    o = w.outliers_panel.queue[0]
    w.outliers_panel.choose(0)
    w.outliers_panel.delete_button.click()
    assert s.observation(o.point, o.camera, o.frame).xy is None


# =========================================================== project round trip
def test_reopened_project_restores_data_and_view_state(qapp, project, demo):
    _, truth = demo
    w = MainWindow(autosave_interval_s=0.05)
    w.resize(1600, 1000)
    w.show()
    try:
        assert w.open_project(project)
        s = w.session
        w.select_point(s.point_index("m01"))
        seen = visible_camera_pixels(truth, "m01", 0)
        for c in sorted(seen)[:2]:
            click(w.views[c], *seen[c])
        w.nav.set_frame(3)
        w.select_point(s.point_index("m20"))
        w.nav.set_camera(1)
        w.views[1].zoom_to(600.0, 250.0, 40.0)
        w.set_view_levels(2, w.views[2].levels.__class__(30, 180, 1.6))
        w.advance_combo.setCurrentIndex(w.advance_combo.findData("frame"))
        QtWidgets.QApplication.processEvents()
        ranges = [v.view_range() for v in w.views]
        sizes = [(v.vb.width(), v.vb.height()) for v in w.views]
        levels = [v.levels.as_dict() for v in w.views]
        xy = s.xy.copy()
        deadline = time.monotonic() + 5  # the autosaver writes the edits meanwhile
        while s.dirty and time.monotonic() < deadline:
            QtWidgets.QApplication.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 20)
        assert not s.dirty
    finally:
        _close(w)  # flushes the view state
    w2 = MainWindow(autosave_interval_s=None)
    w2.resize(1600, 1000)
    w2.show()
    try:
        assert w2.open_project(project)
        QtWidgets.QApplication.processEvents()
        s2 = w2.session
        assert _nan_equal(s2.xy, xy)
        assert (w2.nav.frame, s2.point_names[w2.nav.point], w2.nav.camera) == (3, "m20", 1)
        assert w2.auto_advance == "frame"
        # the same layout: digitizing (longer numbers in the panels) must not squeeze views
        assert [(v.vb.width(), v.vb.height()) for v in w2.views] == sizes
        for v, rng, lv in zip(w2.views, ranges, levels, strict=True):
            assert np.allclose(v.view_range(), rng, atol=1e-3)
            assert v.levels.as_dict() == lv
        assert w2.views[1].zoom_percent() > 300
        assert not s2.can_undo  # a reopened project starts a new history
    finally:
        _close(w2)


def test_missing_source_is_reported_and_can_be_located(window, demo, tmp_path, msgs):
    paths, _ = demo
    moved = tmp_path / "cam3_moved"
    shutil.copytree(paths.camera_dirs[2], moved)
    s = load_project(paths.project)
    s.set_source(2, tmp_path / "nowhere" / "cam3")
    proj = save_project(s, tmp_path / "missing.wdproj")
    xy = s.xy.copy()
    assert window.open_project(proj)
    assert [r.level for r in msgs] == ["warning"]
    assert "cam3" in msgs[0].text and "not found" in msgs[0].text
    msgs.clear()
    assert _nan_equal(window.session.xy, xy)  # nothing lost
    assert (
        window.views[2].frame is None
        and "not found" in window.views[2]._placeholder.textItem.toPlainText()
    )
    assert window.views[0].frame is not None
    window.nav.set_camera(2)
    with messages.intercept(answers={"directory": str(moved)}):
        window.project.locate_source()
    assert window.opened.available(2) and window.views[2].frame is not None
    assert Path(window.session.sources[2]) == moved


def test_opening_a_file_that_is_not_a_project_says_so(opened, tmp_path, msgs):
    bad = tmp_path / "notes.wdproj"
    bad.write_text("not hdf5")
    before = opened.session
    assert not opened.open_project(bad)
    assert [r.level for r in msgs] == ["error"] and "notes.wdproj" in msgs[0].text
    msgs.clear()
    assert opened.session is before  # the open project stays


def test_new_project_dialog_checks_before_creating(qapp, demo, tmp_path, msgs):
    from wingdigitizer.gui.new_project import NewProjectDialog, ProjectSpec
    from wingdigitizer.synthetic import hoverfly_rig, locust_rig

    paths, _ = demo
    dlg = NewProjectDialog(None)
    try:
        spec = ProjectSpec(
            str(tmp_path / "new.wdproj"),
            ["cam1", "cam2", "cam3", "cam4"],
            [str(d) for d in paths.camera_dirs],
            [0, 0, 0, 0],
            974.0,
            str(paths.calibration),
            "hindwing: tip\nhindwing: m01\nbody: head",
        )
        # a calibration for other image sizes (hoverfly rig: 1024 x 512 everywhere)
        from wingdigitizer import save_calibration

        wrong = save_calibration(hoverfly_rig(), tmp_path / "hoverfly.json")
        dlg.set_spec(ProjectSpec(**{**spec.__dict__, "calibration_path": str(wrong)}))
        assert not dlg.try_create()
        assert msgs[-1].level == "error" and "1280x512" in msgs[-1].text
        assert dlg.points.toPlainText() == spec.points_text  # the form is kept
        # a calibration with 2 cameras for 4 sources
        two = save_calibration(locust_rig().subset([0, 1]), tmp_path / "two.json")
        dlg.set_spec(ProjectSpec(**{**spec.__dict__, "calibration_path": str(two)}))
        assert not dlg.try_create() and "2 cameras" in msgs[-1].text
        # an unreadable video
        junk = tmp_path / "junk.avi"
        junk.write_bytes(b"\x00" * 1000)
        dlg.set_spec(ProjectSpec(**{**spec.__dict__, "sources": [str(junk)] + spec.sources[1:]}))
        assert not dlg.try_create() and "junk.avi" in msgs[-1].text
        # different frame counts: asks; "no" keeps the dialog open
        short = tmp_path / "short"
        short.mkdir()
        for f in range(N_FRAMES - 2):
            shutil.copy(paths.frame_path(3, f), short)
        dlg.set_spec(ProjectSpec(**{**spec.__dict__, "sources": spec.sources[:3] + [str(short)]}))
        assert not dlg.try_create()
        assert msgs[-1].level == "question" and "different numbers of frames" in msgs[-1].text
        assert not (tmp_path / "new.wdproj").exists()
        msgs.clear()
        # yes: created with the frames all cameras share
        with messages.intercept(answers={"question": True}):
            assert dlg.try_create()
        assert dlg.session.n_frames == N_FRAMES - 2
        assert dlg.session.point_names == ("tip", "m01", "head")
        assert (tmp_path / "new.wdproj").is_file()
    finally:
        _close(dlg)


def test_new_project_opens_in_the_window(window, demo, tmp_path):
    from wingdigitizer.gui.new_project import create_session, spec_from_paths

    paths, _ = demo
    spec = spec_from_paths(
        str(tmp_path / "fresh.wdproj"),
        [str(d) for d in paths.camera_dirs],
        calibration=str(paths.calibration),
        points=["tip", "m01"],
        fps=974,
    )
    window.set_session(create_session(spec))
    assert window.stack.currentIndex() == 1 and len(window.views) == 4
    assert window.point_combo.count() == 2 and window.session.n_frames == N_FRAMES


# ============================================================== points, files
def test_points_add_rename_delete_and_import(opened, tmp_path):
    w, s = opened, opened.session
    n = s.n_points
    with messages.intercept(answers={"text": "forewing: fw_tip"}):
        w.add_point_dialog()
    assert s.point_names[-1] == "fw_tip" and s.point_groups[-1] == "forewing"
    assert w.nav.point == n and w.points_panel.model.rowCount() == n + 1
    with messages.intercept(answers={"text": "fw_apex"}):
        w.rename_point_dialog()
    assert s.point_names[-1] == "fw_apex"
    assert w.point_combo.currentText().startswith(f"{n + 1}. fw_apex")
    names = tmp_path / "names.txt"
    names.write_text("body: head\nbody: abdomen\nfw_apex\n")
    with messages.intercept(answers={"open": str(names)}):
        w.import_point_names()
    assert s.point_names[-2:] == ("head", "abdomen")
    w.select_point(s.point_index("head"))
    with messages.intercept(answers={"question": True}):
        w.delete_point()
    assert "head" not in s.point_names
    # selecting a row in the table selects the point
    w.points_panel.table.selectRow(2)
    assert w.nav.point == 2
    # the coverage map jumps to (frame, point)
    w.points_panel.coverage.jumpRequested.emit(4, 5)
    assert (w.nav.frame, w.nav.point) == (4, 5)


def test_dltdv_export_and_import_through_the_menu(opened, demo, tmp_path, qtbot):
    paths, _ = demo
    w, s = opened, opened.session
    target = tmp_path / "trial01_xypts.csv"
    with messages.intercept(answers={"save": str(target)}):
        w.act["export"].trigger()
        assert w.job_panel.isVisible() or w.job_panel.job is None
        qtbot.waitUntil(lambda: not w.jobs, timeout=10000)
    for kind in ("xypts", "xyzpts", "xyzres", "offsets"):
        assert (tmp_path / f"trial01_{kind}.csv").is_file()
    xy = s.xy.copy()
    # the same project with its observations removed imports them back
    fresh = load_project(paths.project)
    c, f, p = np.nonzero(np.isfinite(fresh.xy[..., 0]))
    fresh.set_many(p, c, f, np.full((len(c), 2), np.nan), provenance="none")
    fresh.clear_history()
    w.set_session(fresh)
    assert w.session.n_observations() == 0
    with messages.intercept(answers={"open": str(target)}):
        w.act["import"].trigger()
    assert np.allclose(w.session.xy, xy, equal_nan=True, atol=1e-6)
    w.workbench.undo()
    assert w.session.n_observations() == 0


def test_slow_video_is_offered_conversion_in_a_worker_with_progress(window, tmp_path, qtbot):
    import cv2

    from wingdigitizer.digitize import Session

    video = tmp_path / "cam1.avi"
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48), False)
    if not wr.isOpened():
        pytest.skip("no MJPG encoder in this OpenCV build")
    for f in range(40):
        img = np.full((48, 64), 40, np.uint8)
        cv2.circle(img, (10 + f, 24), 4, 220, -1)
        wr.write(img)
    wr.release()
    s = Session(1, 40, sources=[str(video)], points=["dot"])
    save_project(s, tmp_path / "video.wdproj")
    s = load_project(tmp_path / "video.wdproj")
    with messages.intercept(answers={"question": True}) as log:
        window.set_session(s)
        assert any(r.level == "question" and "compressed video" in r.text for r in log)
        assert window.jobs and window.job_panel.isVisible()
        assert window.job_panel.cancel_button.isEnabled()
        qtbot.waitUntil(lambda: not window.jobs, timeout=20000)
    QtWidgets.QApplication.processEvents()
    assert window.session.sources[0].endswith("cam1.npy")
    assert not window.job_panel.isVisible()
    window.nav.set_frame(30)
    assert window.views[0].frame is not None and window.views[0].frame[24, 40] > 200


def test_a_job_can_be_cancelled_from_the_status_bar(window, qtbot):
    from wingdigitizer.errors import check_cancel
    from wingdigitizer.gui.jobs import Job

    def slow(*, progress=None, cancel=None):
        for k in range(500):
            progress(k / 500, f"step {k}")
            check_cancel(cancel)
            time.sleep(0.01)
        return "finished"

    job = Job("Slow job", slow)
    with qtbot.waitSignal(job.cancelled, timeout=10000):
        window.run_job(job)
        qtbot.waitUntil(lambda: window.job_panel.bar.value() > 0, timeout=5000)
        window.job_panel.cancel_button.click()
    qtbot.waitUntil(lambda: not window.jobs, timeout=5000)
    assert job.was_cancelled and job.result is None and not window.job_panel.isVisible()


def test_the_job_panel_follows_the_next_job_and_hides_after_the_last(window, qtbot):
    import threading

    from wingdigitizer.gui.jobs import Job

    release = threading.Event()

    def quick(*, progress=None, cancel=None):
        return "quick"

    def held(*, progress=None, cancel=None):
        progress(0.5, "waiting")
        release.wait(10)
        return "held"

    slow = Job("Held job", held)
    fast = Job("Quick job", quick)
    window.run_job(fast)  # tracked by the panel
    window.run_job(slow)
    qtbot.waitUntil(lambda: fast not in window.jobs, timeout=5000)
    # the finished job is forgotten on the GUI thread and the panel shows the one still running
    assert window.jobs == {slow} and window.job_panel.job is slow
    assert window.job_panel.isVisible()
    release.set()
    qtbot.waitUntil(lambda: not window.jobs, timeout=5000)
    assert window.job_panel.job is None and not window.job_panel.isVisible()
    assert (fast.result, slow.result) == ("quick", "held")


# ===================================================================== looks
def test_display_levels_gamma_and_3d_fallback(opened):
    w = opened
    v = w.views[0]
    w.nav.set_camera(0)
    w.display_panel.gamma.setValue(2.0)
    assert v.levels.gamma == 2.0 and v.image_item.lookup_table()[64] > 64  # brighter
    w.display_panel.black.setValue(60)
    assert v.levels.black == 60
    w.display_panel.auto_button.click()
    assert v.levels.black < 60 and v.levels.gamma == 2.0
    # offscreen has no OpenGL: the panel says so and shows projections instead
    view3d = w.info_panel.view3d
    assert not view3d.gl_available and "unavailable" in view3d.notice.text()
    assert view3d.projections is not None
    assert len(view3d.projections.scatters[0]) >= 5  # the demo's digitized points


def test_screenshot_renders_the_window_in_process_and_from_the_cli(project, tmp_path):
    from wingdigitizer.gui.app import run_gui

    png = tmp_path / "shot.png"
    assert run_gui(project, screenshot=png) == 0
    img = QtGui.QImage(str(png))
    assert img.width() >= 1200 and img.height() >= 800
    # the command line, in a fresh process (as the user runs it)
    png2 = tmp_path / "cli.png"
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from wingdigitizer.cli.gui import add_parsers; "
            "import argparse; p = argparse.ArgumentParser(); "
            "add_parsers(p.add_subparsers()); a = p.parse_args(sys.argv[1:]); "
            "sys.exit(a.func(a))",
            "gui",
            str(project),
            "--screenshot",
            str(png2),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**__import__("os").environ, "QT_QPA_PLATFORM": "offscreen"},
    )
    assert r.returncode == 0, r.stderr
    assert png2.is_file() and "wrote" in r.stdout


def test_twelve_bit_frames_get_levels_in_camera_counts(window, tmp_path, qtbot):
    import cv2

    from wingdigitizer.digitize import Session

    folder = tmp_path / "cam12"
    folder.mkdir()
    yy, xx = np.mgrid[0:60, 0:80]
    for f in range(3):
        img = (xx * 50 + f).astype(np.uint16)  # 0 .. 3952: 12-bit data in 16-bit files
        cv2.imwrite(str(folder / f"f{f:03d}.png"), img)
    s = Session(1, 3, sources=[str(folder)], points=["a"])
    proj = save_project(s, tmp_path / "twelve.wdproj")
    assert window.open_project(proj)
    v = window.views[0]
    assert v.frame.dtype == np.uint16 and v.frame.max() > 255
    assert 255 < v.levels.white <= 4095 and v.levels.black >= 0
    assert window.display_panel.white.maximum() == 4095
    assert "12-bit" in window.display_panel.title.text()
    # the cursor readout shows raw counts
    window._on_cursor(0, 40.0, 10.0)
    assert "value 2000" in window.cursor_label.text()
    # the reconstruction job runs in the background (no calibration here: nothing to run)
    assert window.reconstruct_all() is None


def test_a_project_without_points_or_calibration_still_works(window, tmp_path, demo):
    from wingdigitizer.digitize import Session

    paths, _ = demo
    s = Session(2, N_FRAMES, sources=[str(d) for d in paths.camera_dirs[:2]])
    assert window.open_project(save_project(s, tmp_path / "bare.wdproj"))
    click(window.views[0], 100.0, 100.0)
    assert window.session.n_observations() == 0
    assert "Add a point first" in window.statusBar().currentMessage()
    assert not window.act["reconstruct"].isEnabled()
    with messages.intercept(answers={"text": "tip"}):
        window.add_point_dialog()
    click(window.views[1], 100.25, 200.5)
    assert window.session.observation("tip", 1, 0).xy == pytest.approx((100.25, 200.5), abs=0.05)
    window.flush_pending()
    assert window.info_panel.value_labels["err"].text() == "no calibration"


def test_the_demo_is_built_in_a_worker_behind_a_progress_dialog(window, tmp_path):
    from wingdigitizer.gui.app import build_demo_with_progress

    path = build_demo_with_progress(window, tmp_path / "demo", n_frames=4)
    assert path is not None and path.name == "demo.wdproj"
    assert window.open_project(path)
    assert window.session.n_frames == 4 and len(window.views) == 4
