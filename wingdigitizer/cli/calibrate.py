"""`wingdigitizer calibrate`: the command line over `wingdigitizer.calibration.pipeline`.

    wingdigitizer calibrate --grid 22x22 --pitch 2 [--dot-diameter 1] \\
        [--distortion none|radial|brown] CAMDIR [CAMDIR ...] -o calib.json
    wingdigitizer calibrate --target chessboard --grid 6x9 --pitch 25 CAMDIR [...] -o calib.json
    wingdigitizer calibrate --target charuco --grid 5x7 --pitch 30 --marker-size 22 \
        [--dictionary DICT_4X4_50] CAMDIR [...] -o calib.json
    wingdigitizer calibrate --points table.csv --image-size 1024x1024 [...] --pitch 2 -o calib.json
    wingdigitizer calibrate --control object.csv --image-size 1024x1024 [...] -o calib.json
    wingdigitizer calibrate --wand WAND_xypts.csv --wand-length L --image-size WxH [...] -o c.json
    wingdigitizer calibrate --self POINTS_xypts.csv --image-size WxH [...] -o calib.json

Progress (per image, per optimizer iteration) goes to stderr, the report to
stdout; the report is also stored in the calibration file. Bad input is one
line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse

from wingdigitizer.cli import calibrate_wand, options
from wingdigitizer.errors import InputError

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``calibrate`` subcommand (``func=run``)."""
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate cameras from dot-grid images (or a table of detections) by bundle "
        "adjustment",
        description="Calibrate a camera rig by bundle adjustment on a dot grid of known geometry "
        "(Walker, Thomas & Taylor 2009). Give one folder of grid images per camera, in camera "
        "order; images with the same name in different folders were taken at the same instant.",
    )
    p.add_argument("camdirs", nargs="*", metavar="CAMDIR", help="one folder of images per camera")
    options.add_output(
        p,
        metavar="CALIB.json",
        help="calibration file to write",
        force_extra="; also write a result that cannot be right (not converged, "
        "a parameter's standard error above 5%%, a wand length SD above 10%%, a "
        "3D error far beyond the RPE's) instead of refusing it",
    )
    p.add_argument(
        "--target",
        choices=("dots", "chessboard", "charuco"),
        default="dots",
        help="what the images show: a dot grid (default), a chessboard (--grid counts "
        "its inner corners) or a ChArUco board (--grid counts its squares, as "
        "OpenCV's CharucoBoard; partial views are fine)",
    )
    p.add_argument(
        "--grid",
        metavar="ROWSxCOLS",
        help="dots per row and column, e.g. 22x22; chessboard: inner corners; charuco: squares",
    )
    p.add_argument(
        "--pitch",
        type=float,
        metavar="MM",
        help="dot centre spacing (chessboard, ChArUco: square side), mm",
    )
    p.add_argument("--marker-size", type=float, metavar="MM", help="ChArUco marker side, mm")
    p.add_argument(
        "--dictionary",
        default="DICT_4X4_50",
        metavar="NAME",
        help="ChArUco: OpenCV's ArUco dictionary (default DICT_4X4_50)",
    )
    p.add_argument(
        "--legacy-charuco",
        action="store_true",
        help="ChArUco board made with OpenCV before 4.6 (legacy pattern)",
    )
    p.add_argument(
        "--dot-diameter", type=float, metavar="MM", help="dot diameter, mm (default half the pitch)"
    )
    p.add_argument(
        "--distortion",
        choices=("auto", "none", "radial", "brown", "rational"),
        default="auto",
        help="lens model: auto (default: chosen per camera, with the aspect ratio, by "
        "held-out error), none (paper: c only, principal point at the image centre), "
        "radial (+ principal point, k1..k3), brown (+ p1, p2), rational (+ k4..k6, "
        "OpenCV's rational model, for wide-angle lenses)",
    )
    p.add_argument(
        "--aspect",
        action="store_true",
        help="estimate non-square pixels "
        "(fy != fx, an aspect ratio per camera; with auto: for every camera)",
    )
    p.add_argument("--bright-dots", action="store_true", help="bright dots on a dark field")
    p.add_argument(
        "--points",
        metavar="FILE.csv",
        help="calibrate from a table of detections "
        "(columns camera, instant, row, col, x, y) or caliscope's xy_<BOARD>.csv "
        "instead of images",
    )
    p.add_argument(
        "--control",
        metavar="FILE.csv",
        help="calibrate from a 3D control object (columns camera, X, Y, Z, x, y) in one pose",
    )
    options.add_units(
        p,
        choices=("mm", "m"),
        default=None,
        help="with --control: unit "
        "of the table's X, Y, Z (default mm); with a caliscope xy file for --points: "
        "of its obj_loc (default detected: metres, as caliscope writes, for a board "
        "under 5 units across); --wand/--self: of the lengths (default mm); the "
        "calibration is in mm",
    )
    options.add_image_size(
        p,
        help="with --points/--control/--wand/--self: once for all "
        "cameras, once per camera (in order of first appearance), or "
        "NAME=WxH per camera",
    )
    p.add_argument(
        "--holdout",
        type=int,
        metavar="N",
        help="instants held out for validation (default a fifth when there are at least 10)",
    )
    p.add_argument(
        "--origin-grid",
        metavar="NAME",
        help="put the world frame on the grid of this instant (default: camera 1's frame)",
    )
    p.add_argument(
        "--loss",
        choices=("linear", "huber", "soft_l1", "cauchy"),
        default="linear",
        help="robust loss on the reprojection error (default linear)",
    )
    p.add_argument(
        "--loss-scale",
        type=float,
        default=1.0,
        metavar="PX",
        help="where the robust loss starts to down-weight (px)",
    )
    p.add_argument("--no-reject", action="store_true", help="keep detections with outlying RPE")
    p.add_argument(
        "--reject-sigma",
        type=float,
        default=5.0,
        metavar="K",
        help="reject detections with RPE above K robust standard deviations",
    )
    p.add_argument(
        "--ellipse-correction",
        choices=("auto", "on", "off"),
        default="auto",
        help="correct the dots' perspective bias (auto: where it matters)",
    )
    options.add_quiet(p)
    calibrate_wand.add_arguments(p)  # --wand / --self (calibrate_wand.py)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``calibrate``; returns the exit code (bad input and cancelling: see `cli.entry.main`)."""
    progress = options.progress_from(args)
    try:
        return _run(args, progress)
    finally:
        if progress is not None:
            progress.end()


