"""Outline mode in the window (issue #11), driven with mouse and keys (offscreen, pytest-qt).

On the demo: 10 outline points are clicked on the wing's edge in cam1, each accepted with
Enter; their matches in the other cameras land on the demo's true outline; Tab and a drag
change a match; Undo takes a point back; the frame after is proposed from the 3D points;
without a calibration the mode is disabled and says why; strokes that miss the edge
(issue 22) are refused or snap onto it, and a doubtful click is flagged in the review queue
with its reason (issue 19, fault 14). A screenshot of the window in
outline mode is saved to ``$WINGDIGITIZER_SCREENSHOTS`` (default the test's tmp folder).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtGui, QtTest, QtWidgets  # noqa: E402

from wingdigitizer.digitize import Provenance  # noqa: E402
from wingdigitizer.digitize.observations import Review  # noqa: E402
from wingdigitizer.digitize.session import Session  # noqa: E402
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

LEFT = QtCore.Qt.MouseButton.LeftButton
N_FRAMES = 3


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from wingdigitizer.synthetic.demo import build_demo, load_truth

    paths = build_demo(tmp_path_factory.mktemp("outline_demo"), n_frames=N_FRAMES, workers=1)
    return paths, load_truth(paths.truth)


@pytest.fixture(autouse=True)
def msgs():
    with messages.intercept(answers={"question": False}) as log:
        yield log
    bad = [f"{r.level}: {r.title}: {r.text}" for r in log if r.level in ("error", "warning")]
    assert not bad, f"unexpected messages: {bad}"


@pytest.fixture
def window(qapp, demo, tmp_path):
    configure_pyqtgraph()
    paths, _ = demo
    project = save_project(load_project(paths.project), tmp_path / "outline.wdproj")
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    assert w.open_project(project)
    QtWidgets.QApplication.processEvents()
    yield w
    w.close()
    w.deleteLater()
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


def _wait_frames(w) -> None:
    deadline = time.monotonic() + 60  # generous: a loaded machine decodes slowly
    while any(v.frame is None for v in w.views) and time.monotonic() < deadline:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    assert all(v.frame is not None for v in w.views)


def _point(view, x, y) -> QtCore.QPoint:
    p = view.pixel_to_widget(x, y)
    return QtCore.QPoint(round(p.x()), round(p.y()))


def click(view, x, y) -> None:
    QtTest.QTest.mouseClick(
        view.graphics.viewport(), LEFT, QtCore.Qt.KeyboardModifier.NoModifier, _point(view, x, y)
    )
    QtWidgets.QApplication.processEvents()


def _mouse(view, kind, pos, button, buttons) -> None:
    vp = view.graphics.viewport()
    ev = QtGui.QMouseEvent(
        kind,
        QtCore.QPointF(pos),
        QtCore.QPointF(vp.mapToGlobal(pos)),
        button,
        buttons,
        QtCore.Qt.KeyboardModifier.NoModifier,
    )
    QtWidgets.QApplication.sendEvent(vp, ev)


def drag(view, start, end, steps=6) -> None:
    a, b = _point(view, *start), _point(view, *end)
    none = QtCore.Qt.MouseButton.NoButton
    _mouse(view, QtCore.QEvent.Type.MouseButtonPress, a, LEFT, LEFT)
    for k in range(1, steps + 1):
        p = QtCore.QPoint(
            round(a.x() + (b.x() - a.x()) * k / steps), round(a.y() + (b.y() - a.y()) * k / steps)
        )
        _mouse(view, QtCore.QEvent.Type.MouseMove, p, none, LEFT)
        QtWidgets.QApplication.processEvents()
    _mouse(view, QtCore.QEvent.Type.MouseButtonRelease, b, LEFT, none)
    QtWidgets.QApplication.processEvents()


def key(w, k) -> None:
    QtTest.QTest.keyClick(w, k)
    QtWidgets.QApplication.processEvents()


def _edge_clicks(truth, frame, n=10):
    """n true outline pixels in cam1, spread along the outline, seen by every camera."""
    vis = truth["outline_visible"][:, frame].all(0)
    ow = truth["outline_wing"]
    away = (np.linalg.norm(ow - truth["tip_wing"], axis=1) > 4) & (ow[:, 0] > 4)
    idx = np.flatnonzero(vis & away)
    pick = idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]
    return pick, truth["outline_uv"][0, frame, pick]


def _dist_to_outline(xy, outline_uv):
    poly = np.concatenate([outline_uv, outline_uv[:1]])
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - xy, axis=1)))


def test_ten_outline_points_with_mouse_and_keys(window, demo, tmp_path):
    w = window
    paths, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    assert mode.action.isEnabled()
    key(w, QtCore.Qt.Key.Key_O)
    assert mode.active
    cam1 = w.views[0]
    n_before = w.session.n_points
    pick, clicks = _edge_clicks(truth, 0)
    rng = np.random.default_rng(7)
    shot = None
    flagged = []
    for j, (x, y) in enumerate(clicks + rng.normal(0, 0.3, clicks.shape)):
        cam1.zoom_to(x, y, 60)
        QtWidgets.QApplication.processEvents()
        click(cam1, x, y)
        assert mode.pending is not None, w.statusBar().currentMessage()
        drawn = [mode.view_state(k) for k in range(4)]
        assert drawn[0]["match"] is not None  # the snapped click
        assert all(d["curve_points"] > 10 for d in drawn[1:])  # a curve in every other view
        if j == 4:
            for v in w.views:  # frame the wing around each view's match
                c = mode.pending.views[v.index].xy
                if np.isfinite(c).all():
                    v.zoom_to(float(c[0]), float(c[1]), 110)
            QtWidgets.QApplication.processEvents()
            shot = Path(os.environ.get("WINGDIGITIZER_SCREENSHOTS", tmp_path)) / "outline_mode.png"
            shot.parent.mkdir(parents=True, exist_ok=True)
            w.grab().save(str(shot))
        flagged.append({v.camera for v in mode.pending.views if v.flag})
        key(w, QtCore.Qt.Key.Key_Return)
        assert mode.pending is None
    s = w.session
    outline = [i for i, p in enumerate(s.points) if p.kind == "outline"]
    assert len(outline) == 10 and s.n_points == n_before + 10
    xy = s.frame_xy(0)
    errs = []
    for p, fl in zip(outline, flagged, strict=True):
        assert s.observation(p, 0, 0).provenance == Provenance.MANUAL
        seen = [c for c in range(1, 4) if np.isfinite(xy[c, p]).all()]
        assert len(seen) >= 2
        for c in seen:
            assert s.observation(p, c, 0).provenance == Provenance.EPIPOLAR
            if c not in fl:  # flagged ones were drawn as flagged: the user checks them
                errs.append(_dist_to_outline(xy[c, p], truth["outline_uv"][c, 0]))
    # The trusted matches are on the true outline: measured median 0.1 px (the distance to
    # the outline, not along the epipolar curve); at most one is off it (measured 0-1).
    errs = np.array(errs)
    assert len(errs) >= 20
    assert np.median(errs) < 0.3 and np.sum(errs > 2.0) <= 1
    # How long the 10 points take is measured in tests/benchmarks/bench_outline.py, not
    # asserted here (a wall-clock limit fails on a busy machine).
    # Undo: the last point's observations, then the point itself.
    QtTest.QTest.keySequence(w, QtGui.QKeySequence("Ctrl+Z"))
    QtWidgets.QApplication.processEvents()
    assert s.n_points == n_before + 10 and not np.isfinite(s.frame_xy(0)[:, outline[-1]]).any()
    QtTest.QTest.keySequence(w, QtGui.QKeySequence("Ctrl+Z"))
    QtWidgets.QApplication.processEvents()
    assert s.n_points == n_before + 9 and "o10" not in s.point_names
    assert shot is not None and shot.stat().st_size > 10000


def test_tab_drag_escape_and_the_next_frame(window, demo):
    w = window
    paths, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    mode.action.trigger()
    pick, clicks = _edge_clicks(truth, 0, 4)
    cam1 = w.views[0]
    # Tab: the view under the cursor cycles to its next candidate.
    x, y = clicks[1]
    cam1.zoom_to(x, y, 60)
    click(cam1, x, y)
    m = mode.pending
    k = next(v.camera for v in m.views[1:] if v.found and len(v.candidates) >= 2)
    mode.hover_camera = k  # the cursor is over view k (offscreen there is no real cursor)
    key(w, QtCore.Qt.Key.Key_Tab)
    assert mode.pending.views[k].chosen == 1
    assert mode.view_state(k)["match"] != pytest.approx(tuple(m.views[k].xy))
    # Drag the match in view k by hand.
    view = w.views[k]
    start = mode.pending.views[k].xy
    view.zoom_to(*start, 40)
    QtWidgets.QApplication.processEvents()
    drag(view, start, start + [4.0, 3.0])
    np.testing.assert_allclose(mode.pending.views[k].xy, start + [4.0, 3.0], atol=0.3)
    key(w, QtCore.Qt.Key.Key_Escape)
    assert mode.pending is None
    # Accept all four on frame 0, go to frame 1 and propose them.
    for x, y in clicks:
        cam1.zoom_to(x, y, 60)
        click(cam1, x, y)
        key(w, QtCore.Qt.Key.Key_Return)
    s = w.session
    outline = [i for i, p in enumerate(s.points) if p.kind == "outline"]
    assert len(outline) == 4
    w.nav.set_frame(1)
    _wait_frames(w)
    QtWidgets.QApplication.processEvents()
    QtTest.QTest.keyClick(w, QtCore.Qt.Key.Key_O, QtCore.Qt.KeyboardModifier.ShiftModifier)
    QtWidgets.QApplication.processEvents()
    xy1 = s.frame_xy(1)
    proposed = [p for p in outline if np.isfinite(xy1[:, p]).all(1).sum() >= 3]
    assert len(proposed) >= 3  # measured 4 of 4
    for p in proposed:
        c = 2
        if np.isfinite(xy1[c, p]).all():
            assert _dist_to_outline(xy1[c, p], truth["outline_uv"][c, 1]) < 1.0


def test_disabled_without_calibration(window, msgs):
    w = window
    s = w.session
    bare = Session(s.n_cameras, s.n_frames, camera_names=s.camera_names)
    w.set_session(bare)
    assert any("no video" in r.text for r in msgs)  # the window says the sources are unset
    msgs.clear()
    w.outline_mode.refresh_state()
    a = w.outline_mode.action
    assert not a.isEnabled()
    assert "needs a calibration" in a.toolTip()
    key(w, QtCore.Qt.Key.Key_O)
    assert not w.outline_mode.active


def test_drawing_along_the_outline_places_ten_points(window, demo):
    w = window
    paths, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    key(w, QtCore.Qt.Key.Key_O)
    pick, _ = _edge_clicks(truth, 0, 20)
    uv = truth["outline_uv"][0, 0]
    a, b = uv[pick[12]], uv[pick[12] + 8]  # ~25 px apart along the trailing edge
    cam1 = w.views[0]
    cam1.zoom_to(*(0.5 * (a + b)), 40)
    QtWidgets.QApplication.processEvents()
    drag(cam1, a, b, steps=10)
    assert len(mode.drawn) >= 10 and mode.pending is None
    key(w, QtCore.Qt.Key.Key_Return)
    s = w.session
    outline = [i for i, p in enumerate(s.points) if p.kind == "outline"]
    assert len(outline) >= 8  # measured 10: each spaced point snapped and matched
    xy = s.frame_xy(0)
    ref = np.array([xy[0, p] for p in outline])
    gaps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    assert np.all(gaps > 0.5)  # spread along the drawing, not piled up
    assert max(_dist_to_outline(p, uv) for p in ref) < 1.0  # snapped onto the edge


@pytest.fixture(scope="module")
def backgrounds():
    """Each camera's background model of the demo, as the window builds it, from 9 frames
    spread over the demo's 150 (the test project has 3 frames, too few for one)."""
    from wingdigitizer.synthetic.demo import demo_scene
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.synthetic.scene_render import SceneRenderer
    from wingdigitizer.tracking.outline_silhouette import background_model

    r = SceneRenderer(demo_scene(), locust_rig())
    per = [r.render_frame(int(f)) for f in np.linspace(0, 149, 9).round()]
    return [background_model([p[k] for p in per]) for k in range(4)]


