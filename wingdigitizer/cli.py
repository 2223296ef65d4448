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
from pathlib import Path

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
    "wingdigitizer.io.dvproject_cli",
    "wingdigitizer.io.interchange_cli",
    "wingdigitizer.analysis.template_cli",
    "wingdigitizer.analysis.cli",
    "wingdigitizer.gui.cli",
    "wingdigitizer.tracking.cli",
    "wingdigitizer.digitize.project_cli",
    "wingdigitizer.tracking.outline_cli",
    "wingdigitizer.batch.command",
)

#: File name of the demo screenshot rendered where there is no display: written beside the
#: demo's cached data (never into the current folder), and its path is printed.
DEMO_SCREENSHOT = "wingdigitizer-demo.png"


def _default_screenshot(demo_dir) -> str:
    from wingdigitizer.synthetic.demo import default_demo_dir

    folder = Path(demo_dir) if demo_dir else default_demo_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder / DEMO_SCREENSHOT)


def check_output(path, what: str = "output file") -> None:
    """Fail now, in one line, if a command's output could not be written (before the work)."""
    from wingdigitizer.io.atomic import check_writable

    check_writable(path, what=what)


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.screenshot:
        check_output(args.screenshot, "screenshot")
    if not (args.noise >= 0 and args.noise <= 1000):  # also refuses NaN
        raise InputError(f"--noise must be between 0 and 1000 px, got {args.noise}")
    if not args.headless:
        screenshot = args.screenshot
        if use_offscreen_if_headless() and not screenshot:
            screenshot = _default_screenshot(args.demo_dir)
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

    result = run_headless_demo(noise_px=args.noise)
    print(f"wingdigitizer headless demo: locust rig (4 cameras, lenses {result.lenses}), "
          "synthetic points with known truth")  # fmt: skip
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

    check_output(args.output, "DLT coefficient file")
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
    check_output(args.output, "calibration file")
    imp = load_dlt_rig(args.coefficients, sizes, origin=args.origin)
    for cam, err, asp in zip(imp.rig.cameras, imp.model_error_px, imp.aspect_ratio, strict=True):
        print(f"  {cam.name}: c = {cam.principal_distance:.2f} px, aspect {asp:.5f}, "
              f"largest difference from the DLT {err:.3f} px")  # fmt: skip
    report = {"source": "DLT import", "dlt_model_error_px": imp.model_error_px}
    if imp.mirrored:  # wingdigitizer.io.dlt.detect_mirrored_dlt
        from wingdigitizer.io.dlt import MIRROR_MESSAGE

        print(f"note: {MIRROR_MESSAGE}")
        report.update(imp.rig.report or {})
    save_calibration(imp.rig, args.output, report=report)
    print(f"wrote {args.output}")
    return 0


def _parse_size(text: str) -> tuple[int, int]:
    from wingdigitizer.io.validate import parse_image_size

    return parse_image_size(text, "--image-size")


#: The pixel origins of DLT tools, as their own code states them (see wingdigitizer.io.dlt).
ORIGIN_HELP = ("the DLT's pixel origin: upper-left for DLTdv8 (default; its code calls the "
               "image origin upper left), lower-left for DLTdv 5-7, easyWand 5 and Argus")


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
    i.add_argument("calibration", metavar="CALIB.json", help="a wingdigitizer calibration file")
    i.set_defaults(func=_cmd_info)

    e = sub.add_parser("export-dlt", help="write a calibration as DLTdv8/easyWand DLT coefficients")
    e.add_argument("calibration", metavar="CALIB.json", help="the calibration file to export")
    e.add_argument("-o", "--output", required=True, metavar="DLT.csv",
                   help="DLT coefficient file to write (11 rows, one column per camera)")
    e.add_argument("--origin", choices=["upper-left", "lower-left"], default="upper-left",
                   help=ORIGIN_HELP)
    e.set_defaults(func=_cmd_export_dlt)

    m = sub.add_parser("import-dlt", help="fit cameras to DLTdv8/easyWand DLT coefficients")
    m.add_argument("coefficients", metavar="DLT.csv",
                   help="DLT coefficients (11 rows, one column per camera)")
    m.add_argument("--image-size", action="extend", nargs="+", required=True, metavar="WxH",
                   help="each camera's image size in column order: several after one flag "
                   "(--image-size 1024x1024 1280x512) or the flag repeated")  # fmt: skip
    m.add_argument("-o", "--output", required=True, metavar="CALIB.json",
                   help="calibration file to write")
    m.add_argument("--origin", choices=["upper-left", "lower-left"], default="upper-left",
                   help=ORIGIN_HELP)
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
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # a failed read or write the command did not foresee (disk full)
        print(f"error: {_os_error_text(e)}", file=sys.stderr)
        return 2
    except RecursionError:
        print("error: the input is nested too deeply to be a wingdigitizer file", file=sys.stderr)
        return 2
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def _os_error_text(e: OSError) -> str:
    what = e.strerror or str(e) or type(e).__name__
    where = e.filename if e.filename is not None else None
    return _one_line(f"{where}: {what}" if where else what)


if __name__ == "__main__":
    sys.exit(main())
