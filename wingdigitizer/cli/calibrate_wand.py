"""`wingdigitizer calibrate --wand ...` and `--self ...`: wand and self-calibration from digitized points.

    wingdigitizer calibrate --wand WAND_FILE [--wand-points END1,END2] --wand-length L \
        [--units mm|m] [--background BG_FILE] [--background-points NAMES] \
        [--axes AXES_FILE [--axes-points NAMES] [--axes-plane]] [--origin upper-left|lower-left] \
        [--image-size WxH | --image-size NAME=WxH ...] [--focal PX ...] -o calib.json
    wingdigitizer calibrate --self POINTS_FILE [--camera-distance I,J,D] \
        --image-size WxH ... -o calib.json

The files are DLTdv8 / easyWand xypts CSVs (``pt1_cam1_X, pt1_cam1_Y, ...``), points tables
(``camera,frame,point,x,y``) or wingdigitizer projects (`wingdigitizer.calibration.wand_input`
tells them apart): the wand file has two points (the wand's ends; ``--wand-points`` chooses
them from more), the background and self-calibration files any number of points (each point
in each frame is one unknown 3D position), the axes file three points (origin, a point on +x,
a point on +z) or, with ``--axes-plane``, the origin, a point on +x and points in the
xy-plane. The arguments are added to the ``calibrate`` parser by `add_arguments`; `run` is
called by `wingdigitizer.cli.calibrate` when ``--wand`` or ``--self`` is given.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_arguments", "wants_wand", "run"]

_UNITS_MM = {"mm": 1.0, "m": 1000.0}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``calibrate`` options of wand and self-calibration."""
    group = p.add_argument_group("wand and self-calibration (xypts CSV, points table or project)")

    class _Group:  # an option another part of `calibrate` already defines is shared, not redefined
        @staticmethod
        def add_argument(*names, **kw):
            if not any(n in p._option_string_actions for n in names):
                group.add_argument(*names, **kw)

    g = _Group()
    g.add_argument(
        "--wand",
        metavar="WAND_FILE",
        help="wand calibration from a DLTdv8 / "
        "easyWand xypts CSV with two points (the wand's ends), a points table "
        "(camera,frame,point,x,y) or a wingdigitizer project (.wdproj, with "
        "--wand-points)",
    )
    g.add_argument(
        "--wand-length",
        type=float,
        metavar="L",
        help="distance between the wand's ends, in --units",
    )
    g.add_argument(
        "--background",
        metavar="BG_xypts.csv",
        help="further points seen by two or more cameras (easyWand's background points)",
    )
    g.add_argument(
        "--wand-points",
        metavar="END1,END2",
        help="the wand's ends: two point "
        "names of a project or points table (or xypts labels pt1,pt2)",
    )
    g.add_argument(
        "--background-points",
        metavar="NAMES",
        help="points (comma-separated) of "
        "the --background file, or of the --wand project, used as background "
        "points; with --self: the points used",
    )
    g.add_argument(
        "--axes",
        metavar="AXES_FILE",
        help="points setting the world frame: "
        "origin, a point on +x, a point on +z (or with --axes-plane: origin, +x, "
        "points in the xy-plane)",
    )
    g.add_argument("--axes-points", metavar="NAMES", help="the axis points of --axes, in order")
    g.add_argument(
        "--axes-plane",
        action="store_true",
        help="the axis points are the origin, "
        "a point on +x and 1+ points in the xy-plane (the first on the +y side); +z "
        "is the plane's normal",
    )
    g.add_argument(
        "--self",
        dest="self_points",
        metavar="POINTS_FILE",
        help="self-calibration from points of unknown 3D position (LED, laser)",
    )
    g.add_argument(
        "--no-resync",
        action="store_true",
        help="with --wand: do not look for cameras out of sync (by default a camera found to "
        "see the wand a fraction of a frame late or early has its points moved back in time)",
    )
    g.add_argument(
        "--camera-distance",
        metavar="I,J,D",
        help="with --self: cameras I and J (1-based) are D apart (in --units); sets the scale",
    )
    options.add_origin(
        g,
        help="pixel origin of the xypts files: DLTdv8 upper-left (default); "
        "DLTdv 5-7 / easyWand 5 / Argus lower-left",
    )
    options.add_units(
        g,
        choices=tuple(_UNITS_MM),
        default="mm",
        help="unit of --wand-length and --camera-distance (the calibration is in mm)",
    )
    g.add_argument(
        "--focal",
        type=float,
        action="append",
        metavar="PX",
        help="principal distance to start from, px (once, or once per camera); "
        "default estimated from the points",
    )


