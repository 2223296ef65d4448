"""Digitized points for wand and self-calibration, from any of the files wingdigitizer reads.

`read_point_tracks` takes

- a DLTdv8 / easyWand / Argus **xypts CSV** (``pt1_cam1_X, pt1_cam1_Y, ...``; DLTdv8's
  pixel origin unless ``origin="lower-left"``),
- a **points table**, the long format of ``match-outline --clicks`` and its output
  (columns ``camera,frame,point,x,y`` in any order, other columns ignored; camera and point
  by name, frame 0-based, pixels in wingdigitizer's convention: (0, 0) is the centre of the
  top-left pixel),
- a **wingdigitizer project** (``.wdproj``): its points as digitized or tracked (in the GUI or
  by ``wingdigitizer track``), on the synchronized frames, with the cameras' names and, from
  its calibration or videos, their image sizes,

and tells which it was from the file's content (a clear error when it is none of them).
`calibrate_wand_from_session` is the one call the command line (``calibrate --wand
PROJECT.wdproj --wand-points A,B``) and the GUI (Calibration > Calibrate from wand points)
make for a project's wand.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError

__all__ = [
    "TABLE_COLUMNS",
    "PointTracks",
    "calibrate_wand_from_session",
    "read_point_tracks",
    "session_tracks",
]

TABLE_COLUMNS = ("camera", "frame", "point", "x", "y")
PROJECT_SUFFIXES = (".wdproj",)


@dataclass(frozen=True)
class PointTracks:
    """Points digitized in several cameras.

    Attributes
    ----------
    xy : ndarray of shape (n_cameras, n_frames, n_points, 2), px, NaN where absent
        wingdigitizer's pixel convention.
    points : tuple of str
    cameras : tuple of str, or None when the file numbers its cameras only (xypts)
    image_sizes : tuple of (width, height), or None when the file does not know them
    kind : str
        "xypts", "points table" or "project".
    path : str
    """

    xy: np.ndarray
    points: tuple[str, ...]
    cameras: tuple[str, ...] | None
    image_sizes: tuple[tuple[int, int], ...] | None
    kind: str
    path: str = ""

    @property
    def n_cameras(self) -> int:
        return int(self.xy.shape[0])

    def select(self, names: Sequence[str], what: str = "points") -> PointTracks:
        """These points only, in this order (by name, or 1-based number)."""
        idx = []
        for n in names:
            n = str(n).strip()
            if n in self.points:
                idx.append(self.points.index(n))
            elif n.isdigit() and 1 <= int(n) <= len(self.points):
                idx.append(int(n) - 1)
            else:
                raise InputError(
                    f"{what}: no point named {n!r}; the {self.kind} has "
                    f"{', '.join(self.points) or 'no points'}",
                    path=self.path,
                )
        if len(set(idx)) != len(idx):
            raise InputError(
                f"{what}: the same point given twice ({', '.join(names)})", path=self.path
            )
        return replace(self, xy=self.xy[:, :, idx], points=tuple(self.points[i] for i in idx))


def _is_project(path: Path) -> bool:
    """A project is an HDF5 file (whatever its name); CSV files never start with HDF5's mark."""
    if path.suffix.lower() in PROJECT_SUFFIXES:
        return True
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def read_point_tracks(
    path: str | os.PathLike,
    *,
    origin: str = "upper-left",
    image_heights: Sequence[int] | None = None,
) -> PointTracks:
    """The points of an xypts CSV, a points table or a project (told apart by content).

    ``origin`` and ``image_heights`` apply to xypts files only (their pixel origin); tables
    and projects are in wingdigitizer's convention.

    Raises
    ------
    InputError
        The file is missing, unreadable, or none of the three; or its content is bad (the
        message names the file and the line).
    """
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", path=p)
    if _is_project(p):
        from wingdigitizer.io.project import load_project

        session = load_project(p, read_only=True)
        return session_tracks(session, path=str(p))
    from wingdigitizer.validate import read_text, split_csv_text

    rows, _ = split_csv_text(read_text(p, "file of digitized points"))
    first = next((r for r in rows if any(c.strip() for c in r)), [])
    header = [h.strip() for h in first]
    while header and not header[-1]:
        header.pop()  # a trailing comma
    lower = [h.lower() for h in header]
    if all(c in lower for c in TABLE_COLUMNS):
        return _read_table(p)
    from wingdigitizer.io.dltdv import _XY_COL, read_xypts

    if header and all(_XY_COL.match(h) for h in header):
        heights = image_heights if origin == "lower-left" else None
        data = read_xypts(p, origin=origin, image_heights=heights)
        return PointTracks(data.xy, tuple(data.labels), None, None, "xypts", str(p))
    raise InputError(
        "not a file of digitized points: expected a DLTdv8 xypts CSV (columns pt1_cam1_X, "
        "pt1_cam1_Y, ...), a points table (columns camera,frame,point,x,y) or a wingdigitizer "
        f"project (.wdproj); the first line is {','.join(header[:6])!r}",
        path=p,
    )


