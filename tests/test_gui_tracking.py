"""The Track menu, toolbar and dialog; tracked observations in the views and the outliers panel."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.digitize.session import Session
from wingdigitizer.gui import messages
from wingdigitizer.gui.main_window import MainWindow
from wingdigitizer.gui.tracking import ReferenceDialog
from wingdigitizer.io.project import load_project, save_project
from wingdigitizer.synthetic.sequences import cached_sequence, digitize_from_truth

MARKERS = [f"m{i + 1:02d}" for i in range(30)]
N_FRAMES = 42
SCREENSHOT = os.environ.get("WINGDIGITIZER_TRACK_SCREENSHOT")  # e.g. /tmp/track.png


@pytest.fixture(scope="module")
def project_file(tmp_path_factory):
    seq = cached_sequence(n_beats=3, wingbeat_frames=30, scale=0.75)
    root = tmp_path_factory.mktemp("guitrack")
    dirs = []
    for c, frames in enumerate(seq.frames):
        d = root / f"cam{c + 1}"
        d.mkdir()
        for f in range(N_FRAMES):
            cv2.imwrite(str(d / f"frame_{f:06d}.png"), frames[f])
        dirs.append(str(d))
    s = Session.from_rig(seq.rig, N_FRAMES, sources=dirs, points=[*MARKERS, "tip"])
    digitize_from_truth(seq, s, range(30), tip_frames=range(N_FRAMES))
    return seq, save_project(s, root / "trial.wdproj")


@pytest.fixture
def window(qapp, project_file, tmp_path):
    seq, path = project_file
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    with messages.intercept(answers={"question": False}) as log:
        assert w.open_project(save_project(load_project(path), tmp_path / "p.wdproj"))
        QtWidgets.QApplication.processEvents()
        yield w, seq, log
        w.close()
        w.deleteLater()
        for _ in range(3):
            QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
            QtWidgets.QApplication.processEvents()


def _wait(qtbot, w) -> None:
    qtbot.waitUntil(lambda: w.tracking.job is None, timeout=120000)
    QtWidgets.QApplication.processEvents()


def test_track_menu_forward_one_undo(window, qtbot):
    w, seq, log = window
    names = [a.text() for a in w.menuBar().actions()]
    assert "&Track" in names and names.index("&Track") < names.index("&Help")
    s = w.session
    w.nav.set_frame(29)
    w.select_point(MARKERS.index("m05"))
    w.tracking.n_frames.setValue(6)
    n0 = s.n_observations()
    job = w.tracking.track(1)
    assert job is not None and not w.tracking.act_forward.isEnabled()  # one run at a time
    _wait(qtbot, w)
    tracked = np.asarray(s.provenance)[:, 30:36, 4] == Provenance.TRACKED
    assert tracked.sum() >= 3 * 6
    err = np.linalg.norm(
        np.asarray(s.xy)[:, 30:36, 4] - seq.truth["markers_uv"][:, 30:36, 4], axis=-1
    )[tracked]
    assert np.median(err) < 0.2  # measured 0.04 px
    assert s.undo_label == "Track forward frames 30-36"  # the window counts from 1
    s.undo()
    assert s.n_observations() == n0
    assert w.tracking.act_forward.isEnabled()
    assert not [r for r in log if r.level == "error"]


def test_reference_run_draws_tracked_points_and_fills_the_queue(window, qtbot):
    w, seq, log = window
    s = w.session
    job = w.tracking.track_reference(
        reference=(0, 30), guide="tip", points=MARKERS, targets=(30, 42)
    )
    assert job is not None
    _wait(qtbot, w)
    qtbot.waitUntil(lambda: not s.stale_frames().size, timeout=60000)
    prov, rev = np.asarray(s.provenance), np.asarray(s.review)
    assert (prov[:, 30:42, :30] == Provenance.TRACKED).sum() > 300
    # tracked observations are drawn with their own mark in the views
    frame = int(np.argmax(((rev == Review.FLAGGED) & (prov == Provenance.TRACKED)).sum((0, 2))))
    w.nav.set_frame(frame)
    qtbot.wait(50)
    n_tracked = n_flag = 0
    for c in range(s.n_cameras):
        t, fl = w.tracking.overlay_positions(c)
        n_tracked += len(t)
        n_flag += len(fl)
    assert n_tracked > 20
    flagged_here = int(((rev[:, frame] == Review.FLAGGED) & (prov[:, frame] == 2)).sum())
    assert n_flag == flagged_here
    # the outliers panel lists tracking and RPE flags together
    w.flush_pending()  # the deferred outlier-queue refresh, now
    qtbot.waitUntil(lambda: len(w.outliers_panel.queue) > 0, timeout=20000)
    texts = [
        w.outliers_panel.table.item(r, 4).text() for r in range(w.outliers_panel.table.rowCount())
    ]
    assert any(t.endswith("· tracker") for t in texts)
    if SCREENSHOT:
        o = next(o for o in w.outliers_panel.queue if o.reason == "tracking")
        w.workbench.jump_to(o.frame, o.point, o.camera)
        x, y = s.xy[o.camera, o.frame, o.point]
        w.views[o.camera].zoom_to(x, y, 40)
        qtbot.wait(300)
        w.grab().save(SCREENSHOT)
    n = s.n_observations()
    s.undo()  # the whole run
    assert s.n_observations() < n - 300
    assert not [r for r in log if r.level == "error"]


def test_cancel_keeps_what_was_done(window, qtbot):
    w, seq, log = window
    s = w.session
    n0 = s.n_observations()
    job = w.tracking.track_reference(
        reference=(0, 30), guide="tip", points=MARKERS, targets=(30, 42)
    )
    job.cancel()
    _wait(qtbot, w)
    rep = w.tracking.last_report
    assert rep is not None and rep.cancelled
    assert s.n_observations() == n0 + rep.placed
    if rep.placed:
        assert s.undo_label.endswith("(cancelled)")


def test_reference_dialog_values(window):
    w, seq, log = window
    d = ReferenceDialog(w.session, 35, w.tracking.options, w)
    v = d.values()
    assert v["reference"] == (0, 30)  # guessed: the hand-digitized run of frames
    assert v["guide"] == "tip" and v["method"] == "ssd" and v["targets"] is None
    d.method.setCurrentIndex(1)
    d.template.setValue(14)
    assert d.values()["method"] == "ncc" and d.values()["template_px"] == 15
    d.deleteLater()


def test_track_and_outline_actions_come_from_the_action_table(window):
    """The Track menu and outline mode are declared as ActionSpecs (gui/feature_actions.py):
    the built window has exactly the table the key tables are generated from, every key is
    bound once, and F1's table lists the tracking and outline keys with their menus."""
    from wingdigitizer.gui.actions import key_text, shortcuts_html
    from wingdigitizer.gui.feature_actions import all_actions

    w, _seq, _log = window
    table = all_actions()
    assert {s.name for s in table} <= {s.name for s in w.binder.table}
    # every key the window binds with a help text is in the generated key tables
    assert {s.name for s in w.binder.table if s.shortcuts and s.help} <= set(table.specs)
    keys = [key_text(k) for s in w.binder.table for k in s.shortcuts]
    assert len(keys) == len(set(keys)), sorted(k for k in keys if keys.count(k) > 1)
    html = shortcuts_html(w.binder.table)
    for key, menu in (("Ctrl+T", "Track"), ("T", "Track"), ("O", "Points"), ("Shift+O", "Points")):
        assert f"<td><b>{key}</b></td>" in html and f">{menu}</td>" in html
    # the Track menu is where the table says, before Help, with its separators
    titles = [a.text() for a in w.menuBar().actions()]
    assert titles.index("&Track") < titles.index("&Help")
    track = w.binder.menus["&Track"]
    assert [a.text() for a in track.actions() if not a.isSeparator()][:2] == [
        "Track &forward N frames",
        "Track &backward N frames",
    ]
    assert sum(a.isSeparator() for a in track.actions()) == 3
    # the outline action is in the Points menu and the main toolbar, checkable
    a = w.act["outline_mode"]
    assert a.isCheckable() and a in w.binder.menus["&Points"].actions()
    assert a in w.binder.toolbar.actions()


