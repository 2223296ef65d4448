"""DLTdv8-compatible CSV export/import and the pixel-convention conversion."""

import numpy as np
import pytest

from wingdigitizer.digitize import PointDef, Provenance, Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.dltdv import (
    dltdv_residual,
    export_dltdv,
    from_dltdv,
    import_xypts,
    read_offsets,
    read_xypts,
    to_dltdv,
    write_xypts,
)
from wingdigitizer.synthetic import add_pixel_noise, locust_rig, random_points_in_volume, rig_volume


def test_pixel_convention_upper_left_dltdv8():
    xy = np.array([[[0.0, 0.0], [1023.0, 511.0], [-0.5, -0.5]]])  # (1 camera, 3 points, 2)
    d = to_dltdv(xy)
    np.testing.assert_array_equal(d, [[[1.0, 1.0], [1024.0, 512.0], [0.5, 0.5]]])
    np.testing.assert_array_equal(from_dltdv(d), xy)


def test_pixel_convention_lower_left_dltdv7_argus():
    H = 512
    xy = np.array([[[0.0, 0.0], [10.0, H - 1.0], [3.25, 100.75]]])
    d = to_dltdv(xy, origin="lower-left", image_heights=[H])
    # top-left pixel centre -> (1, H); bottom-left pixel centre -> (1, 1)
    np.testing.assert_array_equal(d[0, 0], [1.0, H])
    np.testing.assert_array_equal(d[0, 1], [11.0, 1.0])
    np.testing.assert_allclose(from_dltdv(d, origin="lower-left", image_heights=[H]), xy)
    with pytest.raises(InputError, match="height"):
        to_dltdv(xy, origin="lower-left")
    with pytest.raises(InputError, match="origin"):
        to_dltdv(xy, origin="bottom")


def test_residual_is_dltdvs_formula():
    rpe = np.array([[3.0, 1.0, np.nan], [4.0, np.nan, np.nan], [np.nan, 2.0, 5.0]])
    res = dltdv_residual(rpe)
    np.testing.assert_allclose(res[0], np.sqrt((9 + 16) / (2 * 2 - 3)))
    np.testing.assert_allclose(res[1], np.sqrt((1 + 4) / 1))
    assert np.isnan(res[2])


def calibrated_session(n_frames=8, seed=0):
    rig = locust_rig()
    rng = np.random.default_rng(seed)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(n_frames * 3, centre=centre, radius=radius / 2, rng=rng)
    uv = add_pixel_noise(rig.project(X.reshape(n_frames, 3, 3)), 0.3, rng)
    s = Session.from_rig(
        rig,
        n_frames,
        frame_offsets=[0, 3, -2, 1],
        points=[
            PointDef("tip", "hindwing"),
            PointDef("base, left", "hindwing"),
            PointDef("head", "body"),
        ],
    )
    keep = rng.random(uv.shape[:3]) > 0.25
    c, f, p = np.nonzero(keep)
    s.set_many(p, c, f, uv[c, f, p], provenance="manual")
    return s