def _natural_key(name: str) -> list:
    """Sort key: ``cam2`` before ``cam10`` (digits compared as numbers)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _read_table(path: Path) -> PointTracks:
    """A long-format points table (camera,frame,point,x,y); cameras in natural order of their
    names, points in order of first appearance. Empty x or y (a point not found, as ``match-outline`` writes) is absent."""
    from wingdigitizer.validate import check_header, check_row_width, read_text, split_csv_text

    text = read_text(path, "points table")
    table, _ = split_csv_text(text)
    table = [r for r in table if any(c.strip() for c in r)]
    header = check_header(table[0], path=path) if table else []
    for ln, r in enumerate(table[1:], start=2):
        check_row_width(r, len(header), ln, path=path)
    reader = [
        dict(zip(header, [*r, *[""] * (len(header) - len(r))], strict=False)) for r in table[1:]
    ]
    rows = []
    cams: list[str] = []
    pts: list[str] = []
    for lineno, row in enumerate(reader, start=2):
        rec = {k.strip().lower(): (v or "").strip() for k, v in row.items() if k is not None}
        if not any(rec.get(c) for c in TABLE_COLUMNS):
            continue
        cam, point = rec["camera"], rec["point"]
        if not cam or not point:
            raise InputError(f"line {lineno}: empty camera or point name", path=path)
        try:
            frame = int(rec["frame"])
        except ValueError:
            raise InputError(
                f"line {lineno}: frame {rec['frame']!r} is not a whole number", path=path
            ) from None
        if frame < 0:
            raise InputError(
                f"line {lineno}: frame {frame} is negative (frames are 0-based)", path=path
            )
        if rec["x"] == "" or rec["y"] == "":
            x = y = math.nan
        else:
            try:
                x, y = float(rec["x"]), float(rec["y"])
            except ValueError:
                raise InputError(
                    f"line {lineno}: x and y must be numbers, got {rec['x']!r}, {rec['y']!r}",
                    path=path,
                ) from None
            from wingdigitizer.validate import MAX_PIXEL

            if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > MAX_PIXEL:
                raise InputError(
                    f"line {lineno}: x, y = {x}, {y} is not a pixel position", path=path
                )
        if cam not in cams:
            cams.append(cam)
        if point not in pts:
            pts.append(point)
        rows.append((lineno, cams.index(cam), frame, pts.index(point), x, y))
    if not rows:
        raise InputError("the points table has no rows", path=path)
    # cameras in natural order of their names (cam2 before cam10), whatever the rows' order:
    # camera 1 is then the same camera as in the other tools' files (DLTdv8 columns, DLT CSVs)
    order = sorted(range(len(cams)), key=lambda i: _natural_key(cams[i]))
    rank = {old: new for new, old in enumerate(order)}
    cams = [cams[i] for i in order]
    rows = [(ln, rank[c], f, q, x, y) for ln, c, f, q, x, y in rows]
    nf = max(r[2] for r in rows) + 1
    from wingdigitizer.validate import check_allocation

    last = max(rows, key=lambda r: r[2])
    check_allocation(
        (len(cams), nf, len(pts), 2),
        f"frame {nf - 1} (line {last[0]}): the points table",
        path=path,
    )
    xy = np.full((len(cams), nf, len(pts), 2), np.nan)
    seen: dict[tuple[int, int, int], int] = {}
    for lineno, c, f, q, x, y in rows:
        if (c, f, q) in seen:
            raise InputError(
                f"line {lineno}: camera {cams[c]!r}, frame {f}, point {pts[q]!r} "
                f"is already on line {seen[(c, f, q)]}",
                path=path,
            )
        seen[(c, f, q)] = lineno
        xy[c, f, q] = (x, y)
    return PointTracks(xy, tuple(pts), tuple(cams), None, "points table", str(path))


def _session_sizes(session) -> tuple[tuple[int, int], ...] | None:
    """(width, height) per camera from the project's calibration, else its videos."""
    rig = getattr(session, "calibration", None)
    if rig is not None:
        return tuple((int(c.image_size[0]), int(c.image_size[1])) for c in rig.cameras)
    sources = list(getattr(session, "sources", ()) or ())
    if len(sources) != session.n_cameras or any(s is None for s in sources):
        return None
    from wingdigitizer.media.factory import open_source

    sizes = []
    for s in sources:
        try:
            src = open_source(s)
        except (InputError, OSError):
            return None
        try:
            sizes.append((int(src.width), int(src.height)))
        finally:
            src.close()
    return tuple(sizes)


