"""Real data, a wide lens: CamOdoCal's fisheye chessboard images, calibrated with defaults only.

tests/data/camodocal_fisheye/corners.csv holds the 9 x 6 inner corners (120 mm squares) that
our detector found in 60 of the 63 fisheye images (1280 x 960) of github.com/hengli/camodocal
(provenance, licence and how it was made: tests/data/README.md). The lens sees nearly a
hemisphere: OpenCV's 5-term model leaves 4.35 px RMS on these corners, its rational model
0.457 px. Issue 24: with no option but the target's facts, the default `--distortion auto`
must reach OpenCV's rational fit (`calibrateCamera(..., CALIB_RATIONAL_MODEL)`, fx != fy
free) on the same corners, within 1%.

The RMS figures are per detection (the 2D error), as OpenCV's ``calibrateCamera`` returns
them; per coordinate they are 1/sqrt(2) of that, and the ratios are the same.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer import cli, load_calibration

CORNERS = Path(__file__).parent / "data" / "camodocal_fisheye" / "corners.csv"
ROWS, COLS, SQUARE = 6, 9, 120.0
SIZE = (1280, 960)
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def _views() -> dict[str, np.ndarray]:
    views: dict[str, np.ndarray] = defaultdict(lambda: np.full((ROWS * COLS, 2), np.nan))
    with open(CORNERS, newline="") as fh:
        for r in csv.DictReader(fh):
            views[r["instant"]][int(r["row"]) * COLS + int(r["col"])] = (
                float(r["x"]),
                float(r["y"]),
            )
    return dict(views)


def _board() -> np.ndarray:
    objp = np.zeros((ROWS * COLS, 3), np.float32)
    objp[:, :2] = np.mgrid[0:COLS, 0:ROWS].T.reshape(-1, 2) * SQUARE  # (c, r) * square, as ours
    return objp


def _opencv(obj: list[np.ndarray], img: list[np.ndarray], flags: int):
    rms, K, D, rv, tv = cv2.calibrateCamera(
        [o.astype(np.float32) for o in obj],
        [p.astype(np.float32) for p in img],
        SIZE,
        None,
        None,
        flags=flags,
        criteria=CRIT,
    )
    return rms, K, D


@pytest.fixture(scope="module")
def default_calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp("fisheye") / "fisheye.json"
    args = ["calibrate", "--points", str(CORNERS), "--image-size", "1280x960", "--pitch", "120"]
    code = cli.main([*args, "-o", str(out), "-q"])
    assert code == 0
    return load_calibration(out)


def test_the_set_needs_a_wide_angle_model():
    """OpenCV's own fits show the lens is wide: its 5-term model cannot follow it."""
    views = _views()
    assert len(views) == 60 and all(np.isfinite(v).all() for v in views.values())
    objp = _board()
    imgs = list(views.values())[::2]  # every other view: 30 (all 60: 4.355 and 0.457 px)
    brown, *_ = _opencv([objp] * len(imgs), imgs, 0)
    rational, *_ = _opencv([objp] * len(imgs), imgs, cv2.CALIB_RATIONAL_MODEL)
    # Measured: 4.157 px (k1 k2 p1 p2 k3) against 0.339 px (rational).
    assert brown > 5 * rational
    assert rational < 0.6


def test_defaults_reach_opencvs_rational_fit_on_the_same_corners(default_calibration):
    rig = default_calibration
    rep = rig.report
    sel = rep["model"]["selection"][0]
    # Measured held-out RMS (px): none 1.064, radial 1.019, brown 1.019, rational 0.468,
    # rational + aspect 0.432: auto chooses the rational model (with fy != fx).
    assert sel["model"] == "rational"
    assert rig[rig.names[0]].lens_model == "rational"
    assert rep["optimizer"]["converged"]

    views = _views()
    objp = _board()
    adjusted = rep["instants"]["adjusted"]  # 48: the default holds 12 views out
    rejected = {(i, r, c) for _, i, r, c, _ in rep["outliers"]["rejected"]}
    kept = {
        i: np.array([(i, j // COLS, j % COLS) not in rejected for j in range(ROWS * COLS)])
        for i in adjusted
    }
    ours = rep["rpe"]["all"]["rms"]
    assert rep["rpe"]["all"]["n"] == sum(int(m.sum()) for m in kept.values())

    # The same corners our fit keeps (48 of 2592 rejected, 39 of them in 3 views of a board
    # held close to the lens): OpenCV's rational model with fx != fy is our chosen model, so
    # the same least-squares optimum. Measured 0.305100 against 0.305100 px.
    ocv_kept, K, _ = _opencv(
        [objp[kept[i]] for i in adjusted],
        [views[i][kept[i]] for i in adjusted],
        cv2.CALIB_RATIONAL_MODEL,
    )
    assert ours <= 1.01 * ocv_kept
    assert abs(rep["parameters"][rig.names[0]]["c"]["value"] - K[0, 0]) < 0.5  # measured 0.0004

    # OpenCV on every corner of the same views, no rejection: measured 0.3583 px, so the
    # default's reported RPE is below it (0.3051).
    ocv_all, *_ = _opencv(
        [objp] * len(adjusted), [views[i] for i in adjusted], cv2.CALIB_RATIONAL_MODEL
    )
    assert ours <= 1.01 * ocv_all

    # The rejection does not bend the lens to the kept corners: our lens, with each view's
    # pose fitted to its kept corners, leaves 0.3896 px RMS on all 2592 corners of those
    # views, 8.8% above OpenCV's optimum on them (which has those 48 to fit as well).
    Kc, Dc = rig[rig.names[0]].opencv_intrinsics()
    se, n = 0.0, 0
    for i in adjusted:
        m = kept[i]
        _, rv, tv = cv2.solvePnP(objp[m], views[i][m], Kc, Dc)
        rv, tv = cv2.solvePnPRefineLM(objp[m], views[i][m], Kc, Dc, rv, tv, CRIT)
        pr = cv2.projectPoints(objp, rv, tv, Kc, Dc)[0].reshape(-1, 2)
        se += float(((pr - views[i]) ** 2).sum())
        n += len(pr)
    assert np.sqrt(se / n) <= 1.15 * ocv_all
