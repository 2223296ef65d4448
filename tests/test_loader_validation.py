"""Damaged and absurd files fail cleanly or open repaired (issue 8, items 2, 4, 6 and 7).

Each case is one of the issue's: a wrong-typed or absurd field is one
`InputError` naming the file and the field, never a traceback, a NaN that
travels on, or a ``MemoryError``; a damaged view state or unknown code is
repaired with a warning and the points still open.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import h5py
import numpy as np
import pytest

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import load_calibration, rig_to_dict, save_calibration
from wingdigitizer.io.project import close_project, load_project, save_project
from wingdigitizer.synthetic import locust_rig


@pytest.fixture
def project(tmp_path) -> Path:
    s = Session.from_rig(locust_rig(), 5, points=["a", "b"])
    s.place("a", 0, 1, (100.0, 200.0))
    s.place("b", 2, 3, (300.0, 400.0))
    s.update_view_state(gui={"current_frame": 2})
    p = tmp_path / "p.wdproj"
    save_project(s, p)
    close_project(s)
    return p


def _edit(path: Path, fn) -> None:
    with h5py.File(path, "r+") as h:
        fn(h)


def _load(path: Path) -> Session:
    s = load_project(path)
    close_project(s)
    return s


# ---------------------------------------------------- item 4: wrong-typed metadata
@pytest.mark.parametrize(
    "key, value, field",
    [
        ("n_cameras", "abc", "n_cameras"),
        ("n_cameras", 2.5, "n_cameras"),
        ("n_frames", -3, "n_frames"),
        ("rpe_threshold_px", "high", "rpe_threshold_px"),
        ("rpe_threshold_px", np.inf, "rpe_threshold_px"),
        ("fps", -10.0, "fps"),
        ("revision", "x", "revision"),
        ("schema_version", "one", "schema_version"),
    ],
)
def test_wrong_typed_meta_is_one_clear_error(project, key, value, field):
    _edit(project, lambda h: h["meta"].attrs.__setitem__(key, value))
    with pytest.raises(InputError, match=field) as info:
        _load(project)
    assert str(project) in str(info.value)


def test_numeric_camera_names_are_one_clear_error(project):
    def numeric(h):
        del h["meta/camera_names"]
        h["meta"].create_dataset("camera_names", data=np.arange(4))

    _edit(project, numeric)
    with pytest.raises(InputError, match="camera_names must be a list of text"):
        _load(project)


def test_deep_calibration_json_in_the_project_is_one_clear_error(project):
    deep = "[" * 100_000 + "]" * 100_000
    _edit(project, lambda h: h["calibration"].attrs.__setitem__("json", deep))
    with pytest.raises(InputError, match="calibration stored in the project.*nested"):
        _load(project)


def test_unknown_provenance_and_review_codes_are_repaired_with_a_warning(project):
    def codes(h):
        prov = h["observations/provenance"][()]
        prov[0, 1, 0] = 200
        h["observations/provenance"][...] = prov
        rev = h["observations/review"][()]
        rev[2, 3, 1] = 77
        h["observations/review"][...] = rev

    _edit(project, codes)
    s = _load(project)
    obs = s.observation("a", 0, 1)
    assert obs.xy == (100.0, 200.0) and obs.provenance == Provenance.IMPORTED
    assert s.observation("b", 2, 3).review == Review.UNREVIEWED
    text = " ".join(s.load_warnings)
    assert "unknown provenance codes (e.g. 200)" in text and "unknown review codes" in text


def test_absurd_positions_are_dropped_with_a_warning(project):
    def absurd(h):
        xy = h["observations/xy"][()]
        xy[1, 0, 0] = (1e300, 5.0)
        h["observations/xy"][...] = xy

    _edit(project, absurd)
    s = _load(project)
    assert s.observation("a", 1, 0).xy is None and s.observation("a", 0, 1).xy is not None
    assert any("impossible positions" in w for w in s.load_warnings)


# ------------------------------------------------- item 2: the view state (model side)
@pytest.mark.parametrize("text", ["[1]", '"just text"', "{bad json", "[" * 50_000])
def test_damaged_view_state_is_reset_and_the_points_open(project, text):
    _edit(project, lambda h: h["view_state"].attrs.__setitem__("json", text))
    s = _load(project)
    assert s.view_state == {} and s.observation("a", 0, 1).xy == (100.0, 200.0)
    assert any("view state" in w for w in s.load_warnings)


# -------------------------------------------------- items 6 and 7: calibration files
def _calib(tmp_path, mutate) -> Path:
    d = rig_to_dict(locust_rig())
    mutate(d["cameras"][1])
    p = tmp_path / "c.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("rotation_rodrigues", [1e300, 0, 0], "rotation_rodrigues is a rotation of 1e"),
        ("principal_distance", 1e308, "principal_distance"),
        ("image_size", [1e30, 512], "image_size width must be between 1 and 100000"),
        ("image_size", [1024.5, 512], "image_size width must be a whole number"),
        ("image_size", ["1024", 512], "image_size width must be a whole number"),
        ("perspective_centre", [0, 0, 1e200], "perspective_centre"),
        ("aspect_ratio", 0.0, "aspect_ratio"),
    ],
)
def test_absurd_camera_fields_name_the_field(tmp_path, field, value, match):
    p = _calib(tmp_path, lambda c: c.__setitem__(field, value))
    with pytest.raises(InputError, match=match) as info:
        load_calibration(p)
    assert str(p) in str(info.value) and "camera 2" in str(info.value)


def test_deep_calibration_json_is_one_clear_error(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="nested"):
        load_calibration(p)
    d = rig_to_dict(locust_rig())
    d["report"] = {"x": json.loads("[" * 200 + "]" * 200)}
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="nested more than 64"):
        load_calibration(p)


@pytest.mark.skipif(os.name != "posix", reason="POSIX modes")
def test_calibration_file_modes_follow_the_umask_and_the_existing_file(tmp_path):
    old = os.umask(0o022)
    try:
        p = tmp_path / "c.json"
        save_calibration(locust_rig(), p)
        assert stat.S_IMODE(p.stat().st_mode) == 0o644  # was always 0o600
        os.chmod(p, 0o664)
        save_calibration(locust_rig(), p)
        assert stat.S_IMODE(p.stat().st_mode) == 0o664  # was reset to 0o600
    finally:
        os.umask(old)


# ------------------------------------------------------------- item 6: DLT and DLTdv
def test_dlt_import_refuses_absurd_cameras_and_image_sizes(tmp_path):
    from wingdigitizer.io.dlt import load_dlt_rig, save_dlt_coefficients

    p = tmp_path / "dlt.csv"
    save_dlt_coefficients(locust_rig(), p)
    sizes = [c.image_size for c in locust_rig().cameras]
    with pytest.raises(InputError, match="image size of camera 1 width must be between"):
        load_dlt_rig(p, [(10**9, 512)] + sizes[1:])
    rows = p.read_text().splitlines()
    rows[0] = "1e300," + rows[0].split(",", 1)[1]
    p.write_text("\n".join(rows))
    with pytest.raises(InputError) as info:
        load_dlt_rig(p, sizes)
    assert str(p) in str(info.value)
    p.write_text("\n".join(["1,2"] * 10 + ["1"]))
    with pytest.raises(InputError, match="different numbers of columns"):
        load_dlt_rig(p, sizes[:2])


def test_export_dlt_never_writes_a_nan_column(tmp_path):
    from wingdigitizer.geometry.camera import Camera
    from wingdigitizer.geometry.rig import CameraRig
    from wingdigitizer.io.dlt import save_dlt_coefficients

    cam = locust_rig()[0]
    # A camera at its own object point: P's last coefficient is 0, the DLT divides by it.
    bad = Camera("bad", cam.image_size, cam.principal_distance, np.zeros(3), np.zeros(3))
    with pytest.raises(InputError, match="not finite"):
        save_dlt_coefficients(CameraRig([cam, bad]), tmp_path / "x.csv")
    assert not (tmp_path / "x.csv").exists()


def test_dltdv_offsets_and_truncated_rows(tmp_path):
    from wingdigitizer.io.dltdv import read_offsets, read_xypts

    off = tmp_path / "t_offsets.csv"
    off.write_text("cam1_offset,cam2_offset\n0,1e30\n")  # was INT64_MIN
    with pytest.raises(InputError, match="'1e30' is out of range"):
        read_offsets(off)
    off.write_text("cam1_offset,cam2_offset\n0,5e9\n")
    with pytest.raises(InputError, match="offsets of more than 10000000 frames"):
        read_offsets(off)
    xy = tmp_path / "t_xypts.csv"
    xy.write_text("pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,3,4\n5,6\n")
    with pytest.raises(InputError, match="line 3 has 2 values but the header 4"):
        read_xypts(xy)
    xy.write_text("pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,3,4,\n5,6,NaN,\n")
    assert read_xypts(xy).xy.shape == (2, 2, 1, 2)  # trailing commas / empty cells are fine


def test_points_table_index_outside_the_grid_fails_before_allocating(tmp_path):
    from wingdigitizer.calibration.points_table import read_points_table

    p = tmp_path / "pts.csv"
    p.write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\nc1,i1,1000000,3,5,5\n")
    with pytest.raises(InputError, match=r"line 3: point \(1000000, 3\) is outside the 5x5"):
        read_points_table(p, [(100, 100)], pitch=1.0, grid_shape=(5, 5))
    with pytest.raises(InputError, match="line 3: row and col must be below"):
        read_points_table(p, [(100, 100)], pitch=1.0)  # no --grid: still no 7 TiB
    p.write_text(
        "camera,instant,row,col,x,y\n" + "".join(f"c1,i{i},9999,9999,1,1\n" for i in range(3))
    )
    with pytest.raises(InputError, match="more than"):
        read_points_table(p, [(100, 100)], pitch=1.0)


# ----------------------------------------------------------------- item 7: the rig
def test_rig_refuses_negative_sigma_and_unknown_cameras():
    rig = locust_rig()
    uv = rig.project(np.array([[0.0, 0.0, 0.0]]) + rig_centre(rig))
    with pytest.raises(InputError, match="sigma"):
        rig.reconstruct(uv, sigma=-1)
    with pytest.raises(InputError, match="sigma"):
        rig.reconstruct(uv, sigma=np.nan)
    with pytest.raises(InputError, match="no camera named 'nope'"):
        rig.epipolar_curve("nope", (1.0, 2.0), 1)
    with pytest.raises(KeyError):  # still a KeyError for dictionary-style callers
        rig["nope"]
    with pytest.raises(InputError, match="index below 4"):
        rig.epipolar_curve(0, (1.0, 2.0), 9)


def rig_centre(rig) -> np.ndarray:
    from wingdigitizer.synthetic import rig_volume

    return np.asarray(rig_volume("locust")[0], float)
