"""Why the tracker and the outline matcher flagged observations, saved in the project file
(/flag_reasons, issue 21): back after save and load, gone once an observation is edited,
following renamed, moved and deleted points; older files without the table open."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.digitize.session import Session
from wingdigitizer.io.project import load_project, save_project
from wingdigitizer.tracking.common import TrackReport, apply_report, session_flag_reasons
from wingdigitizer.tracking.outline_session import outline_flag_reasons

WHY_RPE = "RPE 7.31 px (threshold 4.00 px)"
WHY_EDGE = "the wing is seen nearly edge-on here"


def _tracked_session(rig=None) -> Session:
    """3 cameras (or ``rig``'s), 4 frames, points a, b, c; the tracker placed 6 observations,
    flagging 4."""
    s = (
        Session(3, 4, points=["a", "b", "c"])
        if rig is None
        else Session.from_rig(rig, 4, points=["a", "b", "c"])
    )
    rep = TrackReport(
        cameras=np.array([0, 1, 2, 0, 1, 2]),
        frames=np.array([1, 1, 1, 2, 2, 3]),
        points=np.array([0, 0, 1, 1, 2, 2]),
        xy=np.array([[10.5, 20.25], [11, 21], [12, 22], [13, 23], [14, 24], [15, 25]], float),
        score=np.full(6, 0.9),
        rpe=np.full(6, np.nan),
        flagged_mask=np.array([True, False, True, False, True, True]),
        reasons=[WHY_RPE, "", WHY_EDGE, "", "poor match (NCC 0.41)", WHY_RPE],
        label="Track",
    )
    apply_report(s, rep)
    return s


def _reasons_by_name(s: Session) -> dict[tuple[int, int, str], str]:
    return {(c, f, s.point_names[p]): why for (c, f, p), why in session_flag_reasons(s).items()}


def test_tracker_reasons_come_back_after_save_and_load(tmp_path):
    s = _tracked_session()
    want = {
        (0, 1, "a"): WHY_RPE,
        (2, 1, "b"): WHY_EDGE,
        (1, 2, "c"): "poor match (NCC 0.41)",
        (2, 3, "c"): WHY_RPE,
    }
    assert _reasons_by_name(s) == want
    path = save_project(s, tmp_path / "t.wdproj")
    back = load_project(path, read_only=True)
    assert _reasons_by_name(back) == want
    assert back.load_warnings == []
    with h5py.File(path, "r") as h:
        assert sorted(h["flag_reasons"]["point"].asstr()[()].tolist()) == ["a", "b", "c", "c"]
    # saved again from the loaded session: the same table
    back2 = load_project(save_project(back, tmp_path / "t2.wdproj"), read_only=True)
    assert _reasons_by_name(back2) == want


def test_an_edited_or_accepted_observation_loses_its_reason(tmp_path):
    s = _tracked_session()
    s.move("a", 0, 1, (30.0, 40.0))  # edited by hand
    s.accept("b", 2, 1)  # reviewed: no longer flagged
    # placed elsewhere, still tracked and flagged: not where the reason was given
    s.set_many([2], [2], [3], [[99.0, 98.0]], provenance="tracked", review=Review.FLAGGED)
    back = load_project(save_project(s, tmp_path / "t.wdproj"), read_only=True)
    assert _reasons_by_name(back) == {(1, 2, "c"): "poor match (NCC 0.41)"}
    # the edits are in the file, the other flags too
    assert back.review[2, 1, 1] == Review.ACCEPTED and back.review[2, 3, 2] == Review.FLAGGED
    assert back.xy[0, 1, 0].tolist() == [30.0, 40.0]


def test_reasons_follow_renamed_moved_and_deleted_points(tmp_path):
    s = _tracked_session()
    s.rename_point("c", "tip")
    s.move_point("tip", 0)  # tip, a, b
    s.delete_point("a")  # tip, b
    want = {(1, 2, "tip"): "poor match (NCC 0.41)", (2, 3, "tip"): WHY_RPE, (2, 1, "b"): WHY_EDGE}
    assert _reasons_by_name(s) == want  # in memory
    back = load_project(save_project(s, tmp_path / "t.wdproj"), read_only=True)
    assert back.point_names == ("tip", "b")
    assert _reasons_by_name(back) == want
    s.undo()  # "a" back, its flag too, but not its reason (a deleted point's reasons go)
    assert (0, 1, "a") not in _reasons_by_name(s) and s.review[0, 1, 1] == Review.FLAGGED


def test_outline_reasons_are_saved_apart_from_the_tracker_ones(tmp_path):
    s = _tracked_session()
    o = s.add_point("o01", "outline", kind="outline")
    s.set_many(o, [0, 1], 2, np.array([[5.0, 6.0], [7.0, 8.0]]), review=Review.FLAGGED)
    s.note_flag_reasons("outline", [0, 1], 2, o, ["crosses the wing's edge at 4 deg", ""])
    back = load_project(save_project(s, tmp_path / "t.wdproj"), read_only=True)
    assert outline_flag_reasons(back) == {(0, 2, 3): "crosses the wing's edge at 4 deg"}
    assert (0, 2, 3) not in session_flag_reasons(back)  # not the tracker's
    assert len(session_flag_reasons(back)) == 4


def _rewrite(path, edit) -> None:
    with h5py.File(path, "r+") as h:
        edit(h)


def test_a_file_without_the_table_opens_with_no_reasons(tmp_path):
    s = _tracked_session()
    path = save_project(s, tmp_path / "old.wdproj")
    _rewrite(path, lambda h: h.__delitem__("flag_reasons"))  # as written before the table
    back = load_project(path, read_only=True)
    assert session_flag_reasons(back) == {} and back.load_warnings == []
    assert (np.asarray(back.review) == Review.FLAGGED).sum() == 4  # the flags are kept


@pytest.mark.parametrize(
    "damage, warned",
    [
        (lambda g: g.attrs.__setitem__("sha256", "0" * 64), "checksum"),
        (lambda g: (g.__delitem__("reason"), g.create_dataset("reason", data=[1, 2])), "text"),
        (lambda g: g.__delitem__("camera"), "camera"),
    ],
)
def test_a_damaged_table_loses_only_the_reasons(tmp_path, damage, warned):
    path = save_project(_tracked_session(), tmp_path / "t.wdproj")
    _rewrite(path, lambda h: damage(h["flag_reasons"]))
    back = load_project(path, read_only=True)
    assert session_flag_reasons(back) == {}
    assert (np.asarray(back.review) == Review.FLAGGED).sum() == 4
    assert len(back.load_warnings) == 1 and warned in back.load_warnings[0], back.load_warnings


def test_rows_outside_the_project_are_dropped_with_a_warning(tmp_path):
    from wingdigitizer.io.project import _canon, _digest

    path = save_project(_tracked_session(), tmp_path / "t.wdproj")

    def edit(h):
        g = h["flag_reasons"]
        cam = g["camera"][()]
        cam[0] = 7  # a camera the project lacks
        del g["camera"]
        g.create_dataset("camera", data=cam)
        rows = [
            list(r)
            for r in zip(
                g["frame"][()].tolist(),
                cam.tolist(),
                *(g[k].asstr()[()].tolist() for k in ("point", "source", "reason")),
                strict=True,
            )
        ]
        g.attrs["sha256"] = _digest(_canon(rows))

    _rewrite(path, edit)
    back = load_project(path, read_only=True)
    assert len(session_flag_reasons(back)) == 3
    assert back.load_warnings and "1 of the 4 saved flag reasons" in back.load_warnings[0]


@pytest.mark.slow
def test_the_track_command_saves_the_reasons(tmp_path, capsys):
    """`wingdigitizer track --reference` on the demo's rendered frames (12; m03, m08 and the
    tip clicked on frames 0-9): the saved project holds every tracker flag's reason."""
    from wingdigitizer.cli import main
    from wingdigitizer.synthetic.demo import build_demo

    paths = build_demo(tmp_path / "demo", n_frames=12, workers=1)
    out = tmp_path / "tracked.wdproj"
    args = ["track", str(paths.project), "--reference", "0:6", "--guide", "tip"]
    args += ["--frames", "6:10", "--points", "m03,m08,tip", "-o", str(out), "-q"]
    assert main(args) == 0
    capsys.readouterr()
    s = load_project(out, read_only=True)
    flagged = np.argwhere(
        (np.asarray(s.review) == Review.FLAGGED) & (np.asarray(s.provenance) == Provenance.TRACKED)
    )
    why = session_flag_reasons(s)
    assert len(flagged) > 0  # measured 4 (the wing edge-on in camera 3, frame 8)
    assert set(why) == {tuple(k) for k in flagged.tolist()}  # every flag says why
    assert all(why.values())