def session_tracks(session, *, path: str = "") -> PointTracks:
    """A session's points (a copy) as `PointTracks`, with its camera names and image sizes."""
    xy = np.array(session.xy, dtype=float)
    return PointTracks(
        xy,
        tuple(session.point_names),
        tuple(session.camera_names),
        _session_sizes(session),
        "project",
        path or str(getattr(session, "path", "") or ""),
    )


def calibrate_wand_from_session(
    session,
    wand_points: Sequence[str],
    wand_length_mm: float,
    *,
    image_sizes: Sequence[tuple[int, int]] | None = None,
    background_points: Sequence[str] = (),
    output: str | os.PathLike | None = None,
    progress=None,
    cancel=None,
    **kwargs,
):
    """Wand calibration from two points digitized or tracked in a project.

    Parameters
    ----------
    session : Session or PointTracks
        The project (its points are copied at the call) or tracks already read.
    wand_points : (str, str)
        Names of the wand's two ends.
    wand_length_mm : float
    image_sizes : sequence of (width, height), optional
        Default: the project's calibration or videos.
    background_points : sequence of str
        Further points of the project (each point in each frame one unknown position).
    output : path, optional
        Write the calibration there (atomically) when done.
    kwargs
        Passed to `wingdigitizer.calibration.wand.calibrate_wand` (distortion, holdout, ...).

    Returns
    -------
    WandCalibrationResult
    """
    from wingdigitizer.calibration.wand import calibrate_wand

    tracks = session if isinstance(session, PointTracks) else session_tracks(session)
    if len(wand_points) != 2:
        raise InputError(f"the wand has two ends: give two point names, got {len(wand_points)}")
    wand = tracks.select(wand_points, "wand points")
    sizes = image_sizes if image_sizes is not None else tracks.image_sizes
    if sizes is None:
        raise InputError(
            "the image sizes are unknown (the project has no calibration and its "
            "videos cannot be opened): give them (--image-size WxH)",
            path=tracks.path or None,
        )
    sizes = [(int(s[0]), int(s[1])) for s in sizes]
    if len(sizes) != tracks.n_cameras:
        raise InputError(f"{len(sizes)} image sizes for {tracks.n_cameras} cameras")
    n_both = int((np.isfinite(wand.xy).all(-1).all(-1).sum(0) >= 2).sum())
    if n_both < 2:
        raise InputError(
            f"points {wand.points[0]!r} and {wand.points[1]!r} are both seen by "
            f"two or more cameras in {n_both} frames: digitize or track the wand's "
            "ends first",
            path=tracks.path or None,
        )
    bg = None
    if background_points:
        b = tracks.select(background_points, "background points").xy
        bg = b.reshape(b.shape[0], -1, 2)
    desc = kwargs.pop("input_description", None) or {
        "kind": f"wand ({tracks.kind})",
        "wand_file": tracks.path,
        "wand_points": list(wand.points),
        "wand_length": float(wand_length_mm),
        "units_given": "mm",
        "image_sizes": [list(s) for s in sizes],
    }
    if bg is None:
        bg = kwargs.pop("background_uv", None)
    elif kwargs.get("background_uv") is not None:
        raise InputError("give background points by name or as an array, not both")
    result = calibrate_wand(
        wand.xy,
        float(wand_length_mm),
        sizes,
        background_uv=bg,
        names=list(tracks.cameras) if tracks.cameras else None,
        input_description=desc,
        progress=progress,
        cancel=cancel,
        **kwargs,
    )
    if output is not None:
        result.save(output)
    return result
