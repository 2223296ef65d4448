"""Lens models: OpenCV's rational model and non-square pixels in the camera, file and adjustment.

The rational camera's analytic Jacobian is checked against central differences, its
projection against `cv2.projectPoints`, its inverse against the forward map; the file
round-trips (and still reads schema version 1); a synthetic 100-degree lens is calibrated
from chessboard corners to the truth's projection over the whole image.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from wingdigitizer.calibration.pipeline import calibrate_observations
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import N_PARAMS, PARAM_NAMES, Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.calibration import dumps, loads
from wingdigitizer.synthetic.chessboard import chessboard_views, wide_angle_camera

RATIONAL = [0.1, -0.05, 0.01, 0.001, -0.002, 0.05, 0.01, -0.003]


def _rational(**kw) -> Camera:
    return Camera(
        "r", (1000, 800), 600.0, [0.1, -0.2, 0.05], [10.0, -5.0, -300.0], [510, 390], RATIONAL, **kw
    )


def test_brown_layout_is_unchanged():
    cam = Camera("b", (640, 480), 500.0, np.zeros(3), np.zeros(3))
    assert cam.lens_model == "brown" and cam.param_names == PARAM_NAMES
    assert cam.n_params == N_PARAMS == 14 and cam.params.shape == (14,)
    assert cam.with_params(cam.params).params.shape == (14,)
    r = _rational(aspect_in_params=True)
    assert r.param_names[14:] == ("k4", "k5", "k6", "a") and r.params.shape == (18,)
    with pytest.raises(InputError, match="18"):
        r.with_params(np.zeros(14))


@pytest.mark.parametrize(("aspect", "skew"), [(False, False), (True, False), (True, True)])
def test_rational_jacobian_matches_finite_differences(aspect, skew):
    cam = _rational(aspect_ratio=1.02, aspect_in_params=aspect, skew=0.003, skew_in_params=skew)
    assert cam.param_names[-1] == ("s" if skew else "a" if aspect else "k6")
    rng = np.random.default_rng(1)
    X = rng.normal(size=(60, 3)) * 60
    uv, dX, J = cam.project_with_jacobians(X)
    p = cam.params
    num = np.zeros_like(J)
    for i in range(len(p)):
        h = 1e-6 * max(1.0, abs(p[i]))
        e = np.zeros_like(p)
        e[i] = h
        num[..., i] = (cam.with_params(p + e).project(X) - cam.with_params(p - e).project(X)) / (
            2 * h
        )
    scale = np.abs(num).max(axis=(0, 1)) + 1.0
    # Central differences are good to ~1e-7 of the column's scale (measured <= 1.3e-7 px/unit).
    assert np.all(np.abs(num - J).max(axis=(0, 1)) / scale < 1e-6)
    numX = np.stack(
        [(cam.project(X + d) - cam.project(X - d)) / 2e-5 for d in 1e-5 * np.eye(3)], -1
    )
    assert np.abs(numX - dX).max() < 1e-5
    # The point-Jacobian hot path of triangulation agrees with the full one.
    u, v, du, dv = cam.point_jacobian_rows(X)
    assert np.allclose(np.stack([du, dv], -2), dX, atol=1e-10)


def test_rational_projection_is_opencvs():
    cam = _rational(aspect_ratio=0.98, aspect_in_params=True)
    K, dist = cam.opencv_intrinsics()
    assert dist.shape == (8,)
    rng = np.random.default_rng(2)
    X = rng.normal(size=(40, 3)) * 50
    R = cam.R
    tvec = -R @ cam.perspective_centre
    ref, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], tvec, K, dist)
    assert np.abs(ref.reshape(-1, 2) - cam.project(X)).max() < 1e-8
    back = Camera.from_opencv("r", cam.image_size, K, dist, cv2.Rodrigues(R)[0], tvec)
    assert back.lens_model == "rational"
    assert np.abs(back.project(X) - cam.project(X)).max() < 1e-8


def test_rational_inverse_over_a_wide_angle_image():
    cam = wide_angle_camera()
    w, h = cam.image_size
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, 41), np.linspace(-0.5, h - 0.5, 31))
    pix = np.stack([gx.ravel(), gy.ravel()], -1)
    # Horizontal field of view 100 degrees: the rays through the side edges are 50 degrees off.
    # (The principal point is 3.2 px off centre, so the two halves differ by ~0.35 degrees.)
    rays = cam.rays(np.array([[-0.5, cam.principal_point[1]], [w - 0.5, cam.principal_point[1]]]))
    assert abs(np.degrees(np.arccos(rays[0] @ rays[1])) - 100.0) < 0.05
    back = cam.project(cam.rays(pix) * 400.0)
    assert np.abs(back - pix).max() < 1e-6  # measured ~5e-13 px
    und = cam.undistort_pixels(pix)
    assert np.all(np.isfinite(und))


def test_calibration_file_v2_round_trip_and_v1_still_read():
    cams = [
        _rational(aspect_ratio=1.01, aspect_in_params=True, skew=-0.002, skew_in_params=True),
        Camera("b", (640, 480), 500.0, [0.0, 0.1, 0.0], [5.0, 0, 0], distortion=[0.01, 0, 0, 0, 0]),
    ]
    text = dumps(CameraRig(cams))
    d = json.loads(text)
    assert d["schema_version"] == 2
    assert d["cameras"][0]["lens_model"] == "rational" and "k6" in d["cameras"][0]["distortion"]
    rig = loads(text)
    assert rig[0].lens_model == "rational" and rig[0].aspect_in_params
    assert rig[0].skew_in_params and rig[0].param_names[-2:] == ("a", "s")
    assert d["cameras"][0]["skew_estimated"] and not d["cameras"][1]["skew_estimated"]
    assert np.allclose(rig[0].params, cams[0].params) and np.allclose(rig[1].params, cams[1].params)
    # A version 1 file (no lens_model, Brown's five terms) reads as before.
    v1 = json.loads(dumps(CameraRig([cams[1]])))
    v1["schema_version"] = 1
    for c in v1["cameras"]:
        del c["lens_model"], c["aspect_ratio_estimated"]
    old = loads(json.dumps(v1))
    assert old[0].lens_model == "brown" and np.allclose(old[0].params, cams[1].params)
    # Version 1 knows no k4: a file claiming it is refused, saying where the term belongs.
    v1["cameras"][0]["distortion"]["k4"] = 0.1
    with pytest.raises(InputError, match="rational"):
        loads(json.dumps(v1))


def _frame_aligned_rms(truth: Camera, fit: Camera, pix: np.ndarray) -> tuple[float, float]:
    """RMS px between the truth's pixels and the fit's projection of the truth's rays.

    Returned twice: as is, and after the best rotation of the fitted camera frame. With one
    camera, a small turn of the camera frame and an opposite turn of every board pose are
    nearly indistinguishable (the principal point absorbs it), so the second number is the
    lens mapping's own error.
    """
    rays = truth.rays(pix)  # truth at the origin with identity rotation: its frame's rays
    plain = np.linalg.norm(fit.project(rays * 500.0) - pix, axis=-1)
    xy = fit.normalize(pix)
    B = np.c_[xy, np.ones(len(xy))]
    B /= np.linalg.norm(B, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(B.T @ rays)
    turned = np.linalg.norm(fit.project(rays @ (U @ Vt).T * 500.0) - pix, axis=-1)
    return float(np.sqrt(np.mean(plain**2))), float(np.sqrt(np.mean(turned**2)))


def test_wide_angle_lens_calibrated_with_the_rational_model():
    truth = wide_angle_camera()
    rng = np.random.default_rng(5)
    noise = 0.1
    obs = chessboard_views(
        truth, 9, 14, 20.0, 60, rng, noise=noise, distance=(150, 500), min_seen=20
    )
    res = calibrate_observations(obs, distortion="rational", holdout=0)
    fit = res.rig[0]
    assert fit.lens_model == "rational"
    # sigma0 recovers the noise: measured 0.1003 px for 0.1 px.
    assert abs(res.bundle.sigma0 - noise) < 0.01
    w, h = truth.image_size
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, 64), np.linspace(-0.5, h - 0.5, 48))
    pix = np.stack([gx.ravel(), gy.ravel()], -1)
    plain, aligned = _frame_aligned_rms(truth, fit, pix)
    # Over the whole image, corners included: measured 0.0093 px after aligning the frame,
    # 0.038 px before (a principal-point shift that the board poses take up).
    assert aligned < 0.1
    assert plain < 0.3
    by_r = res.report["rpe"]["by_radius"]["per_camera"]["wide"]
    assert by_r[-1]["n"] > 0  # corners near the image's corners were used
    # Brown's polynomial on the same corners: the report says that the model may be wrong.
    brown = calibrate_observations(obs, distortion="brown", holdout=0)
    # measured 0.57 px RMS with 449 corners rejected, against 0.14 px and none rejected.
    assert brown.bundle.rms > 3 * res.bundle.rms
    assert res.report["outliers"]["n_rejected"] <= 5
    assert any("lens model may be insufficient" in w for w in brown.report["warnings"])
    assert not any("lens model" in w for w in res.report["warnings"])
