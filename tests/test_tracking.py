"""Template tracking against rendered truth (issue #10).

Sequences: `wingdigitizer.synthetic.sequences.render_sequence` at 0.75 x the demo rig
(768 x 768 and 960 x 384 px, distorted lenses, ~0.13 mm/px, marked spots ~7 px across,
1.5 grey levels of sensor noise), with beat-to-beat variation of amplitude, phase, pitch,
twist and camber (`WingScene` variation 1). Clicks are truth + 0.3 px Gaussian noise per
axis. Measured values are written beside each tolerance.
"""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.sequences import cached_sequence, digitize_from_truth
from wingdigitizer.tracking import (
    ArrayFrames,
    TrackingCancelled,
    TrackOptions,
    _kernels,
    open_session_frames,
    session_scores,
    track_predictive,
    track_reference,
)
from wingdigitizer.tracking import match as M
from wingdigitizer.tracking.reference import _CHUNK

MARKERS = [f"m{i + 1:02d}" for i in range(30)]
REF = (30, 60)  # the second of three beats is the reference


@pytest.fixture(scope="module")
def beats3():
    """3 beats of 30 frames (90 frames, ~5 s to render)."""
    return cached_sequence(n_beats=3, wingbeat_frames=30, scale=0.75)


@pytest.fixture(scope="module")
def beat60():
    """One beat of 60 frames (+6) for frame-to-frame tracking (~5 s to render)."""
    return cached_sequence(n_beats=1.1, wingbeat_frames=60, scale=0.75)


def new_session(seq, frames, **kw) -> Session:
    s = Session.from_rig(seq.rig, seq.n_frames, points=[*MARKERS, "tip"])
    digitize_from_truth(seq, s, frames, **kw)
    return s


def errors(seq, s, frame_mask):
    """Errors (px) of the truth-visible observations (inf where none), placed mask, wrong
    (> 3 px from truth, or placed where truth says not visible) and flagged masks."""
    tr = seq.truth
    xy = np.asarray(s.xy)[:, :, :30]
    err = np.linalg.norm(xy - tr["markers_uv"], axis=-1)
    vis = tr["markers_visible"] & frame_mask[None, :, None]
    e = np.where(np.isfinite(err), err, np.inf)[vis]
    placed = np.isfinite(xy).all(-1) & frame_mask[None, :, None]
    wrong = placed & ~(err <= 3)
    flagged = np.asarray(s.review)[:, :, :30] == Review.FLAGGED
    return e, placed, wrong, flagged


# ---------------------------------------------------------------------------- matching
def _blob(shape, centre, sigma=1.6):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return 200 - 150 * np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma**2))


def test_refinement_beats_quadratic_peak():
    """LK on the template reduces the pixel-locking error of the 3x3 quadratic fit on a
    sharp spot (Gaussian sigma 0.7 px, noise-free, sub-pixel phases uniform)."""
    rng = np.random.default_rng(3)
    T = M.patches(_blob((41, 41), (20.0, 20.0), 0.7).astype(np.float32), [[20.0, 20.0]], 11)
    e_quad, e_lk = [], []
    for _ in range(40):
        c = np.array([30.0, 25.0]) + rng.uniform(-0.5, 0.5, 2)
        img = _blob((60, 60), c, 0.7).astype(np.float32)
        pred = c + rng.uniform(-3, 3, 2)
        q, ok = M.search(img, T, pred[None], 6)
        r = M.match(img, T, pred[None], 6)
        e_quad.append(np.linalg.norm(q[0] - c))
        e_lk.append(np.linalg.norm(r.xy[0] - c))
        assert r.score[0] > 0.95  # measured >= 0.956 (a sharp spot resampled bilinearly)
    # Measured: quadratic median 0.060 px (max 0.086), LK 0.032 (max 0.043); the rest is the
    # bilinear resampling of a spot this sharp. On the rendered spots: 0.072 -> 0.037 px.
    assert np.median(e_lk) < 0.6 * np.median(e_quad)
    assert np.max(e_lk) < 0.06


def test_symmetric_centre_removes_click_noise():
    rng = np.random.default_rng(4)
    img = _blob((40, 40), (20.3, 19.6)).astype(np.float32)
    clicks = np.array([20.3, 19.6]) + rng.normal(0, 0.3, (50, 2))
    c, moved = M.symmetric_centres(img, clicks, 11)
    assert moved.all()
    err = np.linalg.norm(c - [20.3, 19.6], axis=1)
    assert err.max() < 0.01  # measured 3e-4 px (clicks 0.3 px off)


