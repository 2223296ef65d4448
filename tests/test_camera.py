"""The camera model: projection, Jacobians, undistortion and conventions."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer import Camera, InputError
from wingdigitizer.geometry.camera import N_PARAMS
from wingdigitizer.geometry.rotation import (
    matrix_to_rodrigues,
    rodrigues_jacobian,
    rodrigues_to_matrix,
)
from wingdigitizer.synthetic import DEFAULT_DISTORTION, hoverfly_rig, locust_rig


def _points_in_front(cam: Camera, n: int, rng) -> np.ndarray:
    uv = rng.uniform([0, 0], cam.image_size, size=(n, 2))
    d = cam.rays(uv)
    depth = rng.uniform(150, 400, n)
    return cam.perspective_centre + d * depth[:, None]


@pytest.mark.parametrize(
    "r",
    [
        [0, 0, 0],
        [1e-9, -2e-9, 1e-9],
        [0.3, -0.2, 0.5],
        [np.pi - 1e-6, 0, 0],
        [2.0, 1.0, -1.5],
        [0, 0, np.pi],
    ],
)
def test_rodrigues_round_trip(r):
    R = rodrigues_to_matrix(r)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(rodrigues_to_matrix(matrix_to_rodrigues(R)), R, atol=1e-9)


@pytest.mark.parametrize("r", [[0, 0, 0], [0.3, -0.2, 0.5], [2.0, 1.0, -1.5], [1e-10, 0, 0]])
def test_rodrigues_jacobian_matches_finite_differences(r):
    r = np.asarray(r, float)
    _, dR = rodrigues_jacobian(r)
    eps = 1e-7
    for i in range(3):
        e = np.eye(3)[i] * eps
        num = (rodrigues_to_matrix(r + e) - rodrigues_to_matrix(r - e)) / (2 * eps)
        assert np.allclose(dR[i], num, atol=1e-7), i


def test_rotation_direction_convention():
    # A positive rotation of the camera frame about z by +90 deg: the object x axis is
    # seen along camera -y. Changing the sign of the rotation must change the answer.
    R = rodrigues_to_matrix([0, 0, np.pi / 2])
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert np.allclose(rodrigues_to_matrix([0, 0, -np.pi / 2]) @ [1, 0, 0], [0, -1, 0], atol=1e-15)


def test_pixel_convention_principal_point_is_image_centre():
    cam = Camera("c", (1024, 512), 3000.0, [0, 0, 0], [0, 0, 0])
    assert np.allclose(cam.principal_point, [511.5, 255.5])
    # A point on the optical axis lands on the image centre (centre of the 4 middle pixels).
    assert np.allclose(cam.project([0, 0, 100.0]), [511.5, 255.5])
    # x right, y down: +x of the camera frame goes right, +y goes down the image.
    u, v = cam.project([1.0, 2.0, 100.0])
    assert u > 511.5 and v > 255.5
    assert cam.in_image(np.array([-0.5, -0.5])) and not cam.in_image(np.array([-0.51, 0]))


def test_paper_collinearity_equations_agree():
    # Eqs 2.1-2.2 with R' = diag(1,-1,-1) R give x_a, y_a with y up; u = u0 + x_a, v = v0 - y_a.
    rng = np.random.default_rng(3)
    cam = locust_rig()[1]
    X = _points_in_front(cam, 50, rng)
    Rp = np.diag([1.0, -1.0, -1.0]) @ cam.R
    d = cam.perspective_centre - X
    num = d @ Rp.T
    xa = -cam.principal_distance * num[:, 0] / num[:, 2]
    ya = -cam.principal_distance * num[:, 1] / num[:, 2]
    u0, v0 = cam.principal_point
    assert np.allclose(cam.project(X), np.stack([u0 + xa, v0 - ya], 1), atol=1e-9)


def test_points_behind_camera_are_nan():
    cam = Camera("c", (100, 100), 100.0, [0, 0, 0], [0, 0, 0])
    assert np.all(np.isnan(cam.project([0, 0, -10.0])))


@pytest.mark.parametrize("distorted", [False, True])
def test_jacobians_match_finite_differences(distorted):
    rng = np.random.default_rng(7)
    cam = hoverfly_rig(distortion=distorted)[2]
    X = _points_in_front(cam, 40, rng)
    uv, dX, dP = cam.project_with_jacobians(X)
    assert np.allclose(uv, cam.project(X))
    uv2, dX2 = cam.project_with_point_jacobian(X)
    assert np.allclose(uv2, uv) and np.allclose(dX2, dX)
    eps = 1e-5
    num = np.stack(
        [(cam.project(X + eps * e) - cam.project(X - eps * e)) / (2 * eps) for e in np.eye(3)], -1
    )
    # Central differences: truncation ~ eps^2 * d3f; measured 1e-7 px/mm of ~13 px/mm.
    assert np.allclose(dX, num, rtol=1e-6, atol=1e-6)
    p = cam.params
    steps = np.array(
        [1e-3, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7, 1e-5, 1e-5, 1e-5, 1e-6, 1e-6, 1e-6, 1e-7, 1e-7]
    )
    for i in range(N_PARAMS):
        e = np.zeros(N_PARAMS)
        e[i] = steps[i]
        num = (cam.with_params(p + e).project(X) - cam.with_params(p - e).project(X)) / (2 * e[i])
        scale = max(1.0, np.abs(num).max())
        assert np.allclose(dP[..., i], num, atol=1e-5 * scale), f"parameter {i}"


def test_undistortion_accurate_across_whole_image():
    # Requirement: 1e-4 px across the whole image for realistic distortion.
    for rig in (locust_rig(distortion=True), hoverfly_rig(distortion=True)):
        for cam in rig:
            w, h = cam.image_size
            g = np.stack(
                np.meshgrid(np.linspace(-0.5, w - 0.5, 81), np.linspace(-0.5, h - 0.5, 81)), -1
            ).reshape(-1, 2)
            back = cam.distort_normalized(cam.normalize(g))
            err = np.abs(back - g).max()
            assert err < 1e-4, (cam.name, err)  # measured: 2e-13 px
    # Strong barrel distortion too (k1 = -0.5 at r ~ 0.25 moves corners ~20 px).
    cam = locust_rig()[0].replace(distortion=DEFAULT_DISTORTION * 2)
    g = np.stack(
        np.meshgrid(np.linspace(-0.5, 1023.5, 41), np.linspace(-0.5, 1023.5, 41)), -1
    ).reshape(-1, 2)
    assert np.abs(cam.distort_normalized(cam.normalize(g)) - g).max() < 1e-4


def test_distortion_moves_corners_not_centre():
    cam = locust_rig(distortion=True)[0]
    pin = cam.replace(distortion=np.zeros(5))
    centre = cam.principal_point
    assert np.allclose(cam.undistort_pixels(centre[None]), centre[None], atol=1e-9)
    corner = np.array([[0.0, 0.0]])
    assert np.linalg.norm(cam.undistort_pixels(corner) - pin.undistort_pixels(corner)) > 1.0


def test_rays_reproject_to_their_pixels(rng):
    cam = locust_rig(distortion=True)[3]
    uv = rng.uniform([0, 0], cam.image_size, size=(100, 2))
    X = cam.perspective_centre + 250 * cam.rays(uv)
    assert np.abs(cam.project(X) - uv).max() < 1e-8


def test_look_at_points_the_camera_at_target():
    cam = Camera.look_at("c", (640, 480), 800.0, (100, 0, 0), (0, 0, 0))
    assert np.allclose(cam.project([0, 0, 0]), cam.principal_point)
    # image up is world +z: a point above the target appears above the centre (smaller v)
    assert cam.project([0, 0, 10])[1] < cam.principal_point[1]


@pytest.mark.parametrize(
    "field,value",
    [
        ("principal_distance", np.nan),
        ("principal_distance", -5.0),
        ("rotation", [np.inf, 0, 0]),
        ("perspective_centre", [0, np.nan, 0]),
        ("distortion", [0, 0, 0, 0]),
        ("image_size", (0, 100)),
    ],
)
def test_bad_camera_parameters_are_rejected(field, value):
    kw = dict(
        name="c",
        image_size=(100, 100),
        principal_distance=100.0,
        rotation=[0, 0, 0],
        perspective_centre=[0, 0, 0],
    )
    kw[field] = value
    with pytest.raises(InputError, match="camera 'c'"):
        Camera(**kw)


def test_bad_point_shapes_are_rejected():
    cam = locust_rig()[0]
    with pytest.raises(InputError, match=r"shape \(\.\.\., 3\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(InputError, match=r"shape \(\.\.\., 2\)"):
        cam.normalize(np.zeros(3))


def test_camera_is_immutable():
    cam = locust_rig()[0]
    with pytest.raises(ValueError):
        cam.rotation[0] = 1.0


def test_non_square_camera_jacobians_and_inverse(rng):
    # Cameras imported from DLT keep their aspect ratio and skew.
    cam = locust_rig(distortion=True)[1].replace(aspect_ratio=1.02, skew=-0.004)
    X = _points_in_front(cam, 30, rng)
    uv, dX, dP = cam.project_with_jacobians(X)
    _, dX2 = cam.project_with_point_jacobian(X)
    assert np.allclose(dX, dX2)
    eps = 1e-5
    num = np.stack(
        [(cam.project(X + eps * e) - cam.project(X - eps * e)) / (2 * eps) for e in np.eye(3)], -1
    )
    assert np.allclose(dX, num, rtol=1e-6, atol=1e-6)
    p = cam.params
    for i in (0, 9, 12):
        e = np.zeros(N_PARAMS)
        e[i] = 1e-6
        num = (cam.with_params(p + e).project(X) - cam.with_params(p - e).project(X)) / 2e-6
        assert np.allclose(dP[..., i], num, atol=1e-4 * max(1, np.abs(num).max()))
    assert np.abs(cam.distort_normalized(cam.normalize(uv)) - uv).max() < 1e-8
    assert np.abs(cam.project(X) - cam.replace(aspect_ratio=1.0, skew=0.0).project(X)).max() > 1
