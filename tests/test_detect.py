"""Sub-pixel dot detection on known-truth renders of the calibration grids.

Errors are measured against the centroid of each projected dot area (the
renderer's exact truth), i.e. with the perspective "d^2/(8f)" offset of that
centroid from the projected dot centre removed; that offset is reported in the
comments (it is what a bundle adjustment must model, not a detector error).
The measured values quoted were obtained with these seeds.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from wingdigitizer.calibration.detect import DotDetections, detect_dots
from wingdigitizer.calibration.target import HOVERFLY_GRID, LOCUST_GRID
from wingdigitizer.errors import InputError
from wingdigitizer.geometry import Camera
from wingdigitizer.synthetic import DEFAULT_DISTORTION, hoverfly_rig, locust_rig
from wingdigitizer.synthetic.grid_render import grid_pose_in_view, grid_truth, render_grid

CAM = Camera("cam", (1024, 1024), 3500.0, np.zeros(3), np.zeros(3))
CAM_DIST = Camera(
    "cam", (1024, 1024), 3500.0, np.zeros(3), np.zeros(3), distortion=DEFAULT_DISTORTION
)


def _errors(det: DotDetections, render) -> tuple[np.ndarray, int]:
    """Detection minus true area centroid (m, 2) px for the visible dots; and how many matched."""
    truth = render.area_centroids[render.visible]
    d, j = cKDTree(det.centres).query(truth)
    m = d < 1.0
    return det.centres[j[m]] - truth[m], int(m.sum())


def _stats(e: np.ndarray) -> tuple[float, float]:
    """(|mean error vector|, RMS of the error length), px."""
    return float(np.hypot(*e.mean(axis=0))), float(np.sqrt((e**2).sum(axis=1).mean()))


def _pose(cam, grid, tilt, axis=30.0, spin=10.0, fill=0.8, margin_px=6.0):
    """A pose as large as ``fill`` asks, shrunk until the whole grid is in the image."""
    w, h = cam.image_size
    for _ in range(40):
        rot, t = grid_pose_in_view(
            cam, grid, tilt_deg=tilt, tilt_axis_deg=axis, spin_deg=spin, fill=fill
        )
        b = grid_truth(cam, grid, rot, t, n_boundary=32)["boundary"]
        if (
            b.min() > margin_px
            and b[..., 0].max() < w - margin_px
            and b[..., 1].max() < h - margin_px
        ):
            return rot, t
        fill *= 0.95
    raise AssertionError("no pose found")


def _render(cam, grid, tilt, axis=30.0, spin=10.0, fill=0.8, **kw):
    return render_grid(cam, grid, *_pose(cam, grid, tilt, axis, spin, fill), **kw)


# Default image model: blur sigma 0.8 px, noise 0.5 % of full scale, 8 bit; 22 x 22 grid
# filling 80 % of a 1024 x 1024 image (dots ~19 px, ~8 px across at 65 deg).
# Measured (bias, RMS) px:  0 deg (0.0001, 0.0048), 30 deg (0.0003, 0.0051),
# 50 deg (0.0001, 0.0058), 65 deg (0.0001, 0.0068); max error 0.013 - 0.018 px.
# The perspective offset of the area centroid from the projected centre is at most
# 0, 0.012, 0.015, 0.012 px: against the projected centres the same detections have
# bias 0.0001, 0.011, 0.013, 0.010 px and RMS 0.0048, 0.012, 0.014, 0.0125 px.
@pytest.mark.parametrize("tilt", [0.0, 30.0, 50.0, 65.0])
def test_accuracy_by_obliquity(tilt):
    r = _render(CAM, LOCUST_GRID, tilt)
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert len(det) == 484 and det.complete, det.message
    e, n = _errors(det, r)
    assert n == 484
    bias, rms = _stats(e)
    assert bias < 0.02  # measured <= 0.0003
    assert rms < 0.05  # measured 0.0048 - 0.0068
    # the noise model's prediction of the centre error is of the right size
    assert 0.5 < rms / (np.sqrt(2) * np.median(det.sigma)) < 2.0


# Hard case: blur 1.5 px, noise 1 %, 40 % vignetting, a 30 % / 20 % light gradient.
# Measured 8 bit: bias 0.0007, RMS 0.0157 px; 16 bit: bias 0.0007, RMS 0.0155 px (max 0.037 px;
# the noise model predicts 0.015 px RMS).
@pytest.mark.parametrize("bits", [8, 16])
def test_accuracy_with_blur_noise_vignetting_and_uneven_light(bits):
    r = _render(
        CAM,
        LOCUST_GRID,
        55.0,
        axis=120.0,
        spin=-25.0,
        blur_sigma=1.5,
        noise_sigma=0.01,
        vignetting=0.4,
        gradient=(0.3, -0.2),
        bit_depth=bits,
    )
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert det.complete, det.message
    e, n = _errors(det, r)
    assert n == 484
    bias, rms = _stats(e)
    assert bias < 0.02  # measured 0.0007 (8 bit), 0.0007 (16 bit)
    assert rms < 0.05  # measured 0.0157 (8 bit), 0.0155 (16 bit)
    assert 1.0 < det.blur_sigma < 2.0  # estimated 1.38 (true 1.5)


# Measured: bias 0.0003, RMS 0.0056 px (45 deg, bright dots on a dark field).
def test_reverse_contrast():
    r = _render(CAM, LOCUST_GRID, 45.0, dark=False)
    assert not detect_dots(r.image, expected=LOCUST_GRID, dark=True).complete
    det = detect_dots(r.image, expected=LOCUST_GRID, dark=False)
    assert det.complete and not det.dark
    bias, rms = _stats(_errors(det, r)[0])
    assert bias < 0.02 and rms < 0.05  # measured 0.0003, 0.0056


# Small dots: the hoverfly grid in a 1024 x 512 camera, 0.75 mm dots of ~10 px, down to
# ~4 px across at 65 deg. Measured (bias, RMS): 0 deg (0.0002, 0.0071), 65 deg (0.0005, 0.0125).
@pytest.mark.parametrize("tilt", [0.0, 65.0])
def test_accuracy_small_dots_with_lens_distortion(tilt):
    cam = hoverfly_rig(distortion=True)[0]
    r = _render(cam, HOVERFLY_GRID, tilt, axis=80.0, spin=35.0, fill=0.75)
    assert r.visible.all()
    det = detect_dots(r.image, expected=HOVERFLY_GRID)
    assert det.complete, det.message
    e, n = _errors(det, r)
    assert n == 324
    bias, rms = _stats(e)
    assert bias < 0.02  # measured 0.0002 (0 deg), 0.0005 (65 deg)
    assert rms < 0.05  # measured 0.0071 (0 deg), 0.0125 (65 deg)


# The locust rig's cameras (c ~ 3000-3500 px at ~370 mm, 0.1 mm/px: 10 px dots) with
# their lens distortion, 40-55 deg. Measured worst over the 4 cameras: bias 0.0005, RMS 0.0109 px.
def test_locust_rig_cameras():
    rig = locust_rig(distortion=True)
    for k, cam in enumerate(rig.cameras):
        r = _render(cam, LOCUST_GRID, 40.0 + 5 * k, axis=45.0 * k, spin=20.0 * k, fill=0.75)
        assert r.visible.all()
        det = detect_dots(r.image, expected=LOCUST_GRID)
        assert det.complete, f"{cam.name}: {det.message}"
        bias, rms = _stats(_errors(det, r)[0])
        assert bias < 0.02 and rms < 0.05, cam.name  # measured <= 0.0005, <= 0.0109


# A grid on part of the image (fill 0.4, 50 deg, blur 1.2 px, noise 0.8 %, vignetting and a
# light gradient): found on a 4x smaller copy and detected in a crop around it. Measured: the
# crop (0, 192)-(747, 1024) px; bias 0.0009, RMS 0.0155 px with the crop and 0.0009, 0.0155 px on
# the whole image; the two agree to 0.0002 px RMS (0.002 px at most; centre SE 0.011 px).
def test_grid_found_on_a_small_copy_is_detected_in_a_crop():
    from scipy.spatial import cKDTree

    from wingdigitizer.calibration.detect import _as_gray, _grid_box

    r = _render(
        CAM,
        LOCUST_GRID,
        50.0,
        axis=70.0,
        spin=15.0,
        fill=0.4,
        blur_sigma=1.2,
        noise_sigma=0.008,
        vignetting=0.4,
        gradient=(0.3, -0.2),
    )
    x0, y0, x1, y1 = _grid_box(_as_gray(r.image), True, 103)
    assert (x1 - x0) * (y1 - y0) < 0.7 * 1024 * 1024  # measured 0.59
    crop = detect_dots(r.image, expected=LOCUST_GRID)
    whole = detect_dots(r.image, expected=LOCUST_GRID, roi=False)
    assert crop.complete and whole.complete and crop.image_shape == (1024, 1024)
    stats = []
    for det in (crop, whole):
        e, n = _errors(det, r)
        assert n == 484
        stats.append(_stats(e))
    assert stats[0][0] < 0.02 and stats[0][1] < 0.05  # measured 0.0009, 0.0155
    assert stats[0][1] < 1.05 * stats[1][1]  # measured 0.01551 vs 0.01552
    d, _ = cKDTree(whole.centres).query(crop.centres)
    assert np.sqrt(np.mean(d**2)) < 0.2 * np.median(crop.sigma)  # measured 0.0002 vs 0.011


def test_small_close_blurred_dots_use_the_weight_floor():
    """4 px wide dots 4 px apart (65 deg, grid at 35 % of the image) and blur sigma 1.2 px.

    The neighbours' blur tails reach into each dot's region; the weight floor removes them.
    Measured bias 0.0009, RMS 0.0141 px; without the floor bias 0.025, RMS 0.035 px.
    """
    r = _render(CAM, LOCUST_GRID, 65.0, fill=0.35, blur_sigma=1.2)
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert det.complete and np.mean(det.floor > 0) > 0.5
    bias, rms = _stats(_errors(det, r)[0])
    assert bias < 0.005 and rms < 0.03  # measured 0.0009, 0.0141
    plain = detect_dots(r.image, expected=LOCUST_GRID, weight_floor=0.0)
    assert np.all(plain.floor == 0)
    assert _stats(_errors(plain, r)[0])[0] > 0.01  # measured 0.025: the floor is needed
    # large, well separated dots are measured without it
    big = detect_dots(_render(CAM, LOCUST_GRID, 30.0).image, expected=LOCUST_GRID)
    assert np.all(big.floor == 0)


def test_extreme_light_noise_and_blur():
    """2 % noise, blur 2 px, 60 % vignetting and a 50 % / 40 % gradient: the dark corner is at
    ~25 % of the centre's light. Measured: all 484 found, bias 0.0041, RMS 0.032 px."""
    r = _render(
        CAM,
        LOCUST_GRID,
        50.0,
        blur_sigma=2.0,
        noise_sigma=0.02,
        vignetting=0.6,
        gradient=(0.5, 0.4),
    )
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert det.complete, det.message
    bias, rms = _stats(_errors(det, r)[0])
    assert bias < 0.02 and rms < 0.05  # measured 0.0041, 0.032