def _run(args: argparse.Namespace, progress) -> int:
    from wingdigitizer.calibration import pipeline
    from wingdigitizer.cli.options import write_unless_absurd

    # Before minutes of bundle adjustment: can the result be written at all?
    inputs = [
        *args.camdirs,
        args.points,
        args.control,
        getattr(args, "wand", None),
        getattr(args, "self_points", None),
        getattr(args, "background", None),
        getattr(args, "axes", None),
    ]
    options.check_output(
        args.output, "calibration file", inputs=inputs, force=args.force, kind="calibration"
    )
    _check_numbers(args)
    common = {
        "distortion": args.distortion,
        "aspect": args.aspect,
        "loss": args.loss,
        "loss_scale": args.loss_scale,
        "reject_outliers": not args.no_reject,
        "outlier_threshold": args.reject_sigma,
    }
    grid_kw = {
        "holdout": args.holdout,
        "origin_grid": args.origin_grid,
        "ellipse_correction": args.ellipse_correction,
    }
    sizes_given = options.image_sizes(args.image_size)
    if calibrate_wand.wants_wand(args):
        return calibrate_wand.run(args, sizes_given, progress)
    if args.pitch is not None and not args.pitch > 0:
        raise InputError(f"--pitch must be > 0 mm, got {args.pitch}")
    if args.points and args.control:
        raise InputError("give --points or --control, not both")
    if (args.points or args.control) and args.camdirs:
        raise InputError("give image folders or --points/--control, not both")
    if args.points or args.control:
        if not args.image_size:
            raise InputError(
                "--points/--control need --image-size WxH (once for all cameras, "
                "once per camera in order of first appearance, or NAME=WxH)"
            )
        sizes = sizes_given
        if args.control:
            from wingdigitizer.calibration.control import calibrate_control

            result = calibrate_control(
                args.control, sizes, units=args.units or "mm", progress=progress, **common
            )
        else:
            shape = pipeline.parse_grid(args.grid) if args.grid else None
            result = pipeline.calibrate_points(
                args.points,
                sizes,
                pitch=args.pitch,
                grid_shape=shape,
                dot_diameter=args.dot_diameter,
                units=args.units,
                progress=progress,
                **common,
                **grid_kw,
            )
    else:
        if not args.camdirs:
            raise InputError("give one folder of grid images per camera (or --points FILE.csv)")
        if not args.grid or args.pitch is None:
            raise InputError("calibrating from images needs --grid ROWSxCOLS and --pitch MM")
        if args.image_size:
            raise InputError("--image-size is for --points/--control; image folders give sizes")
        if args.target != "dots":
            result = _calibrate_boards(args, progress, {**common, **grid_kw})
            return write_unless_absurd(result, args.output, force=args.force)
        result = pipeline.calibrate(
            args.camdirs,
            grid=pipeline.parse_grid(args.grid),
            pitch=args.pitch,
            dot_diameter=args.dot_diameter,
            dark=not args.bright_dots,
            progress=progress,
            **common,
            **grid_kw,
        )
    return write_unless_absurd(result, args.output, force=args.force)