def test_export_files_and_headers(tmp_path):
    s = calibrated_session()
    files = export_dltdv(s, tmp_path / "trial01_")
    assert {k: v.name for k, v in files.items()} == {
        "xypts": "trial01_xypts.csv",
        "offsets": "trial01_offsets.csv",
        "xyzpts": "trial01_xyzpts.csv",
        "xyzres": "trial01_xyzres.csv",
        "pointnames": "trial01_pointnames.csv",
    }
    lines = files["xypts"].read_text().splitlines()
    assert lines[0].split(",")[:6] == [
        "pt1_cam1_X",
        "pt1_cam1_Y",
        "pt1_cam2_X",
        "pt1_cam2_Y",
        "pt1_cam3_X",
        "pt1_cam3_Y",
    ]
    assert len(lines[0].split(",")) == 3 * 4 * 2 and len(lines) == 1 + s.n_frames
    assert "NaN" in files["xypts"].read_text()
    # first row, point 1 camera 1, is our pixel + 1 (DLTdv8 convention)
    row1 = lines[1].split(",")
    if np.isfinite(s.xy[0, 0, 0, 0]):
        assert float(row1[0]) == s.xy[0, 0, 0, 0] + 1 and float(row1[1]) == s.xy[0, 0, 0, 1] + 1
    assert files["xyzpts"].read_text().splitlines()[0].startswith("pt1_X,pt1_Y,pt1_Z,pt2_X")
    assert files["xyzres"].read_text().splitlines()[0] == "pt1_dltres,pt2_dltres,pt3_dltres"
    off = files["offsets"].read_text().splitlines()
    assert off[0] == "cam1_offset,cam2_offset,cam3_offset,cam4_offset"
    assert len(off) == 1 + s.n_frames and off[1] == "0.0,3.0,-2.0,1.0"
    # 3D and residuals are the session's results
    results = s.results()
    xyz = np.genfromtxt(files["xyzpts"], delimiter=",", skip_header=1)
    np.testing.assert_array_equal(xyz.reshape(s.n_frames, 3, 3), results.X)
    res = np.genfromtxt(files["xyzres"], delimiter=",", skip_header=1)
    np.testing.assert_allclose(res, dltdv_residual(results.rpe))


@pytest.mark.parametrize("origin", ["upper-left", "lower-left"])
def test_round_trip_into_a_new_session(tmp_path, origin):
    s = calibrated_session(seed=4)
    export_dltdv(s, tmp_path / "t-", origin=origin)
    t = Session.from_rig(s.calibration, s.n_frames)
    n = import_xypts(t, tmp_path / "t-xypts.csv", origin=origin)
    assert n == s.n_observations()
    assert t.points == s.points  # names and groups from the pointnames sidecar
    # repr() floats are exact; only the +1 / -1 shift rounds (last bit)
    np.testing.assert_array_equal(np.isnan(t.xy), np.isnan(s.xy))
    np.testing.assert_allclose(t.xy, s.xy, rtol=0, atol=1e-9)
    assert np.all(t.provenance[np.isfinite(t.xy[..., 0])] == Provenance.IMPORTED)
    np.testing.assert_array_equal(t.frame_offsets, s.frame_offsets)
    assert t.undo_label == "Import t-xypts.csv"
    t.undo()
    assert t.n_points == 0 and t.n_observations() == 0


def test_import_without_names_and_into_existing_points(tmp_path):
    xy = np.full((2, 5, 2, 2), np.nan)
    xy[0, 1, 0] = (10.0, 20.0)
    xy[1, 4, 1] = (30.0, 40.0)
    write_xypts(tmp_path / "a_xypts.csv", xy)
    s = Session(2, 5, points=["pt2"])
    s.place("pt2", 0, 0, (1.0, 1.0))
    assert import_xypts(s, tmp_path / "a_xypts.csv") == 2
    assert s.point_names == ("pt2", "pt1")
    assert s.observation("pt1", 0, 1).xy == (10.0, 20.0)
    assert s.observation("pt2", 1, 4).xy == (30.0, 40.0)
    assert s.observation("pt2", 0, 0).xy == (1.0, 1.0)  # NaN cells leave data alone
    t = Session(2, 5, points=["tip", "base"])
    import_xypts(t, tmp_path / "a_xypts.csv", point_names=["tip", "base"])
    assert t.observation("tip", 0, 1).xy == (10.0, 20.0) and t.n_points == 2
    # a plain DLTdv8 file (pt1, pt2) into a session with as many points, none of those
    # names: point k is the session's k-th point (as DLTdv8 reads it), nothing duplicated
    u = Session(2, 5, points=["tip", "base"])
    assert import_xypts(u, tmp_path / "a_xypts.csv") == 2
    assert u.point_names == ("tip", "base")
    assert u.observation("base", 1, 4).xy == (30.0, 40.0)
    v = Session(2, 5, points=["tip", "base", "root"])  # other count: the file's points are new
    import_xypts(v, tmp_path / "a_xypts.csv")
    assert v.point_names == ("tip", "base", "root", "pt1", "pt2")


