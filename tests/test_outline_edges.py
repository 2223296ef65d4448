"""The line-on-a-step model of `edges.fit_line_offsets` against a rendered lopsided vein.

A back-lit wing's outline vein has membrane on one side only. Rendered here exactly (pixel
areas integrated on a 16x finer grid, transmittances multiplied as in `SceneRenderer`): a
2 px vein (transmittance 0.6) at a known sub-pixel position, membrane (0.65) on one side
ending at the vein's centre, sensor noise 1.5 grey levels.
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.tracking import edges


def _vein_image(centre: float, membrane_at: float, rng, noise=1.5, size=48):
    f = 16
    x = (np.arange(size * f) + 0.5) / f - 0.5  # fine-grid centres, px
    vein = (np.abs(x - centre) <= 1.0).astype(float)
    memb = (x >= membrane_at).astype(float)
    row = 217.0 * (1 - 0.4 * vein) * (1 - 0.35 * memb)
    row = row.reshape(size, f).mean(1)
    img = np.tile(row, (size, 1)) + rng.normal(0, noise, (size, size))
    return np.clip(np.round(img), 0, 255).astype(np.float32)


def test_line_centre_is_less_biased_beside_a_step():
    rng = np.random.default_rng(11)
    fit_err, mid_err = [], []
    for centre in np.linspace(23.0, 24.0, 9):
        img = _vein_image(centre, centre, rng)
        xy0 = np.array([centre + rng.uniform(-0.4, 0.4), 24.0])
        r = edges.refine_edge(img, xy0, threshold=5.0, noise=1.5, normal=np.array([1.0, 0.0]))
        assert r is not None and r[1].kind == "line"
        fit_err.append(r[0][0] - centre)
        # The peak midpoint alone (what the fit replaces).
        t, d = edges._cross_profiles(img, xy0[None], np.array([[1.0, 0.0]]), 5.0)
        f = edges._pick(edges._features(t, d[0], 5.0, edges._cross_noise(1.5)), 5.0)
        mid_err.append(xy0[0] + f.offset - centre)
    fit_err, mid_err = np.array(fit_err), np.array(mid_err)
    # Noise alone moves a 2 px vein's centre by ~0.02 px (1.5 grey levels on an 87-level dip,
    # 5 rows). The model (erf edges, sigma 0.55 px) is not this renderer's pixel-area ramps:
    # measured bias (mean) 0.058 px, max |error| 0.14 px (noise-free: 0.03-0.11 px, varying
    # with the sub-pixel phase).
    assert abs(fit_err.mean()) < 0.1, fit_err
    assert np.abs(fit_err).max() < 0.2, fit_err
    # The midpoint of the gradient peaks is pulled towards the membrane: measured 0.28 px.
    assert abs(mid_err.mean()) > 3 * abs(fit_err.mean()), (mid_err.mean(), fit_err.mean())


def test_fit_keeps_a_symmetric_line():
    rng = np.random.default_rng(5)
    img = _vein_image(20.3, 1e9, rng)  # no membrane
    out = edges.fit_line_offsets(
        img, np.array([[20.0, 24.0]]), np.array([[1.0, 0.0]]), np.array([0.3]), np.array([2.0])
    )
    # Noise-free the fit's phase error on a symmetric line is up to 0.053 px; measured 0.056 px.
    assert abs(20.0 + out[0] - 20.3) < 0.1


def _staircase_image(centre: float, membrane_at: float, rng, noise=1.5, size=48):
    """A 4 px vein (transmittance 0.6) whose membrane (0.5) begins under it, at ``membrane_at``:
    background, vein over background, vein over membrane, membrane (a staircase and a rise)."""
    f = 16
    x = (np.arange(size * f) + 0.5) / f - 0.5
    vein = (np.abs(x - centre) <= 2.0).astype(float)
    memb = (x >= membrane_at).astype(float)
    row = (217.0 * (1 - 0.4 * vein) * (1 - 0.5 * memb)).reshape(size, f).mean(1)
    img = np.tile(row, (size, 1)) + rng.normal(0, noise, (size, size))
    return np.clip(np.round(img), 0, 255).astype(np.float32)


def test_a_vein_over_the_membranes_end_is_read_whole():
    """The staircase's two inner peaks pair as strongly as the outer ones (the rise is the
    weakest peak of both pairs) but are only the vein's half over the membrane; the wider
    reading is the vein (on the demo every steep match with two readings had the wider one
    right)."""
    rng = np.random.default_rng(12)
    errs, alt = [], []
    for centre in np.linspace(23.0, 24.0, 9):
        for inside in (0.0, 0.5):
            img = _staircase_image(centre, centre + inside, rng)
            xy0 = np.array([centre + rng.uniform(-0.4, 0.4), 24.0])
            r = edges.refine_edge(img, xy0, threshold=5.0, noise=1.5, normal=np.array([1.0, 0.0]))
            assert r is not None and r[1].kind == "line"
            errs.append(r[0][0] - centre)
            alt.append(r[1].alt_offset - r[1].offset)
    errs, alt = np.abs(errs), np.abs(alt)
    # Measured max |error| 0.075 px (before, the narrower reading was taken in 13 of the 18:
    # max 1.15 px off).
    assert errs.max() < 0.2, errs
    # The narrower reading is kept as the alternative, ~1 px away: measured in 14 of 18,
    # median 1.26 px.
    assert np.isfinite(alt).sum() >= len(alt) // 2 and np.nanmedian(alt) > 0.5, alt
