"""Wand and self-calibration against synthetic truth, the sparse solver's algebra, the CLI,
and self-calibration on flydra's real LED points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.calibration.sparse_bundle import SparseProblem, _reduced, sparse_bundle_adjust
from wingdigitizer.calibration.wand import (
    _choose_holdout,
    _transform_camera,
    calibrate_wand,
    estimate_principal_distances,
    self_calibrate,
)
from wingdigitizer.cli import main
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.io.dltdv import write_xypts
from wingdigitizer.synthetic.wand_scenes import wand_rig, wand_scene

FLYDRA = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "realdata"
    / "flydra_5cam_calibration"
    / "sample_calibration"
)


def _in_cam1_frame(rig: CameraRig) -> tuple[CameraRig, np.ndarray]:
    c1 = rig.cameras[0]
    T = np.eye(4)
    T[:3, :3] = c1.R
    T[:3, 3] = -c1.R @ c1.perspective_centre
    return CameraRig([_transform_camera(c, T) for c in rig.cameras]), T


def _similarity(A, B, *, scale):
    """The map X -> s R (X - mean A) + mean B that best takes points A to B."""
    ok = np.isfinite(A).all(1) & np.isfinite(B).all(1)
    A, B = A[ok], B[ok]
    ma, mb = A.mean(0), B.mean(0)
    U, S, Vt = np.linalg.svd((B - mb).T @ (A - ma))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = (S * np.diag(D)).sum() / ((A - ma) ** 2).sum() if scale else 1.0
    return (lambda X: s * (np.asarray(X) - ma) @ R.T + mb), s


def _rms3(X, Y):
    return float(np.sqrt(np.nanmean(np.sum((X - Y) ** 2, axis=1))))


@pytest.fixture(scope="module")
def scene():
    return wand_scene(wand_rig(), n_frames=300, noise_px=0.3, seed=1)


@pytest.fixture(scope="module")
def wand_result(scene):
    sizes = [c.image_size for c in scene.rig.cameras]
    return calibrate_wand(scene.uv, scene.wand_length, sizes)  # principal distances estimated


def test_wand_accuracy_against_truth(scene, wand_result):
    res = wand_result
    truth, T = _in_cam1_frame(scene.rig)
    hold = _choose_holdout(300, None)
    calib = np.setdiff1d(np.arange(300), hold)
    assert res.report["n_wand_frames"]["held_out"] == len(hold) == 60
    # Held-out 3D error with the calibrated cameras vs with the true ones. The calibrated
    # rig is put into the truth's frame by the rigid transform fitted on the calibration
    # frames only (what axis points do for a user); scale is the wand's, not fitted.
    ends_t = scene.ends @ T[:3, :3].T + T[:3, 3]
    rig_c = CameraRig(res.bundle.cameras)
    Xcal, _ = rig_c.triangulate(scene.uv[:, calib].reshape(4, -1, 2))
    align, _ = _similarity(Xcal, ends_t[calib].reshape(-1, 3), scale=False)
    uvh = scene.uv[:, hold].reshape(4, -1, 2)
    err_cal = _rms3(align(rig_c.triangulate(uvh)[0]), ends_t[hold].reshape(-1, 3))
    err_true = _rms3(truth.triangulate(uvh)[0], ends_t[hold].reshape(-1, 3))
    assert err_cal <= 1.05 * err_true  # measured 0.3120 vs 0.3090 mm (ratio 1.010)
    # Wand length within 0.1 %: free triangulation of the calibration and held-out frames.
    w = res.report["wand_length"]
    assert abs(w["mean_mm"] - 200.0) < 0.2  # measured 199.9995 mm
    assert abs(res.report["holdout"]["mean_error_mm"]) < 0.2  # measured -0.065 mm (-0.032%)
    # Camera centres within 3 of the bundle's own standard errors (camera 1 is the gauge).
    for k in range(1, 4):
        d = res.bundle.cameras[k].perspective_centre - truth.cameras[k].perspective_centre
        se = np.sqrt(np.diag(res.bundle.centre_covariance(k)))
        assert np.all(np.abs(d) < 3.0 * se), (k, d / se)  # measured |d|/se <= 1.54
    # RPE per camera near the noise: sqrt(2) 0.3 px x sqrt(dof fraction 0.68) = 0.35 px.
    for v in res.report["rpe"]["per_camera_rms_px"].values():
        assert 0.3 < v < 0.4  # measured 0.332-0.354
    assert res.report["optimizer"]["converged"]


def test_principal_distance_start_and_convention(scene):
    """The fundamental-matrix start is near the truth; swapping cameras swaps the result."""
    uv = scene.uv.reshape(4, -1, 2)
    sizes = [c.image_size for c in scene.rig.cameras]
    c = estimate_principal_distances(uv, sizes)
    true_c = np.array([cam.principal_distance for cam in scene.rig.cameras])
    # A start for the adjustment (which converges from it, test above): measured 9.5-11.5% low.
    assert np.all(np.abs(c / true_c - 1) < 0.2)
    c_swapped = estimate_principal_distances(uv[[1, 0, 2, 3]], [sizes[i] for i in (1, 0, 2, 3)])
    assert np.allclose(c_swapped[[1, 0, 2, 3]], c, rtol=0.02)


def test_self_calibration_up_to_similarity(scene):
    """The wand ends as anonymous points: the same cameras up to a similarity."""
    hold = _choose_holdout(300, None)
    calib = np.setdiff1d(np.arange(300), hold)
    uv = scene.uv[:, calib].reshape(4, -1, 2)
    sizes = [c.image_size for c in scene.rig.cameras]
    res = self_calibrate(uv, sizes)
    assert "arbitrary" in res.report["scale"]["warning"]
    truth, T = _in_cam1_frame(scene.rig)
    ends_t = scene.ends @ T[:3, :3].T + T[:3, 3]
    rig_c = CameraRig(res.bundle.cameras)
    Xcal, _ = rig_c.triangulate(uv)
    align, s = _similarity(Xcal, ends_t[calib].reshape(-1, 3), scale=True)
    uvh = scene.uv[:, hold].reshape(4, -1, 2)
    err_cal = _rms3(align(rig_c.triangulate(uvh)[0]), ends_t[hold].reshape(-1, 3))
    err_true = _rms3(truth.triangulate(uvh)[0], ends_t[hold].reshape(-1, 3))
    assert err_cal <= 1.05 * err_true  # measured 0.3092 vs 0.3090 mm (ratio 1.0006)
    # Centres after the similarity, within 3 standard errors (scaled by s). The gauge
    # (camera 1 and one coordinate of camera 2) differs from the similarity's, so this is
    # a check of size, not a strict test of the covariance.
    for k in range(1, 4):
        d = (
            align(res.bundle.cameras[k].perspective_centre[None])[0]
            - truth.cameras[k].perspective_centre
        )
        se = s * np.sqrt(np.diag(res.bundle.centre_covariance(k)))
        assert np.linalg.norm(d) < 3.0 * np.linalg.norm(se), (
            k,
            d,
            se,
        )  # measured 0.61-0.98 mm vs se 2.2-2.4 mm


def test_schur_covariance_matches_dense():
    """The Schur complement's camera covariance equals the dense inverse's camera block."""
    sc = wand_scene(wand_rig(3), n_frames=25, n_background=10, noise_px=0.3, seed=3)
    cams = sc.rig.cameras
    free = np.zeros((3, len(cams[0].params)), bool)
    free[:, 0] = True
    free[1:, 3:9] = True
    pr = SparseProblem(cams, free, point_uv=sc.bg_uv, wand_uv=sc.uv, wand_length=sc.wand_length)
    res = sparse_bundle_adjust(pr, cams, sc.background, sc.ends)
    from wingdigitizer.calibration.sparse_bundle import _State

    s = _State(
        np.stack([c.params for c in res.cameras]),
        res.points,
        res.wand_ends[:, 0],
        (res.wand_ends[:, 1] - res.wand_ends[:, 0]) / sc.wand_length,
    )
    U, gc, groups, _, _ = pr.normal_equations(s, "linear", 1.0)
    nc, P = gc.shape
    nf = nc * P
    sizes = [g[0].shape[0] * g[0].shape[1] for g in groups]
    N = nf + sum(sizes)
    A = np.zeros((N, N))
    for k in range(nc):
        A[k * P : (k + 1) * P, k * P : (k + 1) * P] = U[k]
    off = nf
    for V, _, Wd in groups:
        nb, b = V.shape[:2]
        for j in range(nb):
            sl = slice(off + j * b, off + (j + 1) * b)
            A[sl, sl] = V[j]
            A[:nf, sl] = Wd[j].reshape(nf, b)
            A[sl, :nf] = Wd[j].reshape(nf, b).T
        off += nb * b
    keep = np.concatenate([pr.free_index, np.arange(nf, N)])
    dense = np.linalg.inv(A[np.ix_(keep, keep)])[: len(pr.free_index), : len(pr.free_index)]
    S, _, _ = _reduced(U, gc, groups, 0.0, pr.free_index)
    assert np.allclose(np.linalg.inv(S), dense, rtol=1e-6, atol=1e-12)
    # And the solution reaches the noise level: sigma0 ~ 0.3 px.
    assert 0.2 < res.sigma0 < 0.4  # measured 0.29


def test_cli_wand_lower_left_and_metres(tmp_path, capsys):
    sc = wand_scene(wand_rig(), n_frames=120, n_background=30, noise_px=0.3, seed=5)
    heights = [c.height for c in sc.rig.cameras]
    wand = tmp_path / "wand_xypts.csv"
    bg = tmp_path / "bg_xypts.csv"
    write_xypts(wand, sc.uv, origin="lower-left", image_heights=heights)
    write_xypts(bg, sc.bg_uv[:, None], origin="lower-left", image_heights=heights)
    out = tmp_path / "calib.json"
    sizes = sum((["--image-size", "1280x1024"] for _ in range(4)), [])
    code = main(
        [
            "calibrate",
            "--distortion",
            "none",
            "--wand",
            str(wand),
            "--wand-length",
            "0.2",
            "--units",
            "m",
            "--background",
            str(bg),
            "--origin",
            "lower-left",
            *sizes,
            "-o",
            str(out),
            "-q",
            "--focal",
            "1400",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "wand length: given 200 mm" in text
    rig = load_calibration(out)
    # The same as the library on our pixels: the lower-left origin and metres converted.
    sizes_ = [c.image_size for c in sc.rig.cameras]
    api = calibrate_wand(sc.uv, 200.0, sizes_, background_uv=sc.bg_uv, focal=1400.0).rig
    for a, b in zip(rig.cameras, api.cameras, strict=True):
        assert abs(a.principal_distance - b.principal_distance) < 1e-6 * b.principal_distance
        assert np.allclose(a.perspective_centre, b.perspective_centre, atol=1e-5)
    report = json.loads(out.read_text())["report"]
    assert report["n_points"] == 30
    # Read with the wrong origin, the y axis flips: the world comes out mirrored
    # (camera 2 on the other side of camera 1's x-z plane).
    out2 = tmp_path / "calib2.json"
    assert (
        main(
            [
                "calibrate",
                "--distortion",
                "none",
                "--wand",
                str(wand),
                "--wand-length",
                "200",
                *sizes,
                "-o",
                str(out2),
                "-q",
                "--focal",
                "1400",
            ]
        )
        == 0
    )
    y_right = rig.cameras[1].perspective_centre[1]
    y_wrong = load_calibration(out2).cameras[1].perspective_centre[1]
    assert np.sign(y_right) == -np.sign(y_wrong)


def test_cli_wand_bad_input(tmp_path, capsys):
    sc = wand_scene(wand_rig(), n_frames=30, noise_px=0.3, seed=6)
    f = tmp_path / "three_xypts.csv"
    write_xypts(f, np.concatenate([sc.uv, sc.uv[:, :, :1]], axis=2))
    sizes = sum((["--image-size", "1280x1024"] for _ in range(4)), [])
    assert (
        main(
            [
                "calibrate",
                "--wand",
                str(f),
                "--wand-length",
                "200",
                *sizes,
                "-o",
                str(tmp_path / "c.json"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must have 2 points" in err[0] and str(f) in err[0]
    assert main(["calibrate", "--wand", str(f), *sizes[:2], "-o", str(tmp_path / "c.json")]) == 2


@pytest.mark.skipif(
    not FLYDRA.is_dir(),
    reason="../shared/realdata/flydra_5cam_calibration is not beside this checkout",
)
def test_self_calibration_flydra_real_leds():
    """Flydra's 5-camera arena: LED points of unknown 3D, its own calibration to compare."""
    rows = [np.loadtxt(FLYDRA / f"cam{k + 1}.points4cal.dat") for k in range(5)]
    keys = np.unique(np.round(np.concatenate([r[:, :3] for r in rows]), 3), axis=0)
    index = {tuple(k): i for i, k in enumerate(keys)}
    uv = np.full((5, len(keys), 2), np.nan)
    for k, r in enumerate(rows):
        for row in r:
            uv[k, index[tuple(np.round(row[:3], 3))]] = row[4:6]
    C = np.loadtxt(FLYDRA / "Cst.dat")
    res = self_calibrate(
        uv,
        [(656, 491)] * 5,
        camera_distance=(0, 1, np.linalg.norm(C[0] - C[1])),
        distortion="radial",
    )
    ours = res.report["rpe"]["per_camera_rms_px"]
    # A fifth of the LED points held out: their RPE with the final cameras is near the
    # calibration's (measured 0.180 px RMS against 0.147 px).
    assert res.report["holdout"]["n_points"] > 90
    assert res.report["holdout"]["rms_rpe_px"] < 0.3
    for k in range(5):
        P = np.loadtxt(FLYDRA / f"camera{k + 1}.Pmat.cal")
        h = rows[k][:, :4] @ P.T
        theirs = np.sqrt(np.mean(np.sum((h[:, :2] / h[:, 2:] - rows[k][:, 4:6]) ** 2, 1)))
        # Flydra's P matrices (no lens terms): 0.68-2.84 px; ours with k1, k2: 0.12-0.19 px.
        assert ours[f"cam{k + 1}"] < min(0.3, theirs)
    Cc = np.array([c.perspective_centre for c in res.rig.cameras])
    align, s = _similarity(Cc, C, scale=True)
    # Camera centres after a similarity: within 40 mm of flydra's over a ~2 m rig
    # (measured 7.8-32.8 mm); the scale from the cam1-cam2 distance agrees within 2%
    # (measured 0.6%).
    assert np.max(np.linalg.norm(align(Cc) - C, axis=1)) < 40.0
    assert abs(s - 1.0) < 0.02
    K11 = 1233.29  # flydra's basename1.rad
    assert abs(res.rig.cameras[0].principal_distance / K11 - 1) < 0.02  # measured 0.7%