def test_read_argus_style_header(tmp_path):
    p = tmp_path / "argus-xypts.csv"
    p.write_text(
        "wingtip_cam_1_x,wingtip_cam_1_y,wingtip_cam_2_x,wingtip_cam_2_y\n11,21,NaN,NaN\n,,5,6\n",
        encoding="utf-8",
    )
    d = read_xypts(p, origin="lower-left", image_heights=[100, 200])
    assert d.labels == ("wingtip",)
    np.testing.assert_array_equal(d.xy[0, 0, 0], (10.0, 79.0))
    np.testing.assert_array_equal(d.xy[1, 1, 0], (4.0, 194.0))
    assert np.isnan(d.xy[1, 0, 0]).all() and np.isnan(d.xy[0, 1, 0]).all()


def test_import_errors_name_the_file(tmp_path):
    xy = np.full((3, 4, 1, 2), np.nan)
    xy[2, 3, 0] = (5.0, 5.0)
    p = write_xypts(tmp_path / "x_xypts.csv", xy)
    with pytest.raises(InputError, match="3 cameras, the session 2") as ei:
        import_xypts(Session(2, 4), p)
    assert str(p) in str(ei.value)
    with pytest.raises(InputError, match="only 2 frames"):
        import_xypts(Session(3, 2), p)
    bad = tmp_path / "bad_xypts.csv"
    bad.write_text("pt1_cam1_X,pt1_cam1_Y\n1,abc\n", encoding="utf-8")
    with pytest.raises(InputError, match="'abc' is not a number"):
        read_xypts(bad)
    half = tmp_path / "half_xypts.csv"
    half.write_text("pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X\n1,2,3\n", encoding="utf-8")
    with pytest.raises(InputError, match="lacks"):
        read_xypts(half)
    other = tmp_path / "other.csv"
    other.write_text("frame,x,y\n1,2,3\n", encoding="utf-8")
    with pytest.raises(InputError, match="not an xypts column"):
        read_xypts(other)
    off = tmp_path / "o_offsets.csv"
    off.write_text("cam1_offset,cam2_offset\n0,1.5\n", encoding="utf-8")
    with pytest.raises(InputError, match="sub-frame"):
        read_offsets(off)


def test_export_uncalibrated_writes_2d_only(tmp_path):
    s = Session(2, 3, points=["a"])
    s.place("a", 1, 2, (7.0, 8.0))
    files = export_dltdv(s, tmp_path / "u_", point_names=False)
    assert set(files) == {"xypts", "offsets"}
    assert read_xypts(files["xypts"]).xy[1, 2, 0].tolist() == [7.0, 8.0]


def test_exported_xypts_agree_with_exported_dlt_coefficients():
    from wingdigitizer.io.dlt import camera_to_dlt, dlt_project

    rig = locust_rig()
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(20, centre=centre, radius=radius, rng=np.random.default_rng(1))
    uv_d = to_dltdv(rig.project(X))  # default origin
    for k, cam in enumerate(rig.cameras):
        np.testing.assert_allclose(dlt_project(camera_to_dlt(cam), X), uv_d[k], atol=1e-6)


def test_lower_left_xypts_agree_with_exported_dlt_coefficients():
    from wingdigitizer.io.dlt import camera_to_dlt, dlt_project

    rig = locust_rig()
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(20, centre=centre, radius=radius, rng=np.random.default_rng(1))
    uv_d = to_dltdv(
        rig.project(X), origin="lower-left", image_heights=[c.image_size[1] for c in rig.cameras]
    )
    for k, cam in enumerate(rig.cameras):
        np.testing.assert_allclose(
            dlt_project(camera_to_dlt(cam, origin="lower-left"), X), uv_d[k], atol=1e-6
        )
