"""`wingdigitizer export-dlt` / `import-dlt`: a calibration as DLT coefficients and back.

    wingdigitizer export-dlt calib.json -o dlt.csv [--origin upper-left|lower-left]
    wingdigitizer import-dlt dlt.csv --image-size WxH [WxH ...] -o calib.json [--origin ...]

DLTdv8 and easyWand read and write the 11 coefficients per camera; the pixel origin differs
between tools (`wingdigitizer.io.dlt`).
"""

from __future__ import annotations

import argparse
import sys

from wingdigitizer.cli import options
from wingdigitizer.cli.options import check_output

__all__ = ["add_parsers"]


def _cmd_export_dlt(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import load_calibration
    from wingdigitizer.io.dlt import save_dlt_coefficients

    check_output(
        args.output,
        "DLT coefficient file",
        inputs=[args.calibration],
        force=args.force,
        kind="text",
    )
    rig = load_calibration(args.calibration)
    distorted = [c.name for c in rig.cameras if c.has_distortion]
    if distorted:
        print(
            f"warning: {', '.join(distorted)} have lens distortion, which DLT coefficients "
            "cannot hold; the export keeps only the pinhole part",
            file=sys.stderr,
        )
    save_dlt_coefficients(rig, args.output, origin=args.origin)
    print(
        f"wrote {args.output} (11 DLT coefficients x {rig.n_cameras} cameras, "
        f"DLTdv pixels, {args.origin} origin)"
    )
    return 0


def _cmd_import_dlt(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.io.dlt import load_dlt_rig

    sizes = options.image_size_list(args.image_size)
    check_output(
        args.output,
        "calibration file",
        inputs=[args.coefficients],
        force=args.force,
        kind="calibration",
    )
    imp = load_dlt_rig(args.coefficients, sizes, origin=args.origin)
    from wingdigitizer.io.dlt import rig_in_mm

    rig, units = rig_in_mm(imp.rig, args.units, source=args.coefficients)
    print(f"world: {units['note']}")
    for cam, err, asp in zip(rig.cameras, imp.model_error_px, imp.aspect_ratio, strict=True):
        print(
            f"  {cam.name}: c = {cam.principal_distance:.2f} px, aspect {asp:.5f}, "
            f"largest difference from the DLT {err:.3f} px"
        )
    report = {"source": "DLT import", "dlt_model_error_px": imp.model_error_px, "units": units}
    if imp.mirrored:  # wingdigitizer.io.dlt.detect_mirrored_dlt
        from wingdigitizer.io.dlt import MIRROR_MESSAGE

        print(f"note: {MIRROR_MESSAGE}")
        report.update(imp.rig.report or {})
    save_calibration(rig, args.output, report=report)
    print(f"wrote {args.output}")
    return 0


#: --units of the DLT imports (wingdigitizer.io.dlt.rig_in_mm).
UNITS_HELP = (
    "unit of the file's world (the coefficients' X, Y, Z); default detected from "
    "its scale (cameras under 10 units apart: m; over 100: mm; between: give it); "
    "the calibration is written in mm"
)


def add_parsers(sub) -> None:
    """Register ``export-dlt`` and ``import-dlt``."""
    e = sub.add_parser("export-dlt", help="write a calibration as DLTdv8/easyWand DLT coefficients")
    e.add_argument("calibration", metavar="CALIB.json", help="the calibration file to export")
    options.add_output(
        e, metavar="DLT.csv", help="DLT coefficient file to write (11 rows, one column per camera)"
    )
    options.add_origin(e)
    e.set_defaults(func=_cmd_export_dlt)

    m = sub.add_parser("import-dlt", help="fit cameras to DLTdv8/easyWand DLT coefficients")
    m.add_argument(
        "coefficients", metavar="DLT.csv", help="DLT coefficients (11 rows, one column per camera)"
    )
    options.add_image_size(
        m,
        required=True,
        several=True,
        help="each camera's image size in column order: several after one "
        "flag (--image-size 1024x1024 1280x512) or the flag repeated",
    )
    options.add_output(m, metavar="CALIB.json", help="calibration file to write")
    options.add_origin(m)
    options.add_units(m, choices=("mm", "cm", "m"), default=None, help=UNITS_HELP)
    m.set_defaults(func=_cmd_import_dlt)