def test_tracking_is_off_in_a_project_opened_read_only(window):
    w, _seq, _log = window
    w.nav.set_point(0)
    w.update_enabled()
    names = ("track_forward", "track_retrack", "track_reference", "outline_mode")
    assert all(w.act[n].isEnabled() for n in names)
    w.session.read_only = True  # what opening a project held elsewhere read-only sets
    try:
        w.update_enabled()
        assert not any(w.act[n].isEnabled() for n in names)
        assert w.tracking.track(1) is None and w.tracking.job is None
        assert "read-only" in w.statusBar().currentMessage()
    finally:
        w.session.read_only = False
        w.update_enabled()
    assert all(w.act[n].isEnabled() for n in names)


def test_the_window_tracks_in_its_worker_process(window, qtbot):
    """Runs go to the worker process (tracking/process.py), so the GUI thread keeps its
    interpreter (bench_tracking_gui.py: a step costs 10.5 ms during a run that way, 24.7 ms
    with the run on a thread, 9.5 ms with no run)."""
    w, _seq, _log = window
    w.nav.set_frame(29)
    w.nav.set_point(0)
    assert w.tracking._use_process(w.session)
    w.tracking.n_frames.setValue(4)
    job = w.tracking.track(1)
    _wait(qtbot, w)
    assert job is not None and w.tracking.last_report.placed > 0
    assert w.tracking.process.alive and w.tracking.process._proc.pid != os.getpid()


def test_feature_overlays_with_nothing_to_draw_are_hidden(window):
    """Tracked marks, motion hints and outline items hide while empty (pyqtgraph paints an
    empty item too: that cost a frame step several ms, bench_gui 11.2 -> 7.9 ms)."""
    from wingdigitizer.gui.overlays import HidingCurve, HidingScatter

    w, _seq, _log = window
    w.nav.set_frame(35)  # nothing tracked here yet
    w.tracking.refresh_overlay()
    items = [
        it
        for v in w.views
        for it in v.graphics.scene().items()
        if isinstance(it, HidingScatter | HidingCurve)
    ]
    assert len(items) >= 4 * len(w.views)  # tracked, flagged, motion hints, outline
    empty = [it for it in items if it.getData()[0] is None or len(it.getData()[0]) == 0]
    assert empty and not any(it.isVisible() for it in empty)
    s = HidingScatter()
    s.setData(pos=np.array([[1.0, 2.0]]))
    assert s.isVisible()
    s.setData(pos=np.zeros((0, 2)))
    assert not s.isVisible() and len(s.getData()[0]) == 0
