"""Outline mode where a user misses the edge (issue 22; issue 19, fault 14), offscreen.

On the demo (3 frames): a stroke drawn ~20 px inside the wing's margin, along it, over the
veins and the membrane, must not store a point there silently: with each camera's
background model every spaced point is refused (no wing outline within 4 px: the status
says so); a stroke 2 px outside the margin snaps onto it. Without a background model a
click on a vein inside the wing is stored, but its clicked view is flagged and the review
queue shows it with the reason. Screenshots go to ``$WINGDIGITIZER_SCREENSHOTS`` (default
the test's tmp folder).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtWidgets  # noqa: E402
from test_gui_outline import _dist_to_outline, _wait_frames, click, drag, key  # noqa: E402

from wingdigitizer.digitize.observations import Review  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import load_project, save_project  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(180),
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from wingdigitizer.synthetic.demo import build_demo, demo_scene, load_truth
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.synthetic.scene_render import SceneRenderer
    from wingdigitizer.tracking.outline_silhouette import background_model

    paths = build_demo(tmp_path_factory.mktemp("outline_margin"), n_frames=3, workers=1)
    # The project has 3 frames, too few for a background model: build it as the window
    # would from 15 frames spread over the demo's 150 (same scene, rig and style).
    r = SceneRenderer(demo_scene(), locust_rig())
    per = [r.render_frame(int(f)) for f in np.linspace(0, 149, 15).round()]
    bgs = [background_model([p[k] for p in per]) for k in range(4)]
    return paths, load_truth(paths.truth), bgs


@pytest.fixture(autouse=True)
def msgs():
    with messages.intercept(answers={"question": False}) as log:
        yield log


@pytest.fixture
def window(qapp, demo, tmp_path):
    configure_pyqtgraph()
    paths, _, _ = demo
    project = save_project(load_project(paths.project), tmp_path / "margin.wdproj")
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    assert w.open_project(project)
    QtWidgets.QApplication.processEvents()
    _wait_frames(w)
    yield w
    w.close()
    w.deleteLater()
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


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
    le = np.flatnonzero((ow[:, 0] > lo * span) & (ow[:, 0] < hi * span)
                        & (np.arange(len(ow)) < np.argmax(ow[:, 0])))  # fmt: skip
    centre = uv.mean(0)
    p = uv[le]
    inward = centre - p
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-t[:, 1], t[:, 0]], -1)
    nrm *= np.sign(np.sum(nrm * inward, 1))[:, None]
    return p + d_px * nrm, p


def test_a_stroke_inside_the_margin_is_refused_not_stored(window, demo, tmp_path):
    w = window
    _, truth, bgs = demo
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
    assert "refused" in status and "no wing outline within 4 px" in status, status
    assert shot.stat().st_size > 10000


def test_a_stroke_just_outside_the_margin_snaps_onto_it(window, demo, tmp_path):
    w = window
    _, truth, bgs = demo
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
    trusted = [(c, p) for p in outline for c in range(1, 4)
               if np.isfinite(xy[c, p]).all() and s.review[c, 0, p] != Review.FLAGGED]  # fmt: skip
    errs = np.array([_dist_to_outline(xy[c, p], uv[c, 0]) for c, p in trusted])
    assert len(errs) >= 12 and np.median(errs) < 0.3 and np.mean(errs < 1.0) >= 0.9, errs
    _shot(w, tmp_path, "outline_stroke_outside_snapped.png")


def test_without_a_background_a_click_on_a_vein_is_flagged_with_its_reason(window, demo,
                                                                          tmp_path):  # fmt: skip
    w = window
    _, truth, _ = demo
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
    assert _dist_to_outline(mode.pending.views[0].xy, truth["outline_uv"][0, 0]) > 5  # measured 9.4 px
    key(w, QtCore.Qt.Key.Key_Return)
    p = s.point_index("o01")
    assert s.review[0, 0, p] == Review.FLAGGED  # never unflagged: it is in the queue
    w.panels.refresh_outliers()
    panel = w.panels.outliers_panel
    rows = [o for o in panel.queue if (o.camera, o.frame, o.point) == (0, 0, p)]
    assert rows and rows[0].reason.startswith("outline: not checked"), panel.queue
    r = panel.queue.index(rows[0])
    cell = panel.table.item(r, 3)
    assert "(outline)" in cell.text() and cell.toolTip().startswith("not checked against")
    _shot(w, tmp_path, "outline_vein_click_flagged.png")
