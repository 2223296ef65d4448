"""The profile-against-models product computed in blocks (`edges._matmul_one_thread`)."""

import numpy as np
import pytest

from wingdigitizer.tracking import edges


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
