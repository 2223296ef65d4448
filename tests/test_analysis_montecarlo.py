"""Monte Carlo error analysis (issue #14, part 1) against known image noise."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.montecarlo import (
    analytic_kinematics_sd,
    filtered_covariance,
    monte_carlo_kinematics,
    reprojections,
    rpe_error_regression,
)
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.wingdef import load_wing_definition
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.scene_render import body_occludes
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_positions

SIGMA = 0.3  # px per axis, the demo's click noise


@pytest.fixture(scope="module")
def data():
    scene, rig = WingScene(n_frames=40, start_phase=0.68), locust_rig()
    names, Xt = digitized_positions(scene)
    vis = np.stack(
        [
            c.in_image(c.project(Xt)) & ~body_occludes(scene.body, c.perspective_centre, Xt)
            for c in rig.cameras
        ]
    )
    wing = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
    return scene, rig, names, Xt, vis, wing


def test_regression_slope_matches_the_analytic_covariance(data):
    _, rig, _, Xt, vis, _ = data
    reg = rpe_error_regression(rig, Xt, vis, seed=1)
    # Tolerance 10% (the issue); measured 0.7% (mean error over mean RPE, the seed's figure 8,
    # for the digitized wing points with their real visibility).
    assert abs(reg.slope_mm_per_px / reg.analytic_slope_mm_per_px - 1) < 0.10
    assert np.all(np.diff(reg.mean_error_mm) > 0)  # more noise, more error
    assert reg.error_mm(0.3) == pytest.approx(0.3 * reg.slope_mm_per_px)


@pytest.mark.slow
def test_monte_carlo_sd_predicts_the_actual_error(data):
    scene, rig, names, Xt, vis, wing = data
    uv0 = reprojections(rig, Xt.reshape(-1, 3), vis.reshape(rig.n_cameras, -1))
    errs, cut, X0 = [], None, None
    for k in range(3):  # three noisy "recordings" of the same wing, 0.3 px clicks
        rng = np.random.default_rng([k, 14])
        Xn, _ = rig.triangulate(uv0 + rng.normal(0, SIGMA, uv0.shape))
        Xn = Xn.reshape(Xt.shape)
        r = analyze_points(names, Xn, wing, fps=scene.fps, cutoff="auto" if k == 0 else cut)
        if k == 0:
            cut, X0 = r.filtered.cutoff_hz, Xn
            clean = analyze_points(names, Xt, wing, fps=scene.fps, cutoff=cut)
        # The error the noise causes (the fit's own bias, ~0.09 deg, is the same in all).
        errs.append(wrap_deg(r.incidence - clean.incidence))
    actual = float(np.sqrt(np.mean(np.square(errs))))
    mc = monte_carlo_kinematics(
        rig,
        X0,
        vis,
        names,
        wing,
        fps=scene.fps,
        sigma_px=SIGMA,
        cutoff=cut,
        n_draws=8,
        seed=3,
        workers=2,
    )
    predicted = float(np.sqrt(np.mean(mc.incidence_sd**2)))
    # Tolerance 25% (the issue); measured 4.2% (0.0862 vs 0.0827 deg, 40 frames, 8 draws).
    assert abs(predicted / actual - 1) < 0.25, (predicted, actual)
    worst = mc.worst_sd()
    assert set(worst) == {"incidence_sd", "twist_sd", "camber_sd"} and worst["incidence_sd"] > 0
    # Reproducible: the same seed gives the same draws, in one process or two.
    again = monte_carlo_kinematics(
        rig,
        X0,
        vis,
        names,
        wing,
        fps=scene.fps,
        sigma_px=SIGMA,
        cutoff=cut,
        n_draws=8,
        seed=3,
        workers=1,
    )
    np.testing.assert_allclose(again.incidence_sd, mc.incidence_sd, rtol=1e-6, atol=1e-9)


def test_bad_monte_carlo_input(data):
    scene, rig, names, Xt, vis, wing = data
    with pytest.raises(InputError, match="at least 2 draws"):
        monte_carlo_kinematics(
            rig, Xt, vis, names, wing, fps=scene.fps, sigma_px=0.3, cutoff=150.0, n_draws=0
        )
    with pytest.raises(InputError, match="visibility must have shape"):
        monte_carlo_kinematics(
            rig, Xt, vis[:2], names, wing, fps=scene.fps, sigma_px=0.3, cutoff=150.0, n_draws=2
        )


def _recording(data, k=0):
    scene, rig, names, Xt, vis, wing = data
    uv0 = reprojections(rig, Xt.reshape(-1, 3), vis.reshape(rig.n_cameras, -1))
    rng = np.random.default_rng([k, 14])
    Xn, _ = rig.triangulate(uv0 + rng.normal(0, SIGMA, uv0.shape))
    return Xn.reshape(Xt.shape)


def test_analytic_sds_match_the_monte_carlo(data):
    """The points' covariance (CameraRig.reconstruct) through the filter and the surfaces'
    Jacobian gives the Monte Carlo's SDs on the synthetic wing (0.3 px, 40 frames)."""
    scene, rig, names, Xt, vis, wing = data
    X0 = _recording(data)
    cut = analyze_points(names, X0, wing, fps=scene.fps).filtered.cutoff_hz
    an = analytic_kinematics_sd(
        rig, X0, vis, names, wing, fps=scene.fps, sigma_px=SIGMA, cutoff=cut
    )
    mc = monte_carlo_kinematics(
        rig,
        X0,
        vis,
        names,
        wing,
        fps=scene.fps,
        sigma_px=SIGMA,
        cutoff=cut,
        n_draws=30,
        seed=5,
        workers=1,
    )
    ratios = {}
    for key in ("incidence_sd", "twist_sd", "camber_sd"):
        a, m = an[key], getattr(mc, key)
        ok = np.isfinite(a) & np.isfinite(m)
        if key == "twist_sd":
            ok[:, 0] = False  # zero by definition at the first station
        ratios[key] = float(np.sqrt(np.mean(a[ok] ** 2) / np.mean(m[ok] ** 2)))
    # 30 draws estimate an SD to ~13% per value, ~5% in the RMS over 40 frames x 9 stations.
    # Tolerance 15%; measured ratios 0.994 (incidence), 0.970 (twist), 1.007 (camber; the draws
    # read it at the data's extreme, issue 23).
    for key, r in ratios.items():
        assert abs(r - 1) < 0.15, (key, ratios)
    # the filter shrinks the points' covariance (cut-offs ~40-110 Hz at 1,000 fps)
    cov_f = an["filtered_cov"]
    assert np.nanmedian(np.trace(cov_f, axis1=-2, axis2=-1)) > 0