def _check_numbers(args: argparse.Namespace) -> None:
    """Every numeric option within physical bounds (one error line naming it), before work."""
    from wingdigitizer import validate as v

    if args.pitch is not None:
        v.as_float(args.pitch, "--pitch", positive=True, lo=1e-3, hi=1e5)
    if args.dot_diameter is not None:
        v.as_float(args.dot_diameter, "--dot-diameter", positive=True, lo=1e-4, hi=1e5)
        if args.pitch is not None and args.dot_diameter >= args.pitch:
            raise InputError(
                f"--dot-diameter ({args.dot_diameter:g} mm) must be smaller than "
                f"--pitch ({args.pitch:g} mm): the dots would touch"
            )
    if args.marker_size is not None:
        v.as_float(args.marker_size, "--marker-size", positive=True, lo=1e-4, hi=1e5)
        if args.pitch is not None and args.marker_size >= args.pitch:
            raise InputError(
                f"--marker-size ({args.marker_size:g} mm) must be smaller than "
                f"--pitch, the square side ({args.pitch:g} mm)"
            )
    v.as_float(args.loss_scale, "--loss-scale", positive=True, hi=1e4)
    v.as_float(args.reject_sigma, "--reject-sigma", lo=1.0, hi=1e3)
    if args.holdout is not None:
        v.as_int(args.holdout, "--holdout", lo=0, hi=10**6)
    wl = getattr(args, "wand_length", None)
    if wl is not None:
        v.as_float(wl, "--wand-length", positive=True, hi=1e6)
    for f in getattr(args, "focal", None) or ():
        v.as_float(f, "--focal", positive=True, lo=1.0, hi=v.MAX_PRINCIPAL_DISTANCE)


def _calibrate_boards(args: argparse.Namespace, progress, kw: dict):
    from wingdigitizer.calibration import boards
    from wingdigitizer.calibration.pipeline import parse_grid

    rows, cols = parse_grid(args.grid)
    if args.target == "chessboard":
        board = boards.Chessboard(rows, cols, args.pitch)
    else:
        if args.marker_size is None:
            raise InputError("--target charuco needs --marker-size MM (the ArUco markers' side)")
        board = boards.ChArUcoBoard(
            rows, cols, args.pitch, args.marker_size, args.dictionary, args.legacy_charuco
        )
    kw.pop("ellipse_correction", None)  # corners have no perspective bias
    return boards.calibrate_boards(args.camdirs, board, progress=progress, **kw)
