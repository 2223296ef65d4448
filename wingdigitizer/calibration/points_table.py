"""Tables of detections made elsewhere: grid points per image, or a 3D control object.

Two CSV layouts (header row required; column order free; names case-insensitive):

``camera, instant, row, col, x, y``
    Points of a planar grid (dots, chessboard corners: any target whose points
    are rows and columns at one pitch) seen by several cameras at several
    instants. ``camera`` and ``instant`` are names; cameras are ordered by first
    appearance. ``x, y`` are pixels in wingdigitizer's convention: pixel (0, 0)
    is the centre of the top-left pixel, x right, y down (OpenCV's corner
    coordinates are already in it). Rows may list only the points seen.

``camera, X, Y, Z, x, y`` [, ``frame``]
    A 3D control object of known points (mm, or metres with ``units="m"``) in one
    pose, as DLTdv users calibrate with; the object's frame becomes the world frame.
    With a ``frame`` column (any label: a video frame, a survey pass) the same
    control point may be listed again in other frames, each frame a separate
    observation (GPS-surveyed marks seen in several frames of a field video).

This module reads and writes the tables; it does not calibrate.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wingdigitizer import validate as v
from wingdigitizer.calibration.observations import TargetObservations, grid_points
from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import replacing
from wingdigitizer.validate import resolve_image_sizes

__all__ = ["read_control_table", "read_points_table", "write_points_table"]

POINT_COLUMNS = ("camera", "instant", "row", "col", "x", "y")
#: Most rows or columns a grid target may have.
MAX_GRID_SIDE = 10_000
#: Most grid positions (cameras x instants x grid points) a table may span (~3 GB as floats).
MAX_TABLE_CELLS = 200_000_000
CONTROL_COLUMNS = ("camera", "X", "Y", "Z", "x", "y")
#: Units a control table's X, Y, Z may be in (converted to mm on reading).
CONTROL_UNITS = ("mm", "m")


def _csv_rows(path: Path) -> list[list[str]]:
    from wingdigitizer import validate as v

    rows = v.split_csv_text(v.read_text(path, "table"))[0]
    return [r for r in rows if r and any(c.strip() for c in r)]


def _read_rows(path: Path, need: Sequence[str]) -> tuple[dict[str, int], list[list[str]]]:
    from wingdigitizer import validate as v

    rows = _csv_rows(path)
    if not rows:
        raise InputError("the table is empty", path=path)
    header = [h.lower() for h in v.check_header(rows[0], path=path)]
    for ln, r in enumerate(rows[1:], start=2):
        v.check_row_width(r, len(header), ln, path=path)
    cols: dict[str, int] = {}
    for name in need:
        if name not in header:
            raise InputError(
                f"missing column {name!r}; the header must name the columns "
                f"{', '.join(need)} (found {', '.join(header)})",
                path=path,
            )
        cols[name] = header.index(name)
    body = rows[1:]
    if not body:
        raise InputError("the table has a header but no rows", path=path)
    return cols, body


def _number(text: str, what: str, line: int, path: Path) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"line {line}: {what} must be a number, got {text!r}", path=path) from None
    if not np.isfinite(v):
        raise InputError(f"line {line}: {what} is not finite ({text!r})", path=path)
    return v


def read_points_table(
    path: str | os.PathLike,
    image_sizes: Sequence[tuple[int, int]],
    *,
    pitch: float,
    grid_shape: tuple[int, int] | None = None,
    dot_diameter: float | None = None,
) -> TargetObservations:
    """Read a ``camera, instant, row, col, x, y`` table of grid points.

    Parameters
    ----------
    path : path-like
    image_sizes : sequence of (width, height), or dict of camera name to (width, height)
        One per camera, in order of first appearance in the table; or one for all.
    pitch : float
        Grid pitch, mm.
    grid_shape : (rows, cols), optional
        Default: one more than the largest row and column in the table.
    dot_diameter : float, optional
        Dot diameter (mm) for circular dots (perspective-bias estimate); None for corners.

    Returns
    -------
    TargetObservations
    """
    path = Path(path)
    if grid_shape is not None:
        grid_shape = (
            v.as_int(grid_shape[0], "the grid rows", lo=1, hi=MAX_GRID_SIDE),
            v.as_int(grid_shape[1], "the grid columns", lo=1, hi=MAX_GRID_SIDE),
        )
    fast = _read_points_fast(path, grid_shape)
    if fast is not None:
        cams, insts, recs = fast
    else:
        cams, insts, recs = _read_points_slow(path, grid_shape)
    return _points_observations(
        path, cams, insts, recs, image_sizes, pitch, grid_shape, dot_diameter
    )


def _read_points_fast(path: Path, grid_shape: tuple[int, int] | None):
    """The table parsed column-wise with numpy (46,000 rows in ~0.1 s), or None.

    None (and the line-by-line reader, which names the bad line) for anything unusual:
    quotes, ragged rows, non-numbers, non-integer rows or columns, indices outside the
    grid or above `MAX_GRID_SIDE`, empty names.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return None
    if '"' in text or ";" in text or "\t" in text:
        return None
    head, _, body = text.replace("\r\n", "\n").partition("\n")
    header = [h.strip().lower() for h in head.split(",")]
    if any(c not in header for c in POINT_COLUMNS) or len(set(header)) != len(header):
        return None  # the line-by-line reader says what is wrong
    body = body.rstrip("\n")
    if not body or "\n\n" in body:
        return None
    width = len(header)
    n_rows = body.count("\n") + 1
    flat = body.replace("\n", ",").split(",")
    if len(flat) != n_rows * width:
        return None  # ragged rows: the line-by-line reader names the line
    try:
        num = {
            c: np.array(flat[header.index(c) :: width], dtype=float)
            for c in ("row", "col", "x", "y")
        }
    except ValueError:
        return None
    if not all(np.isfinite(v).all() for v in num.values()):
        return None
    rc = np.stack([num["row"], num["col"]])
    if np.any(rc != np.round(rc)) or np.any(rc < 0) or np.any(rc >= MAX_GRID_SIDE):
        return None
    if grid_shape is not None and (
        np.any(rc[0] >= grid_shape[0]) or np.any(rc[1] >= grid_shape[1])
    ):
        return None

    def first_order(col):
        # Names in order of first appearance, and each row's index into them.
        index: dict[str, int] = {}
        idx = np.fromiter(
            (index.setdefault(v.strip(), len(index)) for v in col), int, count=len(col)
        )
        return list(index), idx

    cams, k = first_order(flat[header.index("camera") :: width])
    insts, i = first_order(flat[header.index("instant") :: width])
    if "" in cams or "" in insts:
        return None
    lines_no = np.arange(2, n_rows + 2)
    recs = np.column_stack([k, i, num["row"], num["col"], num["x"], num["y"], lines_no])
    return cams, insts, recs


