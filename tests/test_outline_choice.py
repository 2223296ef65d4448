"""The other cameras' choice among an outline point's candidates, and its 3D checks (issue 22,
fifth round): exact synthetic candidates on the locust rig, the truth known.

* A corner (its edge direction ill-defined) is half a vote (`outline._CORNER_SUPPORT`).
* A corner view that lies where the click and two well-defined views place the point is
  trusted (`OutlineMatcher._confirmed_corners`).
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.tracking import outline
from wingdigitizer.tracking.edges import EdgeCandidate
from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, ViewMatch
from wingdigitizer.tracking.outline_silhouette import Silhouette


def _depths(rig, X_true, factor):
    """X_true and a point ``factor`` times as deep along camera 0's ray through it."""
    c0 = rig[0].perspective_centre
    return X_true, c0 + factor * (X_true - c0)


def test_a_corner_is_half_a_vote(monkeypatch):
    """le_veins seed 8, the wing's root, frames 40 and 140: the right depth had a steep step
    in cam3 and cam4 and, in cam2, the marginal vein's centre (a line; the click a step:
    half a vote), the wrong one, 9-25 px off, a steep step in cam2 and a corner (coherence
    0.1-0.6) in cam3 and cam4, each within the gate but 1-2 px off. A corner's position is
    as ill-defined as its direction; at a shallow crossing's weight (0.75) the corners
    outvoted the right depth (1.75 against 1.5); at `_CORNER_SUPPORT` (0.5) the two tie on
    support and the right one's exact agreement wins."""
    rig = locust_rig()
    m = OutlineMatcher(rig)
    X_t, X_f = _depths(rig, np.zeros(3), 1.05)
    ref = rig[0].project(X_t[None])[0]
    uv_t, uv_f = rig.project(np.stack([X_t, X_f])).transpose(1, 0, 2)  # (C, 2)

    def cand(xy, kind, coherence=0.95):
        return EdgeCandidate(np.asarray(xy, float), 0.0, 20.0, 60.0, 0.4, kind, coherence)

    off = np.array([1.5, 0.0])  # the corners within the gate (~2.6 px), not on the point
    cands = {
        1: [cand(uv_f[1], "step"), cand(uv_t[1], "line")],
        2: [cand(uv_f[2] + off, "step", 0.5), cand(uv_t[2], "step")],
        3: [cand(uv_f[3] + off, "step", 0.1), cand(uv_t[3], "step")],
    }
    assert np.linalg.norm(uv_t[1] - uv_f[1]) > 10  # the depths are told apart
    assert m._choose(0, ref, cands, "step", 20.0) == {1: 1, 2: 1, 3: 1}
    monkeypatch.setattr(outline, "_CORNER_SUPPORT", outline._WEAK_SUPPORT)  # as before
    assert m._choose(0, ref, cands, "step", 20.0) == {1: 0, 2: 0, 3: 0}


@pytest.mark.parametrize(
    "views_ok, offset_px, trusted",
    [
        (2, 0.2, True),  # click + 2 well-defined views place it; the corner 0.2 px off
        (2, 1.5, False),  # 1.5 px off: flagged as before
        (1, 0.0, False),  # the click and one view only: not enough to confirm
    ],
)
def test_a_corner_view_where_the_well_defined_views_place_the_point_is_trusted(
    views_ok, offset_px, trusted
):
    """The corner flag (coherence < 0.8) was right on 7 of 17 steep flags (the fourth
    round's diagnosis): at a corner the edge's direction is ill-defined, but a corner view
    that lies within `_CORNER_AGREE_PX` (0.5) of where the click and two or more
    well-defined views place the point is that point."""
    rig = locust_rig()
    m = OutlineMatcher(rig)
    X = np.array([1.0, -2.0, 0.5])
    uv = rig.project(X[None])[:, 0]  # (C, 2)
    corner_cam = 3
    views = [ViewMatch(0, uv[0], np.nan, "", (), -1, np.empty((0, 2)), 0.3)]
    for k in range(1, rig.n_cameras):
        if k == corner_cam:
            xy = uv[k] + [offset_px, 0.0]
            coh = 0.5
        elif k <= views_ok:
            xy, coh = uv[k], 0.95
        else:
            views.append(ViewMatch(k, np.full(2, np.nan), np.nan, ""))
            continue
        c = EdgeCandidate(xy, 0.0, 20.0, 60.0, 0.3, "step", coh, normal=np.array([1.0, 0.0]))
        views.append(ViewMatch(k, xy, 60.0, "", (c,), 0, np.empty((0, 2)), 0.3))
    got = m._finish(OutlineMatch(0, uv[0], tuple(views), np.full(3, np.nan), np.nan, ()))
    flag = got.views[corner_cam].flag
    if trusted:
        assert flag == "" and corner_cam in got.used
        assert np.linalg.norm(got.X - X) < 0.05  # mm
    else:
        assert flag.startswith("edge direction ill-defined") and corner_cam not in got.used


