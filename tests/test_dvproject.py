"""DLTdv8 project files and easyWand files, built here in the layouts those programs write.

MATLAB 7.3 files are HDF5 with a 512-byte text header; the writer below follows
MATLAB's conventions (dimensions reversed, MATLAB_class attributes, char as
uint16, cells as object references into #refs#, sparse matrices as data/ir/jc
groups, empty arrays marked MATLAB_empty) with the fields DLTdv8's
dvMakeSaveBundle and easyWand 6's makeSaveBundle save.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
import scipy.sparse

from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.io.dlt import camera_to_dlt
from wingdigitizer.io.dltdv import to_dltdv
from wingdigitizer.io.dvproject import read_dvproject, read_easywand
from wingdigitizer.io.matlab import load_mat
from wingdigitizer.io.project import load_project
from wingdigitizer.synthetic.rigs import locust_rig, random_points_in_volume


# ----------------------------------------------------------------- a MATLAB 7.3 writer
class _Mat73:
    def __init__(self, path):
        import h5py

        self.path = path
        self.f = h5py.File(path, "w", userblock_size=512)
        self.refs = self.f.create_group("#refs#")
        self.n = 0

    def close(self):
        self.f.close()
        head = (
            b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Thu Dec 17 2026 HDF5 "
            b"schema 1.00 ."
        )
        with open(self.path, "r+b") as fh:
            fh.write(head.ljust(512, b" ")[:512])

    def put(self, group, name, value):
        import h5py

        if isinstance(value, dict):
            g = group.create_group(name)
            g.attrs["MATLAB_class"] = np.bytes_("struct")
            for k, v in value.items():
                self.put(g, k, v)
        elif isinstance(value, str):
            codes = np.array([[ord(c) for c in value]], np.uint16)  # 1 x n
            if not value:
                ds = group.create_dataset(name, data=np.array([0, 0], np.uint64))
                ds.attrs["MATLAB_empty"] = np.uint8(1)
            else:
                ds = group.create_dataset(name, data=codes.T)
            ds.attrs["MATLAB_class"] = np.bytes_("char")
            ds.attrs["MATLAB_int_decode"] = np.int32(2)
        elif isinstance(value, list):  # 1 x n cell
            refs = []
            for v in value:
                key = f"r{self.n}"
                self.n += 1
                self.put(self.refs, key, v)
                refs.append(self.refs[key].ref)
            ds = group.create_dataset(name, data=np.array([refs], dtype=h5py.ref_dtype).T)
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
        elif scipy.sparse.issparse(value):
            m = scipy.sparse.csc_matrix(value)
            m.eliminate_zeros()
            g = group.create_group(name)
            g.attrs["MATLAB_class"] = np.bytes_("double")
            g.attrs["MATLAB_sparse"] = np.uint64(m.shape[0])
            g.create_dataset("data", data=m.data.astype(float))
            g.create_dataset("ir", data=m.indices.astype(np.uint64))
            g.create_dataset("jc", data=m.indptr.astype(np.uint64))
        else:
            a = np.atleast_2d(np.asarray(value, float))
            if a.size == 0:
                ds = group.create_dataset(name, data=np.array(a.shape, np.uint64))
                ds.attrs["MATLAB_empty"] = np.uint8(1)
            else:
                ds = group.create_dataset(name, data=a.T)  # MATLAB's dims, reversed
            ds.attrs["MATLAB_class"] = np.bytes_("double")

    def var(self, name, value):
        self.put(self.f, name, value)


def _scene(rng, n_frames=12, n_points=3):
    rig = locust_rig()
    X = random_points_in_volume(n_frames * n_points, centre=(0, -30, 0), radius=25, rng=rng)
    X = X.reshape(n_frames, n_points, 3)
    xy = rig.project(X)  # (4, nf, np, 2)
    xy[0, 3, 1] = np.nan  # a missing observation
    xy[2, :4, 2] = np.nan
    return rig, X, xy


def _xypts_table(xy, origin="upper-left", heights=None):
    d = to_dltdv(xy, origin=origin, image_heights=heights)
    d[~np.isfinite(xy).all(-1)] = np.nan
    nc, nf, npts, _ = xy.shape
    return d.transpose(1, 2, 0, 3).reshape(nf, npts * nc * 2)


def _write_dvproject(path, rig, xy, *, names, offsets, files, dlt):
    table = _xypts_table(xy)
    sparse = scipy.sparse.csc_matrix(np.nan_to_num(table, nan=0.0))  # DLTdv's full2sp
    nc = rig.n_cameras
    w = _Mat73(path)
    w.var(
        "udExport",
        {
            "DLTdv_version": "8.4.1",
            "data": {
                "nvid": float(nc),
                "dltpts": scipy.sparse.csc_matrix((xy.shape[1], 3)),
                "offset": scipy.sparse.csc_matrix((xy.shape[1], nc)),
                "xypts": sparse,
                "numpts": float(xy.shape[2]),
                "sp": 1.0,
                "reloadVid": 1.0,
                "gapJump": 0.0,
                "movsizes": np.array([[c.height, c.width] for c in rig], float),
                "dltcoef": dlt if dlt is not None else np.zeros((0, 0)),
                "dltFileName": "cal_dltCoefs.csv",
                "pointNames": list(names),
                "movFrameRates": np.full((1, nc), 1000.0),
            },
            "deepLearningNetworks": [],
            "ui": {"gamma": {"props": {"value": 1.0}}},
            "video": {
                "files": list(files),
                "offset": [str(o) for o in offsets],
                "mirror": [0.0] * nc,
                "undistortString": [""] * nc,
            },
            "currframe": 1.0,
            "saveTime": "2026-12-17 10:00:00.000 AM",
        },
    )
    w.close()


def test_mat73_reader_conventions(tmp_path):
    w = _Mat73(tmp_path / "x.mat")
    w.var("a", np.arange(6.0).reshape(2, 3))
    w.var("s", {"name": "wing tip", "c": ["pt1", "pt 2"], "e": np.zeros((0, 0))})
    w.var("sp", scipy.sparse.csc_matrix(np.array([[0, 2.0], [3.0, 0]])))
    w.close()
    m = load_mat(tmp_path / "x.mat")
    assert np.array_equal(m["a"], np.arange(6.0).reshape(2, 3))  # MATLAB's shape, not HDF5's
    assert m["s"]["name"] == "wing tip" and m["s"]["c"] == ["pt1", "pt 2"]
    assert m["s"]["e"].size == 0
    assert np.array_equal(m["sp"].toarray(), [[0, 2.0], [3.0, 0]])


def test_import_dvproject(tmp_path, rng, capsys):
    rig, X, xy = _scene(rng)
    dlt = np.stack([camera_to_dlt(c) for c in rig], axis=1)
    (tmp_path / "cam2.avi").write_bytes(b"")  # moved from another machine: found by name
    files = [r"C:\data\trial\cam1.avi", r"C:\data\trial\cam2.avi", "/x/cam3.avi", "/x/cam4.avi"]
    src = tmp_path / "trial_dvProject.mat"
    _write_dvproject(
        src, rig, xy, names=["tip", "base", "node"], offsets=[0, 2, 0, -1], files=files, dlt=dlt
    )
    dv = read_dvproject(src)
    assert dv.point_names == ["tip", "base", "node"]
    assert dv.offsets.tolist() == [0, 2, 0, -1]
    assert np.array_equal(np.isnan(dv.xy), np.isnan(xy))
    assert np.nanmax(np.abs(dv.xy - xy)) < 1e-9  # DLTdv8 pixels -> ours (x - 1, y - 1)
    out = tmp_path / "trial.wdproj"
    assert main(["import-dvproject", str(src), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 cameras, 12 frames, 3 points" in text and "cam1.avi' not found" in text
    s = load_project(out)
    assert s.point_names == ("tip", "base", "node")
    assert list(s.frame_offsets) == [0, 2, 0, -1]
    snap = s.snapshot()
    assert np.nanmax(np.abs(snap.xy - xy)) < 1e-9
    assert snap.sources[1] is not None and snap.sources[1].endswith("cam2.avi")
    # The DLT coefficients became the calibration: triangulation gives the 3D points back.
    res = s.reconstruct_all()
    assert np.nanmax(np.abs(res.X - X)) < 1e-6


def test_import_dvproject_mirrored_dlt(tmp_path, rng, capsys):
    """easyWand 5 coefficients used in DLTdv8 without flipping: imported facing the scene."""
    rig, X, xy = _scene(rng)
    dlt = np.stack([camera_to_dlt(c) for c in rig], axis=1)
    dlt[[1, 5, 9]] *= -1  # the world mirrored in y
    src = tmp_path / "m_dvProject.mat"
    _write_dvproject(src, rig, xy, names=["a", "b", "c"], offsets=[0] * 4, files=[""] * 4, dlt=dlt)
    out = tmp_path / "m.wdproj"
    assert main(["import-dvproject", str(src), "-o", str(out)]) == 0
    assert sum("mirrored world" in ln for ln in capsys.readouterr().out.splitlines()) == 1
    res = load_project(out).reconstruct_all()
    ok = np.isfinite(res.X).all(-1)
    assert ok.sum() > 30  # not NaN: every camera faces the scene
    # Mirrored back (Z), the points are the DLT world's (y mirrored from the truth).
    Xd = X * [1, -1, 1]
    assert np.abs(res.X[ok] * [1, 1, -1] - Xd[ok]).max() < 1e-6


def test_not_a_dvproject(tmp_path):
    w = _Mat73(tmp_path / "other.mat")
    w.var("something", 1.0)
    w.close()
    with pytest.raises(InputError, match="not a DLTdv8 project") as e:
        read_dvproject(tmp_path / "other.mat")
    assert "other.mat" in str(e.value)
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    assert (
        main(["import-dvproject", str(tmp_path / "junk.mat"), "-o", str(tmp_path / "o.wdproj")])
        == 2
    )


def _wand(rig, rng, n=40, length=150.0):
    c = random_points_in_volume(n, centre=(0, -30, 0), radius=15, rng=rng)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # short wand for this small volume: length in mm of the locust rig is ~80 mm
    ends = np.stack([c - 0.5 * length * u, c + 0.5 * length * u], 1)
    return ends, rig.project(ends)


def test_easywand6_file(tmp_path, rng, capsys):
    rig = locust_rig()
    ends, uv = _wand(rig, rng, length=30.0)
    w = _Mat73(tmp_path / "cal_easyWand6Data.mat")
    w.var(
        "ew6Save",
        {
            "easyWand_version": np.array([[6.0, 0.0]]),
            "data": {
                "dltcoefs": np.stack([camera_to_dlt(c) for c in rig], 1),
                "numCams": 4.0,
                "imageOriginLowerLeft": 0.0,
                "wandPts": {
                    "data": _xypts_table(uv),
                    "wandLength": 30.0,
                    "filename": "w_xypts.csv",
                },
            },
        },
    )
    w.close()
    ew = read_easywand(tmp_path / "cal_easyWand6Data.mat")
    assert ew.version == 6 and ew.origin == "upper-left" and ew.wand_length == 30.0
    assert np.nanmax(np.abs(ew.wand_uv - uv)) < 1e-9
    out = tmp_path / "c.json"
    sizes = sum((["--image-size", f"{c.width}x{c.height}"] for c in rig), [])
    assert (
        main(["import-easywand", str(tmp_path / "cal_easyWand6Data.mat"), *sizes, "-o", str(out)])
        == 0
    )
    rep = load_calibration(out).report
    assert abs(rep["wand_length_triangulated"]["mean_mm"] - 30.0) < 1e-6


def test_easywand5_file_lower_left(tmp_path, rng):
    """easyWand 5: an older (v5) .mat via scipy, lower-left origin, sizes in the file."""
    rig = locust_rig()
    ends, uv = _wand(rig, rng, length=30.0)
    heights = [c.height for c in rig]
    scipy.io.savemat(
        tmp_path / "cal_easyWandData.mat",
        {
            "easyWandData": {
                "coefs": np.stack([camera_to_dlt(c, origin="lower-left") for c in rig], 1),
                "wandLen": 30.0,
                "imageWidth": np.array([c.width for c in rig], float),
                "imageHeight": np.array(heights, float),
                "wandPts": _xypts_table(uv, "lower-left", heights),
            }
        },
    )
    ew = read_easywand(tmp_path / "cal_easyWandData.mat")
    assert ew.version == 5 and ew.origin == "lower-left"
    assert ew.image_sizes == [c.image_size for c in rig]
    assert np.nanmax(np.abs(ew.wand_uv - uv)) < 1e-9
    out = tmp_path / "c.json"
    assert main(["import-easywand", str(tmp_path / "cal_easyWandData.mat"), "-o", str(out)]) == 0
    back = load_calibration(out)
    X = random_points_in_volume(10, centre=(0, -30, 0), radius=15, rng=rng)
    assert np.abs(back.project(X) - rig.project(X)).max() < 1e-6
    assert "dlt_world_mirror" not in back.report


def test_dvproject_in_an_older_mat_format(tmp_path, rng):
    """A project saved without -v7.3 (scipy's reader): the same content."""
    rig, X, xy = _scene(rng, n_frames=6, n_points=3)
    table = _xypts_table(xy)
    scipy.io.savemat(
        tmp_path / "old_dvProject.mat",
        {
            "udExport": {
                "DLTdv_version": "8.0.0",
                "data": {
                    "nvid": 4.0,
                    "xypts": scipy.sparse.csc_matrix(np.nan_to_num(table, nan=0.0)),
                    "movsizes": np.array([[c.height, c.width] for c in rig], float),
                    "dltcoef": np.stack([camera_to_dlt(c) for c in rig], 1),
                    "pointNames": np.array(["a", "b", "c"], dtype=object),
                },
                "video": {
                    "files": np.array(["", "", "", ""], dtype=object),
                    "offset": np.array(["0", "1", "0", "0"], dtype=object),
                },
            }
        },
    )
    dv = read_dvproject(tmp_path / "old_dvProject.mat")
    assert dv.point_names == ["a", "b", "c"] and dv.offsets.tolist() == [0, 1, 0, 0]
    assert np.array_equal(np.isnan(dv.xy), np.isnan(xy))
    assert np.nanmax(np.abs(dv.xy - xy)) < 1e-9
    assert np.allclose(dv.dlt, np.stack([camera_to_dlt(c) for c in rig], 1))
