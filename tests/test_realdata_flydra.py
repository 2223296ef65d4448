"""Real cameras: flydra's five-camera fly arena (../shared/realdata/flydra_5cam_calibration).

Its 3x4 projection matrices (camera*.Pmat.cal) come from MultiCamSelfCal; the
3D-2D correspondences (cam*.points4cal.dat: X Y Z 1 u v 1, mm and px) are the
points it calibrated from. We decompose each matrix into our camera model and
triangulate the real observations of points seen by several cameras.
Flydra's pixel convention is taken as (0, 0) at the top-left pixel centre; a
half-pixel difference would change nothing below beyond 0.5 px.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer import CameraRig
from wingdigitizer.io.dlt import camera_from_projection_matrix

pytestmark = pytest.mark.realdata

SIZE = (656, 491)


@pytest.fixture
def flydra(realdata):
    d = realdata / "flydra_5cam_calibration" / "sample_calibration"
    Ps = [np.loadtxt(d / f"camera{k + 1}.Pmat.cal") for k in range(5)]
    obs = [np.loadtxt(d / f"cam{k + 1}.points4cal.dat") for k in range(5)]
    return Ps, obs


def _matched(obs):
    """Observations of the same 3D point across cameras -> (X (n,3), uv (5,n,2))."""
    keys = {}
    for k, o in enumerate(obs):
        for row in o:
            keys.setdefault(tuple(np.round(row[:3], 5)), {})[k] = row[4:6]
    pts = [(np.array(key), v) for key, v in keys.items() if len(v) >= 3]
    X = np.array([p for p, _ in pts])
    uv = np.full((5, len(pts), 2), np.nan)
    for i, (_, v) in enumerate(pts):
        for k, xy in v.items():
            uv[k, i] = xy
    return X, uv


def test_decomposition_reproduces_projection_matrices(flydra):
    Ps, obs = flydra
    for k, P in enumerate(Ps):
        X = obs[k][:, :3]
        h = np.c_[X, np.ones(len(X))] @ P.T
        direct = h[:, :2] / h[:, 2:]
        # Kept aspect ratio and skew: P is reproduced exactly.
        cam, model_err, aspect, skew = camera_from_projection_matrix(P, f"cam{k + 1}", SIZE)
        assert model_err < 1e-9 and np.abs(cam.project(X) - direct).max() < 1e-8
        # MultiCamSelfCal's intrinsics are not square: measured aspect 1.002-1.027 and skew
        # up to 11 px. Square pixels differ from P by up to model_err (measured 0.7-9.0 px).
        sq, model_err, aspect, skew = camera_from_projection_matrix(P, "sq", SIZE, square=True)
        diff = np.linalg.norm(sq.project(X) - direct, axis=1)
        assert diff.max() <= model_err + 1e-6 and model_err > 0.5
        assert abs(aspect - 1) < 0.03
        # The camera centre is P's null space.
        C = np.append(cam.perspective_centre, 1.0)
        assert np.abs(P @ C).max() / np.abs(P).max() < 1e-9


def test_triangulation_with_real_cameras(flydra):
    Ps, obs = flydra
    rig = CameraRig([camera_from_projection_matrix(P, f"cam{k + 1}", SIZE)[0]
                     for k, P in enumerate(Ps)])  # fmt: skip
    X, uv = _matched(obs)
    assert len(X) > 200  # 506 points are seen by 3 or more cameras
    Xh, rpe = rig.triangulate(uv)
    err = np.linalg.norm(Xh - X, axis=1)
    # flydra's own reconstruction and ours use the same observations; they differ by the
    # measurement noise and the lens distortion
    # neither model here includes (kc1 = -0.28). Measured: RPE median
    # 0.75 px (median 3D error 1.26 mm), in an arena of ~1.5 m with ~2 mm per pixel.
    assert np.median(err) < 2.0
    assert np.nanmedian(rpe) < 1.0
    # Convention check with real data: a bottom-left origin would be badly wrong.
    flipped = uv.copy()
    flipped[..., 1] = SIZE[1] - 1 - flipped[..., 1]
    _, rpe_f = rig.triangulate(flipped)
    assert np.nanmedian(rpe_f) > 10 * np.nanmedian(rpe)