def _read_points_slow(path: Path, grid_shape: tuple[int, int] | None):
    cols, body = _read_rows(path, POINT_COLUMNS)
    cams: list[str] = []
    insts: list[str] = []
    recs = []
    for ln, r in enumerate(body, start=2):
        try:
            cam, inst = r[cols["camera"]].strip(), r[cols["instant"]].strip()
            vals = [r[cols[c]] for c in ("row", "col", "x", "y")]
        except IndexError:
            raise InputError(f"line {ln}: too few columns", path=path) from None
        row = _number(vals[0], "row", ln, path)
        col = _number(vals[1], "col", ln, path)
        if row != int(row) or col != int(col) or row < 0 or col < 0:
            raise InputError(
                f"line {ln}: row and col must be integers >= 0, got {vals[0]!r}, {vals[1]!r}",
                path=path,
            )
        # Checked here, line by line, before anything is sized from these indices.
        if grid_shape is not None and (row >= grid_shape[0] or col >= grid_shape[1]):
            raise InputError(
                f"line {ln}: point ({int(row)}, {int(col)}) is outside the "
                f"{grid_shape[0]}x{grid_shape[1]} grid (rows and columns count "
                "from 0)",
                path=path,
            )
        if row >= MAX_GRID_SIDE or col >= MAX_GRID_SIDE:
            raise InputError(
                f"line {ln}: row and col must be below {MAX_GRID_SIDE}, got "
                f"{vals[0]!r}, {vals[1]!r}",
                path=path,
            )
        x = _number(vals[2], "x", ln, path)
        y = _number(vals[3], "y", ln, path)
        if not cam or not inst:
            raise InputError(f"line {ln}: camera and instant must not be empty", path=path)
        if cam not in cams:
            cams.append(cam)
        if inst not in insts:
            insts.append(inst)
        recs.append((cams.index(cam), insts.index(inst), int(row), int(col), x, y, ln))
    return cams, insts, np.array(recs, float)


