"""Chessboard and ChArUco targets from images, into the same adjustment as dot grids.

Synthetic boards are rendered with a known pinhole camera (`render_board`), found by
OpenCV through `wingdigitizer.calibration.boards`, and calibrated through the command
line; ChArUco views cut by the image's edge are used. On OpenCV's own stereo sample the
chessboard path from images gives what `cv2.calibrateCamera` gives on the same corners.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer import cli, load_calibration
from wingdigitizer.calibration.boards import ChArUcoBoard, Chessboard, calibrate_boards
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rotation import rodrigues_to_matrix
from wingdigitizer.synthetic.chessboard import board_pose_facing, render_board

TRUTH = Camera("cam", (1280, 960), 1100.0, np.zeros(3), np.zeros(3))
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "opencv_stereo_chessboard"

# (distance mm, tilt deg, tilt axis deg, spin deg, shift of the board in x, y mm)
POSES = [
    (520, 35, 0, 5, 0, 0),
    (560, 35, 90, -10, 0, 0),
    (600, 30, 45, 15, 0, 0),
    (540, 40, 135, 0, 0, 0),
    (620, 25, 200, -5, 0, 0),
    (500, 30, 290, 10, 0, 0),
    (560, 30, 20, 0, 230, 0),
    (560, 30, 250, 0, -260, -180),
]


def _charuco_image(board: ChArUcoBoard, ppm=5):
    sx, sy = board.squares_x, board.squares_y
    img = board.opencv_board().generateImage(
        (sx * int(board.square) * ppm, sy * int(board.square) * ppm), marginSize=0
    )
    return img, (sx * board.square, sy * board.square)


def _chessboard_image(rows, cols, square, ppm=5):
    """A printed chessboard of (rows+1) x (cols+1) squares with a white margin of one square."""
    s = int(square * ppm)
    sq = (np.add.outer(np.arange(rows + 1), np.arange(cols + 1)) % 2) * 255
    img = np.kron(sq, np.ones((s, s))).astype(np.uint8)
    img = np.pad(img, s, constant_values=255)
    return img, ((cols + 3) * square, (rows + 3) * square), square  # corner (0,0) at 2 squares


def _write_views(folder: Path, img, size_mm, centre_mm):
    folder.mkdir()
    poses = []
    for v, (d, tilt, axis, spin, dx, dy) in enumerate(POSES):
        rvec, t = board_pose_facing(TRUTH, centre_mm, d, tilt, axis, spin)
        t = t + np.array([dx, dy, 0.0])
        cv2.imwrite(str(folder / f"view{v:02d}.png"), render_board(img, size_mm, TRUTH, rvec, t))
        poses.append((rvec, t))
    return poses


def test_charuco_detection_is_accurate_and_takes_partial_views(tmp_path):
    board = ChArUcoBoard(5, 7, 30.0, 22.0)
    img, size = _charuco_image(board)
    poses = _write_views(tmp_path / "cam", img, size, (105.0, 75.0, 0.0))
    n_partial = 0
    for v, (rvec, t) in enumerate(poses):
        im = cv2.imread(str(tmp_path / "cam" / f"view{v:02d}.png"), cv2.IMREAD_GRAYSCALE)
        uv, reason = board.detect(im)
        assert uv is not None, reason
        # OpenCV's corner id (r, c) is at ((c + 1) s, (r + 1) s) on the printed board.
        X = (board.points_mm() + [30.0, 30.0, 0.0]) @ rodrigues_to_matrix(rvec).T + t
        truth = TRUTH.project(X)
        inside = TRUTH.in_image(truth, margin=-15)
        seen = np.isfinite(uv[:, 0])
        n_partial += int(not inside.all())
        assert seen.sum() >= 8
        e = np.linalg.norm(uv[seen] - truth[seen], axis=1)
        assert e.max() < 0.5  # measured at most 0.30 px (0.13-0.30 per view) on the render
    assert n_partial >= 2  # the last two views are cut by the image's edge


def test_charuco_command_line_calibration(tmp_path, capsys):
    board = ChArUcoBoard(5, 7, 30.0, 22.0)
    img, size = _charuco_image(board)
    _write_views(tmp_path / "cam", img, size, (105.0, 75.0, 0.0))
    out = tmp_path / "c.json"
    code = cli.main(
        [
            "calibrate",
            "--target",
            "charuco",
            "--grid",
            "5x7",
            "--pitch",
            "30",
            "--marker-size",
            "22",
            "--distortion",
            "radial",
            "--holdout",
            "0",
            str(tmp_path / "cam"),
            "-o",
            str(out),
            "-q",
        ]
    )
    text = capsys.readouterr()
    assert code == 0, text.err
    rig = load_calibration(out)
    rep = rig.report
    assert rep["target"]["kind"] == "charuco" and rep["target"]["marker_mm"] == 22.0
    assert not rep["images_skipped"]
    n = rep["rpe"]["all"]["n"]
    assert n < 8 * 24  # partial views: fewer corners than 8 whole boards
    c = rig[0].principal_distance
    se = rep["parameters"]["cam"]["c"]["std_error"]
    # Truth 1100 px: measured 1098.3 +- 1.05 px from 8 views with k1..k3 free (RMS RPE 0.064 px).
    assert abs(c - 1100.0) < max(4 * se, 2.0)
    assert np.abs(rig[0].principal_point - TRUTH.principal_point).max() < 3.0
    assert "target: charuco" in text.out


def test_chessboard_command_line_calibration(tmp_path, capsys):
    img, size, sq = _chessboard_image(6, 9, 25.0)
    _write_views(tmp_path / "cam", img, size, (6 * sq, 4.5 * sq, 0.0))
    out = tmp_path / "c.json"
    code = cli.main(
        [
            "calibrate",
            "--target",
            "chessboard",
            "--grid",
            "6x9",
            "--pitch",
            "25",
            "--holdout",
            "0",
            str(tmp_path / "cam"),
            "-o",
            str(out),
            "-q",
        ]
    )
    assert code == 0, capsys.readouterr().err
    rig = load_calibration(out)
    rep = rig.report
    # Views 7 and 8 cut the board: a chessboard needs all corners, so they are skipped.
    assert len(rep["images_skipped"]) == 2
    c = rig[0].principal_distance
    se = rep["parameters"]["cam"]["c"]["std_error"]
    assert abs(c - 1100.0) < max(4 * se, 2.0)  # measured 1100.03 +- 0.35 px


def test_bad_board_arguments_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "cam").mkdir()
    code = cli.main(
        [
            "calibrate",
            "--target",
            "charuco",
            "--grid",
            "5x7",
            "--pitch",
            "30",
            str(tmp_path / "cam"),
            "-o",
            str(tmp_path / "x.json"),
        ]
    )
    assert code == 2 and "--marker-size" in capsys.readouterr().err
    with pytest.raises(InputError, match="dictionary"):
        ChArUcoBoard(5, 7, 30.0, 22.0, "DICT_NOPE")
    with pytest.raises(InputError, match="marker"):
        ChArUcoBoard(5, 7, 30.0, 32.0)


def test_opencv_sample_from_images_matches_calibratecamera(tmp_path):
    if not REAL.is_dir():
        pytest.skip(f"real data not found at {REAL} (only present beside the dev checkout)")
    left = tmp_path / "left"
    left.mkdir()
    for f in sorted(REAL.glob("left*.jpg")):
        (left / f.name).write_bytes(f.read_bytes())
    board = Chessboard(6, 9, 25.0)
    res = calibrate_boards([left], board, distortion="brown", holdout=0, reject_outliers=False)
    obs = res.observations
    assert obs.n_seen.tolist() == [[54] * 13]  # every one of the 13 views found
    objp = board.points_mm().astype(np.float32)
    pts = [obs.uv[0, i].astype(np.float32) for i in range(obs.n_instants)]
    rms, K, dist, _, _ = cv2.calibrateCamera(
        [objp] * len(pts), pts, (640, 480), None, None, flags=cv2.CALIB_FIX_ASPECT_RATIO
    )
    cam = res.rig["left"]
    # The same model (fx = fy, k1 k2 p1 p2 k3) on the same corners: the same optimum
    # (measured RMS 0.18350 vs 0.18350 px with the cornerSubPix refinement; 0.255973 before).
    assert res.bundle.rms <= rms + 1e-4
    assert abs(cam.principal_distance - K[0, 0]) < 0.05
    assert np.abs(cam.principal_point - K[:2, 2]).max() < 0.05
    assert np.abs(cam.opencv_intrinsics()[1] - dist.ravel()).max() < 1e-3
    # OpenCV's published calibration of the same camera (its own corner finder): fx 535.9 px.
    assert abs(cam.principal_distance - 535.916) < 6.0


def test_opencv_stereo_pair_from_images_through_the_command_line(tmp_path, capsys):
    if not REAL.is_dir():
        pytest.skip(f"real data not found at {REAL} (only present beside the dev checkout)")
    for side in ("left", "right"):
        d = tmp_path / side
        d.mkdir()
        for f in sorted(REAL.glob(f"{side}*.jpg")):  # same names in both folders
            (d / f.name.replace(side, "view")).write_bytes(f.read_bytes())
    out = tmp_path / "stereo.json"
    code = cli.main(
        [
            "calibrate",
            "--target",
            "chessboard",
            "--grid",
            "6x9",
            "--pitch",
            "25",
            "--distortion",
            "brown",
            str(tmp_path / "left"),
            str(tmp_path / "right"),
            "-o",
            str(out),
            "-q",
        ]
    )
    assert code == 0, capsys.readouterr().err
    rig = load_calibration(out)
    rep = rig.report
    # findChessboardCornersSB misses right09 (measured); every other view is used.
    assert len(rep["images_skipped"]) <= 1
    assert rep["rpe"]["all"]["rms"] < 0.3926  # measured 0.199 px (0.214 before cornerSubPix)
    assert 75 < np.linalg.norm(rig["right"].perspective_centre) < 90  # measured 83.18 mm


@pytest.mark.slow
def test_opencv_sample_defaults_reject_no_corner(tmp_path, capsys):
    """With defaults only (`auto`, rejection on): no corner is rejected, and the fit is
    OpenCV's calibrateCamera on the same corners of the adjusted views (issue 24).

    Before cornerSubPix refined findChessboardCornersSB's corners, the defaults rejected 26
    corners, every one in the board's first or last column (SB's border bias, up to 1.2 px).
    """
    if not REAL.is_dir():
        pytest.skip(f"real data not found at {REAL} (only present beside the dev checkout)")
    left = tmp_path / "left"
    left.mkdir()
    for f in sorted(REAL.glob("left*.jpg")):
        (left / f.name).write_bytes(f.read_bytes())
    out = tmp_path / "left.json"
    argv = ["calibrate", "--target", "chessboard", "--grid", "6x9", "--pitch", "25"]
    assert cli.main([*argv, str(left), "-o", str(out), "-q"]) == 0, capsys.readouterr().err
    rep = load_calibration(out).report
    assert rep["outliers"]["n_rejected"] == 0  # measured 0 of 594 (26 before the refinement)
    assert rep["model"]["per_camera"]["left"]["distortion"] == "brown"
    board = Chessboard(6, 9, 25.0)
    pts = []
    for name in rep["instants"]["adjusted"]:
        corners, _ = board.detect(cv2.imread(str(left / f"{name}.jpg"), cv2.IMREAD_GRAYSCALE))
        pts.append(corners.astype(np.float32))
    objp = board.points_mm().astype(np.float32)
    rms, K, *_ = cv2.calibrateCamera(
        [objp] * len(pts), pts, (640, 480), None, None, flags=cv2.CALIB_FIX_ASPECT_RATIO
    )
    # The same optimum (measured 0.184623 vs 0.184623 px, c 533.16708 vs 533.16705 px).
    assert abs(rep["rpe"]["all"]["rms"] - rms) < 1e-4
    assert abs(rep["parameters"]["left"]["c"]["value"] - K[0, 0]) < 0.05