def wants_wand(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "wand", None) or getattr(args, "self_points", None))


def _names(arg: str | None, what: str) -> list[str] | None:
    if not arg:
        return None
    names = [n.strip() for n in arg.split(",") if n.strip()]
    if not names:
        raise InputError(f"{what}: give point names separated by commas")
    return names


def _read(
    path: str,
    origin: str,
    heights,
    what: str,
    points: list[str] | None = None,
    n_points: int | None = None,
    cameras: list[str] | None = None,
):
    """The (n_cameras, n_frames, n_points, 2) points of ``path`` (any format wand_input reads),
    the chosen points, in the order of ``cameras`` when both name their cameras."""
    from wingdigitizer.calibration.wand_input import read_point_tracks

    tracks = read_point_tracks(path, origin=origin, image_heights=heights)
    if points is not None:
        tracks = tracks.select(points, f"{what} points")
    xy = tracks.xy
    if cameras is not None and tracks.cameras is not None:
        extra = [c for c in tracks.cameras if c not in cameras]
        if extra:
            raise InputError(
                f"the {what} file has cameras {', '.join(extra)} that the wand "
                f"file has not ({', '.join(cameras)})",
                path=path,
            )
        out = np.full((len(cameras), *xy.shape[1:]), np.nan)
        for k, c in enumerate(tracks.cameras):
            out[cameras.index(c)] = xy[k]
        xy = out
    if cameras is not None and xy.shape[0] != len(cameras):
        raise InputError(
            f"{xy.shape[0]} cameras in this {what} file but {len(cameras)} in the "
            "wand (or points) file",
            path=path,
        )
    if n_points is not None and xy.shape[2] != n_points:
        article = "an" if what[0] in "aeiou" else "a"
        raise InputError(
            f"{article} {what} file must have {n_points} points, this one has "
            f"{xy.shape[2]} ({', '.join(tracks.points)}); choose them with "
            f"--{what}-points",
            path=path,
        )
    return xy, tracks


def _axes(xy: np.ndarray, path: str) -> np.ndarray:
    """(n_cameras, n, 2): for each axis point the first frame where 2+ cameras see it."""
    out = np.full((xy.shape[0], xy.shape[2], 2), np.nan)
    for p in range(xy.shape[2]):
        n = np.isfinite(xy[:, :, p]).all(-1).sum(0)
        frames = np.flatnonzero(n >= 2)
        if not len(frames):
            raise InputError(
                f"axis point {p + 1} is not seen by 2 or more cameras in any frame", path=path
            )
        out[:, p] = xy[:, frames[0], p]
    return out