def test_noise_free_image_is_nearly_exact():
    r = _render(CAM, LOCUST_GRID, 0.0, blur_sigma=0.0, noise_sigma=0.0, bit_depth=16)
    det = detect_dots(r.image, expected=LOCUST_GRID)
    bias, rms = _stats(_errors(det, r)[0])
    assert rms < 0.003  # measured 0.0006: the pixel-integration effect of an unblurred image


def test_dots_cut_by_the_border_are_rejected():
    rot, t = grid_pose_in_view(CAM, LOCUST_GRID, fill=0.8)
    r = render_grid(CAM, LOCUST_GRID, rot, t + [12.0, 0.0, 0.0])  # shifted right, out of view
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert 0 < len(det) < r.visible.sum() + 1
    assert det.rejected.get("at the border", 0) > 0
    assert "of 484 dots" in det.message and "at the border" in det.message
    assert not det.complete
    e, n = _errors(det, r)
    assert n == len(det) and np.sqrt((e**2).sum(axis=1).mean()) < 0.05
    kept = detect_dots(r.image, keep_border=True)
    assert len(kept) > len(det)


def test_specks_and_smudges_are_not_dots():
    r = _render(CAM, LOCUST_GRID, 20.0, fill=0.6)
    img = r.image.copy()
    img[20:22, 20:22] = 10  # a 4 px speck
    img[980:1000, 30:31] = 10  # a scratch: too elongated
    img[900:1010, 880:1010] = 10  # a large shadow, bigger than any dot
    det = detect_dots(img, expected=LOCUST_GRID)
    assert det.complete, det.message
    assert sum(det.rejected.values()) >= 3


