"""Calibration from synthetic correspondences of known truth (projected grid dots + noise):
accuracy against the standard errors, held-out spacing, frames, outliers, bad input, report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wingdigitizer import load_calibration
from wingdigitizer.calibration.initial import apply_symmetry_uv, grid_symmetries
from wingdigitizer.calibration.pipeline import CalibrationResult, calibrate_observations
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from wingdigitizer.synthetic import hoverfly_rig, locust_rig, random_points_in_volume, rig_volume
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses

SIGMA = 0.05  # px per axis, the noise added to every synthetic detection


def _session(rig, rows, pitch, n, rng, *, sigma=SIGMA, scramble=True, **kw):
    poses = random_grid_poses(rig, rows, rows, pitch, n, rng=rng, **kw)
    obs = grid_observations(
        rig, rows, rows, pitch, poses, sigma=sigma, rng=rng, dot_diameter=pitch / 2
    )
    if scramble:  # each image labelled on its own, as the labelling module does
        perms = grid_symmetries(rows, rows)
        s = rng.integers(0, len(perms), size=obs.uv.shape[:2])
        uv = np.stack(
            [
                np.stack([apply_symmetry_uv(obs.uv[k, i], perms[s[k, i]]) for i in range(n)])
                for k in range(rig.n_cameras)
            ]
        )
        obs = obs.with_uv(uv)
    return poses, obs


def _in_camera1_frame(rig):
    R1, C1 = rig[0].R, rig[0].perspective_centre
    return [
        c.replace(
            rotation=matrix_to_rodrigues(c.R @ R1.T),
            perspective_centre=R1 @ (c.perspective_centre - C1),
        )
        for c in rig
    ]


def _nearest_rodrigues(r, near):
    """The Rodrigues vector of the same rotation as ``r`` nearest to ``near`` (r and
    r (1 - 2 pi / |r|) are the same rotation; near a half turn both are close to the truth)."""
    t = np.linalg.norm(r)
    alt = r * (1 - 2 * np.pi / t) if t > 0 else r
    return alt if np.linalg.norm(alt - near) < np.linalg.norm(r - near) else r


CASES = [
    ("locust", "none"),
    ("locust", "brown"),
    ("hoverfly", "none"),
    ("hoverfly", "radial"),
]


@pytest.mark.parametrize("name,model", CASES)
def test_parameters_within_their_standard_errors_and_spacing_within_50_ppm(name, model):
    rng = np.random.default_rng(100 + CASES.index((name, model)))
    rig = (locust_rig if name == "locust" else hoverfly_rig)(distortion=model != "none")
    if model == "radial":  # the truth without the tangential terms the model lacks
        rig = CameraRig([c.replace(distortion=np.r_[c.distortion[:3], 0, 0]) for c in rig])
    rows, pitch = (22, 2.0) if name == "locust" else (18, 1.5)
    # 0.02 px: between the detector's noise on rendered grids (~0.007-0.015 px) and SIGMA.
    # The held-out spacing's standard error is then ~18 ppm (3 grids), so that 50 ppm is a
    # ~3-sigma bound; at 0.05 px it would be ~45 ppm (measured).
    sigma = 0.02
    poses, obs = _session(rig, rows, pitch, 15, rng, sigma=sigma)
    res = calibrate_observations(obs, distortion=model)
    assert isinstance(res, CalibrationResult)
    b = res.bundle
    assert b.converged and b.max_step_sigma < 1e-3
    # The a-posteriori noise estimates the noise added: 7000+ residuals give a ~1% standard
    # error; measured 0.990-1.000.
    assert abs(b.sigma0 / sigma - 1) < 0.04
    truth = _in_camera1_frame(rig)
    worst = 0.0
    for k, (est, tru) in enumerate(zip(b.cameras, truth, strict=True)):
        se = b.camera_std_errors(k)
        err = est.params - tru.params
        err[3:6] = est.rotation - _nearest_rodrigues(tru.rotation, est.rotation)
        z = np.abs(err[np.isfinite(se)]) / se[np.isfinite(se)]
        worst = max(worst, z.max())
        fixed = ~np.isfinite(se)
        assert np.allclose(est.params[fixed], tru.params[fixed], atol=1e-12)  # fixed: untouched
    # Every estimated parameter within 4.5 standard errors (P ~ 1e-5 each): measured <= 2.5.
    assert worst < 4.5
    # Default world frame: camera 1 at the origin, identity rotation (the paper's).
    assert np.all(res.rig[0].rotation == 0) and np.all(res.rig[0].perspective_centre == 0)
    v = res.validation
    assert v is not None and len(v.instants) == 3  # a fifth of 15
    sem_ppm = 1e6 * v.spacing_sem / v.pitch
    assert sem_ppm < 25  # measured 17-21 ppm
    assert abs(v.scale_error_ppm) < 50  # the acceptance bound; measured |error| <= 10 ppm
    assert abs(v.scale_error_ppm) < 4 * sem_ppm
    assert np.all(np.abs(v.correlation) < 0.1)  # no scale trend across the volume


@pytest.mark.parametrize("name", ["locust", "hoverfly"])
def test_3d_error_of_fresh_points_matches_the_oracle(name):
    """Triangulate fresh noisy points with the calibrated and the true rig: same 3D error.

    The comparison is in the frame of a calibration grid (--origin-grid), which both rigs
    know: camera 1's own frame carries camera 1's depth uncertainty (c vs distance), ~50 um
    here, which is not an error of the reconstruction's shape."""
    rng = np.random.default_rng(7)
    rig = (locust_rig if name == "locust" else hoverfly_rig)(distortion=True)
    rows, pitch = (22, 2.0) if name == "locust" else (18, 1.5)
    # Labels consistent from the start, so that the grid frame of instant 1 is the true one.
    poses, obs = _session(rig, rows, pitch, 15, rng, scramble=False)
    res = calibrate_observations(obs, distortion="brown", origin_grid=obs.instant_names[0])
    centre, radius = rig_volume(name)
    X = random_points_in_volume(3000, centre=centre, radius=radius, rng=rng)
    uv = rig.project(X) + rng.normal(scale=0.5, size=(4, 3000, 2))
    X_oracle, _ = rig.triangulate(uv)
    X_est, _ = res.rig.triangulate(uv)
    Rg, tg = rodrigues_to_matrix(poses[0, :3]), poses[0, 3:]
    X_grid = (X - tg) @ Rg  # the truth in the grid's frame
    e_oracle = np.sqrt(np.mean(np.sum((X_oracle - X) ** 2, 1)))
    e_est = np.sqrt(np.mean(np.sum((X_est - X_grid) ** 2, 1)))
    # Measured ratios 1.0014 (locust) and 1.0002 (hoverfly); the acceptance bound is 3%.
    assert e_est < 1.03 * e_oracle
    # Scale from noise-free observations (with 0.5 px noise, point-pair distances scatter by
    # ~35 ppm in their mean): the spread of the triangulated points about their centroid.
    X_clean, _ = res.rig.triangulate(rig.project(X))
    spread = np.sqrt(np.sum((X_clean - X_clean.mean(0)) ** 2) / np.sum((X - X.mean(0)) ** 2))
    # 0.05 px calibration noise: measured -17.7 ppm (locust), +16.6 ppm (hoverfly).
    assert abs(spread - 1) < 50e-6


