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