def _points_observations(path, cams, insts, recs, image_sizes, pitch, grid_shape, dot_diameter):
    image_sizes = resolve_image_sizes(image_sizes, cams, path=path)
    a = recs[:, :6]
    nr = int(a[:, 2].max()) + 1
    ncol = int(a[:, 3].max()) + 1
    if grid_shape is None:
        grid_shape = (nr, ncol)
    rows_, cols_ = grid_shape
    if nr > rows_ or ncol > cols_:
        raise InputError(
            f"the table has rows up to {nr - 1} and columns up to {ncol - 1}, "
            f"outside the {rows_}x{cols_} grid",
            path=path,
        )
    cells = len(cams) * len(insts) * rows_ * cols_
    if cells > MAX_TABLE_CELLS:
        raise InputError(
            f"{len(cams)} cameras x {len(insts)} instants x a {rows_}x{cols_} grid "
            f"is more than {MAX_TABLE_CELLS:.0e} grid positions; check --grid and "
            "the row and col columns",
            path=path,
        )
    pts, _ = grid_points(rows_, cols_, pitch)
    uv = np.full((len(cams), len(insts), rows_ * cols_, 2), np.nan)
    k, i = a[:, 0].astype(int), a[:, 1].astype(int)
    j = a[:, 2].astype(int) * cols_ + a[:, 3].astype(int)
    key = (k * len(insts) + i) * rows_ * cols_ + j
    uniq, count = np.unique(key, return_counts=True)
    if np.any(count > 1):
        dup = recs[int(np.flatnonzero(key == uniq[count > 1][0])[1])]
        raise InputError(
            f"line {int(dup[6])}: camera {cams[int(dup[0])]!r}, instant {insts[int(dup[1])]!r}, "
            f"point ({int(dup[2])}, {int(dup[3])}) is listed twice",
            path=path,
        )
    uv[k, i, j] = a[:, 4:6]
    for kk, (w, h) in enumerate(image_sizes):
        xy = a[k == kk, 4:6]
        if xy.size and (
            xy.min() < -0.5 - 1 or xy[:, 0].max() > w + 0.5 or xy[:, 1].max() > h + 0.5
        ):
            raise InputError(
                f"camera {cams[kk]!r} has points outside its {w}x{h} image; check --image-size "
                "and the order of the cameras",
                path=path,
            )
    sources = {(c, n): f"{path.name}: camera {c}, instant {n}" for c in cams for n in insts}
    return TargetObservations(
        tuple(cams),
        tuple(image_sizes),
        tuple(insts),
        pts,
        uv,
        grid_shape=(rows_, cols_),
        dot_diameter=dot_diameter,
        sources=sources,
    )