def test_gross_digitizing_errors_are_rejected(scene, wand_result):
    """2% of the observations 30 px off: the same cameras as from the clean data."""
    rng = np.random.default_rng(8)
    uv = scene.uv.copy()
    bad = rng.random(uv.shape[:3]) < 0.02
    uv[bad] += rng.normal(scale=30.0, size=(int(bad.sum()), 2))
    res = calibrate_wand(
        uv, scene.wand_length, [c.image_size for c in scene.rig.cameras], focal=1400.0
    )
    n_bad_calib = int(bad[:, np.setdiff1d(np.arange(300), _choose_holdout(300, None))].sum())
    # Each gross error rejected, and few good observations with them (measured 31 for 28).
    assert n_bad_calib <= res.report["rejected"]["n_observations"] <= n_bad_calib + 10
    for k in range(1, 4):
        d = (
            res.bundle.cameras[k].perspective_centre
            - wand_result.bundle.cameras[k].perspective_centre
        )
        se = np.sqrt(np.diag(wand_result.bundle.centre_covariance(k)))
        assert np.linalg.norm(d) < 2.0 * np.linalg.norm(se)  # measured 0.01-0.42 mm vs 1.8-1.9
    # Held-out frames are screened the same way: their length error stays at the noise.
    assert res.report["holdout"]["rms_error_mm"] < 0.5  # measured 0.224 mm (clean: 0.227)