def test_origin_grid_puts_that_grid_at_the_origin():
    rng = np.random.default_rng(8)
    rig = hoverfly_rig()
    poses, obs = _session(rig, 18, 1.5, 12, rng)
    name = obs.instant_names[5]
    res = calibrate_observations(obs, origin_grid=name, holdout=0)
    X, _ = res.rig.triangulate(res.observations.uv[:, 5])
    # That instant's labels are its first camera's: the grid frame is that labelling's, so
    # the dots land on (c p, r p, 0) exactly up to noise (measured 2 um RMS).
    assert np.sqrt(np.mean(np.sum((X - obs.points) ** 2, 1))) < 0.01
    assert "grid of instant" in res.report["world_frame"]
    with pytest.raises(InputError, match="not one of the instants"):
        calibrate_observations(obs, origin_grid="nope")


def test_outliers_are_rejected_and_reported():
    rng = np.random.default_rng(9)
    rig = locust_rig()
    # Consistent labels, so that the report's (row, col) of a rejection are the planted ones.
    poses, obs = _session(rig, 22, 2.0, 12, rng, scramble=False)
    uv = obs.uv.copy()
    bad = rng.random(uv.shape[:3]) < 0.003
    bad[:, [2, 7]] = False  # keep the held-out instants clean for the spacing check
    uv[bad] += rng.choice([-1, 1], size=(bad.sum(), 2)) * rng.uniform(2, 8, size=(bad.sum(), 2))
    uv[1, 4, :300] += 6.0  # most of one image off: dropped whole
    res = calibrate_observations(obs.with_uv(uv), holdout=2)  # holds out 004 and 010
    rep = res.report
    hold = [obs.instant_names.index(n) for n in rep["instants"]["held_out"]]
    expect = bad.copy()
    expect[:, hold] = False  # held-out dots are judged in the validation (below)
    expect[1, 4] = False  # that image goes whole
    rejected = {(r[0], r[1], r[2], r[3]) for r in rep["outliers"]["rejected"]}
    lab = np.stack(np.divmod(np.arange(484), 22), 1)
    for k, i, j in zip(*np.nonzero(expect), strict=True):
        assert (f"cam{k + 1}", obs.instant_names[i], *lab[j]) in rejected
    # Shifts of 2-8 px per axis against a 0.25 px threshold: all caught, and (the image that
    # pulled them off gone) no good detection is kept out. Measured 48 rejected, 48 planted.
    assert rep["outliers"]["n_rejected"] == expect.sum()
    assert rep["outliers"]["threshold_px"] < 0.5  # 5 sigma of 0.05 px per axis: measured 0.25
    dropped = [s for s in rep["images_skipped"] if "RPE above" in s["reason"]]
    assert len(dropped) == 1 and dropped[0]["instant"] == obs.instant_names[4]
    assert dropped[0]["camera"] == "cam2"
    assert res.validation.n_excluded >= bad[:, hold].sum() - 1  # measured 13 of 13
    assert rep["images_trimmed"] and all(t["n_rejected"] > 0 for t in rep["images_trimmed"])
    assert res.bundle.sigma0 < 1.1 * SIGMA  # the survivors are clean: measured 1.00
    assert abs(res.validation.scale_error_ppm) < 60


