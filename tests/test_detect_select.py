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