# ---- Strokes and clicks that miss the edge (issue 22; issue 19, fault 14). With each
# camera's background model a stroke drawn ~20 px inside the margin stores nothing (every
# spaced point is refused: no wing outline within 4 px, the status says so); a stroke 2 px
# outside snaps onto it. Without one, a click on a vein inside the wing is stored but its
# clicked view is flagged, and the review queue shows it with the reason.


def _shot(w, tmp_path, name):
    out = Path(os.environ.get("WINGDIGITIZER_SCREENSHOTS", tmp_path)) / name
    out.parent.mkdir(parents=True, exist_ok=True)
    w.grab().save(str(out))
    return out


def _inside(truth, frame, d_px, lo=0.25, hi=0.55):
    """Points along the leading edge of cam1, ``d_px`` inside the wing (towards its centre);
    the outline samples they come from."""
    uv = truth["outline_uv"][0, frame]
    ow = truth["outline_wing"]
    span = ow[:, 0].max()
    le = np.flatnonzero(
        (ow[:, 0] > lo * span) & (ow[:, 0] < hi * span) & (np.arange(len(ow)) < np.argmax(ow[:, 0]))
    )
    centre = uv.mean(0)
    p = uv[le]
    inward = centre - p
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-t[:, 1], t[:, 0]], -1)
    nrm *= np.sign(np.sum(nrm * inward, 1))[:, None]
    return p + d_px * nrm, p