def test_radial_model_with_distorted_lenses():
    rig = wand_rig(principal_point_offset=True, distortion=-0.15)
    sc = wand_scene(rig, n_frames=300, noise_px=0.3, seed=9)
    sizes = [c.image_size for c in rig.cameras]
    pinhole = calibrate_wand(sc.uv, 200.0, sizes, reject_outliers=False, focal=1400.0)
    radial = calibrate_wand(sc.uv, 200.0, sizes, distortion="radial", focal=1400.0)
    # The pinhole model cannot fit k1 = -0.15 (RMS well above the noise); the radial one
    # reaches the noise (0.35 px, as without distortion) and the wand length.
    assert pinhole.report["rpe"]["rms_px"] > 0.5  # measured 0.587 px
    assert radial.report["rpe"]["rms_px"] < 0.4  # measured 0.352 px
    assert abs(radial.report["holdout"]["mean_error_percent"]) < 0.1  # measured -0.005%
    for a, b in zip(radial.bundle.cameras, rig.cameras, strict=True):
        assert abs(a.distortion[0] - b.distortion[0]) < 0.05  # measured <= 0.016


def test_axis_points_set_the_world_frame(scene):
    truth = scene.rig
    axes = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 0.0, 100.0]])
    axis_uv = truth.project(axes)
    sizes = [c.image_size for c in truth.cameras]
    res = calibrate_wand(scene.uv, scene.wand_length, sizes, axis_uv=axis_uv, focal=1400.0)
    # The world frame is the truth's (whose origin and axes the points mark): camera centres
    # agree to the calibration's precision (measured 0.3-1.8 mm at 1.5-2.6 m).
    for a, b in zip(res.rig.cameras, truth.cameras, strict=True):
        assert np.linalg.norm(a.perspective_centre - b.perspective_centre) < 10.0
    # Swapping +x and +z turns the frame: camera 2's centre moves.
    swapped = calibrate_wand(
        scene.uv, scene.wand_length, sizes, axis_uv=axis_uv[:, [0, 2, 1]], focal=1400.0
    )
    assert (
        np.linalg.norm(
            swapped.rig.cameras[1].perspective_centre - res.rig.cameras[1].perspective_centre
        )
        > 500.0
    )


