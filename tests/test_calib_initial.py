"""Initial estimates: homographies, Zhang's principal distance, poses, the labelling
ambiguity resolved by multi-view consistency, DLT resection."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.initial import (
    apply_symmetry_uv,
    control_dlt_camera,
    grid_symmetries,
    homography,
    initialize_rig,
    pose_from_homography,
    principal_distance_from_homographies,
)
from wingdigitizer.calibration.labelling import symmetry_permutation, valid_symmetries
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rotation import rodrigues_to_matrix
from wingdigitizer.synthetic import hoverfly_rig, locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def _angle_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)))


def test_homography_and_pose_are_exact_on_noise_free_points():
    rng = np.random.default_rng(1)
    rig = locust_rig()
    cam = rig[1]
    poses = random_grid_poses(rig, 10, 10, 4.0, 3, rng=rng)
    obs = grid_observations(rig, 10, 10, 4.0, poses, sigma=0.0, rng=rng)
    for i, pose in enumerate(poses):
        H = homography(obs.points[:, :2], obs.uv[1, i])
        p = np.column_stack([obs.points[:, :2], np.ones(100)]) @ H.T
        assert np.abs(p[:, :2] / p[:, 2:] - obs.uv[1, i]).max() < 1e-8  # measured 1e-10 px
        R, t = pose_from_homography(H, cam.principal_distance, cam.principal_point)
        Rg = rodrigues_to_matrix(pose[:3])
        assert _angle_deg(R, cam.R @ Rg) < 1e-4  # arccos near 1: measured 2e-6 deg
        assert np.allclose(t, cam.R @ (pose[3:] - cam.perspective_centre), atol=1e-7)


def test_homography_of_collinear_points_is_none():
    x = np.linspace(0, 10, 8)
    src = np.stack([x, 2 * x], 1)
    assert homography(src, src + 1) is None


def test_zhang_principal_distance():
    rng = np.random.default_rng(2)
    rig = hoverfly_rig()
    poses = random_grid_poses(rig, 18, 18, 1.5, 8, rng=rng)
    for sigma, tol in ((0.0, 1e-6), (0.1, 0.01)):
        obs = grid_observations(rig, 18, 18, 1.5, poses, sigma=sigma, rng=rng)
        for k, cam in enumerate(rig):
            Hs = np.stack([homography(obs.points[:, :2], obs.uv[k, i]) for i in range(8)])
            c, per_image = principal_distance_from_homographies(
                Hs, cam.principal_point, cam.image_size
            )
            # Exact data: exact (measured 1e-9 relative). 0.1 px noise: measured <= 0.4%.
            assert abs(c / cam.principal_distance - 1) < tol
            assert per_image.shape == (8,)


def test_fronto_parallel_grids_cannot_give_the_principal_distance():
    rig = locust_rig()
    cam = rig[0]
    # A grid exactly parallel to the sensor: H = K [r1 r2 t] with r1, r2 in the image plane.
    R = cam.R
    Hs = []
    for spin in (0.0, 0.3, 1.0):
        Rs = rodrigues_to_matrix([0, 0, spin])
        Hs.append(cam.K @ np.column_stack([Rs[:, 0], Rs[:, 1], [1.0, -2.0, 300.0]]))
    del R
    with pytest.raises(InputError, match="parallel to the sensor"):
        principal_distance_from_homographies(
            np.stack(Hs), cam.principal_point, cam.image_size, name="cam1"
        )


def test_our_symmetries_are_the_labelling_modules():
    """The same 8 (or 4) label maps as wingdigitizer.calibration.labelling, in another order."""
    for rows, cols in ((5, 5), (4, 6)):
        ours = {tuple(p) for p in grid_symmetries(rows, cols)}
        theirs = {tuple(symmetry_permutation(k, rows, cols)) for k in valid_symmetries(rows, cols)}
        assert ours == theirs and len(ours) == (8 if rows == cols else 4)


@pytest.mark.parametrize("rig_fn", [locust_rig, hoverfly_rig])
def test_labelling_ambiguity_is_resolved_by_the_rig(rig_fn):
    """Every image relabelled by a random symmetry (as each camera's canonical labelling does);
    afterwards all cameras of an instant name the dots alike."""
    rng = np.random.default_rng(3)
    rig = rig_fn(distortion=True)
    rows = 12
    poses = random_grid_poses(rig, rows, rows, 2.0, 10, rng=rng)
    obs = grid_observations(rig, rows, rows, 2.0, poses, sigma=0.1, rng=rng)
    perms = grid_symmetries(rows, rows)
    sym = rng.integers(0, 8, size=(4, 10))
    uv = np.stack(
        [
            np.stack([apply_symmetry_uv(obs.uv[k, i], perms[sym[k, i]]) for i in range(10)])
            for k in range(4)
        ]
    )
    init = initialize_rig(obs.with_uv(uv))
    assert not init.dropped
    out = init.observations.uv
    for i in range(10):
        # Camera 1's labelling is kept; the others now match it.
        assert np.array_equal(out[0, i], uv[0, i], equal_nan=True)
        for k in range(1, 4):
            # The true labels of instant i are camera 1's relabelled: compare with the truth.
            p = perms[sym[0, i]]
            assert np.abs(out[k, i] - apply_symmetry_uv(obs.uv[k, i], p)).max() < 1e-9
    # Initial cameras (camera-1 frame) within a few degrees / percent of the truth.
    R1, C1 = rig[0].R, rig[0].perspective_centre
    for k in range(1, 4):
        Rt = rig[k].R @ R1.T
        Ct = R1 @ (rig[k].perspective_centre - C1)
        assert _angle_deg(init.cameras[k].R, Rt) < 2.0  # measured 0.3 deg (distorted lenses)
        assert np.linalg.norm(init.cameras[k].perspective_centre - Ct) < 0.05 * np.linalg.norm(Ct)
        assert abs(init.cameras[k].principal_distance / rig[k].principal_distance - 1) < 0.02


def test_an_image_that_fits_no_symmetry_is_dropped():
    rng = np.random.default_rng(4)
    rig = locust_rig()
    poses = random_grid_poses(rig, 10, 10, 3.0, 6, rng=rng)
    obs = grid_observations(rig, 10, 10, 3.0, poses, sigma=0.05, rng=rng)
    uv = obs.uv.copy()
    uv[2, 3] = obs.uv[2, 4]  # camera 3's image of instant 4 filed under instant 3
    init = initialize_rig(obs.with_uv(uv))
    assert [(k, i) for k, i, _ in init.dropped] == [(2, 3)]
    assert "inconsistent" in init.dropped[0][2]
    assert np.isnan(init.observations.uv[2, 3]).all() and init.symmetry[2, 3] == -1
    # Points that carry their ids (no labelling to resolve: ChArUco, caliscope) keep the
    # view for the adjustment, whose lens model and rejection judge it, but the starting
    # pose of instant 3 is the other cameras' alone (as without the misfiled view).
    kept = initialize_rig(obs.with_uv(uv), resolve_symmetry=False)
    assert not kept.dropped and kept.symmetry[2, 3] == 0
    assert np.array_equal(kept.observations.uv[2, 3], uv[2, 3])
    without = uv.copy()
    without[2, 3] = np.nan
    ref = initialize_rig(obs.with_uv(without), resolve_symmetry=False)
    assert np.allclose(kept.poses[3], ref.poses[3])  # measured equal


def test_a_camera_sharing_no_instant_is_input_error():
    rng = np.random.default_rng(5)
    rig = locust_rig()
    poses = random_grid_poses(rig, 8, 8, 3.0, 6, rng=rng)
    obs = grid_observations(rig, 8, 8, 3.0, poses, sigma=0.05, rng=rng)
    uv = obs.uv.copy()
    uv[3, :3] = np.nan
    uv[:3, 3:] = np.nan
    with pytest.raises(InputError, match="cam4.*shares no usable instant"):
        initialize_rig(obs.with_uv(uv))


def test_dlt_camera_from_a_3d_control_object():
    rng = np.random.default_rng(6)
    rig = locust_rig()
    X = rng.uniform(-20, 20, size=(30, 3)) + [0, -30, 0]
    for cam in rig:
        uv = cam.project(X) + rng.normal(scale=0.05, size=(30, 2))
        est = control_dlt_camera(X, uv, cam.name, cam.image_size)
        # The DLT is not the least-squares optimum: measured c within 0.3%, centre within 2 mm.
        assert abs(est.principal_distance / cam.principal_distance - 1) < 0.02
        assert np.linalg.norm(est.perspective_centre - cam.perspective_centre) < 10.0
        assert _angle_deg(est.R, cam.R) < 1.0
    with pytest.raises(InputError, match="at least 6"):
        control_dlt_camera(
            X[:5] + [[0, 0, 1]] * 5 * np.arange(5)[:, None],
            rig[0].project(X[:5]),
            "cam1",
            (1024, 1024),
        )