def test_a_stroke_inside_the_margin_is_refused_not_stored(window, demo, backgrounds, tmp_path):
    w = window
    _, truth = demo
    bgs = backgrounds
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(bgs)
    key(w, QtCore.Qt.Key.Key_O)
    assert mode.active
    cam1 = w.views[0]
    stroke, edge = _inside(truth, 0, 20.0)
    cam1.zoom_to(*stroke.mean(0), 160)
    QtWidgets.QApplication.processEvents()
    drag(cam1, stroke[0], stroke[-1], steps=12)
    assert mode.drawn
    _shot(w, tmp_path, "outline_stroke_inside_drawn.png")
    s = w.session
    n0 = s.n_points
    key(w, QtCore.Qt.Key.Key_Return)
    status = w.statusBar().currentMessage()
    shot = _shot(w, tmp_path, "outline_stroke_inside_refused.png")
    # Measured: all 10 spaced points refused (the nearest boundary is ~20 px away).
    assert s.n_points == n0, status
    assert "refused" in status and "no wing outline found within 4 px" in status, status
    assert shot.stat().st_size > 10000
    # where they were stays marked (orange x) until the next action: Esc drops the marks
    assert mode.view_state(0)["refused"] == 10 and "(orange x)" in status, status
    key(w, QtCore.Qt.Key.Key_Escape)
    assert mode.view_state(0)["refused"] == 0
    # Enter again, nothing pending: said so, not the refusal left in the status bar
    key(w, QtCore.Qt.Key.Key_Return)
    assert w.statusBar().currentMessage().startswith("Nothing to store: click on the wing's")
    assert s.n_points == n0


