"""`wingdigitizer demo`: the demo session in the window, or (``--headless``) its measurements.

Where there is no display the window is rendered to a screenshot beside the demo's cached
data (never into the current folder) and the measurements are printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wingdigitizer.cli import display, options
from wingdigitizer.cli.options import check_output
from wingdigitizer.errors import InputError

__all__ = ["DEMO_SCREENSHOT", "add_parser", "run"]

#: File name of the demo screenshot rendered where there is no display: written beside the
#: demo's cached data (never into the current folder), and its path is printed.
DEMO_SCREENSHOT = "wingdigitizer-demo.png"


def add_parser(subparsers) -> argparse.ArgumentParser:
    d = subparsers.add_parser(
        "demo", help="open the demo session (or --headless: print measurements)"
    )
    d.add_argument(
        "--headless",
        action="store_true",
        help="run the measuring pipeline on synthetic truth and print what it measured",
    )
    d.add_argument("--noise", type=float, default=0.5, help="image noise in px (headless demo)")
    d.add_argument("--screenshot", metavar="PNG", help="render the window to PNG and exit")
    d.add_argument("--demo-dir", metavar="DIR", help="where the demo data is built and cached")
    options.add_force(d)
    d.set_defaults(func=run)
    return d


def _default_screenshot(demo_dir) -> str:
    from wingdigitizer.synthetic.demo import default_demo_dir

    folder = Path(demo_dir) if demo_dir else default_demo_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder / DEMO_SCREENSHOT)


def run(args: argparse.Namespace) -> int:
    if args.screenshot:
        check_output(
            args.screenshot, "screenshot", kind="png", force=args.force, option="--screenshot"
        )
    if not (args.noise >= 0 and args.noise <= 1000):  # also refuses NaN
        raise InputError(f"--noise must be between 0 and 1000 px, got {args.noise}")
    if not args.headless:
        screenshot = args.screenshot
        if display.use_offscreen_if_headless() and not screenshot:
            screenshot = _default_screenshot(args.demo_dir)
            print(
                f"No window here: the demo window is rendered to {screenshot} and the "
                "measurements are printed below. On a desktop, `wingdigitizer demo` opens "
                "the window."
            )
        try:
            from wingdigitizer.gui.app import run_gui
        except ImportError as e:  # the GUI is optional at run time (e.g. no display libraries)
            print(f"GUI unavailable ({e}); running the headless demo instead.", file=sys.stderr)
        else:
            code = run_gui(demo=True, screenshot=screenshot, demo_dir=args.demo_dir)
            if args.screenshot or code != 0 or screenshot is None:
                return code
    from wingdigitizer.headless_demo import run_headless_demo

    result = run_headless_demo(noise_px=args.noise)
    print(
        f"wingdigitizer headless demo: locust rig (4 cameras, lenses {result.lenses}), "
        "synthetic points with known truth"
    )
    for line in result.lines():
        print("  " + line)
    return 0
