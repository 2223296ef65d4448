"""Monte Carlo error analysis (issue #14, part 1) against known image noise."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.montecarlo import (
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
    vis = np.stack([c.in_image(c.project(Xt)) & ~body_occludes(scene.body, c.perspective_centre, Xt)
                    for c in rig.cameras])  # fmt: skip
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
    mc = monte_carlo_kinematics(rig, X0, vis, names, wing, fps=scene.fps, sigma_px=SIGMA,
                                cutoff=cut, n_draws=8, seed=3, workers=2)  # fmt: skip
    predicted = float(np.sqrt(np.mean(mc.incidence_sd**2)))
    # Tolerance 25% (the issue); measured 4.2% (0.0862 vs 0.0827 deg, 40 frames, 8 draws).
    assert abs(predicted / actual - 1) < 0.25, (predicted, actual)
    worst = mc.worst_sd()
    assert set(worst) == {"incidence_sd", "twist_sd", "camber_sd"} and worst["incidence_sd"] > 0
    # Reproducible: the same seed gives the same draws, in one process or two.
    again = monte_carlo_kinematics(rig, X0, vis, names, wing, fps=scene.fps, sigma_px=SIGMA,
                                   cutoff=cut, n_draws=8, seed=3, workers=1)  # fmt: skip
    np.testing.assert_allclose(again.incidence_sd, mc.incidence_sd, rtol=1e-6, atol=1e-9)


def test_bad_monte_carlo_input(data):
    scene, rig, names, Xt, vis, wing = data
    with pytest.raises(InputError, match="at least 2 draws"):
        monte_carlo_kinematics(rig, Xt, vis, names, wing, fps=scene.fps, sigma_px=0.3,
                               cutoff=150.0, n_draws=0)  # fmt: skip
    with pytest.raises(InputError, match="visibility must have shape"):
        monte_carlo_kinematics(rig, Xt, vis[:2], names, wing, fps=scene.fps, sigma_px=0.3,
                               cutoff=150.0, n_draws=2)  # fmt: skip
