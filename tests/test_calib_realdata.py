"""Real data: OpenCV's stereo chessboard pair (../shared/realdata/opencv_stereo_chessboard).

Corners from cv2.findChessboardCorners + cv2.cornerSubPix are written as a --points table
(rows and columns of the 9 x 6 inner corners, 25 mm squares) and calibrated through the
command line. Skipped, saying why, where the data is absent.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer import cli, load_calibration

pytestmark = pytest.mark.realdata

DATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "opencv_stereo_chessboard"
OPENCV_RMS = 0.3926  # left_intrinsics.yml: OpenCV's own result for the left camera, 13 views
COLS, ROWS = 9, 6  # inner corners per row, per column


@pytest.fixture(scope="module")
def corners():
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA} (only present beside the dev checkout)")
    found = {}
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    for side in ("left", "right"):
        for f in sorted(DATA.glob(f"{side}*.jpg")):
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            ok, c = cv2.findChessboardCorners(img, (COLS, ROWS))
            assert ok, f
            # Half-window 5 px: the squares are ~25-35 px, and OpenCV's sample's 11 px window
            # reaches into neighbouring squares (0.408 px RMS in OpenCV's own calibration).
            c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1), crit)
            found[(side, f.stem[len(side) :])] = c.reshape(-1, 2).astype(float)
    return found


def _table(path, corners, sides):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["camera", "instant", "row", "col", "x", "y"])
        for (side, inst), c in sorted(corners.items()):
            if side in sides:
                for j, (x, y) in enumerate(c):
                    w.writerow([side, inst, j // COLS, j % COLS, repr(float(x)), repr(float(y))])
    return path


def _opencv_rms(corners):
    objp = np.zeros((ROWS * COLS, 3), np.float32)
    objp[:, :2] = np.mgrid[0:COLS, 0:ROWS].T.reshape(-1, 2) * 25.0
    pts = [c.astype(np.float32) for (s, _), c in sorted(corners.items()) if s == "left"]
    rms, K, *_ = cv2.calibrateCamera(
        [objp] * len(pts), pts, (640, 480), None, None, flags=cv2.CALIB_FIX_ASPECT_RATIO
    )
    return rms, K


def test_left_camera_brown_model_reaches_opencvs_rms(corners, tmp_path, capsys):
    table = _table(tmp_path / "left.csv", corners, {"left"})
    out = tmp_path / "left.json"
    code = cli.main(
        [
            "calibrate",
            "--points",
            str(table),
            "--image-size",
            "640x480",
            "--pitch",
            "25",
            "--distortion",
            "brown",
            "--holdout",
            "0",
            "--no-reject",
            "-o",
            str(out),
            "-q",
        ]
    )
    assert code == 0, capsys.readouterr().err
    rep = load_calibration(out).report
    rms = rep["rpe"]["all"]["rms"]
    assert rep["rpe"]["all"]["n"] == 13 * 54 and rep["optimizer"]["converged"]
    ocv_rms, K = _opencv_rms(corners)
    # The same model and corners as OpenCV's calibrateCamera (fx = fy, k1 k2 p1 p2 k3): the
    # same least-squares optimum, so no worse (measured 0.195636 vs 0.195636 px), and below the
    # 0.3926 px of OpenCV's published result from its own corners.
    assert rms <= ocv_rms + 1e-4
    assert rms <= OPENCV_RMS
    c = rep["parameters"]["left"]["c"]
    assert abs(c["value"] - K[0, 0]) < 0.05  # measured 2e-5 px apart
    assert abs(rep["parameters"]["left"]["u0"]["value"] - K[0, 2]) < 0.05


def test_stereo_pair_calibrates_jointly(corners, tmp_path, capsys):
    table = _table(tmp_path / "both.csv", corners, {"left", "right"})
    out = tmp_path / "stereo.json"
    code = cli.main(
        [
            "calibrate",
            "--points",
            str(table),
            "--image-size",
            "640x480",
            "--image-size",
            "640x480",
            "--pitch",
            "25",
            "--distortion",
            "brown",
            "-o",
            str(out),
            "-q",
        ]
    )
    assert code == 0, capsys.readouterr().err
    rig = load_calibration(out)
    rep = rig.report
    assert rig.names == ("left", "right")
    assert not rep["images_skipped"]  # every view's corner order agreed (after symmetry check)
    assert rep["rpe"]["all"]["rms"] < OPENCV_RMS  # measured 0.218 px
    base = np.linalg.norm(rig["right"].perspective_centre)
    # OpenCV's stereo sample finds T ~ 3.3 squares: about 83 mm (measured 83.2 mm).
    assert 75 < base < 90
    angle = np.degrees(np.linalg.norm(rig["right"].rotation))
    assert angle < 3.0  # nearly parallel cameras (measured 0.59 deg)
    v = rep["validation"]
    assert v is not None and v["n_pairs"] > 0
    # Two held-out views of a printed board: measured +796 ppm, standard error 477 ppm.
    assert abs(v["scale_error_ppm"]) < 3 * 1e6 * v["mean_spacing_sem_mm"] / 25 + 100


def test_left_camera_defaults_choose_a_lens_and_keep_the_good_corners(corners, tmp_path, capsys):
    """Issue 24: with no option but the target's, the left camera reaches OpenCV's own fit.

    `--distortion auto` (the default) chooses the lens model by cross-validation over the
    views, and the default rejection keeps the corners that OpenCV's fit keeps.
    """
    table = _table(tmp_path / "left.csv", corners, {"left"})
    out = tmp_path / "left.json"
    code = cli.main(
        [
            "calibrate",
            "--points",
            str(table),
            "--image-size",
            "640x480",
            "--pitch",
            "25",
            "-o",
            str(out),
            "-q",
        ]
    )
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    rep = load_calibration(out).report
    sel = rep["model"]["selection"][0]
    # Every candidate's held-out figure is reported beside the choice, and printed.
    assert {c["model"] for c in sel["candidates"]} >= {"none", "radial", "brown", "rational"}
    assert all(c["held_out_rms_px"] is not None for c in sel["candidates"])
    assert "held-out RMS" in printed and "[brown" in printed
    # Measured held-out RMS: none 0.656, radial 0.220, brown 0.206, rational 0.206
    # (undetermined: its radial map folds back), brown + aspect 0.207: brown is chosen.
    assert sel["model"] == "brown" and not sel["aspect"]
    assert rep["outliers"]["n_rejected"] == 0  # measured 0 (the 'none' default rejected 27)
    adjusted = rep["instants"]["adjusted"]
    sub = {k: v for k, v in corners.items() if k[0] == "left" and k[1] in adjusted}
    ocv_rms, K = _opencv_rms(sub)
    # The same optimum as OpenCV's calibrateCamera on the same 11 adjusted views (2 held
    # out): measured 0.198173 against 0.198173 px, below OpenCV's published 0.3926 px.
    assert rep["rpe"]["all"]["rms"] <= ocv_rms + 1e-4
    assert rep["rpe"]["all"]["rms"] <= OPENCV_RMS
    assert abs(rep["parameters"]["left"]["c"]["value"] - K[0, 0]) < 0.05