def test_filtered_covariance_is_the_filters_own():
    """Propagating a covariance through the filter = the spread of filtered white noise."""
    F = 300
    rng = np.random.default_rng(1)
    cov = np.broadcast_to(np.diag([1.0, 4.0, 0.25]), (F, 1, 3, 3)).copy()
    raw = np.zeros((F, 1, 3))
    cut = np.array([[50.0, 80.0, 50.0]])
    got = filtered_covariance(cov, raw, cut, 1000.0)
    noise = rng.normal(size=(400, F, 1, 3)) * np.sqrt([1.0, 4.0, 0.25])
    from wingdigitizer.analysis.filtering import filter_trajectories

    filt = np.stack([filter_trajectories(n, 1000.0, cutoff=cut).X for n in noise])
    emp = filt.var(0)  # (F, 1, 3)
    diag = np.diagonal(got, axis1=-2, axis2=-1)
    # 400 samples: variance to ~7% per frame, ~1% over frames: measured ratios 0.989-1.007;
    # at the run's first 5 frames (where filtfilt's odd padding raises the variance up to
    # 10-fold over the interior's) 1.004-1.034.
    assert np.allclose(emp.mean(0), diag.mean(0), rtol=0.05)
    assert np.allclose(emp[:5].mean(0), diag[:5].mean(0), rtol=0.15)