def test_cancel_and_progress(scene):
    from wingdigitizer.errors import Cancelled

    seen = []
    sizes = [c.image_size for c in scene.rig.cameras]
    with pytest.raises(Cancelled):
        calibrate_wand(
            scene.uv,
            scene.wand_length,
            sizes,
            progress=lambda f, m: seen.append(f),
            cancel=lambda: len(seen) > 3,
        )
    assert seen and all(0.0 <= f <= 1.0 for f in seen)


def test_cli_self_calibration_with_camera_distance(tmp_path, capsys):
    sc = wand_scene(wand_rig(), n_frames=150, noise_px=0.3, seed=11)
    f = tmp_path / "led_xypts.csv"
    write_xypts(f, sc.uv.reshape(4, -1, 1, 2))  # one LED point, 300 frames
    d12 = float(
        np.linalg.norm(sc.rig.cameras[0].perspective_centre - sc.rig.cameras[1].perspective_centre)
    )
    out = tmp_path / "c.json"
    sizes = sum((["--image-size", "1280x1024"] for _ in range(4)), [])
    assert (
        main(
            [
                "calibrate",
                "--distortion",
                "none",
                "--self",
                str(f),
                "--camera-distance",
                f"1,2,{d12 / 1000}",
                "--units",
                "m",
                *sizes,
                "-o",
                str(out),
                "-q",
            ]
        )
        == 0
    )
    cap = capsys.readouterr()
    assert "self-calibration" in cap.out and "arbitrary" not in cap.err
    rig = load_calibration(out)
    assert np.linalg.norm(
        rig.cameras[0].perspective_centre - rig.cameras[1].perspective_centre
    ) == pytest.approx(d12, rel=1e-9)
    # Without a distance: a warning on stderr, and in the report.
    assert (
        main(["calibrate", "--distortion", "none", "--self", str(f), *sizes, "-o", str(out), "-q"])
        == 0
    )
    assert "arbitrary" in capsys.readouterr().err
    assert "arbitrary" in load_calibration(out).report["scale"]["warning"]


