"""`wingdigitizer match-outline`: match outline points clicked in one camera into the others.

    wingdigitizer match-outline PROJECT --clicks clicks.csv -o matched.csv [--save]

``clicks.csv`` has columns ``camera,frame,point,x,y`` (camera by name, frame
0-based, point by name, pixels in the project's convention). ``matched.csv``
has the same columns for every camera, the clicked one included (its snapped
position), plus ``flag`` (empty, or why the match is not trusted) and
``crossing_deg`` (angle between the epipolar curve and the edge). A frame's clicks in one
camera are one outline, matched together in the file's order along it (each continues its
neighbours: `OutlineMatcher.match_many`); the output keeps the file's order. Each camera's
background model is built first from 15 frames spread over the sequence, so that matches
lie on the wing's silhouette boundary (``--no-background`` skips it). ``--save``
also stores the matches in the project, creating missing points as outline
points. Bad input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["CLICK_COLUMNS", "MATCH_COLUMNS", "add_parser", "read_clicks", "run"]

CLICK_COLUMNS = ("camera", "frame", "point", "x", "y")
#: Largest --snap-radius, px (the edge search allocates around each click).
MAX_SNAP_RADIUS_PX = 100.0
MATCH_COLUMNS = CLICK_COLUMNS + ("flag", "crossing_deg")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``match-outline`` subcommand (``func=run``)."""
    p = subparsers.add_parser(
        "match-outline",
        help="find outline points clicked in one camera in the other cameras (epipolar curves)",
        description="For each point clicked on the wing's outline in one camera, find where the "
        "epipolar curve crosses the outline in every other camera (Walker, Thomas & Taylor 2009, "
        "section 2.6), choosing between candidate edges with the remaining cameras.",
    )
    p.add_argument("project", metavar="PROJECT", help="the project file (.wdproj)")
    p.add_argument(
        "--clicks",
        required=True,
        metavar="CLICKS.csv",
        help="columns camera,frame,point,x,y; a frame's clicks in one camera in order along "
        "the outline",
    )
    options.add_output(
        p, metavar="MATCHED.csv", help="columns camera,frame,point,x,y,flag,crossing_deg"
    )
    p.add_argument("--save", action="store_true", help="also store the matches in the project")
    p.add_argument(
        "--min-crossing",
        type=float,
        default=15.0,
        metavar="DEG",
        help="flag matches crossing the edge at a shallower angle (default 15)",
    )
    p.add_argument(
        "--snap-radius",
        type=float,
        default=4.0,
        metavar="PX",
        help="snap each click to an edge at most this far away (default 4)",
    )
    p.add_argument(
        "--no-background",
        action="store_true",
        help="do not build a background model from the sequence: match on any "
        "edge (a vein inside the wing included), flagging every clicked view",
    )
    p.set_defaults(func=run)
    return p


