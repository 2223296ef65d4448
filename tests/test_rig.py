"""Triangulation, per-point covariance and epipolar geometry against synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wingdigitizer import CameraRig, InputError
from wingdigitizer.synthetic import (
    add_pixel_noise,
    hoverfly_rig,
    locust_rig,
    random_points_in_volume,
    rig_volume,
)

RIGS = {
    "locust": lambda: locust_rig(),
    "locust-distorted": lambda: locust_rig(distortion=True),
    "hoverfly": lambda: hoverfly_rig(),
    "hoverfly-distorted": lambda: hoverfly_rig(distortion=True),
}


def _scene(name, n, rng):
    rig = RIGS[name]()
    centre, radius = rig_volume(name.split("-")[0])
    return rig, random_points_in_volume(n, centre=centre, radius=radius * 0.8, rng=rng)


@pytest.mark.parametrize("name", RIGS)
def test_noise_free_round_trip_is_exact(name, rng):
    rig, X = _scene(name, 500, rng)
    Xh, rpe = rig.triangulate(rig.project(X))
    assert np.abs(Xh - X).max() < 1e-9  # measured ~5e-14 mm
    assert np.nanmax(rpe) < 1e-8


@pytest.mark.parametrize("name", RIGS)
def test_noisy_round_trip_within_predicted_error(name, rng):
    rig, X = _scene(name, 4000, rng)
    sigma = 0.5
    uv = add_pixel_noise(rig.project(X), sigma, rng)
    rec = rig.reconstruct(uv, sigma=sigma)
    err = np.linalg.norm(rec.X - X, axis=1)
    predicted = np.sqrt(np.mean(rec.error_mm**2))
    measured = np.sqrt(np.mean(err**2))
    # With 4000 points the RMS is known to ~1.1 % (1/sqrt(2n)); locust measured 0.0612 vs
    # 0.0612 mm, hoverfly 0.0285 vs 0.0284 mm.
    assert measured == pytest.approx(predicted, rel=0.05)
    # Nonlinear refinement lowers the RPE compared with the linear solution alone.
    _, rpe_lin = rig.triangulate(uv, refine=False)
    assert np.nanmean(rec.rpe**2) < np.nanmean(rpe_lin**2)
    # Mean RPE for 4 views, 3 unknowns: E|r|^2 = sigma^2 * 2 * (2*4-3)/(2*4) per observation.
    expected = sigma**2 * 2 * 5 / 8
    assert np.nanmean(rec.rpe**2) == pytest.approx(expected, rel=0.05)


def test_refined_solution_is_the_least_squares_optimum(rng):
    rig, X = _scene("locust-distorted", 50, rng)
    uv = add_pixel_noise(rig.project(X), 1.0, rng)
    Xh, _ = rig.triangulate(uv)

    def cost(Y):
        return np.nansum((rig.project(Y) - uv) ** 2, axis=(0, 2))

    c0 = cost(Xh)
    for e in np.eye(3) * 1e-4:
        assert np.all(cost(Xh + e) >= c0 - 1e-9) and np.all(cost(Xh - e) >= c0 - 1e-9)


def test_covariance_matches_monte_carlo_scatter():
    # Acceptance: within 10 % of the empirical scatter of 2000 noise draws.
    rng = np.random.default_rng(2024)
    rig = locust_rig(distortion=True)
    X0 = np.array([[5.0, -35.0, 4.0], [-20.0, -10.0, 15.0], [10.0, -60.0, -12.0]])
    sigma = 0.7
    n_draws = 2000
    uv0 = rig.project(X0)
    # Point 3 is seen by only two cameras.
    uv0[[1, 2], 2] = np.nan
    uv = uv0[:, None] + rng.normal(scale=sigma, size=(rig.n_cameras, n_draws) + uv0.shape[1:])
    uv = uv.reshape(rig.n_cameras, -1, 2)  # draws x points, flattened
    rec = rig.reconstruct(uv, sigma=sigma)
    Xs = rec.X.reshape(n_draws, 3, 3)
    pred = rig.reconstruct(uv0, sigma=sigma).covariance
    for p in range(3):
        emp = np.cov(Xs[:, p].T)
        # Compare the std along each principal axis of the predicted covariance:
        # a 10 % tolerance on std is ~3.2 standard errors for 2000 draws (1/sqrt(2*2000)).
        w, V = np.linalg.eigh(pred[p])
        emp_std = np.sqrt(np.einsum("ij,jk,ki->i", V.T, emp, V))
        assert np.allclose(emp_std, np.sqrt(w), rtol=0.10), (p, emp_std, np.sqrt(w))
    # The residual-based sigma is unbiased in variance: its mean square approaches sigma^2.
    rec_est = rig.reconstruct(uv)
    assert np.nanmean(rec_est.sigma**2) == pytest.approx(sigma**2, rel=0.05)


def test_points_seen_by_fewer_than_two_cameras_are_nan(rng):
    rig, X = _scene("hoverfly", 5, rng)
    uv = rig.project(X)
    uv[1:, 0] = np.nan  # one view
    uv[:, 1] = np.nan  # none
    uv[0, 2, 0] = np.nan  # half-NaN pixel counts as unseen; 3 views remain
    Xh, rpe = rig.triangulate(uv)
    assert np.isnan(Xh[:2]).all() and np.isnan(rpe[:, :2]).all()
    assert np.allclose(Xh[2:], X[2:])
    assert np.isnan(rpe[0, 2]) and np.isfinite(rpe[1:, 2]).all()


@settings(max_examples=60, deadline=None)
@given(
    mask=st.lists(st.lists(st.booleans(), min_size=6, max_size=6), min_size=4, max_size=4),
    seed=st.integers(0, 2**16),
)
def test_any_camera_subset(mask, seed):
    rng = np.random.default_rng(seed)
    rig = locust_rig(distortion=True)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(6, centre=centre, radius=radius * 0.6, rng=rng)
    uv = rig.project(X)
    seen = np.array(mask)
    uv[~seen] = np.nan
    Xh, rpe = rig.triangulate(uv)
    n_views = seen.sum(0)
    ok = n_views >= 2
    assert np.isnan(Xh[~ok]).all()
    assert np.abs(Xh[ok] - X[ok]).max(initial=0) < 1e-7
    assert np.array_equal(np.isfinite(rpe), seen & ok[None])
    # A subset rig gives the same answer as NaN-ing the other cameras.
    sub = rig.subset([0, 2])
    Xs, _ = sub.triangulate(uv[[0, 2]])
    both = seen[0] & seen[2]
    assert np.allclose(Xs[both], X[both], atol=1e-7)


def test_swapping_two_cameras_parameters_breaks_reconstruction(rng):
    # Convention test: the result must depend on which camera is which.
    rig, X = _scene("locust", 100, rng)
    uv = rig.project(X)
    c = list(rig.cameras)
    swapped = CameraRig([c[0], c[2].replace(name="cam2"), c[1].replace(name="cam3"), c[3]])
    Xs, rpe = swapped.triangulate(uv)
    assert np.nanmedian(np.linalg.norm(Xs - X, axis=1)) > 1.0
    assert np.nanmedian(rpe) > 4.0


def test_swapping_only_the_observations_moves_every_point(rng):
    rig, X = _scene("hoverfly", 50, rng)
    uv = rig.project(X)
    Xs, _ = rig.triangulate(uv[[1, 0, 2, 3]])
    assert np.all(np.linalg.norm(Xs - X, axis=1) > 0.1)


def test_flipping_pixel_origin_breaks_reconstruction(rng):
    # If a caller used 1-based pixels or a bottom-left origin the answer must be wrong.
    rig, X = _scene("locust", 100, rng)
    uv = rig.project(X)
    X1, _ = rig.triangulate(uv + 1.0)  # MATLAB-style 1-based pixels
    assert np.median(np.linalg.norm(X1 - X, axis=1)) > 0.05  # 1 px ~ 0.1 mm here
    flipped = uv.copy()
    for k, cam in enumerate(rig):
        flipped[k, :, 1] = cam.height - 1 - uv[k, :, 1]
    Xf, rpe = rig.triangulate(flipped)
    assert np.nanmedian(rpe) > 4.0


def test_linear_only_is_close_but_worse_with_distortion(rng):
    rig, X = _scene("locust-distorted", 300, rng)
    uv = add_pixel_noise(rig.project(X), 0.3, rng)
    Xl, _ = rig.triangulate(uv, refine=False)
    Xn, _ = rig.triangulate(uv)
    assert np.median(np.linalg.norm(Xl - X, axis=1)) < 0.5
    assert np.mean(np.linalg.norm(Xn - X, axis=1)) <= np.mean(np.linalg.norm(Xl - X, axis=1))


@pytest.mark.parametrize("distorted", [False, True])
def test_epipolar_curve_passes_through_true_match(distorted, rng):
    rig = locust_rig(distortion=distorted)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(20, centre=centre, radius=radius * 0.6, rng=rng)
    uv = rig.project(X)
    for p in range(len(X)):
        for i in range(4):
            for j in range(4):
                if i == j:
                    continue
                d = rig.epipolar_distance(i, uv[i, p], j, uv[j, p])
                assert d < 1e-3, (i, j, d)  # measured: 1e-10 px pinhole, ~2e-5 px distorted
                curve = rig.epipolar_curve(i, uv[i, p], j)
                assert len(curve) > 10 and rig[j].in_image(curve).all()
    # A wrong point is far from the curve.
    assert rig.epipolar_distance(0, uv[0, 0], 1, uv[1, 0] + [0, 30]) > 5


def test_epipolar_curve_bends_under_distortion(rng):
    rig = locust_rig(distortion=True)
    curve = rig.epipolar_curve(0, [100.0, 100.0], 2, n_samples=400)
    a, b = curve[0], curve[-1]
    n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
    sag = np.abs((curve - a) @ n).max()
    assert sag > 0.5  # a straight line would give 0; measured ~ several px
    pin = locust_rig()
    line = pin.epipolar_curve(0, pin[0].undistort_pixels(np.array([100.0, 100.0])), 2)
    a, b = line[0], line[-1]
    n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
    assert np.abs((line - a) @ n).max() < 1e-6


def test_fundamental_matrix_constraint(rng):
    rig, X = _scene("hoverfly", 30, rng)
    uv = rig.project(X)
    F = rig.fundamental_matrix(0, 3)
    h0 = np.c_[uv[0], np.ones(30)]
    h3 = np.c_[uv[3], np.ones(30)]
    assert np.abs(np.einsum("ni,ij,nj->n", h3, F, h0)).max() < 1e-8


def test_bad_shapes_are_rejected():
    rig = locust_rig()
    with pytest.raises(InputError, match="n_cameras=4"):
        rig.triangulate(np.zeros((3, 5, 2)))
    with pytest.raises(InputError, match="n_cameras=4"):
        rig.triangulate(np.zeros((4, 5)))
    with pytest.raises(InputError, match=r"\(\.\.\., 3\)"):
        rig.project(np.zeros((5, 2)))
    with pytest.raises(InputError, match="unique"):
        CameraRig([rig[0], rig[0]])
    with pytest.raises(KeyError, match="cam9"):
        rig["cam9"]


def test_rig_access_by_name_and_index():
    rig = hoverfly_rig()
    assert rig["cam3"] is rig[2] and rig.index("cam3") == 2
    assert rig.names == ("cam1", "cam2", "cam3", "cam4") and len(rig) == 4
    assert rig.project(np.zeros((7, 3))).shape == (4, 7, 2)
    assert rig.project(np.zeros((2, 7, 3))).shape == (4, 2, 7, 2)
