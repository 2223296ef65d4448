"""The Schur-complement solver of the bundle adjustment against dense linear algebra."""

from __future__ import annotations

import numpy as np

from wingdigitizer.calibration.bundle import BundleProblem
from wingdigitizer.geometry.rotation import rodrigues_jacobian, rodrigues_jacobians
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def test_vectorized_rodrigues_matches_the_scalar_one():
    r = np.random.default_rng(0).normal(size=(40, 3))
    r[0] = 0.0
    r[1] *= 1e-10  # below the series threshold
    r[2] *= 1e-6
    r[3] = [np.pi - 1e-9, 0, 0]
    R, dR = rodrigues_jacobians(r)
    for i in range(len(r)):
        a, b = rodrigues_jacobian(r[i])
        assert np.allclose(R[i], a, atol=1e-14) and np.allclose(dR[i], b, atol=1e-12)


def test_schur_solves_equal_dense_solves():
    rng = np.random.default_rng(3)
    rig = locust_rig(distortion=True)
    poses = random_grid_poses(rig, 6, 6, 2.0, 5, rng=rng)
    obs = grid_observations(rig, 6, 6, 2.0, poses, sigma=0.05, rng=rng)
    free = np.ones((4, 14), bool)
    free[0, 3:9] = False
    problem = BundleProblem(obs.uv, obs.points, list(rig), camera_free=free)
    x = problem.pack(list(rig), poses)
    N0 = problem.evaluate(x).normal
    # Compared in Marquardt's scaled variables, as the solver uses them (unscaled, c in px
    # against k3 makes the dense reference itself lose 8 digits).
    N = N0.scaled(1.0 / np.sqrt(N0.diag()))
    A = N.dense()
    assert A.shape == (problem.n_free, problem.n_free)
    assert np.allclose(N0.dense()[:10, :10], problem.evaluate(x).A[:10, :10])
    # Both solutions carry rounding of about cond(A) eps (cond 3e10 here: 4 brown cameras,
    # 5 views of a 6 x 6 grid); measured differences 5e-7 of the largest value.
    tol = np.linalg.cond(A) * 1e-15
    for mu in (0.0, 1e-3):
        f = N.factor(mu)
        d = N.solve(f, N.gc, N.gp)
        ref = np.linalg.solve(A + mu * np.eye(len(A)), N.g)
        assert np.abs(d - ref).max() < tol * np.abs(ref).max()
    f = N.factor(0.0)
    Ainv = np.linalg.inv(A)
    assert np.abs(N.inverse(f) - Ainv).max() < tol * np.abs(Ainv).max()
    assert np.abs(N.inverse_diagonal(f) - np.diag(Ainv)).max() < tol * np.abs(Ainv).max()
