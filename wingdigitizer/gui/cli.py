"""The ``gui`` and ``demo`` subcommands.

`add_parsers` registers them on the main parser's subparsers. It imports no
Qt: the GUI is loaded only when the command runs, so ``wingdigitizer --help``
stays fast and works without display libraries. A subcommand that the main
CLI already defines (``demo``) is left as it is.
"""

from __future__ import annotations

import argparse
import sys


def _run_gui(args: argparse.Namespace) -> int:
    from wingdigitizer.cli import check_output, has_display, use_offscreen_if_headless

    if args.screenshot:
        check_output(args.screenshot, "screenshot")
        use_offscreen_if_headless()
    elif not has_display():
        print("error: no display to open a window on (set DISPLAY, or use --screenshot PNG)",
              file=sys.stderr)  # fmt: skip
        return 2
    from wingdigitizer.gui.app import run_gui

    return run_gui(args.project, screenshot=args.screenshot)


def _run_demo(args: argparse.Namespace) -> int:
    from wingdigitizer.cli import check_output
    from wingdigitizer.gui.app import run_gui

    if args.screenshot:
        check_output(args.screenshot, "screenshot")

    return run_gui(demo=True, screenshot=args.screenshot, demo_dir=getattr(args, "demo_dir", None))


def add_parsers(subparsers) -> None:
    """Add ``gui`` and ``demo`` to an ``argparse`` subparsers object (``func`` returns the exit code)."""
    existing = getattr(subparsers, "choices", {}) or {}
    if "gui" not in existing:
        g = subparsers.add_parser("gui", help="open the digitizing window (optionally a project)")
        g.add_argument("project", nargs="?", help="a .wdproj project file to open")
        g.add_argument(
            "--screenshot",
            metavar="PNG",
            help="render the loaded window to PNG and exit (works offscreen)",
        )
        g.set_defaults(func=_run_gui)
    if "demo" not in existing:
        d = subparsers.add_parser("demo", help="open the demo project (built once, then cached)")
        d.add_argument("--screenshot", metavar="PNG", help="render the window to PNG and exit")
        d.add_argument("--demo-dir", metavar="DIR", help="where the demo data is built and cached")
        d.set_defaults(func=_run_demo)


#: The main CLI looks for ``add_parser`` or ``add_parsers``.
add_parser = add_parsers
