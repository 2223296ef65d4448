"""The wing's silhouette against the background, and outline points on its boundary (issue 22).

Exact renderings (pixel areas integrated on a 16x finer grid, transmittances multiplied as in
`SceneRenderer`, sensor noise 1.5 grey levels) of the three kinds of margin: a bare membrane
(a step), a marginal vein centred on the outline (the membrane ends under its centre), and a
dark band inside the wing from the outline with a fine vein running parallel inside it; then
the demo wing drawn with a soft dark leading-edge band and parallel veins
(`outline_wings.MarginRenderer`), matched end to end.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.errors import InputError
from wingdigitizer.tracking.outline_silhouette import (
    Silhouette,
    background_model,
    lighting_of,
    snap_to_boundary,
    wing_width,
)

BG = 217.0
NOISE = 1.5


def _margin(kind: str, edge: float, rng, size=64, front=False):
    """An image whose wing (x >= edge) has the given margin; columns are x (px)."""
    f = 16
    x = (np.arange(size * f) + 0.5) / f - 0.5
    memb = (x >= edge).astype(float)
    vein = np.zeros_like(x)
    if kind == "vein":  # 2 px, centred on the outline
        vein = (np.abs(x - edge) <= 1.0).astype(float)
    elif kind == "band":  # 6 px inside, with a 1 px vein 3 px inside the outline
        vein = 0.5 * ((x >= edge) & (x <= edge + 6.0)) + 0.5 * (np.abs(x - edge - 3.0) <= 0.5)
    fine = (np.abs(x - edge - 20.0) <= 0.6).astype(float)  # an interior vein, 20 px in
    if front:
        row = (38.0 * (1 - memb) + 175.0 * memb) * (1 - 0.45 * vein) * (1 - 0.4 * fine)
    else:
        row = BG * (1 - 0.35 * memb) * (1 - 0.45 * vein) * (1 - 0.5 * fine)
    row = row.reshape(size, f).mean(1)
    img = np.tile(row, (size, 1)) + rng.normal(0, NOISE, (size, size))
    bg = np.full((size, size), 38.0 if front else BG) + rng.normal(0, NOISE / 3, (size, size))
    return (
        np.clip(np.round(img), 0, 255).astype(np.float32),
        np.clip(bg, 0, 255).astype(np.float32),
    )


def _snap(img, bg, x, y=32.0, radius=4.0):
    return snap_to_boundary(
        img, Silhouette(img, bg), np.array([x, y]), threshold=5.1, noise=NOISE, radius=radius
    )


@pytest.mark.parametrize("kind", ["step", "vein", "band"])
def test_a_click_snaps_to_the_membranes_end_whatever_the_margin(kind):
    rng = np.random.default_rng({"step": 1, "vein": 2, "band": 3}[kind])
    errs = []
    for edge in np.linspace(20.0, 21.0, 9):
        img, bg = _margin(kind, edge, rng)
        r = _snap(img, bg, edge + rng.uniform(-0.5, 0.5))
        assert r is not None
        errs.append(r[0][0] - edge)
        assert r[2] @ [1.0, 0.0] > 0.99  # the normal points into the wing
    errs = np.abs(errs)
    # Noise alone moves a step of 76 grey levels by ~0.03 px (1.5 grey levels, 5 rows along
    # the edge). Measured max |error| step 0.05 px, vein 0.12 px (the line-on-a-step fit,
    # `edges.fit_line_offsets`), band 0.07 px (its outer flank; the band's centre would be
    # 3 px in and the vein inside it 3 px).
    assert errs.max() < 0.2, errs


def test_a_click_on_a_vein_inside_the_wing_is_refused():
    rng = np.random.default_rng(4)
    for kind in ("step", "vein", "band"):
        img, bg = _margin(kind, 20.3, rng)
        # On the interior vein (20 px inside) and beside it: wing on both sides.
        for x in (40.3, 41.5, 38.0):
            assert _snap(img, bg, x) is None, (kind, x)
        # 3 px outside, on the background: snapped onto the outline.
        r = _snap(img, bg, 17.3)
        assert r is not None and abs(r[0][0] - 20.3) < 0.2, (kind, r and r[0])


def test_the_snap_radius_bounds_how_far_a_click_moves():
    rng = np.random.default_rng(5)
    img, bg = _margin("step", 30.0, rng, size=80)
    assert _snap(img, bg, 24.5, radius=4.0) is None  # 5.5 px off: refused
    r = _snap(img, bg, 24.5, radius=6.0)
    assert r is not None and abs(r[0][0] - 30.0) < 0.1


def test_front_lit_boundary_and_background():
    rng = np.random.default_rng(6)
    img, bg = _margin("step", 20.4, rng, front=True)
    r = _snap(img, bg, 21.0)
    assert r is not None and abs(r[0][0] - 20.4) < 0.2  # measured 0.03 px


def test_background_model_takes_the_background_where_the_wing_dwells():
    rng = np.random.default_rng(7)
    frames = []
    for k in range(12):
        im = np.full((40, 60), BG) + rng.normal(0, NOISE, (40, 60))
        x0 = 10 if k < 9 else 40  # the wing dwells over x 10..30 in 9 of 12 frames
        im[:, x0 : x0 + 20] *= 0.65
        frames.append(im.astype(np.float32))
    bg = background_model(frames)
    assert lighting_of(np.stack(frames)) == "backlit"
    # The median would be the wing (141) over x 10..30; the second brightest is the
    # background: there the median of the 3 frames without the wing (measured lowest
    # 213.5, 2.4 sd low), elsewhere ~1.5 sd high (measured mean 217 + 1.4).
    assert np.all(bg[:, 10:30] > 205), bg[:, 10:30].min()
    np.testing.assert_allclose(bg.mean(), BG + 1.0, atol=1.0)
    front = [255 - f for f in frames]
    assert lighting_of(np.stack(front)) == "frontlit"
    assert np.all(background_model(front)[:, 10:30] < 255 - 205)


def test_background_model_refuses_too_few_or_mismatched_frames():
    with pytest.raises(InputError, match="at least 5 frames"):
        background_model([np.zeros((4, 4))] * 3)
    with pytest.raises(InputError, match="differ in size"):
        background_model([np.zeros((4, 4))] * 4 + [np.zeros((5, 4))])
    with pytest.raises(InputError, match="lighting"):
        background_model([np.zeros((4, 4))] * 5, lighting="sideways")


@pytest.mark.slow
def test_a_band_and_parallel_veins_on_the_demo_wing():
    """End to end on the demo wing drawn with a soft dark leading-edge band and two veins
    parallel to it inside (`outline_wings.MarginRenderer`), 2 frames, 10 clicks each exactly
    on the true outline in cam1, matched into cam2..cam4."""
    from outline_wings import MarginRenderer, background_frames, evaluate, summary

    from wingdigitizer.synthetic.demo import demo_scene
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.outline import OutlineMatcher

    rig = locust_rig(distortion=True)
    r = MarginRenderer(demo_scene(), rig, "band")
    m = OutlineMatcher(rig)
    bgs = [background_model(f) for f in background_frames(r, 9)]
    after = summary(evaluate(r, (10, 30), 0, m, backgrounds=bgs))
    before = summary(evaluate(r, (10, 30), 0, m))
    # Measured (frames 10, 30): after 0.944 of the 36 unflagged matches within 0.5 px (one
    # miss), 3D median 0.013 mm; before 0.31 mm (the band read as a line and its centre
    # taken, or a vein inside it).
    assert after["within_0.5"] >= 0.9, (after, before)
    assert after["d3_median_um"] <= 40.0 and after["snap_median_px"] <= 0.2, after
    assert before["d3_median_um"] > 100.0, before


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "le_veins",
        "fly_bare_edge",
    ],
)
def test_corpus_outline_on_the_silhouette(name):
    """A corpus sequence (half size, the tests' seed 0): veins parallel to the leading edge a
    few px inside it, front-lit with motion blur (le_veins); a bare membrane margin, back-lit,
    noise 3 (fly_bare_edge). 10 clicks exactly on the true outline in cam1 on 3 frames."""
    from outline_wings import background_frames, corpus_clicks, evaluate, summary

    from wingdigitizer.synthetic import corpus
    from wingdigitizer.synthetic.corpus_scene import FlightRenderer
    from wingdigitizer.tracking.outline import OutlineMatcher

    seq = corpus.render(name, scale=0.5, images=False)
    r = FlightRenderer(seq.scene, seq.rig, seq.style, seed=0)
    m = OutlineMatcher(seq.rig)
    bgs = [background_model(f) for f in background_frames(r, 9)]
    frames = (10, 60, 110)
    after = summary(evaluate(r, frames, 0, m, backgrounds=bgs, clicks=corpus_clicks(seq, r)))
    before = summary(evaluate(r, frames, 0, m, clicks=corpus_clicks(seq, r)))
    assert after["d3_median_um"] <= LIMITS[name][0], (after, before)
    assert after["within_0.5"] >= LIMITS[name][1], (after, before)
    assert after["within_0.5"] > before["within_0.5"], (after, before)
    assert after["snap_median_px"] <= 0.2, after


#: Per sequence: the 3D median (um) and the fraction of unflagged matches within 0.5 px the
#: test requires. Measured (half size, frames 10, 60, 110): le_veins 68 um, 0.83 (before:
#: 627 um, 0.19: the matches on the parallel veins; CORPUS_VERSION 3, whose body hid the
#: margin of the wing in front of it, read 203-218 um); fly_bare_edge 7.9 um, 0.90 (before
#: 8.3 um, 0.79). Front-lit with motion blur the trailing edge is read up to ~1 px inside
#: (docs/outline.md), hence le_veins' looser limits (the goal is 40 um and 0.95).
LIMITS = {"le_veins": (100.0, 0.7), "fly_bare_edge": (40.0, 0.85)}


def _margin_profile_image(edge_x, bg, mem, v, w, motion_px, rng, noise=2.0):
    """A vertical margin at ``edge_x`` px (the wing to the right), a vein ``w`` px wide of
    transmittance ``v`` centred on it, integrated over pixels (16x), motion-blurred by 4
    sub-frame copies over ``motion_px``, optics 0.5 px, sensor noise."""
    import cv2

    fine, W, H = 16, 64, 24
    xf = (np.arange(W * fine) + 0.5) / fine - 0.5
    lit = np.where(xf < edge_x, bg, mem) * np.where(np.abs(xf - edge_x) < w / 2, v, 1.0)
    prof = lit.reshape(W, fine).mean(1)
    if motion_px:
        sh = (np.arange(4) + 0.5) / 4 * motion_px - motion_px / 2
        prof = np.mean([np.interp(np.arange(W) - s, np.arange(W), prof) for s in sh], 0)
    img = cv2.GaussianBlur(np.tile(prof.astype(np.float32), (H, 1)), (0, 0), 0.5)
    return img + rng.normal(0, noise, img.shape).astype(np.float32)


@pytest.mark.parametrize(
    "lighting, motion, tol_median",
    [("front", 0.0, 0.15), ("front", 3.5, 0.3), ("back", 0.0, 0.1)],
)
def test_blurred_edge_fit_finds_where_the_membrane_ends(lighting, motion, tol_median):
    from wingdigitizer.tracking.outline_silhouette import fit_blurred_edges

    rng = np.random.default_rng(7)
    bg, mem = (38.0, 160.0) if lighting == "front" else (218.0, 140.0)
    err = []
    for e in np.linspace(30.0, 31.0, 5):
        img = _margin_profile_image(e, bg, mem, 0.55, 3.4, motion, rng)
        for start in (-1.0, 1.0):  # the first estimate off either way
            off = start
            for _ in range(2):
                off += float(
                    np.nan_to_num(fit_blurred_edges(img, [[e + off, 12.0]], [[1.0, 0.0]])[0])
                )
            err.append(abs(off))
    # Measured (10 fits each): front-lit sharp median 0.06 px, all within 0.1 px; with 3.5
    # px of motion blur median 0.10 px, 7 of 10 within 0.5 px (the rest 0.8-1.0 px off);
    # back-lit median 0.02 px. The first-rise estimate it replaces: up to ~2 px inside.
    assert np.median(err) < tol_median
    assert np.mean(np.array(err) < 0.5) >= 0.6


def test_a_pair_whose_3d_point_falls_off_the_wing_elsewhere_is_flagged():
    """A 3D point from the click and one other view only is checked against the remaining
    cameras' silhouettes (`OutlineMatcher._off_the_wing`): on the wing there it stands; on
    the background of one (another edge on the same epipolar curve, at another depth) that
    view is flagged and the point has no 3D position."""
    import cv2

    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.outline import EdgeImages, OutlineMatch, OutlineMatcher, ViewMatch

    rig = locust_rig()
    X0 = np.zeros(3)  # the wing: a disc 40 px across round X0's image in every camera
    imgs, bgs = [], []
    for cam in rig.cameras:
        w, h = cam.image_size
        img = np.full((h, w), 200, np.uint8)
        cv2.circle(img, tuple(int(v) for v in np.round(cam.project(X0[None])[0])), 20, 90, -1)
        imgs.append(img)
        bgs.append(np.full((h, w), 200.0, np.float32))
    ims = EdgeImages(rig, imgs, backgrounds=bgs)
    m = OutlineMatcher(rig)

    def pair(X):
        uv = rig.project(X[None])[:, 0]
        views = tuple(ViewMatch(k, uv[k], 60.0, "") for k in range(rig.n_cameras))
        return OutlineMatch(0, uv[0], views, X, 0.01, (0, 1))

    near = m._off_the_wing(ims, pair(X0 + [0.3, 0.0, 0.0]))  # ~2 px off X0: on the disc
    assert near.used == (0, 1) and not any(near.flags)
    off = m._off_the_wing(ims, pair(X0 + [10.0, 0.0, 0.0]))  # ~60-90 px off: background
    assert off.used == () and not np.isfinite(off.X).any()
    assert "falls off the wing in cam3" in off.views[1].flag


def test_a_three_view_point_off_the_wing_in_the_fourth_camera_is_flagged():
    """Not only a pair: a 3D point from the click and two other views (two views agreeing on
    the wing's other margin at its root, le_veins seeds 2 and 8) is checked against the
    fourth camera's silhouette too. On its background, the matched views are flagged and
    the point has no 3D position; on the body (silhouette, but not the wing's: the body may
    hide the wing there) it stands."""
    from dataclasses import replace

    import cv2

    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline import EdgeImages, OutlineMatch, OutlineMatcher, ViewMatch

    rig = locust_rig()
    X0 = np.zeros(3)
    X = X0 + [10.0, 0.0, 0.0]  # ~60-90 px from X0's image in every camera
    m = OutlineMatcher(rig)

    def images(body: bool, wing_beside: float = np.inf) -> EdgeImages:
        imgs, bgs = [], []
        for k, cam in enumerate(rig.cameras):
            w, h = cam.image_size
            img = np.full((h, w), 200, np.uint8)
            cv2.circle(img, tuple(int(v) for v in np.round(cam.project(X0[None])[0])), 20, 90, -1)
            uv3 = cam.project(X[None])[0]
            if body and k == 3:  # a body over where X projects in cam4
                cv2.circle(img, tuple(int(v) for v in np.round(uv3)), 30, 40, -1)
            if k == 3 and np.isfinite(wing_beside):  # the wing from wing_beside px right of it
                img[:, np.arange(w) > uv3[0] + wing_beside] = 90
            imgs.append(img)
            bgs.append(np.full((h, w), 200.0, np.float32))
        return EdgeImages(rig, imgs, backgrounds=bgs)

    uv = rig.project(X[None])[:, 0]
    views = tuple(ViewMatch(k, uv[k], 60.0, "") for k in range(rig.n_cameras))
    three = OutlineMatch(0, uv[0], views, X, 0.01, (0, 1, 2))
    off = m._off_the_wing(images(False), three)
    assert off.used == () and not np.isfinite(off.X).any()
    assert all(
        "(from cam1+cam2+cam3) falls off the wing in cam4" in off.views[k].flag for k in (1, 2)
    )
    assert not off.views[0].flag and not off.views[3].flag
    hidden = m._off_the_wing(images(True), three)
    assert hidden.used == (0, 1, 2) and not any(hidden.flags)
    # Within `_OFF_WING_REACH_PX` (4.5) of the wing's boundary it stands (front-lit the
    # silhouette can lack the margin by ~4 px) ...
    # (The silhouette's smoothing blurs the wing's edge by ~1.5 px.)
    assert m._off_the_wing(images(False, 6.0), three).used == (0, 1, 2)
    assert m._off_the_wing(images(False, 8.0), three).used == ()
    # ... where cam4's curve crosses no boundary (its silhouette may lack the wing there);
    # where it crosses one elsewhere (an edge on it, none agreeing), within 3 px only.
    edge = EdgeCandidate(uv[3] + [30.0, 0.0], 0.0, 20.0, 60.0, 0.4, "step")
    seen = replace(three, views=(*views[:3], ViewMatch(3, np.full(2, np.nan), np.nan, "", (edge,))))
    assert m._off_the_wing(images(False, 2.0), seen).used == (0, 1, 2)
    assert m._off_the_wing(images(False, 6.0), seen).used == ()


def test_a_shallow_crossing_is_a_weaker_vote_than_a_steep_one():
    """Two depths along the click's ray, each an edge in cam2: one confirmed by a steep edge
    in cam4, the other (more like the clicked edge) only by a shallow crossing in cam3,
    whose wide gate agrees with almost any depth. The steep confirmation wins
    (`outline._WEAK_SUPPORT`; at full support the far depth won); two shallow votes still
    outweigh one steep one."""
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline import OutlineMatcher

    rig = locust_rig()
    m = OutlineMatcher(rig)
    X_true = np.zeros(3)
    ref = rig[0].project(X_true[None])[0]
    c0, d0 = rig[0].perspective_centre, X_true - rig[0].perspective_centre
    X_far = c0 + 1.05 * d0  # 5% deeper along the click's ray
    uv_t, uv_f = rig.project(np.stack([X_true, X_far])).transpose(1, 0, 2)  # (C, 2) each

    def cand(xy, deg, strength):
        return EdgeCandidate(np.asarray(xy, float), 0.0, strength, deg, 0.4, "step")

    # The far depth's edges look more like the clicked one (contrast 20, as clicked; the
    # true depth's 30): on full support the appearance cost would pick the far one.
    cands = {
        1: [cand(uv_t[1], 60.0, 30.0), cand(uv_f[1], 60.0, 20.0)],
        2: [cand(uv_f[2], 5.0, 20.0)],  # shallow, at the far depth
        3: [cand(uv_t[3], 60.0, 30.0)],  # steep, at the true depth
    }
    assert np.linalg.norm(uv_t[3] - uv_f[3]) > 10  # the depths are told apart in cam4
    got = m._choose(0, ref, cands, "step", 20.0)
    assert got.get(1) == 0 and got.get(3) == 0, got
    # Two shallow votes (cam3 and a second shallow one in cam4) for the far depth win.
    cands[3] = [cand(uv_t[3], 60.0, 30.0), cand(uv_f[3], 5.0, 20.0)]
    got = m._choose(0, ref, cands, "step", 20.0)
    assert got.get(1) == 1, got


def test_a_front_lit_click_snaps_onto_the_blurred_margin_fit():
    """Front-lit, the snap's first pass reads the first rise's gradient peak, up to ~2 px
    inside a motion-blurred vein; the second pass, the blurred-margin fit, is taken within
    the snap radius of the click (it was refused beyond 1.5 px of the first pass: on
    forewing_patches and le_veins seed 0, 15% of the clicks on the true edge stayed
    1.4-2.6 px inside)."""
    rng = np.random.default_rng(11)
    err = []
    for e in np.linspace(30.0, 31.0, 5):
        for motion in (3.5, 5.0):
            img = _margin_profile_image(e, 38.0, 160.0, 0.55, 3.4, motion, rng)
            bg = np.full(img.shape, 38.0, np.float32) + rng.normal(0, 0.5, img.shape).astype(
                np.float32
            )
            sn = snap_to_boundary(
                img, Silhouette(img, bg), np.array([e, 12.0]), threshold=5.1, noise=1.5, radius=4.0
            )
            err.append(abs(sn[0][0] - e) if sn is not None else np.inf)
    # Measured: median 0.37 px, 6 of 10 within 0.5 px, the largest 1.26 px (5 px of motion
    # blur). Refusing the fit beyond 1.5 px of the first pass: median 0.95 px, 4 of 10.
    assert np.median(err) < 0.5
    assert np.sum(np.array(err) < 0.5) >= 6
    assert max(err) < 1.5


def test_a_click_where_the_wing_is_edge_on_flags_the_other_views():
    """Where the clicked view sees the wing edge-on (a sliver narrower than
    `outline.EDGE_ON_PX` across the click), its ray runs along the wing and meets the
    outline elsewhere too: every other view is flagged, saying so, and the point has no 3D
    position (`OutlineMatcher._edge_on_click`). Where the wing is broad nothing changes."""
    import cv2

    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.outline import EdgeImages, OutlineMatch, OutlineMatcher, ViewMatch

    rig = locust_rig()
    X0 = np.zeros(3)
    uv = rig.project(X0[None])[:, 0]
    m = OutlineMatcher(rig)

    def images(half_width_cam1):
        imgs, bgs = [], []
        for k, cam in enumerate(rig.cameras):
            w, h = cam.image_size
            img = np.full((h, w), 200, np.uint8)
            c = (int(round(uv[k][0])), int(round(uv[k][1])))
            axes = (60, half_width_cam1) if k == 0 else (40, 40)
            cv2.ellipse(img, c, axes, 0, 0, 360, 90, -1)
            imgs.append(img)
            bgs.append(np.full((h, w), 200.0, np.float32))
        return EdgeImages(rig, imgs, backgrounds=bgs)

    for half, flagged in ((2, True), (30, False)):
        ims = images(half)
        edge = np.round(uv[0]) - [0.0, half]  # the wing's upper boundary in cam1
        width = wing_width(ims.silhouette(0), edge, [0.0, 1.0])
        if flagged:  # 5 px drawn; measured 7.0 (the silhouette is smoothed by 1 px)
            assert 2 * half + 1 <= width <= 2 * half + 4, width
        else:  # 61 px drawn: beyond the 40 px reach
            assert width == np.inf
        views = tuple(
            ViewMatch(k, edge if k == 0 else uv[k], 60.0, "") for k in range(rig.n_cameras)
        )
        got = m._edge_on_click(ims, OutlineMatch(0, edge, views, X0, 0.01, (0, 1, 2, 3)), [0, 1])
        if flagged:
            assert all("cam1 sees the wing edge-on" in f for f in got.flags[1:]), got.flags
            assert not got.flags[0] and got.used == () and not np.isfinite(got.X).any()
        else:
            assert not any(got.flags) and got.used == (0, 1, 2, 3)


def test_wing_width_steps_over_a_front_lit_veins_gap():
    """Front-lit, a marginal vein's outer half is darker than the background and its inner
    half brighter: between them the silhouette has a gap ~1.5 px wide (measured on the
    corpus), which is not the wing's other margin (`wing_width`'s ``gap``)."""
    size = 64
    x = np.arange(size, dtype=float)
    row = np.where(x < 18, 38.0, np.where(x < 20, 30.0, np.where(x < 22.5, 38.0, 60.0)))
    row = np.where(x > 50, 38.0, row)  # the other margin, 32 px in
    img = np.tile(row.astype(np.float32), (size, 1))
    sil = Silhouette(img, np.full_like(img, 38.0))
    start = np.array([18.5, 32.0])
    assert sil.level(start[None])[0] > 1 and sil.level(np.array([[21.0, 32.0]]))[0] < 1
    assert 31.0 <= wing_width(sil, start, [1.0, 0.0]) <= 35.0  # measured 34.0
    assert wing_width(sil, start, [1.0, 0.0], gap=0.5) < 3.0  # the gap taken as the end


def _backlit_margin(edge, rng, *, out_px, in_px, membrane, body_at=None, blur=0.6, size=64):
    """A back-lit margin (columns x px; the wing at x >= edge, transmittance ``membrane``)
    with a marginal vein (transmittance 0.6) from ``out_px`` outside the outline to ``in_px``
    inside it, optionally the body (0.2) from ``body_at`` px inside, blurred by ``blur`` px
    (optics), noise 1.5 grey levels; and its background (the body is part of it)."""
    import cv2

    f = 16
    x = (np.arange(size * f) + 0.5) / f - 0.5
    memb = (x >= edge).astype(float)
    vein = ((x >= edge - out_px) & (x <= edge + in_px)).astype(float)
    body = (x >= edge + body_at).astype(float) if body_at is not None else np.zeros_like(x)
    row = BG * (1 - (1 - membrane) * memb) * (1 - 0.4 * vein) * (1 - 0.8 * body)
    img = cv2.GaussianBlur(np.tile(row.reshape(size, f).mean(1), (size, 1)), (0, 0), blur)
    img = img + rng.normal(0, NOISE, (size, size))
    bg = np.tile((BG * (1 - 0.8 * body)).reshape(size, f).mean(1), (size, 1))
    bg = bg + rng.normal(0, NOISE / 3, (size, size))
    return np.clip(np.round(img), 0, 255).astype(np.float32), bg.astype(np.float32)


def _crossings(img, bg):
    """`boundaries_candidates` along an oblique curve (66 deg to the edge): (kind, x) each."""
    from wingdigitizer.tracking.outline_silhouette import boundaries_candidates

    curve = np.array([[5.0, 20.0], [60.0, 44.0]])
    got = boundaries_candidates(
        [img], [Silhouette(img, bg)], [curve], thresholds=[5.1], noises=[NOISE]
    )[0]
    return [(c.kind, float(c.xy[0])) for c in got]


def test_a_marginal_vein_over_a_dark_membrane_keeps_its_vein_reading():
    """Seen obliquely, a marginal vein over a dark membrane is a staircase going in (the
    background, the vein over it, the vein over the membrane) with only a weak rise into
    the membrane: read as a step, its outer flank 2.5-3 px outside the outline (hoverfly
    cam3). The second fall, where the membrane ends, is a second candidate."""
    edge = 30.3
    errs, outer = [], []
    for seed in range(4):
        rng = np.random.default_rng(40 + seed)
        img, bg = _backlit_margin(edge, rng, out_px=2.7 + 0.2 * seed, in_px=1.0, membrane=0.42)
        got = _crossings(img, bg)
        lines = [x for k, x in got if k == "line"]
        steps = [x for k, x in got if k == "step"]
        assert lines, got
        errs.append(abs(lines[0] - edge))
        outer += [x - edge for x in steps]
    # Measured (8 seeds each): the second reading 0.16-0.35 px outside the membrane's end
    # (the blurred fall leans away from the rise just inside it; with a vein 2.5 px outside
    # 0.4-0.65 px, or no staircase at all), the step 2.6-3.3 px outside.
    assert max(errs) < 0.5, errs
    assert all(-3.3 < o < -2.0 for o in outer), outer


def test_a_fine_vein_inside_a_bare_margin_leaves_the_step_first_and_the_click_on_it():
    """A bare margin with a fine vein 2.5 px inside reads like a blurred vein 3.3 px wide
    (its `_vein_ratio` 0.39, a blurred costa's 0.41): the step stays the candidate, the
    line's centre (1.6 px inside) is only the second, for the other cameras to weigh (a
    step clicked prefers steps), and a click snaps to the step."""
    edge = 30.3
    f = 16
    x = (np.arange(64 * f) + 0.5) / f - 0.5
    fine = 1 - 0.2 * (np.abs(x - edge - 2.5) <= 0.5).reshape(64, f).mean(1)
    for seed in range(3):
        rng = np.random.default_rng(50 + seed)
        img, bg = _backlit_margin(edge, rng, out_px=0.0, in_px=0.0, membrane=0.65)
        img = np.clip(np.round(img * fine[None]), 0, 255).astype(np.float32)
        got = _crossings(img, bg)
        assert got[0][0] == "step" and abs(got[0][1] - edge) < 0.35, got  # measured 0.13-0.15
        assert all(k == "line" and x - edge > 1.0 for k, x in got[1:]), got
        sn = _snap(img, bg, edge + 1.5)
        assert sn is not None and sn[1].kind == "step" and abs(sn[0][0] - edge) < 0.35, sn


def test_a_vein_beside_the_body_is_not_taken_for_a_band():
    """A marginal vein 5 px wide centred on the outline, the body 5 px inside: the
    membrane's level beside the line is its brightest just inside (the mean 1.5-3 px in
    read the body and took the vein for a band, its outer flank 2.6 px outside)."""
    edge = 30.3
    for seed in range(3):
        rng = np.random.default_rng(60 + seed)
        img, bg = _backlit_margin(
            edge, rng, out_px=2.6, in_px=2.6, membrane=0.6, body_at=5.0, blur=0.7
        )
        got = _crossings(img, bg)
        assert got and got[0][0] == "line", got
        assert abs(got[0][1] - edge) < 0.3, got  # measured 0.10-0.13 px


def test_a_margin_near_the_images_border_is_read():
    """The profile across a margin 6-8 px from the image's border runs off it: the part
    inside is read, as the same margin's away from the border (the whole profile was NaN:
    no candidate within ~15 px of a border)."""
    from wingdigitizer.tracking.outline_silhouette import boundaries_candidates

    def offset(edge):
        img, bg = _backlit_margin(
            edge, np.random.default_rng(70), out_px=1.0, in_px=1.0, membrane=0.6
        )
        curve = np.array([[0.0, 30.0], [63.0, 34.0]])
        got = boundaries_candidates(
            [img], [Silhouette(img, bg)], [curve], thresholds=[5.1], noises=[NOISE]
        )[0]
        assert got, edge
        return got[0].xy[0] - edge

    far = offset(40.3)  # the raw line midpoint, 0.44 px off (fitted later)
    for edge in (55.3, 57.3):
        assert abs(offset(edge) - far) < 0.1, edge  # measured 0.01


def test_a_chosen_front_lit_candidate_takes_the_narrower_veins_reading():
    """A motion-blurred front-lit margin has two readings on the blurred-margin model: the
    vein as drawn, and a vein twice as wide and faint ~1 px inside. The chosen candidates
    are fitted from two starts and the narrower vein taken where they differ
    (`fit_front_lit_candidates`)."""
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline_silhouette import fit_front_lit_candidates

    rng = np.random.default_rng(7)
    err = []
    for e in np.linspace(30.0, 31.0, 5):
        img = _margin_profile_image(e, 38.0, 160.0, 0.55, 3.4, 3.5, rng)
        sil = Silhouette(img, np.full(img.shape, 38.0, np.float32))
        for start in (-1.0, 1.0):  # the candidate found 1 px off either way
            c = EdgeCandidate(
                np.array([e + start, 12.0]), 0.0, 50.0, 90.0, 0.3, "step",
                normal=np.array([1.0, 0.0]), tangent=np.array([1.0, 0.0]),
            )  # fmt: skip
            err.append(abs(fit_front_lit_candidates([img], [sil], [c])[0].xy[0] - e))
    # Measured: all 10 within 0.37 px (median 0.10); from one start, one of them 0.87 px
    # inside (the wide faint vein's reading).
    assert max(err) < 0.5, np.round(err, 2)


def _sliver_image(edge_x, width, bg, mem, v, w, motion_px, rng, noise=2.0):
    """A wing `width` px across from ``edge_x`` (seen nearly edge-on: a sliver; the wing to
    the right), a marginal vein ``w`` px wide of transmittance ``v`` centred on each margin
    (both multiply where they overlap), integrated over pixels (16x), motion-blurred by 4
    sub-frame copies over ``motion_px`` (as the corpus renders it), optics 0.5 px, noise."""
    import cv2

    fine, W, H = 16, 64, 24
    xf = (np.arange(W * fine) + 0.5) / fine - 0.5
    inside = (xf >= edge_x) & (xf < edge_x + width)
    veins = np.where(np.abs(xf - edge_x) < w / 2, v, 1.0) * np.where(
        np.abs(xf - edge_x - width) < w / 2, v, 1.0
    )
    prof = (np.where(inside, mem, bg) * veins).reshape(W, fine).mean(1)
    if motion_px:
        sh = (np.arange(4) + 0.5) / 4 * motion_px - motion_px / 2
        prof = np.mean([np.interp(np.arange(W) - s, np.arange(W), prof) for s in sh], 0)
    img = cv2.GaussianBlur(np.tile(prof.astype(np.float32), (H, 1)), (0, 0), 0.5)
    return img + rng.normal(0, noise, img.shape).astype(np.float32)


def test_the_blurred_margin_fit_says_where_it_cannot_place_the_edge():
    """The blurred-margin fit's uncertainty across the edge (`EdgeCandidate.edge_sigma_px`):
    a motion-blurred margin of a wing seen nearly edge-on (a sliver 6 px across: the other
    margin in the fit's window) is read up to ~1 px off, and says so (over the 0.5 px
    budget, `outline.MAX_EDGE_SIGMA_PX`: the view is flagged); a broad sharp margin is read
    within ~0.15 px and is not flagged. (forewing_patches seed 8, cam4 frame 60: slivers
    2-5 px across read 0.6-1.3 px outside, unflagged.)"""
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline import MAX_EDGE_SIGMA_PX
    from wingdigitizer.tracking.outline_silhouette import fit_front_lit_candidates

    rng = np.random.default_rng(5)

    def fits(width, motion):
        err, sig = [], []
        for e in np.linspace(30.0, 31.0, 5):
            img = _sliver_image(e, width, 38.0, 160.0, 0.55, 3.4, motion, rng)
            sil = Silhouette(img, np.full(img.shape, 38.0, np.float32))
            for start in (-1.0, 1.0):
                c = EdgeCandidate(
                    np.array([e + start, 12.0]), 0.0, 50.0, 90.0, 0.3, "step",
                    normal=np.array([1.0, 0.0]), tangent=np.array([1.0, 0.0]),
                )  # fmt: skip
                f = fit_front_lit_candidates([img], [sil], [c])[0]
                err.append(abs(f.xy[0] - e))
                sig.append(f.edge_sigma_px)
        return np.array(err), np.array(sig)

    (e1, s1), (e2, s2) = fits(6.0, 3.5), fits(6.0, 5.0)
    err, sig = np.concatenate([e1, e2]), np.concatenate([s1, s2])
    bad = err > 0.5
    # Measured (20 fits, noise 2): 14 read 0.56-0.91 px off; 10 of them say over 0.5 px
    # (the other 4, 0.6-0.68 px off at 3.5 px of motion, 0.16-0.24 px: a bias the formal
    # error does not see); the 6 within 0.5 px all say over it (by chance right: the
    # profile does not tell). Before, no fit said anything (no uncertainty: none flagged).
    assert bad.sum() >= 8, np.round(err, 2)
    assert np.mean(sig[bad] > MAX_EDGE_SIGMA_PX) >= 0.6, (np.round(err, 2), np.round(sig, 2))
    err, sig = fits(30.0, 0.0)
    # Measured: median 0.09 px, at most 0.15; uncertainty 0.13-0.17 px (none flagged).
    assert err.max() < 0.3, np.round(err, 2)
    assert np.all(sig < MAX_EDGE_SIGMA_PX), np.round(sig, 2)


def test_a_view_whose_edge_is_placed_uncertainly_is_flagged_and_left_out_of_3d():
    """A matched view whose edge the blurred-margin fit places less certainly than
    `outline.MAX_EDGE_SIGMA_PX` is flagged with that reason and the 3D point comes from the
    others; a certain one is not."""
    from dataclasses import replace

    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.edges import EdgeCandidate
    from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, ViewMatch

    rig = locust_rig()
    X = np.array([2.0, 1.0, 0.5])
    uv = rig.project(X[None])[:, 0]
    m = OutlineMatcher(rig)

    def views(sigmas):
        out = [ViewMatch(0, uv[0], np.nan, "")]
        for k in range(1, rig.n_cameras):
            c = EdgeCandidate(uv[k], 0.0, 20.0, 60.0, 0.2, "step", edge_sigma_px=sigmas[k])
            out.append(ViewMatch(k, uv[k], 60.0, "", (c,), 0, np.empty((0, 2)), 0.2))
        return tuple(out)

    base = OutlineMatch(0, uv[0], views([np.nan, 0.1, 0.2, 0.3]), np.full(3, np.nan), np.nan, ())
    ok = m._finish(base)
    assert ok.used == (0, 1, 2, 3) and not any(v.flag for v in ok.views)
    vague = m._finish(replace(base, views=views([np.nan, 0.1, 0.9, np.inf])))
    assert vague.views[2].flag.startswith("edge position uncertain (+-0.90 px > 0.5")
    assert "found no edge" in vague.views[3].flag
    assert vague.used == (0, 1) and not vague.views[1].flag
    assert np.linalg.norm(vague.X - X) < 1e-3  # from cam1+cam2 alone (exact here)
