"""The exact order statistics of the dot detection (`_select`, `_median`, `_percentile`)
equal numpy's partition-based values bit for bit, ties, NaNs and sorted input included."""

import numpy as np
import pytest

from wingdigitizer.calibration.detect import _median, _percentile


def _percentile_by_partition(x: np.ndarray, q: float) -> float:
    x = np.ravel(x)
    pos = q / 100.0 * (x.size - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, x.size - 1)
    part = np.partition(x, [lo, hi])
    a, b = float(part[lo]), float(part[hi])
    return a + (b - a) * (pos - lo)


@pytest.mark.parametrize("kind", ["normal", "ties", "sorted", "nan", "skewed", "constant"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_median_and_percentile_equal_numpy(kind, dtype):
    rng = np.random.default_rng(24)
    for n in (1, 2, 7, 8191, 8192, 30001):
        x = rng.normal(size=n).astype(dtype)
        if kind == "ties":
            x = np.round(x * 3).astype(dtype)
        elif kind == "sorted":
            x = np.sort(x)
        elif kind == "nan":
            x[rng.integers(0, n, 3)] = np.nan
        elif kind == "skewed":
            x = (np.abs(x) ** 6).astype(dtype)
        elif kind == "constant":
            x = np.full(n, 0.25, dtype)
        m0, m1 = np.median(x), _median(x)
        assert type(m1) is type(m0)
        assert m1 == m0 or (np.isnan(m0) and np.isnan(m1))
        for q in (0.0, 0.1, 50.0, 99.9, 100.0):
            a, b = _percentile(x, q), _percentile_by_partition(x, q)
            assert a == b or (np.isnan(a) and np.isnan(b)), (n, q, a, b)


def test_nonzero_and_components_equal_numpy_and_opencv_defaults():
    import cv2

    from wingdigitizer.calibration.detect import _components, _nonzero

    rng = np.random.default_rng(7)
    blobs = cv2.GaussianBlur(rng.random((200, 300)).astype(np.float32), (0, 0), 3)
    for mask in (
        np.zeros((40, 50), np.uint8),  # nothing set
        (rng.random((40, 50)) > 0.7).astype(np.uint8),  # specks, 8-connected clusters
        (blobs > np.quantile(blobs, 0.8)).astype(np.uint8),
    ):
        for m in (mask, mask.astype(bool)):
            ys, xs = _nonzero(m)
            y0, x0 = np.nonzero(m)
            assert np.array_equal(ys, y0) and np.array_equal(xs, x0)
        got = _components(mask)
        ref = cv2.connectedComponentsWithStats(mask, connectivity=8)
        assert got[0] == ref[0]
        for a, b in zip(got[1:], ref[1:], strict=True):
            assert np.array_equal(a, b)