@pytest.mark.slow
def test_monte_carlo_with_the_template(data):
    """With a template every draw fits the template (warm-started from the data's fit)."""
    from wingdigitizer.analysis.template import example_template_path, load_template

    scene, rig, names, Xt, vis, wing = data
    X0 = _recording(data)[:12]
    v0 = vis[:, :12]
    t = load_template(example_template_path("locust_hindwing"))
    r = analyze_points(names, X0, wing, fps=scene.fps, cutoff=150.0, template=t)
    kw = dict(
        fps=scene.fps, sigma_px=SIGMA, cutoff=r.filtered.cutoff_hz, n_draws=4, seed=2, workers=1
    )
    mt = monte_carlo_kinematics(
        rig, X0, v0, names, wing, template=t, template_start=r.template_fit.ctrl, **kw
    )
    spline_cut = r.filtered.cutoff_hz[: len(wing.all_points)]  # the wing's points come first
    ms = monte_carlo_kinematics(rig, X0, v0, names, wing, **{**kw, "cutoff": spline_cut})
    assert np.isfinite(mt.incidence_sd[:, 1:]).all() and (mt.incidence_sd > 0).any()
    # the same order as the spline draws' (measured ratio of RMS 0.81), not the same numbers
    ratio = np.sqrt(np.nanmean(mt.incidence_sd**2) / np.nanmean(ms.incidence_sd**2))
    assert 0.3 < ratio < 3.0 and not np.allclose(mt.incidence_sd, ms.incidence_sd)


def test_filtered_covariance_of_a_long_run_in_windows(monkeypatch):
    """Runs longer than the whole-matrix limit go in overlapping windows, exactly."""
    import wingdigitizer.analysis.montecarlo as mcm

    F = 1200
    rng = np.random.default_rng(7)
    A = rng.normal(size=(F, 2, 3, 3))
    cov = A @ A.transpose(0, 1, 3, 2) + np.eye(3)
    raw = np.zeros((F, 2, 3))
    raw[500:502, 1] = np.nan  # a short gap, filled
    cut = np.array([[40.0, 60.0, np.nan], [100.0, 100.0, 100.0]])  # one axis unfiltered
    whole = filtered_covariance(cov, raw, cut, 974.0)
    monkeypatch.setattr(mcm, "_MAX_OPERATOR", 300)
    windows = filtered_covariance(cov, raw, cut, 974.0)
    np.testing.assert_array_equal(np.isnan(windows), np.isnan(whole))
    # measured 4e-16 relative (the impulse response's truncation is 1e-9)
    np.testing.assert_allclose(windows, whole, rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(whole)))


def test_filter_noise_share_is_the_filter_error_estimates_noise():
    """`systematic_errors` puts back sum_k=1..3 (1 - H)^k of the filtered points; of white
    noise it carries q times the variance the filter passes (`filter_noise_share`), here
    checked against the filter's own matrices (interior frames of a 400-frame run)."""
    from scipy import signal

    from wingdigitizer.analysis.filtering import butterworth_coefficients
    from wingdigitizer.analysis.montecarlo import filter_noise_share

    n, fps = 400, 974.0
    for fc, conv in ((40.0, "matlab"), (120.0, "matlab"), (120.0, "two-pass")):
        b, a = butterworth_coefficients(fc, fps, conv)
        H = signal.filtfilt(b, a, np.eye(n), axis=0)
        R = np.eye(n) - H
        G = (R + R @ R + R @ R @ R) @ H
        t = slice(60, 340)
        q = (G[t] ** 2).sum(1).mean() / (H[t] ** 2).sum(1).mean()
        # measured 0.1198/0.1199, 0.1045/0.1045, 0.1000/0.1000 (frequency vs matrix)
        assert abs(filter_noise_share([[fc, np.nan, fc]], fps, conv) - q) < 0.003 * q, (fc, conv)
    assert filter_noise_share([[np.nan]], fps) == 0.0