@pytest.mark.skipif(not _kernels.available(), reason="numba is not installed")
@pytest.mark.parametrize("method", ["ssd", "ncc"])
def test_compiled_matching_agrees_with_numpy(beats3, method):
    """The compiled pass (`tracking._kernels`) finds what `search` + `refine` + `ncc` find, on
    rendered frames (uint8) and a float image, predictions up to 3 px off, some near or past
    the edge. Positions agree within the refinement's stopping step (0.01 px: rounding may
    stop one of them an iteration earlier); scores and ambiguities to float32 rounding."""
    rng = np.random.default_rng(5)
    tr = beats3.truth
    worst = {"xy": 0.0, "score": 0.0, "amb": 0.0, "sym": 0.0}
    for c in range(4):
        ref, img = beats3.frames[c][35], beats3.frames[c][70]
        T = M.patches(ref, tr["markers_uv"][c, 35], 11)
        pred = tr["markers_uv"][c, 70] + rng.uniform(-3, 3, (30, 2))
        h, w = img.shape
        pred[:3] = [[-4.0, 20.0], [w - 3.0, h / 2], [w / 2, h + 7.0]]  # off / at the edge
        pred[3] = np.nan
        for im in (img, img.astype(np.float32) * 0.7 + 9):
            a = M.match(im, T, pred, 8, method, compiled=False)
            b = M.match(im, T, pred, 8, method, compiled=True)
            assert np.array_equal(a.ok, b.ok) and np.isnan(b.xy[~b.ok]).all()
            assert np.array_equal(np.isnan(a.ambiguity), np.isnan(b.ambiguity))
            worst["xy"] = max(worst["xy"], np.abs(a.xy - b.xy)[a.ok].max())
            worst["score"] = max(worst["score"], np.abs(a.score - b.score)[a.ok].max())
            worst["amb"] = max(worst["amb"], np.nanmax(np.abs(a.ambiguity - b.ambiguity)))
        clicks = tr["markers_uv"][c, 35] + rng.normal(0, 0.3, (30, 2))
        (ca, ma), (cb, mb) = (M.symmetric_centres(ref, clicks, 11, compiled=k) for k in (0, 1))
        assert np.array_equal(ma, mb)
        worst["sym"] = max(worst["sym"], np.abs(ca - cb).max())
    assert worst["xy"] <= 0.01  # measured 0.00016 (ssd), 0.00007 px (ncc)
    assert worst["score"] <= 1e-3  # measured 1.7e-5 (ssd), 1.5e-6 (ncc)
    assert worst["amb"] <= 1e-3  # measured 7e-7 (ssd), 5e-5 (ncc)
    assert worst["sym"] <= 0.005  # measured 1.4e-7 px


@pytest.mark.skipif(not _kernels.available(), reason="numba is not installed")
def test_compiled_patches_and_search_areas_agree_with_numpy(beats3):
    """The compiled `patches` is the numpy one's arithmetic (bit for bit, uint8 and float
    images, centres off the image and NaN); the kernel's own search areas (a radius per
    template, NaN ones, halves rounded to even) are `_search_areas`' (same results as the
    kernel fed with them)."""
    rng = np.random.default_rng(6)
    img = beats3.frames[1][40]
    c = rng.uniform(-12, max(img.shape) + 12, (300, 2))
    c[::17] = np.nan
    c[:4] = [[100.5, 200.5], [101.5, 3.5], [5.5, 7.25], [0.0, 0.0]]
    for im in (img, img.astype(np.float32) * 0.7 + 9):
        with _kernels.use_compiled(False):
            a = M.patches(im, c, 11)
        b = M.patches(im, c, 11)
        assert a.dtype == b.dtype == np.float32 and np.array_equal(a, b)
    T = M.patches(img, c + 0.4, 11)
    rad = rng.integers(1, 20, len(c)).astype(float)
    rad[::5] = np.nan
    for radius in (rad, 3.0, 0.4):
        r, cx, cy, x0, x1, y0, y1, live = M._search_areas(img.shape, 11, c, radius)
        w = M._gauss_window(11)
        xy, score, amb = _kernels.match_points(
            img, T, cx, cy, x0, x1, y0, y1, live, r, "ssd", 3, 0.01, M._MAX_REFINE_SHIFT_PX, w
        )
        res = M.match(img, T, c, radius)
        assert np.array_equal(res.ok, live) and live.sum() > 50  # 94 of 300 inside
        for u, v in ((res.xy, xy), (res.score, score), (res.ambiguity, amb)):
            assert np.array_equal(u, v, equal_nan=True)


