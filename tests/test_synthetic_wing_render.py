"""Rendered camera images of the flapping wing: looks, marker accuracy, visibility."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.scene_render import (
    RenderStyle,
    SceneRenderer,
    body_occludes,
    observe_truth,
)
from wingdigitizer.synthetic.wing import WingScene

SCENE = WingScene()
RIG = locust_rig()
FRAMES = np.arange(0, 150, 7)  # 22 frames over three beats


@pytest.fixture(scope="module")
def renderer() -> SceneRenderer:
    return SceneRenderer(SCENE, RIG)


@pytest.fixture(scope="module")
def observed() -> dict:
    return observe_truth(SCENE, RIG, SCENE.truth(FRAMES))


def blob_centroid(img: np.ndarray, u: float, v: float, hw: int = 12) -> tuple[float, float] | None:
    """Darkness-weighted centroid of the dark blob at (u, v) px, or None if it is not isolated.

    Local level = median of the window border; the blob is the 8-connected component of
    pixels darker than half the window's depth that contains the centre, grown by 2 px to
    take in its anti-aliased rim; weights = level - grey value.
    """
    iu, iv = int(round(u)), int(round(v))
    win = img[iv - hw : iv + hw + 1, iu - hw : iu + hw + 1].astype(float)
    level = np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]]))
    depth = level - win
    _, lab = cv2.connectedComponents((depth > 0.5 * depth.max()).astype(np.uint8), connectivity=8)
    blob = lab == lab[hw, hw]
    if lab[hw, hw] == 0 or blob[[0, -1]].any() or blob[:, [0, -1]].any():
        return None
    blob = cv2.dilate(blob.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    w = np.where(blob, np.clip(depth, 0, None), 0.0)
    yy, xx = np.mgrid[-hw : hw + 1, -hw : hw + 1]
    return iu + float((w * xx).sum() / w.sum()), iv + float((w * yy).sum() / w.sum())


def centroid_errors(r: SceneRenderer, observed: dict, noise: bool) -> np.ndarray:
    """(n, 2) px: blob centroid minus projected truth for every clearly seen marker."""
    errs = []
    for fi, f in enumerate(FRAMES):
        imgs = r.render_frame(int(f), noise=noise)
        for k in range(RIG.n_cameras):
            good = observed["markers_visible"][k, fi] & (observed["markers_cos_view"][k, fi] > 0.5)
            for n in np.flatnonzero(good):
                uv = observed["markers_uv"][k, fi, n]
                c = blob_centroid(imgs[k], *uv)
                if c is not None:
                    errs.append(np.subtract(c, uv))
    return np.array(errs)


def test_images_have_the_rig_sizes_and_a_bright_vignetted_background(renderer):
    imgs = renderer.render_frame(0)
    for cam, img in zip(RIG.cameras, imgs, strict=True):
        assert img.dtype == np.uint8 and img.shape == (cam.height, cam.width)
        h, w = img.shape
        centre = np.median(img[h // 2 - 10 : h // 2 + 10, 5:25])  # left edge, mid height
        corner = np.median(img[:20, :20])
        assert 200 <= corner < centre <= 230
    # noise: seeded, Gaussian ~1.5 grey levels, different in every frame and camera
    again = renderer.render_frame(0)
    for a, b in zip(imgs, again, strict=True):
        np.testing.assert_array_equal(a, b)
    clean = renderer.render(0, 0, noise=False)
    diff = imgs[0].astype(float) - clean
    assert 1.3 < diff[:200, :200].std() < 1.7
    assert not np.array_equal(renderer.render(1, 0)[:200, :200], imgs[0][:200, :200])


def test_wing_membrane_markers_and_body_grey_levels(renderer, observed):
    clean = SceneRenderer(SCENE, RIG, RenderStyle(noise_sigma=0.0))
    img = clean.render(int(FRAMES[2]), "cam1")
    # the membrane: mid-chord points half-way between marker rows
    s = np.array([0.21, 0.35, 0.49]) * SCENE.span
    c = 0.5 * (SCENE.leading_edge(s) + SCENE.trailing_edge(s)) + 1.4
    uv = RIG["cam1"].project(SCENE.wing_surface(FRAMES[2], s, c))
    vals = img[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert ((vals > 120) & (vals < 160)).all(), vals
    # markers: dark centres, much darker than the membrane
    vis = observed["markers_visible"][0, 2] & (observed["markers_cos_view"][0, 2] > 0.5)
    m = np.round(observed["markers_uv"][0, 2, vis]).astype(int)
    centre_vals = img[m[:, 1], m[:, 0]]
    assert vis.sum() > 20
    assert ((centre_vals >= 25) & (centre_vals <= 60)).all(), centre_vals
    # the body is dark
    body = RIG["cam1"].project(np.array(SCENE.body[0].centre))
    assert img[int(body[1]), int(body[0])] < 60


def test_truth_projections_lie_on_dark_pixels(renderer, observed):
    """With noise: every visible marker centre is a dark pixel; the tip is on the wing."""
    n_checked = 0
    for fi, f in enumerate(FRAMES):
        imgs = renderer.render_frame(int(f))
        for k in range(RIG.n_cameras):
            img = imgs[k]
            vis = observed["markers_visible"][k, fi] & (observed["markers_cos_view"][k, fi] > 0.3)
            m = np.round(observed["markers_uv"][k, fi, vis]).astype(int)
            assert (img[m[:, 1], m[:, 0]] < 90).all()
            n_checked += len(m)
            if observed["tip_visible"][k, fi]:
                u, v = np.round(observed["tip_uv"][k, fi]).astype(int)
                if 1 <= u < img.shape[1] - 1 and 1 <= v < img.shape[0] - 1:
                    assert img[v - 1 : v + 2, u - 1 : u + 2].min() < 190  # the outline vein
    assert n_checked > 0.5 * observed["markers_visible"].size * 0.8


def test_marker_centroids_match_the_projected_truth(renderer, observed):
    """Measured (22 frames x 4 cameras, 1460 dots), radial error: default style with noise:
    max 0.22 px, RMS 0.082 px (the fine veins crossing some dots pull their centroids);
    without noise, veins or body (pure rendering accuracy): max 0.048 px, RMS 0.017 px."""
    e = centroid_errors(renderer, observed, noise=True)
    assert len(e) > 1200
    radial = np.hypot(*e.T)
    assert radial.max() < 0.3  # px, measured 0.22
    assert np.sqrt(np.mean(radial**2)) < 0.12  # px, measured 0.082
    assert np.abs(e.mean(0)).max() < 0.03  # no bias, measured 0.006
    pure = SceneRenderer(
        SCENE, RIG, RenderStyle(noise_sigma=0.0, vein=1.0, fine_vein=1.0, body=1.0)
    )
    e = centroid_errors(pure, observed, noise=False)
    radial = np.hypot(*e.T)
    assert radial.max() < 0.06  # px, measured 0.048
    assert np.sqrt(np.mean(radial**2)) < 0.025  # px, measured 0.017


def test_visibility_flags(observed):
    vis = observed["markers_visible"]
    assert vis.shape == (4, len(FRAMES), 30)
    assert 0.4 < vis.mean() < 0.95  # points do disappear at times, as in the paper
    assert (vis <= observed["markers_in_image"]).all()
    assert not (vis & observed["markers_occluded"]).any()
    assert observed["markers_occluded"].any()  # the body hides some dots in some views
    assert observed["tip_uv"].shape == (4, len(FRAMES), 2)
    assert observed["outline_uv"].shape[:2] == (4, len(FRAMES))
    # cam4 (1280 x 512) loses the tip at the top of the stroke
    assert not observed["tip_in_image"][3].all() and observed["tip_in_image"][3].any()


def test_occluded_markers_are_not_seen(renderer, observed):
    """A dot whose centre the body hides is inside the dark body silhouette."""
    found = 0
    truth = SCENE.truth(FRAMES[:8])
    centre_hidden = body_occludes(SCENE.body, RIG["cam3"].perspective_centre, truth.markers)
    for fi, f in enumerate(FRAMES[:8]):
        img = renderer.render(int(f), "cam3", noise=False)
        occ = centre_hidden[fi] & observed["markers_in_image"][2, fi]
        assert (observed["markers_occluded"][2, fi] >= occ).all()
        for u, v in np.round(observed["markers_uv"][2, fi, occ]).astype(int):
            assert img[v, u] < 60
            found += 1
    assert found > 0


def test_distorted_rig_renders_markers_at_their_distorted_projections():
    rig = locust_rig(distortion=True)
    r = SceneRenderer(SCENE, rig, RenderStyle(noise_sigma=0.0))
    obs = observe_truth(SCENE, rig, SCENE.truth([21.0]))
    img = r.render(21, "cam1")
    vis = obs["markers_visible"][0, 0] & (obs["markers_cos_view"][0, 0] > 0.5)
    errs = [
        np.subtract(blob_centroid(img, *uv) or (np.nan, np.nan), uv)
        for uv in obs["markers_uv"][0, 0, vis]
    ]
    assert np.nanmax(np.abs(errs)) < 0.3
