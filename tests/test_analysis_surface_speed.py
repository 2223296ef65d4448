"""The edge splines' own natural cubic equals scipy's (it replaced it for speed, issue 14)."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from wingdigitizer.analysis.surface import NaturalCubic, edge_spline


def test_natural_cubic_equals_scipy():
    rng = np.random.default_rng(14)
    for k in (2, 3, 5, 14):
        t = np.sort(rng.uniform(0, 1, k))
        t[0], t[-1] = 0.0, 1.0
        y = rng.normal(size=(k, 3))
        x = np.linspace(-0.1, 1.1, 301)  # inside and (extrapolated) outside
        ref = CubicSpline(t, y, bc_type="natural")(x)
        np.testing.assert_allclose(NaturalCubic(t, y)(x), ref, rtol=1e-10, atol=1e-10)
    p = rng.normal(size=(9, 3))
    sp = edge_spline(p)
    np.testing.assert_allclose(sp(np.array([0.0, 1.0])), p[[0, -1]], atol=1e-12)
