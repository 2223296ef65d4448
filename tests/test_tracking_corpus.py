"""Tracking on the flight corpus (issue #21): free flight, edge-on cameras, flags with reasons.

Half-size renders (`corpus_fixtures`), the reference beat 0:50 clicked (truth + 0.3 px), the
tip and the body points in every frame, the 20 frames after the reference tracked. Measured
values beside the tolerances; the full-size figures of every sequence are in docs/tracking.md
(`tests/benchmarks/bench_tracking_corpus.py`).
"""

from __future__ import annotations

import numpy as np
import pytest
from corpus_fixtures import corpus_sequence

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.synthetic import corpus
from wingdigitizer.tracking import ArrayFrames, track_predictive, track_reference

FRAMES = 70  # the reference beat and 20 frames of the next


def _reference_run(name, **session_kw):
    seq = corpus_sequence(name, frames=FRAMES)
    s = corpus.make_session(seq, **session_kw)
    rep = track_reference(
        s, ArrayFrames(seq.frames), reference=seq.reference, guide="tip", points=seq.point_names
    )
    N = len(seq.point_names)
    fm = np.zeros(seq.n_frames, bool)
    fm[seq.reference[1] :] = True
    res = corpus.truth_errors(
        seq, np.asarray(s.xy)[:, :, :N], fm, np.asarray(s.review)[:, :, :N] == Review.FLAGGED
    )
    return seq, s, rep, res


@pytest.fixture(scope="module")
def hoverfly_run():
    return _reference_run("hoverfly_junctions")


def test_free_flight_predicted_in_the_body_frame(hoverfly_run):
    """The hoverfly-like wing in free flight (body drifting and turning): predicted in the
    body's frame from the body points."""
    seq, s, rep, res = hoverfly_run
    assert any("body's frame" in w for w in rep.warnings)
    assert res["recall_1px"] >= 0.95  # measured 0.989 (before issue 21: 0.03 at full size)
    assert res["median_px"] <= 0.2  # measured 0.097 px (half size: spots ~3 px across)
    assert res["flagged_frac"] <= 0.10  # measured 0.024
    assert res["unflagged_wrong_frac"] <= 0.005  # measured 0


def test_every_flag_says_why(hoverfly_run):
    _, s, rep, _ = hoverfly_run
    assert len(rep.reasons) == rep.placed
    fl = rep.flagged_mask
    assert fl.any()
    assert all(r for r, f in zip(rep.reasons, fl, strict=True) if f)
    assert not any(r for r, f in zip(rep.reasons, fl, strict=True) if not f)
    known = (
        "RPE",
        "from where the other cameras",
        "poor match",
        "ambiguous",
        "from the prediction",
        "edge-on",
        "worse than it usually does",
    )
    assert all(any(k in r for k in known) for r in rep.reasons if r)


def test_edge_on_cameras_flagged_or_skipped():
    """fly_bare_edge: two cameras see the wing nearly edge-on for part of the stroke; the
    features there are not placed unflagged (invisible: truth |cos| < 0.2)."""
    seq, s, rep, res = _reference_run("fly_bare_edge")
    assert res["unflagged_wrong_frac"] <= 0.012  # measured 0.0063 (goal 0.005: not met here)
    assert res["recall_1px"] >= 0.78  # measured 0.818 (full size, 150 frames: 0.91)
    assert res["median_px"] <= 0.2  # measured 0.093 px
    assert any("edge-on" in r for r in rep.reasons)


def _every_flag_says_why(rep, session):
    """The predictive tracker's flags each with a reason (issue 21; they had none), kept on
    the session for the review queue and the project file."""
    from wingdigitizer.tracking.common import session_flag_reasons

    fl = rep.flagged_mask
    assert fl.any() and len(rep.reasons) == rep.placed
    assert all(r for r, f in zip(rep.reasons, fl, strict=True) if f)
    assert not any(r for r, f in zip(rep.reasons, fl, strict=True) if not f)
    review = np.asarray(session.review)
    prov = np.asarray(session.provenance)
    n_flagged = int(((review == Review.FLAGGED) & (prov == Provenance.TRACKED)).sum())
    assert n_flagged and len(session_flag_reasons(session)) == n_flagged


