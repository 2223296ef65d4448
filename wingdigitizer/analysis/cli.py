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
        raise argparse.ArgumentTypeError(f"--cutoff must be 'auto' or a frequency in Hz, got "
                                         f"{text!r}") from None  # fmt: skip
    if not (v > 0 and v < 1e9):  # also refuses NaN and inf
        raise argparse.ArgumentTypeError(f"--cutoff must be a positive, finite frequency in Hz, "
                                         f"got {text!r}")  # fmt: skip
    return v


class _Bar:
    """A one-line progress bar on a terminal (a line per 10% elsewhere)."""

    def __init__(self, stream=None, width: int = 30) -> None:
        self.stream, self.width = sys.stderr if stream is None else stream, width
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._last = -1
        self._phase = ""

    def phase(self, name: str) -> None:
        self._phase, self._last = name, -1

    def __call__(self, fraction: float, message: str) -> None:
        pct = int(100 * fraction)
        if self.tty:
            n = int(self.width * fraction)
            self.stream.write(f"\r{self._phase:<8} [{'#' * n}{'.' * (self.width - n)}] "
                              f"{pct:3d}% {message[:40]:<40}")  # fmt: skip
            self.stream.flush()
        elif pct // 10 != self._last // 10:
            self.stream.write(f"{self._phase}: {pct}% {message}\n")
        self._last = pct

    def end(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _cmd_analyze(args: argparse.Namespace) -> int:
    from wingdigitizer.analysis.export import write_kinematics_csv, write_meshes, write_results_h5
    from wingdigitizer.analysis.pipeline import analyze_project
    from wingdigitizer.analysis.wingdef import load_wing_definition

    t0 = time.perf_counter()
    if args.monte_carlo < 0 or args.monte_carlo == 1 or args.monte_carlo > MAX_MONTE_CARLO:
        raise InputError(f"--monte-carlo needs at least 2 draws and at most {MAX_MONTE_CARLO} "
                         f"(or 0 for none), got {args.monte_carlo}")  # fmt: skip
    if not 0 <= args.max_gap <= 10**6:
        raise InputError(f"--max-gap must be 0 to 1000000 frames, got {args.max_gap}")
    if args.mesh_format and not args.mesh_dir:
        raise InputError("--mesh-format needs --mesh-dir (the folder for the mesh files)")
    from pathlib import Path

    from wingdigitizer.io.atomic import check_writable, real_target

    for opt, f in (("-o", args.output), ("--csv", args.csv)):
        if f and not Path(f).absolute().parent.is_dir():
            raise InputError(f"{opt}: the folder {Path(f).absolute().parent} does not exist",
                             path=f)  # fmt: skip
    if args.csv and real_target(args.csv) == real_target(args.output):
        raise InputError("-o and --csv are the same file; give them different names")
    check_writable(args.output, what="results file", kind="results", force=args.force)
    if args.csv:
        check_writable(args.csv, what="kinematics table", kind="text", force=args.force,
                       option="--csv")  # fmt: skip
    wing = load_wing_definition(args.wing)
    template = None
    if args.template:
        from wingdigitizer.analysis.template import load_template

        template = load_template(args.template)
    bar = _Bar()
    bar.phase("analyse")
    try:
        result = analyze_project(args.project, wing, cutoff=args.cutoff,
                                 cutoff_mode=args.cutoff_mode, max_gap=args.max_gap,
                                 monte_carlo=args.monte_carlo, template=template,
                                 analytic_errors=not args.no_analytic,
                                 progress=None if args.quiet else bar)  # fmt: skip
        bar.phase("write")
        write_results_h5(result, args.output, progress=None if args.quiet else bar)
        if args.csv:
            write_kinematics_csv(result, args.csv)
        meshes = []
        if args.mesh_dir:
            bar.phase("meshes")
            meshes = write_meshes(result, args.mesh_dir, args.mesh_format or "vtk",
                                  progress=None if args.quiet else bar)  # fmt: skip
    finally:
        if not args.quiet:
            bar.end()
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    n_ok = int(result.valid.sum())
    if result.template_fit is not None:
        dev = result.parameters["template"]["max_abs_area_deviation"]
        print(f"template {template.name!r}: fitted {int(result.template_fit.fitted.sum())} "
              f"frames" + ("" if dev is None else f", area kept to {100 * dev:.3f}%"))  # fmt: skip
    print(f"{wing.name}: {n_ok} of {result.n_frames} frames measured"
          + (f" ({len(result.skipped)} skipped)" if result.skipped else ""))  # fmt: skip
    print(f"  filter cut-off: {result.cutoff_summary()}")
    for label, ch in list(result.filtered.choices.items())[:6]:
        print(f"    {label}: {ch.cutoff_hz:.1f} Hz"
              + ("" if ch.white else " (no white residual; closest)"))  # fmt: skip
    if len(result.filtered.choices) > 6:
        print(f"    ... ({len(result.filtered.choices)} choices in {args.output})")
    t = result.timing
    if np.isfinite(t.period_frames):
        print(f"  wingbeat: {t.period_frames:.1f} frames ({result.fps / t.period_frames:.1f} Hz), "
              f"{len(t.upstroke_starts)} upstroke starts")  # fmt: skip
    ok = result.valid
    if ok.any():
        inc = result.incidence[ok]
        print(f"  incidence: {np.nanmin(inc):.1f} to {np.nanmax(inc):.1f} deg; twist "
              f"{np.nanmin(result.twist[ok]):.1f} to {np.nanmax(result.twist[ok]):.1f} deg; "
              f"camber {np.nanmin(result.camber[ok]):.1f} to "
              f"{np.nanmax(result.camber[ok]):.1f} %")  # fmt: skip
    if result.errors is not None:
        ws = result.errors.worst_sd()
        print(f"  Monte Carlo ({result.errors.n_draws} draws, {result.errors.sigma_px:.2f} px): "
              f"worst SD incidence {ws['incidence_sd']:.2f} deg, twist {ws['twist_sd']:.2f} "
              f"deg, camber {ws['camber_sd']:.2f} pp")  # fmt: skip
        if result.errors.analytic is not None:
            wa = result.errors.worst_sd(analytic=True)
            print(f"  analytic (linearised point covariance): worst SD incidence "
                  f"{wa['incidence_sd']:.2f} deg, twist {wa['twist_sd']:.2f} deg, camber "
                  f"{wa['camber_sd']:.2f} pp")  # fmt: skip
    print(f"  wrote {args.output}" + (f", {args.csv}" if args.csv else "")
          + (f", {len(meshes)} files in {args.mesh_dir}" if meshes else ""))  # fmt: skip
    print(f"  {time.perf_counter() - t0:.1f} s")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``analyze`` command."""
    p = subparsers.add_parser(
        "analyze", help="wing kinematics (incidence, twist, camber, meshes) from a project",
        description="Filter the project's 3D points, fit the wing's surface in every frame "
                    "and measure its angle of incidence, spanwise twist and camber. The "
                    "project file is only read.",
    )  # fmt: skip
    p.add_argument("project", help="project file (.wdproj)")
    p.add_argument("--wing", required=True, help="wing definition JSON (docs/wing-definition.md)")
    p.add_argument("--cutoff", type=parse_cutoff, default="auto",
                   help="filter cut-off in Hz, or 'auto' (residual whiteness; default)")
    p.add_argument("--cutoff-mode", choices=("point", "axis", "wing"), default="point",
                   help="with --cutoff auto: one cut-off per point (default), per point and "
                        "axis, or one for the whole wing")  # fmt: skip
    p.add_argument("--max-gap", type=int, default=3,
                   help="longest gap (frames) filled by cubic interpolation (default 3)")
    p.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                   help="N Monte Carlo draws for error estimates of the angles (adds SD "
                        "columns; 0 = none)")  # fmt: skip
    p.add_argument("--no-analytic", action="store_true",
                   help="with --monte-carlo: skip the linearised (analytic) SDs beside the "
                        "draws' (they cost about 3 x points passes of the surfaces)")  # fmt: skip
    p.add_argument("--template", metavar="TEMPLATE.json",
                   help="fit this deformable wing template per frame and take meshes and "
                        "angles from it (docs/wing-template.md)")  # fmt: skip
    p.add_argument("-o", "--output", required=True, help="results file (.h5)")
    p.add_argument("--csv", help="also write the kinematics table (CSV)")
    p.add_argument("--mesh-dir", help="also write one mesh per frame into this folder")
    p.add_argument("--mesh-format", choices=("vtk", "ply", "obj"),
                   help="mesh file format (default vtk, with a .pvd series for ParaView)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    from wingdigitizer.cli import add_force

    add_force(p)
    p.set_defaults(func=_cmd_analyze)
    return p
