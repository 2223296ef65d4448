"""`wingdigitizer fit-template`: fit a wing template to a project's 3D points (seed 2.7).

    wingdigitizer fit-template PROJECT.wdproj --template WING.json \\
        [--outline-group GROUP | --outline-points NAME,NAME,...] [--frames A:B] \\
        [--stations 10] [--meshes] -o fit.npz

Reconstructs the project's points (its calibration is needed), takes the template's features
by name and the outline points by group or name, fits the template frame by frame
(`wingdigitizer.analysis.template_fit.fit_template_sequence`) and writes an ``.npz`` with the
control points, the per-frame area deviation and residuals, the angle of incidence at evenly
spaced stations and, with ``--meshes``, the 100 x 100 meshes. A summary goes to stdout. Bad
input is one line on stderr and exit code 2. It is not the ``analyze`` command.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["MAX_STATIONS", "add_parser", "run"]

#: Most spanwise stations (one incidence per station and frame).
MAX_STATIONS = 1000


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``fit-template`` subcommand (``func=run``)."""
    p = subparsers.add_parser(
        "fit-template",
        help="fit a flat wing template (outline, veins, features) to a project's 3D points",
        description="Bend a flat wing template in 3D to each frame's reconstructed points "
        "without stretching it (total area kept), as Walker et al. 2009 did for hoverflies; "
        "see docs/wing-template.md.",
    )
    p.add_argument("project", metavar="PROJECT", help="project file (.wdproj) with a calibration")
    p.add_argument("--template", required=True, metavar="WING.json", help="the wing template")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--outline-group",
        metavar="GROUP",
        help="the project's points of this group are outline points",
    )
    g.add_argument(
        "--outline-points",
        metavar="NAMES",
        help="comma-separated names of the project's outline points",
    )
    p.add_argument("--frames", metavar="A:B", help="frames A..B-1 (default all)")
    p.add_argument(
        "--stations",
        type=int,
        default=10,
        metavar="K",
        help="spanwise stations for incidence, 5-95%% of the span (default 10)",
    )
    p.add_argument(
        "--point-sigma",
        type=float,
        default=0.05,
        metavar="MM",
        help="expected 3D error of the points, mm (default 0.05)",
    )
    p.add_argument("--meshes", action="store_true", help="also store the 100 x 100 meshes")
    options.add_output(p, metavar="FIT.npz", help="file to write")
    options.add_quiet(p, help="no progress on stderr")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``fit-template``; returns the exit code (bad input and cancelling: see `cli.entry.main`)."""
    progress = options.progress_from(args)
    try:
        return _run(args, progress)
    finally:
        if progress is not None:
            progress.end()


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    """`wingdigitizer.io.atomic.write_bytes_atomic`: the old file or the new one, never half;
    the mode from the umask, a symlink's target replaced, never a file of another kind."""
    from wingdigitizer.io.atomic import write_bytes_atomic

    write_bytes_atomic(path, data, kind="npz", what="fit file")


def _frame_range(text: str | None, n: int) -> range:
    if not text:
        return range(n)
    try:
        a, b = (int(v) if v else None for v in text.split(":"))
    except ValueError:
        raise InputError(f"--frames must be A:B (frames A..B-1), got {text!r}") from None
    r = range(n)[slice(a, b)]
    if len(r) == 0:
        raise InputError(f"--frames {text} selects no frame of the project's {n}")
    return r


def _run(args: argparse.Namespace, progress) -> int:
    from wingdigitizer import validate as v
    from wingdigitizer.analysis.template import load_template, match_feature_names
    from wingdigitizer.analysis.template_fit import TemplateFitOptions, fit_template_sequence
    from wingdigitizer.io.project import load_project

    v.as_int(args.stations, "--stations", lo=2, hi=MAX_STATIONS)
    v.as_float(args.point_sigma, "--point-sigma", positive=True, hi=1e3)
    out = Path(args.output)
    if not out.parent.is_dir():
        raise InputError("the folder to write to does not exist", path=out)
    options.check_output(
        out, "fit file", inputs=[args.project, args.template], force=args.force, kind="npz"
    )
    template = load_template(args.template)
    session = load_project(args.project, read_only=True)  # only read: no lock
    names = list(session.point_names)
    if args.outline_group is not None:
        outline = [p.name for p in session.points if p.group == args.outline_group]
        if not outline:
            raise InputError(
                f"no point of the project is in the group {args.outline_group!r}", path=args.project
            )
    elif args.outline_points:
        outline = [s.strip() for s in args.outline_points.split(",") if s.strip()]
        unknown = [n for n in outline if n not in names]
        if unknown:
            raise InputError(
                f"--outline-points: no point named {unknown[0]!r} in the project", path=args.project
            )
    else:
        outline = []
    cols = match_feature_names(template, names, outline_names=outline)
    frames = _frame_range(args.frames, session.n_frames)

    X = session.reconstruct_all(progress=None).X[frames.start : frames.stop : frames.step]
    from wingdigitizer.analysis.template import check_template_scale

    check_template_scale(template, X[:, cols], source=args.template)
    Xo = X[:, [names.index(n) for n in outline]] if outline else None
    fit = fit_template_sequence(
        template,
        X[:, cols],
        Xo,
        options=TemplateFitOptions(point_sigma_mm=args.point_sigma),
        progress=progress,
    )
    x0, x1 = template.span_range
    stations = x0 + np.linspace(0.05, 0.95, args.stations) * (x1 - x0)
    data = {
        "frames": np.array(list(frames)),
        "fitted": fit.fitted,
        "ctrl_mm": fit.ctrl,
        "area_deviation": fit.area_deviation,
        "feature_rms_mm": fit.feature_rms_mm,
        "outline_rms_mm": fit.outline_rms_mm,
        "strain_rms": fit.strain_rms,
        "stations_mm": stations,
        "incidence_deg": fit.incidence(stations),
        "feature_names": np.array(template.feature_names),
        "outline_names": np.array(outline),
    }
    if args.meshes:
        data["mesh_mm"] = fit.meshes((100, 100)).astype(np.float32)
    buf = io.BytesIO()
    np.savez_compressed(buf, **data)
    _write_bytes_atomic(out, buf.getvalue())
    ok = fit.fitted
    dev = np.abs(fit.area_deviation[ok])
    print(
        f"fitted {int(ok.sum())} of {len(ok)} frames "
        f"({len(cols)} features, {len(outline)} outline points)"
    )
    if ok.any():
        print(f"area deviation: max {100 * dev.max():.4f}%, median {100 * np.median(dev):.4f}%")
        print(f"feature residual: median {np.nanmedian(fit.feature_rms_mm):.3f} mm RMS")
    print(f"wrote {out}")
    return 0