@pytest.mark.skipif(not _kernels.available(), reason="numba is not installed")
def test_compiled_staged_search_is_the_stages_of_match_frame(beats3):
    """`_kernels.match_staged` (reference tracking's near / full / widened / other-template
    searches of one image in one compiled call) places what the numpy stages
    (`reference._match_stages`, one `match` per stage) place, bit for bit: predictions up to
    6 px off (so that every stage runs), a few points without another template."""
    from wingdigitizer.tracking import reference as RF

    rng = np.random.default_rng(7)
    tr = beats3.truth
    c, P = 2, tr["markers_uv"].shape[2]
    T_ref = np.stack([M.patches(beats3.frames[c][r], tr["markers_uv"][c, r], 11) for r in (30, 33)])
    T_ref = T_ref[None].repeat(3, 0)  # (C, R, P, t, t): camera c's templates
    img = beats3.frames[c][70]
    idx = np.arange(P)
    pred = tr["markers_uv"][c, 70] + rng.uniform(-6, 6, (P, 2))
    rad = rng.integers(3, 12, P).astype(float)
    near = np.minimum(np.maximum(3.0, np.ceil(0.5 * rad)), rad)
    alt = np.where(rng.random(P) < 0.8, 1, -1)
    pr = {"src": np.zeros((3, P), int)}
    opts = TrackOptions()
    cap = 48.0
    res = {"wide": np.zeros((3, P), bool)}
    a = RF._match_stages(img, T_ref, c, idx, pr, pred, rad, near, alt, cap, opts, res)
    xy, sc, am, ok, wide = _kernels.match_staged(
        img, T_ref[c], pr["src"][c], alt, idx, pred, rad, near,
        np.minimum(np.ceil(rad * RF._WIDEN), cap), opts.flag_score, opts.flag_ambiguity,
        "ssd", 3, 0.01, M._MAX_REFINE_SHIFT_PX, M._gauss_window(11),
    )  # fmt: skip
    assert np.array_equal(a.ok, ok) and np.array_equal(res["wide"][c], wide)
    for u, v in ((a.xy, xy), (a.score, sc), (a.ambiguity, am)):
        assert np.array_equal(u, v, equal_nan=True)
    assert wide.any() and (sc < opts.flag_score).any()  # the later stages ran


@pytest.mark.skipif(not _kernels.available(), reason="numba is not installed")
def test_compiled_surface_normals_agree_with_numpy():
    """`reference._normals` compiled (`_kernels.normals_frames`) fits what the numpy path
    fits: the same points get a normal, the same normal to rounding (the neighbours' order
    and a Cholesky solve instead of LAPACK's), on a cambered, twisted sheet of points with
    frames partly unknown; and both are the sheet's normal."""
    from wingdigitizer.tracking import reference as RF

    rng = np.random.default_rng(8)
    u, v = rng.uniform(-1, 1, (2, 6, 60))
    X = np.stack([u * 20, v * 8, 0.6 * u**2 + 0.3 * u * v], -1)  # (6 frames, 60, 3) mm
    X[2, 10:] = np.nan  # 10 points, more than k = 8: compiled
    X[3, 7:] = np.nan  # 7 points: the one-by-one numpy path in both
    X[4, ::4] = np.nan
    a = RF._normals(X)
    with _kernels.use_compiled(False):
        b = RF._normals(X)
    fa, fb = np.isfinite(a).all(-1), np.isfinite(b).all(-1)
    assert np.array_equal(fa, fb) and fa.sum() > 200  # 242 (every known point)
    ang = np.degrees(np.arccos(np.clip(np.abs(np.sum(a * b, -1))[fa], 0, 1)))
    assert ang.max() < 1e-3  # measured 1.5e-6 deg
    gu, gv = -(1.2 * u + 0.3 * v) / 20, -(0.3 * u) / 8  # dz/dx, dz/dy of the sheet
    truth = np.stack([gu, gv, np.ones_like(u)], -1)
    truth /= np.linalg.norm(truth, axis=-1, keepdims=True)
    err = np.degrees(np.arccos(np.clip(np.abs(np.sum(a * truth, -1))[fa], 0, 1)))
    assert np.median(err) < 0.1  # measured 1.6e-4 deg (an exact quadratic)


