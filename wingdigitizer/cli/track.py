"""`wingdigitizer track`: the command line over `track_reference` and `track_predictive`.

    wingdigitizer track PROJECT --reference A:B --guide NAME [--points NAMES] [--frames A:B]
        [--search PX] [--template PX] [--method ssd|ncc] [--overwrite] [-o OUT]
    wingdigitizer track PROJECT --predictive [--backward] [--points NAMES] [--frames A:B]
        [--max-failures N] [--no-fill-back] [...]

Frame ranges ``A:B`` are frames A to B-1, 0-based (as in the API and the GUI). The
project is saved in place (or to ``-o``) after the run; Ctrl+C stops the run, keeps what it
did, saves it and exits with code 130. Progress goes to stderr, the summary to stdout.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``track`` subcommand (``func=run``)."""
    p = subparsers.add_parser(
        "track",
        help="track points by template matching (reference wingbeat or frame to frame)",
        description="Track points through a project's frames by template matching, gated by "
        "reprojection error (RPE > 4 px, or a poor match: placed but flagged for review). "
        "--reference A:B uses a hand-digitized wingbeat and a guide point (the wing tip, "
        "digitized in every frame), as in Walker, Thomas & Taylor (2009) section 2.5; "
        "--predictive tracks frame to frame from where the points are digitized. Manual and "
        "accepted observations are never replaced unless --overwrite is given.",
    )
    p.add_argument("project", metavar="PROJECT", help="the .wdproj project file")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--reference", metavar="A:B", help="the reference wingbeat, frames A..B-1")
    mode.add_argument("--predictive", action="store_true", help="frame-to-frame tracking")
    p.add_argument("--guide", metavar="NAME", help="with --reference: the guide point (wing tip)")
    p.add_argument(
        "--points",
        metavar="NAMES",
        help="comma-separated point names (default: "
        "all the reference has / all digitized where the run starts)",
    )
    p.add_argument(
        "--frames",
        metavar="A:B",
        help="frames to track, A..B-1 (default: all frames outside the reference / all frames)",
    )
    p.add_argument(
        "--search",
        type=float,
        default=8.0,
        metavar="PX",
        help="search radius around the prediction (default 8 px)",
    )
    p.add_argument(
        "--template", type=int, default=11, metavar="PX", help="template size, odd (default 11 px)"
    )
    p.add_argument(
        "--method",
        choices=("ssd", "ncc"),
        default="ssd",
        help="least squared difference (default, the paper's) or normalized "
        "cross-correlation (for flicker and exposure changes)",
    )
    p.add_argument(
        "--rpe",
        type=float,
        metavar="PX",
        help="RPE threshold for flagging (default the project's, 4 px)",
    )
    p.add_argument("--backward", action="store_true", help="with --predictive: from B-1 down to A")
    p.add_argument(
        "--max-failures",
        type=int,
        default=3,
        metavar="N",
        help="with --predictive: stop a point after N failed frames in a row",
    )
    p.add_argument(
        "--no-fill-back",
        action="store_true",
        help="with --predictive: do not track back, from where a point is found again, into "
        "the frames the run left empty or flagged",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="also replace manual, imported and accepted observations",
    )
    options.add_output(
        p,
        metavar="OUT.wdproj",
        help="save here (default: in place); "
        "PROJECT is then only read (it may be open in a window or read-only)",
        required=False,
    )
    options.add_quiet(p, help="no progress bar")
    p.set_defaults(func=run)
    return p


#: Bounds of the numeric options (px; frames).
MAX_SEARCH_PX = 2000.0
MIN_TEMPLATE_PX, MAX_TEMPLATE_PX = 3, 255


def check_options(args: argparse.Namespace) -> None:
    """Every numeric option within its bounds, one error line naming it (before any work)."""
    from wingdigitizer import validate as v

    v.as_float(args.search, "--search", positive=True, hi=MAX_SEARCH_PX)
    v.as_int(args.template, "--template", lo=MIN_TEMPLATE_PX, hi=MAX_TEMPLATE_PX)
    if args.template % 2 == 0:
        raise InputError(f"--template must be an odd number of px, got {args.template}")
    if args.rpe is not None:
        v.as_float(args.rpe, "--rpe", positive=True, hi=1e4)
    v.as_int(args.max_failures, "--max-failures", lo=1, hi=10**6)


def run(args: argparse.Namespace) -> int:
    from wingdigitizer.io.atomic import real_target
    from wingdigitizer.io.lock import LockUnavailable, ProjectLocked, with_alternative
    from wingdigitizer.io.project import check_project_output
    from wingdigitizer.tracking import TrackOptions
    from wingdigitizer.tracking.run import track_project

    check_options(args)
    elsewhere = bool(args.output) and real_target(args.output) != real_target(args.project)
    if args.output:
        check_project_output(args.output, source=args.project, force=args.force)
    opts = TrackOptions(
        search_px=args.search,
        template_px=args.template,
        method=args.method,
        rpe_threshold_px=args.rpe,
        overwrite=args.overwrite,
    )
    stop = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    progress = options.progress_from(args)
    try:
        # Saved elsewhere, the project is only read: no lock, so it may be open in a window.
        done = track_project(
            args.project,
            output=args.output,
            reference=args.reference,
            guide=args.guide,
            predictive=args.predictive,
            points=args.points,
            frames=args.frames,
            backward=args.backward,
            max_failures=args.max_failures,
            fill_back=not args.no_fill_back,
            options=opts,
            read_only=elsewhere,
            progress=progress,
            cancel=stop.is_set,
        )
    except (ProjectLocked, LockUnavailable) as exc:
        raise with_alternative(
            exc, "save the tracking to another project with -o OTHER.wdproj"
        ) from None
    finally:
        signal.signal(signal.SIGINT, old)
        if progress is not None:
            progress.end()
    report = done.report
    for w in done.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for name, frame, why in report.stopped:
        print(f"stopped {name} at frame {frame}: {why}", file=sys.stderr)
    print(report.summary())
    print(
        f"{done.review_queue} observations in the review queue (RPE and tracking flags); "
        f"saved {done.saved}"
    )
    return 130 if done.cancelled else 0