def test_shared_options_are_not_redefined():
    """`calibrate` options that another front end already defines (e.g. --units) are shared."""
    import argparse

    from wingdigitizer.cli import calibrate_wand as wand_cli

    p = argparse.ArgumentParser()
    p.add_argument("--units", choices=("mm", "m"), default="mm")
    wand_cli.add_arguments(p)  # no "conflicting option string" error
    args = p.parse_args(["--wand", "w.csv", "--units", "m"])
    assert args.units == "m" and wand_cli.wants_wand(args)


def test_six_cameras_each_seeing_part_of_the_volume():
    """The essential matrices are chained across cameras that share only part of the volume."""
    rig = wand_rig(6)
    sc = wand_scene(rig, n_frames=400, noise_px=0.3, seed=3)
    uv = sc.uv.copy()
    centre = sc.ends.mean(1)
    for k, cam in enumerate(rig.cameras):  # each camera sees the half of the volume near it
        d = cam.perspective_centre[:2] / np.linalg.norm(cam.perspective_centre[:2])
        uv[k, centre[:, :2] @ d < -50.0] = np.nan
    # Opposite cameras share few frames (measured: 62% of all observations are left).
    res = calibrate_wand(uv, 200.0, [c.image_size for c in rig.cameras])
    for k, (a, b) in enumerate(zip(res.bundle.cameras, rig.cameras, strict=True)):
        se_c = res.bundle.camera_std_errors(k)[0]
        assert (
            abs(a.principal_distance - b.principal_distance) < 3.0 * se_c
        )  # measured <= 2.35 se (cam3)
    assert abs(res.report["holdout"]["mean_error_percent"]) < 0.1  # measured +0.005%


