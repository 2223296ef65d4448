"""The area-preserving template fit against the synthetic wing's analytic truth (seed 2.7).

Ground truth: `wingdigitizer.synthetic.wing.WingScene`, bent by known twist and camber, seen by
the locust rig. As for the seed's hoverflies, only 12 features and 10 arbitrary outline points
per frame are given to the fit: their true positions are projected into the 4 cameras, 0.3 px
of Gaussian noise is added and they are triangulated again.

Note on the truth: the synthetic wing is not inextensible. Its camber arcs and linear twist
stretch it by up to 1.4% in area over a beat (its area, by a 200 x 200 mesh, is 1.0014-1.0137
times the flat planform's), while the template keeps its flat area. That mismatch, not the
noise, sets most of the error below: without any noise the incidence error is still 0.38 deg
RMS, and the mesh is worst at the root edge, the most cambered part, where no feature is.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.analysis.template import template_from_wing_scene
from wingdigitizer.analysis.template_fit import (
    TemplateFitOptions,
    TemplateModel,
    fit_template_sequence,
    mesh_area,
    reproject_template,
)
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.wing import WingScene

#: 12 of the 30 markers, two per spanwise row near the leading and trailing edges, and the tip.
FEATURES = ["m01", "m06", "m07", "m12", "m13", "m17", "m18", "m22", "m23", "m26", "m29", "tip"]
NOISE_PX = 0.3


def _truth_points(scene, frames, rng, n_outline=10):
    """True features (F, 12, 3) and 10 outline points per frame (F, 10, 3), evenly spread."""
    names = list(scene.marker_names)
    X = scene.markers(frames)[:, [names.index(n) for n in FEATURES[:-1]]]
    Xf = np.concatenate([X, scene.tip(frames)[:, None]], 1)
    ow = scene.outline_wing(1000)
    # Arbitrary points along the edge: evenly spaced in arc length, a new offset each frame.
    sel = (
        np.arange(n_outline)[None] * (1000 // n_outline)
        + rng.integers(0, 1000 // n_outline, (len(frames), 1))
    ) % 1000
    Xo = scene.wing_surface(frames[:, None], ow[sel][..., 0], ow[sel][..., 1])
    return Xf, Xo


def _noisy(rig, X, rng, sigma=NOISE_PX):
    uv = rig.project(X.reshape(-1, 3))
    Y, _ = rig.triangulate(uv + rng.normal(0.0, sigma, uv.shape))
    return Y.reshape(X.shape)


def _distance_to_surface(scene, frame, P, s, c, iterations=8):
    """Distance (mm) of points P (..., 3) from the true surface at ``frame`` (closest point)."""
    h = 1e-4
    for _ in range(iterations):
        X = scene.wing_surface(frame, s, c)
        Xs = (scene.wing_surface(frame, s + h, c) - scene.wing_surface(frame, s - h, c)) / (2 * h)
        Xc = (scene.wing_surface(frame, s, c + h) - scene.wing_surface(frame, s, c - h)) / (2 * h)
        r = P - X
        a11, a12, a22 = (Xs * Xs).sum(-1), (Xs * Xc).sum(-1), (Xc * Xc).sum(-1)
        b1, b2 = (Xs * r).sum(-1), (Xc * r).sum(-1)
        det = a11 * a22 - a12**2
        s = np.clip(s + np.clip((a22 * b1 - a12 * b2) / det, -2, 2), 0.0, scene.span - 1e-3)
        # Stay on the planform: the camber arc is not defined beyond the edges.
        c = np.clip(
            c + np.clip((a11 * b2 - a12 * b1) / det, -2, 2),
            scene.leading_edge(s),
            scene.trailing_edge(s),
        )
    return np.linalg.norm(P - scene.wing_surface(frame, s, c), axis=-1)


@pytest.fixture(scope="module")
def locust_fit():
    scene = WingScene()
    rig = locust_rig()
    rng = np.random.default_rng(1414)
    frames = np.arange(0.0, 50.0, 2.0)  # one wingbeat, 25 frames
    Xf, Xo = _truth_points(scene, frames, rng)
    Yf, Yo = _noisy(rig, Xf, rng), _noisy(rig, Xo, rng)
    template = template_from_wing_scene(scene, features=FEATURES)
    fit = fit_template_sequence(template, Yf, Yo)
    err3d = float(np.sqrt(np.mean(np.sum((Yf - Xf) ** 2, -1))))
    return scene, rig, frames, template, fit, err3d, (Xf, Xo, Yf, Yo)


def test_area_is_preserved(locust_fit):
    scene, rig, frames, template, fit, *_ = locust_fit
    assert fit.fitted.all()
    # The model's area (Gauss quadrature) relative to the flat template's: target 0.1%.
    assert np.abs(fit.area_deviation).max() < 1e-3  # measured 2.9e-5
    # The same through the 100 x 100 meshes (two triangles per cell).
    xy = fit.model.mesh_xy((100, 100))
    flat = mesh_area(np.concatenate([xy, np.zeros((100, 100, 1))], -1))
    dev = [mesh_area(fit.mesh(i)) / flat - 1 for i in range(fit.n_frames)]
    assert np.abs(dev).max() < 1e-3  # measured 2.5e-5
    assert abs(fit.model.flat_area / template.area - 1) < 2e-3  # quadrature vs polygon: 1.0e-4


def test_mesh_lies_on_the_true_surface(locust_fit):
    scene, rig, frames, template, fit, err3d, _ = locust_fit
    assert 0.025 < err3d < 0.06  # 0.3 px through the locust rig: measured 0.036 mm RMS
    meshes = fit.meshes((100, 100))
    assert meshes.shape == (len(frames), 100, 100, 3)
    idx = np.linspace(0, 99, 21).round().astype(int)
    xy = fit.model.mesh_xy((100, 100))[np.ix_(idx, idx)]
    d = np.array(
        [
            _distance_to_surface(scene, f, meshes[i][np.ix_(idx, idx)], xy[..., 0], xy[..., 1])
            for i, f in enumerate(frames)
        ]
    )
    rms = float(np.sqrt(np.mean(d**2)))
    rms_off_root = float(np.sqrt(np.mean(d[:, 1:] ** 2)))
    # The issue's tolerance, within 2 x the points' 3D error (RMS over the mesh nodes), holds
    # everywhere but at the root edge (s = 0): no feature lies within 14% of the span of the
    # root, and there the truth is most cambered, so stretched most (see the module doc).
    assert rms_off_root < 2 * err3d  # measured 1.67 x err3d (0.061 mm)
    assert rms < 2.5 * err3d  # whole mesh: measured 2.20 x (0.080 mm; max 0.91 mm at the root)
    assert np.median(d) < err3d  # measured 0.024 mm


def test_mesh_within_2x_with_the_hinge_among_the_12_features():
    """The issue's mesh tolerance over the whole mesh, root edge included: with the hinge (the
    wing definition's root, tracked in every project) as one of the 12 features, in place of
    a mid-span marker, the fit is pinned where the root edge had no feature."""
    scene, rig = WingScene(), locust_rig()
    rng = np.random.default_rng(1414)
    frames = np.arange(0.0, 50.0, 2.0)
    feats = [n for n in FEATURES if n != "m26"] + ["root"]
    assert len(feats) == 12
    Xm, Xo = _truth_points(scene, frames, rng)
    Xf = np.concatenate(
        [
            Xm[:, [FEATURES.index(n) for n in feats[:-1]]],
            np.broadcast_to(np.asarray(scene.hinge), (len(frames), 1, 3)),
        ],
        1,
    )
    Yf, Yo = _noisy(rig, Xf, rng), _noisy(rig, Xo, rng)
    fit = fit_template_sequence(template_from_wing_scene(scene, features=feats), Yf, Yo)
    err3d = float(np.sqrt(np.mean(np.sum((Yf - Xf) ** 2, -1))))
    idx = np.linspace(0, 99, 21).round().astype(int)
    xy = fit.model.mesh_xy((100, 100))[np.ix_(idx, idx)]
    meshes = fit.meshes((100, 100))
    d = np.array(
        [
            _distance_to_surface(scene, f, meshes[i][np.ix_(idx, idx)], xy[..., 0], xy[..., 1])
            for i, f in enumerate(frames)
        ]
    )
    rms = float(np.sqrt(np.mean(d**2)))
    assert rms < 2 * err3d  # whole mesh, root edge included: measured 1.85 x (0.068 mm)
    assert np.abs(fit.area_deviation).max() < 1e-3  # measured 3.0e-5
    st = scene.stations()
    err = fit.incidence(st) - scene.incidence(frames[:, None], st[None])
    assert np.sqrt(np.mean(err**2)) < 0.5  # measured 0.376 deg RMS


def test_incidence_from_the_template(locust_fit):
    scene, rig, frames, template, fit, *_ = locust_fit
    st = scene.stations()  # 5% .. 95% of the span
    inc = fit.incidence(st)
    truth = scene.incidence(frames[:, None], st[None])
    err = inc - truth
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms < 0.5  # the tolerance; measured 0.40 deg RMS (0.38 without noise)
    # Mid-span stations, where the features are: measured 0.22 deg RMS.
    assert np.sqrt(np.mean(err[:, 2:9] ** 2)) < 0.3
    # Incidence swings over the beat (measured 69 deg at mid-span): the fit follows it.
    assert np.ptp(inc[:, 5]) > 60


def test_fit_residuals_are_at_the_noise(locust_fit):
    scene, rig, frames, template, fit, err3d, (Xf, Xo, Yf, Yo) = locust_fit
    # Residuals of the fitted model at the tracked points: noise plus the stretch mismatch.
    assert np.median(fit.feature_rms_mm) < 2 * err3d  # measured 0.051 mm
    assert np.median(fit.outline_rms_mm) < 3 * err3d  # measured 0.058 mm
    # Local stretch is penalised: the Green strain stays near the truth's own (<= 1.7%).
    assert np.median(fit.strain_rms) < 0.005  # measured 0.0017
    assert fit.nfev.max() <= TemplateFitOptions().max_nfev


def test_rigid_wing_is_fitted_exactly():
    """A wing without camber or twist is a rigid copy of the template: the fit is exact."""
    scene = WingScene(camber_mean=0.0, camber_amplitude=0.0, twist_amplitude=0.0)
    frames = np.array([3.0, 4.0, 30.0])
    rng = np.random.default_rng(3)
    Xf, Xo = _truth_points(scene, frames, rng)
    template = template_from_wing_scene(scene, features=FEATURES)
    fit = fit_template_sequence(template, Xf, Xo)
    assert fit.feature_rms_mm.max() < 5e-3  # measured 2.3e-3 mm (frame 0; 5e-4 the others)
    xy = fit.model.mesh_xy((100, 100))
    for i, f in enumerate(frames):
        truth = scene.wing_surface(f, xy[..., 0], xy[..., 1])
        # Not 0: the outline points lie on the true curve, the template's outline is a
        # 160-point polygon (sagitta of its 0.8 mm chords up to ~0.01 mm where it is curved).
        assert np.abs(fit.mesh(i) - truth).max() < 0.015  # measured 7.3e-3 mm
    # Conventions: stations root to tip, chord leading to trailing edge.
    M = fit.mesh(0)
    root_le = scene.wing_surface(frames[0], 0.0, scene.leading_edge(0.0))
    np.testing.assert_allclose(M[0, 0], root_le, atol=5e-3)
    np.testing.assert_allclose(M[-1, 0], scene.tip(frames[0]), atol=5e-3)
    np.testing.assert_allclose(M[-1, -1], scene.tip(frames[0]), atol=5e-3)


def test_outline_points_match_by_closest_point_not_order():
    scene = WingScene()
    rng = np.random.default_rng(7)
    frames = np.array([10.0])
    Xf, Xo = _truth_points(scene, frames, rng)
    template = template_from_wing_scene(scene, features=FEATURES)
    a = fit_template_sequence(template, Xf, Xo)
    b = fit_template_sequence(template, Xf, Xo[:, rng.permutation(Xo.shape[1])])
    np.testing.assert_allclose(a.ctrl, b.ctrl, atol=1e-6)
    c = fit_template_sequence(template, Xf, None)  # without outline points the fit differs
    assert np.abs(c.ctrl - a.ctrl).max() > 1e-3


def test_reprojection_overlays_the_image(locust_fit):
    scene, rig, frames, template, fit, *_ = locust_fit
    over = reproject_template(fit, rig, frames=[0, 5])
    assert list(over) == list(rig.names)
    assert set(over["cam1"]) == {"outline", *template.veins}
    o = over["cam2"]["outline"]
    assert o.shape == (2, len(template.outline) + 1, 2)
    np.testing.assert_array_equal(o[:, 0], o[:, -1])  # closed
    # The projected fitted outline lies on the projected true outline (within ~1-2 px).
    true_uv = rig.project(scene.outline(frames[[0, 5]], 2000))  # (n_cams, 2, 2000, 2)
    for k, name in enumerate(rig.names):
        uv = over[name]["outline"]
        d = np.linalg.norm(uv[:, :, None, :] - true_uv[k][:, None, :, :], axis=-1).min(-1)
        assert np.median(d) < 1.0 and d.max() < 6.0  # measured median 0.39-0.55 px, max 1.9-4.3 px
    # Convention: each camera gets its own projection.
    assert np.abs(over["cam1"]["outline"] - over["cam3"]["outline"]).max() > 50


def test_hoverfly_like_template_fits_a_small_wing():
    """The shipped hoverfly-like template on its 10 mm planform, bent, in the hoverfly rig."""
    from wingdigitizer.analysis.template import example_template_path, load_template
    from wingdigitizer.synthetic import hoverfly_rig

    t = load_template(example_template_path("hoverfly_wing"))
    scene = WingScene(
        span=10.0,
        root_chord=3.6,
        root_narrowing=0.55,
        leading_edge_offset=0.25,
        tip_chord_offset=1.0,
        hinge=(0.0, -1.0, 0.0),
    )
    frames = np.arange(0.0, 50.0, 5.0)
    rng = np.random.default_rng(11)
    f_xy = t.feature_xy
    Xf = scene.wing_surface(frames[:, None], f_xy[:, 0], f_xy[:, 1])
    ow = scene.outline_wing(1000)
    sel = (np.arange(10)[None] * 100 + rng.integers(0, 100, (len(frames), 1))) % 1000
    Xo = scene.wing_surface(frames[:, None], ow[sel][..., 0], ow[sel][..., 1])
    rig = hoverfly_rig()
    Yf, Yo = _noisy(rig, Xf, rng), _noisy(rig, Xo, rng)
    fit = fit_template_sequence(t, Yf, Yo, options=TemplateFitOptions(point_sigma_mm=0.02))
    st = np.linspace(0.1, 0.9, 9) * scene.span
    err = fit.incidence(st) - scene.incidence(frames[:, None], st[None])
    assert np.abs(fit.area_deviation).max() < 1e-3  # measured 6e-6
    assert np.sqrt(np.mean(err**2)) < 1.5  # measured 0.43 deg RMS (0.3 px on a 10 mm wing)


def test_bad_input_progress_and_cancel():
    scene = WingScene()
    template = template_from_wing_scene(scene, features=FEATURES)
    rng = np.random.default_rng(5)
    frames = np.array([0.0, 1.0, 2.0])
    Xf, Xo = _truth_points(scene, frames, rng)
    with pytest.raises(InputError, match="12 features"):
        fit_template_sequence(template, Xf[:, :5], Xo)
    with pytest.raises(InputError, match=r"shape \(n_frames, n_points, 3\)"):
        fit_template_sequence(template, Xf[0], Xo)
    with pytest.raises(InputError, match="X_outline has 2 frames"):
        fit_template_sequence(template, Xf, Xo[:2])
    with pytest.raises(InputError, match="strain_sigma must be > 0"):
        TemplateFitOptions(strain_sigma=0.0)
    # A frame with fewer than 3 features seen is left unfitted (NaN), the others are fitted.
    Xg = Xf.copy()
    Xg[1, 2:] = np.nan
    seen = []
    fit = fit_template_sequence(template, Xg, Xo, progress=lambda f, m: seen.append(f))
    assert fit.fitted.tolist() == [True, False, True]
    assert np.isnan(fit.mesh(1)).all() and np.isfinite(fit.mesh(2)).all()
    assert seen and seen[-1] == 1.0
    with pytest.raises(Cancelled):
        fit_template_sequence(template, Xf, Xo, cancel=lambda: True)
    with pytest.raises(InputError, match="at least 3"):
        TemplateModel(template).fit(Xg[1], Xo[1])
