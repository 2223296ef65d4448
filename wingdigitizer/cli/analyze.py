"""`wingdigitizer analyze`: wing kinematics from a project, written to results.h5 and friends.

A thin wrapper over `wingdigitizer.analysis.pipeline.analyze_project` and the writers in
`wingdigitizer.analysis.export`; prints a progress bar on stderr and a summary on stdout.
The project file is only read.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["MAX_MONTE_CARLO", "add_parser", "parse_cutoff"]

#: Most Monte Carlo draws ``analyze`` runs: the SDs are then known to 0.7% (1 / sqrt(2 N));
#: more would only take hours (a billion draws never ended).
MAX_MONTE_CARLO = 10_000


def parse_cutoff(text: str) -> float | str:
    """``"auto"`` or a positive frequency in Hz."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--cutoff must be 'auto' or a frequency in Hz, got {text!r}"
        ) from None
    if not (v > 0 and v < 1e9):  # also refuses NaN and inf
        raise argparse.ArgumentTypeError(
            f"--cutoff must be a positive, finite frequency in Hz, got {text!r}"
        )
    return v


def _cmd_analyze(args: argparse.Namespace) -> int:
    from wingdigitizer.analysis.export import analyze_to_files
    from wingdigitizer.analysis.wingdef import load_wing_definition

    t0 = time.perf_counter()
    if args.monte_carlo < 0 or args.monte_carlo == 1 or args.monte_carlo > MAX_MONTE_CARLO:
        raise InputError(
            f"--monte-carlo needs at least 2 draws and at most {MAX_MONTE_CARLO} "
            f"(or 0 for none), got {args.monte_carlo}"
        )
    if not 0 <= args.max_gap <= 10**6:
        raise InputError(f"--max-gap must be 0 to 1000000 frames, got {args.max_gap}")
    if args.mesh_format and not args.mesh_dir:
        raise InputError("--mesh-format needs --mesh-dir (the folder for the mesh files)")
    from pathlib import Path

    from wingdigitizer.io.atomic import check_writable, real_target

    for opt, f in (
        ("-o", args.output),
        ("--csv", args.csv),
        ("--body-csv", args.body_csv),
        ("--wing-angles-csv", args.wing_angles_csv),
    ):
        if f and not Path(f).absolute().parent.is_dir():
            raise InputError(
                f"{opt}: the folder {Path(f).absolute().parent} does not exist", path=f
            )
    if args.csv and real_target(args.csv) == real_target(args.output):
        raise InputError("-o and --csv are the same file; give them different names")
    check_writable(args.output, what="results file", kind="results", force=args.force)
    if args.csv:
        check_writable(
            args.csv, what="kinematics table", kind="text", force=args.force, option="--csv"
        )
    wing = load_wing_definition(args.wing)
    if (args.body_csv or args.wing_angles_csv) and not wing.body_frame:
        opt = "--body-csv" if args.body_csv else "--wing-angles-csv"
        raise InputError(
            f"{opt} needs body kinematics: give the wing definition's 'body' as "
            '{"antennae_base": NAME, "labrum_tip": NAME, "abdomen_tip": NAME}',
            path=wing.source,
        )
    template = None
    if args.template:
        from wingdigitizer.analysis.template import load_template

        template = load_template(args.template)
    options.check_output(
        args.output,
        "results file",
        inputs=[args.project, args.wing, args.template],
        force=args.force,
    )
    bar = options.Progress()
    try:
        done = analyze_to_files(
            args.project,
            wing,
            args.output,
            csv_path=args.csv,
            body_csv=args.body_csv,
            wing_angles_csv=args.wing_angles_csv,
            mesh_dir=args.mesh_dir,
            mesh_format=args.mesh_format or "vtk",
            template=template,
            cutoff=args.cutoff,
            cutoff_mode=args.cutoff_mode,
            cutoff_convention=args.cutoff_convention,
            max_gap=args.max_gap,
            monte_carlo=args.monte_carlo,
            analytic_errors=not args.no_analytic,
            phase=bar.phase,
            progress=None if args.quiet else bar,
        )
    finally:
        if not args.quiet:
            bar.end()
    result, meshes = done.result, done.meshes
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    n_ok = int(result.valid.sum())
    if result.template_fit is not None:
        dev = result.parameters["template"]["max_abs_area_deviation"]
        print(
            f"template {template.name!r}: fitted {int(result.template_fit.fitted.sum())} "
            f"frames" + ("" if dev is None else f", area kept to {100 * dev:.3f}%")
        )
    print(
        f"{wing.name}: {n_ok} of {result.n_frames} frames measured"
        + (f" ({len(result.skipped)} skipped)" if result.skipped else "")
    )
    print(f"  filter cut-off: {result.cutoff_summary()}")
    for label, ch in list(result.filtered.choices.items())[:6]:
        print(
            f"    {label}: {ch.cutoff_hz:.1f} Hz"
            + ("" if ch.white else " (no white residual: the highest tried)")
        )
    if len(result.filtered.choices) > 6:
        print(f"    ... ({len(result.filtered.choices)} choices in {args.output})")
    t = result.timing
    if np.isfinite(t.period_frames):
        print(
            f"  wingbeat: {t.period_frames:.1f} frames ({result.fps / t.period_frames:.1f} Hz), "
            f"{len(t.upstroke_starts)} upstroke starts"
        )
    if result.body is not None and result.body.valid.any():
        b, okb = result.body, result.body.valid
        print(
            f"  body: pitch {np.nanmin(b.pitch_deg[okb]):.1f} to {np.nanmax(b.pitch_deg[okb]):.1f}"
            f" deg, yaw {np.nanmin(b.yaw_deg[okb]):.1f} to {np.nanmax(b.yaw_deg[okb]):.1f} deg,"
            f" bank {np.nanmin(b.bank_deg[okb]):.1f} to {np.nanmax(b.bank_deg[okb]):.1f} deg"
        )
    ok = result.valid
    if ok.any():
        inc = result.incidence[ok]
        print(
            f"  incidence: {np.nanmin(inc):.1f} to {np.nanmax(inc):.1f} deg; twist "
            f"{np.nanmin(result.twist[ok]):.1f} to {np.nanmax(result.twist[ok]):.1f} deg; "
            f"camber {np.nanmin(result.camber[ok]):.1f} to "
            f"{np.nanmax(result.camber[ok]):.1f} %"
        )
    if result.errors is not None:
        ws = result.errors.worst_sd()
        print(
            f"  Monte Carlo ({result.errors.n_draws} draws, {result.errors.sigma_px:.2f} px): "
            f"worst SD incidence {ws['incidence_sd']:.2f} deg, twist {ws['twist_sd']:.2f} "
            f"deg, camber {ws['camber_sd']:.2f} pp"
        )
        if result.parameters.get("sd_covers"):
            print(f"    (the SDs cover: {result.parameters['sd_covers']})")
        if result.errors.analytic is not None:
            wa = result.errors.worst_sd(analytic=True)
            print(
                f"  analytic (linearised point covariance): worst SD incidence "
                f"{wa['incidence_sd']:.2f} deg, twist {wa['twist_sd']:.2f} deg, camber "
                f"{wa['camber_sd']:.2f} pp"
            )
    extra = [f for f in (args.csv, args.body_csv, args.wing_angles_csv) if f]
    print(
        f"  wrote {args.output}"
        + "".join(f", {f}" for f in extra)
        + (f", {len(meshes)} files in {args.mesh_dir}" if meshes else "")
    )
    print(f"  {time.perf_counter() - t0:.1f} s")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``analyze`` command."""
    p = subparsers.add_parser(
        "analyze",
        help="wing kinematics (incidence, twist, camber, meshes) from a project",
        description="Filter the project's 3D points, fit the wing's surface in every frame "
        "and measure its angle of incidence, spanwise twist and camber. The "
        "project file is only read.",
    )
    p.add_argument("project", help="project file (.wdproj)")
    p.add_argument("--wing", required=True, help="wing definition JSON (docs/wing-definition.md)")
    p.add_argument(
        "--cutoff",
        type=parse_cutoff,
        default="auto",
        help="filter cut-off in Hz, or 'auto' (residual whiteness; default)",
    )
    p.add_argument(
        "--cutoff-mode",
        choices=("wing", "point", "axis"),
        default="wing",
        help="with --cutoff auto: one cut-off for the wing and sequence (default, "
        "as the paper), per point, or per point and axis",
    )
    p.add_argument(
        "--cutoff-convention",
        choices=("matlab", "two-pass"),
        default="matlab",
        help="matlab (default): the single pass designed at the cut-off, as "
        "butter + filtfilt; two-pass: the zero-phase response is -3 dB at "
        "the cut-off",
    )
    p.add_argument(
        "--max-gap",
        type=int,
        default=3,
        help="longest gap (frames) filled by cubic interpolation (default 3)",
    )
    p.add_argument(
        "--monte-carlo",
        type=int,
        default=0,
        metavar="N",
        help="N Monte Carlo draws for error estimates of the angles (adds SD columns; 0 = none)",
    )
    p.add_argument(
        "--no-analytic",
        action="store_true",
        help="with --monte-carlo: skip the linearised (analytic) SDs beside the "
        "draws' (they cost about 3 x points passes of the surfaces)",
    )
    p.add_argument(
        "--template",
        metavar="TEMPLATE.json",
        help="fit this deformable wing template per frame and take meshes and "
        "angles from it (docs/wing-template.md)",
    )
    options.add_output(p, metavar="RESULTS.h5", help="results file (.h5)")
    p.add_argument("--csv", help="also write the kinematics table (CSV)")
    p.add_argument(
        "--body-csv",
        metavar="BODY.csv",
        help="also write body pitch, yaw and bank per frame (needs the wing "
        "definition's three-point 'body')",
    )
    p.add_argument(
        "--wing-angles-csv",
        metavar="ANGLES.csv",
        help="also write the wing's stroke, deviation and pitch in the body frame "
        "per frame (needs the three-point 'body')",
    )
    p.add_argument("--mesh-dir", help="also write one mesh per frame into this folder")
    p.add_argument(
        "--mesh-format",
        choices=("vtk", "ply", "obj"),
        help="mesh file format (default vtk, with a .pvd series for ParaView)",
    )
    options.add_quiet(p, help="no progress bar")
    p.set_defaults(func=_cmd_analyze)
    return p