def test_report_contents_and_calibration_file(tmp_path):
    rng = np.random.default_rng(10)
    rig = hoverfly_rig()
    poses, obs = _session(rig, 18, 1.5, 10, rng)
    res = calibrate_observations(obs)
    rep = res.report
    for key in (
        "rpe",
        "parameters",
        "optimizer",
        "validation",
        "images_skipped",
        "images_trimmed",
        "outliers",
        "perspective_bias",
        "warnings",
        "world_frame",
    ):
        assert key in rep
    assert set(rep["rpe"]["per_camera"]) == set(rig.names)
    assert len(rep["rpe"]["per_image"]) == 4 * 8  # 10 instants, 2 held out
    img = rep["rpe"]["per_image"][0]
    assert {"mean", "rms", "max", "n", "camera", "instant"} <= set(img)
    c2 = rep["parameters"]["cam2"]
    assert c2["c"]["estimated"] and c2["c"]["std_error"] > 0
    assert not c2["u0"]["estimated"] and c2["u0"]["std_error"] is None
    pb = rep["perspective_bias"]
    # 0.75 mm dots at ~2500 px / 200 mm: ~9 px, d^2/(8c) ~ 0.004 px.
    assert 0.001 < pb["per_camera"][0]["rule_of_thumb_px"] < 0.01
    path = res.save(tmp_path / "calib.json")
    back = load_calibration(path)
    assert back.report["rpe"]["all"]["rms"] == pytest.approx(rep["rpe"]["all"]["rms"])
    for a, b in zip(back.cameras, res.rig.cameras, strict=True):
        assert np.allclose(a.params, b.params)
    json.dumps(rep)  # plain JSON
    text = res.summary()
    assert "held-out" in text and "cam4" in text and "+-" in text
    with pytest.raises(AttributeError):
        res.rig = None  # frozen


