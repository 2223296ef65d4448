"""caliscope's `xy_<BOARD>.csv` read directly by `calibrate --points` (issue 24).

The real file (tests/data/caliscope/post_optimization_xy_CHARUCO.csv, provenance in
tests/data/README.md): 4 cameras, 57 sync indices, a ChArUco board's 12 inner corners at
54 mm (obj_loc in metres, as caliscope writes).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.calibration.points_table import is_caliscope_xy, read_caliscope_xy
from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.io.interchange import read_anipose_toml

DATA = Path(__file__).parent / "data" / "caliscope"
XY = DATA / "post_optimization_xy_CHARUCO.csv"


def test_reader_takes_the_board_from_obj_loc():
    assert is_caliscope_xy(XY)
    obs, desc = read_caliscope_xy(XY, [(1280, 720)])
    assert obs.camera_names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert obs.n_instants == 57 and obs.n_points == 12
    # Metres detected (the board is 0.16 units across) and converted to mm; the corners
    # fill a 4 x 3 lattice at 54 mm, kept for the validation's spacing.
    assert desc["units"] == "m" and desc["units_detected"]
    assert obs.grid_shape == (4, 3)
    assert np.allclose(np.diff(np.unique(obs.points[:, 0])), 54.0)
    assert np.allclose(np.diff(np.unique(obs.points[:, 1])), 54.0)
    assert int(obs.seen.sum()) == 2175  # every row of the file
    # The first row: sync 35, cam 0, keypoint 0 at obj (0.054, 0.054) m, the lattice's origin.
    assert np.allclose(obs.uv[0, 0, 0], [577.268311, 305.517639])
    assert np.allclose(obs.points[0], [54.0, 54.0, 0.0])


def test_reader_errors_name_the_line(tmp_path):
    head = "sync_index,cam_id,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y,obj_loc_z\n"
    f = tmp_path / "xy_BOARD.csv"
    f.write_text(head + "0,0,0,10,10,0,0,0\n0,0,1,20,10,0.05,0,0\n1,0,1,20,10,0.06,0,0\n")
    assert is_caliscope_xy(f)  # the older point_id column
    with pytest.raises(InputError, match="line 4: point 1 has another obj_loc"):
        read_caliscope_xy(f, [(640, 480)])
    f.write_text(head + "0,0,0,10,10,0,0,0\n0,0,0,11,10,0,0,0\n0,0,1,20,10,0.05,0,0\n")
    with pytest.raises(InputError, match="line 3: .*listed twice"):
        read_caliscope_xy(f, [(640, 480)])
    f.write_text(head + "0,0,0,10,10,0,0,0\n0,0,1,20,10,0.05,0,0.01\n")
    with pytest.raises(InputError, match="flat"):
        read_caliscope_xy(f, [(640, 480)])
    f.write_text(head.replace("img_loc_y,", "") + "0,0,0,10,0,0,0\n")
    assert not is_caliscope_xy(f)


@pytest.mark.slow
def test_calibrate_points_reads_it_with_defaults(tmp_path, capsys):
    out = tmp_path / "cs.json"
    code = main(
        ["calibrate", "--points", str(XY), "--image-size", "1280x720", "-o", str(out), "-q"]
    )
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())["report"]
    assert rep["input"]["kind"] == "caliscope xy" and rep["input"]["units"] == "m"
    assert len(rep["model"]["selection"]) == 4
    # Held-out boards triangulated corner by corner: the 54 mm spacing to within 3 standard
    # errors (measured -1052 ppm, standard error 1070 ppm: a printed board, 12 corners).
    v = rep["validation"]
    assert abs(v["scale_error_ppm"]) < 3 * 1e6 * v["mean_spacing_sem_mm"] / 54 + 100
    # Against caliscope's own rig of the same session (its intrinsics from a separate
    # recording, its extrinsics adjusted on these very detections), scored the same way:
    # every detection, each (sync index, corner) triangulated freely from the cameras that
    # saw it, per-camera RMS reprojection error. Measured: ours 1.104/1.777/1.568/1.401 px,
    # caliscope's 1.182/1.852/1.775/1.408 (before the edge views were kept:
    # 1.196/2.169/1.659/1.404).
    theirs = read_anipose_toml(DATA / "post_optimization_camera_array.toml", units="m")
    ours = load_calibration(out)
    ref = _free_triangulation_rms(theirs)
    assert np.allclose(ref, [1.182, 1.852, 1.775, 1.408], atol=0.001)
    mine = _free_triangulation_rms(ours)
    assert np.all(mine < ref), (mine, ref)


def _free_triangulation_rms(rig) -> np.ndarray:
    with XY.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    keys = sorted({(int(r["sync_index"]), int(r["keypoint_id"])) for r in rows})
    at = {k: j for j, k in enumerate(keys)}
    uv = np.full((4, len(keys), 2), np.nan)
    for r in rows:
        j = at[(int(r["sync_index"]), int(r["keypoint_id"]))]
        uv[int(r["cam_id"]), j] = float(r["img_loc_x"]), float(r["img_loc_y"])
    cams = CameraRig([rig[f"cam_{k}"] for k in range(4)])
    _, rpe = cams.triangulate(uv[:, np.isfinite(uv[..., 0]).sum(0) >= 2])
    assert np.isfinite(rpe).sum() == len(rows)  # every detection is scored
    return np.sqrt(np.nanmean(rpe**2, axis=1))
