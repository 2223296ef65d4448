"""anipose/caliscope calibration.toml and OpenCV camera files, both ways.

The conventions are checked against OpenCV itself: a camera read from another tool's
file must project like ``cv2.projectPoints`` with that file's numbers.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer import cli, load_calibration, save_calibration
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.interchange import (
    read_anipose_toml,
    read_opencv_camera,
    write_anipose_toml,
    write_opencv_camera,
)
from wingdigitizer.synthetic import locust_rig

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "opencv_stereo_chessboard"

# As aniposelib's CameraGroup.dump writes it (toml package: trailing commas), metres.
ANIPOSE = """[cam_0]
name = "A"
size = [ 1280, 1024,]
matrix = [ [ 1500.5, 0.0, 640.2,], [ 0.0, 1502.0, 511.8,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.12, 0.05, 0.001, -0.0005, 0.0,]
rotation = [ 0.1, -0.2, 0.05,]
translation = [ 0.05, -0.02, 0.9,]

[cam_1]
name = "B"
size = [ 1280, 1024,]
matrix = [ [ 1480.0, 0.0, 630.0,], [ 0.0, 1480.0, 500.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.1, 0.02, 0.0, 0.0, 0.0,]
rotation = [ -0.3, 0.6, 0.02,]
translation = [ -0.4, 0.01, 1.1,]

[metadata]
adjusted = true
error = 0.41
"""


def _points(rng, n=30):
    return rng.uniform([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1], size=(n, 3))  # metres, near origin


def test_anipose_file_projects_like_opencv(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(ANIPOSE)
    rig = read_anipose_toml(path)
    assert rig.names == ("A", "B")
    import tomllib

    d = tomllib.loads(ANIPOSE)
    X_m = _points(np.random.default_rng(1))
    for cam, key in zip(rig, ("cam_0", "cam_1"), strict=True):
        c = d[key]
        ref, _ = cv2.projectPoints(
            X_m,
            np.array(c["rotation"]),
            np.array(c["translation"]),
            np.array(c["matrix"]),
            np.array(c["distortions"]),
        )
        # Our rig is in mm: the same points 1000 times larger.
        assert np.abs(cam.project(X_m * 1000.0) - ref.reshape(-1, 2)).max() < 1e-8
    assert abs(rig["A"].aspect_ratio - 1502.0 / 1500.5) < 1e-12


def test_anipose_round_trip_keeps_every_lens_model(tmp_path):
    cams = [
        Camera(
            "r",
            (1000, 800),
            600.0,
            [0.1, -0.2, 0.05],
            [10.0, -5.0, -300.0],
            [510, 390],
            [0.1, -0.05, 0.01, 0.001, -0.002, 0.05, 0.01, -0.003],
            aspect_ratio=1.01,
        ),
        *locust_rig(distortion=True).cameras[:2],
    ]
    rig = CameraRig(cams)
    for units in ("m", "mm"):
        path = write_anipose_toml(rig, tmp_path / f"c_{units}.toml", units=units)
        back = read_anipose_toml(path, units=units)
        X = np.random.default_rng(2).normal(size=(20, 3)) * 20
        for a, b in zip(rig, back, strict=True):
            assert b.lens_model == a.lens_model
            assert np.abs(a.project(X) - b.project(X)).max() < 1e-9
            assert np.abs(a.perspective_centre - b.perspective_centre).max() < 1e-9
    text = (tmp_path / "c_m.toml").read_text()
    assert 'units = "m"' in text
    # Reading a metre file as millimetres puts the cameras 1000 times nearer.
    wrong = read_anipose_toml(tmp_path / "c_m.toml", units="mm")
    assert np.allclose(wrong[1].perspective_centre * 1000, rig[1].perspective_centre)


def test_caliscope_style_matrix_rotation_and_ports(tmp_path):
    R = cv2.Rodrigues(np.array([0.2, 0.1, -0.3]))[0]
    text = (
        "[cam_0]\nport = 0\nsize = [640, 480]\nmatrix = [[500.0, 0.0, 320.0], [0.0, 500.0, "
        "240.0], [0.0, 0.0, 1.0]]\ndistortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        f"rotation = {R.tolist()}\ntranslation = [0.1, 0.0, 0.5]\n"
    )
    (tmp_path / "cs.toml").write_text(text)
    rig = read_anipose_toml(tmp_path / "cs.toml")
    assert rig.names == ("cam_0",)
    assert np.allclose(rig[0].R, R)
    assert np.allclose(rig[0].perspective_centre, -R.T @ [100.0, 0.0, 500.0])


def test_bad_toml_files(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(InputError, match="not a TOML file"):
        read_anipose_toml(p)
    p.write_text("[metadata]\nerror = 1.0\n")
    with pytest.raises(InputError, match="no camera tables"):
        read_anipose_toml(p)
    p.write_text(
        ANIPOSE.replace("size = [ 1280, 1024,]\nmatrix = [ [ 1480.0", "matrix = [ [ 1480.0")
    )
    with pytest.raises(InputError, match=r"\[cam_1\] has no 'size'"):
        read_anipose_toml(p)


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_camera_files_round_trip(tmp_path, suffix):
    cam = Camera(
        "r",
        (1000, 800),
        600.0,
        [0.1, -0.2, 0.05],
        [10.0, -5.0, -300.0],
        [510, 390],
        [0.1, -0.05, 0.01, 0.001, -0.002, 0.05, 0.01, -0.003],
        aspect_ratio=0.99,
    )
    path = write_opencv_camera(cam, tmp_path / f"cam{suffix}")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    D = fs.getNode("distortion_coefficients").mat().ravel()
    rv, tv = fs.getNode("rvec").mat(), fs.getNode("tvec").mat()
    fs.release()
    X = np.random.default_rng(3).normal(size=(25, 3)) * 30
    ref, _ = cv2.projectPoints(X, rv, tv, K, D)
    assert np.abs(ref.reshape(-1, 2) - cam.project(X)).max() < 1e-8
    back = read_opencv_camera(path)
    assert back.name == "r" and back.lens_model == "rational"
    assert np.abs(back.project(X) - cam.project(X)).max() < 1e-9


def test_opencv_sample_intrinsics_file():
    path = REAL / "left_intrinsics.yml"
    if not path.is_file():
        pytest.skip(f"real data not found at {REAL} (only present beside the dev checkout)")
    cam = read_opencv_camera(path)
    # The file's values: fx = fy = 535.916, cx = 342.283, cy = 235.571, 640 x 480.
    assert cam.image_size == (640, 480)
    assert abs(cam.principal_distance - 535.9157) < 1e-3 and cam.aspect_ratio == 1.0
    assert np.allclose(cam.principal_point, [342.2832, 235.5708], atol=1e-3)
    assert np.allclose(
        cam.opencv_intrinsics()[1],
        [-0.26637, -0.038589, 0.0017832, -0.00028122, 0.23839],
        atol=1e-5,
    )


def test_command_line_export_and_import(tmp_path, capsys):
    rig = locust_rig(distortion=True)
    calib = save_calibration(rig, tmp_path / "calib.json")
    assert cli.main(["export-calibration", str(calib), "-o", str(tmp_path / "a.toml")]) == 0
    assert (
        cli.main(["import-calibration", str(tmp_path / "a.toml"), "-o", str(tmp_path / "b.json")])
        == 0
    )
    capsys.readouterr()
    assert cli.main(["export-calibration", str(calib), "-o", str(tmp_path / "cams.yml")]) == 0
    ymls = sorted(tmp_path.glob("cams_*.yml"))
    assert len(ymls) == 4 and not (tmp_path / "cams.yml").exists()
    # The user is told that cams.yml became one file per camera, and which.
    said = capsys.readouterr().out
    assert "4 files written beside cams.yml" in said and "cams.yml itself is not written" in said
    assert all(f"wrote {p}" in said for p in ymls)
    assert cli.main(["import-calibration", *map(str, ymls), "-o", str(tmp_path / "c.json")]) == 0
    X = np.random.default_rng(4).normal(size=(10, 3)) * 10
    for other in ("b.json", "c.json"):
        back = load_calibration(tmp_path / other)
        assert np.abs(back.project(X) - rig.project(X)).max() < 1e-8
    capsys.readouterr()
    assert cli.main(["export-calibration", str(calib), "-o", str(tmp_path / "x.txt")]) == 2
    err = capsys.readouterr().err
    assert ".toml" in err and len(err.strip().splitlines()) == 1


DATA = Path(__file__).resolve().parent / "data"  # provenance: tests/data/README.md


def _file_cameras(path):
    """(name, size, K, dist, R, t) per usable camera, straight from the TOML (file units)."""
    import tomllib

    data = tomllib.loads(path.read_text())
    tables = (
        data["cameras"]
        if "cameras" in data
        else {k: v for k, v in data.items() if k.startswith("cam_")}
    )
    out = []
    for key in sorted(tables, key=lambda k: int(k.rsplit("_", 1)[-1])):
        d = tables[key]
        if d.get("ignore") or "matrix" not in d:
            continue
        R = np.asarray(d["rotation"], float)
        R = cv2.Rodrigues(R)[0] if R.shape == (3,) else R
        out.append(
            (
                d.get("name", f"cam_{d.get('cam_id', key)}"),
                tuple(d["size"]),
                np.asarray(d["matrix"], float),
                np.asarray(d["distortions"], float),
                R,
                np.asarray(d["translation"], float),
            )
        )
    return out


@pytest.mark.parametrize(
    "name,units",
    [
        ("caliscope/base_data_camera_array.toml", "m"),  # [cameras.N], Rodrigues, camera 0 ignored
        ("caliscope/post_optimization_camera_array.toml", "m"),  # [cameras.N], 3x3 rotations
        ("caliscope/4_cam_recording_config.toml", "m"),  # older config.toml: [cam_N] + settings
        ("anipose/calibration.toml", "mm"),  # aniposelib's dump, a board measured in mm
    ],
)
def test_real_caliscope_and_anipose_files(name, units, tmp_path):
    """Real files of those tools project like cv2.projectPoints with their own numbers."""
    path = DATA / name
    skipped: list[str] = []
    rig = read_anipose_toml(path, units=units, skipped=skipped)
    ref = _file_cameras(path)
    assert rig.names == tuple(r[0] for r in ref)
    if "base_data" in name:
        assert skipped == ["cam_0: marked ignore in caliscope"] and rig.names[0] == "cam_1"
    mm = {"m": 1000.0, "mm": 1.0}[units]
    rng = np.random.default_rng(4)
    for cam, (nm, size, K, dist, R, t) in zip(rig.cameras, ref, strict=True):
        assert cam.image_size == size
        # The centre in mm: -R^T t in the file's unit, scaled.
        assert np.allclose(cam.perspective_centre, -R.T @ t * mm, atol=1e-6 * mm)
        # Points in front of the camera (its frame: 0.5-2 m or 500-2000 mm, inside the image).
        z = rng.uniform(0.5, 2.0, 40) * (1000.0 / mm)
        uv0 = rng.uniform([0.1 * size[0], 0.1 * size[1]], [0.9 * size[0], 0.9 * size[1]], (40, 2))
        xc = np.column_stack([(uv0 - K[:2, 2]) / np.diag(K)[:2] * z[:, None], z])
        Xw = (xc - t) @ R  # R^T (x_cam - t), file units
        want = cv2.projectPoints(Xw, cv2.Rodrigues(R)[0], t, K, dist)[0].reshape(-1, 2)
        got = cam.project(Xw * mm)
        assert np.max(np.abs(got - want)) < 1e-6, nm  # measured <= 2e-12 px
    with pytest.raises(InputError, match="no usable camera"):
        bad = DATA / "caliscope" / "base_data_camera_array.toml"
        text = bad.read_text().replace("ignore = false", "ignore = true")
        tmp = tmp_path / "all_ignored.toml"
        tmp.write_text(text)
        read_anipose_toml(tmp)


def test_command_line_leaves_out_ignored_caliscope_cameras(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert (
        cli.main(
            [
                "import-calibration",
                str(DATA / "caliscope" / "base_data_camera_array.toml"),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert "left out cam_0: marked ignore in caliscope" in capsys.readouterr().err
    assert load_calibration(out).names == ("cam_1", "cam_2", "cam_3", "cam_4")
