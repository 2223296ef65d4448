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