def test_search_edges_and_sizes():
    img = _blob((50, 60), (7.3, 25.0)).astype(np.float32)
    T = M.patches(_blob((21, 21), (10, 10)).astype(np.float32), [[10.0, 10.0]], 11)
    # A radius much larger than the image is clipped to it; the blob near the edge is found.
    r = M.match(img, T, np.array([[30.0, 25.0]]), 500)
    assert r.ok[0] and np.linalg.norm(r.xy[0] - [7.3, 25.0]) < 0.05
    # A prediction outside the image, a NaN one, or one whose template would run off the
    # edge (within 5 px of it for an 11 px template) is not searched.
    r = M.match(img, np.repeat(T, 3, 0), np.array([[-5.0, 25.0], [np.nan, 1.0], [3.0, 25.0]]), 5)
    assert not r.ok.any() and np.isnan(r.xy).all()
    # A template bigger than the image does not fit anywhere.
    big = np.zeros((1, 61, 61), np.float32)
    assert not M.match(img, big, np.array([[30.0, 25.0]]), 5).ok[0]
    with pytest.raises(InputError):
        M.search(img, T, np.array([[30.0, 25.0]]), 5, "sad")


# ---------------------------------------------------------------- reference tracking
@pytest.fixture(scope="module")
def ref_run(beats3):
    s = new_session(beats3, range(*REF))
    rep = track_reference(s, beats3, reference=REF, guide="tip", points=MARKERS)
    return s, rep


def test_reference_accuracy(beats3, ref_run):
    s, rep = ref_run
    mask = np.ones(beats3.n_frames, bool)
    mask[REF[0] : REF[1]] = False
    e, placed, wrong, flagged = errors(beats3, s, mask)
    assert len(e) > 4000  # 5172 truth-visible observations in the two other beats
    assert np.mean(e <= 1.0) >= 0.95  # measured 0.980
    assert np.median(e) <= 0.2  # measured 0.037 px
    unflagged_wrong = (wrong & ~flagged).sum() / placed.sum()
    assert unflagged_wrong <= 0.005  # measured 0.0004 (2 of 5362)
    assert rep.placed == placed.sum()
    assert rep.flagged == (placed & flagged).sum()  # measured 217 flagged (4.0%)
    assert np.all(np.asarray(s.provenance)[:, :, :30][placed] == Provenance.TRACKED)
    # the reference beat and the tip are untouched (manual)
    assert np.all(np.isin(np.asarray(s.provenance)[:, REF[0] : REF[1]], [0, Provenance.MANUAL]))


def test_reference_flags_join_outlier_queue_and_undo(beats3, ref_run):
    s, rep = ref_run
    queue = s.outliers()
    reasons = {o.reason for o in queue}
    assert "tracking" in reasons
    n_tracking = sum(o.reason == "tracking" for o in queue)
    assert n_tracking + sum(o.reason == "rpe" for o in queue) == len(queue)
    flagged = int((np.asarray(s.review) == Review.FLAGGED).sum())
    assert n_tracking <= flagged
    # worst first: RPE outliers (by RPE) before the tracking-only flags
    ranks = [o.reason for o in queue]
    assert "rpe" in ranks
    assert ranks.index("tracking") > max(i for i, r in enumerate(ranks) if r == "rpe")
    rpes = [o.rpe for o in queue if o.reason == "rpe"]
    assert rpes == sorted(rpes, reverse=True)
    o = next(o for o in queue if o.reason == "tracking")
    s.accept(o.point, o.camera, o.frame)
    assert (o.frame, o.point, o.camera) not in {(q.frame, q.point, q.camera) for q in s.outliers()}
    s.undo()
    scores = session_scores(s)
    assert len(scores) == rep.placed and min(scores.values()) >= 0.5
    # the whole run is one undo step
    before = s.n_observations()
    assert s.undo_label.startswith("Track with reference beat")
    s.undo()
    assert s.n_observations() == before - rep.placed
    s.redo()
    assert s.n_observations() == before


