"""Project commands for batch work: ``new-project``, ``import-points``, ``export-points``.

    wingdigitizer new-project --calibration calib.json --camera NAME=PATH ... [--fps HZ]
        [--points NAMES] -o PROJECT.wdproj
    wingdigitizer import-points PROJECT xypts.csv      # DLTdv8 xypts CSV, as the GUI reads it
    wingdigitizer export-points PROJECT -o PREFIX      # PREFIXxypts.csv, xyzpts, xyzres, ...

Each is a thin wrapper over the library: `Session`, `wingdigitizer.io.project` and
`wingdigitizer.io.dltdv` (the same functions File > Import/Export call in the GUI).
"""

from __future__ import annotations

import argparse
import os
import sys

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_parsers"]


def add_parsers(subparsers) -> None:
    """Register ``new-project``, ``import-points`` and ``export-points``."""
    n = subparsers.add_parser(
        "new-project",
        help="create a project from a calibration and one video per camera",
        description="Create a project file: the calibration, one frame source (video, image "
        "folder or pattern, .mraw/.cihx, .cine, frame cache) per camera, and optionally the "
        "point names.",
    )
    n.add_argument(
        "--calibration",
        metavar="CALIB.json",
        help="the calibration (its camera names order the cameras; without one the "
        "project is 2D only)",
    )
    n.add_argument(
        "--camera",
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="a camera and its frames; once per camera",
    )
    n.add_argument(
        "--fps",
        type=float,
        metavar="HZ",
        help="recording rate (default: from the videos where they say)",
    )
    n.add_argument("--points", metavar="NAMES", help="comma-separated point names to define")
    options.add_output(
        n,
        metavar="PROJECT.wdproj",
        help="the project file to write (never over an existing project, unless --force)",
    )
    n.set_defaults(func=_new_project)

    i = subparsers.add_parser(
        "import-points",
        help="import a DLTdv8 xypts CSV into a project (one undoable edit)",
        description="Read a DLTdv8 (or Argus) ...xypts.csv into the project: points are matched "
        "by name (from ...pointnames.csv beside it, else pt1, pt2, ...), missing ones added; "
        "the file's observations replace the project's (those at the project's own position keep "
        "their provenance and review flags: the project's own export reads back unchanged). The "
        "project is saved in place.",
    )
    i.add_argument("project", metavar="PROJECT", help="the .wdproj project file")
    i.add_argument("xypts", metavar="XYPTS.csv", help="the DLTdv8 xypts CSV to read")
    options.add_origin(i, help="DLTdv8: upper-left (default); DLTdv 5-7 and Argus: lower-left")
    options.add_output(
        i, metavar="OUT.wdproj", help="save here (default: in place)", required=False
    )
    i.set_defaults(func=_import_points)

    e = subparsers.add_parser(
        "export-points",
        help="export a project's points as DLTdv8 CSV files",
        description="Write PREFIXxypts.csv, PREFIXoffsets.csv, PREFIXpointnames.csv and, for a "
        "calibrated project, PREFIXxyzpts.csv and PREFIXxyzres.csv (DLTdv8 formats).",
    )
    e.add_argument("project", metavar="PROJECT", help="the .wdproj project file")
    options.add_output(e, metavar="PREFIX", help="e.g. out/trial01_ -> out/trial01_xypts.csv")
    options.add_origin(
        e,
        help="pixel origin of the files written: DLTdv8 upper-left "
        "(default); DLTdv 5-7 and Argus lower-left",
    )
    e.set_defaults(func=_export_points)


