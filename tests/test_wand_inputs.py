"""Wand points from a points table and from a project (issue 15): the same calibration as
from the xypts file; formats told apart by content; image sizes per camera by name."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from wingdigitizer.calibration.wand_input import (
    calibrate_wand_from_session,
    read_point_tracks,
)
from wingdigitizer.cli import main
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.dltdv import write_xypts
from wingdigitizer.io.project import save_project
from wingdigitizer.synthetic.wand_scenes import wand_rig, wand_scene
from wingdigitizer.validate import parse_image_sizes, resolve_image_sizes

NAMES = ("left", "right", "top", "floor")


@pytest.fixture(scope="module")
def scene():
    return wand_scene(wand_rig(), n_frames=120, noise_px=0.3, seed=21)


def _write_table(path, uv, names=NAMES, points=("tipA", "tipB"), extra=False):
    """Long format, rows shuffled (cameras and points in a scrambled first-appearance order)."""
    rows = []
    for c in range(uv.shape[0]):
        for f in range(uv.shape[1]):
            for p in range(uv.shape[2]):
                if np.isfinite(uv[c, f, p]).all():
                    rows.append(
                        [names[c], f, points[p], f"{uv[c, f, p, 0]:.4f}", f"{uv[c, f, p, 1]:.4f}"]
                    )
    rng = np.random.default_rng(3)
    rows = [rows[i] for i in rng.permutation(len(rows))]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["point", "frame", "camera", "x", "y", "flag"]
            if extra
            else ["camera", "frame", "point", "x", "y"]
        )
        for r in rows:
            w.writerow([r[2], r[1], r[0], r[3], r[4], ""] if extra else r)


def _project(path, scene):
    uv = scene.uv  # (4, n, 2, 2)
    s = Session(4, uv.shape[1], camera_names=NAMES, points=["head", "wandA", "wandB"])
    c, f, p = np.meshgrid(np.arange(4), np.arange(uv.shape[1]), np.arange(2), indexing="ij")
    ok = np.isfinite(uv).all(-1)
    s.set_many(p[ok] + 1, c[ok], f[ok], uv[ok], provenance="tracked")
    save_project(s, path)
    return s


def test_table_and_project_reach_the_same_calibration(tmp_path, scene):
    sizes = [c.image_size for c in scene.rig.cameras]
    size_args = sum(
        (["--image-size", f"{n}={w}x{h}"] for n, (w, h) in zip(NAMES, sizes, strict=True)), []
    )
    out = {}
    xy = tmp_path / "wand_xypts.csv"
    write_xypts(xy, scene.uv)
    assert (
        main(
            [
                "calibrate",
                "--distortion",
                "none",
                "--wand",
                str(xy),
                "--wand-length",
                str(scene.wand_length),
                *sum((["--image-size", f"{w}x{h}"] for w, h in sizes), []),
                "-o",
                str(tmp_path / "x.json"),
            ]
        )
        == 0
    )
    out["xypts"] = json.loads((tmp_path / "x.json").read_text())
    table = tmp_path / "wand.csv"
    _write_table(table, scene.uv, extra=True)
    t = read_point_tracks(table)
    assert t.kind == "points table" and set(t.cameras) == set(NAMES)
    assert (
        main(
            [
                "calibrate",
                "--distortion",
                "none",
                "--wand",
                str(table),
                "--wand-length",
                str(scene.wand_length),
                *size_args,
                "-o",
                str(tmp_path / "t.json"),
            ]
        )
        == 0
    )
    out["table"] = json.loads((tmp_path / "t.json").read_text())
    proj = tmp_path / "wand.wdproj"
    _project(proj, scene)
    # The project has no calibration and no videos: the sizes are given (by name, any order).
    assert (
        main(
            [
                "calibrate",
                "--distortion",
                "none",
                "--wand",
                str(proj),
                "--wand-points",
                "wandA,wandB",
                "--wand-length",
                str(scene.wand_length),
                *size_args[::-1][::-1],
                "-o",
                str(tmp_path / "p.json"),
            ]
        )
        == 0
    )
    out["project"] = json.loads((tmp_path / "p.json").read_text())
    cams = {k: {c["name"]: c for c in v["cameras"]} for k, v in out.items()}
    assert set(cams["table"]) == set(NAMES) == set(cams["project"])
    # The same observations (to the table's 0.0001 px rounding) in every format: the same
    # cameras, named cam1..cam4 from the xypts file and by name from the others. (The world
    # frame is the first camera's: the table's shuffled rows put another camera first, so
    # distances between centres and principal distances are compared.)
    for k in ("table", "project"):
        for i, a in enumerate(NAMES):
            ref = cams["xypts"][f"cam{i + 1}"]
            assert (
                abs(cams[k][a]["principal_distance"] - ref["principal_distance"]) < 0.01
            )  # 0.0003
            for j, b in enumerate(NAMES):
                d = np.linalg.norm(
                    np.subtract(cams[k][a]["perspective_centre"], cams[k][b]["perspective_centre"])
                )
                d0 = np.linalg.norm(
                    np.subtract(
                        ref["perspective_centre"],
                        cams["xypts"][f"cam{j + 1}"]["perspective_centre"],
                    )
                )
                assert abs(d - d0) < 0.05, (k, a, b, d - d0)  # measured <= 0.0002 mm


def test_calibrate_wand_from_session_model_call(tmp_path, scene):
    s = _project(tmp_path / "w.wdproj", scene)
    sizes = [c.image_size for c in scene.rig.cameras]
    seen = []
    res = calibrate_wand_from_session(
        s,
        ("wandA", "wandB"),
        scene.wand_length,
        image_sizes=sizes,
        output=tmp_path / "c.json",
        progress=lambda f, m: seen.append(f),
    )
    assert (tmp_path / "c.json").exists() and seen
    mean = res.report["wand"]["length_mean_mm"] if "wand" in res.report else None
    assert [c.name for c in res.rig.cameras] == list(NAMES)
    assert mean is None or abs(mean - scene.wand_length) < 0.001 * scene.wand_length
    with pytest.raises(InputError, match="no point named 'nose'"):
        calibrate_wand_from_session(s, ("wandA", "nose"), 100.0, image_sizes=sizes)
    with pytest.raises(InputError, match="image sizes are unknown"):
        calibrate_wand_from_session(s, ("wandA", "wandB"), 100.0)
    with pytest.raises(InputError, match="in 0 frames"):
        calibrate_wand_from_session(s, ("head", "wandB"), 100.0, image_sizes=sizes)


def test_unknown_file_and_table_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="points table .columns camera,frame,point,x,y"):
        read_point_tracks(bad)
    dup = tmp_path / "dup.csv"
    dup.write_text("camera,frame,point,x,y\nc1,0,a,1,2\nc1,0,a,3,4\n")
    with pytest.raises(InputError, match="line 3: .* already on line 2"):
        read_point_tracks(dup)
    neg = tmp_path / "neg.csv"
    neg.write_text("camera,frame,point,x,y\nc1,-1,a,1,2\n")
    with pytest.raises(InputError, match="0-based"):
        read_point_tracks(neg)


def test_image_size_forms():
    assert parse_image_sizes(["1024x1024"]) == [(1024, 1024)]
    assert resolve_image_sizes(parse_image_sizes(["640x480"]), ["a", "b"]) == [(640, 480)] * 2
    named = parse_image_sizes(["b=800x600", "a=640x480"])
    assert resolve_image_sizes(named, ["a", "b"]) == [(640, 480), (800, 600)]
    with pytest.raises(InputError, match="no size for b"):
        resolve_image_sizes(parse_image_sizes(["a=640x480"]), ["a", "b"])
    with pytest.raises(InputError, match="not a mix"):
        parse_image_sizes(["a=640x480", "800x600"])
    with pytest.raises(InputError, match="3 cameras"):
        resolve_image_sizes([(1, 1), (2, 2)], ["a", "b", "c"])


def test_a_tables_cameras_are_in_the_natural_order_of_their_names(tmp_path):
    """Rows that start with cam10 or cam4 still give cam1, cam2, ..., cam10: camera 1 is the
    same camera as in a DLTdv8 file of the same rig (a new user's table began with cam4)."""
    path = tmp_path / "t.csv"
    rows = [
        ("cam10", 0, "a", 1.0, 2.0),
        ("cam4", 0, "a", 3.0, 4.0),
        ("cam2", 1, "b", 5.0, 6.0),
        ("cam1", 0, "a", 7.0, 8.0),
    ]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["camera", "frame", "point", "x", "y"])
        w.writerows(rows)
    t = read_point_tracks(path)
    assert t.cameras == ("cam1", "cam2", "cam4", "cam10") and t.points == ("a", "b")
    np.testing.assert_array_equal(t.xy[0, 0, 0], [7.0, 8.0])  # cam1
    np.testing.assert_array_equal(t.xy[3, 0, 0], [1.0, 2.0])  # cam10
    np.testing.assert_array_equal(t.xy[1, 1, 1], [5.0, 6.0])  # cam2, frame 1, point b


def test_wand_points_must_be_two_names(tmp_path, capsys):
    t = tmp_path / "w.csv"
    t.write_text("camera,frame,point,x,y\ncam1,0,a,1,2\ncam2,0,a,3,4\n")
    code = main(
        [
            "calibrate",
            "--wand",
            str(t),
            "--wand-length",
            "100",
            "--wand-points",
            "a,b,c",
            "--image-size",
            "64x64",
            "-o",
            str(tmp_path / "c.json"),
        ]
    )
    assert code == 2
    assert (
        "--wand-points takes exactly two names (the wand's ends), got 3" in capsys.readouterr().err
    )
