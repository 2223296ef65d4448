"""`wingdigitizer <command>`: the command-line entry points.

Each subcommand is a thin wrapper over a library function; bad input is
reported as one clear line (exit code 2), never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from wingdigitizer import __version__
from wingdigitizer.errors import Cancelled, InputError


def has_display() -> bool:
    """Whether a Qt window can be shown: a display server, or a Qt platform chosen explicitly."""
    if os.environ.get("QT_QPA_PLATFORM"):
        return True
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True  # Windows and macOS always have one


def use_offscreen_if_headless() -> bool:
    """Render Qt offscreen where there is no display; returns True if it had to."""
    if has_display():
        return False
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    # The offscreen plugin warns about window hints it cannot honour; they mean nothing here.
    os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")
    return True


#: Modules that add subcommands: each has ``add_parser(subparsers)`` (or ``add_parsers``) and
#: sets ``func`` on its parser. A new command adds one line here.
COMMAND_MODULES: tuple[str, ...] = (
    "wingdigitizer.calibration.cli",
    "wingdigitizer.analysis.cli",
    "wingdigitizer.gui.cli",
)

DEMO_SCREENSHOT = "wingdigitizer-demo.png"


def _cmd_demo(args: argparse.Namespace) -> int:
    if not args.headless:
        screenshot = args.screenshot
        if use_offscreen_if_headless() and not screenshot:
            screenshot = DEMO_SCREENSHOT
            print(f"No display here: the demo window is rendered to {screenshot} and the "
                  "measurements are printed below. On a desktop, `wingdigitizer demo` opens "
                  "the window.")  # fmt: skip
        try:
            from wingdigitizer.gui.app import run_gui
        except ImportError as e:  # the GUI is optional at run time (e.g. no display libraries)
            print(f"GUI unavailable ({e}); running the headless demo instead.", file=sys.stderr)
        else:
            code = run_gui(demo=True, screenshot=screenshot, demo_dir=args.demo_dir)
            if args.screenshot or code != 0 or screenshot is None:
                return code
    from wingdigitizer.headless_demo import run_headless_demo

    print("wingdigitizer headless demo: locust rig (4 cameras, distorted lenses), "
          "synthetic points with known truth")  # fmt: skip
    result = run_headless_demo(noise_px=args.noise)
    for line in result.lines():
        print("  " + line)
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import load_calibration

    rig = load_calibration(args.calibration)
    print(f"{args.calibration}: {rig.n_cameras} cameras")
    for cam in rig.cameras:
        print(f"  {cam.name}: {cam.width}x{cam.height} px, c = {cam.principal_distance:.2f} px, "
              f"X_O = {[round(float(v), 3) for v in cam.perspective_centre]} mm, "
              f"distortion = {[float(v) for v in cam.distortion]}")  # fmt: skip
    return 0


def _cmd_export_dlt(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import load_calibration
    from wingdigitizer.io.dlt import save_dlt_coefficients

    rig = load_calibration(args.calibration)
    distorted = [c.name for c in rig.cameras if c.has_distortion]
    if distorted:
        print(f"warning: {', '.join(distorted)} have lens distortion, which DLT coefficients "
              "cannot hold; the export keeps only the pinhole part", file=sys.stderr)  # fmt: skip
    save_dlt_coefficients(rig, args.output, origin=args.origin)
    print(f"wrote {args.output} (11 DLT coefficients x {rig.n_cameras} cameras, "
          f"DLTdv pixels, {args.origin} origin)")  # fmt: skip
    return 0


def _cmd_import_dlt(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.io.dlt import load_dlt_rig

    sizes = [_parse_size(s) for s in args.image_size]
    imp = load_dlt_rig(args.coefficients, sizes, origin=args.origin)
    for cam, err, asp in zip(imp.rig.cameras, imp.model_error_px, imp.aspect_ratio, strict=True):
        print(f"  {cam.name}: c = {cam.principal_distance:.2f} px, aspect {asp:.5f}, "
              f"largest difference from the DLT {err:.3f} px")  # fmt: skip
    save_calibration(imp.rig, args.output, report={"source": "DLT import",
                                                   "dlt_model_error_px": imp.model_error_px})  # fmt: skip
    print(f"wrote {args.output}")
    return 0


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise InputError(f"image size must look like 1024x512, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wingdigitizer",
        description="Multi-camera high-speed digitizing and 3D insect-wing kinematics.",
    )
    p.add_argument("--version", action="version", version=f"wingdigitizer {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser("demo", help="open the demo session (or --headless: print measurements)")
    d.add_argument("--headless", action="store_true",
                   help="run the measuring pipeline on synthetic truth and print what it measured")
    d.add_argument("--noise", type=float, default=0.5, help="image noise in px (headless demo)")
    d.add_argument("--screenshot", metavar="PNG", help="render the window to PNG and exit")
    d.add_argument("--demo-dir", metavar="DIR", help="where the demo data is built and cached")
    d.set_defaults(func=_cmd_demo)

    i = sub.add_parser("info", help="summarize a calibration file")
    i.add_argument("calibration")
    i.set_defaults(func=_cmd_info)

    e = sub.add_parser("export-dlt", help="write a calibration as DLTdv8/easyWand DLT coefficients")
    e.add_argument("calibration")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--origin", choices=["upper-left", "lower-left"], default="upper-left",
                   help="DLTdv8: upper-left (default); DLTdv 5-7 and Argus: lower-left")
    e.set_defaults(func=_cmd_export_dlt)

    m = sub.add_parser("import-dlt", help="fit cameras to DLTdv8/easyWand DLT coefficients")
    m.add_argument("coefficients")
    m.add_argument("--image-size", action="append", required=True, metavar="WxH",
                   help="once per camera, in column order")
    m.add_argument("-o", "--output", required=True)
    m.add_argument("--origin", choices=["upper-left", "lower-left"], default="upper-left",
                   help="DLTdv8: upper-left (default); DLTdv 5-7 and Argus: lower-left")
    m.set_defaults(func=_cmd_import_dlt)

    for module in COMMAND_MODULES:
        # Explicit imports: a broken command module is an error here, never a silently
        # missing subcommand.
        mod = importlib.import_module(module)
        adder = getattr(mod, "add_parser", None) or getattr(mod, "add_parsers", None)
        adder(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