def test_results_and_subset():
    r = _render(CAM, HOVERFLY_GRID, 30.0, fill=0.6)
    det = detect_dots(r.image, expected=324)
    n = len(det)
    assert n == 324 and det.n == n and det.image_shape == (1024, 1024)
    assert det.centres.shape == (n, 2) and det.axes.shape == (n, 2)
    for a in (det.areas, det.integrated, det.contrast, det.angles, det.fill, det.sigma):
        assert a.shape == (n,) and np.all(np.isfinite(a))
    assert np.all(det.axes[:, 0] >= det.axes[:, 1])
    assert np.allclose(det.contrast, 0.9, atol=0.1)  # dots transmit 10 % of the light
    assert np.all(np.abs(det.fill - 1) < 0.2)
    # raster order: rows of the image top to bottom
    assert np.all(np.diff(det.centres[:, 1]) >= 0)
    sub = det.subset(det.centres[:, 0] < 512)
    assert 0 < len(sub) < n and sub.expected == 324


def test_blank_and_bad_images():
    flat = np.full((200, 300), 200, np.uint8)
    det = detect_dots(flat)
    assert len(det) == 0 and det.centres.shape == (0, 2)
    noise = np.random.default_rng(0).normal(200, 2, (200, 300)).astype(np.uint8)
    assert len(detect_dots(noise)) == 0
    with pytest.raises(InputError):
        detect_dots(np.zeros((10, 10, 2)))
    with pytest.raises(InputError):
        detect_dots(np.zeros(100))
    bad = np.zeros((50, 50))
    bad[3, 3] = np.nan
    with pytest.raises(InputError):
        detect_dots(bad)


def test_colour_and_float_images():
    r = _render(CAM, HOVERFLY_GRID, 30.0, fill=0.6)
    ref = detect_dots(r.image)
    bgr = np.repeat(r.image[..., None], 3, axis=2)
    assert np.allclose(detect_dots(bgr).centres, ref.centres, atol=1e-4)
    flt = detect_dots(r.image.astype(np.float64) / 255.0)
    assert np.allclose(flt.centres, ref.centres, atol=1e-4)