def read_control_table(
    path: str | os.PathLike, image_sizes: Sequence[tuple[int, int]], *, units: str = "mm"
) -> TargetObservations:
    """Read a ``camera, X, Y, Z, x, y[, frame]`` table of a 3D control object (one instant).

    Points with the same (X, Y, Z) (and frame) in different cameras are the same point.
    ``units`` ("mm" or "m") is the unit of X, Y, Z; the observations are in mm.
    """
    if units not in CONTROL_UNITS:
        raise InputError(f"control units must be one of {', '.join(CONTROL_UNITS)}, got {units!r}")
    path = Path(path)
    # Column names X and x differ only in case: read the header case-sensitively.
    from wingdigitizer import validate as v

    rows = _csv_rows(path)
    if len(rows) < 2:
        raise InputError("the table needs a header and rows", path=path)
    header = v.check_header(rows[0], path=path, case_sensitive=True)
    for ln, r in enumerate(rows[1:], start=2):
        v.check_row_width(r, len(header), ln, path=path)
    need = CONTROL_COLUMNS
    low = [h.lower() for h in header]
    idx = {}
    for n in need:
        if n in header:
            idx[n] = header.index(n)
        elif n == "camera" and "camera" in low:
            idx[n] = low.index("camera")
        else:
            raise InputError(
                f"missing column {n!r}; a control table has the columns camera, X, Y, Z (mm), "
                f"x, y (px) (found {', '.join(header)})",
                path=path,
            )
    frame_col = low.index("frame") if "frame" in low else None
    cams: list[str] = []
    frames: list[str] = []
    recs = []
    for ln, r in enumerate(rows[1:], start=2):
        try:
            cam = r[idx["camera"]].strip()
            vals = [_number(r[idx[n]], n, ln, path) for n in ("X", "Y", "Z", "x", "y")]
            fr = r[frame_col].strip() if frame_col is not None else ""
        except IndexError:
            raise InputError(f"line {ln}: too few columns", path=path) from None
        if cam not in cams:
            cams.append(cam)
        if fr not in frames:
            frames.append(fr)
        recs.append([cams.index(cam), *vals, frames.index(fr)])
    image_sizes = resolve_image_sizes(image_sizes, cams, path=path)
    a = np.array(recs, float)
    if units == "m":
        a[:, 1:4] *= 1000.0
    # A point is (frame, X, Y, Z): the same mark in two frames is two observations of it.
    keyed = np.column_stack([a[:, 6], np.round(a[:, 1:4], 9)])
    uniq, inv = np.unique(keyed, axis=0, return_inverse=True)
    pts = uniq[:, 1:]
    inv = inv.reshape(-1)
    uv = np.full((len(cams), 1, len(pts), 2), np.nan)
    k = a[:, 0].astype(int)
    if len(np.unique(k * len(pts) + inv)) != len(k):
        where = "" if frame_col is None else " in one frame"
        raise InputError(
            f"a camera lists the same control point twice{where}"
            + (
                "; to use a point in several frames, add a 'frame' column"
                if frame_col is None
                else ""
            ),
            path=path,
        )
    uv[k, 0, inv] = a[:, 4:6]
    return TargetObservations(
        tuple(cams),
        tuple(image_sizes),
        ("control",),
        pts,
        uv,
        sources={(c, "control"): f"{path.name}: camera {c}" for c in cams},
    )


def write_points_table(path: str | os.PathLike, obs: TargetObservations) -> Path:
    """Write grid observations as a ``camera, instant, row, col, x, y`` table."""
    path = Path(path)
    lab = obs.labels
    if lab is None:
        raise InputError("write_points_table needs grid observations (with rows and columns)")
    with (
        replacing(path, kind="text", what="points table") as tmp,
        open(tmp, "w", newline="", encoding="utf-8") as f,
    ):
        w = csv.writer(f)
        w.writerow(POINT_COLUMNS)
        for k, cam in enumerate(obs.camera_names):
            for i, inst in enumerate(obs.instant_names):
                for j in np.flatnonzero(obs.seen[k, i]):
                    w.writerow(
                        [
                            cam,
                            inst,
                            int(lab[j, 0]),
                            int(lab[j, 1]),
                            repr(float(obs.uv[k, i, j, 0])),
                            repr(float(obs.uv[k, i, j, 1])),
                        ]
                    )
    return path


#: caliscope's ``xy_<BOARD>.csv`` columns (``point_id`` in older files, ``keypoint_id`` now).
CALISCOPE_COLUMNS = (
    "sync_index",
    "cam_id",
    "img_loc_x",
    "img_loc_y",
    "obj_loc_x",
    "obj_loc_y",
    "obj_loc_z",
)