def test_reference_ncc_under_flicker(beats3):
    """Exposure changes of the tracked beats (gain 0.75, offset +25 grey levels)."""
    frames = [f.copy() for f in beats3.frames]
    for arr in frames:
        arr[: REF[0]] = np.clip(arr[: REF[0]] * 0.75 + 25, 0, 255).astype(np.uint8)
    s = new_session(beats3, range(*REF))
    track_reference(
        s,
        ArrayFrames(frames),
        reference=REF,
        guide="tip",
        points=MARKERS,
        targets=(0, 15),
        method="ncc",
    )
    mask = np.zeros(beats3.n_frames, bool)
    mask[:15] = True
    e, placed, wrong, flagged = errors(beats3, s, mask)
    assert np.mean(e <= 1.0) >= 0.95  # measured 0.959 (SSD: 0.961, its LK refinement fits
    assert np.median(e) <= 0.2  # measured 0.038 px             # no gain, the peak holds)
    assert (wrong & ~flagged).sum() == 0  # measured 0


def test_reference_keeps_manual_unless_asked(beats3):
    s = new_session(beats3, range(*REF))
    tr = beats3.truth
    c, f, p = np.nonzero(tr["markers_visible"][:, 5:6, :3])
    f = f + 5
    s.set_many(p, c, f, tr["markers_uv"][c, f, p] + 2.0, provenance="manual")
    s.accept(3, 0, 6) if np.isfinite(s.xy[0, 6, 3]).all() else None
    kept = np.asarray(s.xy)[c, f, p].copy()
    rep = track_reference(s, beats3, reference=REF, guide="tip", points=MARKERS[:3], targets=(5, 6))
    assert np.array_equal(np.asarray(s.xy)[c, f, p], kept)
    assert rep.kept == len(c)
    rep = track_reference(
        s, beats3, reference=REF, guide="tip", points=MARKERS[:3], targets=(5, 6), overwrite=True
    )
    assert np.linalg.norm(np.asarray(s.xy)[c, f, p] - tr["markers_uv"][c, f, p], axis=1).max() < 1


def test_reference_bad_input(beats3):
    s = new_session(beats3, range(*REF), tip_frames=[f for f in range(90) if not 10 <= f < 13])
    # a point the reference lacks, and a guide missing in some target frames
    s.add_point("vein_x")
    rep = track_reference(
        s, beats3, reference=REF, guide="tip", points=[*MARKERS[:2], "vein_x"], targets=(8, 16)
    )
    assert rep.lacking_points == ["vein_x"]
    assert rep.missing_guide_frames == [10, 11, 12]
    assert any("vein_x" in w for w in rep.warnings) and any("10-12" in w for w in rep.warnings)
    assert not np.isfinite(np.asarray(s.xy)[:, 10:13, :2]).any()
    with pytest.raises(InputError, match="none of the points"):
        track_reference(s, beats3, reference=REF, guide="tip", points=["vein_x"])
    with pytest.raises(InputError, match="reference beat"):
        track_reference(s, beats3, reference=(60, 40), guide="tip")
    with pytest.raises(InputError):
        TrackOptions(template_px=1)
    with pytest.raises(InputError, match="videos"):
        open_session_frames(s)  # this session has no sources
    # a search radius larger than the image: still works, nothing lost
    n0 = s.n_observations()
    track_reference(
        s, beats3, reference=REF, guide="tip", points=MARKERS[:2], targets=(0, 1), search_px=5000
    )
    assert s.n_observations() >= n0


def test_reference_2d_without_calibration(beats3):
    s0 = new_session(beats3, range(*REF))
    s = Session(4, beats3.n_frames, points=[*MARKERS, "tip"])  # no calibration
    snap = s0.snapshot()
    c, f, p = np.nonzero(np.isfinite(snap.xy).all(-1))
    s.set_many(p, c, f, snap.xy[c, f, p], provenance="manual")
    rep = track_reference(s, beats3, reference=REF, guide="tip", points=MARKERS, targets=(62, 75))
    assert any("no calibration" in w for w in rep.warnings)
    mask = np.zeros(beats3.n_frames, bool)
    mask[62:75] = True
    e, placed, wrong, flagged = errors(beats3, s, mask)
    assert np.mean(e <= 1.0) >= 0.90  # measured 0.954 (no RPE gate, 2D prediction)
    assert np.median(e) <= 0.2  # measured 0.037 px
    assert (wrong & ~flagged).sum() / placed.sum() <= 0.02  # measured 0.0066


