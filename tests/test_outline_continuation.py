"""A stroke's clicks lie on one smooth outline: each click's 3D point continues its
neighbours' (`OutlineMatcher.match_many`, `_continuation`, `_continuation_vote`; issue 22,
seventh round).

At the wing's root, front-lit, two views can agree steeply on the wing's other margin (their
edge planes through the click's ray coinciding at the wrong depth) while the right depth has
one steep view and a shallow one. The other cameras then choose the wrong depth; the
neighbours' curve does not pass there.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.tracking import outline
from wingdigitizer.tracking.edges import EdgeCandidate
from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, ViewMatch


def _arc(n: int = 10) -> np.ndarray:
    """A smooth 3D outline (n, 3) mm in the locust rig's volume: 4-6 mm between points."""
    th = np.linspace(0.0, 2.25, n)
    r = 25.0
    return np.stack([r * np.cos(th) - 0.5 * r, 0.6 * r * np.sin(th) - 5.0, 2.0 * np.sin(th)], 1)


def _matched(rig, X: np.ndarray) -> OutlineMatch:
    """A click in camera 0 matched to the 3D point ``X`` (its views only placeholders)."""
    uv = rig[0].project(X[None])[0]
    views = tuple(ViewMatch(k, np.full(2, np.nan), np.nan, "") for k in range(rig.n_cameras))
    return OutlineMatch(0, uv, views, np.asarray(X, float), 0.01, (0, 1))


def _along(rig, X) -> float:
    """Depth (mm) of ``X`` along camera 0's ray through its projection."""
    c0 = rig[0].perspective_centre
    return float(np.linalg.norm(np.asarray(X) - c0))


def test_the_neighbours_curve_predicts_each_click():
    """On a smooth arc the prediction (a quadratic through the nearest two matched clicks on
    each side, or through the last three at an end) misses each click's point by a small
    part of the spacing (measured: 0.10 and 0.05 of it at the two ends, where the spacing
    changes most, 0.0001-0.035 inside); a refused click (None) and a click without a 3D
    point are skipped, not used; a click whose ray the prediction misses by more than
    `_CONTINUE_ACROSS` of the spacing gets none."""
    rig = locust_rig()
    m = OutlineMatcher(rig)
    X = _arc()
    matches = [_matched(rig, x) for x in X]
    refs = [rig[0].project(x[None])[0] for x in X]
    got = m._continuation(0, matches, refs)
    assert set(got) == set(range(10))
    for p, (Xp, spacing) in got.items():
        s = min(np.linalg.norm(X[q] - X[p]) for q in range(10) if q != p)
        assert abs(spacing - s) < 0.1 * s
        assert np.linalg.norm(Xp - X[p]) < 0.15 * s, p
    # A click whose ray the prediction misses (the outline bending between the clicks, here
    # the click moved 0.3 spacings across it in the image): no prediction there.
    bent = list(refs)
    s9 = np.linalg.norm(X[9] - X[8])
    ray = (X[9] - rig[0].perspective_centre) / np.linalg.norm(X[9] - rig[0].perspective_centre)
    across = np.cross(ray, [0.0, 0.0, 1.0])
    bent[9] = rig[0].project((X[9] + 0.3 * s9 * across / np.linalg.norm(across))[None])[0]
    assert 9 not in m._continuation(0, matches, bent)
    # Click 8 without a 3D point and click 5 refused: 9's prediction comes from 7, 6, 4.
    matches[8] = _matched(rig, np.full(3, np.nan))
    refs[5] = None
    got = m._continuation(0, matches, refs)
    assert 5 not in got
    s = np.linalg.norm(X[9] - X[7])
    assert np.linalg.norm(got[9][0] - X[9]) < 0.25 * s  # measured 0.11: three clicks back
    assert m._continuation(0, matches[:2], refs[:2]) == {}


def _root_case(rig):
    """The root click (the arc's last point) with the le_veins seed 16 frame 0 geometry: the
    wrong depth 0.6 spacings deeper along the click's ray (as measured there: the wrong
    root pairs lay 0.61-0.71 spacings from the continuation, the right depth 0.16-0.28);
    cam3 and cam4 (indices 2, 3) cross its margin steeply, the right depth has cam4 steep
    (24 deg) and cam3 shallow (10 deg); cam2 sees nothing (its curve along the margin)."""
    X = _arc()
    c0 = rig[0].perspective_centre
    s = np.linalg.norm(X[9] - X[8])
    X_f = c0 + (1 + 0.6 * s / np.linalg.norm(X[9] - c0)) * (X[9] - c0)
    uv_t, uv_f = rig.project(np.stack([X[9], X_f])).transpose(1, 0, 2)
    assert min(np.linalg.norm(uv_t[k] - uv_f[k]) for k in (2, 3)) > 20  # px: told apart

    def cand(xy, deg):
        return EdgeCandidate(np.asarray(xy, float), 0.0, 20.0, deg, 0.4, "step", 0.95)

    cands = {
        1: [],
        2: [cand(uv_f[2], 55.0), cand(uv_t[2], 10.0)],
        3: [cand(uv_f[3], 47.0), cand(uv_t[3], 24.0)],
    }
    return X, X_f, uv_t[0], cands


