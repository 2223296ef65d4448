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
    rig = CameraRig(
        [camera_from_projection_matrix(P, f"cam{k + 1}", SIZE)[0] for k, P in enumerate(Ps)]
    )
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


def _rad(d, k):
    """flydra's basenameN.rad: K and the radial/tangential terms kc1..kc4."""
    import re

    v = dict(re.findall(r"(\w+) = ([-\d.eE]+)", (d / f"basename{k + 1}.rad").read_text()))
    K = np.array([[float(v[f"K{i}{j}"]) for j in (1, 2, 3)] for i in (1, 2, 3)])
    return K, np.array([float(v[f"kc{i}"]) for i in (1, 2, 3, 4)])


def _flydra_own_rpe(d, obs, k):
    """RMS RPE of flydra's camera k (P and its .rad lens) at its own 3D points, px."""
    P = np.loadtxt(d / f"camera{k + 1}.Pmat.cal")
    h = obs[k][:, :4] @ P.T
    K, kc = _rad(d, k)
    xn = (np.c_[h[:, :2] / h[:, 2:], np.ones(len(h))] @ np.linalg.inv(K).T)[:, :2]
    x, y = xn.T
    r2 = x * x + y * y
    f = 1 + kc[0] * r2 + kc[1] * r2**2
    xd = np.c_[
        x * f + 2 * kc[2] * x * y + kc[3] * (r2 + 2 * x * x),
        y * f + kc[2] * (r2 + 2 * y * y) + 2 * kc[3] * x * y,
    ]
    pd = (np.c_[xd, np.ones(len(xd))] @ K.T)[:, :2]
    return float(np.sqrt(np.mean(np.sum((pd - obs[k][:, 4:6]) ** 2, axis=1))))


@pytest.mark.slow
def test_self_calibration_with_defaults_beats_flydras_own(flydra, realdata, tmp_path, capsys):
    """Issue 24: `calibrate --self` with defaults only (lens model auto) against flydra's
    own calibration (MultiCamSelfCal's P matrices with its .rad radial terms), every
    observation scored: ours by free triangulation with our cameras, nothing left out."""
    from wingdigitizer import cli, load_calibration
    from wingdigitizer.io.dltdv import write_xypts

    d = realdata / "flydra_5cam_calibration" / "sample_calibration"
    _, obs = flydra
    keys = np.unique(np.round(np.concatenate([o[:, :3] for o in obs]), 3), axis=0)
    index = {tuple(k): i for i, k in enumerate(keys)}
    uv = np.full((5, len(keys), 2), np.nan)
    for k, o in enumerate(obs):
        for row in o:
            uv[k, index[tuple(np.round(row[:3], 3))]] = row[4:6]
    f = tmp_path / "leds_xypts.csv"
    write_xypts(f, uv[:, :, None, :])
    out = tmp_path / "c.json"
    code = cli.main(["calibrate", "--self", str(f), "--image-size", "656x491", "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert "held-out RMS" in printed  # every candidate's figure printed beside the choice
    rig = load_calibration(out)
    sel = rig.report["lens_model_selection"]
    # Held-out RPE per camera (measured): none 0.27-0.52, radial 0.16-0.24, brown 0.16-0.23
    # px: every camera takes a lens model with the radial terms (radial for cameras 1, 3, 4;
    # brown, significantly better there, for 2 and 5), and camera 1's principal distance
    # agrees with flydra's .rad (K11 = 1233.29 px) to 0.3% (measured 1237.4 +- 6.6 px).
    assert all(s["model"] in ("radial", "brown") for s in sel)
    assert abs(rig.cameras[0].principal_distance / 1233.29 - 1) < 0.02
    held = rig.report["holdout"]["per_camera_rms_px"]
    _, rpe = rig.triangulate(uv)
    for k in range(5):
        theirs = _flydra_own_rpe(d, obs, k)
        # Flydra's own RPE (P with its .rad radial term, at its own 3D points, the points it
        # calibrated from): measured 0.269/0.238/0.271/0.327/0.317 px. Ours on the fifth of
        # the LED points our adjustment never saw, triangulated freely: measured
        # 0.185/0.178/0.158/0.194/0.245 px.
        assert held[f"cam{k + 1}"] < 0.85 * theirs, (k, held, theirs)
        # Every observation, the rejected (38 of 2,122) and held-out ones too, each LED
        # triangulated freely with our cameras: measured 0.219/0.209/0.171/0.234/0.308 px.
        ours = float(np.sqrt(np.nanmean(rpe[k] ** 2)))
        assert ours < theirs, (k, ours, theirs)
