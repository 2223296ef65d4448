"""The wand calibration against the DLT easyWand would make from the same points (issue 24).

A rendered wand sequence with real-like trouble (`troubled_wand_sequence`: 0.4 px noise,
2% mis-clicks of 8-40 px, 8% of the ends hidden, one camera half a frame late). easyWand's
DLT is fitted the way easyWand fits it: per camera, the 11-coefficient least-squares DLT
of the reconstructed 3D wand points and their 2D points (here those our screening kept,
which only helps the DLT). Both rigs are then scored the same way, on the wand's own points
over every usable frame by free triangulation (`wand_points_score`).
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.control import _dlt_matrix
from wingdigitizer.calibration.wand import (
    _choose_holdout,
    _screened,
    _triangulate,
    calibrate_wand,
    wand_points_score,
)
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.dlt import camera_from_projection_matrix
from wingdigitizer.synthetic.wand_scenes import troubled_wand_sequence, wand_rig


def _easywand_dlt(rig, uv, threshold):
    nc = uv.shape[0]
    u = uv.reshape(nc, -1, 2)
    X, _ = _screened(rig, u, threshold)
    _, rpe = _triangulate(rig, u)
    cams = []
    for k in range(nc):
        ok = np.isfinite(X).all(1) & np.isfinite(u[k]).all(1) & (rpe[k] <= threshold)
        P = _dlt_matrix(X[ok], u[k, ok])
        cams.append(camera_from_projection_matrix(P, rig.names[k], rig[k].image_size)[0])
    return CameraRig(cams)


def test_troubled_sequence_has_the_troubles():
    sc = troubled_wand_sequence(wand_rig(), n_frames=240, seed=1)
    seen = np.isfinite(sc.uv).all(-1)
    assert 0.05 < 1 - seen.mean() < 0.15  # hidden ends (and a few out of the image)
    d = np.linalg.norm(sc.uv - sc.uv_true, axis=-1)
    assert 0.01 < np.nanmean(d > 8.0) < 0.04  # mis-clicks (and the late camera's motion)
    step = np.nanmedian(np.linalg.norm(np.diff(sc.uv_true, axis=1), axis=-1))
    assert 1.0 < step < 10.0  # a waved wand in a video: measured 7.5 px per frame
    lag = np.nanmedian(np.linalg.norm(sc.uv[2] - sc.uv_true[2], axis=-1))
    assert lag > 2 * np.nanmedian(np.linalg.norm(sc.uv[0] - sc.uv_true[0], axis=-1))


@pytest.mark.slow
def test_wand_calibration_is_as_good_as_easywands_dlt():
    sc = troubled_wand_sequence(wand_rig(), n_frames=240, seed=1)
    res = calibrate_wand(sc.uv, 200.0, [c.image_size for c in sc.rig.cameras], distortion="auto")
    thr = res.report["rejected"]["threshold_px"]
    seen = np.isfinite(sc.uv).all(-1)
    usable = np.flatnonzero((seen.sum(0) >= 2).all(-1))
    hold = usable[_choose_holdout(len(usable), None)]
    dlt = _easywand_dlt(res.rig, sc.uv[:, np.setdiff1d(usable, hold)], thr)
    ours = res.report["wand_points"]["screened"]
    theirs = wand_points_score(dlt, sc.uv, 200.0, threshold=thr)["screened"]
    assert res.report["wand_points"]["n_usable_frames"] == len(usable)
    # Every usable frame (measured): length SD ours 0.977% against the DLT's 1.120%; RPE per
    # camera 0.871/0.864/1.172/0.703 against 1.060/0.912/1.438/0.734 px. Not better on every
    # sequence: over seeds 1-3 of 160 frames ours is 6% lower in SD and 10% in mean RPE on
    # one, and 0.2-2% higher in both on the two where auto keeps the pinhole; hence 3%.
    assert ours["sd_percent"] <= theirs["sd_percent"] * 1.03
    mean = lambda st: np.mean(list(st["per_camera_rms_px"].values()))  # noqa: E731
    assert mean(ours) <= mean(theirs) * 1.03
    # The held-out frames, which neither fit saw: SD 0.395% against 0.642% (seeds 1-3 of
    # 160 frames: 0.627/0.555/0.508% against 0.916/0.523/0.479%).
    oh = wand_points_score(res.rig, sc.uv[:, hold], 200.0, threshold=thr)["screened"]
    th = wand_points_score(dlt, sc.uv[:, hold], 200.0, threshold=thr)["screened"]
    assert oh["sd_percent"] <= th["sd_percent"] * 1.1
    # The report's counts agree: held out = scored + not scored.
    h = res.report["holdout"]
    assert h["n_held_out"] == h["n_frames"] + h["n_frames_not_scored"] == len(hold)