def test_predictive_through_a_corpus_beat():
    """Predictive tracking from one clicked frame (no tip, no body) through 40 frames of the
    marked locust wing at full size."""
    seq = corpus_sequence("locust_marked", frames=40, scale=1.0)
    s = corpus.make_session(seq, digitized_frames=[0], tip=False, body=False)
    rep = track_predictive(s, ArrayFrames(seq.frames), points=seq.point_names, frame_range=(0, 40))
    _every_flag_says_why(rep, s)
    N = len(seq.point_names)
    fm = np.ones(40, bool)
    fm[0] = False
    res = corpus.truth_errors(
        seq, np.asarray(s.xy)[:, :, :N], fm, np.asarray(s.review)[:, :, :N] == Review.FLAGGED
    )
    # measured 0.994 (0.988 without the fill back; 0.924 before the edge-on handling)
    assert res["recall_1px"] >= 0.95
    assert res["median_px"] <= 0.2  # measured 0.034 px
    # measured 0.013 (0.036 before): placements seen nearly edge-on (|cos| 0.15-0.2); the
    # goal 0.005 is not met
    assert res["unflagged_wrong_frac"] <= 0.03


@pytest.mark.slow
def test_predictive_back_after_three_cameras_edge_on():
    """fly_bare_edge (half size, 40 frames, from frame 0 only): three of the four cameras see
    the wing edge-on at once (frames 11-26); the points are carried by the one camera left
    and the wing's shape, and found again - each by its own feature, not a neighbour - when
    the cameras come back (issue 21). The fill back then tracks back from there into the
    frames the run left empty or flagged, and never changes what the run placed unflagged."""
    seq = corpus_sequence("fly_bare_edge", frames=40)
    N = len(seq.point_names)
    fm = np.ones(seq.n_frames, bool)
    fm[0] = False
    late = np.zeros(seq.n_frames, bool)
    late[30:] = True
    out = {}
    for fill_back in (False, True):
        s = corpus.make_session(seq, digitized_frames=[0], tip=False, body=False)
        rep = track_predictive(
            s,
            ArrayFrames(seq.frames),
            points=seq.point_names,
            frame_range=(0, seq.n_frames),
            fill_back=fill_back,
        )
        xy = np.asarray(s.xy)[:, :, :N]
        fl = np.asarray(s.review)[:, :, :N] == Review.FLAGGED
        res = corpus.truth_errors(seq, xy, fm, fl)
        res["late"] = corpus.truth_errors(seq, xy, late, fl)["recall_1px"]
        out[fill_back] = (rep, s, xy, fl, res)
    # Forward only. Before issue 21's last rounds: recall 0.684, unflagged wrong 24.8% (points
    # that came back on a neighbour, in every camera at once); before y21p: 0.732, 4.9%.
    # Half size: the spots are 2-3 px across, the edge-on phase nearly half of the 40 frames.
    res = out[False][4]
    assert res["recall_1px"] >= 0.82  # measured 0.862
    assert res["unflagged_wrong_frac"] <= 0.03  # measured 0.004
    # With the fill back (the default; full size, 150 frames, seeds 0-7: recall 0.97-0.98).
    rep, s, xy, fl, res = out[True]
    assert res["recall_1px"] >= 0.88  # measured 0.912
    # measured 0.011: correct placements where truth calls the spot edge-on (|cos| < 0.2)
    assert res["unflagged_wrong_frac"] <= 0.03
    assert res["late"] >= 0.85  # measured 0.916 (0.910 forward only; 0.629 before y21p)
    assert not rep.stopped
    _every_flag_says_why(rep, s)
    assert any("edge-on" in r for r in rep.reasons)
    # What the run placed unflagged is left as it was; the fill back only adds.
    xa, fa = out[False][2], out[False][3]
    trusted = np.isfinite(xa).all(-1) & ~fa
    assert np.array_equal(xa[trusted], xy[trusted]) and not fl[trusted].any()
    added = np.isfinite(xy).all(-1) & ~np.isfinite(xa).all(-1)
    assert added.sum() >= 40  # measured 74