def read_clicks(
    path: str | Path, camera_names, n_frames: int
) -> list[tuple[str, int, str, float, float]]:
    """Rows (camera, frame, point, x, y) of a clicks file, checked; InputError names the line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("clicks file not found", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the clicks file: {exc}", path=path) from None
    from wingdigitizer.validate import check_header, check_row_width, split_csv_text

    table = [r for r in split_csv_text(text)[0] if any(c.strip() for c in r)]
    fields = check_header(table[0], path=path) if table else []
    for ln, r in enumerate(table[1:], start=2):
        check_row_width(r, len(fields), ln, path=path)
    reader = [
        dict(zip(fields, [*r, *[""] * (len(fields) - len(r))], strict=False)) for r in table[1:]
    ]
    cols = [c.lower() for c in fields]
    missing = [c for c in CLICK_COLUMNS if c not in cols]
    if missing:
        raise InputError(
            f"the clicks file needs columns {','.join(CLICK_COLUMNS)}; missing {','.join(missing)}",
            path=path,
        )
    out = []
    for lineno, row in enumerate(reader, start=2):
        r = {k.strip().lower(): (v or "").strip() for k, v in row.items() if k is not None}
        cam = r["camera"]
        if cam not in camera_names:
            raise InputError(
                f"line {lineno}: no camera named {cam!r}; cameras are {', '.join(camera_names)}",
                path=path,
            )
        try:
            frame = int(r["frame"])
            x, y = float(r["x"]), float(r["y"])
        except ValueError:
            raise InputError(
                f"line {lineno}: frame must be a whole number and x, y numbers", path=path
            ) from None
        if not 0 <= frame < n_frames:
            raise InputError(
                f"line {lineno}: frame {frame} is outside 0..{n_frames - 1}", path=path
            )
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InputError(f"line {lineno}: x and y must be finite", path=path)
        if not r["point"]:
            raise InputError(f"line {lineno}: empty point name", path=path)
        out.append((cam, frame, r["point"], x, y))
    return out


def _fmt(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.3f}"


def _run(args: argparse.Namespace) -> int:
    from wingdigitizer import validate as val
    from wingdigitizer.io.lock import LockUnavailable, ProjectLocked, with_alternative
    from wingdigitizer.io.project import load_project, save_project
    from wingdigitizer.tracking.outline import OutlineMatch
    from wingdigitizer.tracking.outline_session import (
        apply_match,
        ensure_outline_point,
        matcher_for,
        open_frame_sources,
        read_frame_images,
        session_backgrounds,
    )

    val.as_float(args.min_crossing, "--min-crossing", lo=0.0, hi=90.0)
    val.as_float(args.snap_radius, "--snap-radius", lo=0.0, hi=MAX_SNAP_RADIUS_PX)
    options.check_output(
        args.output,
        "matches table",
        inputs=[args.project, args.clicks],
        force=args.force,
        kind="text",
    )
    try:  # without --save the project is only read: no lock
        session = load_project(args.project, read_only=not args.save)
    except (ProjectLocked, LockUnavailable) as exc:
        raise with_alternative(exc, "run without --save (the matches go to -o)") from None
    matcher = matcher_for(
        session, min_crossing_deg=args.min_crossing, snap_radius_px=args.snap_radius
    )
    clicks = read_clicks(args.clicks, session.camera_names, session.n_frames)
    if args.save:  # before any work: a feature point's clicks are never replaced
        kinds = dict(zip(session.point_names, session.point_kinds(), strict=True))
        features = sorted({c[2] for c in clicks if kinds.get(c[2], "outline") != "outline"})
        if features:
            raise InputError(
                f"{args.clicks}: {', '.join(features)} "
                f"{'is a feature point' if len(features) == 1 else 'are feature points'}"
                " of the project, not outline points; --save would replace their "
                "clicks: give the outline clicks names of their own"
            )
    sources = open_frame_sources(session)
    names = session.camera_names
    rows = []
    n_ok = n_flagged = 0
    try:
        bgs = None
        if not getattr(args, "no_background", False) and clicks:
            bgs = session_backgrounds(session, sources)
            missing = [names[c] for c, b in enumerate(bgs) if b is None]
            if missing:
                print(
                    f"note: no background model for {', '.join(missing)} (too few frames): "
                    "its clicks and matches are flagged as unchecked",
                    file=sys.stderr,
                )
        # A frame's clicks in one camera are one outline, in the file's order along it:
        # matched together (`OutlineMatcher.match_many`: each continues its neighbours).
        groups: dict[tuple[int, int], list[int]] = {}
        for j, (cam, frame, _, _, _) in enumerate(clicks):
            groups.setdefault((frame, cam), []).append(j)
        matched: dict[int, OutlineMatch] = {}
        for frame in dict.fromkeys(f for f, _ in groups):
            ims = read_frame_images(session, sources, frame, backgrounds=bgs)
            for (f, cam), js in groups.items():
                if f != frame:
                    continue
                xys = [(clicks[j][3], clicks[j][4]) for j in js]
                matched.update(zip(js, matcher.match_many(ims, cam, xys, frame=frame), strict=True))
        for j, (_cam, frame, point, x, y) in enumerate(clicks):
            m = matched[j]
            for v in m.views:
                flag = v.flag if v.flag else ("" if m.ok else m.message)
                xy = v.xy if (v.found or v.camera != m.reference) else np.array([x, y])
                rows.append(
                    (
                        names[v.camera],
                        frame,
                        point,
                        _fmt(xy[0]),
                        _fmt(xy[1]),
                        flag,
                        _fmt(v.crossing_deg),
                    )
                )
            if m.ok:
                n_ok += 1
                n_flagged += any(v.flag for v in m.views)
                if args.save:
                    ensure_outline_point(session, point)
                    apply_match(session, point, frame, m)
    finally:
        for s in sources:
            if s is not None:
                s.close()
    out = Path(args.output)
    import io

    from wingdigitizer.io.atomic import write_text_atomic

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(MATCH_COLUMNS)
    w.writerows(rows)
    try:
        write_text_atomic(out, buf.getvalue(), kind="text", what="matches table")
    except OSError as exc:
        raise InputError(f"cannot write the matches: {exc.strerror}", path=out) from None
    if args.save:
        save_project(session, args.project)
    print(
        f"{len(clicks)} clicks: {n_ok} matched ({n_flagged} with a flagged camera), "
        f"{len(clicks) - n_ok} refused; wrote {out}"
        + (f" and saved {args.project}" if args.save else "")
    )
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``match-outline``; returns the exit code (bad input: see `cli.entry.main`)."""
    return _run(args)