def test_cancel_keeps_what_was_done(beats3):
    s = new_session(beats3, range(*REF))
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] > 3  # after 3 chunks of frames (checked before each)

    with pytest.raises(TrackingCancelled) as info:
        track_reference(s, beats3, reference=REF, guide="tip", points=MARKERS, cancel=cancel)
    rep = info.value.report
    assert rep.cancelled and rep.placed > 0
    tgt = [*range(REF[0]), *range(REF[1], beats3.n_frames)]  # the target frames, in order
    assert set(np.unique(rep.frames)) == set(tgt[: 3 * _CHUNK])
    assert s.undo_label.endswith("(cancelled)")
    n = s.n_observations()
    s.undo()
    assert s.n_observations() == n - rep.placed


# --------------------------------------------------------------- predictive tracking
@pytest.mark.parametrize("seed", [0, 1])  # seed 1 was the worst of 0-7 before the fixes
def test_predictive_over_one_beat(beat60, seed):
    s = new_session(beat60, [0], seed=seed)
    rep = track_predictive(s, beat60, points=MARKERS, frame_range=(0, beat60.n_frames))
    mask = np.ones(beat60.n_frames, bool)
    mask[0] = False
    e, placed, wrong, flagged = errors(beat60, s, mask)
    # Measured 0.972 (seed 0) and 0.972 (seed 1); 0.972-0.973 over click seeds 0-7 (was
    # 0.948 and 0.940 before hand clicks up to 1.5 px off their spot were centred and
    # observations the other cameras disagree with by > 1 px were matched again).
    assert np.mean(e <= 1.0) >= 0.95
    assert np.median(e) <= 0.2  # measured 0.0375 px (both seeds)
    assert (wrong & ~flagged).sum() / placed.sum() <= 0.005  # measured 0.0008 (5 of 6514)
    assert s.undo_label == f"Track forward 0:{beat60.n_frames}"
    assert all(isinstance(f, int) and why for _, f, why in rep.stopped)


def test_predictive_backward_and_occlusion(beat60):
    """A dark disc (like the body) hides one spot in camera 0 for frames 30-35: the tracker
    skips it there - nothing placed on something else - and picks it up again after."""
    tr = beat60.truth
    j = 14
    assert tr["markers_visible"][0, 25:45, j].all()
    frames = [f.copy() for f in beat60.frames]
    yy, xx = np.mgrid[: frames[0].shape[1], : frames[0].shape[2]]
    for f in range(30, 36):
        u, v = tr["markers_uv"][0, f, j]
        frames[0][f][(xx - u) ** 2 + (yy - v) ** 2 < 6**2] = 30
    s = new_session(beat60, [45])
    rep = track_predictive(
        s, ArrayFrames(frames), points=[MARKERS[j]], frame_range=(20, 46), direction=-1
    )
    xy = np.asarray(s.xy)[:, :, j]
    placed_hidden = np.isfinite(xy[0, 30:36]).all(-1)
    assert not placed_hidden.any()  # measured: none placed in the 6 hidden frames (with
    # skip_score 0.5 one landed on the occluder's edge, flagged, score 0.53)
    err = np.linalg.norm(xy - tr["markers_uv"][:, :, j], axis=-1)
    assert np.all(err[0, 20:30] < 1) and np.all(err[0, 36:45] < 1)  # measured max 0.1 px
    assert np.all(err[1:, 20:45][tr["markers_visible"][1:, 20:45, j]] < 1)
    assert rep.skipped >= 6
    assert s.undo_label == "Track backward 20:46"


def test_predictive_stops_and_says_why(beat60):
    frames = [f.copy() for f in beat60.frames]
    for arr in frames:
        arr[10:] = 200  # the wing vanishes in every camera from frame 10
    s = new_session(beat60, [0])
    rep = track_predictive(s, ArrayFrames(frames), points=MARKERS[:3], frame_range=(0, 30))
    assert sorted(n for n, _, _ in rep.stopped) == MARKERS[:3]
    assert all(f == 12 for _, f, _ in rep.stopped)  # three failed frames: 10, 11, 12
    assert all("no good match" in why for _, _, why in rep.stopped)
    assert not np.isfinite(np.asarray(s.xy)[:, 10:, :3]).any()
    with pytest.raises(InputError, match="no point is digitized"):
        track_predictive(new_session(beat60, [0], tip=False), beat60, frame_range=(40, 50))