def test_flag_reasons_reach_the_review_queue(hoverfly_run, qtbot):
    """The reasons stay with the session's flagged observations (while unchanged) and the
    outliers panel shows them in short in its Flag column, in full in its tooltip."""
    from wingdigitizer.gui.outliers_panel import OutliersPanel
    from wingdigitizer.tracking import session_flag_reasons
    from wingdigitizer.tracking.flag_words import short_reason

    seq, s, rep, _ = hoverfly_run
    why = session_flag_reasons(s)
    k = int(np.flatnonzero(rep.flagged_mask)[0])
    key = (int(rep.cameras[k]), int(rep.frames[k]), int(rep.points[k]))
    assert why[key] == rep.reasons[k]
    assert len(why) <= int(rep.flagged_mask.sum())
    queue = [o for o in s.outliers(compute=False) if (o.camera, o.frame, o.point) in why]
    assert queue
    panel = OutliersPanel()
    qtbot.addWidget(panel)
    panel.set_queue(queue, s.point_names, s.camera_names, reasons=why)
    o = queue[0]
    full = why[(o.camera, o.frame, o.point)]
    assert panel.table.item(0, 4).text() == f"{short_reason(full)} · tracker"
    assert panel.table.item(0, 4).toolTip() == f"flagged by the tracker: {full}"
    # Changed by hand: no longer the tracker's, no reason.
    s.set_many([key[2]], [key[0]], [key[1]], [[1.0, 1.0]], provenance="manual")
    assert key not in session_flag_reasons(s)


def test_templates_warped_into_another_view():
    """A feature's template from one camera, warped into another camera's view by the surface's
    local orientation (`_view_warp`, normals from the neighbouring features' 3D positions),
    looks as that camera sees it: the bare-edged fly's junction spots, every pair of cameras
    that see a spot at |cos| > 0.3, every third of 30 frames (half size)."""
    from wingdigitizer.tracking import match as M
    from wingdigitizer.tracking.predictive import _normals_of, _view_warp

    seq = corpus_sequence("fly_bare_edge")
    tr, rig, t = seq.truth, seq.rig, 11
    w = M._gauss_window(t)
    plain, warped = [], []
    for f in range(0, seq.n_frames, 3):
        X = tr["points"][f]
        nrm = _normals_of(X)
        for ct in range(rig.n_cameras):
            for cd in range(rig.n_cameras):
                ok = tr["points_visible"][ct, f] & tr["points_visible"][cd, f]
                idx = np.flatnonzero(ok & (tr["points_cos_view"][ct, f] > 0.3))
                if ct == cd or not len(idx):
                    continue
                img_t, img_d = M.plane(seq.frames[ct][f]), M.plane(seq.frames[cd][f])
                target = M.patches(img_t, tr["points_uv"][ct, f, idx], t)
                uv_d = tr["points_uv"][cd, f, idx]
                plain.append(M.ncc(target, M.patches(img_d, uv_d, t), w))
                warped.append(
                    M.ncc(target, _view_warp(rig, img_d, cd, ct, X[idx], nrm[idx], uv_d, t), w)
                )
    plain, warped = np.concatenate(plain), np.concatenate(warped)
    assert len(plain) > 300  # measured 696 pairs
    assert np.median(warped) >= 0.95  # measured 0.977 (as it is: 0.818)
    assert np.percentile(warped, 10) >= 0.8  # measured 0.881 (as it is: 0.522)
    assert np.mean(warped > plain) >= 0.9  # measured 0.996