def run(args: argparse.Namespace, sizes, progress) -> int:
    """Run wand or self-calibration from the parsed ``calibrate`` arguments."""
    from wingdigitizer.calibration.wand import self_calibrate

    if args.wand and args.self_points:
        raise InputError("give --wand or --self, not both")
    if args.camdirs or args.points or args.control:
        raise InputError(
            "--wand/--self take files of digitized points, not image folders, --points or --control"
        )
    from wingdigitizer.validate import resolve_image_sizes

    first = args.wand or args.self_points
    what = "wand" if args.wand else "points"
    wand_points = _names(getattr(args, "wand_points", None), "--wand-points")
    if wand_points is not None and not args.wand:
        raise InputError("--wand-points is for --wand")
    if wand_points is not None and len(wand_points) != 2:
        raise InputError(
            f"--wand-points takes exactly two names (the wand's ends), got "
            f"{len(wand_points)}: {','.join(wand_points)}"
        )
    _, main = _read(first, "upper-left", None, what)  # cameras, names, sizes
    cams = list(main.cameras) if main.cameras else [f"cam{k + 1}" for k in range(main.n_cameras)]
    spec = sizes if sizes is not None else main.image_sizes
    sizes = resolve_image_sizes(spec, cams, path=first, order="as in the file")
    heights = [h for _, h in sizes] if args.origin == "lower-left" else None
    unit = _UNITS_MM.get(getattr(args, "units", None) or "mm")
    if unit is None:
        raise InputError(f"--units must be mm or m for --wand/--self, got {args.units!r}")
    focal = None
    if args.focal:
        if len(args.focal) not in (1, len(sizes)):
            raise InputError(f"--focal: give one value or one per camera ({len(sizes)})")
        focal = args.focal if len(args.focal) > 1 else args.focal * len(sizes)
        from wingdigitizer import validate as v

        for f, (w, h) in zip(focal, sizes, strict=True):
            side = max(w, h)
            v.as_float(
                f,
                f"--focal (px) for a {w}x{h} image",
                lo=v.MIN_FOCAL_RATIO * side,
                hi=v.MAX_FOCAL_RATIO * side,
            )
    axes = None
    axis_mode = "plane" if getattr(args, "axes_plane", False) else "xz"
    if args.axes:
        ax, _ = _read(
            args.axes,
            args.origin,
            heights,
            "axes",
            _names(getattr(args, "axes_points", None), "--axes-points"),
            3 if axis_mode == "xz" else None,
            cams,
        )
        if ax.shape[2] < 3:
            raise InputError(
                f"--axes-plane needs 3 or more points, the file has {ax.shape[2]}", path=args.axes
            )
        axes = _axes(ax, args.axes)
    common = {
        "distortion": args.distortion,
        "reject_outliers": not args.no_reject,
        "outlier_threshold": args.reject_sigma,
        "focal": focal,
        "axis_uv": axes,
        "axis_mode": axis_mode,
        "names": cams if main.cameras else None,
        "progress": progress,
    }
    desc = {
        "origin": args.origin,
        "units_given": args.units or "mm",
        "image_sizes": [list(s) for s in sizes],
    }
    if args.wand:
        if args.wand_length is None or not args.wand_length > 0:
            raise InputError("--wand needs --wand-length L > 0 (the distance between its ends)")
        if args.camera_distance:
            raise InputError("--camera-distance is for --self; the wand sets the scale")
        _, tracks = _read(args.wand, args.origin, heights, "wand", wand_points, 2, cams)
        bg = None
        bg_points = _names(getattr(args, "background_points", None), "--background-points")
        if args.background or bg_points:
            b, _ = _read(
                args.background or args.wand,
                args.origin,
                heights,
                "background",
                bg_points,
                None,
                cams,
            )
            bg = b.reshape(b.shape[0], -1, 2)
        desc.update(
            {
                "kind": f"wand ({main.kind})",
                "wand_file": args.wand,
                "wand_points": wand_points,
                "background_file": args.background,
                "wand_length": args.wand_length,
            }
        )
        # The call the GUI makes for a project's wand points (wand_input), on any file's points.
        from wingdigitizer.calibration.wand_input import calibrate_wand_from_session

        common.pop("names")
        ends = wand_points or list(tracks.points)
        result = calibrate_wand_from_session(
            tracks,
            ends,
            args.wand_length * unit,
            image_sizes=sizes,
            background_uv=bg,
            holdout=args.holdout,
            input_description=desc,
            resync=not getattr(args, "no_resync", False),
            **common,
        )
    else:
        if args.wand_length is not None or args.background:
            raise InputError("--wand-length and --background are for --wand")
        pts, _ = _read(
            args.self_points,
            args.origin,
            heights,
            "points",
            _names(getattr(args, "background_points", None), "--background-points"),
            None,
            cams,
        )
        dist = None
        if args.camera_distance:
            try:
                i, j, d = args.camera_distance.split(",")
                dist = (int(i) - 1, int(j) - 1, float(d) * unit)
            except ValueError:
                raise InputError(
                    "--camera-distance must look like 1,2,1500 (cameras I and J, distance)"
                ) from None
            from wingdigitizer import validate as v

            n = len(sizes)
            if not (0 <= dist[0] < n and 0 <= dist[1] < n) or dist[0] == dist[1]:
                raise InputError(
                    f"--camera-distance: I and J must be two different cameras, 1 "
                    f"to {n}, got {i},{j}"
                )
            v.as_float(dist[2], "--camera-distance D (mm)", positive=True, hi=1e7)
        desc.update({"kind": f"self-calibration ({main.kind})", "file": args.self_points})
        result = self_calibrate(
            pts.reshape(pts.shape[0], -1, 2),
            sizes,
            camera_distance=dist,
            holdout=args.holdout,
            input_description=desc,
            **common,
        )
    from wingdigitizer.cli.options import write_unless_absurd

    if (result.report.get("scale") or {}).get("warning"):
        print(f"warning: {result.report['scale']['warning']}", file=sys.stderr)
    return write_unless_absurd(result, args.output, force=getattr(args, "force", False))