def test_the_root_click_takes_the_depth_that_continues_the_curve():
    rig = locust_rig()
    m = OutlineMatcher(rig)
    X, X_f, ref, cands = _root_case(rig)
    wrong, right = {2: 0, 3: 0}, {2: 1, 3: 1}
    assert m._choose(0, ref, cands, "step", 20.0) == wrong  # two steep views: the old choice
    matches = [_matched(rig, x) for x in X[:9]] + [_matched(rig, X_f)]
    refs = [rig[0].project(x[None])[0] for x in X]
    prior = m._continuation(0, matches, refs)[9]
    # the prior is nearer the right depth than the reach (measured 0.03 spacings off), the
    # wrong one beyond it (0.60)
    reach = outline._CONTINUE_REACH * prior[1]
    assert abs(_along(rig, X[9]) - _along(rig, prior[0])) < reach
    assert abs(_along(rig, X_f) - _along(rig, prior[0])) > reach
    assert m._choose(0, ref, cands, "step", 20.0, prior=prior) == right
    # A chosen depth that continues the curve is kept: the prior at the wrong depth.
    assert m._choose(0, ref, cands, "step", 20.0, prior=(X_f, prior[1])) == wrong
    # Depths closer than the reach are beyond what the continuation can tell apart.
    far = (prior[0], 4.0 * abs(_along(rig, X_f) - _along(rig, X[9])))
    assert m._choose(0, ref, cands, "step", 20.0, prior=far) == wrong
    # The continuation is never the only support: without cam3's shallow view the right
    # depth has no camera's, and the choice stays.
    del cands[2][1]
    assert m._choose(0, ref, cands, "step", 20.0, prior=prior) == {2: 0, 3: 0}


@pytest.mark.slow
def test_a_rendered_root_click_continues_its_stroke():
    """le_veins seed 16, frame 0 (front-lit; the corpus's flat background, 38 grey levels,
    as the background model): the benchmark's 10 clicks along the outline in cam1. Matched
    one at a time the root click's cam3 and cam4 take the wing's other margin (142 and 136
    px off, flagged); as a stroke (`match_many`) its cam4 is right (0.1 px) and trusted, and
    the other 9 clicks are the same. ~2.5 s CPU."""
    from outline_truth import local_outline_distance, true_crossing
    from outline_wings import corpus_clicks

    from wingdigitizer.synthetic import corpus
    from wingdigitizer.synthetic.corpus_scene import FlightRenderer
    from wingdigitizer.tracking.outline import EdgeImages

    seq = corpus.render("le_veins", seed=16, scale=1.0, images=False)
    r = FlightRenderer(seq.scene, seq.rig, seq.style, seed=16)
    rig = seq.rig
    imgs = r.render_frame(0)
    bgs = [np.full(im.shape, 38.0, np.float32) for im in imgs]
    X, uv, dense = corpus_clicks(seq, r)(0, 0, 10)
    duv = rig.project(dense)
    ims = EdgeImages(rig, imgs, backgrounds=bgs)
    m = OutlineMatcher(rig)
    many = m.match_many(ims, 0, uv[0])

    def err(res, p, k):
        xy_t, _ = true_crossing(rig, 0, res.views[0].xy, k, duv[k], uv[k, p])
        return local_outline_distance(res.views[k].xy, duv[k], xy_t)

    root = many[9]
    assert root.ok and root.views[3].trusted
    assert err(root, 9, 3) < 0.5  # measured 0.1 px (before: 136 px, flagged)
    assert np.linalg.norm(root.X - X[9]) < 0.1  # mm; measured 0.024 (before: no 3D point)
    for p in range(9):
        one = m.match(ims, 0, uv[0, p])
        assert np.allclose(np.nan_to_num(one.xy), np.nan_to_num(many[p].xy))
        assert [v.flag for v in one.views] == [v.flag for v in many[p].views]
