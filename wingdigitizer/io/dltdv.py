"""DLTdv8-compatible CSV export and import of digitized points.

Files (DLTdv's naming: ``<prefix>xypts.csv`` etc., the prefix including any
separator, e.g. ``trial01_``):

- ``xypts.csv``   header ``pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,...`` (for each
  point, for each camera, X then Y), one row per synchronized frame,
  ``NaN`` where there is no observation;
- ``xyzpts.csv``  ``pt1_X,pt1_Y,pt1_Z,...`` mm;
- ``xyzres.csv``  ``pt1_dltres,...``: DLTdv's residual, sqrt(sum of squared
  reprojection errors over the cameras / (2 n - 3)), px (DLTdv8's
  ``rrmse.m``); we compute it from our collinearity-model RPE;
- ``offsets.csv`` ``cam1_offset,...``, one (identical) row per frame; camera
  c shows video frame ``row + offset[c]``;
- ``pointnames.csv`` (ours, optional) ``index,name,group`` so that names
  survive a round trip; DLTdv ignores it.

Pixel convention
----------------
We use ``(0, 0)`` = centre of the top-left pixel, y down. MATLAB images put
pixel centres at integers from 1, so a DLTdv x is always ``x + 1``. The y
axis depends on the DLTdv version:

- DLTdv8 (default here, ``origin="upper-left"``): y down from the top, first
  pixel centre at 1, so ``y_d = y + 1``. Evidence (public code, read for
  this module):

  * tlhedrick/dltdv, ``DLTdv8a_internal/click2centroid.m``: the clicked point
    indexes the image rows directly (``imdat(y-psize:y+psize, ...)``), and
    ``mediaRead2.m`` returns frames unflipped, so y counts rows from the top;
  * tlhedrick/dltdv, ``DLTdv8a_internal/dlt_invert.m``: DLTdv8 converts "old
    Hedrick style coefficients with the image origin in the lower left";
  * backyardbiomech/DLCconverterDLT, ``README.md``: "-flipy ... necessary if
    your data are from Argus or DLTdv versions prior to 8.0. In those
    packages, the coordinate origin is in the lower left of the video, but
    the computer vision standard (used by DeepLabCut and by DLTdv8) is for
    the origin to be in the upper left"; ``dlc2dlt.py`` flips with
    ``height - y``.

- DLTdv 5-7 and Argus (``origin="lower-left"``): y up from the bottom, first
  pixel centre at 1, so ``y_d = H - y`` (H = image height in px); the top
  row (y = 0) is at H, the bottom row (y = H - 1) at 1.

xypts files and DLT coefficient files must use the same origin, or DLTdv
reconstructs nonsense: check that the coefficients you pair with these files
(`wingdigitizer.io.dlt`) were written for the same ``origin``.

DLT coefficients are the other half of that convention and live in
`wingdigitizer.io.dlt`; this module does not read or write them, does not
read DLTdv's .mat project files, and does not support sub-frame
(non-integer) offsets.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wingdigitizer import validate as v
from wingdigitizer.digitize.observations import Provenance
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import write_text_atomic

ORIGINS = ("upper-left", "lower-left")
#: The pixel origin of DLTdv8 (see the module docstring); the default everywhere here.
DLTDV8_ORIGIN = "upper-left"

_XY_COL = re.compile(r"^(?P<pt>.+?)_cam_?(?P<cam>\d+)_(?P<ax>[xXyY])$")


# ============================================================== conversions
def _check_origin(origin: str, heights, n_cameras: int) -> np.ndarray | None:
    if origin not in ORIGINS:
        raise InputError(f"origin must be one of {ORIGINS}, got {origin!r}")
    if origin == "upper-left":
        return None
    if heights is None:
        raise InputError(
            "a lower-left (DLTdv 5-7 / Argus) origin needs each camera's image height in pixels"
        )
    h = np.asarray(heights, float).reshape(-1)
    if h.shape != (n_cameras,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise InputError(
            f"expected {n_cameras} positive image heights, got {list(np.ravel(heights))}"
        )
    return h


def to_dltdv(xy: np.ndarray, *, origin: str = DLTDV8_ORIGIN, image_heights=None) -> np.ndarray:
    """Our pixels -> DLTdv pixels.

    Parameters
    ----------
    xy : ndarray of shape (n_cameras, ..., 2), px, (0, 0) = centre of the top-left pixel
    origin : {"upper-left", "lower-left"}
        DLTdv8 / DLTdv 5-7 and Argus (see the module docstring).
    image_heights : sequence of float, shape (n_cameras,)
        Needed for ``"lower-left"``.

    Returns
    -------
    ndarray of the same shape, DLTdv px (1-based).
    """
    xy = np.asarray(xy, float)
    h = _check_origin(origin, image_heights, xy.shape[0])
    out = xy + 1.0
    if h is not None:
        hh = h.reshape((-1,) + (1,) * (xy.ndim - 2))
        out[..., 1] = hh - xy[..., 1]
    return out


def from_dltdv(xy_d: np.ndarray, *, origin: str = DLTDV8_ORIGIN, image_heights=None) -> np.ndarray:
    """DLTdv pixels -> our pixels (the inverse of `to_dltdv`)."""
    xy_d = np.asarray(xy_d, float)
    h = _check_origin(origin, image_heights, xy_d.shape[0])
    out = xy_d - 1.0
    if h is not None:
        hh = h.reshape((-1,) + (1,) * (xy_d.ndim - 2))
        out[..., 1] = hh - xy_d[..., 1]
    return out


def dltdv_residual(rpe: np.ndarray) -> np.ndarray:
    """DLTdv's per-point residual from per-camera reprojection errors.

    Parameters
    ----------
    rpe : ndarray of shape (n_cameras, ...), px; NaN where the camera did not see the point

    Returns
    -------
    ndarray of shape (...), px: ``sqrt(sum(rpe^2) / (2 n - 3))`` with n the
    number of cameras that saw the point; NaN where n < 2.
    """
    rpe = np.asarray(rpe, float)
    n = np.isfinite(rpe).sum(0)
    ss = np.nansum(rpe**2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= 2, np.sqrt(ss / (2 * n - 3)), np.nan)


# ===================================================================== CSV
def _fmt(v: float) -> str:
    return "NaN" if not math.isfinite(v) else repr(float(v))


def _write_table(path: Path, header: list[str], rows: np.ndarray) -> None:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for row in rows:
        buf.write(",".join(_fmt(v) for v in row) + "\n")
    write_text_atomic(path, buf.getvalue(), kind="text", what="DLTdv CSV file")


def _read_table(path: Path) -> tuple[list[str], np.ndarray]:
    rows = _read_csv(path)
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError("the file is empty", path=path)
    header = v.check_header(rows[0], path=path)
    v.check_allocation((len(rows) - 1, len(header)), "the table", path=path)
    data = np.full((len(rows) - 1, len(header)), np.nan)
    for i, r in enumerate(rows[1:]):
        n = len(r)
        while n > len(header) and not r[n - 1].strip():
            n -= 1  # trailing empty cells (a trailing comma) are no values
        if n != len(header):
            # A short row is a truncated file (DLTdv writes every column, NaN where empty):
            # padding it with NaN would hide the damage.
            raise InputError(
                f"line {i + 2} has {n} values but the header {len(header)} "
                "(a truncated or damaged row)",
                path=path,
            )
        for j, cell in enumerate(r[: len(header)]):
            cell = cell.strip()
            if cell == "" or cell.lower() in ("nan", "na"):
                continue
            try:
                x = float(cell)
            except ValueError:
                raise InputError(
                    f"line {i + 2}, column {header[j]!r}: {cell!r} is not a number", path=path
                ) from None
            if not abs(x) <= 1e12:  # beyond any pixel, frame offset or mm a file holds
                raise InputError(
                    f"line {i + 2}, column {header[j]!r}: {cell!r} is out of range", path=path
                )
            data[i, j] = x
    return header, data


def _read_csv(path: Path) -> list[list[str]]:
    """Rows of a CSV (a BOM, semicolon- or tab-separated with decimal commas accepted)."""
    text = v.read_text(path, "CSV file")
    try:
        return v.split_csv_text(text)[0]
    except csv.Error as e:
        raise InputError(f"not a readable CSV file ({e})", path=path) from None


def xypts_header(n_points: int, n_cameras: int) -> list[str]:
    """``["pt1_cam1_X", "pt1_cam1_Y", "pt1_cam2_X", ...]``."""
    return [
        f"pt{p + 1}_cam{c + 1}_{a}" for p in range(n_points) for c in range(n_cameras) for a in "XY"
    ]


def write_xypts(
    path: str | os.PathLike, xy: np.ndarray, *, origin: str = DLTDV8_ORIGIN, image_heights=None
) -> Path:
    """Write a DLTdv xypts CSV.

    Parameters
    ----------
    xy : ndarray of shape (n_cameras, n_frames, n_points, 2), our px, NaN = absent
    origin, image_heights : see `to_dltdv`
    """
    path = Path(path)
    xy = np.asarray(xy, float)
    if xy.ndim != 4 or xy.shape[-1] != 2:
        raise InputError(f"xy must have shape (n_cameras, n_frames, n_points, 2), got {xy.shape}")
    nc, nf, npts, _ = xy.shape
    d = to_dltdv(xy, origin=origin, image_heights=image_heights)
    d[~np.isfinite(xy).all(-1)] = np.nan
    rows = d.transpose(1, 2, 0, 3).reshape(nf, npts * nc * 2)
    _write_table(path, xypts_header(npts, nc), rows)
    return path


@dataclass(frozen=True)
class XyPts:
    """The content of an xypts file, in our pixel convention.

    Attributes
    ----------
    xy : ndarray of shape (n_cameras, n_frames, n_points, 2), px, NaN = absent
    labels : tuple of str
        The point labels of the header ("pt1", ... for DLTdv; track names for Argus).
    """

    xy: np.ndarray
    labels: tuple[str, ...]


def read_xypts(
    path: str | os.PathLike, *, origin: str = DLTDV8_ORIGIN, image_heights=None
) -> XyPts:
    """Read a DLTdv (``pt1_cam1_X``) or Argus (``name_cam_1_x``) xypts CSV.

    The number of cameras and points is taken from the header, which must
    list X and Y of every camera for every point.
    """
    path = Path(path)
    header, data = _read_table(path)
    cols: dict[tuple[str, int, str], int] = {}
    labels: list[str] = []
    cams: set[int] = set()
    for j, h in enumerate(header):
        m = _XY_COL.match(h)
        if not m:
            raise InputError(
                f"column {j + 1} ({h!r}) is not an xypts column like 'pt1_cam1_X'", path=path
            )
        pt, cam, ax = m["pt"], int(m["cam"]), m["ax"].upper()
        if cam < 1:
            raise InputError(f"column {h!r}: cameras are numbered from 1", path=path)
        if (pt, cam, ax) in cols:
            raise InputError(f"column {h!r} appears twice", path=path)
        cols[(pt, cam, ax)] = j
        cams.add(cam)
        if pt not in labels:
            labels.append(pt)
    nc = max(cams) if cams else 0
    missing = [
        f"{pt}_cam{c}_{a}"
        for pt in labels
        for c in range(1, nc + 1)
        for a in "XY"
        if (pt, c, a) not in cols
    ]
    if missing:
        raise InputError(f"the header lacks {len(missing)} columns, e.g. {missing[0]!r}", path=path)
    nf, npts = data.shape[0], len(labels)
    d = np.full((nc, nf, npts, 2), np.nan)
    for p, pt in enumerate(labels):
        for c in range(nc):
            d[c, :, p, 0] = data[:, cols[(pt, c + 1, "X")]]
            d[c, :, p, 1] = data[:, cols[(pt, c + 1, "Y")]]
    absent = ~np.isfinite(d).all(-1)
    far = ~absent & (np.abs(np.where(absent[..., None], 0.0, d)) > v.MAX_PIXEL).any(-1)
    if far.any():
        c, f, p = (int(i[0]) for i in np.nonzero(far))
        raise InputError(
            f"row {f + 2}: point {labels[p]!r} in camera {c + 1} is more than "
            f"{v.MAX_PIXEL:.0e} px from the image",
            path=path,
        )
    try:
        xy = from_dltdv(d, origin=origin, image_heights=image_heights)
    except InputError as exc:
        raise InputError(str(exc), path=path) from None
    xy[absent] = np.nan
    return XyPts(xy=xy, labels=tuple(labels))


def write_xyzpts(path: str | os.PathLike, X: np.ndarray) -> Path:
    """Write ``X`` (n_frames, n_points, 3) mm as a DLTdv xyzpts CSV."""
    path = Path(path)
    X = np.asarray(X, float)
    nf, npts, _ = X.shape
    header = [f"pt{p + 1}_{a}" for p in range(npts) for a in "XYZ"]
    _write_table(path, header, X.reshape(nf, npts * 3))
    return path


def write_xyzres(path: str | os.PathLike, residual: np.ndarray) -> Path:
    """Write DLTdv residuals (n_frames, n_points) px as an xyzres CSV."""
    path = Path(path)
    residual = np.asarray(residual, float)
    _write_table(path, [f"pt{p + 1}_dltres" for p in range(residual.shape[1])], residual)
    return path


def write_offsets(
    path: str | os.PathLike, offsets: Sequence[int] | np.ndarray, n_frames: int
) -> Path:
    """Write per-camera frame offsets as a DLTdv offsets CSV (one identical row per frame)."""
    path = Path(path)
    off = np.asarray(offsets, float).reshape(-1)
    _write_table(
        path,
        [f"cam{c + 1}_offset" for c in range(len(off))],
        np.broadcast_to(off, (max(1, int(n_frames)), len(off))),
    )
    return path


def read_offsets(path: str | os.PathLike) -> np.ndarray:
    """Read a DLTdv offsets CSV -> (n_cameras,) int (the offsets must be whole and constant)."""
    path = Path(path)
    header, data = _read_table(path)
    if data.shape[0] == 0:
        return np.zeros(len(header), np.int64)
    first = data[0]
    if not np.all(np.isfinite(first)):
        raise InputError("the first row of offsets has empty values", path=path)
    rows = data[np.isfinite(data).all(1)]
    if np.any(rows != first):
        raise InputError(
            "the offsets change from frame to frame; only constant offsets are supported", path=path
        )
    if np.any(first != np.round(first)):
        raise InputError("non-integer (sub-frame) offsets are not supported", path=path)
    if np.any(np.abs(first) > v.MAX_FRAME_OFFSET):
        raise InputError(
            f"offsets of more than {v.MAX_FRAME_OFFSET} frames "
            f"({first[np.abs(first) > v.MAX_FRAME_OFFSET][0]:g}) are not a "
            "recording's",
            path=path,
        )
    return first.astype(np.int64)


def _read_point_names(path: Path, n: int) -> list[tuple[str, str]] | None:
    if not path.exists():
        return None
    rows = _read_csv(path)
    if not rows or [h.strip().lower() for h in rows[0][:3]] != ["index", "name", "group"]:
        raise InputError("expected a header 'index,name,group'", path=path)
    out = []
    for ln, r in enumerate(rows[1:], start=2):
        if not r:
            continue
        if len(r) < 2 or not r[1].strip():
            raise InputError(f"line {ln}: a point needs a name", path=path)
        out.append((r[1], r[2] if len(r) > 2 else ""))
    if len(out) != n:
        raise InputError(f"lists {len(out)} points but the xypts file has {n}", path=path)
    return out


# ==================================================================== session
def _heights(session: Session, image_heights) -> Sequence[float] | None:
    if image_heights is not None:
        return image_heights
    if session.calibration is not None:
        return [cam.image_size[1] for cam in session.calibration.cameras]
    return None


def export_dltdv(
    session: Session,
    prefix: str | os.PathLike,
    *,
    origin: str = DLTDV8_ORIGIN,
    image_heights: Sequence[float] | None = None,
    reconstruct: bool = True,
    point_names: bool = True,
) -> dict[str, Path]:
    """Export a session as DLTdv8 CSV files ``<prefix>xypts.csv`` etc.

    Parameters
    ----------
    prefix : path-like
        E.g. ``"out/trial01_"`` -> ``out/trial01_xypts.csv``.
    origin : {"upper-left", "lower-left"}
        DLTdv8 (default) or DLTdv 5-7 / Argus pixel convention.
    image_heights : sequence of float, optional
        px per camera, for ``"lower-left"``; default from the calibration.
    reconstruct : bool
        Bring the 3D results up to date first (needs a calibration). The
        xyzpts/xyzres files are written only when the session is calibrated.
    point_names : bool
        Also write ``<prefix>pointnames.csv`` (names and groups).

    Returns
    -------
    dict
        ``{"xypts": Path, "offsets": Path, ["xyzpts": Path, "xyzres": Path,]
        ["pointnames": Path]}``
    """
    prefix = os.fspath(prefix)
    folder = Path(prefix).parent
    if not folder.is_dir():
        raise InputError("the export folder does not exist", path=folder)
    heights = _heights(session, image_heights)
    out: dict[str, Path] = {}
    snap = session.snapshot()
    out["xypts"] = write_xypts(prefix + "xypts.csv", snap.xy, origin=origin, image_heights=heights)
    out["offsets"] = write_offsets(prefix + "offsets.csv", snap.frame_offsets, snap.n_frames)
    if session.calibration is not None:
        results = session.reconstruct_all() if reconstruct else session.results()
        from wingdigitizer.io.dlt import world_mirror

        mirror = world_mirror(session.calibration)  # a rig imported from a mirrored DLT set
        X = results.X if mirror is None else results.X @ mirror.T
        out["xyzpts"] = write_xyzpts(prefix + "xyzpts.csv", X)
        out["xyzres"] = write_xyzres(prefix + "xyzres.csv", dltdv_residual(results.rpe))
    if point_names:
        p = Path(prefix + "pointnames.csv")
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["index", "name", "group"])
        for i, (n, g) in enumerate(zip(snap.point_names, snap.point_groups, strict=True)):
            w.writerow([f"pt{i + 1}", n, g])
        write_text_atomic(p, buf.getvalue(), kind="text", what="point names CSV")
        out["pointnames"] = p
    return out


def import_xypts(
    session: Session,
    path: str | os.PathLike,
    *,
    origin: str = DLTDV8_ORIGIN,
    image_heights: Sequence[float] | None = None,
    point_names: Sequence[str] | None = None,
    provenance: Provenance | str = "imported",
    offsets: bool = True,
) -> int:
    """Import a DLTdv8 (or Argus) xypts CSV into a session, as one undo step.

    The file's points are matched to the session's by name; missing ones are
    added. Names come from ``point_names`` if given, else from a
    ``<prefix>pointnames.csv`` next to the file (written by `export_dltdv`),
    else from the header (``pt1``, ``pt2``, ...); header names that match none of the
    session's, in a file with as many points as the session, are its points in order (as
    DLTdv8 reads them) rather than new points. Observations in the file
    replace the session's; the file's NaN cells leave the session's
    observations as they are, and so do cells at the session's own position (within
    1e-6 px): re-importing the session's own export keeps every provenance and review
    flag (the review queue) of the observations that did not move.

    Parameters
    ----------
    path : path-like
        The ``...xypts.csv`` file.
    origin, image_heights : see `to_dltdv` (heights default from the calibration)
    point_names : sequence of str, optional
        One per point of the file, in file order.
    provenance : Provenance or str
    offsets : bool
        Also read ``<prefix>offsets.csv`` if present and set the session's
        offsets (a metadata change, not part of the undo step).

    Returns
    -------
    int
        Number of observations set (moved or new; unchanged ones are not counted).

    Raises
    ------
    InputError
        If the file has a different number of cameras than the session, or
        observations past the session's last frame.
    """
    path = Path(path)
    data = read_xypts(path, origin=origin, image_heights=_heights(session, image_heights))
    nc, nf, npts, _ = data.xy.shape
    if nc != session.n_cameras:
        raise InputError(f"the file has {nc} cameras, the session {session.n_cameras}", path=path)
    present = np.isfinite(data.xy).all(-1)
    if nf > session.n_frames and present[:, session.n_frames :].any():
        last = int(np.flatnonzero(present.any((0, 2)))[-1])
        raise InputError(
            f"the file has observations up to frame {last + 1} (row {last + 2}) "
            f"but the session has only {session.n_frames} frames",
            path=path,
        )
    groups = [""] * npts
    stem = path.name[: -len("xypts.csv")] if path.name.endswith("xypts.csv") else None
    if point_names is not None:
        names = [str(n) for n in point_names]
        if len(names) != npts:
            raise InputError(
                f"{len(names)} point names given for {npts} points in the file", path=path
            )
    else:
        side = _read_point_names(path.with_name(stem + "pointnames.csv"), npts) if stem else None
        if side is not None:
            names, groups = [n for n, _ in side], [g for _, g in side]
        else:
            names = list(data.labels)
            if npts == session.n_points and npts and not set(names) & set(session.point_names):
                # a plain DLTdv8 file (pt1, pt2, ...) of as many points as the session has:
                # point k is the session's k-th point, as in DLTdv8, not a new point
                names = list(session.point_names)
    if len(set(names)) != len(names):
        raise InputError("the point names are not unique", path=path)
    new_offsets = None
    if offsets and stem is not None:
        op = path.with_name(stem + "offsets.csv")
        if op.exists():
            new_offsets = read_offsets(op)
            if new_offsets.shape != (session.n_cameras,):
                raise InputError(
                    f"lists {len(new_offsets)} offsets for {session.n_cameras} cameras", path=op
                )
    nf_use = min(nf, session.n_frames)
    c, f, p = np.nonzero(present[:, :nf_use])
    with session.batch(f"Import {path.name}"):
        idx = []
        for name, group in zip(names, groups, strict=True):
            if name in session.point_names:
                idx.append(session.point_index(name))
            else:
                idx.append(session.add_point(name, group))
        pi = np.asarray(idx, np.intp)[p]
        new = data.xy[c, f, p]
        if len(c):
            # An observation the file gives where the session already has it (the session's
            # own export read back) keeps its provenance and review flag: only moved or new
            # positions are imported. 1e-6 px: far below any digitizing, above the rounding
            # of the origin's +-1 px shift.
            old_xy = np.asarray(session.xy, float)[c, f, pi]
            with np.errstate(invalid="ignore"):
                same = (np.abs(new - old_xy) <= 1e-6).all(-1)
            c, f, pi, new = c[~same], f[~same], pi[~same], new[~same]
        n = (
            session.set_many(pi, c, f, new, provenance=provenance, label=f"Import {path.name}")
            if len(c)
            else 0
        )
    if new_offsets is not None:
        session.frame_offsets = new_offsets
    return n