def test_progress_and_cancel():
    rng = np.random.default_rng(11)
    rig = hoverfly_rig()
    poses, obs = _session(rig, 18, 1.5, 6, rng)
    seen = []
    calibrate_observations(obs, progress=lambda f, m: seen.append((f, m)))
    assert seen[-1][0] == 1.0 and any("iteration" in m for _, m in seen)
    fr = [f for f, _ in seen]
    assert all(0.0 <= f <= 1.0 for f in fr) and fr == sorted(fr)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(Cancelled):
        calibrate_observations(obs, cancel=cancel)


def test_fewer_than_three_usable_instants():
    rng = np.random.default_rng(12)
    rig = hoverfly_rig()
    poses, obs = _session(rig, 8, 3.0, 4, rng)
    uv = obs.uv.copy()
    uv[:, 2:, :] = np.nan
    with pytest.raises(InputError, match="only 2 usable instants"):
        calibrate_observations(obs.with_uv(uv))
    with pytest.raises(InputError, match="cannot hold out"):
        calibrate_observations(obs, holdout=2)


def _parallel_rig():
    c1 = Camera.look_at("cam1", (1024, 1024), 3500, (0, 0, 300), (0, 0, 0), up=(0, 1, 0))
    c2 = Camera.look_at("cam2", (1024, 1024), 3500, (30, 0, 300), (30, 0, 0), up=(0, 1, 0))
    return CameraRig([c1, c2])


def test_nearly_parallel_grids_warn_with_the_standard_error():
    rng = np.random.default_rng(13)
    rig = _parallel_rig()
    poses, obs = _session(
        rig, 22, 2.0, 12, rng, normal=(0, 0, 1), normal_spread_deg=2.0, radius=10.0, scramble=False
    )
    res = calibrate_observations(obs, holdout=0)
    w = " ".join(res.report["warnings"])
    # Measured c = 3495 +- 6.6 px (0.2%), against 0.35 px with 20 degree tilts.
    assert "poorly determined" in w and "+-" in w
    se = res.bundle.camera_std_errors(0)[0]
    assert se > 2.0 and abs(res.bundle.cameras[0].principal_distance - 3500) < 4.5 * se


def test_grids_parallel_to_the_sensor_are_input_error_with_the_standard_error():
    rng = np.random.default_rng(14)
    rig = _parallel_rig()
    poses, obs = _session(
        rig, 22, 2.0, 12, rng, normal=(0, 0, 1), normal_spread_deg=0.1, radius=10.0, scramble=False
    )
    with pytest.raises(InputError, match=r"not determined.*c = \d+ \+- \d+ px"):
        calibrate_observations(obs, holdout=0)


def test_a_pitch_that_does_not_fit_the_images_is_input_error():
    rng = np.random.default_rng(15)
    rig = hoverfly_rig()
    poses, obs = _session(rig, 18, 1.5, 6, rng)
    # What detection would measure: 0.75 mm dots at the true distances (c d / depth).
    truth = np.zeros((4, 6))
    for k, cam in enumerate(rig):
        for i, p in enumerate(poses):
            ctr = rodrigues_to_matrix(p[:3]) @ obs.points.mean(0) + p[3:]
            truth[k, i] = cam.principal_distance * 0.75 / cam.to_camera_frame(ctr)[2]
    ok = calibrate_observations(obs, measured_diameters=truth)
    assert ok.report["dot_size_check"]["median_measured_over_predicted"] == pytest.approx(1, 0.01)
    # The user says 2 mm pitch (1 mm dots) for the 1.5 mm grid: the calibration comes out 4/3
    # larger, the 1 mm dots it predicts are the same size as the real 0.75 mm ones... unless the
    # dot diameter is given wrong against the pitch, which shows:
    wrong = obs.__class__(
        obs.camera_names,
        obs.image_sizes,
        obs.instant_names,
        obs.points,
        obs.uv,
        grid_shape=obs.grid_shape,
        dot_diameter=1.2,
    )
    with pytest.raises(InputError, match="pitch or the dot diameter does not fit"):
        calibrate_observations(wrong, measured_diameters=truth)
