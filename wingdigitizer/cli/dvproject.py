"""`wingdigitizer import-dvproject` and `import-easywand`: DLTdv8 and easyWand .mat files.

wingdigitizer import-dvproject trial_dvProject.mat -o trial.wdproj [--origin ...]
wingdigitizer import-easywand cal_easyWandData.mat [--image-size WxH ...] -o calib.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_parsers"]

_ORIGIN_HELP = (
    "pixel origin of the file's points and coefficients: DLTdv8 upper-left "
    "(default for projects); DLTdv 5-7 / easyWand 5 lower-left"
)


_UNITS_HELP = (
    "unit of the file's DLT world; default detected from its scale (cameras "
    "under 10 units apart: m; over 100: mm; between: give it); written in mm"
)


def _cmd_dvproject(args: argparse.Namespace) -> int:
    from wingdigitizer.io.dvproject import dvproject_to_session, read_dvproject
    from wingdigitizer.io.project import check_project_output, close_project, save_project

    options.check_output(args.output, "project file", inputs=[args.project], force=args.force)
    check_project_output(args.output, force=args.force)
    dv = read_dvproject(args.project, origin=args.origin)
    try:
        session, notes = dvproject_to_session(
            dv, folder=Path(args.project).parent, origin=args.origin, units=args.units
        )
    except InputError as e:
        raise InputError(str(e), path=args.project) from None
    n_obs = int(np.isfinite(dv.xy).all(-1).sum())
    print(
        f"{args.project}: DLTdv {dv.version or '?'}, {dv.n_cameras} cameras, "
        f"{dv.xy.shape[1]} frames, {len(dv.point_names)} points "
        f"({', '.join(dv.point_names[:6])}{', ...' if len(dv.point_names) > 6 else ''}), "
        f"{n_obs} observations, offsets {dv.offsets.tolist()}, "
        f"{'DLT calibration' if dv.dlt is not None else 'no calibration'}"
    )
    for n in notes:
        print(f"note: {n}")
    try:
        path = save_project(session, args.output)
    finally:
        close_project(session)
    print(f"wrote {path}")
    return 0


def _cmd_easywand(args: argparse.Namespace) -> int:
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.io.dlt import MIRROR_MESSAGE, rig_from_dlt
    from wingdigitizer.io.dvproject import read_easywand

    sizes = options.image_size_list(args.image_size)
    options.check_output(
        args.output, "calibration file", inputs=[args.file], force=args.force, kind="calibration"
    )
    ew = read_easywand(args.file, image_sizes=sizes)
    if ew.image_sizes is None:
        raise InputError(
            "this easyWand file does not store the image sizes: give "
            "--image-size WxH once per camera",
            path=args.file,
        )
    origin = args.origin or ew.origin
    imp = rig_from_dlt(ew.coefficients, ew.image_sizes, origin=origin)
    from wingdigitizer.io.dlt import UNITS_MM, rig_in_mm

    wl = float(ew.wand_length) if ew.wand_length is not None else None
    rig, units = rig_in_mm(imp.rig, args.units, source=args.file, wand_length=wl)
    print(f"world: {units['note']}")
    scale = UNITS_MM[units["units"]]
    report = {
        "source": f"easyWand {ew.version} file",
        "file": str(args.file),
        "origin": origin,
        "dlt_model_error_px": imp.model_error_px,
        "wand_length_given": ew.wand_length,
        "units": units,
        "wand_length_given_mm": None if wl is None else wl * scale,
    }
    if imp.mirrored:
        print(f"note: {MIRROR_MESSAGE}")
        report.update(imp.rig.report or {})
    if ew.wand_uv is not None:
        nc = ew.wand_uv.shape[0]
        X, _ = rig.triangulate(ew.wand_uv.reshape(nc, -1, 2))
        L = np.linalg.norm(np.diff(X.reshape(-1, 2, 3), axis=1)[:, 0], axis=1)
        L = L[np.isfinite(L)]
        if len(L) > 1:
            report["wand_length_triangulated"] = {
                "mean_mm": float(L.mean()),
                "sd_mm": float(L.std(ddof=1)),
                "n": len(L),
            }
            given = f"{wl * scale:.4g} mm" if wl is not None else "not stored"
            print(
                f"wand length: given {given}; triangulated with these cameras mean "
                f"{L.mean():.4f} mm, SD {L.std(ddof=1):.4f} mm over {len(L)} frames"
            )
    for cam, err in zip(rig.cameras, imp.model_error_px, strict=True):
        print(
            f"  {cam.name}: c = {cam.principal_distance:.2f} px, largest difference from the "
            f"DLT {err:.3f} px"
        )
    save_calibration(rig, args.output, report=report)
    print(f"wrote {args.output}")
    return 0


def add_parsers(sub) -> None:
    """Register ``import-dvproject`` and ``import-easywand``."""
    p = sub.add_parser(
        "import-dvproject",
        help="open a DLTdv8 project (*_dvProject.mat) as a wingdigitizer project",
    )
    p.add_argument(
        "project",
        metavar="PROJECT_dvProject.mat",
        help="the DLTdv8 project file (MATLAB v7.3 or older)",
    )
    options.add_output(p, metavar="PROJECT.wdproj", help="the wingdigitizer project to write")
    options.add_origin(p, help=_ORIGIN_HELP)
    options.add_units(p, choices=("mm", "cm", "m"), default=None, help=_UNITS_HELP)
    p.set_defaults(func=_cmd_dvproject)
    e = sub.add_parser(
        "import-easywand",
        help="cameras from an easyWand file (*_easyWandData.mat, *_easyWand6Data.mat)",
    )
    e.add_argument("file", metavar="FILE_easyWandData.mat", help="the easyWand 5 or 6 file")
    options.add_image_size(e, help="once per camera, where the file does not store them")
    options.add_output(e, metavar="calib.json", help="the calibration file to write")
    options.add_origin(
        e,
        default=None,
        help="override the file's pixel origin (easyWand 5: lower-left; easyWand 6: as saved)",
    )
    options.add_units(
        e,
        choices=("mm", "cm", "m"),
        default=None,
        help=_UNITS_HELP + "; the stored wand length decides first (under 5 units: m)",
    )
    e.set_defaults(func=_cmd_easywand)
