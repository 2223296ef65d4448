"""Tables of detections made elsewhere (--points) and 3D control objects (--control)."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.pipeline import calibrate_control, calibrate_points
from wingdigitizer.calibration.points_table import (
    read_control_table,
    read_points_table,
    write_points_table,
)
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic import hoverfly_rig, locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def _obs(rng, n=6, rows=8, cols=8, pitch=3.0):
    rig = hoverfly_rig()
    poses = random_grid_poses(rig, rows, cols, pitch, n, rng=rng)
    return rig, grid_observations(rig, rows, cols, pitch, poses, sigma=0.05, rng=rng)


def test_points_table_round_trip_with_partial_views(tmp_path):
    rng = np.random.default_rng(1)
    rig, obs = _obs(rng)
    uv = obs.uv.copy()
    uv[1, 2, ::3] = np.nan  # only some points seen
    obs = obs.with_uv(uv)
    path = write_points_table(tmp_path / "pts.csv", obs)
    back = read_points_table(path, [c.image_size for c in rig], pitch=3.0)
    assert back.camera_names == rig.names and back.grid_shape == (8, 8)
    assert np.array_equal(np.isnan(back.uv), np.isnan(obs.uv))
    assert np.allclose(back.uv[np.isfinite(back.uv)], obs.uv[np.isfinite(obs.uv)], atol=1e-12)
    assert np.allclose(back.points, obs.points)


def _write(tmp_path, text, name="t.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text,match",
    [
        ("camera,instant,row,x,y\na,1,0,1,2\n", "missing column 'col'"),
        ("camera,instant,row,col,x,y\na,1,0,0,1,zz\n", "line 2: y must be a number"),
        ("camera,instant,row,col,x,y\na,1,0.5,0,1,2\n", "integers >= 0"),
        ("camera,instant,row,col,x,y\na,1,0,0,1,2\na,1,0,0,3,4\n", "listed twice"),
        (
            "camera,instant,row,col,x,y\na,1,0,0,1,2\nb,1,0,0,1,2\nc,1,0,0,1,2\n",
            "3 cameras .* but 2 image sizes",
        ),
        ("camera,instant,row,col,x,y\na,1,0,0,1,2000\n", "outside its 100x100 image"),
        ("camera,instant,row,col,x,y\n", "no rows"),
    ],
)
def test_points_table_errors_name_the_file_and_problem(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(InputError, match=match) as e:
        read_points_table(p, [(100, 100)] * (2 if "image sizes" in match else 1), pitch=1.0)
    assert str(p) in str(e.value)


def test_missing_points_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_points_table(tmp_path / "none.csv", [(10, 10)], pitch=1.0)


def test_calibrate_points_non_square_grid_matches_truth(tmp_path):
    rng = np.random.default_rng(2)
    rig, obs = _obs(rng, n=8, rows=6, cols=9)
    path = write_points_table(tmp_path / "pts.csv", obs)
    res = calibrate_points(path, [c.image_size for c in rig], pitch=3.0, holdout=0)
    b = res.bundle
    R1 = rig[0].R
    for k in range(4):
        se = b.camera_std_errors(k)
        assert abs(b.cameras[k].principal_distance - rig[k].principal_distance) < 4.5 * se[0]
        C = R1 @ (rig[k].perspective_centre - rig[0].perspective_centre)
        # Centre errors within 4.5 standard errors per axis (measured <= 2.1).
        assert np.all(np.abs(b.cameras[k].perspective_centre - C) <= 4.5 * np.nan_to_num(se[6:9]))
    assert res.report["input"]["kind"] == "points table"


def _control_csv(tmp_path, rig, X, uv):
    lines = ["camera,X,Y,Z,x,y"]
    for k, cam in enumerate(rig):
        for p, q in zip(X, uv[k], strict=True):
            lines.append(f"{cam.name}," + ",".join(repr(float(v)) for v in (*p, *q)))
    return _write(tmp_path, "\n".join(lines) + "\n", "control.csv")


def test_calibrate_from_a_3d_control_object(tmp_path):
    rng = np.random.default_rng(3)
    rig = locust_rig()
    # A 3D object: points on three faces of a 40 mm box round the volume centre.
    g = np.linspace(-20, 20, 6)
    a, b = np.meshgrid(g, g)
    faces = [
        np.stack([a.ravel(), b.ravel(), np.full(36, -20.0)], 1),
        np.stack([a.ravel(), np.full(36, -20.0), b.ravel()], 1),
        np.stack([np.full(36, -20.0), a.ravel(), b.ravel()], 1),
    ]
    X = np.unique(np.concatenate(faces), axis=0) + [0, -30, 0]
    uv = rig.project(X) + rng.normal(scale=0.05, size=(4, len(X), 2))
    path = _control_csv(tmp_path, rig, X, uv)
    obs = read_control_table(path, [c.image_size for c in rig])
    assert obs.n_points == len(X) and obs.n_instants == 1
    res = calibrate_control(path, [c.image_size for c in rig])
    for k, cam in enumerate(res.rig):
        se = res.bundle.camera_std_errors(k)
        # The control object's frame is the world frame: compare with the truth directly.
        assert abs(cam.principal_distance - rig[k].principal_distance) < 4.5 * se[0]
        d = np.abs(cam.perspective_centre - rig[k].perspective_centre) / se[6:9]
        assert d.max() < 4.5  # measured 2.2
    v = res.report["validation"]
    assert v["rms_3d_error_mm"] < 0.01  # 0.05 px at ~0.1 mm/px: measured 3 um
    assert "control" in res.summary()


def test_control_table_errors(tmp_path):
    p = _write(tmp_path, "camera,X,Y,x,y\na,1,2,3,4\n")
    with pytest.raises(InputError, match="missing column 'Z'"):
        read_control_table(p, [(10, 10)])
    p = _write(tmp_path, "camera,X,Y,Z,x,y\na,0,0,0,1,1\na,1,0,0,2,2\n")
    with pytest.raises(InputError, match="the DLT needs at least 6"):
        calibrate_control(p, [(10, 10)])