def test_cli_one_image_size_for_all_cameras(tmp_path):
    sc = wand_scene(wand_rig(), n_frames=60, noise_px=0.3, seed=12)
    f = tmp_path / "w_xypts.csv"
    write_xypts(f, sc.uv)
    out = tmp_path / "c.json"
    assert (
        main(
            [
                "calibrate",
                "--wand",
                str(f),
                "--wand-length",
                "200",
                "--image-size",
                "1280x1024",
                "-o",
                str(out),
                "-q",
                "--focal",
                "1400",
            ]
        )
        == 0
    )
    assert [c.image_size for c in load_calibration(out).cameras] == [(1280, 1024)] * 4


def test_axis_plane_sets_the_world_frame(scene):
    """Axis points in a plane (origin, +x, points in the xy-plane): +z is its normal."""
    from wingdigitizer.calibration.wand import _axis_frame

    truth = scene.rig
    rng = np.random.default_rng(15)
    plane = np.array(
        [
            [0.0, 0.0, 0.0],
            [100.0, 0.0, 0.0],
            [30.0, 80.0, 0.0],
            [-60.0, 50.0, 0.0],
            [70.0, -45.0, 0.0],
            [-40.0, -70.0, 0.0],
        ]
    )
    uv = truth.project(plane) + rng.normal(0.0, 0.3, (4, 6, 2))  # 0.3 px, as the wand's
    for n in (3, 6):
        T = _axis_frame(truth, uv[:, :n], "plane")
        ang = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
        # 0.3 px at 1.5 m triangulates each point to ~0.3 mm (measured 0.24-0.31 mm over 5
        # seeds): ~0.3 mm / 100 mm = 0.17 deg per axis; tolerance 3x that.
        assert ang < 1.0  # measured 0.31 deg (3 points), 0.31 deg (6 points)
        assert np.linalg.norm(T[:3, 3]) < 1.0  # measured 0.43 mm, 0.43 mm
    # The first in-plane point on the -y side turns the frame over (+z the other way).
    flipped = plane[:3] * [1.0, -1.0, 1.0]
    T = _axis_frame(truth, truth.project(flipped), "plane")
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-6)
    with pytest.raises(Exception, match="one line"):
        _axis_frame(
            truth, truth.project(np.array([[0.0, 0, 0], [100, 0, 0], [200, 0, 0]])), "plane"
        )
    # Through the whole calibration: the world frame is the truth's, to the frame's own
    # precision (0.31 deg at 1.5 m is 8 mm; tolerance the 1 deg above at 1.5 m).
    sizes = [c.image_size for c in truth.cameras]
    res = calibrate_wand(
        scene.uv, scene.wand_length, sizes, axis_uv=uv, axis_mode="plane", focal=1400.0
    )
    d = [
        np.linalg.norm(a.perspective_centre - b.perspective_centre)
        for a, b in zip(res.rig.cameras, truth.cameras, strict=True)
    ]
    assert max(d) < 26.0, d  # measured 5.9-7.9 mm
    assert "plane" in res.report["world_frame"]


def test_a_start_scores_points_its_cameras_do_not_see_without_a_warning():
    """A wand end that none of a start's cameras sees counts as a bad point (1e9 px), with no
    'Mean of empty slice' warning (the tests turn warnings into errors)."""
    from wingdigitizer.calibration.wand import _start_rms

    rig = wand_rig()
    rng = np.random.default_rng(3)
    X = rng.normal(0, 50, (40, 3)) + [0, 0, 0]
    uv = rig.project(X)
    uv[:, :5] = np.nan  # five points seen by no camera
    rms = _start_rms(list(rig.cameras), X, uv)
    assert np.isfinite(rms) and rms < 1e-6  # the median is over the 35 seen (measured ~1e-12)