def is_caliscope_xy(path: str | os.PathLike) -> bool:
    """Whether the CSV's header is caliscope's ``xy_<BOARD>.csv`` (img_loc_x, obj_loc_x, ...)."""
    try:
        with open(path, encoding="utf-8-sig") as fh:
            head = [h.strip().lower() for h in fh.readline().split(",")]
    except (OSError, UnicodeDecodeError):
        return False
    return all(c in head for c in CALISCOPE_COLUMNS) and (
        "keypoint_id" in head or "point_id" in head
    )


def read_caliscope_xy(
    path: str | os.PathLike, image_sizes, *, units: str | None = None
) -> tuple[TargetObservations, dict]:
    """caliscope's board detections (``xy_CHARUCO.csv`` and the like) as observations.

    Columns ``sync_index, cam_id, point_id|keypoint_id, img_loc_x, img_loc_y, obj_loc_x,
    obj_loc_y, obj_loc_z`` (others, such as ``object_id``, ignored). Cameras are
    ``cam_<cam_id>`` in cam_id order (caliscope's own export names), instants the
    sync indices; the board's geometry is its points' ``obj_loc`` (the same for every row
    of a point id; z = 0: a flat board). A board whose points fill a lattice (a ChArUco
    board's inner corners) keeps its rows and columns for the validation's spacing.

    ``units`` is the unit of obj_loc, ``"m"`` or ``"mm"``; default: detected, metres (what
    caliscope writes) when the board is smaller than 5 units across, else mm. Pixels are
    OpenCV's, which are ours.

    Returns the observations (mm) and a description for the report.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise InputError(f"cannot read it ({e.strerror or e})", path=path) from None
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", path=path) from None
    lines = [ln for ln in text.replace("\r\n", "\n").split("\n") if ln.strip()]
    if len(lines) < 2:
        raise InputError("no detections below the header", path=path)
    header = [h.strip().lower() for h in lines[0].split(",")]
    idc = "keypoint_id" if "keypoint_id" in header else "point_id"
    need = (*CALISCOPE_COLUMNS, idc)
    missing = [c for c in need if c not in header]
    if missing:
        raise InputError(
            f"not a caliscope xy file: missing column {missing[0]!r} (needs {', '.join(need)})",
            path=path,
        )
    width = len(header)
    rows = [ln.split(",") for ln in lines[1:]]
    for ln, r in enumerate(rows, start=2):
        if len(r) != width:
            raise InputError(f"line {ln}: {len(r)} fields, the header has {width}", path=path)
    try:
        col = {c: np.array([r[header.index(c)] for r in rows], dtype=float) for c in need}
    except ValueError:
        for ln, r in enumerate(rows, start=2):
            for c in need:
                try:
                    float(r[header.index(c)])
                except ValueError:
                    raise InputError(
                        f"line {ln}: {c} is not a number: {r[header.index(c)]!r}", path=path
                    ) from None
        raise
    for c in need:
        bad = ~np.isfinite(col[c])
        if bad.any():
            raise InputError(f"line {int(np.argmax(bad)) + 2}: {c} is not finite", path=path)
    for c in ("sync_index", "cam_id", idc):
        if np.any(col[c] != np.round(col[c])) or np.any(col[c] < 0):
            ln = int(np.argmax((col[c] != np.round(col[c])) | (col[c] < 0))) + 2
            raise InputError(f"line {ln}: {c} must be an integer >= 0", path=path)
    cam_ids = np.unique(col["cam_id"]).astype(int)
    syncs = np.unique(col["sync_index"]).astype(int)
    pids = np.unique(col[idc]).astype(int)
    obj = np.stack([col["obj_loc_x"], col["obj_loc_y"], col["obj_loc_z"]], -1)
    j_of = np.searchsorted(pids, col[idc].astype(int))
    _, first = np.unique(j_of, return_index=True)
    pts = obj[first]  # each point's obj_loc on its first line
    extent = float(np.ptp(pts[:, :2], axis=0).max()) if len(pids) > 1 else 0.0
    spread = np.abs(obj - pts[j_of]).max(-1)
    if np.any(spread > 1e-6 * max(extent, 1e-9)):
        ln = int(np.argmax(spread)) + 2
        raise InputError(
            f"line {ln}: point {int(col[idc][ln - 2])} has another obj_loc than on "
            "its other lines (one board per file)",
            path=path,
        )
    if np.ptp(pts[:, 2]) > 1e-6 * max(extent, 1e-9):
        raise InputError(
            "obj_loc_z varies: the board must be flat (a 3D target is a --control table)", path=path
        )
    detected = units is None
    if units is None:
        units = "m" if extent < 5.0 else "mm"
    if units not in ("m", "mm"):
        raise InputError(f"--units must be mm or m, got {units!r}")
    scale = 1000.0 if units == "m" else 1.0
    pts = (pts - [0.0, 0.0, pts[0, 2]]) * scale
    cams = [f"cam_{c}" for c in cam_ids]
    insts = [str(s) for s in syncs]
    image_sizes = resolve_image_sizes(image_sizes, cams, path=path, order="in cam_id order")
    k = np.searchsorted(cam_ids, col["cam_id"].astype(int))
    i = np.searchsorted(syncs, col["sync_index"].astype(int))
    key = (k * len(syncs) + i) * len(pids) + j_of
    uniq, count = np.unique(key, return_counts=True)
    if np.any(count > 1):
        ln = int(np.flatnonzero(key == uniq[count > 1][0])[1]) + 2
        raise InputError(
            f"line {ln}: camera {cams[k[ln - 2]]}, sync_index {insts[i[ln - 2]]}, "
            f"point {pids[j_of[ln - 2]]} is listed twice",
            path=path,
        )
    # A lattice (ChArUco inner corners, point ids row-major): rows and columns kept.
    grid_shape = None
    ux = np.unique(np.round(pts[:, 0], 6))
    uy = np.unique(np.round(pts[:, 1], 6))
    order = np.arange(len(pids))
    if len(ux) * len(uy) == len(pids) and len(pids) >= 4:
        r = np.searchsorted(uy, np.round(pts[:, 1], 6))
        c = np.searchsorted(ux, np.round(pts[:, 0], 6))
        lattice = r * len(ux) + c
        if len(np.unique(lattice)) == len(pids):
            pitch_x, pitch_y = np.diff(ux), np.diff(uy)
            if (len(ux) < 2 or np.allclose(pitch_x, pitch_x[0], rtol=1e-6)) and (
                len(uy) < 2 or np.allclose(pitch_y, pitch_y[0], rtol=1e-6)
            ):
                order = np.argsort(lattice)
                grid_shape = (len(uy), len(ux))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    uv = np.full((len(cams), len(insts), len(pids), 2), np.nan)
    uv[k, i, inv[j_of]] = np.stack([col["img_loc_x"], col["img_loc_y"]], -1)
    for kk, (w, h) in enumerate(image_sizes):
        xy = uv[kk][np.isfinite(uv[kk, ..., 0])]
        if xy.size and (xy.min() < -1.5 or xy[:, 0].max() > w + 0.5 or xy[:, 1].max() > h + 0.5):
            raise InputError(
                f"{cams[kk]} has points outside its {w}x{h} image; check --image-size", path=path
            )
    sources = {(c, n): f"{path.name}: {c}, sync_index {n}" for c in cams for n in insts}
    obs = TargetObservations(
        tuple(cams),
        tuple(image_sizes),
        tuple(insts),
        pts[order],
        uv,
        grid_shape=grid_shape,
        sources=sources,
    )
    desc = {
        "kind": "caliscope xy",
        "file": str(path),
        "units": units,
        "units_detected": detected,
        "point_id_column": idc,
        "n_points": len(pids),
        "grid": list(grid_shape) if grid_shape else None,
        "note": f"board geometry from obj_loc (in {units}"
        + (
            ", detected: the board is smaller than 5 units across"
            if detected and units == "m"
            else ""
        )
        + "), converted to mm",
    }
    return obs, desc