def _strip(shape, a, b, bg=200.0, wing=120.0):
    """An image (shape) with a dark strip whose two edges pass through ``a`` and ``b`` (px),
    perpendicular to a - b: a wing's two margins, ``a`` on one, ``b`` on the other."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    u = (b - a) / np.linalg.norm(b - a)
    s = (xx - a[0]) * u[0] + (yy - a[1]) * u[1]
    img = np.full(shape, bg)
    img[(s >= 0) & (s <= np.linalg.norm(b - a))] = wing
    return img


def _disc(shape, centre, radius, bg=200.0, wing=120.0):
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    img = np.full(shape, bg)
    img[np.hypot(xx - centre[0], yy - centre[1]) <= radius] = wing
    return img


@pytest.mark.parametrize("clicked", ["step", "line"])
def test_a_view_whose_curve_runs_along_the_margin_backs_the_right_depth(clicked):
    """fly_bare_edge seed 11, frame 0, the root click: the click's margin crosses cam3's
    curve at 0 deg (no candidate there) and cam4's at 8 deg (a shallow candidate, 0.75 of a
    vote); cam3 and cam4 agree steeply on the wing's other margin (a full vote), 32-39 px
    off, whose depth lies deep inside cam2's silhouette while cam2's steep candidate is the
    right one. Where a step (the silhouette's boundary) was clicked, cam3's silhouette
    boundary through the right depth's projection is `_BOUNDARY_SUPPORT` (0.5): 1.25
    against 1.0. A line clicked (a marginal vein, inside the silhouette by its half-width)
    keeps the old choice. (Camera indices 1-3 here are cam2-cam4.)"""
    rig = locust_rig()
    m = OutlineMatcher(rig)
    X_t, X_f = _depths(rig, np.array([1.0, -2.0, 0.5]), 1.06)
    ref = rig[0].project(X_t[None])[0]
    uv_t, uv_f = rig.project(np.stack([X_t, X_f])).transpose(1, 0, 2)  # (C, 2)
    assert min(np.linalg.norm(uv_t[k] - uv_f[k]) for k in (1, 2, 3)) > 15  # px: told apart

    def cand(xy, deg):
        return EdgeCandidate(np.asarray(xy, float), 0.0, 20.0, deg, 0.4, clicked, 0.95)

    cands = {
        1: [cand(uv_t[1], 60.0)],
        2: [cand(uv_f[2], 45.0)],
        3: [cand(uv_f[3], 43.0), cand(uv_t[3], 8.0)],
    }
    shape = (1024, 1024)
    rng = np.random.default_rng(0)

    def sil(img):  # image noise 4 grey levels (the threshold then ~0.07 in log contrast)
        return Silhouette(img + rng.normal(0, 4, shape), np.full(shape, 200.0))

    sils = [
        None,
        # cam2: the other margin's depth deep inside the wing (the body at the root)
        sil(_disc(shape, uv_f[1], np.linalg.norm(uv_t[1] - uv_f[1]))),
        # cam3, cam4: both margins on the boundary (its level within 3 px of either spans
        # 0.0-7.3 measured, past `_ON_BOUNDARY_LEVELS` 0.5 and 2)
        sil(_strip(shape, uv_t[2], uv_f[2])),
        sil(_strip(shape, uv_t[3], uv_f[3])),
    ]
    old = m._choose(0, ref, cands, clicked, 20.0)
    assert old == {2: 0, 3: 0}  # the other margin, as before
    got = m._choose(0, ref, cands, clicked, 20.0, sils)
    assert got == ({1: 0, 3: 1} if clicked == "step" else old)
    # The boundary is never the only support: without cam4's shallow candidate the right
    # depth has none of its own and the other margin stays (flagged later, if at all).
    del cands[3][1]
    assert m._choose(0, ref, cands, clicked, 20.0, sils) == {2: 0, 3: 0}
