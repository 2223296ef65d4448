"""Outline (edge) points matched along epipolar curves (issue #11), against rendered truth.

The frames are the demo's wing (`SceneRenderer`: 8-bit, sensor noise 1.5 grey levels), seen
by the distorted locust rig; the truth is the scene's outline curve, projected. Clicks are
the true outline points plus 0.3 px Gaussian noise (the demo's click noise). The "true
crossing" in camera k is where the epipolar curve of the (snapped) click crosses the outline
as rendered, projected (`outline_truth.true_crossing`, `outline_truth.rendered_outline`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from outline_truth import frame_truth, point_polyline_distance, render, true_crossing

from wingdigitizer.digitize.points import PointDef, check_kind
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.demo import demo_scene
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.tracking.outline import EdgeImages, OutlineMatcher, sample_polyline
from wingdigitizer.tracking.outline_session import apply_match, ensure_outline_point, matcher_for

CLICK_NOISE_PX = 0.3
N_OUTLINE = 40


def _corner_mask(scene, n):
    """Outline samples within 4 mm of the tip or of the wing root (corners of the outline)."""
    ow = scene.outline_wing(n)
    return (np.linalg.norm(ow - scene.tip_wing, axis=1) < 4.0) | (ow[:, 0] < 4.0)


def _evaluate(rig, scene, frames, ref, rng, matcher=None, truth_rig=None):
    """Errors of every match against the true crossing; 3D distances and error estimates."""
    m = matcher or OutlineMatcher(rig)
    truth_rig = truth_rig or rig
    corner = _corner_mask(scene, N_OUTLINE)
    rows, pts3 = [], []
    for frame in frames:
        imgs = render(scene, truth_rig, frame)
        X, uv, vis, dense = frame_truth(scene, truth_rig, frame, N_OUTLINE)
        duv = truth_rig.project(dense)
        ims = EdgeImages(rig, imgs)
        for p in np.flatnonzero(vis):
            res = m.match(ims, ref, uv[ref, p] + rng.normal(0, CLICK_NOISE_PX, 2))
            assert res.ok, res.message  # every click is on the outline
            all_steep = True
            for k in range(rig.n_cameras):
                if k == ref:
                    continue
                xy_t, ang = true_crossing(truth_rig, ref, res.views[ref].xy, k, duv[k], uv[k, p])
                v = res.views[k]
                err = float(np.linalg.norm(v.xy - xy_t)) if v.found else np.inf
                rows.append((err, ang, bool(v.flag), bool(corner[p]), v.crossing_deg))
                if k in res.used and not ang > 20:
                    all_steep = False
            if np.isfinite(res.X).all() and all_steep:
                pts3.append((point_polyline_distance(res.X, dense), res.error_mm))
    return np.array(rows), np.array(pts3)


@pytest.fixture(scope="module")
def demo_accuracy():
    rig = locust_rig(distortion=True)
    scene = demo_scene()
    rng = np.random.default_rng(20261217)
    return _evaluate(rig, scene, (0, 8, 17, 30), 0, rng)


def test_steep_crossings_match_the_true_outline(demo_accuracy):
    rows, _ = demo_accuracy
    err, ang, corner = rows[:, 0], rows[:, 1], rows[:, 3].astype(bool)
    flagged = rows[:, 2].astype(bool)
    steep = ang > 20
    assert steep.sum() > 150  # measured 257 view matches over 4 frames
    # Flagged matches are not trusted, so not counted: the edge's direction ill-defined (a
    # corner or a junction: `OutlineMatcher.min_coherence`), a shallow measured crossing, a
    # step where a line was clicked, or a view the other three place elsewhere
    # (`OutlineMatcher._odd_one_out`). They must stay few: measured 22 of 257 (8.6%; 23 of
    # 210, 11.0%, on frames 4, 12, 24, 36), and they fall on wrong matches: 40 of the 45
    # flagged on both frame sets are > 0.5 px off.
    trusted = steep & ~flagged
    assert np.mean(flagged[steep]) <= 0.1
    frac = np.mean(err[trusted] < 0.5)
    frac_edges = np.mean(err[trusted & ~corner] < 0.5)
    # Issue target: 95% within 0.5 px. Measured: 0.991 of the 235 trusted steep matches
    # (0.934 before lines that pair two ways took the wider reading and before the step and
    # leave-one-out flags; 0.88 before the line-on-a-step fit), 0.995 away from the tip and
    # root corners, 0.975 at them; median 0.040 px. On frames 4, 12, 24, 36 (seed 7): 0.984
    # (was 0.902). What is left: a click at the root snapped onto the body's edge, a vein
    # beside a marker dot read as one wider line.
    assert frac >= 0.95, frac
    assert frac_edges >= 0.97, frac_edges
    assert np.median(err[trusted]) < 0.1  # measured 0.041 px


def test_shallow_crossings_are_flagged(demo_accuracy):
    rows, _ = demo_accuracy
    ang, flagged = rows[:, 1], rows[:, 2].astype(bool)
    shallow = ang < 10
    assert shallow.sum() >= 20  # measured 42 (cam2 looks along the leading edge)
    assert flagged[shallow].all()  # measured: all 42 (one in 43 missed with another seed)


def test_crossing_angle_is_measured(demo_accuracy):
    rows, _ = demo_accuracy
    err, ang, meas = rows[:, 0], rows[:, 1], rows[:, 4]
    ok = (err < 0.5) & np.isfinite(meas)
    # The angle comes from the local edge direction; measured median error 1.40 deg.
    assert np.median(np.abs(meas[ok] - ang[ok])) < 3.0


def test_3d_points_lie_on_the_outline_within_their_error(demo_accuracy):
    _, pts3 = demo_accuracy
    assert len(pts3) > 60
    dist, est = pts3[:, 0], pts3[:, 1]  # distance to the true (rendered) 3D outline curve
    # Issue: within 2x the point's own error estimate. The estimate propagates each view's
    # edge localisation across the edge (so 1 / sin(crossing) along the epipolar curve) and
    # the click's, scaled up by the views' misfit (`OutlineMatcher._triangulate`).
    # Measured: all 89 points (0.966 before: 3 failed, two from a click snapped to the wrong
    # reading of a vein, one a wrong match at the root), largest ratio 1.04; on frames 4,
    # 12, 24, 36: 61 of 62, the one a click at the root snapped onto the body's edge, matched
    # consistently on the body in the other views (12.9 mm off, no check can see it).
    assert np.mean(dist <= 2 * est) >= 0.98
    # The estimate is not inflated to pass: measured median 0.048 mm (distances: median
    # 0.005 mm; 0.989 within 1x).
    assert np.median(est) < 0.08
    assert np.median(dist) < 0.02


def _strongly_distorted(rig: CameraRig, factor: float) -> CameraRig:
    return rig.with_cameras(
        [dataclasses.replace(c, distortion=c.distortion * factor) for c in rig.cameras]
    )


def test_match_follows_the_curved_epipolar_line():
    """With strong distortion the epipolar curve bends by pixels; the match stays on it."""
    rig = _strongly_distorted(locust_rig(distortion=True), 6.0)
    scene = demo_scene()
    frame = 17
    imgs = render(scene, rig, frame)
    X, uv, vis, dense = frame_truth(scene, rig, frame, N_OUTLINE)
    duv = rig.project(dense)
    right = OutlineMatcher(rig)
    straight = OutlineMatcher(_strongly_distorted(rig, 0.0))  # the pinhole model of the same rig
    rng = np.random.default_rng(3)
    errs, bends, wrong = [], [], []
    corner = _corner_mask(scene, N_OUTLINE)
    ims = EdgeImages(rig, imgs)
    for p in np.flatnonzero(vis & ~corner):
        click = uv[0, p] + rng.normal(0, CLICK_NOISE_PX, 2)
        res = right.match(ims, 0, click)
        res_straight = straight.match(ims, 0, click)
        for k in (1, 2, 3):
            xy_t, ang = true_crossing(rig, 0, res.views[0].xy, k, duv[k], uv[k, p])
            v = res.views[k]
            if not ang > 20 or not v.found:
                continue
            curve = v.curve
            a, b = curve[0], curve[-1]
            nrm = np.array([b[1] - a[1], a[0] - b[0]]) / np.linalg.norm(b - a)
            bends.append(abs((v.xy - a) @ nrm))  # how far the curve is from its chord here
            errs.append(np.linalg.norm(v.xy - xy_t))
            vs = res_straight.views[k]
            wrong.append(np.linalg.norm(vs.xy - xy_t) if vs.found else np.inf)
    errs, bends, wrong = map(np.array, (errs, bends, wrong))
    assert len(errs) > 25  # measured 34
    assert np.median(bends) > 2.0  # measured 5.7 px: the curve is far from a straight line
    assert np.mean(errs < 0.5) >= 0.85  # measured 0.94 (median 0.054 px; was 0.91, 0.21 px)
    # Ignoring the distortion (straight epipolar lines) loses the crossings: measured 0.59
    # within 0.5 px against 0.94 with the curve.
    assert np.mean(wrong < 0.5) < np.mean(errs < 0.5) - 0.2


# ------------------------------------------------------------------ bad input
@pytest.fixture(scope="module")
def frame0():
    rig = locust_rig(distortion=True)
    scene = demo_scene()
    imgs = render(scene, rig, 0)
    X, uv, vis, dense = frame_truth(scene, rig, 0, N_OUTLINE)
    return rig, scene, imgs, X, uv, vis


def test_click_far_from_any_edge_places_nothing(frame0):
    rig, _, imgs, *_ = frame0
    res = OutlineMatcher(rig).match(imgs, "cam1", (100.0, 900.0))  # plain background
    assert not res.ok
    assert "no edge within 4 px" in res.message and "cam1" in res.message
    assert not np.isfinite(res.xy).any()
    s = Session.from_rig(rig, 1)
    ensure_outline_point(s, "o01")
    with pytest.raises(InputError, match="no edge"):
        apply_match(s, "o01", 0, res)
    assert s.n_observations() == 0


def test_curve_missing_an_image_is_said(frame0):
    rig, _, imgs, X, uv, vis = frame0
    away = Camera.look_at(
        "cam4",
        (1280, 512),
        3050.0,
        (-120.0, -300.0, -210.0),
        (-120.0, -300.0, -1000.0),
        up=(0, 1, 0),
    )  # looks straight down
    rig2 = rig.with_cameras(list(rig.cameras[:3]) + [away])
    imgs2 = list(imgs[:3]) + [np.zeros((512, 1280), np.uint8)]
    p = int(np.flatnonzero(vis)[20])
    res = OutlineMatcher(rig2).match(imgs2, 0, uv[0, p])
    assert res.ok
    assert "misses cam4's image" in res.views[3].flag
    assert not res.views[3].found
    assert sum(v.found for v in res.views[1:3]) >= 1  # the other cameras still match


def test_no_calibration_is_refused():
    s = Session(2, 3)
    with pytest.raises(InputError, match="needs a calibration"):
        matcher_for(s)
    with pytest.raises(InputError, match="needs a calibration"):
        OutlineMatcher(None)


def test_frames_of_the_wrong_size_are_refused(frame0):
    rig, _, imgs, *_ = frame0
    bad = list(imgs)
    bad[2] = imgs[2][:, :1000]
    with pytest.raises(InputError, match=r"cam3.*1000 x 1024 px.*1024 x 1024"):
        EdgeImages(rig, bad, frame=5)


# ------------------------------------------------------------- drawing, Tab, drag
def test_sample_polyline_is_even_in_arc_length():
    poly = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 60.0]])
    pts = sample_polyline(poly, 10)
    assert pts.shape == (10, 2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1)[[0, 1, 8]], 10.0)
    np.testing.assert_allclose(pts[[0, -1]], poly[[0, -1]])
    with pytest.raises(InputError, match="at least two"):
        sample_polyline(poly[:1])


def test_drawn_outline_gives_ten_matched_points(frame0):
    rig, scene, imgs, X, uv, vis = frame0
    idx = np.flatnonzero(vis)[18:28]  # the trailing edge, drawn with 4 clicks
    drawn = uv[0, idx[[0, 3, 6, 9]]]
    ms = OutlineMatcher(rig).match_polyline(imgs, 0, drawn, 10)
    assert len(ms) == 10
    assert sum(m.ok for m in ms) >= 9  # measured 10 (a chord may leave the edge slightly)
    assert all(np.isfinite(m.X).all() for m in ms if m.ok)


def test_tab_cycles_and_drag_overrides(frame0):
    rig, _, imgs, X, uv, vis = frame0
    m = OutlineMatcher(rig)
    res = m.match(imgs, 0, uv[0, np.flatnonzero(vis)[30]])
    k = next(k for k in (1, 2, 3) if res.views[k].found and len(res.views[k].candidates) >= 2)
    first = res.views[k].xy.copy()
    nxt = m.next_candidate(res, k)
    assert nxt.views[k].chosen == 1
    assert not np.allclose(nxt.views[k].xy, first)
    back = nxt
    for _ in range(len(res.views[k].candidates) - 1):
        back = m.next_candidate(back, k)
    np.testing.assert_allclose(back.views[k].xy, first)  # wraps round
    dragged = m.with_position(res, k, first + [3.0, -2.0])
    np.testing.assert_allclose(dragged.views[k].xy, first + [3.0, -2.0])
    assert dragged.views[k].flag == "" and k in dragged.used
    assert not np.allclose(dragged.X, res.X)  # the 3D point follows the hand


# ------------------------------------------------------------------ frame to frame
def test_next_frame_proposals_follow_the_wing():
    """Frames 0, 1 clicked; frame 2 proposed from them (the wing moves 10-30 px a frame)."""
    rig = locust_rig(distortion=True)
    scene = demo_scene()
    m = OutlineMatcher(rig)
    truth = [frame_truth(scene, rig, f, N_OUTLINE) for f in (0, 1, 2)]
    ok = np.logical_and.reduce([t[2] for t in truth]) & ~_corner_mask(scene, N_OUTLINE)
    idx = np.flatnonzero(ok)[::3][:10]
    prev = [
        np.array([r.X for r in m.match_many(render(scene, rig, f), 0, truth[f][1][0, idx])])
        for f in (0, 1)
    ]
    props = m.propose(render(scene, rig, 2), prev[1], 0, X_before=prev[0])
    assert len(props) == len(idx)
    dense2 = truth[2][3]
    d = np.array([point_polyline_distance(r.X, dense2) for r in props if r.ok])
    moved = np.array([point_polyline_distance(x, dense2) for x in prev[1]])
    assert len(d) >= 8  # measured: all 9 proposed (idx holds 9 points)
    # Back on the outline: measured median 0.006 mm, where the previous points are 2.6 mm off.
    assert np.median(d) < 0.06 and np.median(moved) > 10 * np.median(d)
    # Without the frame before, the prediction is the old position: a jump is refused, not
    # placed on another edge (measured: the proposals made are within 0.4 mm of the outline,
    # the wing's edges are millimetres apart).
    still = m.propose(render(scene, rig, 2), prev[1], 0)
    for r in still:
        if r.ok:
            assert point_polyline_distance(r.X, dense2) < 1.0
        else:
            assert "mm from the prediction" in r.message or "no edge within" in r.message


# --------------------------------------------------------------- kinds and storage
def test_point_kind():
    assert PointDef("a").kind == "feature"
    assert PointDef("a", "hindwing outline", "edge").kind == "outline"
    assert PointDef("a", kind="outline").is_outline
    with pytest.raises(InputError, match="unknown point kind"):
        check_kind("curve")


def test_session_point_kinds_are_undoable_and_kept(frame0):
    rig = frame0[0]
    s = Session.from_rig(rig, 2, points=["m01"])
    i = ensure_outline_point(s, "o01", "hindwing outline")
    assert s.point_kinds() == ("feature", "outline")
    s.rename_point("o01", "edge01")
    s.set_point_group("edge01", "outline")
    assert s.points[i] == PointDef("edge01", "outline", "outline")
    s.set_point_kind("m01", "outline")
    s.undo()
    assert s.point_kinds() == ("feature", "outline")
    snap = s.snapshot()
    assert Session.from_snapshot(snap).point_kinds() == ("feature", "outline")


def test_apply_match_is_one_undo_step(frame0):
    rig, _, imgs, X, uv, vis = frame0
    res = OutlineMatcher(rig).match(imgs, 0, uv[0, np.flatnonzero(vis)[30]])
    s = Session.from_rig(rig, 1)
    ensure_outline_point(s, "o01")
    n = apply_match(s, "o01", 0, res)
    assert n == sum(v.found for v in res.views) >= 3
    k = next(v.camera for v in res.views[1:] if v.found)
    assert s.observation("o01", k, 0).provenance.name == "EPIPOLAR"
    assert s.observation("o01", 0, 0).provenance.name == "MANUAL"
    s.undo()
    assert s.n_observations() == 0


def test_project_file_keeps_kinds_and_reads_old_files(tmp_path, frame0):
    import h5py

    from wingdigitizer.io.project import load_project, save_project

    s = Session.from_rig(frame0[0], 2, points=["m01"])
    ensure_outline_point(s, "o01")
    path = tmp_path / "p.wdproj"
    save_project(s, path)
    assert load_project(path).point_kinds() == ("feature", "outline")
    with h5py.File(path, "a") as h:  # a file from before point kinds (and checksums)
        del h["points/kinds"]
        del h["meta"].attrs["checksums"]
    assert load_project(path).point_kinds() == ("feature", "feature")
    with h5py.File(path, "a") as h:
        h["points"].create_dataset(
            "kinds", data=np.array(["feature", "blob"], dtype=object), dtype=h5py.string_dtype()
        )
    with pytest.raises(InputError, match="point kinds are invalid"):
        load_project(path)


def test_local_outline_distance_measures_across_the_nearby_outline_only():
    """The benchmark's "within 0.5 px of the true outline" (issue 22): across the outline
    near the true crossing, and a match on another stretch of it is not on it."""
    from outline_truth import local_outline_distance

    # A long thin loop: the upper margin y = 0 and the lower one y = 10, x 0..100.
    t = np.linspace(0, 100, 201)
    outline = np.concatenate([np.c_[t, np.zeros_like(t)], np.c_[t[::-1], np.full_like(t, 10.0)]])
    near = np.array([50.0, 0.0])
    # 0.3 px across the upper margin, 1.2 px along it from the crossing: 0.3.
    assert local_outline_distance(np.array([51.2, 0.3]), outline, near) == pytest.approx(0.3)
    # On the lower margin (another stretch of the outline): not near the crossing.
    assert local_outline_distance(np.array([50.0, 10.0]), outline, near) == pytest.approx(10.0)
    # Nothing of the outline near: inf.
    assert local_outline_distance(near, outline, np.array([500.0, 500.0])) == np.inf


def test_a_view_without_a_match_says_how_far_its_edges_are():
    """`OutlineMatcher._unmatched_why`: where the other cameras place the point, the view's
    nearest edge on its curve and how far from it (a misread edge a few px off, or nothing
    near); without a 3D point, that no two views agree; again after a Tab (the point moved)."""
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline import OutlineMatch, ViewMatch

    rig = locust_rig()
    m = OutlineMatcher(rig)
    X = np.zeros(3)
    uv = rig.project(X[None])[:, 0]
    cands = tuple(
        EdgeCandidate(uv[2] + off, 0.0, 40.0, 60.0, 0.3, "line") for off in ([2.9, 0.0], [40, 3])
    )
    base = "no edge in cam3 agrees with the other cameras"
    views = [ViewMatch(k, uv[k], 60.0, "") for k in range(rig.n_cameras)]
    views[2] = ViewMatch(2, np.full(2, np.nan), np.nan, base, cands)
    got = m._unmatched_why(OutlineMatch(0, uv[0], tuple(views), X, 0.01, (0, 1, 3)))
    assert got.views[2].flag == (
        base + ": the nearest of its 2 edges on the curve is 2.9 px from where "
        "cam1+cam2+cam4 place the point"
    )
    assert got.flags[1] == "" and got.flags[3] == ""
    again = m._unmatched_why(got)  # idempotent: the reason is rebuilt, not appended to
    assert again.views[2].flag == got.views[2].flag
    none = m._unmatched_why(OutlineMatch(0, uv[0], tuple(views), np.full(3, np.nan), np.nan, ()))
    assert none.views[2].flag == base + ": no two views agree on one point"
