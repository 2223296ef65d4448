"""Outline matching's batched arithmetic: the same numbers as one at a time (issue 22).

The profile-against-models product in blocks (`edges._matmul_one_thread`), the blurred-edge
fit's misfits and Jacobian in one call (`outline_silhouette._blur_misfit_jacobian`), and
compiled (`_blur_kernel`).
"""

import numpy as np
import pytest

from wingdigitizer.tracking import _kernels, edges
from wingdigitizer.tracking import outline_silhouette as osl


@pytest.mark.parametrize("m,k,n", [(1, 41, 6300), (4, 41, 6300), (10, 49, 2025), (3, 5, 7)])
def test_blocked_product_is_the_product(m, k, n):
    rng = np.random.default_rng(m * 1000 + k)
    a = rng.normal(size=(m, k))
    b = rng.normal(size=(k, n))
    got = edges._matmul_one_thread(a, b)
    assert got.shape == (m, n)
    # The same sums, possibly in another order within a block: measured max 1.1e-14 on
    # values of ~7 (sums of 41-49 products of unit normals).
    np.testing.assert_allclose(got, a @ b, rtol=0, atol=1e-12)


def test_blocks_stay_under_the_threading_threshold(monkeypatch):
    seen = []
    real = np.matmul

    def spy(a, b, out=None):
        seen.append(a.shape[0] * a.shape[1] * b.shape[1])
        return real(a, b, out=out)

    monkeypatch.setattr(edges.np, "matmul", spy)
    a = np.ones((4, 41))
    b = np.ones((41, 6300))
    edges._matmul_one_thread(a, b)
    assert len(seen) > 1 and max(seen) <= edges._ONE_THREAD_MNK


def test_misfits_and_jacobian_in_one_call_are_each_alone():
    rng = np.random.default_rng(5)
    m = 3
    t = osl._BLUR_T
    y = 100.0 + 50.0 * (t[None] > rng.uniform(-1, 1, (m, 1))) + rng.normal(0, 3, (m, len(t)))
    p = np.column_stack(
        [rng.uniform(-1, 1, m), rng.uniform(0, 5, m), rng.uniform(0.3, 0.9, m), [0.4, 1.0, 2.2]]
    )
    r, J = osl._blur_misfit_jacobian(np.concatenate([y] * 5), p)
    np.testing.assert_array_equal(r, osl._blur_misfit(y, p))
    for j in range(4):
        dp = np.zeros(4)
        dp[j] = osl._BLUR_H[j]
        # Row by row the same operations: equal to the last bit (measured: max difference 0).
        np.testing.assert_array_equal(J[..., j], (osl._blur_misfit(y, p + dp) - r) / osl._BLUR_H[j])
    r1, J1 = osl._blur_misfit_jacobian(np.concatenate([y] * 5), p, jacobian=False)
    assert J1 is None
    np.testing.assert_array_equal(r1, r)


@pytest.mark.skipif(not _kernels.available(), reason="numba not installed")
def test_compiled_blurred_edge_fit_is_the_numpy_one():
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(11)
    t = osl._BLUR_T
    worst_p, worst_cost, n_rows = 0.0, 0.0, 0
    for m in (1, 3, 5):
        for _ in range(15):
            c0 = rng.uniform(-1, 1, m)
            blur = rng.uniform(0.3, 2.5)
            y = gaussian_filter1d(100.0 + 50.0 * (t[None] > c0[:, None]), 4 * blur, axis=1)
            y = y + rng.normal(0, 2, y.shape)
            p0 = np.column_stack(
                [c0, rng.uniform(0, 5, m), rng.uniform(0.3, 0.9, m), np.full(m, blur)]
            ) + rng.normal(0, 0.3, (m, 4))
            with _kernels.use_compiled(False):
                p_np, cost_np = osl._refine_blurred(y, p0)
            p_nb, cost_nb = osl._refine_blurred(y, p0)
            worst_p = max(worst_p, float(np.abs(p_nb - p_np).max()))
            worst_cost = max(worst_cost, float(np.max(np.abs(cost_nb - cost_np) / cost_np)))
            n_rows += m
    # Rounding only (sums in another order, another exp): measured max 2.5e-5 in the
    # parameters (px / unitless; a near-tie in a step's acceptance) and 6e-9 relative in the
    # misfit over 920 such rows; on the corpus's 450 front- and back-lit clicks, 2e-10 px.
    assert n_rows == 135
    assert worst_p < 1e-3
    assert worst_cost < 1e-6


def _disk_frame(rng, centre, radius, size=160):
    """A back-lit frame: a dark disk (the wing) with a thin darker rim on a bright background,
    blurred, with noise; and its background."""
    import cv2

    yy, xx = np.mgrid[0:size, 0:size]
    r = np.hypot(xx - centre[0], yy - centre[1])
    img = np.where(r < radius, 120.0, 220.0)
    img = np.where(np.abs(r - radius + 1.0) < 1.0, 80.0, img)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.8)
    img = img + rng.normal(0, 1.5, img.shape).astype(np.float32)
    bg = np.full((size, size), 220.0, np.float32)
    return img, bg