def _press_move_release(view, xy, dx_screen, steps=3) -> None:
    """A press at ``xy`` (image px) and a release ``dx_screen`` screen px to the right."""
    a = _point(view, *xy)
    none = QtCore.Qt.MouseButton.NoButton
    _mouse(view, QtCore.QEvent.Type.MouseButtonPress, a, LEFT, LEFT)
    for k in range(1, steps + 1):
        p = QtCore.QPoint(a.x() + round(dx_screen * k / steps), a.y())
        _mouse(view, QtCore.QEvent.Type.MouseMove, p, none, LEFT)
        QtWidgets.QApplication.processEvents()
    _mouse(
        view,
        QtCore.QEvent.Type.MouseButtonRelease,
        QtCore.QPoint(a.x() + dx_screen, a.y()),
        LEFT,
        none,
    )
    QtWidgets.QApplication.processEvents()


# ---- Tried as a new user would (issue 22): a click on the edge with the hand moving 6
# screen px (more than a click's 4) was a drawing, and Enter spaced 10 points along its
# 0.6 image px: 10 outline points stored within 0.6 px of one another (measured on the
# 150-frame demo). Drawing twice over one stretch stored every point twice.


def test_a_click_with_the_hand_moving_is_one_point_and_a_stroke_twice_adds_nothing(
    window, demo, backgrounds
):
    w = window
    _, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(backgrounds)
    key(w, QtCore.Qt.Key.Key_O)
    cam1 = w.views[0]
    _, edge = _inside(truth, 0, 0.0)
    xy = edge[len(edge) // 2]
    cam1.zoom_to(*xy, 40)
    QtWidgets.QApplication.processEvents()
    _press_move_release(cam1, xy, 6)
    assert mode.drawn  # a drawing, not a click: it moved more than CLICK_PX
    assert "Enter spaces 1 point along it" in w.statusBar().currentMessage()
    s = w.session
    n0 = s.n_points
    key(w, QtCore.Qt.Key.Key_Return)
    assert s.n_points == n0 + 1, w.statusBar().currentMessage()  # was n0 + 10
    p = s.n_points - 1
    assert _dist_to_outline(s.frame_xy(0)[0, p], truth["outline_uv"][0, 0]) < 0.5
    # Drawing twice over one stretch: the second time adds nothing.
    cam1 = w.views[0]
    stroke, _ = _inside(truth, 0, -2.0)  # 2 px outside: snaps onto the margin
    cam1.zoom_to(*stroke.mean(0), 120)
    QtWidgets.QApplication.processEvents()
    n0 = s.n_points
    drag(cam1, stroke[0], stroke[-1], steps=12)
    key(w, QtCore.Qt.Key.Key_Return)
    n1 = s.n_points
    # measured 9: the 10th on the click above, dropped
    assert n1 - n0 >= 8, w.statusBar().currentMessage()
    drag(cam1, stroke[0] + [0.5, 0.5], stroke[-1] + [0.5, 0.5], steps=12)
    key(w, QtCore.Qt.Key.Key_Return)
    status = w.statusBar().currentMessage()
    assert s.n_points == n1, status  # was n1 + 10, each on one already there
    assert "Stored 0 outline points" in status and "dropped: within 1.5 px" in status, status
    # Shift+O two frames on said "Proposed 0 of 10 outline points from the previous frames
    # (predicted from the none); click the others".
    w.nav.set_frame(2)
    QtWidgets.QApplication.processEvents()
    assert mode.propose() == 0
    status = w.statusBar().currentMessage()
    assert "the none" not in status, status
    assert "no outline point has a 3D position on the frame before (2)" in status, status


def test_a_stroke_just_outside_the_margin_snaps_onto_it(window, demo, backgrounds, tmp_path):
    w = window
    _, truth = demo
    bgs = backgrounds
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(bgs)
    key(w, QtCore.Qt.Key.Key_O)
    cam1 = w.views[0]
    stroke, edge = _inside(truth, 0, -2.0)  # 2 px outside, on the background
    cam1.zoom_to(*stroke.mean(0), 120)
    QtWidgets.QApplication.processEvents()
    drag(cam1, stroke[0], stroke[-1], steps=12)
    key(w, QtCore.Qt.Key.Key_Return)
    s = w.session
    outline = [i for i, p in enumerate(s.points) if p.kind == "outline"]
    assert len(outline) >= 8, w.statusBar().currentMessage()  # measured 10
    xy = s.frame_xy(0)
    uv = truth["outline_uv"]
    d_ref = [_dist_to_outline(xy[0, p], uv[0, 0]) for p in outline]
    # The snapped clicks lie on the outline (the vein's centre): measured max 0.1 px.
    assert max(d_ref) < 0.5, d_ref
    trusted = [
        (c, p)
        for p in outline
        for c in range(1, 4)
        if np.isfinite(xy[c, p]).all() and s.review[c, 0, p] != Review.FLAGGED
    ]
    errs = np.array([_dist_to_outline(xy[c, p], uv[c, 0]) for c, p in trusted])
    assert len(errs) >= 12 and np.median(errs) < 0.3 and np.mean(errs < 1.0) >= 0.9, errs
    _shot(w, tmp_path, "outline_stroke_outside_snapped.png")


def test_without_a_background_a_click_on_a_vein_is_flagged_with_its_reason(window, demo, tmp_path):
    w = window
    _, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds([None] * 4)  # no background model (a sequence of 3 frames)
    key(w, QtCore.Qt.Key.Key_O)
    cam1 = w.views[0]
    s = w.session
    # A fine vein runs along the leading edge ~9 px inside it: click on it.
    from wingdigitizer.synthetic.demo import demo_scene
    from wingdigitizer.synthetic.rigs import locust_rig

    sc = demo_scene()
    v = sc.veins_wing()[0]
    X = sc.wing_surface(0.0, v[20:21, 0], v[20:21, 1])
    xy = locust_rig()[0].project(X)[0]
    cam1.zoom_to(*xy, 60)
    QtWidgets.QApplication.processEvents()
    click(cam1, *xy)
    assert mode.pending is not None, w.statusBar().currentMessage()
    assert mode.pending.views[0].flag.startswith("not checked against the wing's silhouette")
    assert (
        _dist_to_outline(mode.pending.views[0].xy, truth["outline_uv"][0, 0]) > 5
    )  # measured 9.4 px
    key(w, QtCore.Qt.Key.Key_Return)
    p = s.point_index("o01")
    assert s.review[0, 0, p] == Review.FLAGGED  # never unflagged: it is in the queue
    w.panels.refresh_outliers()
    panel = w.panels.outliers_panel
    rows = [o for o in panel.queue if (o.camera, o.frame, o.point) == (0, 0, p)]
    assert rows and rows[0].reason.startswith("outline: not checked"), panel.queue
    r = panel.queue.index(rows[0])
    cell = panel.table.item(r, 4)  # the Flag column: the reason in view, in short
    assert cell.text() == "unchecked (no bg) · outline"
    assert cell.toolTip().startswith("outline match flagged: not checked against")
    _shot(w, tmp_path, "outline_vein_click_flagged.png")


def test_background_models_are_built_by_a_job_when_the_mode_is_switched_on(window, demo, qtbot):
    w = window
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(None)  # built again for these frames
    job = mode.start_backgrounds()  # what switching the mode on does
    assert job is not None  # on a worker thread: the window stays live
    assert job in w.jobs  # shown in the status bar's job panel (progress, Cancel)
    assert mode.start_backgrounds() is None  # one job at a time
    key(w, QtCore.Qt.Key.Key_O)
    assert mode.active
    qtbot.waitUntil(lambda: mode._bg_job is None, timeout=60000)
    bgs = mode.backgrounds()  # ready: no second build, no wait
    assert bgs is not None and len(bgs) == w.session.n_cameras
    assert all(b is None or b.shape == w.views[0].frame.shape[:2] for b in bgs[:1])
    assert mode.start_backgrounds() is None  # built already for these frames
    key(w, QtCore.Qt.Key.Key_O)


def test_a_finished_background_job_is_taken_not_built_again(window, demo, qtbot):
    """The background job has finished but the event loop has not yet delivered its signal:
    switching the mode on again takes its models instead of starting a second build (a race
    a loaded machine hit)."""
    w = window
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(None)
    job = mode.start_backgrounds()
    assert job is not None
    job.wait()  # finished; no events processed since
    assert mode.start_backgrounds() is None  # taken, not built again
    assert mode._bg_job is None and mode.backgrounds() is not None


def test_a_click_while_the_models_are_built_and_its_review_with_re_place(
    window, demo, backgrounds, monkeypatch
):
    """Tried as a new user would (issue 22): O and a click at once froze the window until
    the background models were built (6 s on the demo at load 10: one turn of the event
    loop, no repaint, the job panel's Cancel dead). The click still waits for them, with the
    window repainting and its timers running."""
    import threading

    import wingdigitizer.gui.outline_mode as om

    release = threading.Event()

    def slow_models(frames_of, n_cameras, n_frames, progress=None, cancel=None):
        release.wait(5)  # the old blocking wait: never released, done after 5 s
        return list(backgrounds)

    monkeypatch.setattr(om, "background_models", slow_models)
    w = window
    _, truth = demo
    _wait_frames(w)
    mode = w.outline_mode
    mode.set_backgrounds(None)
    _, edge = _inside(truth, 0, 0.0)
    xy = edge[len(edge) // 2]
    cam1 = w.views[0]
    cam1.zoom_to(*xy, 60)
    key(w, QtCore.Qt.Key.Key_O)
    assert mode._bg_job is not None  # building
    ticks = []
    timer = QtCore.QTimer()
    timer.timeout.connect(lambda: ticks.append(1))
    timer.start(20)
    QtCore.QTimer.singleShot(600, release.set)  # the models are ready 0.6 s after the click
    click(cam1, *xy)
    timer.stop()
    assert mode.pending is not None, w.statusBar().currentMessage()  # the click was matched
    assert len(ticks) >= 10, ticks  # the event loop ran while it waited (before: 0-1 turns)
    # Its flagged view, reviewed. In outline mode the review queue's Re-place said "Click the
    # right position of o01 in cam2", and the click became a new outline match from cam2
    # (Enter would store a second point there); o01 stayed where it was.
    key(w, QtCore.Qt.Key.Key_Return)
    s = w.session
    p = s.point_index("o01")
    w.panels.refresh_outliers()
    panel = w.panels.outliers_panel
    rows = [i for i, o in enumerate(panel.queue) if o.point == p]
    assert rows, "no flagged view of o01"  # measured: cam2, a 4-5 deg crossing
    panel.table.setCurrentCell(rows[0], 0)
    o = panel.current()
    before = np.array(s.observation(p, o.camera, 0).xy)
    panel.replace_button.click()
    QtWidgets.QApplication.processEvents()
    assert "Click the right position of o01" in w.statusBar().currentMessage()
    target = before + [1.5, 0.0]
    click(w.views[o.camera], *target)
    assert mode.active and mode.pending is None  # not a new outline match
    after = np.array(s.observation(p, o.camera, 0).xy)
    v = w.views[o.camera]
    px = 1.0 / max(v.pixel_to_widget(1, 0).x() - v.pixel_to_widget(0, 0).x(), 1e-6)
    np.testing.assert_allclose(after, target, atol=max(px, 0.3))  # where it was clicked
    assert "re-placed" in w.statusBar().currentMessage()
