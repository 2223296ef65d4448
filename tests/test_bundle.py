"""The bundle adjustment: analytic Jacobian, normal equations, convergence to the optimum,
standard errors, robust losses, callbacks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from wingdigitizer.calibration.bundle import (
    LOSSES,
    BundleProblem,
    bundle_adjust,
    loss_weights,
)
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.geometry.camera import N_PARAMS, PARAM_NAMES
from wingdigitizer.synthetic import hoverfly_rig, locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def _small(rng, *, distortion=True, n_inst=4, rows=5, sigma=0.1, rig=None, pitch=8.0):
    rig = rig or locust_rig(distortion=distortion)
    poses = random_grid_poses(rig, rows, rows, pitch, n_inst, rng=rng)
    obs = grid_observations(rig, rows, rows, pitch, poses, sigma=sigma, rng=rng)
    return rig, poses, obs


def _free(n, model="brown"):
    free = np.ones((n, N_PARAMS), bool)
    if model == "none":
        free[:, 1:3] = False
        free[:, 9:] = False
    free[0, 3:9] = False
    return free


def _fd_jacobian(problem, x):
    def f(x):
        return problem.predicted(x)[problem.valid].reshape(-1)

    cols = []
    names = problem.full_names
    for idx in problem.free_index:
        # Pixels are linear in the distortion coefficients: a large step is exact there.
        is_dist = names[idx].split(".")[-1] in ("k1", "k2", "k3", "p1", "p2")
        h = 1e-2 if is_dist else 1e-6 * max(1.0, abs(x[idx]))
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        cols.append((f(xp) - f(xm)) / (2 * h))
    return np.stack(cols, 1)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(11)
    rig, poses, obs = _small(rng)
    problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=np.ones((4, N_PARAMS), bool))
    x = problem.pack(list(rig), poses)
    J = problem.jacobian(x)
    Jn = _fd_jacobian(problem, x)
    assert J.shape == Jn.shape == (problem.n_residuals, 4 * N_PARAMS + 6 * 4)
    scale = np.abs(Jn).max(0)
    err = np.abs(J - Jn).max(0) / scale
    # Central differences at h ~ 1e-6 relative: truncation + rounding ~1e-7 relative.
    # Measured: 1.1e-7 worst (a rotation column).
    assert err.max() < 1e-5, problem.free_names[int(np.argmax(err))]


def test_jacobian_of_a_non_planar_target_matches_finite_differences():
    # The pose block's chain rule must also hold for points off the z = 0 plane.
    rng = np.random.default_rng(12)
    rig = hoverfly_rig(distortion=True)
    pts = rng.uniform(-10, 10, size=(20, 3))
    uv = rig.project(pts)[:, None]
    problem = BundleProblem(uv, pts, list(rig), camera_free=np.ones((4, N_PARAMS), bool))
    pose = np.array([[0.1, -0.2, 0.3, 1.0, -2.0, 0.5]])
    x = problem.pack(list(rig), pose)
    err = np.abs(problem.jacobian(x) - _fd_jacobian(problem, x)).max(0)
    assert (err / np.abs(_fd_jacobian(problem, x)).max(0)).max() < 1e-5  # measured 6e-8


@pytest.mark.parametrize("loss", LOSSES)
def test_normal_equations_equal_dense_jacobian_products(loss):
    rng = np.random.default_rng(13)
    rig, poses, obs = _small(rng, n_inst=5)
    uv = obs.uv.copy()
    uv[1, 2, :7] = np.nan  # missing points
    uv[2, 4] = np.nan  # a camera that missed an instant
    uv[0, 1, 3] += 3.0  # a gross error, so that robust weights differ from 1
    valid = np.isfinite(uv[..., 0])
    valid[3, 0, 5:9] = False  # observations switched off (as by outlier rejection)
    problem = BundleProblem(uv, obs.points, list(rig), camera_free=_free(4), valid=valid)
    x = problem.pack(list(rig), poses) + 1e-4 * rng.normal(size=4 * N_PARAMS + 30)
    ev = problem.evaluate(x, loss=loss, loss_scale=0.5)
    J = problem.jacobian(x)
    r = ev.residuals[problem.valid].reshape(-1)
    s = (ev.residuals[problem.valid] ** 2).sum(-1)
    _, w = loss_weights(s, loss, 0.5)
    w2 = np.repeat(w, 2)
    A = J.T @ (w2[:, None] * J)
    g = J.T @ (w2 * r)
    assert np.allclose(ev.A, A, rtol=1e-10, atol=1e-9 * np.abs(A).max())
    assert np.allclose(ev.g, g, rtol=1e-10, atol=1e-9 * np.abs(g).max())


@pytest.mark.parametrize("loss", ["huber", "soft_l1", "cauchy"])
def test_loss_weight_is_the_derivative_of_the_loss(loss):
    s = np.linspace(0.01, 30.0, 200)
    rho, w = loss_weights(s, loss, 2.0)
    h = 1e-6
    drho = (loss_weights(s + h, loss, 2.0)[0] - loss_weights(s - h, loss, 2.0)[0]) / (2 * h)
    assert np.allclose(w, drho, atol=1e-6)
    small = loss_weights(np.array([1e-6]), loss, 2.0)[0]
    assert np.isclose(small[0], 1e-6, rtol=1e-5)  # all losses are s for s << scale^2


def test_unknown_loss_is_input_error():
    with pytest.raises(InputError, match="unknown loss"):
        loss_weights(np.ones(3), "tukey", 1.0)


def _solve(rng, sigma=0.1, **kw):
    # Well posed (a 10 x 10 grid filling the hoverfly cameras' views in 8 poses): LM needs
    # ~12 iterations. A 6 x 6 grid in 6 poses with the full Brown model is "sloppy" (k2, k3
    # barely determined): MINPACK's LM and ours both need ~130 iterations there.
    rig, poses, obs = _small(
        rng, sigma=sigma, n_inst=8, rows=10, pitch=2.5, rig=hoverfly_rig(distortion=True)
    )
    problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=_free(4))
    return rig, poses, problem, bundle_adjust(problem, list(rig), poses, **kw)


def test_lm_solution_is_the_least_squares_optimum():
    """Same optimum as scipy's MINPACK LM with our Jacobian, and a further Gauss-Newton step
    from it moves no parameter by a thousandth of its standard error."""
    rng = np.random.default_rng(14)
    rig, poses, problem, res = _solve(rng)
    assert res.converged and res.max_step_sigma < 1e-3
    x0 = problem.pack(list(rig), poses)
    fi = problem.free_index

    def fun(z):
        x = x0.copy()
        x[fi] = z
        return (problem.obs - problem.predicted(x))[problem.valid].reshape(-1)

    def jac(z):
        x = x0.copy()
        x[fi] = z
        return -problem.jacobian(x)

    ref = least_squares(fun, x0[fi], jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    diff = np.abs(res.estimates - ref.x) / res.std_errors
    # Both at the optimum: differences are numerical. Measured 2e-4 standard errors.
    assert diff.max() < 1e-2
    assert abs(res.cost - 0.5 * np.sum(ref.fun**2)) <= 1e-9 * res.cost


def test_lm_recovers_from_a_perturbed_start_and_reports_its_iterations():
    rng = np.random.default_rng(15)
    rig, poses, problem, res = _solve(rng)
    msgs = []
    kick = np.r_[20.0, 3.0, -3.0, 0.01, -0.01, 0.01, 1.0, -1.0, 2.0, 0.02, 0, 0, 1e-4, -1e-4]
    # Camera 1's pose is held fixed (it defines the frame): kick only its free parameters.
    cams = [
        c.with_params(c.params + kick * (problem.camera_free[k] | (k > 0)))
        for k, c in enumerate(rig)
    ]
    start = poses + np.r_[0.01, -0.02, 0.01, 0.5, -0.5, 1.0]
    res2 = bundle_adjust(problem, cams, start, progress=lambda f, m: msgs.append((f, m)))
    assert res2.converged
    # The same optimum: measured 3e-4 standard errors apart.
    assert (np.abs(res2.estimates - res.estimates) / res.std_errors).max() < 1e-2
    assert res2.n_iterations < 30  # measured 9
    assert any("iteration" in m for _, m in msgs) and msgs[-1][0] == 1.0
    assert list(res2.history) == sorted(res2.history, reverse=True)


def test_low_cost_tolerance_is_not_convergence():
    """The issue's trap: the RPE stops changing long before the parameters do. Our test is on
    the parameters, so stopping early is reported as not converged."""
    rng = np.random.default_rng(16)
    rig, poses, problem, res = _solve(rng)
    cams = [c.with_params(c.params + np.r_[30.0, np.zeros(13)]) for c in rig]
    early = bundle_adjust(problem, cams, poses, max_iterations=2)
    assert not early.converged and "iteration limit" in early.reason
    assert early.max_step_sigma > 1e-3


def test_standard_errors_predict_the_scatter_of_repeated_calibrations():
    rng = np.random.default_rng(17)
    rig = locust_rig()
    poses = random_grid_poses(rig, 6, 6, 8.0, 5, rng=rng)
    errs, ses = [], []
    for _ in range(40):
        obs = grid_observations(rig, 6, 6, 8.0, poses, sigma=0.2, rng=rng)
        problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=_free(4, "none"))
        res = bundle_adjust(problem, list(rig), poses)
        errs.append(
            [res.cameras[k].principal_distance - rig[k].principal_distance for k in range(4)]
        )
        ses.append([res.std_error(f"cam{k + 1}.c") for k in range(4)])
    ratio = np.std(errs, axis=0) / np.mean(ses, axis=0)
    # 40 samples: the sample std scatters by ~11%; measured ratios 0.86-1.07.
    assert np.all((ratio > 0.7) & (ratio < 1.35)), ratio
    assert abs(np.mean(errs)) < 3 * np.mean(ses) / np.sqrt(40 * 4) * 2


def test_robust_loss_resists_gross_errors():
    rng = np.random.default_rng(18)
    rig, poses, obs = _small(rng, n_inst=6, rows=6, sigma=0.1)
    clean = BundleProblem(obs.uv, obs.points, list(rig), camera_free=_free(4, "none"))
    ref = bundle_adjust(clean, list(rig), poses)
    uv = obs.uv.copy()
    bad = rng.random(uv.shape[:3]) < 0.03
    uv[bad] += rng.normal(scale=20.0, size=(bad.sum(), 2))
    dirty = BundleProblem(uv, obs.points, list(rig), camera_free=_free(4, "none"))
    lin = bundle_adjust(dirty, list(rig), poses)
    rob = bundle_adjust(dirty, list(rig), poses, loss="cauchy", loss_scale=0.3)
    d_lin = np.abs(lin.estimates - ref.estimates) / ref.std_errors
    d_rob = np.abs(rob.estimates - ref.estimates) / ref.std_errors
    # Measured: linear 31 standard errors off, Cauchy 1.1.
    assert d_lin.max() > 10 and d_rob.max() < 3


def test_cancel_stops_the_adjustment():
    rng = np.random.default_rng(19)
    rig, poses, obs = _small(rng)
    problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=_free(4))
    with pytest.raises(Cancelled):
        bundle_adjust(problem, list(rig), poses, cancel=lambda: True)


def test_points_behind_a_camera_at_the_start_are_input_error():
    rng = np.random.default_rng(20)
    rig, poses, obs = _small(rng, distortion=False)
    problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=_free(4, "none"))
    far = poses.copy()
    far[:, 3:] = rig[0].perspective_centre - 50 * rig[0].optical_axis  # behind camera 1
    with pytest.raises(InputError, match="behind a camera"):
        bundle_adjust(problem, list(rig), far)


def test_unobserved_free_parameter_is_input_error():
    rng = np.random.default_rng(21)
    rig, poses, obs = _small(rng, distortion=False)
    uv = obs.uv.copy()
    uv[2] = np.nan  # camera 3 saw nothing
    problem = BundleProblem(uv, obs.points, list(rig), camera_free=_free(4, "none"))
    with pytest.raises(InputError, match="do not affect any observation"):
        bundle_adjust(problem, list(rig), poses)


def test_result_names_and_camera_standard_errors():
    rng = np.random.default_rng(22)
    rig, poses, problem, res = _solve(rng)
    assert res.free_names[0] == "cam1.c"
    assert "cam1.rx" not in res.free_names and "cam2.rx" in res.free_names
    se = res.camera_std_errors(0)
    assert np.isnan(se[PARAM_NAMES.index("X0")]) and se[0] > 0
    assert res.rpe.shape == problem.valid.shape
    with pytest.raises(AttributeError):
        res.sigma0 = 1.0  # frozen
