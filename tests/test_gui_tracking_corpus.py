"""The Track menu on a corpus-like project (issue 21's walk as a new user): the reference
dialog's defaults and what it says it will use, and how the window's runs are niced."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize.points import PointDef
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.main_window import MainWindow
from wingdigitizer.gui.tracking import ReferenceDialog, reference_run_summary
from wingdigitizer.tracking import TrackOptions

N_FRAMES = 60
BEAT = (10, 30)  # the hand-digitized reference beat, frames 10..29


def _corpus_like(body: int = 5, sources=None) -> Session:
    """As `wingdigitizer.synthetic.corpus` writes sequence.wdproj: wing features digitized
    in the reference beat only, the tip, the body's points and the outline edge points in
    every frame."""
    pts = [PointDef(f"j{i:02d}", "wing") for i in range(1, 5)]
    pts += [PointDef("tip", "wing")]
    pts += [PointDef(f"b{i}", "body") for i in range(body)]
    pts += [PointDef(f"le{i:02d}", "edges") for i in range(1, 8)]
    s = Session(4, N_FRAMES, points=pts, sources=sources)
    rng = np.random.default_rng(0)
    P = s.n_points
    cams, frames, points = np.meshgrid(
        np.arange(4), np.arange(N_FRAMES), np.arange(P), indexing="ij"
    )
    wing_feature = points < 4
    keep = ~wing_feature | ((frames >= BEAT[0]) & (frames < BEAT[1]))
    n = int(keep.sum())
    s.set_many(
        points[keep],
        cams[keep],
        frames[keep],
        rng.uniform(10, 500, (n, 2)),
        provenance="manual",
    )
    return s


def test_reference_dialog_guesses_the_hand_digitized_beat_on_a_corpus_project(qapp):
    """Before: the tip, body and edge points (in every frame: 13 of 17 points) made every
    frame look hand-digitized, and the dialog offered frames 1 to 60 as the reference."""
    s = _corpus_like()
    d = ReferenceDialog(s, 0, TrackOptions(), None)
    try:
        assert d.values()["reference"] == BEAT
        assert (d.ref_from.text(), d.ref_to.text()) == ("11", "30")  # counted from 1
        assert d.values()["guide"] == "tip" and d.values()["targets"] is None
        assert not d.t_from.isEnabled()  # "every frame outside the reference" is checked
        d.all_frames.setChecked(False)
        assert d.t_from.isEnabled() and d.t_to.isEnabled()
        # it says the body's points are used (free flight) and what it tracks
        assert "b0, b1, b2, b3, b4" in d.body_label.text()
        assert "body's pose" in d.body_label.text() and "60 of 60 frames" in d.body_label.text()
        text = d.points_label.text()
        assert text.startswith("11 to track: j01, j02, j03, j04, le01, le02 and 5 more")
        assert "7 of them digitized in every frame" in text
        assert "Search radius (base)" in [
            d.layout().itemAt(r, QtWidgets.QFormLayout.ItemRole.LabelRole).widget().text()
            for r in range(d.layout().rowCount())
            if d.layout().itemAt(r, QtWidgets.QFormLayout.ItemRole.LabelRole) is not None
        ]
        # a reference range without the features: they are named as not tracked
        d.ref_from.setValue(40)
        d.ref_to.setValue(50)
        assert "not in the reference (2 cameras): j01, j02, j03 and 1 more" in (
            d.points_label.text()
        )
    finally:
        d.deleteLater()


def test_reference_dialog_says_when_the_body_is_taken_as_fixed(qapp):
    body, text = reference_run_summary(_corpus_like(body=2), "tip", *BEAT)
    assert body.startswith('2 points of group "body"') and "tethered" in body
    assert text.startswith("11 to track")
    # the guide is never counted among the points to track, whichever it is
    _, text = reference_run_summary(_corpus_like(), "j01", *BEAT)
    assert text.startswith("11 to track: j02, j03, j04, tip, le01")


def test_a_project_with_only_a_hand_digitized_beat_keeps_its_guess(qapp):
    """No point in every frame: the old count (the demo's case)."""
    s = Session(2, 20, points=["a", "b", "c"])
    for f in range(3, 9):
        for p in range(3):
            s.place(p, 0, f, (5.0 + f, 7.0))
    d = ReferenceDialog(s, 0, TrackOptions(), None)
    try:
        assert d.values()["reference"] == (3, 9)
    finally:
        d.deleteLater()


@pytest.fixture
def window(qapp, tmp_path, monkeypatch):
    import cv2

    from wingdigitizer.io.project import save_project

    monkeypatch.setenv("WINGDIGITIZER_TRACK_PREWARM", "0")  # no worker process started
    dirs = []
    for c in range(4):
        d = tmp_path / f"cam{c + 1}"
        d.mkdir()
        for f in range(N_FRAMES):
            cv2.imwrite(str(d / f"frame_{f:06d}.png"), np.full((32, 48), 60 + f, np.uint8))
        dirs.append(str(d))
    path = save_project(_corpus_like(sources=dirs), tmp_path / "sequence.wdproj")
    w = MainWindow(autosave_interval_s=None)
    w.show()
    with messages.intercept(answers={"question": False}) as log:
        assert w.open_project(path)
        yield w, log
        w.close()
        w.deleteLater()
        for _ in range(3):
            QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
            QtWidgets.QApplication.processEvents()


def test_the_worker_process_s_matching_is_not_niced_twice(window, qtbot, monkeypatch):
    """The worker process runs at nice 10; the runs' options asked for matching threads
    niced by another 10, so the matching ran at nice 19: on the busy machine of the walk
    (load 18-25) a reference run on fly_bare_edge stood at 8% for minutes."""
    w, log = window
    assert w.tracking._use_process(w.session)
    seen = []

    def run(kind, session, **kwargs):
        seen.append((kind, kwargs.get("options")))
        raise InputError("stop here")

    monkeypatch.setattr(w.tracking.process, "run", run)
    for start in (
        lambda: w.tracking.track_reference(reference=BEAT, guide="tip"),
        lambda: w.tracking.track(1, points=[0]),
    ):
        w.nav.set_frame(BEAT[0])
        assert start() is not None
        qtbot.waitUntil(lambda: w.tracking.job is None, timeout=20000)
    assert [k for k, _ in seen] == ["reference", "predictive"]
    assert all(o.thread_nice == 0 and o.workers == 1 for _, o in seen)
    assert [r.text for r in log if r.level == "error"] == ["stop here"] * 2


def test_the_queue_says_in_full_why_the_chosen_entry_is_there(qapp):
    """In the walk the dock's last column read "0.09 (tracke": the reason was cut."""
    from wingdigitizer.digitize.flags import Outlier
    from wingdigitizer.gui.outliers_panel import OutliersPanel

    why = "another place in the search area matches nearly as well (ambiguity 0.71)"
    panel = OutliersPanel()
    panel.resize(330, 300)
    panel.show()
    queue = [
        Outlier(59, 1, 3, 0.09, "tracking"),
        Outlier(115, 7, 0, 4.36),
        Outlier(20, 0, 2, 6.5, "rpe", True),
    ]
    panel.set_queue(
        queue,
        ["j01", "j02"] + [f"p{i}" for i in range(6)],
        ["c1", "c2", "c3", "c4"],
        reasons={(3, 59, 1): why},
    )
    assert not panel.why.isVisible()  # nothing chosen
    # a long reason no longer widens its column past the dock (frame, point and camera were
    # crushed to "ram", "oin" beside it; measured 77+77+77+535 px in a 330 px panel before)
    qapp.processEvents()
    t = panel.table
    assert sum(t.columnWidth(c) for c in range(4)) <= t.viewport().width() + 1
    assert t.columnWidth(0) >= t.fontMetrics().horizontalAdvance("116")
    panel.choose(0)
    assert panel.why.isVisible() and panel.why.wordWrap()
    assert panel.why.text() == f"Frame 60, j02, c4: flagged by the tracker: {why} (RPE 0.09 px)"
    panel.choose(1)
    assert panel.why.text() == "Frame 116, p5, c1: reprojection error 4.36 px, above the threshold"
    panel.choose(2)
    assert panel.why.text().endswith("6.50 px from where the other cameras put the point")
    panel.set_queue([], [], [])
    assert not panel.why.isVisible()
    panel.deleteLater()


def test_predicting_in_the_body_s_frame_is_no_warning(window, monkeypatch):
    """Every free-flight run listed its body points among the warnings: a warning box and
    "1 warning" after each run on a corpus project."""
    from wingdigitizer.gui.tracking import TrackingController
    from wingdigitizer.tracking import TrackReport

    w, log = window
    rep = TrackReport(label="Track with reference beat 10:30")
    rep.warnings.append("predicting in the body's frame (from b0, b1, b2, b3, b4)")
    assert TrackingController.status_text(rep) == (
        "Tracked: 0 placed, 0 flagged for review; in the body's frame"
    )
    w.tracking._session = w.session
    w.tracking._run = ("Track with reference beat frames 11-30", "10:30")
    w.tracking._finished(rep)
    assert not [r for r in log if r.level == "warning"]
    # a real warning still gets its box, with the note in its details
    rep.warnings.append("the reference beat 10:30 lacks j04: not tracked")
    assert TrackingController.status_text(rep).endswith("; 1 warning")
    w.tracking._finished(rep)
    warned = [r for r in log if r.level == "warning"]
    assert len(warned) == 1 and "predicting in the body's frame" in warned[0].details
    assert "frames 11-30 lacks j04" in warned[0].details