def test_apply_later_and_flags_saved_in_the_project(beats3, tmp_path):
    """apply=False returns the run without writing (the GUI applies it on its own thread);
    the review state FLAGGED survives saving and loading."""
    from wingdigitizer.io.project import load_project, save_project
    from wingdigitizer.tracking import apply_report

    s = new_session(beats3, range(*REF))
    n0 = s.n_observations()
    rep = track_reference(
        s, beats3, reference=REF, guide="tip", points=MARKERS, targets=(0, 10), apply=False
    )
    assert s.n_observations() == n0 and rep.placed > 0 and rep.label.startswith("Track")
    apply_report(s, rep)
    assert s.n_observations() == n0 + rep.placed and s.undo_label == rep.label
    flagged = np.asarray(s.review) == Review.FLAGGED
    assert flagged.sum() == rep.flagged > 0
    s2 = load_project(save_project(s, tmp_path / "t.wdproj"))
    assert np.array_equal(np.asarray(s2.review) == Review.FLAGGED, flagged)
    assert sum(o.reason == "tracking" for o in s2.outliers()) > 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_matching_threads_are_niced(beats3):
    """``thread_nice`` (the GUI's 10) runs the matching on threads of lower priority, even with
    one worker, so that the window comes first; the caller's thread keeps its priority."""
    seen = set()

    class Frames:
        def get_camera(self, c, f):
            seen.add((threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0)))
            return beats3.get_camera(c, f)

    base = os.getpriority(os.PRIO_PROCESS, 0)
    s = new_session(beats3, range(*REF))
    rep = track_reference(
        s,
        Frames(),
        reference=REF,
        guide="tip",
        points=MARKERS[:5],
        targets=(0, 10),
        options=TrackOptions(workers=1, thread_nice=5),
    )
    assert rep.placed > 0
    assert {nice for _, nice in seen} == {min(19, base + 5)}  # every frame read while niced
    assert threading.get_native_id() not in {tid for tid, _ in seen}
    assert os.getpriority(os.PRIO_PROCESS, 0) == base


class _BlankOnFirstRead(ArrayFrames):
    """Frames ``lo:hi`` are blank (the wing gone) the first time each is read, real after:
    the run forward loses the points there, the fill back (reading them again) does not."""

    def __init__(self, frames, lo: int, hi: int) -> None:
        super().__init__(frames)
        self.lo, self.hi = lo, hi
        self.seen: set = set()

    def get_camera(self, camera: int, frame: int):
        img = super().get_camera(camera, frame)
        if img is not None and self.lo <= frame < self.hi and (camera, frame) not in self.seen:
            self.seen.add((camera, frame))
            return np.full_like(img, 200)
        return img


@pytest.mark.parametrize("refound", [True, False])
def test_predictive_stops_the_fill_back_recovered_are_not_reported(beat60, refound):
    """A stop is reported only where the point is still lost after the fill back: dropped
    where the run back found it in every frame of the gap, kept (with how much was found
    again) where frames stay empty."""
    frames = [f.copy() for f in beat60.frames]
    if refound:
        seq = _BlankOnFirstRead(frames, 10, 13)
    else:
        for arr in frames:
            arr[10:13] = 200  # the wing gone in every camera in frames 10-12
        seq = ArrayFrames(frames)
    s = new_session(beat60, [0, 29])  # clicked in frames 0 and 29
    rep = track_predictive(s, seq, points=MARKERS[:3], frame_range=(0, 30))
    xy = np.asarray(s.xy)[:, :, :3]
    if refound:
        assert rep.stopped == []  # the run forward stopped all 3 at frame 12
        assert np.isfinite(xy[:, 10:29]).all(-1).any(0).all()
    else:
        assert sorted(n for n, _, _ in rep.stopped) == MARKERS[:3]
        # the gap 10-28 (19 frames): 16 found again backwards from the click in 29
        assert all(
            "found it again in 16 of the 19 frames after" in why for _, _, why in rep.stopped
        ), rep.stopped
        assert not np.isfinite(xy[:, 10:13]).any()