def _parse_cameras(items: list[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise InputError(f"--camera {item!r}: use NAME=PATH")
        out.append((name.strip(), path.strip()))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise InputError(f"camera names repeat: {', '.join(names)}")
    return out


def _new_project(args: argparse.Namespace) -> int:
    from wingdigitizer import validate as v
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.calibration import load_calibration
    from wingdigitizer.io.project import check_project_output, close_project, save_project
    from wingdigitizer.media.factory import open_source

    cams = _parse_cameras(args.camera)
    if args.fps is not None:
        v.as_float(args.fps, "--fps", positive=True, hi=1e9)
    options.check_output(
        args.output,
        "project file",
        force=args.force,
        inputs=[args.calibration, *(p for _, p in cams)],
    )
    check_project_output(args.output, force=args.force)
    rig = load_calibration(args.calibration) if args.calibration else None
    if rig is not None:
        given = dict(cams)
        unknown = [n for n in given if n not in rig.names]
        missing = [n for n in rig.names if n not in given]
        if unknown or missing:
            raise InputError(
                f"the calibration's cameras are {', '.join(rig.names)}; give "
                "--camera NAME=PATH for each of them"
                + (f" (unknown: {', '.join(unknown)})" if unknown else "")
                + (f" (missing: {', '.join(missing)})" if missing else ""),
                path=args.calibration,
            )
        cams = [(n, given[n]) for n in rig.names]
    lengths, rates = [], []
    for name, path in cams:
        with open_source(path) as src:
            lengths.append(src.n_frames)
            rates.append(src.frame_rate)
            if rig is not None:
                cam = rig[name]
                if (src.width, src.height) != tuple(cam.image_size):
                    raise InputError(
                        f"camera {name}: the frames are {src.width}x{src.height} px "
                        f"but the calibration says {cam.image_size[0]}x"
                        f"{cam.image_size[1]}",
                        path=path,
                    )
    fps = args.fps if args.fps is not None else next((r for r in rates if r), None)
    points = [p.strip() for p in args.points.split(",") if p.strip()] if args.points else []
    v.as_int(max(lengths), "the number of frames the sources report", lo=1, hi=v.MAX_FRAMES)
    # a damaged video header claiming a billion frames: refused before the arrays exist
    v.check_allocation(
        (len(cams), max(lengths), max(1, len(points)), 2),
        f"{max(lengths)} frames x {len(cams)} cameras of observations",
    )
    session = Session(
        len(cams),
        max(lengths),
        camera_names=[n for n, _ in cams],
        calibration=rig,
        fps=fps,
        sources=[os.path.abspath(p) for _, p in cams],
        points=points,
    )
    try:
        out = save_project(session, args.output)
    finally:
        close_project(session)
    print(
        f"wrote {out}: {len(cams)} cameras, {max(lengths)} frames"
        + (f" (cameras have {', '.join(map(str, lengths))})" if len(set(lengths)) > 1 else "")
        + (f", {fps:g} fps" if fps else "")
        + (", calibrated" if rig else ", no calibration")
        + (f", {len(points)} points" if points else "")
    )
    return 0


def _import_points(args: argparse.Namespace) -> int:
    from wingdigitizer.io.atomic import real_target
    from wingdigitizer.io.dltdv import import_xypts
    from wingdigitizer.io.lock import LockUnavailable, ProjectLocked, with_alternative
    from wingdigitizer.io.project import (
        check_project_output,
        close_project,
        load_project,
        save_project,
    )

    elsewhere = bool(args.output) and real_target(args.output) != real_target(args.project)
    if args.output:
        check_project_output(args.output, source=args.project, force=args.force)
    try:
        session = load_project(args.project, read_only=elsewhere)
    except (ProjectLocked, LockUnavailable) as exc:
        raise with_alternative(exc, "import into a copy with -o OTHER.wdproj") from None
    try:
        n = import_xypts(session, args.xypts, origin=args.origin)
        out = save_project(session, args.output or args.project)
    finally:
        close_project(session)
    print(f"imported {n} observations from {args.xypts} ({session.n_points} points); saved {out}")
    return 0


def _export_points(args: argparse.Namespace) -> int:
    from wingdigitizer.io.atomic import allow_replacing
    from wingdigitizer.io.dltdv import export_dltdv
    from wingdigitizer.io.project import opened_project

    with opened_project(args.project, read_only=True) as session:
        if args.force:
            for suffix in ("xypts", "offsets", "pointnames", "xyzpts", "xyzres"):
                allow_replacing(f"{args.output}{suffix}.csv")
        files = export_dltdv(session, args.output, origin=args.origin)
    for kind, path in files.items():
        print(f"wrote {path} ({kind})")
    if session.calibration is None:
        print("no calibration: no xyzpts/xyzres written", file=sys.stderr)
    return 0