def test_crossings_of_several_curves_at_once_are_each_alone():
    rng = np.random.default_rng(3)
    imgs, sils, curves = [], [], []
    for j in range(3):
        img, bg = _disk_frame(rng, (80.0 + 3 * j, 78.0 - 2 * j), 40.0 + 5 * j)
        imgs.append(img)
        sils.append(osl.Silhouette(img, bg))
        a = np.radians(20.0 + 35 * j)
        d = np.array([np.cos(a), np.sin(a)])
        curves.append(np.array([80.0, 80.0]) + np.linspace(-75, 75, 40)[:, None] * d)
    noises = [edges.estimate_image_noise(im) for im in imgs]
    thr = [6.0 * n * 0.35 + 5.0 for n in noises]
    together = osl.boundaries_candidates(imgs, sils, curves, thresholds=thr, noises=noises)
    assert sum(len(c) for c in together) >= 6  # each line crosses the disk's edge twice
    for j in range(3):
        alone = osl.boundary_candidates(
            imgs[j], sils[j], curves[j], threshold=thr[j], noise=noises[j]
        )
        assert len(alone) == len(together[j])
        for a, b in zip(alone, together[j], strict=True):
            np.testing.assert_array_equal(a.xy, b.xy)  # row by row the same: max difference 0
            assert (a.kind, a.strength, a.crossing_deg) == (b.kind, b.strength, b.crossing_deg)


def test_epipolar_curve_from_a_given_ray_is_the_same():
    from wingdigitizer.synthetic import locust_rig

    rig = locust_rig(distortion=True)
    uv = np.array([400.0, 300.0])
    ray = rig[0].rays(uv)
    for j in (1, 2, 3):
        np.testing.assert_array_equal(
            rig.epipolar_curve(0, uv, j, ray=ray), rig.epipolar_curve(0, uv, j)
        )


def _fields(o):
    """Every field of a match, recursively, arrays as their bytes: equal means identical."""
    import dataclasses

    if dataclasses.is_dataclass(o):
        return tuple((f.name, _fields(getattr(o, f.name))) for f in dataclasses.fields(o))
    if isinstance(o, np.ndarray):
        return (o.dtype.str, o.shape, o.tobytes())
    if isinstance(o, (tuple, list)):
        return tuple(_fields(x) for x in o)
    if isinstance(o, float):
        return np.float64(o).tobytes()  # NaN equals NaN
    return o


@pytest.mark.parametrize("silhouettes", [False, True])
def test_many_points_at_once_are_each_alone(silhouettes):
    """`match_many` and `propose` find every point's curves and edges together
    (`OutlineMatcher._along_curves`, `CameraRig.epipolar_curves`, `edges._smooth_derivatives`):
    every field of every match the same as one point at a time."""
    from outline_wings import MarginRenderer, background_frames, outline_clicks

    from wingdigitizer.synthetic.demo import demo_scene
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.outline import EdgeImages, OutlineMatcher
    from wingdigitizer.tracking.outline_silhouette import background_model

    rig = locust_rig(distortion=True)
    r = MarginRenderer(demo_scene(), rig, "vein")
    bgs = [background_model(f) for f in background_frames(r, 5)] if silhouettes else None
    imgs = [r.render_frame(f) for f in (10, 11)]
    _, uv, _ = outline_clicks(r.scene, rig, 10, 0, 8)
    # Besides the outline: a click far from any edge, one outside the image, one not a number.
    clicks = np.vstack([uv[0], [[30.0, 30.0], [-50.0, 10.0], [np.nan, 1.0]]])
    m = OutlineMatcher(rig)
    ims = EdgeImages(rig, imgs[0], backgrounds=bgs)
    many = m.match_many(ims, 0, clicks)
    alone = [
        OutlineMatcher(rig).match(EdgeImages(rig, imgs[0], backgrounds=bgs), 0, xy) for xy in clicks
    ]
    # Measured: 8 of the 11 clicks get a 3D point (7 with silhouettes).
    assert sum(x.ok and np.isfinite(x.X).all() for x in many) >= 6
    assert _fields(many) == _fields(alone)
    unsnapped = m.match_many(ims, 0, clicks[:4] + 0.7, snap=False)
    assert _fields(unsnapped) == _fields(
        [m.match(ims, 0, xy, snap=False) for xy in clicks[:4] + 0.7]
    )
    # The next frame proposed from these points (and one without a 3D position): each point
    # as `propose` matched it before, one at a time (snapped around its prediction, then
    # matched from there).
    X = np.vstack([[x.X for x in many[:8]], [[np.nan] * 3]])
    props = m.propose(EdgeImages(rig, imgs[1], backgrounds=bgs), X, 0)
    ims1, m1 = EdgeImages(rig, imgs[1], backgrounds=bgs), OutlineMatcher(rig)
    uv1 = rig[0].project(X)
    same = 0
    for x, p in zip(props, uv1, strict=True):
        if not np.isfinite(p).all():
            assert x.message == "no 3D position on the previous frame"
            continue
        sn = m1.snap(ims1, 0, p, radius_px=8.0)
        assert (sn is None) == ("no edge within" in x.message)
        if x.ok:
            assert sn is not None
            assert _fields(x) == _fields(m1.match(ims1, 0, sn[0], _snapped=sn))
            same += 1
    # Measured: 6 proposed of the 8 points without silhouettes, 5 of 7 with them.
    assert same >= 4 and not props[8].ok


def test_epipolar_curves_of_several_pixels_are_each_alone():
    from wingdigitizer.synthetic import locust_rig

    rig = locust_rig(distortion=True)
    uv = np.array([[400, 300], [np.nan, 5], [10, 900], [700, 500], [900, 100], [1, 1]], float)
    for j in (1, 2, 3):
        many = rig.epipolar_curves(0, uv, j, n_samples=80)
        # Measured: 4 of the 6 curves in cam2 (the corner's misses its image), 5 in cam3, cam4.
        assert sum(len(c) > 0 for c in many) >= 4
        for c, p in zip(many, uv, strict=True):
            np.testing.assert_array_equal(c, rig.epipolar_curve(0, p, j, n_samples=80))
