"""The ``gui`` subcommand (``demo`` is `wingdigitizer.cli.demo`).

`add_parsers` registers it on the main parser's subparsers. It imports no
Qt: the GUI is loaded only when the command runs, so ``wingdigitizer --help``
stays fast and works without display libraries.
"""

from __future__ import annotations

import argparse
import sys


def _run_gui(args: argparse.Namespace) -> int:
    from wingdigitizer.cli.display import has_display, use_offscreen_if_headless
    from wingdigitizer.cli.options import check_output

    if args.screenshot:
        check_output(
            args.screenshot, "screenshot", kind="png", force=args.force, option="--screenshot"
        )
        use_offscreen_if_headless()
    elif not has_display():
        print(
            "error: no display to open a window on (set DISPLAY, or use --screenshot PNG)",
            file=sys.stderr,
        )
        return 2
    else:
        from wingdigitizer.gui.qt_platform import window_problem

        problem = window_problem()
        if problem is not None:  # Qt would abort (exit code 134) creating the application
            print(f"error: {problem}; or use --screenshot PNG", file=sys.stderr)
            return 2
    from wingdigitizer.gui.app import run_gui

    # A screenshot only looks: the project is opened read-only (no lock; a read-only mount
    # or a project open in a window is fine).
    return run_gui(args.project, screenshot=args.screenshot)


def add_parsers(subparsers) -> None:
    """Add ``gui`` to an ``argparse`` subparsers object (``func`` returns the exit code)."""
    existing = getattr(subparsers, "choices", {}) or {}
    if "gui" not in existing:
        g = subparsers.add_parser("gui", help="open the digitizing window (optionally a project)")
        g.add_argument("project", nargs="?", help="a .wdproj project file to open")
        g.add_argument(
            "--screenshot",
            metavar="PNG",
            help="render the loaded window to PNG and exit (works offscreen)",
        )
        from wingdigitizer.cli import add_force

        add_force(g)
        g.set_defaults(func=_run_gui)


#: The main CLI looks for ``add_parser`` or ``add_parsers``.
add_parser = add_parsers
