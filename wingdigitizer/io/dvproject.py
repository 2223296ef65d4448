"""DLTdv8 projects (``*_dvProject.mat``) and easyWand files (``*_easyWandData.mat``).

A DLTdv8 project is the MATLAB variable ``udExport`` saved with ``-v7.3`` (HDF5),
as DLTdv8's ``dvMakeSaveBundle`` builds it (tlhedrick/dltdv, DLTdv8a.mlapp; the
fields read here):

- ``udExport.data.nvid``: number of cameras;
- ``udExport.data.xypts``: sparse (frames x 2 nvid npts), columns
  ``pt1_cam1_X, pt1_cam1_Y, pt1_cam2_X, ...`` as in the xypts CSV; a zero is no
  observation (DLTdv's ``sp2full``); DLTdv8 pixels (1-based, upper-left);
- ``udExport.data.pointNames``: cell of point names;
- ``udExport.data.movsizes``: (nvid x 2) image height and width, px;
- ``udExport.data.dltcoef``: (11 x nvid) DLT coefficients, or empty;
- ``udExport.video.files``, ``udExport.video.offset``: cells of video paths and
  of frame offsets (as text);
- ``udExport.DLTdv_version``.

easyWand 6 saves ``ew6Save`` (``*_easyWand6Data.mat``, HDF5): ``data.dltcoefs``
(11 x n), ``data.wandPts.data`` (xypts layout, two points), ``data.wandPts.wandLength``
and ``data.imageOriginLowerLeft``. easyWand 5 saves ``easyWandData``
(``*_easyWandData.mat``): ``coefs`` (11 x n), ``wandLen``, ``imageWidth``,
``imageHeight`` and, where present, ``wandPts``; its pixels have the lower-left
origin of DLTdv 5-7.

Older (pre-7.3) files are read too (`wingdigitizer.io.matlab`). Nothing here
writes .mat files.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.io.dltdv import from_dltdv
from wingdigitizer.io.matlab import load_mat

__all__ = ["DvProject", "EasyWandData", "dvproject_to_session", "read_dvproject", "read_easywand"]


def _dense(v) -> np.ndarray:
    import scipy.sparse

    if scipy.sparse.issparse(v):
        return np.asarray(v.toarray(), float)
    return np.atleast_2d(np.asarray(v, float))


def _xypts_to_ours(
    table: np.ndarray, n_cameras: int, *, origin: str, heights, zero_is_missing: bool, path
) -> np.ndarray:
    """(frames, 2 n_cameras n_points) DLTdv table -> (n_cameras, frames, n_points, 2), our px."""
    table = np.asarray(table, float)
    if table.ndim != 2 or table.shape[1] % (2 * n_cameras):
        raise InputError(
            f"the points table has {table.shape[-1]} columns, not a multiple of "
            f"2 x {n_cameras} cameras",
            path=path,
        )
    if zero_is_missing:
        table = np.where(table == 0.0, np.nan, table)
    nf = table.shape[0]
    npts = table.shape[1] // (2 * n_cameras)
    d = table.reshape(nf, npts, n_cameras, 2).transpose(2, 0, 1, 3)
    absent = ~np.isfinite(d).all(-1)
    xy = from_dltdv(d, origin=origin, image_heights=heights if origin == "lower-left" else None)
    xy[absent] = np.nan
    return xy


@dataclass(frozen=True)
class DvProject:
    """The content of a DLTdv8 project file.

    Attributes
    ----------
    xy : ndarray of shape (n_cameras, n_frames, n_points, 2), our px, NaN = absent
    point_names : list of str
    video_files : list of str (as stored: may be another machine's paths)
    offsets : ndarray of shape (n_cameras,), int, frames
    image_sizes : list of (width, height) px
    dlt : ndarray of shape (11, n_cameras) or None
    version : str
    """

    xy: np.ndarray
    point_names: list[str]
    video_files: list[str]
    offsets: np.ndarray
    image_sizes: list[tuple[int, int]]
    dlt: np.ndarray | None
    version: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def n_cameras(self) -> int:
        return self.xy.shape[0]


def _scalar(v, default=None):
    try:
        return float(np.asarray(v, float).ravel()[0])
    except (TypeError, ValueError, IndexError):
        return default


def _text(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, list):
        return ".".join(_text(x) for x in v)
    a = np.asarray(v).ravel()
    return ".".join(f"{x:g}" for x in a) if a.size and a.dtype.kind in "fiu" else str(v)


def read_dvproject(path: str | os.PathLike, *, origin: str = "upper-left") -> DvProject:
    """Read a DLTdv8 ``*_dvProject.mat`` (MATLAB 7.3 / HDF5, or older).

    Parameters
    ----------
    origin : {"upper-left", "lower-left"}
        The pixel origin of its points: DLTdv8's is upper-left.
    """
    path = Path(path)
    mat = load_mat(path)
    ud = mat.get("udExport")
    if not isinstance(ud, dict) or not isinstance(ud.get("data"), dict):
        raise InputError(
            "not a DLTdv8 project: no udExport.data variable (saved by DLTdv8's 'Save project')",
            path=path,
        )
    data = ud["data"]
    nvid = _scalar(data.get("nvid"))
    if nvid is None or nvid < 1 or "xypts" not in data:
        raise InputError("the DLTdv8 project lacks udExport.data.nvid or .xypts", path=path)
    nvid = int(nvid)
    sizes_hw = _dense(data.get("movsizes", np.zeros((0, 2))))
    if sizes_hw.shape != (nvid, 2) or not np.all(sizes_hw > 0):
        raise InputError(
            f"udExport.data.movsizes should hold {nvid} image heights and widths; "
            f"it has shape {sizes_hw.shape}",
            path=path,
        )
    sizes = [(int(w), int(h)) for h, w in sizes_hw]
    xy = _xypts_to_ours(
        _dense(data["xypts"]),
        nvid,
        origin=origin,
        heights=[h for _, h in sizes],
        zero_is_missing=True,
        path=path,
    )
    npts = xy.shape[2]
    names = data.get("pointNames")
    names = (
        [str(n) for n in names]
        if isinstance(names, list)
        else [str(names)]
        if isinstance(names, str)
        else []
    )
    if len(names) != npts:
        names = [f"pt{i + 1}" for i in range(npts)]
    video = ud.get("video")
    if not isinstance(video, dict):
        video = {}
    files = video.get("files") or []
    files = [str(f) for f in files] if isinstance(files, list) else [str(files)]
    files = (files + [""] * nvid)[:nvid]
    offs = video.get("offset")
    offsets = np.zeros(nvid, np.int64)
    if isinstance(offs, list) and len(offs) == nvid:
        for k, o in enumerate(offs):
            try:
                v = float(o) if isinstance(o, str) else _scalar(o, 0.0)
            except ValueError:
                v = 0.0
            if v != round(v):
                raise InputError(
                    f"camera {k + 1} has a sub-frame offset ({v}); only whole frames are supported",
                    path=path,
                )
            offsets[k] = int(round(v))
    dlt = data.get("dltcoef")
    dlt = _dense(dlt) if dlt is not None and np.size(_dense(dlt)) else None
    if dlt is not None:
        if dlt.shape[0] != 11 and dlt.shape[1] == 11:
            dlt = dlt.T
        if dlt.shape != (11, nvid):
            raise InputError(
                f"udExport.data.dltcoef has shape {dlt.shape}, expected (11, {nvid})", path=path
            )
    version = _text(ud.get("DLTdv_version", ""))
    return DvProject(xy, names, files, offsets, sizes, dlt, version)


def _find_video(stored: str, folder: Path) -> str | None:
    if stored and Path(stored).exists():
        return str(Path(stored).resolve())
    base = re.split(r"[\\/]", stored)[-1] if stored else ""
    if base and (folder / base).exists():
        return str((folder / base).resolve())
    return None


def dvproject_to_session(
    dv: DvProject,
    *,
    folder: str | os.PathLike = ".",
    origin: str = "upper-left",
    units: str | None = "mm",
):
    """A `Session` (videos, offsets, point names, observations, calibration) and notes.

    Videos are looked for where the project says, then by file name in ``folder`` (a
    project moved from another machine). The DLT coefficients become the calibration
    (`wingdigitizer.io.dlt.rig_from_dlt`, mirrored worlds detected), its world converted
    from ``units`` (mm, cm or m; None: detected, `wingdigitizer.io.dlt.rig_in_mm`) to mm.

    Returns
    -------
    (Session, list of str)
    """
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.dlt import MIRROR_MESSAGE, rig_from_dlt

    notes: list[str] = []
    rig = None
    if dv.dlt is not None:
        from wingdigitizer.io.dlt import rig_in_mm

        imp = rig_from_dlt(dv.dlt, dv.image_sizes, origin=origin)
        rig, info = rig_in_mm(imp.rig, units)
        rig = rig.with_cameras(rig.cameras, {**(rig.report or {}), "units": info})
        notes.append(info["note"])
        if imp.mirrored:
            notes.append(MIRROR_MESSAGE)
    else:
        notes.append("the project has no DLT coefficients: the session is not calibrated")
    folder = Path(folder)
    sources = []
    for k, video_file in enumerate(dv.video_files):
        found = _find_video(video_file, folder)
        if found is None and video_file:
            base = re.split(r"[\\/]", video_file)[-1]
            notes.append(
                f"camera {k + 1}: video {video_file!r} not found, nor {base!r} in {folder} "
                "(set it in the GUI)"
            )
        sources.append(found)
    nc, nf = dv.xy.shape[:2]
    session = Session(nc, nf, calibration=rig, sources=sources, frame_offsets=dv.offsets)
    present = np.isfinite(dv.xy).all(-1)
    c, f, p = np.nonzero(present)
    with session.batch("Import DLTdv8 project"):
        idx = np.asarray([session.add_point(n) for n in dv.point_names], np.intp)
        if len(c):
            session.set_many(
                idx[p], c, f, dv.xy[c, f, p], provenance="imported", label="Import DLTdv8 project"
            )
    return session, notes


@dataclass(frozen=True)
class EasyWandData:
    """The calibration in an easyWand file.

    Attributes
    ----------
    coefficients : ndarray of shape (11, n_cameras)
    origin : str
        The pixel origin the coefficients and points use ("lower-left" for easyWand 5).
    wand_length : float or None, in the file's units
    wand_uv : ndarray of shape (n_cameras, n_frames, 2, 2), our px, or None
    image_sizes : list of (w, h) or None
    version : int (5 or 6)
    """

    coefficients: np.ndarray
    origin: str
    wand_length: float | None
    wand_uv: np.ndarray | None
    image_sizes: list[tuple[int, int]] | None
    version: int


def read_easywand(path: str | os.PathLike, image_sizes=None) -> EasyWandData:
    """Read an easyWand 5 ``*_easyWandData.mat`` or easyWand 6 ``*_easyWand6Data.mat``."""
    path = Path(path)
    mat = load_mat(path)
    if isinstance(mat.get("ew6Save"), dict) and isinstance(mat["ew6Save"].get("data"), dict):
        d = mat["ew6Save"]["data"]
        coefs = d.get("dltcoefs")
        lower = bool(_scalar(d.get("imageOriginLowerLeft"), 0.0))
        wand = d.get("wandPts") if isinstance(d.get("wandPts"), dict) else {}
        length = _scalar(wand.get("wandLength"))
        table = wand.get("data")
        version = 6
    elif isinstance(mat.get("easyWandData"), dict):
        d = mat["easyWandData"]
        coefs = d.get("coefs")
        lower = True
        length = _scalar(d.get("wandLen"))
        table = d.get("wandPts")
        version = 5
        if image_sizes is None and d.get("imageWidth") is not None:
            w = np.asarray(d["imageWidth"], float).ravel()
            h = np.asarray(d.get("imageHeight", w), float).ravel()
            image_sizes = [(int(a), int(b)) for a, b in zip(w, h, strict=True)]
    else:
        raise InputError(
            "not an easyWand file: no easyWandData (easyWand 5) or ew6Save (easyWand 6) variable",
            path=path,
        )
    if coefs is None or not np.size(coefs):
        raise InputError(
            "the easyWand file has no DLT coefficients (not calibrated yet?)", path=path
        )
    coefs = _dense(coefs)
    if coefs.shape[0] != 11 and coefs.shape[1] == 11:
        coefs = coefs.T
    if coefs.shape[0] != 11:
        raise InputError(f"DLT coefficients of shape {coefs.shape}, expected (11, n)", path=path)
    nc = coefs.shape[1]
    origin = "lower-left" if lower else "upper-left"
    wand_uv = None
    if table is not None and np.size(table):
        if lower and image_sizes is None:
            raise InputError(
                "this easyWand file's points have a lower-left origin: give the "
                "image sizes to read them",
                path=path,
            )
        heights = [h for _, h in image_sizes] if image_sizes is not None else None
        wand_uv = _xypts_to_ours(
            _dense(table), nc, origin=origin, heights=heights, zero_is_missing=False, path=path
        )
        if wand_uv.shape[2] != 2:
            raise InputError(
                f"the wand points have {wand_uv.shape[2]} points per frame, not 2", path=path
            )
    return EasyWandData(coefs, origin, length, wand_uv, image_sizes, version)