def test_the_review_queue_shows_the_reason_after_reopening(qapp, tmp_path):
    """The window's outliers panel, on the project reopened: the "why" line and the table
    give the tracker's reason, as before saving."""
    from PySide6 import QtCore, QtWidgets

    from wingdigitizer.gui import messages
    from wingdigitizer.gui.main_window import MainWindow
    from wingdigitizer.synthetic.rigs import locust_rig

    path = save_project(_tracked_session(locust_rig()), tmp_path / "t.wdproj")
    w = MainWindow(autosave_interval_s=None)
    try:
        with messages.intercept(answers={"question": False}):
            assert w.open_project(path)
            QtWidgets.QApplication.processEvents()
            w.panels.refresh_outliers()
            panel = w.panels.outliers_panel
            rows = {(o.camera, o.frame, o.point): r for r, o in enumerate(panel.queue)}
            r = rows[(2, 1, 1)]  # camera 3, frame 1, point b
            panel.choose(r)
            QtWidgets.QApplication.processEvents()
            assert panel.why.text().endswith(f"flagged by the tracker: {WHY_EDGE} (RPE unknown)")
            assert panel.table.item(r, 4).text() == "edge-on · tracker"  # in short
            assert panel.table.item(r, 4).toolTip() == f"flagged by the tracker: {WHY_EDGE}"
    finally:
        w.close()
        w.deleteLater()
        for _ in range(3):
            QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
            QtWidgets.QApplication.processEvents()
